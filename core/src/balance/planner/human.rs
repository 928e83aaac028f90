//! The human side of the stance planner: the human's observed stance changes (a lift is
//! followed with the preview delay or on the prediction that announced it, a touchdown lands
//! the robot's step) and the predicted ones (lifts and touchdowns planned ahead, followed while
//! the prediction moves, dropped when it vanishes; a robot that fell behind gets back in step).

use super::{
    single_support, support_foot, Planned, PlannerError, StanceChange, StancePlanner, EPS_S,
};
use crate::balance::{Foot, Stance};

/// The human's observed stance as the planner accepts it: a touchdown at once, a single
/// support once it has lasted `min_phase_s`, dated from its start (a shorter one is a flicker
/// of the stance estimate: no foot swings that fast). The run figures of a live stream count
/// the human's steps with the same filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HumanStanceFilter {
    accepted: Stance,
    /// A stance seen but not yet held for `min_phase_s`: (stance, since).
    pending: Option<(Stance, f64)>,
}

impl Default for HumanStanceFilter {
    fn default() -> Self {
        Self {
            accepted: Stance::DS,
            pending: None,
        }
    }
}

impl HumanStanceFilter {
    /// The stance accepted last (double support at first).
    pub fn accepted(&self) -> Stance {
        self.accepted
    }

    /// The stance `seen` at `t_s`: the change it completes, `(t_s of the change, from, to)`.
    pub fn update(
        &mut self,
        seen: Stance,
        t_s: f64,
        min_phase_s: f64,
    ) -> Option<(f64, Stance, Stance)> {
        let at = if seen == self.accepted {
            None
        } else if seen == Stance::DS {
            Some(t_s)
        } else {
            let since = match self.pending {
                Some((st, since)) if st == seen => since,
                _ => t_s,
            };
            self.pending = Some((seen, since));
            (t_s - since + EPS_S >= min_phase_s).then_some(since)
        };
        if seen == self.accepted || at.is_some() {
            self.pending = None;
        }
        let at = at?;
        let from = self.accepted;
        self.accepted = seen;
        Some((at, from, seen))
    }
}

impl StancePlanner {
    /// Step 1 of a tick: the human's stance `seen` at `t`, through [`HumanStanceFilter`]. A
    /// change the plan could not take (an error) is not accepted: it is seen again.
    pub(super) fn accept_human_stance(&mut self, seen: Stance, t: f64) -> Result<(), PlannerError> {
        let Some((t_h, from, to)) = self.human.update(seen, t, self.params.min_human_phase_s)
        else {
            return Ok(());
        };
        let followed = self.follow_human_change(t_h, from, to);
        if followed.is_err() {
            self.human = HumanStanceFilter {
                accepted: from,
                pending: None,
            };
        }
        followed
    }

    fn follow_human_change(
        &mut self,
        t: f64,
        from: Stance,
        to: Stance,
    ) -> Result<(), PlannerError> {
        match (support_foot(from), support_foot(to)) {
            (None, Some(f)) => self.on_human_lift(f, t),
            (Some(f), None) => self.on_human_touchdown(f, t),
            (Some(f), Some(g)) => {
                self.on_human_touchdown(f, t)?;
                self.on_human_lift(g, t)
            }
            (None, None) => Ok(()),
        }
    }

    fn on_human_lift(&mut self, foot: Foot, t: f64) -> Result<(), PlannerError> {
        let stance = single_support(foot);
        // A step of the gait cycle a resynchronisation skipped.
        if t + EPS_S < self.resync_skip_until_s {
            return Ok(());
        }
        // The robot already made this step on the prediction: the human confirms it.
        if self.step_unconfirmed && self.robot_stance == stance {
            self.step_unconfirmed = false;
            return Ok(());
        }
        if let Some(i) = self.pending_lift() {
            let p = self.queue.as_slice()[i];
            if p.human_t_s.is_none() {
                if p.stance == stance {
                    self.queue.as_mut_slice()[i].human_t_s = Some(t);
                    return Ok(());
                }
                // A prediction for the other foot: drop it and what follows.
                self.queue.truncate(i);
            }
        }
        let delay = if self.params.delayed_reference {
            self.preview_s()
        } else {
            self.params.unpredicted_lift_delay_s.min(self.preview_s())
        };
        let t_plan = (t + delay).max(self.earliest_next(t, stance));
        self.push(
            Planned {
                t_s: t_plan,
                stance,
                predicted: false,
                human_t_s: Some(t),
            },
            t,
        )
    }

