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
        // m (R c + t) = R (m c) + m t per link with mass, then summed over the subtrees
        // that have mass.
        scratch.moment.iter_mut().for_each(|m| *m = Vec3::zeros());
        for &(f, mass, ref mc) in &self.mass_frames {
            if let (Some(m), Some(w)) = (scratch.moment.get_mut(f), scratch.world_from_frame.get(f))
            {
                *m = w.rotation * mc + w.translation.vector * mass;
            }
        }
        for &(frame, parent) in self.mass_links.iter().rev() {
            // Children come after their parents.
            let Some((before, after)) = scratch.moment.split_at_mut_checked(frame) else {
                continue;
            };
            if let (Some(p), Some(c)) = (before.get_mut(parent), after.first()) {
                *p += *c;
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
            let (Some(w), Some(s)) = (
                scratch.world_from_frame.get(jj.child),
                scratch.moment.get(jj.child),
            ) else {
                continue;
            };
            let mass = jj.subtree_mass_kg;
            if jj.index >= out.ncols() || mass <= 0.0 {
                continue;
            }
            let a = jj.axis_dir.in_world(w.rotation.matrix());
            let v = if jj.prismatic {
                a * mass
            } else {
                a.cross(&(s - w.translation.vector * mass))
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
                    let a = jj.axis_dir.in_world(w.rotation.matrix());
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
