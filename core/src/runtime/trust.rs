//! Predictions are hints: a check of the predicted lifts against the human's observed ones,
//! and the fall-back to the delayed reference while they disagree.
//!
//! Every tick [`PredictionCheck::update`] takes the predicted lifts (DS → single support)
//! and the human's observed stance. A predicted lift is *confirmed* when the human lifts the
//! same foot within [`PredictionCheckParams::tolerance_s`] of its time. The prediction is
//! *contradicted* when the human lifts a foot no prediction announced near then (a missed
//! step, or one announced on the other foot), or when a predicted lift's time has passed by
//! the tolerance without the human lifting (a spurious or early one). A contradiction starts
//! the fall-back: the pipeline hands the planner no predictions and asks for the delayed
//! reference (direct mode, switched at the robot's next double support), for at least
//! [`PredictionCheckParams::hold_s`] and until [`PredictionCheckParams::confirmations`]
//! predicted lifts in a row were confirmed again. A wrong prediction so costs delay (up to
//! the preview length), never a step the human does not make.
//!
//! The same fall-back holds while no primitive explains the motion
//! ([`PredictionCheck::update_recognition`]): while the recognised primitive's recognition
//! margin ([`Recognition`]) is below [`PredictionCheckParams::min_recognition_margin_nats`]
//! and for [`PredictionCheckParams::recognition_hold_s`] after the margin is back. Allocation-free.

use crate::balance::planner::StanceChange;
use crate::mocap::stance::Stance;
use crate::primitives::Recognition;
use serde::{Deserialize, Serialize};

/// Parameters of the prediction check (live-tunable).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PredictionCheckParams {
    /// Check the predictions and fall back to the delayed reference while they are wrong.
    pub enabled: bool,
    /// A human lift within this of a predicted lift of the same foot confirms it (s).
    pub tolerance_s: f64,
    /// The fall-back lasts at least this long after the last contradiction (s).
    pub hold_s: f64,
    /// ... and until this many predicted lifts in a row were confirmed.
    pub confirmations: u32,
    /// A human single support shorter than this is a flicker of the stance estimate, no lift
    /// (s; as the planner's `min_human_phase_s`). A lift counts from when it began.
    pub min_phase_s: f64,
    /// HMM predictions are set aside while the recognised primitive's recognition margin
    /// (its window's mean log-likelihood per frame minus the 5th percentile of its own
    /// training windows, nats) is below this: the motion is one no primitive explains.
    pub min_recognition_margin_nats: f64,
    /// ... and for this long after the margin is back above it (s).
    pub recognition_hold_s: f64,
}

impl Default for PredictionCheckParams {
    fn default() -> Self {
        Self {
            enabled: true,
            tolerance_s: 0.25,
            hold_s: 1.0,
            confirmations: 1,
            min_phase_s: 0.08,
            min_recognition_margin_nats:
                crate::primitives::predictor::DEFAULT_RECOGNITION_FLOOR_NATS,
            recognition_hold_s: 0.25,
        }
    }
}

impl PredictionCheckParams {
    /// Ranges: tolerance and holds finite and ≥ 0, the margin floor not NaN.
    pub fn is_valid(&self) -> bool {
        !self.min_recognition_margin_nats.is_nan()
            && self.recognition_hold_s.is_finite()
            && self.recognition_hold_s >= 0.0
            && self.tolerance_s.is_finite()
            && self.tolerance_s >= 0.0
            && self.hold_s.is_finite()
            && self.hold_s >= 0.0
            && self.min_phase_s.is_finite()
            && self.min_phase_s >= 0.0
    }
}

/// Predicted lifts tracked at once.
const PENDING: usize = 16;

/// A predicted lift waiting for the human: when, onto which single support.
#[derive(Copy, Clone, Debug, PartialEq)]
struct Pending {
    t_s: f64,
    single: Stance,
}

/// The check's state.
#[derive(Clone, Debug)]
pub struct PredictionCheck {
    pending: [Option<Pending>; PENDING],
    human: Stance,
    /// The human's current single support and when it began, until it counts as a lift.
    lifting: Option<(Stance, f64)>,
    fallback_until_s: f64,
    in_fallback: bool,
    confirmed_in_row: u32,
    contradictions: u64,
    /// Until when predictions stay set aside for a motion no primitive explained.
    unrecognised_until_s: f64,
}

