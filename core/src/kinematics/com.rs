//! Whole-body centre of mass and its 3 x n Jacobian.
//!
//! The CoM is `Σ m_i c_i / Σ m_i` over every link with mass, the root link included.
//! Subtree mass moments `S_k = Σ_{i below k} m_i c_i` are accumulated in one backward
//! pass; a revolute joint `j` (child link `k`, point `p_j`, world axis `a_j`) then moves
//! the CoM at `a_j × (S_k - M_k p_j) / M`. With a non-root base held fixed, each joint on
//! the path root→base contributes `-a_j × (c - p_j)` (a prismatic one `-a_j`), as for the
//! frame Jacobians.

use super::fk::KinematicsScratch;
use super::jacobian::ComJacobian;
use super::model::RobotModel;
use super::KinematicsError;
use crate::spatial::Vec3;

impl RobotModel {
    /// Centre of mass in the world at the last forward kinematics, m.
    pub fn center_of_mass(&self, scratch: &mut KinematicsScratch) -> Result<Vec3, KinematicsError> {
        scratch.check(self)?;
        if scratch.com_valid {
            return Ok(scratch.com_in_world);
        }
        let total = self.total_mass_kg();
        if total <= 0.0 {
            return Err(KinematicsError::ZeroMass);
        }
        for ((m, w), (mass, frame)) in scratch
            .moment
            .iter_mut()
            .zip(&scratch.world_from_frame)
            .zip(self.frame_mass.iter().zip(self.frames()))
        {
            *m = if *mass > 0.0 {
                (w * nalgebra::Point3::from(frame.inertial.com_in_link)).coords * *mass
            } else {
                Vec3::zeros()
            };
        }
        for step in self.steps.iter().rev() {
            let Some(child) = scratch.moment.get(step.frame).copied() else {
                continue;
            };
            if let Some(p) = scratch.moment.get_mut(step.parent) {
                *p += child;
            }
        }
        let com = scratch.moment.first().copied().unwrap_or_else(Vec3::zeros) / total;
        scratch.com_in_world = com;
        scratch.com_valid = true;
        Ok(com)
    }

    /// Centre-of-mass Jacobian (3 x n) at the last forward kinematics into `out`.
    pub fn com_jacobian(
        &self,
        scratch: &mut KinematicsScratch,
        out: &mut ComJacobian,
    ) -> Result<(), KinematicsError> {
        let com = self.center_of_mass(scratch)?;
        super::joints::check_len("CoM Jacobian columns", self.dof(), out.ncols())?;
        out.fill(0.0);
        let inv_total = 1.0 / self.total_mass_kg();
        for jj in &self.jac_joints {
            let (Some(w), Some(s), Some(fr)) = (
                scratch.world_from_frame.get(jj.child),
                scratch.moment.get(jj.child),
                self.frames().get(jj.child),
            ) else {
                continue;
            };
            if jj.index >= out.ncols() || fr.subtree_mass_kg <= 0.0 {
                continue;
            }
            let a = w.rotation * jj.axis_in_child;
            let v = if jj.prismatic {
                a * fr.subtree_mass_kg
            } else {
                a.cross(&(s - w.translation.vector * fr.subtree_mass_kg))
            };
            let mut col = out.column_mut(jj.index);
            col += v * (jj.multiplier * inv_total);
        }
        let mut f = scratch.base.frame.0;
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
                    let a = w.rotation * jj.axis_in_child;
                    let v = if jj.prismatic {
                        a
                    } else {
                        a.cross(&(com - w.translation.vector))
                    };
                    let mut col = out.column_mut(jj.index);
                    col -= v * jj.multiplier;
                }
            }
            match self.frames().get(f).and_then(|fr| fr.parent) {
                Some(parent) => f = parent.0,
                None => break,
            }
        }
        Ok(())
    }
}
