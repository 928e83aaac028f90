//! Forward kinematics of every frame into a preallocated [`KinematicsScratch`].
//!
//! A [`Base`] names the frame held fixed in the world and its placement `world_from_base`:
//! the root link (NAO torso) for a fixed-base view, or a sole for a support foot. With a
//! non-root base, the root placement is found from the chain between the base and the
//! root, so the base frame lands exactly on `world_from_base` (up to rounding).
//! Placements are `world_from_frame`, stored as rotation-matrix isometries
//! (`IsometryMatrix3`) for speed; [`KinematicsScratch::world_from_frame`] gives the
//! quaternion form ([`Iso3`]).

use nalgebra as na;

use super::model::{AxisDir, FkStep, FrameId, Motion, RobotModel};
use super::{JointVec, KinematicsError};
use crate::spatial::{Iso3, Vec3};

/// Rigid transform with a rotation matrix (fast to compose).
pub type IsoMat3 = na::IsometryMatrix3<f64>;

/// The frame held fixed in the world, and where.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Base {
    /// Frame held fixed.
    pub frame: FrameId,
    /// Its placement in the world.
    pub world_from_base: Iso3,
}

impl Base {
    /// The root link at the world origin (the oracle's convention).
    pub fn fixed_root() -> Self {
        Self {
            frame: FrameId(0),
            world_from_base: Iso3::identity(),
        }
    }

    /// Frame `frame` held at `world_from_base`.
    pub fn new(frame: FrameId, world_from_base: Iso3) -> Self {
        Self {
            frame,
            world_from_base,
        }
    }
}

impl Default for Base {
    fn default() -> Self {
        Self::fixed_root()
    }
}

/// Buffers for forward kinematics, centre of mass and Jacobians of one model.
/// Made once ([`KinematicsScratch::new`]); the per-tick calls never allocate.
#[derive(Debug, Clone)]
pub struct KinematicsScratch {
    pub(crate) dof: usize,
    pub(crate) sin_cos: Vec<(f64, f64)>,
    pub(crate) world_from_frame: Vec<IsoMat3>,
    pub(crate) moment: Vec<Vec3>,
    pub(crate) com_in_world: Vec3,
    pub(crate) base: Base,
    pub(crate) fk_valid: bool,
    pub(crate) com_valid: bool,
}

impl KinematicsScratch {
    /// Buffers sized for `model`.
    pub fn new(model: &RobotModel) -> Self {
        let n = model.frame_count();
        Self {
            dof: model.dof(),
            sin_cos: vec![(0.0, 1.0); model.slots.len()],
            world_from_frame: vec![IsoMat3::identity(); n],
            moment: vec![Vec3::zeros(); n],
            com_in_world: Vec3::zeros(),
            base: Base::fixed_root(),
            fk_valid: false,
            com_valid: false,
        }
    }

    pub(crate) fn check(&self, model: &RobotModel) -> Result<(), KinematicsError> {
        if self.world_from_frame.len() != model.frame_count()
            || self.dof != model.dof()
            || self.sin_cos.len() != model.slots.len()
        {
            return Err(KinematicsError::StaleScratch {
                message: "made for another model",
            });
        }
        if !self.fk_valid {
            return Err(KinematicsError::StaleScratch {
                message: "forward kinematics has not run",
            });
        }
        Ok(())
    }

    /// The base used by the last forward kinematics.
    pub fn base(&self) -> &Base {
        &self.base
    }

    /// All placements (`world_from_frame`), indexed by [`FrameId::index`].
    pub fn placements(&self) -> &[IsoMat3] {
        &self.world_from_frame
    }

    /// Placement of a frame, rotation-matrix form.
    pub fn placement(&self, frame: FrameId) -> Result<&IsoMat3, KinematicsError> {
        if !self.fk_valid {
            return Err(KinematicsError::StaleScratch {
                message: "forward kinematics has not run",
            });
        }
        self.world_from_frame
            .get(frame.0)
            .ok_or(KinematicsError::FrameOutOfRange {
                index: frame.0,
                count: self.world_from_frame.len(),
            })
    }

    /// Placement of a frame, quaternion form.
    pub fn world_from_frame(&self, frame: FrameId) -> Result<Iso3, KinematicsError> {
        let p = self.placement(frame)?;
        Ok(Iso3::from_parts(
            p.translation,
            na::UnitQuaternion::from_rotation_matrix(&p.rotation),
        ))
    }

    /// Origin of a frame in the world, m.
    pub fn position_in_world(&self, frame: FrameId) -> Result<Vec3, KinematicsError> {
        Ok(self.placement(frame)?.translation.vector)
    }

    /// Rotation `world_from_frame` as a matrix.
    pub fn rotation_in_world(
        &self,
        frame: FrameId,
    ) -> Result<&na::Rotation3<f64>, KinematicsError> {
        Ok(&self.placement(frame)?.rotation)
    }
}

