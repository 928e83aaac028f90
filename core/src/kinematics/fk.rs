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
    pub(crate) angles: Vec<f64>,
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
            angles: vec![0.0; model.slots.len()],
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
        for (angle, slot) in scratch.angles.iter_mut().zip(&self.slots) {
            *angle = slot.multiplier * qs.get(slot.index).copied().unwrap_or(0.0) + slot.offset;
        }
        sin_cos_of(&scratch.angles, &mut scratch.sin_cos);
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
            // Parents come first (topological order).
            let Some((before, after)) = world.split_at_mut_checked(step.frame) else {
                continue;
            };
            let (Some(parent), Some(child)) = (before.get(step.parent), after.first_mut()) else {
                continue;
            };
            apply_step_into(parent, step, &scratch.sin_cos, qs, child);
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
    let mut out = IsoMat3::identity();
    apply_step_into(parent, step, sin_cos, q, &mut out);
    out
}

/// [`apply_step`] written into `out`.
#[inline]
fn apply_step_into(
    parent: &IsoMat3,
    step: &FkStep,
    sin_cos: &[(f64, f64)],
    q: &[f64],
    out: &mut IsoMat3,
) {
    let pr = parent.rotation.matrix();
    let t = if step.origin_trans_zero {
        parent.translation.vector
    } else {
        parent.translation.vector + pr * step.origin_trans
    };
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
    out.translation.vector = t;
    out.rotation = na::Rotation3::from_matrix_unchecked(r);
}

/// `sc[i] = (sin a, cos a)` of `a = angles[i]`, to within an ulp or two of `f64::sin_cos`:
/// the fdlibm kernels on `[-π/4, π/4]` after a Cody-Waite reduction by π/2 (the
/// first-order reduction is accurate to ~1e-16 absolute for |a| < 1e5; larger angles
/// take `f64::sin_cos`). Branch-free over the batch, so it vectorises.
pub(crate) fn sin_cos_of(angles: &[f64], sc: &mut [(f64, f64)]) {
    const TOINT: f64 = 1.5 / f64::EPSILON;
    const INV_PIO2: f64 = std::f64::consts::FRAC_2_PI;
    const PIO2_HI: f64 = 1.570_796_326_734_125_6;
    const PIO2_LO: f64 = 6.077_100_506_506_192e-11;
    for (v, &x) in sc.iter_mut().zip(angles) {
        let f = (x * INV_PIO2 + TOINT) - TOINT;
        let y = (x - f * PIO2_HI) - f * PIO2_LO;
        let (s, c) = (kernel_sin(y), kernel_cos(y));
        let n = f as i64;
        let odd = n & 1 != 0;
        let (s, c) = if odd { (c, -s) } else { (s, c) };
        let sign = 1.0 - (n & 2) as f64;
        *v = (s * sign, c * sign);
    }
    for (v, &x) in sc.iter_mut().zip(angles) {
        if x.is_nan() || x.abs() >= 1.0e5 {
            *v = x.sin_cos();
        }
    }
}

/// sin on [-π/4, π/4] (fdlibm `__kernel_sin`, tail 0).
#[inline]
fn kernel_sin(x: f64) -> f64 {
    const S1: f64 = -1.666_666_666_666_663_2e-1;
    const S2: f64 = 8.333_333_333_322_49e-3;
    const S3: f64 = -1.984_126_982_985_795e-4;
    const S4: f64 = 2.755_731_370_707_006_8e-6;
    const S5: f64 = -2.505_076_025_340_686_3e-8;
    const S6: f64 = 1.589_690_995_211_55e-10;
    let z = x * x;
    let w = z * z;
    let r = S2 + z * (S3 + z * S4) + z * w * (S5 + z * S6);
    x + z * x * (S1 + z * r)
}

/// cos on [-π/4, π/4] (fdlibm `__kernel_cos`, tail 0).
#[inline]
#[allow(
    clippy::excessive_precision,
    reason = "fdlibm's coefficients, written as published"
)]
fn kernel_cos(x: f64) -> f64 {
    const C1: f64 = 4.166_666_666_666_660_2e-2;
    const C2: f64 = -1.388_888_888_887_411e-3;
    const C3: f64 = 2.480_158_728_947_673e-5;
    const C4: f64 = -2.755_731_435_139_066_3e-7;
    const C5: f64 = 2.087_572_321_298_175e-9;
    const C6: f64 = -1.135_964_755_778_819_5e-11;
    let z = x * x;
    let w = z * z;
    let r = z * (C1 + z * (C2 + z * C3)) + w * w * (C4 + z * (C5 + z * C6));
    let hz = 0.5 * z;
    let w = 1.0 - hz;
    w + (((1.0 - w) - hz) + z * r)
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