    /// Robot touchdown for a step of the prediction-driven robot (predict mode): with the human,
    /// but not sooner than `min_single_support_s` after the robot's lift.
    fn predicted_touchdown_s(&self, human_t_s: f64) -> f64 {
        (human_t_s - self.params.predicted_touchdown_lead_s)
            .max(self.last_lift_t_s + self.params.min_single_support_s)
    }

    fn on_human_touchdown(&mut self, foot: Foot, t: f64) -> Result<(), PlannerError> {
        let stance = single_support(foot);
        // The robot is in this step and its touchdown was planned from a prediction: the
        // human has now landed, so it is fixed (robot lands with the human).
        if self.robot_stance == stance {
            if let Some(i) = self
                .queue
                .as_slice()
                .iter()
                .position(|p| p.stance == Stance::DS && p.human_t_s.is_none())
            {
                let t_plan = self.predicted_touchdown_s(t).max(t);
                if let Some(p) = self.queue.as_mut_slice().get_mut(i) {
                    p.t_s = t_plan;
                    p.human_t_s = Some(t);
                }
                self.respace_from(i + 1);
                return Ok(());
            }
        }
        // The step in progress: a planned lift of this foot the human has made, or the robot's
        // current single support on it.
        let planned_step = self
            .queue
            .as_slice()
            .iter()
            .rposition(|p| p.stance == stance && p.human_t_s.is_some());
        let delay = match planned_step {
            Some(i) => self.queue.as_slice()[i]
                .human_t_s
                .map(|h| self.queue.as_slice()[i].t_s - h),
            None if self.robot_stance == stance && !self.params.delayed_reference => {
                Some((self.predicted_touchdown_s(t) - t).max(0.0))
            }
            None if self.robot_stance == stance => Some(self.current_delay_s),
            None => None,
        };
        let Some(d) = delay else {
            return Ok(());
        };
        // Insert before predicted lifts the human has not made yet (they follow this step).
        let at = planned_step.map_or(0, |i| i + 1);
        let floor = if at == 0 {
            t
        } else {
            let prev = self.queue.as_slice()[at - 1];
            prev.t_s + self.min_gap_s(prev.stance, Stance::DS)
        };
        let mut t_plan = (t + d.max(0.0)).max(floor);
        if at == 0 && self.robot_stance == stance {
            t_plan = t_plan.max(self.last_lift_t_s + self.params.min_single_support_s);
        }
        let entry = Planned {
            t_s: t_plan,
            stance: Stance::DS,
            predicted: false,
            human_t_s: Some(t),
        };
        if !self.queue.insert(at, entry) {
            return Err(PlannerError::QueueFull { t_s: t });
        }
        self.respace_from(at + 1);
        Ok(())
    }

    /// Predict mode: while the robot is in single support, its touchdown from the predicted human
    /// touchdown (planned before any later lift, so the ZMP reference steps to a foot only
    /// after it has landed), moved while the prediction moves, until the human lands.
    fn refresh_predicted_touchdown(
        &mut self,
        t: f64,
        predicted: &[StanceChange],
    ) -> Result<(), PlannerError> {
        if self.robot_stance == Stance::DS || self.human.accepted() == Stance::DS {
            return Ok(());
        }
        let horizon = t + self.preview_s();
        let next_ds = steady_changes(predicted, self.params.min_human_phase_s)
            .find(|c| c.stance == Stance::DS && c.t_s > t + EPS_S && c.t_s.is_finite());
        let planned = self
            .queue
            .as_slice()
            .iter()
            .position(|p| p.stance == Stance::DS);
        match (planned, next_ds) {
            (None, Some(c)) if c.t_s <= horizon + EPS_S => {
                let entry = Planned {
                    t_s: self.predicted_touchdown_s(c.t_s),
                    stance: Stance::DS,
                    predicted: true,
                    human_t_s: None,
                };
                if !self.queue.insert(0, entry) {
                    return Err(PlannerError::QueueFull { t_s: t });
                }
                self.respace_from(1);
            }
            (Some(i), Some(c)) => {
                let t_plan = self.predicted_touchdown_s(c.t_s).max(t + EPS_S);
                if let Some(p) = self.queue.as_mut_slice().get_mut(i) {
                    if p.predicted && p.human_t_s.is_none() && p.t_s > t + EPS_S {
                        p.t_s = t_plan;
                    }
                }
                self.respace_from(i + 1);
            }
            _ => {}
        }
        Ok(())
    }

