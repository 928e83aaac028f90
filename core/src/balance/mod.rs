//! Balance: LIPM / cart-table model, ZMP preview control, support polygon, stance-phase
//! ZMP/CoM planning and CoM-ZMP feedback (source paper §3.2-3.5).
//!
//! Conventions:
//! * world frame Z up, X forward, right-handed; ground-plane quantities are world XY
//!   ([`crate::spatial::Vec2`]), metres, seconds; names carry frames (`zmp_in_world`) and units;
//! * the cart-table model works per horizontal axis ([`preview::Axis`]) with CoM height `z_c`
//!   above the support plane;
//! * a robot foot pose is `world_from_foot` (the ankle frame, see [`support`]);
//! * [`Stance`]: `DS` double support, `LS` single support **on the left foot** (the right foot
//!   may swing), `RS` single support on the right foot;
//! * everything called per control tick is deterministic and does not allocate.
//!
//! Modules: [`lipm`] (model), [`dare`] (Riccati solver), [`preview`] (gains and the per-tick
//! controller), [`support`] (soles, support polygon, FSR centre of pressure), [`planner`]
//! (stance-phase ZMP/CoM planner), [`feedback`] (source paper eq. 10), [`filter`] (low-pass filters),
//! [`swing`] (timed swing-foot trajectories), [`wholebody`] (PSEM on CLIK), [`compliance`]
//! (servo deflection compensation from static joint torques).

pub mod compliance;
pub mod dare;
pub mod feedback;
pub mod filter;
pub mod lipm;
pub mod planner;
pub mod preview;
pub mod support;
pub mod swing;
pub mod wholebody;

/// A foot of the robot (or the human): the crate's one left/right type, [`crate::gait::Side`].
pub use crate::gait::Side as Foot;

/// Support phase: the project's shared stance type (`DS`, `LS` = the left foot supports
/// alone, `RS` = the right foot supports alone).
pub use crate::gait::Stance;

/// The foot carrying the weight in single support; `None` in double support.
pub fn support_foot(stance: Stance) -> Option<Foot> {
    match stance {
        Stance::DS => None,
        Stance::LS => Some(Foot::Left),
        Stance::RS => Some(Foot::Right),
    }
}

/// The foot that may be lifted; `None` in double support.
pub fn swing_foot(stance: Stance) -> Option<Foot> {
    support_foot(stance).map(Foot::other)
}

/// Single support on `foot`.
pub fn single_support(foot: Foot) -> Stance {
    match foot {
        Foot::Left => Stance::LS,
        Foot::Right => Stance::RS,
    }
}

/// All balance parameters, as one typed block (unknown fields are errors, missing ones
/// take the defaults).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BalanceParams {
    /// Preview controller (horizon 1.2 s, dt 0.01 s, z_c 0.26 m, Q/R).
    pub preview: preview::PreviewParams,
    /// Stance-phase planner.
    pub planner: planner::PlannerParams,
    /// CoM-ZMP feedback gains.
    pub feedback: feedback::FeedbackParams,
    /// Low-pass filter of the measured ZMP.
    pub zmp_filter: filter::FilterParams,
    /// Sole rectangle.
    pub sole: support::SoleGeometry,
    /// FSR positions.
    pub fsr: support::FsrLayout,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stance_feet() {
        assert_eq!(support_foot(Stance::LS), Some(Foot::Left));
        assert_eq!(swing_foot(Stance::LS), Some(Foot::Right));
        assert_eq!(single_support(Foot::Right), Stance::RS);
        assert_eq!(support_foot(Stance::DS), None);
    }

    #[test]
    fn balance_params_toml_round_trip_and_strictness() {
        let p = BalanceParams::default();
        let text = toml::to_string(&p).unwrap();
        let back: BalanceParams = toml::from_str(&text).unwrap();
        assert_eq!(p, back);
        let partial: BalanceParams =
            toml::from_str("[preview]\npreview_s = 1.0\n[feedback]\nk_p_per_s = 0.5\n").unwrap();
        assert_eq!(partial.preview.preview_s, 1.0);
        assert_eq!(partial.preview.dt_s, 0.01);
        assert_eq!(partial.preview.com_height_m, 0.26);
        assert_eq!(partial.feedback.k_p_per_s, 0.5);
        assert!(toml::from_str::<BalanceParams>("[preview]\nhorizon = 1.0\n").is_err());
        assert!(toml::from_str::<BalanceParams>("gain = 1.0\n").is_err());
    }
}
