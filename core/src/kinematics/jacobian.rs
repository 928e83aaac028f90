//! Frame Jacobians, 6 x n, world-aligned at the frame origin (Pinocchio
//! `LOCAL_WORLD_ALIGNED`): rows 0-2 the linear velocity of the frame origin, rows 3-5 the
//! angular velocity, both in world axes; one column per independent joint (mimic joints
//! folded in with their multipliers).
//!
//! With the base frame `b` of the last forward kinematics held fixed in the world, a
//! joint `j` on the path root→f contributes `+[a_j × (p_f - p_j); a_j]`, one on the path
//! root→b contributes the negative of the same column (both evaluated at `p_f`); joints
//! common to both paths cancel exactly. With the root as base this is the usual
//! fixed-base Jacobian.

use nalgebra as na;

use super::fk::KinematicsScratch;
use super::model::{FrameId, RobotModel};
use super::KinematicsError;
use crate::spatial::Vec3;

/// A 6 x n frame Jacobian (linear rows first).
pub type FrameJacobian = na::Matrix6xX<f64>;
/// A 3 x n centre-of-mass Jacobian.
pub type ComJacobian = na::Matrix3xX<f64>;

impl RobotModel {
    /// A zero frame Jacobian of the right size.
    pub fn new_frame_jacobian(&self) -> FrameJacobian {
        FrameJacobian::zeros(self.dof())
    }

    /// A zero centre-of-mass Jacobian of the right size.
    pub fn new_com_jacobian(&self) -> ComJacobian {
        ComJacobian::zeros(self.dof())
    }

    /// Jacobian of `frame` at the last forward kinematics (base held fixed) into `out`.
    pub fn frame_jacobian(
        &self,
        scratch: &KinematicsScratch,
        frame: FrameId,
        out: &mut FrameJacobian,
    ) -> Result<(), KinematicsError> {
        scratch.check(self)?;
        super::joints::check_len("frame Jacobian columns", self.dof(), out.ncols())?;
        let p = scratch.position_in_world(frame)?;
        out.fill(0.0);
        self.accumulate_path(scratch, frame.0, &p, 1.0, out);
        let b = scratch.base.frame.0;
        if b != 0 {
            self.accumulate_path(scratch, b, &p, -1.0, out);
        }
        Ok(())
    }

