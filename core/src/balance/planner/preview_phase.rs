//! The preview phase of the stance planner: while the robot stands on one foot, or a lift
//! is planned within the preview window, the ZMP reference window is filled from the planned
//! robot stance changes and the CoM comes from the preview controller (source paper §3.3).

use super::{
    support_foot, Footing, PhaseCom, PlannerError, PlannerInput, PlannerPhase, StancePlanner, EPS_S,
};
use crate::balance::preview::Axis;
use crate::balance::{Foot, Stance};
use crate::spatial::{Iso3, Vec2, Vec3};

impl StancePlanner {
    /// Step 4 of a tick in the preview phase: fills the reference window (the double-support
    /// target, the support sole's ZMP point, the footholds of feet that have landed within
    /// the window) and steps the preview controller over it; `new_height` is the cart-table
    /// height a stance change of this tick asked for.
    pub(super) fn preview_phase(
        &mut self,
        input: &PlannerInput<'_>,
        footing: &Footing,
        new_height: Option<f64>,
    ) -> Result<PhaseCom, PlannerError> {
        let t = input.t_s;
        let (wl, wr) = (&input.world_from_left_foot, &input.world_from_right_foot);
        let (ds_live, ds_target, delayed) = (footing.ds_live, footing.ds_target, footing.delayed);
        let hist_len = self.history.len().max(1);
        // In double support after a single support the ZMP stays on the last support sole
        // until the next step (any point of the polygon will do, and the plan then does not
        // change at a touchdown); otherwise it is the DS target.
        let last_support = self.last_support;
        let history = &self.history;
        let head = self.history_head;
        // The DS target at future sample `k` of the preview window.
        let ds_at = |k: usize| -> Vec2 {
            if delayed {
                let back = hist_len.saturating_sub(1).saturating_sub(k);
                history
                    .get((head + hist_len - back) % hist_len)
                    .copied()
                    .unwrap_or(ds_live)
            } else {
                ds_live
            }
        };
        // Single-support ZMP point of a foot at `w`: the sole centre moved inwards/forwards.
        let (inward, forward) = (
            self.params.single_support_zmp_inward_m,
            self.params.single_support_zmp_forward_m,
        );
        let sole = self.sole;
        let ss_point = move |f: Foot, w: &Iso3| {
            let side = match f {
                Foot::Left => -1.0,
                Foot::Right => 1.0,
            };
            let d = w.rotation * Vec3::new(forward, side * inward, 0.0);
            sole.centre_in_world(f, w) + Vec2::new(d.x, d.y)
        };
        let (ss_l, ss_r) = (ss_point(Foot::Left, wl), ss_point(Foot::Right, wr));
        let hold = [
            input.footholds[0].map_or(ss_l, |w| ss_point(Foot::Left, &w)),
            input.footholds[1].map_or(ss_r, |w| ss_point(Foot::Right, &w)),
        ];
        // `landed[f]`: foot f has finished a swing earlier in the window (it stands at its
        // foothold from then on).
        let value_of = |s: Stance, after: Option<Foot>, k: usize, landed: [bool; 2]| {
            let centre = |f: Foot| match f {
                Foot::Left if landed[0] => hold[0],
                Foot::Left => ss_l,
                Foot::Right if landed[1] => hold[1],
                Foot::Right => ss_r,
            };
            match s {
                Stance::DS => match after {
                    Some(f) => centre(f),
                    None => ds_at(k),
                },
                Stance::LS => centre(Foot::Left),
                Stance::RS => centre(Foot::Right),
            }
        };
        let mut gains_recomputed = false;
        let dt = self.dt_s();
        let mut stance = self.robot_stance;
        let mut after = last_support;
        let mut next = 0usize;
        let plan = self.queue.as_slice();
        let len = self.ring.len();
        let mut replanned = false;
        let mut landed = [false; 2];
        for k in 0..len {
            let tau = t + k as f64 * dt;
            while let Some(p) = plan.get(next) {
                if self.switch_time(p) <= tau + EPS_S {
                    if let Some(f) = crate::balance::swing_foot(stance) {
                        let i = f.index();
                        if let Some(l) = landed.get_mut(i) {
                            *l = true;
                        }
                    }
                    stance = p.stance;
                    after = support_foot(p.stance).or(after);
                    next += 1;
                } else {
                    break;
                }
            }
            let v = value_of(stance, after, k, landed);
            // The previous tick's window, one sample on, is still intact at k + 1.
            if let Some(old) = self.ring.get((k + 1).min(len - 1)) {
                replanned |= (old - v).amax() > self.params.replan_threshold_m;
            }
            self.ring.set(k, v);
        }
        if let Some(z) = new_height {
            let mut p = *self.preview.params();
            p.com_height_m = z;
            gains_recomputed = self.preview.set_params(&p)?;
        }
        // Bumpless start of preview control, and after a gain change.
        if self.phase == PlannerPhase::Direct {
            self.preview
                .reset_from_ring(self.direct[0], self.direct[1], &self.ring);
            self.phase = PlannerPhase::Preview;
        } else if gains_recomputed || replanned {
            let (x, y) = (
                self.preview.state(Axis::X).com,
                self.preview.state(Axis::Y).com,
            );
            self.preview.reset_from_ring(x, y, &self.ring);
        }
        let zmp_ref_in_world = self.ring.get(0).unwrap_or(ds_target);
        let [sx, sy] = self.preview.step_ring(&self.ring)?;
        Ok(PhaseCom {
            com: [sx.com, sy.com],
            zmp_xy: Vec2::new(sx.zmp_m, sy.zmp_m),
            zmp_ref_in_world,
            gains_recomputed,
        })
    }
}