impl Default for PredictionCheck {
    fn default() -> Self {
        Self {
            pending: [None; PENDING],
            human: Stance::DS,
            lifting: None,
            fallback_until_s: f64::NEG_INFINITY,
            in_fallback: false,
            confirmed_in_row: 0,
            contradictions: 0,
            unrecognised_until_s: f64::NEG_INFINITY,
        }
    }
}

impl PredictionCheck {
    /// Takes this tick's predicted changes (times on the caller's clock `t_s`) and the
    /// human's observed stance; returns whether the pipeline is in the fall-back.
    pub fn update(
        &mut self,
        params: &PredictionCheckParams,
        t_s: f64,
        predicted: &[StanceChange],
        human: Stance,
    ) -> bool {
        if !params.enabled {
            self.in_fallback = false;
            return false;
        }
        let tol = params.tolerance_s;
        // Track the predicted lifts (onto a single support from double support or from the
        // other foot's, when a short double support is missed): a prediction that moves
        // updates its entry.
        let mut previous = self.human;
        for c in predicted {
            let lift = c.stance != Stance::DS && c.stance != previous;
            previous = c.stance;
            if !lift {
                continue;
            }
            let same = self
                .pending
                .iter_mut()
                .flatten()
                .find(|p| p.single == c.stance && (p.t_s - c.t_s).abs() <= tol);
            match same {
                Some(p) => p.t_s = c.t_s,
                None => {
                    if let Some(slot) = self.pending.iter_mut().find(|p| p.is_none()) {
                        *slot = Some(Pending {
                            t_s: c.t_s,
                            single: c.stance,
                        });
                    }
                }
            }
        }
        // The human's lifts, once they outlast a flicker, confirm or contradict.
        if human != self.human {
            self.lifting = (human != Stance::DS).then_some((human, t_s));
        }
        self.human = human;
        if let Some((single, since)) = self.lifting {
            if t_s - since >= params.min_phase_s {
                self.lifting = None;
                let matched = self.pending.iter_mut().find(|p| {
                    p.is_some_and(|p| p.single == single && (p.t_s - since).abs() <= tol)
                });
                match matched {
                    Some(slot) => {
                        *slot = None;
                        self.confirmed_in_row += 1;
                    }
                    None => self.contradict(params, t_s),
                }
            }
        }
        // Predicted lifts the human did not make in time.
        let mut expired = false;
        let wait_s = tol + params.min_phase_s;
        for slot in self.pending.iter_mut() {
            if slot.is_some_and(|p| t_s - p.t_s > wait_s) {
                *slot = None;
                expired = true;
            }
        }
        if expired {
            self.contradict(params, t_s);
        }
        if self.in_fallback
            && t_s >= self.fallback_until_s
            && self.confirmed_in_row >= params.confirmations
        {
            self.in_fallback = false;
        }
        self.in_fallback
    }

    fn contradict(&mut self, params: &PredictionCheckParams, t_s: f64) {
        self.contradictions += 1;
        self.confirmed_in_row = 0;
        self.in_fallback = true;
        self.fallback_until_s = t_s + params.hold_s;
    }

    /// Takes the recognised primitive's recognition this tick; returns whether its
    /// predictions are set aside because no primitive explains the motion (always false
    /// when the check is disabled or the model has no calibration).
    pub fn update_recognition(
        &mut self,
        params: &PredictionCheckParams,
        t_s: f64,
        recognition: Recognition,
    ) -> bool {
        if !params.enabled {
            return false;
        }
        match recognition {
            // A model without calibration, or a window not yet full (after a start or a
            // reset): no evidence against the primitive. (Setting the first window's
            // predictions aside starts every walk on the delayed reference and switches to
            // the live one a few steps in; leaving one subject out, that switch made a CMU
            // walk fall that runs without it.)
            Recognition::Uncalibrated | Recognition::Filling => t_s < self.unrecognised_until_s,
            Recognition::Margin(m) if m < params.min_recognition_margin_nats => {
                self.unrecognised_until_s = t_s + params.recognition_hold_s;
                true
            }
            Recognition::Margin(_) => t_s < self.unrecognised_until_s,
        }
    }