    /// Adds `sign * [a × (p - p_j); a]` for every movable joint above `frame`.
    fn accumulate_path(
        &self,
        scratch: &KinematicsScratch,
        frame: usize,
        p: &Vec3,
        sign: f64,
        out: &mut FrameJacobian,
    ) {
        let mut f = frame;
        while f != 0 {
            if let Some(jj) = self
                .frame_jac_joint
                .get(f)
                .copied()
                .flatten()
                .and_then(|k| self.jac_joints.get(k))
            {
                if let (Some(w), true) = (
                    scratch.world_from_frame.get(jj.child),
                    jj.index < out.ncols(),
                ) {
                    let a = jj.axis_dir.in_world(w.rotation.matrix());
                    let k = sign * jj.multiplier;
                    let mut col = out.column_mut(jj.index);
                    if jj.prismatic {
                        col[0] += k * a.x;
                        col[1] += k * a.y;
                        col[2] += k * a.z;
                    } else {
                        let v = a.cross(&(p - w.translation.vector));
                        col[0] += k * v.x;
                        col[1] += k * v.y;
                        col[2] += k * v.z;
                        col[3] += k * a.x;
                        col[4] += k * a.y;
                        col[5] += k * a.z;
                    }
                }
            }
            match self.frames().get(f).and_then(|fr| fr.parent) {
                Some(parent) => f = parent.0,
                None => break,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{Base, JointVec};
    use crate::spatial::{Iso3, Quat};

    /// Deterministic configurations inside the limits (infinite limits read as ±1).
    pub(crate) fn configs(model: &RobotModel, count: usize, seed: u64) -> Vec<JointVec> {
        let mut state = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let mut next = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64) / ((1u64 << 53) as f64)
        };
        (0..count)
            .map(|_| {
                let mut q = JointVec::zeros(model);
                for i in 0..model.dof() {
                    let lo = model.position_min().get(i).unwrap().max(-1.0);
                    let hi = model.position_max().get(i).unwrap().min(1.0);
                    q.set(i, lo + (hi - lo) * next()).unwrap();
                }
                q
            })
            .collect()
    }

    fn rot_log(r: &nalgebra::Rotation3<f64>) -> Vec3 {
        Quat::from_rotation_matrix(r).scaled_axis()
    }

    /// Central differences of frame placements and the CoM against the analytic Jacobians.
    fn check_fd(model: &RobotModel, base_frame: &str, frames: &[&str]) {
        let base = Base::new(
            model.frame_id(base_frame).unwrap(),
            Iso3::new(Vec3::new(0.1, -0.2, 0.05), Vec3::new(0.1, 0.2, -0.3)),
        );
        let mut s = KinematicsScratch::new(model);
        let mut sp = KinematicsScratch::new(model);
        let mut sm = KinematicsScratch::new(model);
        let mut jf = model.new_frame_jacobian();
        let mut jc = model.new_com_jacobian();
        let h = 1e-6;
        for q in configs(model, 4, 7) {
            model.forward_kinematics(&q, &base, &mut s).unwrap();
            model.com_jacobian(&mut s, &mut jc).unwrap();
            for k in 0..model.dof() {
                let mut qp = q.clone();
                let mut qm = q.clone();
                qp.set(k, q.get(k).unwrap() + h).unwrap();
                qm.set(k, q.get(k).unwrap() - h).unwrap();
                model.forward_kinematics(&qp, &base, &mut sp).unwrap();
                model.forward_kinematics(&qm, &base, &mut sm).unwrap();
                let cp = model.center_of_mass(&mut sp).unwrap();
                let cm = model.center_of_mass(&mut sm).unwrap();
                let fd = (cp - cm) / (2.0 * h);
                for r in 0..3 {
                    assert!(
                        (fd[r] - jc[(r, k)]).abs() < 1e-8,
                        "CoM J ({r},{k}) base {base_frame}: {} vs {}",
                        fd[r],
                        jc[(r, k)]
                    );
                }
                for f in frames {
                    let id = model.frame_id(f).unwrap();
                    model.frame_jacobian(&s, id, &mut jf).unwrap();
                    let pp = sp.placement(id).unwrap();
                    let pm = sm.placement(id).unwrap();
                    let v = (pp.translation.vector - pm.translation.vector) / (2.0 * h);
                    let w = rot_log(&(pp.rotation * pm.rotation.inverse())) / (2.0 * h);
                    for r in 0..3 {
                        assert!(
                            (v[r] - jf[(r, k)]).abs() < 1e-8,
                            "{f} lin ({r},{k}) base {base_frame}: {} vs {}",
                            v[r],
                            jf[(r, k)]
                        );
                        assert!(
                            (w[r] - jf[(3 + r, k)]).abs() < 1e-8,
                            "{f} ang ({r},{k}) base {base_frame}: {} vs {}",
                            w[r],
                            jf[(3 + r, k)]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn nao_jacobians_match_finite_differences_torso_base() {
        let m = RobotModel::nao_v50().unwrap();
        check_fd(
            &m,
            "torso",
            &[
                "l_sole",
                "r_sole",
                "l_gripper",
                "r_gripper",
                "Head",
                "LFinger13_link",
                "torso",
            ],
        );
    }

    #[test]
    fn nao_jacobians_match_finite_differences_sole_base() {
        let m = RobotModel::nao_v50().unwrap();
        check_fd(
            &m,
            "l_sole",
            &["l_sole", "r_sole", "torso", "r_gripper", "Head"],
        );
        check_fd(&m, "r_sole", &["l_sole", "torso"]);
    }

    #[test]
    fn op3_jacobians_match_finite_differences() {
        let m = RobotModel::robotis_op3().unwrap();
        check_fd(
            &m,
            "body_link",
            &["l_ank_roll_link", "r_el_link", "cam_link"],
        );
        check_fd(
            &m,
            "r_ank_roll_link",
            &["l_ank_roll_link", "head_tilt_link"],
        );
    }

    #[test]
    fn base_frame_lands_on_world_from_base_and_relative_placements_agree() {
        let m = RobotModel::nao_v50().unwrap();
        let sole = m.frame_id("l_sole").unwrap();
        let torso = m.frame_id("torso").unwrap();
        let world_from_sole = Iso3::new(Vec3::new(0.3, 0.1, 0.0), Vec3::new(0.0, 0.0, 0.7));
        let mut a = KinematicsScratch::new(&m);
        let mut b = KinematicsScratch::new(&m);
        for q in configs(&m, 3, 1) {
            m.forward_kinematics_fixed(&q, &mut a).unwrap();
            m.forward_kinematics(&q, &Base::new(sole, world_from_sole), &mut b)
                .unwrap();
            let got = b.world_from_frame(sole).unwrap();
            assert!((got.translation.vector - world_from_sole.translation.vector).norm() < 1e-14);
            assert!(got.rotation.angle_to(&world_from_sole.rotation) < 1e-12);
            // sole_from_torso is the same whichever frame is the base.
            let ra =
                a.world_from_frame(sole).unwrap().inverse() * a.world_from_frame(torso).unwrap();
            let rb =
                b.world_from_frame(sole).unwrap().inverse() * b.world_from_frame(torso).unwrap();
            assert!((ra.translation.vector - rb.translation.vector).norm() < 1e-14);
            assert!(ra.rotation.angle_to(&rb.rotation) < 1e-12);
            // The base frame's own Jacobian is zero.
            let mut j = m.new_frame_jacobian();
            m.frame_jacobian(&b, sole, &mut j).unwrap();
            assert_eq!(j.amax(), 0.0);
        }
    }

    #[test]
    fn mimic_columns_are_folded() {
        let m = RobotModel::nao_v50().unwrap();
        let mut s = KinematicsScratch::new(&m);
        let q = configs(&m, 1, 3).remove(0);
        m.forward_kinematics_fixed(&q, &mut s).unwrap();
        let mut j = m.new_frame_jacobian();
        // r_sole moves with LHipYawPitch through the RHipYawPitch mimic.
        m.frame_jacobian(&s, m.frame_id("r_sole").unwrap(), &mut j)
            .unwrap();
        let hyp = m.joint_index("LHipYawPitch").unwrap();
        assert!(j.column(hyp).norm() > 0.01);
        // Finger links move with LHand.
        m.frame_jacobian(&s, m.frame_id("LFinger13_link").unwrap(), &mut j)
            .unwrap();
        assert!(j.column(m.joint_index("LHand").unwrap()).norm() > 0.01);
    }

    #[test]
    fn misuse_is_an_error() {
        let m = RobotModel::nao_v50().unwrap();
        let op3 = RobotModel::robotis_op3().unwrap();
        let mut s = KinematicsScratch::new(&m);
        let mut j = m.new_frame_jacobian();
        let sole = m.frame_id("l_sole").unwrap();
        assert!(matches!(
            m.frame_jacobian(&s, sole, &mut j),
            Err(KinematicsError::StaleScratch { .. })
        ));
        let short = JointVec::zeros(&op3);
        assert!(matches!(
            m.forward_kinematics_fixed(&short, &mut s),
            Err(KinematicsError::LengthMismatch { .. })
        ));
        let mut nan = JointVec::zeros(&m);
        nan.set(0, f64::NAN).unwrap();
        assert!(matches!(
            m.forward_kinematics_fixed(&nan, &mut s),
            Err(KinematicsError::NonFiniteInput { .. })
        ));
        let mut s_op3 = KinematicsScratch::new(&op3);
        assert!(matches!(
            m.forward_kinematics_fixed(&JointVec::zeros(&m), &mut s_op3),
            Err(KinematicsError::StaleScratch { .. })
        ));
        m.forward_kinematics_fixed(&JointVec::zeros(&m), &mut s)
            .unwrap();
        let mut wrong = FrameJacobian::zeros(3);
        assert!(matches!(
            m.frame_jacobian(&s, sole, &mut wrong),
            Err(KinematicsError::LengthMismatch { .. })
        ));
        assert!(matches!(
            m.frame_jacobian(&s, FrameId(10_000), &mut j),
            Err(KinematicsError::FrameOutOfRange { .. })
        ));
        assert!(JointVec::from_slice(&m, &[0.0; 3]).is_err());
        assert!(JointVec::from_named(&m, [("Nope", 1.0)]).is_err());
        let q = JointVec::from_named(&m, [("LKneePitch", 0.5)]).unwrap();
        assert_eq!(q.get_by_name(&m, "LKneePitch").unwrap(), 0.5);
        assert_eq!(q.get(m.joint_index("LKneePitch").unwrap()), Some(0.5));
    }
}