impl RobotModel {
    /// Forward kinematics of all frames for joint positions `q` with the given base.
    pub fn forward_kinematics(
        &self,
        q: &JointVec,
        base: &Base,
        scratch: &mut KinematicsScratch,
    ) -> Result<(), KinematicsError> {
        super::joints::check_len("joint vector", self.dof(), q.len())?;
        scratch.fk_valid = true;
        let shape = scratch.check(self);
        scratch.fk_valid = false;
        scratch.com_valid = false;
        shape?;
        if !q.is_finite() {
            return Err(KinematicsError::NonFiniteInput {
                what: "joint vector",
            });
        }
        let wb = &base.world_from_base;
        if !(wb.translation.vector.iter().all(|v| v.is_finite())
            && wb.rotation.coords.iter().all(|v| v.is_finite()))
        {
            return Err(KinematicsError::NonFiniteInput {
                what: "world_from_base",
            });
        }
        if base.frame.0 >= self.frame_count() {
            return Err(KinematicsError::FrameOutOfRange {
                index: base.frame.0,
                count: self.frame_count(),
            });
        }
        let qs = q.as_slice();
        for (sc, slot) in scratch.sin_cos.iter_mut().zip(&self.slots) {
            let a = slot.multiplier * qs.get(slot.index).copied().unwrap_or(0.0) + slot.offset;
            *sc = a.sin_cos();
        }
        let world_from_base = IsoMat3::from_parts(
            base.world_from_base.translation,
            base.world_from_base.rotation.to_rotation_matrix(),
        );
        let world_from_root = if base.frame.0 == 0 {
            world_from_base
        } else {
            // root_from_base by walking up from the base frame.
            let mut root_from_base = IsoMat3::identity();
            let mut f = base.frame.0;
            while f != 0 {
                let Some(step) = f.checked_sub(1).and_then(|s| self.steps.get(s)) else {
                    break;
                };
                root_from_base =
                    apply_step(&IsoMat3::identity(), step, &scratch.sin_cos, qs) * root_from_base;
                f = step.parent;
            }
            world_from_base * root_from_base.inverse()
        };
        let world = &mut scratch.world_from_frame;
        if let Some(r) = world.first_mut() {
            *r = world_from_root;
        }
        for step in &self.steps {
            let Some(parent) = world.get(step.parent).copied() else {
                continue;
            };
            let placed = apply_step(&parent, step, &scratch.sin_cos, qs);
            if let Some(w) = world.get_mut(step.frame) {
                *w = placed;
            }
        }
        scratch.base = *base;
        scratch.fk_valid = true;
        Ok(())
    }

    /// Forward kinematics with the root link at the world origin.
    pub fn forward_kinematics_fixed(
        &self,
        q: &JointVec,
        scratch: &mut KinematicsScratch,
    ) -> Result<(), KinematicsError> {
        self.forward_kinematics(q, &Base::fixed_root(), scratch)
    }
}

/// `world_from_child = world_from_parent * origin * motion(q)`.
#[inline]
fn apply_step(parent: &IsoMat3, step: &FkStep, sin_cos: &[(f64, f64)], q: &[f64]) -> IsoMat3 {
    let pr = parent.rotation.matrix();
    let t = parent.translation.vector + pr * step.origin_trans;
    let rj = if step.origin_rot_identity {
        *pr
    } else {
        pr * step.origin_rot
    };
    let (r, t) = match step.motion {
        Motion::Fixed => (rj, t),
        Motion::Revolute { axis, slot } => {
            let (s, c) = sin_cos.get(slot).copied().unwrap_or((0.0, 1.0));
            (rotate_columns(&rj, axis, s, c), t)
        }
        Motion::Prismatic {
            axis,
            index,
            multiplier,
            offset,
        } => {
            let d = multiplier * q.get(index).copied().unwrap_or(0.0) + offset;
            (rj, t + rj * (axis * d))
        }
    };
    IsoMat3::from_parts(
        na::Translation3::from(t),
        na::Rotation3::from_matrix_unchecked(r),
    )
}

/// `m * R_axis(angle)` with `sin(angle) = s`, `cos(angle) = c`.
#[inline]
fn rotate_columns(m: &na::Matrix3<f64>, axis: AxisDir, s: f64, c: f64) -> na::Matrix3<f64> {
    let c0 = m.column(0).into_owned();
    let c1 = m.column(1).into_owned();
    let c2 = m.column(2).into_owned();
    match axis {
        AxisDir::X(sign) => {
            let s = s * sign;
            na::Matrix3::from_columns(&[c0, c1 * c + c2 * s, c2 * c - c1 * s])
        }
        AxisDir::Y(sign) => {
            let s = s * sign;
            na::Matrix3::from_columns(&[c0 * c - c2 * s, c1, c0 * s + c2 * c])
        }
        AxisDir::Z(sign) => {
            let s = s * sign;
            na::Matrix3::from_columns(&[c0 * c + c1 * s, c1 * c - c0 * s, c2])
        }
        AxisDir::General(a) => {
            let k = 1.0 - c;
            let r = na::Matrix3::new(
                c + k * a.x * a.x,
                k * a.x * a.y - s * a.z,
                k * a.x * a.z + s * a.y,
                k * a.x * a.y + s * a.z,
                c + k * a.y * a.y,
                k * a.y * a.z - s * a.x,
                k * a.x * a.z - s * a.y,
                k * a.y * a.z + s * a.x,
                c + k * a.z * a.z,
            );
            m * r
        }
    }
}