    /// Contradictions seen.
    pub fn contradictions(&self) -> u64 {
        self.contradictions
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lift(t_s: f64, stance: Stance) -> [StanceChange; 2] {
        [
            StanceChange { t_s, stance },
            StanceChange {
                t_s: t_s + 0.4,
                stance: Stance::DS,
            },
        ]
    }

    #[test]
    fn confirmed_predictions_keep_the_live_reference() {
        let p = PredictionCheckParams::default();
        let mut c = PredictionCheck::default();
        // Step j lifts onto `single(j)` at 0.6 j for 0.4 s; the prediction announces the
        // next step all along.
        let single = |j: i64| if j % 2 == 0 { Stance::LS } else { Stance::RS };
        for i in 0..300 {
            let t = f64::from(i) * 0.01;
            let j = (t / 0.6).floor() as i64;
            let human = if j > 0 && t - 0.6 * (j as f64) < 0.4 {
                single(j)
            } else {
                Stance::DS
            };
            let next = lift(0.6 * (j + 1) as f64, single(j + 1));
            assert!(!c.update(&p, t, &next, human), "t {t}");
        }
        assert_eq!(c.contradictions(), 0);
    }

    #[test]
    fn an_unannounced_lift_starts_the_fall_back_until_predictions_are_confirmed() {
        let p = PredictionCheckParams {
            hold_s: 2.0,
            confirmations: 2,
            ..PredictionCheckParams::default()
        };
        let mut c = PredictionCheck::default();
        assert!(!c.update(&p, 0.0, &[], Stance::DS));
        assert!(!c.update(&p, 0.5, &[], Stance::LS));
        assert!(
            c.update(&p, 0.6, &[], Stance::LS),
            "missed step, seen once it outlasts a flicker"
        );
        // Held for hold_s and until two confirmed lifts.
        assert!(c.update(&p, 0.9, &[], Stance::DS));
        assert!(c.update(&p, 2.6, &lift(3.0, Stance::RS), Stance::DS));
        assert!(c.update(&p, 3.0, &[], Stance::RS));
        assert!(c.update(&p, 3.1, &[], Stance::RS));
        assert!(c.update(&p, 3.4, &lift(3.6, Stance::LS), Stance::DS));
        assert!(c.update(&p, 3.6, &[], Stance::LS));
        assert!(!c.update(&p, 3.7, &[], Stance::LS));
        assert_eq!(c.contradictions(), 1);
    }

    #[test]
    fn predictions_are_set_aside_while_the_margin_is_below_its_floor_and_held_after() {
        let p = PredictionCheckParams {
            min_recognition_margin_nats: -2.0,
            recognition_hold_s: 0.25,
            ..PredictionCheckParams::default()
        };
        let mut c = PredictionCheck::default();
        assert!(!c.update_recognition(&p, 0.0, Recognition::Filling));
        assert!(!c.update_recognition(&p, 0.4, Recognition::Margin(-1.0)));
        assert!(c.update_recognition(&p, 1.0, Recognition::Margin(-2.5)));
        assert!(
            c.update_recognition(&p, 1.1, Recognition::Margin(-1.0)),
            "held"
        );
        assert!(c.update_recognition(&p, 1.2, Recognition::Margin(0.3)));
        assert!(!c.update_recognition(&p, 1.6, Recognition::Margin(0.3)));
        // A model without calibration is never set aside; nor is anything when disabled.
        let mut c = PredictionCheck::default();
        assert!(!c.update_recognition(&p, 0.0, Recognition::Uncalibrated));
        let off = PredictionCheckParams {
            enabled: false,
            ..p
        };
        assert!(!c.update_recognition(&off, 0.1, Recognition::Margin(-100.0)));
    }

    #[test]
    fn a_spurious_or_wrong_foot_prediction_is_a_contradiction() {
        let p = PredictionCheckParams::default();
        let mut c = PredictionCheck::default();
        assert!(!c.update(&p, 0.0, &lift(0.5, Stance::LS), Stance::DS));
        assert!(!c.update(&p, 0.8, &[], Stance::DS));
        assert!(c.update(&p, 0.9, &[], Stance::DS), "the human never lifted");
        let mut c = PredictionCheck::default();
        assert!(!c.update(&p, 0.0, &lift(0.5, Stance::LS), Stance::DS));
        assert!(!c.update(&p, 0.5, &[], Stance::RS));
        assert!(c.update(&p, 0.6, &[], Stance::RS), "the other foot");
        // A flicker is no lift.
        let mut c = PredictionCheck::default();
        assert!(!c.update(&p, 0.0, &[], Stance::DS));
        assert!(!c.update(&p, 0.02, &[], Stance::RS));
        assert!(!c.update(&p, 0.05, &[], Stance::DS));
        assert!(!c.update(&p, 0.5, &[], Stance::DS));
    }
}
