//! Timed swing-foot trajectories (the swing foot a robot can step).
//!
//! A swing starts at the lift-off pose and ends on a foothold at the planned touchdown time.
//! Its progress is a phase `s` in `[0, 1]` that advances each tick by `(1 - s) dt / T_left`,
//! where `T_left` is the time left to the touchdown as planned *this* tick: with a fixed
//! touchdown time the phase grows linearly, and when the touchdown estimate moves (a new
//! prediction, the human landing early) the phase stays continuous and still reaches 1 exactly
//! at the new time. The foot pose at phase `s`:
//! * horizontal position and yaw: lift-off pose to foothold through the quintic smooth step
//!   `10 s³ - 15 s⁴ + 6 s⁵` (zero velocity and acceleration at both ends);
//! * height: the straight line between the two sole heights plus the clearance bump
//!   `h k s^p (1 - s)²`, normalised by `k` to the apex `h` at `s = p / (p + 2)`: zero
//!   vertical velocity at touchdown (the foot does not stamp) and, for `p > 1`, at lift-off
//!   (it does not scuff). `p = 2` is the symmetric bump `h 16 s² (1 - s)²` with the apex at
//!   mid-swing; a smaller `p` ([`SwingParams::lift_off_exponent`]) clears the ground sooner
//!   after the lift.
//!
//! Conventions: poses are `world_from_foot` of the ankle frame (see [`super::support`]), flat
//! (yaw only); times in seconds on the controller clock; metres. Allocation-free.

use super::Foot;
use crate::spatial::{heading_rad, wrap_angle_rad, Iso3, Quat, Vec3};
use nalgebra as na;

/// Swing parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SwingParams {
    /// Sole clearance at mid-swing (m).
    pub height_m: f64,
    /// With no touchdown time known the foot rises to its apex in half of this and hovers
    /// there (s).
    pub nominal_duration_s: f64,
    /// Shortest swing: a touchdown planned earlier than this after lift-off is moved to it (s).
    pub min_duration_s: f64,
    /// When the robot's touchdown comes before the swing has landed (the human landed
    /// earlier than predicted), the foot comes down within this (s).
    pub late_landing_s: f64,
    /// Exponent `p` of the clearance bump's rise, in `[1, 3]` (2: symmetric, apex at
    /// mid-swing). The position-controlled leg takes a few ticks to take a lifted foot off the
    /// ground; a faster rise lets it leave sooner after the planned lift. Default 2. Why this
    /// default: `docs/tuning.md`, "Defaults".
    pub lift_off_exponent: f64,
}

impl Default for SwingParams {
    /// NAO: 2 cm clearance (its own walk lifts about 2 cm), 0.4 s nominal, at least 0.2 s,
    /// a late landing within 60 ms.
    fn default() -> Self {
        Self {
            height_m: 0.02,
            nominal_duration_s: 0.4,
            min_duration_s: 0.2,
            late_landing_s: 0.06,
            lift_off_exponent: 2.0,
        }
    }
}

/// Errors of the swing parameters.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SwingError {
    /// A parameter is out of range.
    #[error("swing parameter {name} = {value} is out of range")]
    InvalidParameter {
        /// Field name.
        name: &'static str,
        /// Value.
        value: f64,
    },
}

impl SwingParams {
    /// Checks ranges.
    ///
    /// # Errors
    /// [`SwingError::InvalidParameter`].
    pub fn validate(&self) -> Result<(), SwingError> {
        let checks = [
            ("height_m", self.height_m, self.height_m >= 0.0),
            (
                "nominal_duration_s",
                self.nominal_duration_s,
                self.nominal_duration_s > 0.0,
            ),
            (
                "min_duration_s",
                self.min_duration_s,
                self.min_duration_s > 0.0 && self.min_duration_s <= self.nominal_duration_s,
            ),
            (
                "late_landing_s",
                self.late_landing_s,
                self.late_landing_s > 0.0,
            ),
            (
                "lift_off_exponent",
                self.lift_off_exponent,
                (1.0..=3.0).contains(&self.lift_off_exponent),
            ),
        ];
        for (name, value, ok) in checks {
            if !(value.is_finite() && ok) {
                return Err(SwingError::InvalidParameter { name, value });
            }
        }
        Ok(())
    }
}