    pub(super) fn refresh_prediction(
        &mut self,
        t: f64,
        predicted: &[StanceChange],
    ) -> Result<(), PlannerError> {
        self.refresh_predicted_touchdown(t, predicted)?;
        // In single support a lift is planned only after the robot's touchdown.
        if self.robot_stance != Stance::DS
            && !self.queue.as_slice().iter().any(|p| p.stance == Stance::DS)
        {
            return Ok(());
        }
        let horizon = t + self.preview_s();
        // The next predicted lift; while the human is in single support, the one after the
        // predicted touchdown, or a predicted single support on the other foot right after the
        // human's current one (a step whose short double support the human estimate missed).
        let mut seen_ds = self.human.accepted() == Stance::DS;
        let next = steady_changes(predicted, self.params.min_human_phase_s)
            .filter(|c| c.t_s > t + EPS_S && c.t_s.is_finite())
            .find(|c| {
                if c.stance == Stance::DS {
                    seen_ds = true;
                    false
                } else {
                    seen_ds || c.stance != self.human.accepted()
                }
            });
        if let Some(i) = self.pending_lift() {
            let p = self.queue.as_slice()[i];
            if !p.predicted {
                // A robot that fell behind (it follows a human lift it could not anticipate,
                // `unpredicted_lift_delay_s` late) catches up: when the prediction has a lift
                // with the same support foot soon after the delayed one, the robot makes that
                // one instead and skips the steps in between (a gait cycle), back in step.
                let resync = self.params.resync_max_wait_s;
                let committed = t + EPS_S >= self.switch_time(&p);
                if let Some(c) = next {
                    let t_c = c.t_s - self.params.predicted_lift_anticipation_s;
                    if resync > 0.0
                        && !committed
                        && c.t_s <= horizon + EPS_S
                        && if c.stance == p.stance {
                            t_c + EPS_S >= p.t_s
                        } else {
                            self.params.resync_other_support
                        }
                        && t_c - p.t_s <= resync + EPS_S
                    {
                        self.queue.truncate(i);
                        self.resync_skip_until_s = c.t_s - self.params.min_human_phase_s;
                        let floor = self.earliest_next(t, c.stance);
                        self.push(
                            Planned {
                                t_s: t_c.max(floor),
                                stance: c.stance,
                                predicted: true,
                                human_t_s: None,
                            },
                            t,
                        )?;
                    }
                }
                return Ok(());
            }
            if p.human_t_s.is_some() {
                return Ok(());
            }
            let committed = t + EPS_S >= self.switch_time(&p);
            match next {
                Some(c) if c.stance == p.stance && c.t_s <= horizon + EPS_S && !committed => {
                    let floor = if i == 0 {
                        self.earliest_first(t, p.stance)
                    } else {
                        let prev = self.queue.as_slice()[i - 1];
                        prev.t_s + self.min_gap_s(prev.stance, p.stance)
                    };
                    self.queue.as_mut_slice()[i].t_s =
                        (c.t_s - self.params.predicted_lift_anticipation_s).max(floor);
                }
                Some(c) if c.stance == p.stance && c.t_s <= horizon + EPS_S => {}
                _ if !committed => self.queue.truncate(i),
                _ => {}
            }
            if committed && t > p.t_s + self.params.ready_timeout_s {
                self.queue.truncate(i);
            }
            return Ok(());
        }
        if let Some(c) = next {
            if c.t_s <= horizon + EPS_S {
                let t_plan = (c.t_s - self.params.predicted_lift_anticipation_s)
                    .max(self.earliest_next(t, c.stance));
                self.push(
                    Planned {
                        t_s: t_plan,
                        stance: c.stance,
                        predicted: true,
                        human_t_s: None,
                    },
                    t,
                )?;
            }
        }
        Ok(())
    }
}

/// The predicted changes without single supports shorter than `min_phase_s` (until the next
/// change; the last one always counts): such a flicker of the estimate is no step.
fn steady_changes(
    predicted: &[StanceChange],
    min_phase_s: f64,
) -> impl Iterator<Item = &StanceChange> {
    predicted.iter().enumerate().filter_map(move |(i, c)| {
        let lasts = c.stance == Stance::DS
            || predicted
                .get(i + 1)
                .is_none_or(|n| n.t_s - c.t_s + EPS_S >= min_phase_s);
        lasts.then_some(c)
    })
}
