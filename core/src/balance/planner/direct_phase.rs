//! The direct phase of the stance planner: in double support with no lift planned within
//! the preview window, the CoM follows the double-support target through a critically damped
//! third-order filter, its ZMP kept within the region between the two soles (source paper
//! §3.3: SS→DS is imitated directly).

use super::{third_order_jerk, Footing, PhaseCom, PlannerError, PlannerPhase, StancePlanner};
use crate::balance::preview::Axis;
use crate::spatial::Vec2;

impl StancePlanner {
    /// Step 4 of a tick in the direct phase (taking the CoM over from the preview controller
    /// when it comes from there); `new_height` is the cart-table height a stance change of
    /// this tick asked for.
    pub(super) fn direct_phase(
        &mut self,
        footing: &Footing,
        new_height: Option<f64>,
    ) -> Result<PhaseCom, PlannerError> {
        let [centre_l, centre_r] = footing.centre;
        let ds_target = footing.ds_target;
        let w_direct = self.direct_bandwidth_rad_s();
        let mut gains_recomputed = false;
        self.last_support = None;
        if self.phase == PlannerPhase::Preview {
            self.direct = [
                self.preview.state(Axis::X).com,
                self.preview.state(Axis::Y).com,
            ];
            self.phase = PlannerPhase::Direct;
        }
        let zmp_ref_in_world = ds_target;
        if let Some(z) = new_height {
            let mut p = *self.preview.params();
            p.com_height_m = z;
            gains_recomputed = self.preview.set_params(&p)?;
        }
        let model = *self.model();
        // The direct filter may not ask for a ZMP outside the double-support region: its
        // acceleration is limited so that `c - (z_c/g) c''` stays within the box spanned
        // by the two sole centres, widened by `direct_zmp_extent_m`.
        let w = self.params.direct_zmp_extent_m;
        let bounds = [
            (
                centre_l.x.min(centre_r.x) - w,
                centre_l.x.max(centre_r.x) + w,
            ),
            (
                centre_l.y.min(centre_r.y) - w,
                centre_l.y.max(centre_r.y) + w,
            ),
        ];
        let k = model.zc_over_g_s2();
        for ((axis, goal), (lo, hi)) in self
            .direct
            .iter_mut()
            .zip([ds_target.x, ds_target.y])
            .zip(bounds)
        {
            let j = third_order_jerk(axis, goal, w_direct);
            let mut next = model.step(axis, j);
            let zmp = next.pos_m - k * next.acc_m_s2;
            let limited = zmp.clamp(lo, hi);
            if limited != zmp && k > 0.0 {
                next.acc_m_s2 = (next.pos_m - limited) / k;
            }
            *axis = next;
        }
        let c = self.direct;
        Ok(PhaseCom {
            com: c,
            zmp_xy: Vec2::new(model.zmp_m(&c[0]), model.zmp_m(&c[1])),
            zmp_ref_in_world,
            gains_recomputed,
        })
    }
}