/// The quintic smooth step `10 s³ - 15 s⁴ + 6 s⁵` on `[0, 1]`.
pub fn smooth_step(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
}

/// One swing of one foot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Swing {
    foot: Foot,
    world_from_start: Iso3,
    world_from_goal: Iso3,
    started_s: f64,
    phase: f64,
    height_m: f64,
    /// Rise exponent `p` of the clearance bump and its normalisation `k`.
    lift_off_exponent: f64,
    bump_scale: f64,
}

/// Normalisation `k` of the bump `k s^p (1 - s)²` to a unit apex (at `s = p / (p + 2)`).
fn bump_scale(p: f64) -> f64 {
    let apex = p / (p + 2.0);
    1.0 / (apex.powf(p) * (1.0 - apex) * (1.0 - apex))
}

impl Swing {
    /// A swing of `foot` lifting off at `world_from_start` at `t_s` towards `world_from_goal`,
    /// with the symmetric clearance bump (see [`Swing::with_lift_off_exponent`]).
    pub fn new(
        foot: Foot,
        t_s: f64,
        world_from_start: &Iso3,
        world_from_goal: &Iso3,
        height_m: f64,
    ) -> Self {
        Self {
            foot,
            world_from_start: *world_from_start,
            world_from_goal: *world_from_goal,
            started_s: t_s,
            phase: 0.0,
            height_m: height_m.max(0.0),
            lift_off_exponent: 2.0,
            bump_scale: 16.0,
        }
    }

    /// The same swing with the clearance bump's rise exponent `p` (clamped to `[1, 3]`; see
    /// [`SwingParams::lift_off_exponent`]).
    #[must_use]
    pub fn with_lift_off_exponent(mut self, p: f64) -> Self {
        let p = if p.is_finite() {
            p.clamp(1.0, 3.0)
        } else {
            2.0
        };
        self.lift_off_exponent = p;
        self.bump_scale = bump_scale(p);
        self
    }

    /// Height of the clearance bump above the straight line between the sole heights at
    /// phase `s` (m).
    pub fn clearance_at(&self, s: f64) -> f64 {
        let s = s.clamp(0.0, 1.0);
        self.height_m * self.bump_scale * s.powf(self.lift_off_exponent) * (1.0 - s) * (1.0 - s)
    }

    /// The swinging foot.
    pub fn foot(&self) -> Foot {
        self.foot
    }

    /// Lift-off time (s).
    pub fn started_s(&self) -> f64 {
        self.started_s
    }

    /// Phase in `[0, 1]` (1: landed).
    pub fn phase(&self) -> f64 {
        self.phase
    }

    /// Whether the foot is down on its foothold.
    pub fn landed(&self) -> bool {
        self.phase >= 1.0
    }

    /// The foothold.
    pub fn goal(&self) -> &Iso3 {
        &self.world_from_goal
    }

    /// Ends the swing where the foot is now (it touched the ground early): the foothold
    /// becomes the current pose and the phase 1.
    pub fn touch_down(&mut self) {
        self.world_from_goal = self.pose();
        self.world_from_start = self.world_from_goal;
        self.phase = 1.0;
    }

    /// Advances one tick of `dt_s` towards a touchdown `time_left_s` from now and returns the
    /// new pose. `time_left_s <= dt_s` lands the foot this tick.
    pub fn advance(&mut self, time_left_s: f64, dt_s: f64) -> Iso3 {
        self.advance_to(1.0, time_left_s, dt_s)
    }

    /// Advances one tick of `dt_s` so that the phase reaches `phase_goal` (at most 1, never
    /// backwards) `time_left_s` from now, and returns the new pose. With the touchdown time
    /// unknown, `advance_to(0.5, ..)` rises to the apex and hovers there.
    pub fn advance_to(&mut self, phase_goal: f64, time_left_s: f64, dt_s: f64) -> Iso3 {
        let goal = phase_goal.clamp(self.phase, 1.0);
        let rate = if time_left_s.is_finite() && time_left_s > dt_s {
            dt_s / time_left_s
        } else {
            1.0
        };
        self.phase = (self.phase + (goal - self.phase) * rate).clamp(0.0, 1.0);
        if 1.0 - self.phase < 1e-9 {
            self.phase = 1.0;
        }
        self.pose()
    }

