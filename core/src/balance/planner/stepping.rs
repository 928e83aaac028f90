//! Robot stance changes of the stance planner: a planned lift is made when its time has
//! come, the human has lifted that foot (or the lift was predicted), no landing is pending,
//! the new support foot carries load and the capture points are inside its sole; a planned
//! touchdown ends the robot's single support.

use super::{support_foot, Footing, LiftEvent, PlannerError, PlannerInput, StancePlanner, EPS_S};
use crate::balance::support::SupportPolygon;
use crate::balance::{Foot, Stance};
use crate::spatial::Vec2;

impl StancePlanner {
    /// Step 3 of a tick: the robot stance changes whose time has come, as far as their
    /// conditions allow (see the module docs). Returns the lift made, if any, and the new
    /// cart-table height of a stance change that moved it.
    pub(super) fn make_due_changes(
        &mut self,
        input: &PlannerInput<'_>,
        footing: &Footing,
    ) -> Result<(Option<LiftEvent>, Option<f64>), PlannerError> {
        let t = input.t_s;
        let (wl, wr) = (&input.world_from_left_foot, &input.world_from_right_foot);
        let ground = footing.ground;
        let mut lift = None;
        let mut new_height = None;
        while let Some(&p) = self.queue.as_slice().first() {
            if p.t_s > t + EPS_S {
                break;
            }
            match support_foot(p.stance) {
                Some(f) => {
                    if self.robot_stance != Stance::DS || input.landing_pending {
                        break;
                    }
                    // A predicted lift goes ahead on its time (the prediction is trusted:
                    // the human lifts `predicted_lift_anticipation_s` later).
                    let unconfirmed = p.human_t_s.is_none();
                    let human_t = match (p.human_t_s, p.predicted) {
                        (Some(h), _) => h,
                        (None, true) => p.t_s + self.params.predicted_lift_anticipation_s,
                        (None, false) => break,
                    };
                    let com = self.current_com();
                    let model = self.model();
                    // The capture-point conditions hold lifts planned from a prediction
                    // (revised within the last few tenths of a second, so the CoM can still
                    // be in transit); a replayed lift (direct mode) was previewed a preview
                    // length ahead.
                    let capture = p.predicted;
                    let zmp = if capture && self.params.lift_capture_point {
                        let w = model.omega_rad_s();
                        Vec2::new(
                            com[0].pos_m + com[0].vel_m_s / w,
                            com[1].pos_m + com[1].vel_m_s / w,
                        )
                    } else {
                        Vec2::new(model.zmp_m(&com[0]), model.zmp_m(&com[1]))
                    };
                    let w = match f {
                        Foot::Left => wl,
                        Foot::Right => wr,
                    };
                    if let (true, Some(loaded)) = (
                        self.params.lift_requires_loaded_support,
                        input.support_loaded,
                    ) {
                        if !loaded.get(f.index()).copied().unwrap_or(false) {
                            break;
                        }
                    }
                    let sole = SupportPolygon::hull(&self.sole.corners_in_world(f, w))?;
                    if sole.signed_distance_m(zmp) < self.params.lift_margin_m {
                        break;
                    }
                    // The first lift after a reference switch was not previewed: it waits
                    // for the weight to be over the new support foot.
                    if self.last_lift_t_s < self.switched_at_t_s {
                        let c = Vec2::new(com[0].pos_m, com[1].pos_m);
                        if sole.signed_distance_m(c) < -self.params.switch_lift_com_outside_m {
                            break;
                        }
                    }
                    if let (true, Some(cp)) = (
                        capture && self.params.lift_measured_capture_point,
                        input.capture_point_measured_in_world,
                    ) {
                        if sole.signed_distance_m(cp) < self.params.lift_measured_capture_margin_m {
                            break;
                        }
                    }
                    let delay = t - human_t;
                    self.current_delay_s = delay.max(0.0);
                    self.last_lift_t_s = t;
                    // The replayed touchdown keeps the human's single-support duration
                    // (direct mode); with prediction the robot lands with the human; either way
                    // the swing lasts at least `min_single_support_s` (a human step of the
                    // stance estimate can be shorter than a NAO foot can swing).
                    let delayed_plan = self.params.delayed_reference;
                    let min_ss = self.params.min_single_support_s;
                    if let Some(next) = self.queue.as_mut_slice().get_mut(1) {
                        if next.stance == Stance::DS {
                            next.t_s = match next.human_t_s {
                                Some(h_td) if delayed_plan => next.t_s.max(h_td + delay),
                                _ => next.t_s,
                            }
                            .max(t + min_ss);
                        }
                    }
                    self.respace_from(2);
                    lift = Some(LiftEvent {
                        support: f,
                        human_t_s: human_t,
                        robot_t_s: t,
                        delay_s: delay,
                        predicted: p.predicted,
                    });
                    self.robot_stance = p.stance;
                    self.step_unconfirmed = unconfirmed;
                    self.last_support = Some(f);
                    let g = match f {
                        Foot::Left => ground[0],
                        Foot::Right => ground[1],
                    };
                    new_height = self.new_com_height(g);
                }
                None => {
                    self.robot_stance = Stance::DS;
                    self.last_touchdown_t_s = t;
                    new_height = self.new_com_height(0.5 * (ground[0] + ground[1]));
                }
            }
            self.queue.pop_front();
            self.respace_from(0);
        }

        Ok((lift, new_height))
    }
}