    /// The pose at the current phase.
    pub fn pose(&self) -> Iso3 {
        let s = self.phase;
        let blend = smooth_step(s);
        let a = self.world_from_start.translation.vector;
        let b = self.world_from_goal.translation.vector;
        let xy = a + (b - a) * blend;
        let z = a.z + (b.z - a.z) * blend + self.clearance_at(s);
        let yaw_a = heading_rad(&self.world_from_start.rotation);
        let yaw_b = heading_rad(&self.world_from_goal.rotation);
        let yaw = yaw_a + wrap_angle_rad(yaw_b - yaw_a) * blend;
        Iso3::from_parts(
            na::Translation3::new(xy.x, xy.y, z),
            Quat::from_axis_angle(&Vec3::z_axis(), yaw),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f64, y: f64, z: f64, yaw: f64) -> Iso3 {
        Iso3::from_parts(
            na::Translation3::new(x, y, z),
            Quat::from_axis_angle(&Vec3::z_axis(), yaw),
        )
    }

    #[test]
    fn clearance_bump_peaks_at_its_apex_and_rises_sooner_with_a_smaller_exponent() {
        let start = at(0.0, 0.0, 0.0, 0.0);
        let goal = at(0.1, 0.0, 0.0, 0.0);
        let sym = Swing::new(Foot::Left, 0.0, &start, &goal, 0.02);
        // p = 2 is the symmetric bump 16 h s² (1 − s)².
        for k in 0..=20 {
            let s = k as f64 / 20.0;
            let want = 0.02 * 16.0 * s * s * (1.0 - s) * (1.0 - s);
            assert!((sym.clearance_at(s) - want).abs() < 1e-12, "s {s}");
            let two = sym.with_lift_off_exponent(2.0);
            assert!((two.clearance_at(s) - want).abs() < 1e-12, "s {s}");
        }
        for p in [1.0, 1.5, 1.75, 2.5, 3.0] {
            let sw = sym.with_lift_off_exponent(p);
            let apex = p / (p + 2.0);
            assert!((sw.clearance_at(apex) - 0.02).abs() < 1e-12, "p {p}");
            assert_eq!(sw.clearance_at(0.0), 0.0);
            assert_eq!(sw.clearance_at(1.0), 0.0);
            for k in 1..100 {
                let s = k as f64 / 100.0;
                assert!(sw.clearance_at(s) <= 0.02 + 1e-12, "p {p} s {s}");
            }
            // Earlier in the swing the foot is higher with a smaller exponent.
            let early = 0.1;
            if p < 2.0 {
                assert!(sw.clearance_at(early) > sym.clearance_at(early), "p {p}");
            } else if p > 2.0 {
                assert!(sw.clearance_at(early) < sym.clearance_at(early), "p {p}");
            }
        }
        // Out-of-range exponents are clamped.
        let lo = sym.with_lift_off_exponent(0.2);
        assert!((lo.clearance_at(1.0 / 3.0) - 0.02).abs() < 1e-12);
        let nan = sym.with_lift_off_exponent(f64::NAN);
        assert!((nan.clearance_at(0.5) - 0.02).abs() < 1e-12);
    }

    #[test]
    fn smooth_step_ends_and_symmetry() {
        assert_eq!(smooth_step(0.0), 0.0);
        assert_eq!(smooth_step(1.0), 1.0);
        assert!((smooth_step(0.5) - 0.5).abs() < 1e-12);
        assert_eq!(smooth_step(-1.0), 0.0);
        assert_eq!(smooth_step(2.0), 1.0);
        for k in 1..10 {
            let s = k as f64 / 10.0;
            assert!((smooth_step(s) + smooth_step(1.0 - s) - 1.0).abs() < 1e-12);
            assert!(smooth_step(s) > smooth_step(s - 0.1));
        }
    }

    #[test]
    fn lands_on_the_goal_at_the_planned_time_with_the_apex_midway() {
        let dt = 0.01;
        let start = at(0.0, 0.05, -0.045, 0.0);
        let goal = at(0.08, 0.06, -0.045, 0.1);
        let mut s = Swing::new(Foot::Left, 1.0, &start, &goal, 0.02);
        let touchdown = 1.4;
        let mut t = 1.0;
        let mut apex: f64 = f64::NEG_INFINITY;
        let mut apex_t = 0.0;
        let mut last = start;
        let mut max_dz: f64 = 0.0;
        while !s.landed() {
            t += dt;
            let p = s.advance(touchdown - t + dt, dt);
            let z = p.translation.vector.z;
            if z > apex {
                apex = z;
                apex_t = t;
            }
            max_dz = max_dz.max((z - last.translation.vector.z).abs());
            last = p;
            assert!(t < touchdown + 1e-6, "landed late at {t}");
        }
        assert!((t - touchdown).abs() < 1e-6, "landed at {t}");
        let p = s.pose();
        assert!((p.translation.vector - goal.translation.vector).norm() < 1e-12);
        assert!((heading_rad(&p.rotation) - 0.1).abs() < 1e-12);
        assert!((apex - (-0.045 + 0.02)).abs() < 1e-3, "apex {apex}");
        assert!((apex_t - 1.2).abs() < 0.015, "apex at {apex_t}");
        // Soft landing: the last tick moves the sole down by well under a millimetre.
        assert!(max_dz < 0.003);
    }

    #[test]
    fn an_earlier_touchdown_keeps_the_pose_continuous_and_lands_then() {
        let dt = 0.01;
        let start = at(0.0, 0.05, -0.045, 0.0);
        let goal = at(0.08, 0.05, -0.045, 0.0);
        let mut s = Swing::new(Foot::Right, 0.0, &start, &goal, 0.02);
        let mut prev = start;
        let mut t = 0.0;
        let mut touchdown = 0.4;
        while !s.landed() {
            t += dt;
            if t > 0.15 {
                touchdown = 0.25;
            }
            let p = s.advance(touchdown - t + dt, dt);
            let jump = (p.translation.vector - prev.translation.vector).norm();
            assert!(jump < 0.01, "jump {jump} at {t}");
            prev = p;
        }
        assert!((t - 0.25).abs() < 1e-6);
        assert_eq!(s.foot(), Foot::Right);
    }

    #[test]
    fn no_time_left_lands_at_once() {
        let start = at(0.0, 0.0, 0.0, 0.0);
        let goal = at(0.05, 0.0, 0.0, 0.0);
        let mut s = Swing::new(Foot::Left, 0.0, &start, &goal, 0.02);
        let p = s.advance(0.0, 0.01);
        assert!(s.landed());
        assert!((p.translation.vector - goal.translation.vector).norm() < 1e-12);
        let mut s = Swing::new(Foot::Left, 0.0, &start, &goal, 0.02);
        s.advance(f64::NAN, 0.01);
        assert!(s.landed());
    }

    #[test]
    fn hovers_at_the_apex_until_the_touchdown_is_known() {
        let dt = 0.01;
        let start = at(0.0, 0.05, -0.045, 0.0);
        let goal = at(0.04, 0.05, -0.045, 0.0);
        let mut s = Swing::new(Foot::Left, 0.0, &start, &goal, 0.02);
        let mut t = 0.0;
        for _ in 0..100 {
            t += dt;
            s.advance_to(0.5, 0.2 - t + dt, dt);
        }
        assert!((s.phase() - 0.5).abs() < 1e-9);
        assert!((s.pose().translation.vector.z - (-0.045 + 0.02)).abs() < 1e-9);
        // Known touchdown at t + 0.3: it lands then, never moving the phase backwards.
        let touchdown = t + 0.3;
        let mut last = s.phase();
        while !s.landed() {
            t += dt;
            s.advance(touchdown - t + dt, dt);
            assert!(s.phase() >= last);
            last = s.phase();
        }
        assert!((t - touchdown).abs() < 1e-6);
    }

    #[test]
    fn params_are_checked() {
        assert!(SwingParams::default().validate().is_ok());
        let bad = SwingParams {
            min_duration_s: 0.5,
            ..SwingParams::default()
        };
        assert!(bad.validate().is_err());
        let bad = SwingParams {
            height_m: f64::NAN,
            ..SwingParams::default()
        };
        assert!(bad.validate().is_err());
        for p in [0.99, 3.01, f64::NAN] {
            let bad = SwingParams {
                lift_off_exponent: p,
                ..SwingParams::default()
            };
            assert!(bad.validate().is_err(), "{p}");
        }
        for p in [1.0, 2.0, 3.0] {
            let ok = SwingParams {
                lift_off_exponent: p,
                ..SwingParams::default()
            };
            assert!(ok.validate().is_ok(), "{p}");
        }
    }
}
