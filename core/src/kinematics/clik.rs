//! Closed-loop inverse kinematics (CLIK): a generic solver over weighted, prioritised
//! tasks that turns task-space targets into joint positions that never leave the robot's
//! position and velocity limits.
//!
//! # Tasks
//! A [`Task`] has a kind ([`TaskKind`]: a frame's position and/or orientation, the whole-
//! body centre of mass, or a [`RowTask`] — any block of Jacobian rows with its error, the
//! hook for the balance layer), a priority level (0 is the highest), a weight within its
//! level, per-axis weights and a gain (the fraction of the error corrected per step).
//! Suggested levels for whole-body imitation are the `PRIORITY_*` constants: support feet >
//! CoM > swing foot > torso orientation > hands > head. The torso-orientation target is a
//! plain orientation task; set it from mocap or, later, from the IMU
//! ([`ClikSolver::set_target`]).
//!
//! # One step ([`ClikSolver::step`])
//! 1. Forward kinematics with the given [`Base`] (the torso, or a support sole held fixed).
//! 2. Task rows: world-aligned frame Jacobian rows (see `kinematics::jacobian`) and errors
//!    `e = gain * (target - current)` (orientation: `log(R_target R^T)` in world axes), the
//!    error norm clamped per step, rows scaled by `sqrt(weight) * axis_weight`.
//! 3. Hierarchy: level k is solved in the null space of levels < k. Its rows, projected on
//!    that null space, are orthogonalised row by row (`J N = L Q`, Q with orthonormal
//!    rows); dependent rows (less than `rank_tolerance` of their norm outside the span of
//!    the rows before them) drop out, so rank-deficient tasks (a 3D orientation task on a
//!    2-DoF head) are solved in the least-squares sense without spurious damping. Damped
//!    least squares on `L`: `(LᵀL + λ² I) y = Lᵀ r`, `dq += Qᵀ y`, with λ growing as the
//!    smallest singular value σ_min of the projected task Jacobian (estimated by inverse
//!    iteration) falls below ε:
//!    `λ² = λ_max² (1 - (σ_min/ε)²) · min(1, ‖r‖/r_d)` (Nakamura & Hanafusa 1986, Chiaverini
//!    1997; the residual factor is Sugihara's 2011 Levenberg-Marquardt idea): zero away from
//!    singularities and vanishing with the residual, so converged solutions are exact. Q's
//!    rows join the basis of the higher-priority row space. The computation runs in task
//!    space (module `hierarchy`): `L` is the Cholesky factor of the Gram matrix `J W Jᵀ` of
//!    all rows in priority order (so Q is never formed), each task's rows touch only the
//!    columns of its chains, and saturating a joint downdates the Gram matrix instead of
//!    rebuilding it.
//! 4. Optional joint-limit avoidance ([`ClikParams::limit_avoidance`]): the solution is
//!    taken in Chan & Dubey's weighted least-norm metric (joints moving towards a limit
//!    weigh `1 + |∂H/∂q|`), so other joints take over before a limit is reached.
//! 5. Limits, clamp and resolve (the saturation loop of Flacco, De Luca & Khatib's SNS):
//!    per joint the step is bounded to `[clamp(q_min - q, -v dt, v dt), clamp(q_max - q,
//!    -v dt, v dt)]` (v: speed limit times `velocity_scale`). While a free joint's step leaves
//!    its box, the joints that leave it are fixed at their bounds (all of them at once with
//!    [`ClikParams::batch_saturation`], the default; only the worst one per pass otherwise,
//!    as in SNS), their columns removed from every task, and the hierarchy is solved again
//!    with that motion accounted for. A final clamp makes the
//!    guarantee unconditional: from a configuration inside the limits the result is inside
//!    the limits and no joint moves faster than its speed limit; from outside, joints move
//!    back towards their range at no more than their speed limit.
//!
//! A task may control a point fixed in its frame instead of the frame origin
//! ([`Task::with_point_in_frame`]): the linear rows become `J_v - [r]× J_ω`.
//!
//! Everything is preallocated when tasks are added; [`ClikSolver::step`] does not allocate
//! (custom [`RowTask`]s must not either).

use nalgebra as na;

use super::hierarchy::Hierarchy;
use crate::kinematics::{
    Base, ComJacobian, FrameId, FrameJacobian, JointVec, KinematicsError, KinematicsScratch,
    RobotModel,
};
use crate::spatial::{Iso3, Quat, Vec3};

/// Suggested priority of support-foot tasks (highest).
pub const PRIORITY_SUPPORT_FOOT: u32 = 0;
/// Suggested priority of the centre-of-mass task.
pub const PRIORITY_COM: u32 = 1;
/// Suggested priority of the swing-foot task.
pub const PRIORITY_SWING_FOOT: u32 = 2;
/// Suggested priority of the torso-orientation task.
pub const PRIORITY_TORSO: u32 = 3;
/// Suggested priority of hand tasks.
pub const PRIORITY_HANDS: u32 = 4;
/// Suggested priority of the head task (lowest).
pub const PRIORITY_HEAD: u32 = 5;

/// Errors of the CLIK solver.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClikError {
    /// Kinematics failed (lengths, frames, scratch).
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
    /// No task with that id.
    #[error("no task with id {id}")]
    UnknownTask {
        /// Id given.
        id: usize,
    },
    /// A target kind that does not fit the task kind (e.g. a pose for a CoM task).
    #[error("task {task:?}: target does not fit the task kind ({message})")]
    TargetKind {
        /// Task name.
        task: String,
        /// What was wrong.
        message: &'static str,
    },
    /// A target, weight or gain is not finite or out of range.
    #[error("task {task:?}: {what} is invalid ({value})")]
    InvalidTask {
        /// Task name.
        task: String,
        /// Field.
        what: &'static str,
        /// Value.
        value: f64,
    },
    /// A solver parameter is out of range.
    #[error("CLIK parameter {name} is invalid ({value})")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// Value.
        value: f64,
    },
    /// A custom task failed.
    #[error("custom task {task:?} failed")]
    CustomTask {
        /// Task name.
        task: String,
        /// Why.
        #[source]
        source: KinematicsError,
    },
    /// The time step is not positive and finite.
    #[error("time step {dt_s} s is not positive")]
    BadTimeStep {
        /// Given step.
        dt_s: f64,
    },
}

/// Desired placement of a frame, in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FrameTarget {
    /// Origin position only, m.
    Position(Vec3),
    /// Orientation only (`world_from_frame` rotation).
    Orientation(Quat),
    /// Position and orientation (`world_from_frame`).
    Pose(Iso3),
}

/// A block of task rows supplied by other modules (e.g. the balance layer's CoM/ZMP task).
///
/// `evaluate` is called once per solver step, after forward kinematics at the current
/// joint positions; it fills `jacobian` (`rows() x dof`, world-aligned rows w.r.t. the
/// independent joints, consistent with `kin.base()`) and `error` (`rows()`, target minus
/// current in the same task coordinates). It must not allocate.
pub trait RowTask: std::fmt::Debug + Send {
    /// Number of rows (fixed for the task's lifetime).
    fn rows(&self) -> usize;
    /// Fills the rows for the current state.
    fn evaluate(
        &mut self,
        model: &RobotModel,
        kin: &mut KinematicsScratch,
        jacobian: &mut na::DMatrix<f64>,
        error: &mut na::DVector<f64>,
    ) -> Result<(), KinematicsError>;
}

/// What a task controls.
#[derive(Debug)]
pub enum TaskKind {
    /// A frame's position and/or orientation.
    Frame {
        /// Frame.
        frame: FrameId,
        /// Target (its position part is for `point_in_frame`).
        target: FrameTarget,
        /// Point of the frame whose position is controlled, in frame axes, m (the
        /// origin by default; see [`Task::with_point_in_frame`]).
        point_in_frame: Vec3,
    },
    /// The whole-body centre of mass.
    CenterOfMass {
        /// Target CoM in the world, m.
        target_in_world: Vec3,
    },
    /// Rows from another module.
    Custom(Box<dyn RowTask>),
}

/// One task.
#[derive(Debug)]
pub struct Task {
    /// Name (for reports and errors).
    pub name: String,
    /// What it controls.
    pub kind: TaskKind,
    /// Priority level, 0 = highest.
    pub priority: u32,
    /// Weight within the level (> 0).
    pub weight: f64,
    /// Per-row weights: `[x, y, z]` of the position part, `[rx, ry, rz]` of the orientation
    /// part (world axes); the CoM task uses the first three, custom tasks ignore them.
    /// A zero removes that row.
    pub axis_weights: [f64; 6],
    /// Fraction of the error corrected per step, in (0, 1].
    pub gain: f64,
    /// Disabled tasks are skipped.
    pub enabled: bool,
}

impl Task {
    fn with_kind(name: &str, kind: TaskKind, priority: u32) -> Self {
        Self {
            name: name.to_owned(),
            kind,
            priority,
            weight: 1.0,
            axis_weights: [1.0; 6],
            gain: 1.0,
            enabled: true,
        }
    }

    /// Pose (position and orientation) of `frame`.
    pub fn frame_pose(name: &str, frame: FrameId, world_from_target: Iso3, priority: u32) -> Self {
        Self::with_kind(
            name,
            TaskKind::Frame {
                frame,
                target: FrameTarget::Pose(world_from_target),
                point_in_frame: Vec3::zeros(),
            },
            priority,
        )
    }

    /// Position of `frame`'s origin.
    pub fn frame_position(
        name: &str,
        frame: FrameId,
        target_in_world: Vec3,
        priority: u32,
    ) -> Self {
        Self::with_kind(
            name,
            TaskKind::Frame {
                frame,
                target: FrameTarget::Position(target_in_world),
                point_in_frame: Vec3::zeros(),
            },
            priority,
        )
    }

    /// Orientation of `frame` (e.g. the torso, target from mocap or the IMU).
    pub fn frame_orientation(
        name: &str,
        frame: FrameId,
        world_from_target: Quat,
        priority: u32,
    ) -> Self {
        Self::with_kind(
            name,
            TaskKind::Frame {
                frame,
                target: FrameTarget::Orientation(world_from_target),
                point_in_frame: Vec3::zeros(),
            },
            priority,
        )
    }

    /// Whole-body centre of mass.
    pub fn center_of_mass(name: &str, target_in_world: Vec3, priority: u32) -> Self {
        Self::with_kind(name, TaskKind::CenterOfMass { target_in_world }, priority)
    }

    /// Custom rows.
    pub fn custom(name: &str, rows: Box<dyn RowTask>, priority: u32) -> Self {
        Self::with_kind(name, TaskKind::Custom(rows), priority)
    }

    /// Sets the weight.
    pub fn with_weight(mut self, weight: f64) -> Self {
        self.weight = weight;
        self
    }

    /// Sets the gain.
    pub fn with_gain(mut self, gain: f64) -> Self {
        self.gain = gain;
        self
    }

    /// Controls the position of a point fixed in the frame (in frame axes, m) instead of
    /// the frame origin, e.g. a hand point beyond a robot's last link origin. No effect on
    /// orientation, centre-of-mass or custom tasks.
    pub fn with_point_in_frame(mut self, point_in_frame: Vec3) -> Self {
        if let TaskKind::Frame {
            point_in_frame: p, ..
        } = &mut self.kind
        {
            *p = point_in_frame;
        }
        self
    }

    /// Sets the per-axis weights.
    pub fn with_axis_weights(mut self, axis_weights: [f64; 6]) -> Self {
        self.axis_weights = axis_weights;
        self
    }

    fn rows(&self) -> usize {
        match &self.kind {
            TaskKind::Frame { target, .. } => match target {
                FrameTarget::Pose(_) => 6,
                FrameTarget::Position(_) | FrameTarget::Orientation(_) => 3,
            },
            TaskKind::CenterOfMass { .. } => 3,
            TaskKind::Custom(c) => c.rows(),
        }
    }
}

/// Handle of a task in a [`ClikSolver`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TaskId(usize);

/// Task error at the start of the last step (unweighted, before the gain).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TaskError {
    /// Position error norm, m (frame position/pose and CoM tasks).
    pub position_m: f64,
    /// Orientation error angle, rad (frame orientation/pose tasks).
    pub orientation_rad: f64,
    /// Error norm of a custom task (its own units).
    pub custom_norm: f64,
}

/// Solver parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClikParams {
    /// Largest damping λ_max (applied at an exact singularity). Default 0.05.
    pub damping_max: f64,
    /// σ_min below which damping starts, ε. Default 0.02.
    pub singular_threshold: f64,
    /// Relative tolerance below which a row counts as dependent (the part of the row
    /// outside the span of the rows before it, over its norm). The Gram matrix carries
    /// rounding of about 1e-8 of that ratio, so values below 1e-7 are not meaningful.
    /// Default 1e-6.
    pub rank_tolerance: f64,
    /// Residual norm (weighted task units, m or rad) at and above which the full singular
    /// damping applies; below it the damping shrinks in proportion (Levenberg-Marquardt
    /// style, Sugihara 2011), so small residuals near a singularity still converge fast.
    /// Default 0.01.
    pub damping_residual_scale: f64,
    /// Largest position error corrected in one step, m. Default 0.05.
    pub max_position_step_m: f64,
    /// Largest orientation error corrected in one step, rad. Default 0.3.
    pub max_rotation_step_rad: f64,
    /// Fraction of each joint's speed limit that a step may use, (0, 1]. Default 1.
    pub velocity_scale: f64,
    /// Chan & Dubey joint-limit avoidance (weighted least norm) on top of the clamping.
    /// Default false: it shrinks the columns of joints near a limit, which lowers σ_min and
    /// slows convergence to exact solutions; the clamping alone keeps the limits.
    pub limit_avoidance: bool,
    /// Saturate every joint that leaves its step box at once, then solve again, instead of
    /// only the worst one per pass (SNS). Far fewer passes when many joints saturate
    /// (a large step, or a slow speed limit); the limits hold either way. Default true.
    pub batch_saturation: bool,
}

impl Default for ClikParams {
    fn default() -> Self {
        Self {
            damping_max: 0.05,
            singular_threshold: 0.02,
            rank_tolerance: 1e-6,
            damping_residual_scale: 0.01,
            max_position_step_m: 0.05,
            max_rotation_step_rad: 0.3,
            velocity_scale: 1.0,
            limit_avoidance: false,
            batch_saturation: true,
        }
    }
}

impl ClikParams {
    fn validate(&self) -> Result<(), ClikError> {
        let checks: [(&'static str, f64, bool); 7] = [
            (
                "damping_residual_scale",
                self.damping_residual_scale,
                self.damping_residual_scale > 0.0,
            ),
            ("damping_max", self.damping_max, self.damping_max >= 0.0),
            (
                "singular_threshold",
                self.singular_threshold,
                self.singular_threshold > 0.0,
            ),
            (
                "rank_tolerance",
                self.rank_tolerance,
                self.rank_tolerance > 0.0,
            ),
            (
                "max_position_step_m",
                self.max_position_step_m,
                self.max_position_step_m > 0.0,
            ),
            (
                "max_rotation_step_rad",
                self.max_rotation_step_rad,
                self.max_rotation_step_rad > 0.0,
            ),
            (
                "velocity_scale",
                self.velocity_scale,
                self.velocity_scale > 0.0 && self.velocity_scale <= 1.0,
            ),
        ];
        for (name, value, ok) in checks {
            if !ok || !value.is_finite() {
                return Err(ClikError::InvalidParameter { name, value });
            }
        }
        Ok(())
    }
}

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepReport {
    /// Largest position error over enabled tasks at the start of the step, m.
    pub max_position_error_m: f64,
    /// Largest orientation error over enabled tasks at the start of the step, rad.
    pub max_orientation_error_rad: f64,
    /// Largest custom-task error norm at the start of the step.
    pub max_custom_error: f64,
    /// Joints held at a bound of their step box.
    pub saturated_joints: usize,
    /// Times the hierarchy was solved again after saturating a joint.
    pub saturation_iterations: usize,
    /// Smallest σ_min over the levels (infinite with no tasks).
    pub min_singular_value: f64,
    /// Largest damping λ used.
    pub max_damping: f64,
    /// Largest |Δq| of the step.
    pub max_step: f64,
}

/// Result of [`ClikSolver::solve`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SolveReport {
    /// Steps taken.
    pub iterations: usize,
    /// Whether the tolerances were met.
    pub converged: bool,
    /// Report of the last step.
    pub last: StepReport,
}

#[derive(Debug)]
struct TaskSlot {
    task: Task,
    rows: usize,
    custom_jacobian: na::DMatrix<f64>,
    custom_error: na::DVector<f64>,
    error: TaskError,
}

/// The CLIK solver for one model.
#[derive(Debug)]
pub struct ClikSolver {
    params: ClikParams,
    dof: usize,
    tasks: Vec<TaskSlot>,
    order: Vec<usize>,
    kin: KinematicsScratch,
    jf: FrameJacobian,
    jc: ComJacobian,
    /// Task rows and the solve.
    h: Hierarchy,
    levels: Vec<(usize, usize)>,
    dq_sat: Vec<f64>,
    dq_lo: Vec<f64>,
    dq_hi: Vec<f64>,
    free: Vec<bool>,
    locked: Vec<bool>,
    /// Column scales `1/sqrt(w_k)` of the weighted least-norm solution (Chan & Dubey).
    col_scale: Vec<f64>,
    /// `|∂H/∂q_k|` of the previous step.
    prev_limit_gradient: Vec<f64>,
}

impl ClikSolver {
    /// A solver for `model` with no tasks.
    pub fn new(model: &RobotModel, params: ClikParams) -> Result<Self, ClikError> {
        params.validate()?;
        let n = model.dof();
        Ok(Self {
            params,
            dof: n,
            tasks: Vec::new(),
            order: Vec::new(),
            kin: KinematicsScratch::new(model),
            jf: model.new_frame_jacobian(),
            jc: model.new_com_jacobian(),
            h: Hierarchy::new(n),
            levels: Vec::new(),
            dq_sat: vec![0.0; n],
            dq_lo: vec![0.0; n],
            dq_hi: vec![0.0; n],
            free: vec![true; n],
            locked: vec![false; n],
            col_scale: vec![1.0; n],
            prev_limit_gradient: vec![0.0; n],
        })
    }

    /// Parameters.
    pub fn params(&self) -> &ClikParams {
        &self.params
    }

    /// Replaces the parameters.
    pub fn set_params(&mut self, params: ClikParams) -> Result<(), ClikError> {
        params.validate()?;
        self.params = params;
        Ok(())
    }

    /// Adds a task (allocates its buffers; do this at set-up).
    pub fn add_task(&mut self, model: &RobotModel, task: Task) -> Result<TaskId, ClikError> {
        check_task(model, &task)?;
        let rows = task.rows();
        let n = self.dof;
        let (cj, ce) = match task.kind {
            TaskKind::Custom(_) => (na::DMatrix::zeros(rows, n), na::DVector::zeros(rows)),
            _ => (na::DMatrix::zeros(0, n), na::DVector::zeros(0)),
        };
        self.tasks.push(TaskSlot {
            task,
            rows,
            custom_jacobian: cj,
            custom_error: ce,
            error: TaskError::default(),
        });
        self.order.push(self.tasks.len() - 1);
        self.sort_tasks();
        let total: usize = self.tasks.iter().map(|t| t.rows).sum();
        self.h.set_rows(total);
        self.levels.reserve(self.tasks.len());
        Ok(TaskId(self.tasks.len() - 1))
    }

    fn sort_tasks(&mut self) {
        let tasks = &self.tasks;
        self.order
            .sort_unstable_by_key(|&i| (tasks.get(i).map_or(u32::MAX, |t| t.task.priority), i));
    }

    fn slot(&self, id: TaskId) -> Result<&TaskSlot, ClikError> {
        self.tasks
            .get(id.0)
            .ok_or(ClikError::UnknownTask { id: id.0 })
    }

    fn slot_mut(&mut self, id: TaskId) -> Result<&mut TaskSlot, ClikError> {
        self.tasks
            .get_mut(id.0)
            .ok_or(ClikError::UnknownTask { id: id.0 })
    }

    /// The task.
    pub fn task(&self, id: TaskId) -> Result<&Task, ClikError> {
        Ok(&self.slot(id)?.task)
    }

    /// Task error at the start of the last step.
    pub fn task_error(&self, id: TaskId) -> Result<TaskError, ClikError> {
        Ok(self.slot(id)?.error)
    }

    /// Sets a frame task's target (same kind as the task was made with).
    pub fn set_target(&mut self, id: TaskId, target: FrameTarget) -> Result<(), ClikError> {
        let slot = self.slot_mut(id)?;
        let name = &slot.task.name;
        check_target(name, &target)?;
        match &mut slot.task.kind {
            TaskKind::Frame { target: t, .. } => {
                if std::mem::discriminant(t) != std::mem::discriminant(&target) {
                    return Err(ClikError::TargetKind {
                        task: name.clone(),
                        message: "a frame task keeps the target kind (position, orientation or pose) it was made with",
                    });
                }
                *t = target;
                Ok(())
            }
            _ => Err(ClikError::TargetKind {
                task: name.clone(),
                message: "not a frame task",
            }),
        }
    }

    /// Sets a CoM task's target.
    pub fn set_com_target(&mut self, id: TaskId, target_in_world: Vec3) -> Result<(), ClikError> {
        let slot = self.slot_mut(id)?;
        if !target_in_world.iter().all(|v| v.is_finite()) {
            return Err(ClikError::InvalidTask {
                task: slot.task.name.clone(),
                what: "CoM target",
                value: f64::NAN,
            });
        }
        match &mut slot.task.kind {
            TaskKind::CenterOfMass { target_in_world: t } => {
                *t = target_in_world;
                Ok(())
            }
            _ => Err(ClikError::TargetKind {
                task: slot.task.name.clone(),
                message: "not a CoM task",
            }),
        }
    }

    /// Enables or disables a task.
    pub fn set_enabled(&mut self, id: TaskId, enabled: bool) -> Result<(), ClikError> {
        self.slot_mut(id)?.task.enabled = enabled;
        Ok(())
    }

    /// Sets a task's weight (> 0).
    pub fn set_weight(&mut self, id: TaskId, weight: f64) -> Result<(), ClikError> {
        let slot = self.slot_mut(id)?;
        if !(weight.is_finite() && weight > 0.0) {
            return Err(ClikError::InvalidTask {
                task: slot.task.name.clone(),
                what: "weight",
                value: weight,
            });
        }
        slot.task.weight = weight;
        Ok(())
    }

    /// Moves a task to another priority level (e.g. a foot switching support/swing).
    pub fn set_priority(&mut self, id: TaskId, priority: u32) -> Result<(), ClikError> {
        self.slot_mut(id)?.task.priority = priority;
        self.sort_tasks();
        Ok(())
    }

    /// Mutable access to a custom task's rows object.
    pub fn custom_task_mut(&mut self, id: TaskId) -> Result<&mut dyn RowTask, ClikError> {
        let slot = self.slot_mut(id)?;
        match &mut slot.task.kind {
            TaskKind::Custom(c) => Ok(c.as_mut()),
            _ => Err(ClikError::TargetKind {
                task: slot.task.name.clone(),
                message: "not a custom task",
            }),
        }
    }

    /// Locks (or frees) joint `index`: a locked joint keeps its position and its column is
    /// removed from every task. Useful for NAO's `LHand`/`RHand`, whose axes are parallel to
    /// the wrist-yaw axes, so a gripper pose task is nearly singular with them free.
    pub fn set_joint_locked(&mut self, index: usize, locked: bool) -> Result<(), ClikError> {
        let n = self.dof;
        match self.locked.get_mut(index) {
            Some(l) => {
                *l = locked;
                Ok(())
            }
            None => Err(KinematicsError::LengthMismatch {
                what: "joint index",
                expected: n,
                got: index,
            }
            .into()),
        }
    }

    /// Whether joint `index` is locked.
    pub fn is_joint_locked(&self, index: usize) -> bool {
        self.locked.get(index).copied().unwrap_or(false)
    }

    /// The kinematics state of the last step (at the joint positions before the step).
    pub fn kinematics(&self) -> &KinematicsScratch {
        &self.kin
    }

    /// One CLIK step: updates `q` in place (see the module docs). `dt_s` sets the velocity
    /// bounds `|Δq| <= velocity_scale * v_max * dt_s`.
    pub fn step(
        &mut self,
        model: &RobotModel,
        q: &mut JointVec,
        base: &Base,
        dt_s: f64,
    ) -> Result<StepReport, ClikError> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(ClikError::BadTimeStep { dt_s });
        }
        if model.dof() != self.dof {
            return Err(KinematicsError::LengthMismatch {
                what: "model joints (solver made for another model)",
                expected: self.dof,
                got: model.dof(),
            }
            .into());
        }
        model.forward_kinematics(q, base, &mut self.kin)?;
        let mut report = StepReport {
            min_singular_value: f64::INFINITY,
            ..StepReport::default()
        };
        self.fill_rows(model, &mut report)?;
        self.bounds(model, q, dt_s);
        self.limit_weights(model, q);

        let n = self.dof;
        for (f, l) in self.free.iter_mut().zip(&self.locked) {
            *f = !*l;
        }
        self.dq_sat.iter_mut().for_each(|v| *v = 0.0);
        self.h.build_gram(&self.free, &self.col_scale);
        let tol = 1e-12;
        for iteration in 0..=n {
            report.max_damping = self.h.solve(
                &self.levels,
                &self.free,
                &self.dq_sat,
                &self.col_scale,
                &self.params,
            );
            report.saturation_iterations = iteration;
            // The worst violation among free joints (batch mode: saturate every violating
            // joint at once).
            let batch = self.params.batch_saturation;
            let mut any = false;
            let mut worst: Option<(usize, f64, f64)> = None;
            for k in 0..n {
                let (Some(&free), Some(d), Some(&lo), Some(&hi)) = (
                    self.free.get(k),
                    self.h.dq(k),
                    self.dq_lo.get(k),
                    self.dq_hi.get(k),
                ) else {
                    continue;
                };
                if !free {
                    continue;
                }
                let (excess, bound) = if d > hi + tol {
                    (d - hi, hi)
                } else if d < lo - tol {
                    (lo - d, lo)
                } else {
                    continue;
                };
                if batch {
                    any = true;
                    if let (Some(f), Some(s)) = (self.free.get_mut(k), self.dq_sat.get_mut(k)) {
                        *f = false;
                        *s = bound;
                    }
                } else if worst.is_none_or(|(_, e, _)| excess > e) {
                    worst = Some((k, excess, bound));
                }
            }
            if batch {
                if any {
                    continue;
                }
                break;
            }
            let Some((k, _, bound)) = worst else { break };
            if let (Some(f), Some(s)) = (self.free.get_mut(k), self.dq_sat.get_mut(k)) {
                *f = false;
                *s = bound;
            }
        }
        report.min_singular_value = self.h.min_singular_value(&self.levels);
        report.saturated_joints = self
            .free
            .iter()
            .zip(&self.locked)
            .filter(|(f, l)| !**f && !**l)
            .count();

        // Final clamp and update.
        let qmin = model.position_min().as_slice();
        let qmax = model.position_max().as_slice();
        let mut max_step = 0.0f64;
        for (k, v) in q.as_mut_slice().iter_mut().enumerate() {
            let (Some(d), Some(&lo), Some(&hi), Some(&pmin), Some(&pmax)) = (
                self.h.dq(k),
                self.dq_lo.get(k),
                self.dq_hi.get(k),
                qmin.get(k),
                qmax.get(k),
            ) else {
                continue;
            };
            let d = if d.is_finite() { d.clamp(lo, hi) } else { 0.0 };
            let inside = *v >= pmin && *v <= pmax;
            let mut next = *v + d;
            if inside {
                next = next.clamp(pmin, pmax);
            }
            max_step = max_step.max((next - *v).abs());
            *v = next;
        }
        report.max_step = max_step;
        Ok(report)
    }

    /// Iterates [`ClikSolver::step`] until every enabled task is within `position_tol_m`
    /// and `orientation_tol_rad` (custom tasks: `position_tol_m` on their norm) or the
    /// step becomes negligible, at most `max_iterations` times.
    #[allow(clippy::too_many_arguments)]
    pub fn solve(
        &mut self,
        model: &RobotModel,
        q: &mut JointVec,
        base: &Base,
        dt_s: f64,
        max_iterations: usize,
        position_tol_m: f64,
        orientation_tol_rad: f64,
    ) -> Result<SolveReport, ClikError> {
        let mut out = SolveReport::default();
        for it in 0..max_iterations {
            let r = self.step(model, q, base, dt_s)?;
            out.iterations = it + 1;
            out.last = r;
            if r.max_position_error_m <= position_tol_m
                && r.max_orientation_error_rad <= orientation_tol_rad
                && r.max_custom_error <= position_tol_m
            {
                out.converged = true;
                break;
            }
            if r.max_step < 1e-15 {
                break;
            }
        }
        Ok(out)
    }

    /// Chan & Dubey (1995) weighted least norm: `H = Σ (q⁺ - q⁻)² / (4 (q⁺ - q)(q - q⁻))`,
    /// joint weight `w = 1 + |∂H/∂q|` while `|∂H/∂q|` grows (moving towards a limit), 1
    /// otherwise; the solution is taken in the metric `W`, i.e. columns scaled by `1/√w`.
    fn limit_weights(&mut self, model: &RobotModel, q: &JointVec) {
        if !self.params.limit_avoidance {
            self.col_scale.iter_mut().for_each(|s| *s = 1.0);
            return;
        }
        let lo = model.position_min().as_slice();
        let hi = model.position_max().as_slice();
        for (k, &qk) in q.as_slice().iter().enumerate() {
            let (Some(&l), Some(&h), Some(s), Some(prev)) = (
                lo.get(k),
                hi.get(k),
                self.col_scale.get_mut(k),
                self.prev_limit_gradient.get_mut(k),
            ) else {
                continue;
            };
            if !(l.is_finite() && h.is_finite()) || h <= l {
                *s = 1.0;
                continue;
            }
            let a = (h - qk).max(1e-9);
            let b = (qk - l).max(1e-9);
            let g = ((h - l) * (h - l) * (2.0 * qk - h - l) / (4.0 * a * a * b * b)).abs();
            let g = if g.is_finite() { g.min(1e12) } else { 1e12 };
            *s = if g >= *prev {
                1.0 / (1.0 + g).sqrt()
            } else {
                1.0
            };
            *prev = g;
        }
    }

    fn bounds(&mut self, model: &RobotModel, q: &JointVec, dt_s: f64) {
        let qs = q.as_slice();
        let lo = model.position_min().as_slice();
        let hi = model.position_max().as_slice();
        let vmax = model.velocity_max().as_slice();
        let scale = self.params.velocity_scale;
        for k in 0..self.dof {
            let (Some(&qk), Some(&l), Some(&h), Some(&v)) =
                (qs.get(k), lo.get(k), hi.get(k), vmax.get(k))
            else {
                continue;
            };
            let v = v * scale * dt_s;
            if let (Some(a), Some(b)) = (self.dq_lo.get_mut(k), self.dq_hi.get_mut(k)) {
                *a = (l - qk).clamp(-v, v);
                *b = (h - qk).clamp(-v, v);
            }
        }
    }

    /// Builds the stacked rows, errors and level ranges for the current kinematics.
    fn fill_rows(&mut self, model: &RobotModel, report: &mut StepReport) -> Result<(), ClikError> {
        let mut row = 0usize;
        self.levels.clear();
        let mut level_start = 0usize;
        let mut level_priority: Option<u32> = None;
        for oi in 0..self.order.len() {
            let Some(&ti) = self.order.get(oi) else {
                continue;
            };
            let Some(slot) = self.tasks.get_mut(ti) else {
                continue;
            };
            if !slot.task.enabled {
                slot.error = TaskError::default();
                continue;
            }
            if level_priority != Some(slot.task.priority) {
                if level_priority.is_some() && row > level_start {
                    self.levels.push((level_start, row));
                }
                level_start = row;
                level_priority = Some(slot.task.priority);
            }
            let sw = slot.task.weight.sqrt();
            let gain = slot.task.gain;
            let aw = slot.task.axis_weights;
            let mut err = TaskError::default();
            let p = &self.params;
            match &mut slot.task.kind {
                TaskKind::Frame {
                    frame,
                    target,
                    point_in_frame,
                } => {
                    model.frame_jacobian(&self.kin, *frame, &mut self.jf)?;
                    let placement = self.kin.placement(*frame)?;
                    let offset_in_world = placement.rotation * *point_in_frame;
                    if offset_in_world != Vec3::zeros() {
                        shift_jacobian_point(&mut self.jf, &offset_in_world);
                    }
                    let point_in_world = placement.translation.vector + offset_in_world;
                    let (pos, ori) = match target {
                        FrameTarget::Position(t) => (Some(*t), None),
                        FrameTarget::Orientation(o) => (None, Some(*o)),
                        FrameTarget::Pose(iso) => {
                            (Some(iso.translation.vector), Some(iso.rotation))
                        }
                    };
                    if let Some(t) = pos {
                        let mut ev = t - point_in_world;
                        err.position_m = ev.norm();
                        clamp_norm(&mut ev, p.max_position_step_m);
                        for a in 0..3 {
                            let w = sw * aw.get(a).copied().unwrap_or(1.0);
                            if w == 0.0 {
                                // A zero-weight row is exactly zero: it changes nothing.
                                continue;
                            }
                            put_row(&mut self.h, row, &self.jf, a, w, gain * ev[a] * w);
                            row += 1;
                        }
                    }
                    if let Some(o) = ori {
                        let r_err = o.to_rotation_matrix() * placement.rotation.inverse();
                        let mut ew = rotation_log(&r_err);
                        err.orientation_rad = ew.norm();
                        clamp_norm(&mut ew, p.max_rotation_step_rad);
                        for a in 0..3 {
                            let w = sw * aw.get(3 + a).copied().unwrap_or(1.0);
                            if w == 0.0 {
                                // A zero-weight row is exactly zero: it changes nothing.
                                continue;
                            }
                            put_row(&mut self.h, row, &self.jf, 3 + a, w, gain * ew[a] * w);
                            row += 1;
                        }
                    }
                }
                TaskKind::CenterOfMass { target_in_world } => {
                    model.com_jacobian(&mut self.kin, &mut self.jc)?;
                    let com = model.center_of_mass(&mut self.kin)?;
                    let mut ev = *target_in_world - com;
                    err.position_m = ev.norm();
                    clamp_norm(&mut ev, p.max_position_step_m);
                    for a in 0..3 {
                        let w = sw * aw.get(a).copied().unwrap_or(1.0);
                        if w == 0.0 {
                            continue;
                        }
                        if let Some((dst, e)) = self.h.row_mut(row) {
                            for (d, &x) in dst.iter_mut().zip(self.jc.row(a).iter()) {
                                *d = w * x;
                            }
                            *e = gain * ev[a] * w;
                        }
                        row += 1;
                    }
                }
                TaskKind::Custom(c) => {
                    c.evaluate(
                        model,
                        &mut self.kin,
                        &mut slot.custom_jacobian,
                        &mut slot.custom_error,
                    )
                    .map_err(|source| ClikError::CustomTask {
                        task: slot.task.name.clone(),
                        source,
                    })?;
                    err.custom_norm = slot.custom_error.norm();
                    for a in 0..slot.rows {
                        if let Some((dst, e)) = self.h.row_mut(row) {
                            for (k, d) in dst.iter_mut().enumerate() {
                                *d = sw * slot.custom_jacobian.get((a, k)).copied().unwrap_or(0.0);
                            }
                            *e = gain * sw * slot.custom_error.get(a).copied().unwrap_or(0.0);
                        }
                        row += 1;
                    }
                }
            }
            report.max_position_error_m = report.max_position_error_m.max(err.position_m);
            report.max_orientation_error_rad =
                report.max_orientation_error_rad.max(err.orientation_rad);
            report.max_custom_error = report.max_custom_error.max(err.custom_norm);
            slot.error = err;
        }
        if row > level_start {
            self.levels.push((level_start, row));
        }
        self.h.finish_rows(row);
        Ok(())
    }
}

fn check_target(name: &str, target: &FrameTarget) -> Result<(), ClikError> {
    let finite = match target {
        FrameTarget::Position(p) => p.iter().all(|v| v.is_finite()),
        FrameTarget::Orientation(q) => q.coords.iter().all(|v| v.is_finite()),
        FrameTarget::Pose(iso) => {
            iso.translation.vector.iter().all(|v| v.is_finite())
                && iso.rotation.coords.iter().all(|v| v.is_finite())
        }
    };
    if finite {
        Ok(())
    } else {
        Err(ClikError::InvalidTask {
            task: name.to_owned(),
            what: "target",
            value: f64::NAN,
        })
    }
}

fn check_task(model: &RobotModel, task: &Task) -> Result<(), ClikError> {
    let bad = |what: &'static str, value: f64| ClikError::InvalidTask {
        task: task.name.clone(),
        what,
        value,
    };
    if !(task.weight.is_finite() && task.weight > 0.0) {
        return Err(bad("weight", task.weight));
    }
    if !(task.gain.is_finite() && task.gain > 0.0 && task.gain <= 1.0) {
        return Err(bad("gain", task.gain));
    }
    if let Some(&w) = task
        .axis_weights
        .iter()
        .find(|w| !(w.is_finite() && **w >= 0.0))
    {
        return Err(bad("axis weight", w));
    }
    match &task.kind {
        TaskKind::Frame {
            frame,
            target,
            point_in_frame,
        } => {
            if !point_in_frame.iter().all(|v| v.is_finite()) {
                return Err(bad("point in frame", f64::NAN));
            }
            model.frame(*frame)?;
            check_target(&task.name, target)
        }
        TaskKind::CenterOfMass { target_in_world } => {
            if model.total_mass_kg() <= 0.0 {
                return Err(KinematicsError::ZeroMass.into());
            }
            if target_in_world.iter().all(|v| v.is_finite()) {
                Ok(())
            } else {
                Err(bad("CoM target", f64::NAN))
            }
        }
        TaskKind::Custom(_) => Ok(()),
    }
}

/// Row `row` of the stack: `w` times row `src` of `jf`, error `ev`.
#[inline]
fn put_row(h: &mut Hierarchy, row: usize, jf: &FrameJacobian, src: usize, w: f64, ev: f64) {
    if let Some((dst, e)) = h.row_mut(row) {
        for (d, &x) in dst.iter_mut().zip(jf.row(src).iter()) {
            *d = w * x;
        }
        *e = ev;
    }
}

/// Turns the linear rows of a frame Jacobian into those of the point `origin + r` (r in
/// world axes): `v_p = v_o + ω × r`.
fn shift_jacobian_point(jf: &mut FrameJacobian, r: &Vec3) {
    for mut col in jf.column_iter_mut() {
        let w = Vec3::new(col[3], col[4], col[5]);
        let d = w.cross(r);
        col[0] += d.x;
        col[1] += d.y;
        col[2] += d.z;
    }
}

fn clamp_norm(v: &mut Vec3, max: f64) {
    let n = v.norm();
    if n > max {
        *v *= max / n;
    }
}

/// `log` of a rotation as a rotation vector (axis * angle), robust near 0 and π.
pub fn rotation_log(r: &na::Rotation3<f64>) -> Vec3 {
    let q = na::UnitQuaternion::from_rotation_matrix(r);
    let (mut w, mut v) = (q.w, q.imag());
    if w < 0.0 {
        w = -w;
        v = -v;
    }
    let nv = v.norm();
    if nv < 1e-12 {
        v * (2.0 / w.max(1e-300))
    } else {
        v * (2.0 * nv.atan2(w) / nv)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn lcg(seed: u64) -> impl FnMut() -> f64 {
        let mut state = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64) / ((1u64 << 53) as f64)
        }
    }

    /// A configuration inside the limits, `margin` rad away from them.
    fn random_q(model: &RobotModel, next: &mut impl FnMut() -> f64, margin: f64) -> JointVec {
        let mut q = JointVec::zeros(model);
        for i in 0..model.dof() {
            let lo = model.position_min().get(i).unwrap().max(-2.5) + margin;
            let hi = model.position_max().get(i).unwrap().min(2.5) - margin;
            q.set(i, lo + (hi - lo) * next()).unwrap();
        }
        q
    }

    fn pose(kin: &KinematicsScratch, model: &RobotModel, name: &str) -> Iso3 {
        kin.world_from_frame(model.frame_id(name).unwrap()).unwrap()
    }

    fn pose_error(a: &Iso3, b: &Iso3) -> (f64, f64) {
        (
            (a.translation.vector - b.translation.vector).norm(),
            a.rotation.angle_to(&b.rotation),
        )
    }

    /// Targets from FK of a random configuration; IK from a perturbed start; poses
    /// recovered within 1e-6 m / 1e-6 rad.
    #[allow(clippy::too_many_arguments)]
    fn round_trip(
        model: &RobotModel,
        base_frame: &str,
        pose_tasks: &[(&str, u32)],
        ori_tasks: &[(&str, u32)],
        pos_tasks: &[(&str, u32)],
        locked: &[&str],
        seed: u64,
        trials: usize,
    ) {
        let mut next = lcg(seed);
        let base = Base::new(model.frame_id(base_frame).unwrap(), Iso3::identity());
        let mut kin = KinematicsScratch::new(model);
        let mut worst = (0.0f64, 0.0f64);
        let mut iters = 0;
        for trial in 0..trials {
            let q_true = random_q(model, &mut next, 0.1);
            model.forward_kinematics(&q_true, &base, &mut kin).unwrap();
            let mut solver = ClikSolver::new(model, ClikParams::default()).unwrap();
            let mut targets = Vec::new();
            for &(f, p) in pose_tasks {
                let t = pose(&kin, model, f);
                solver
                    .add_task(model, Task::frame_pose(f, model.frame_id(f).unwrap(), t, p))
                    .unwrap();
                targets.push((f, t, 0));
            }
            for &(f, p) in ori_tasks {
                let t = pose(&kin, model, f);
                solver
                    .add_task(
                        model,
                        Task::frame_orientation(f, model.frame_id(f).unwrap(), t.rotation, p),
                    )
                    .unwrap();
                targets.push((f, t, 1));
            }
            for &(f, p) in pos_tasks {
                let t = pose(&kin, model, f);
                solver
                    .add_task(
                        model,
                        Task::frame_position(
                            f,
                            model.frame_id(f).unwrap(),
                            t.translation.vector,
                            p,
                        ),
                    )
                    .unwrap();
                targets.push((f, t, 2));
            }
            // Start: the true configuration (0.1 rad or more inside the limits) perturbed by up
            // to ±0.15 rad per joint. (From much farther starts the clamping loop can stop at
            // a joint limit that the constrained optimum would leave: SNS never releases a
            // saturated joint.)
            let mut q = JointVec::zeros(model);
            for i in 0..model.dof() {
                let v = q_true.get(i).unwrap() + 0.15 * (2.0 * next() - 1.0);
                q.set(i, v).unwrap();
            }
            model.clamp_to_limits(&mut q);
            for name in locked {
                let k = model.joint_index(name).unwrap();
                solver.set_joint_locked(k, true).unwrap();
                q.set(k, q_true.get(k).unwrap()).unwrap();
            }
            let rep = solver
                .solve(model, &mut q, &base, 0.05, 4000, 1e-10, 1e-10)
                .unwrap();
            iters = iters.max(rep.iterations);
            assert!(
                model.within_limits(&q, 0.0),
                "trial {trial}: left the limits"
            );
            model.forward_kinematics(&q, &base, &mut kin).unwrap();
            for (f, t, kind) in &targets {
                let (dp, dr) = pose_error(&pose(&kin, model, f), t);
                let (dp, dr) = match kind {
                    0 => (dp, dr),
                    1 => (0.0, dr),
                    _ => (dp, 0.0),
                };
                worst = (worst.0.max(dp), worst.1.max(dr));
                assert!(
                    dp < 1e-6 && dr < 1e-6,
                    "trial {trial} {f}: {dp:e} m {dr:e} rad after {} its ({:?})",
                    rep.iterations,
                    rep.last
                );
            }
        }
        eprintln!(
            "{} base {base_frame}: worst {:.1e} m {:.1e} rad, max {iters} iterations",
            model.name(),
            worst.0,
            worst.1
        );
    }

    #[test]
    fn nao_round_trip_torso_base() {
        let m = RobotModel::nao_v50().unwrap();
        round_trip(
            &m,
            "torso",
            &[
                ("l_sole", PRIORITY_SUPPORT_FOOT),
                ("r_sole", PRIORITY_SUPPORT_FOOT),
                ("l_gripper", PRIORITY_HANDS),
                ("r_gripper", PRIORITY_HANDS),
            ],
            &[("Head", PRIORITY_HEAD)],
            &[],
            &["LHand", "RHand"],
            11,
            20,
        );
    }

    #[test]
    fn nao_round_trip_sole_base() {
        let m = RobotModel::nao_v50().unwrap();
        round_trip(
            &m,
            "l_sole",
            &[("r_sole", PRIORITY_SWING_FOOT)],
            &[("torso", PRIORITY_TORSO)],
            &[],
            &["LHand", "RHand"],
            12,
            20,
        );
    }

    #[test]
    fn op3_round_trip() {
        let m = RobotModel::robotis_op3().unwrap();
        round_trip(
            &m,
            "body_link",
            &[("l_ank_roll_link", 0), ("r_ank_roll_link", 0)],
            &[("head_tilt_link", 2)],
            &[("l_el_link", 1), ("r_el_link", 1)],
            &[],
            13,
            20,
        );
    }

    #[test]
    fn higher_priority_wins_a_conflict() {
        let m = RobotModel::nao_v50().unwrap();
        let hand = m.frame_id("l_gripper").unwrap();
        let mut solver = ClikSolver::new(&m, ClikParams::default()).unwrap();
        let mut kin = KinematicsScratch::new(&m);
        let mut q = m.neutral();
        m.forward_kinematics_fixed(&q, &mut kin).unwrap();
        let p0 = kin.position_in_world(hand).unwrap();
        let a = p0 + Vec3::new(-0.03, 0.02, 0.02);
        let b = p0 + Vec3::new(0.03, -0.02, 0.05);
        solver
            .add_task(&m, Task::frame_position("hand low", hand, b, 4))
            .unwrap();
        solver
            .add_task(&m, Task::frame_position("hand high", hand, a, 1))
            .unwrap();
        for _ in 0..300 {
            solver.step(&m, &mut q, &Base::fixed_root(), 0.01).unwrap();
        }
        m.forward_kinematics_fixed(&q, &mut kin).unwrap();
        let p = kin.position_in_world(hand).unwrap();
        assert!(
            (p - a).norm() < 1e-6,
            "high-priority error {}",
            (p - a).norm()
        );
        assert!((p - b).norm() > 0.03);
    }

    #[test]
    fn unreachable_target_is_damped_and_finite() {
        let m = RobotModel::nao_v50().unwrap();
        let hand = m.frame_id("r_gripper").unwrap();
        let mut solver = ClikSolver::new(&m, ClikParams::default()).unwrap();
        let id = solver
            .add_task(
                &m,
                Task::frame_position("reach", hand, Vec3::new(1.0, -1.0, 0.5), 0),
            )
            .unwrap();
        let mut q = m.neutral();
        let mut last = f64::INFINITY;
        let mut damped = false;
        for _ in 0..400 {
            let r = solver.step(&m, &mut q, &Base::fixed_root(), 0.01).unwrap();
            assert!(q.is_finite());
            assert!(
                r.max_position_error_m <= last + 1e-9,
                "error grew: {} -> {}",
                last,
                r.max_position_error_m
            );
            last = r.max_position_error_m;
            damped |= r.max_damping > 0.0;
        }
        assert!(damped, "the stretched arm should be near a singularity");
        assert!(m.within_limits(&q, 0.0));
        assert!(solver.task_error(id).unwrap().position_m > 0.5);
    }

    /// The CoM through a custom row block gives the same step as the built-in CoM task.
    #[derive(Debug)]
    struct CustomCom {
        target: Vec3,
        jc: ComJacobian,
    }

    impl RowTask for CustomCom {
        fn rows(&self) -> usize {
            3
        }
        fn evaluate(
            &mut self,
            model: &RobotModel,
            kin: &mut KinematicsScratch,
            jacobian: &mut na::DMatrix<f64>,
            error: &mut na::DVector<f64>,
        ) -> Result<(), KinematicsError> {
            model.com_jacobian(kin, &mut self.jc)?;
            let com = model.center_of_mass(kin)?;
            for r in 0..3 {
                for c in 0..model.dof() {
                    jacobian[(r, c)] = self.jc[(r, c)];
                }
                error[r] = self.target[r] - com[r];
            }
            Ok(())
        }
    }

    #[test]
    fn custom_row_task_matches_builtin_com_task() {
        let m = RobotModel::nao_v50().unwrap();
        let sole = m.frame_id("l_sole").unwrap();
        let base = Base::new(sole, Iso3::identity());
        let mut kin = KinematicsScratch::new(&m);
        let q0 = m.neutral();
        m.forward_kinematics(&q0, &base, &mut kin).unwrap();
        let target = m.center_of_mass(&mut kin).unwrap() + Vec3::new(0.01, 0.005, -0.01);
        let torso = m.frame_id("torso").unwrap();
        let torso_rot = kin.world_from_frame(torso).unwrap().rotation;
        let mut results = Vec::new();
        for custom in [false, true] {
            let mut solver = ClikSolver::new(&m, ClikParams::default()).unwrap();
            let task = if custom {
                Task::custom(
                    "com",
                    Box::new(CustomCom {
                        target,
                        jc: m.new_com_jacobian(),
                    }),
                    PRIORITY_COM,
                )
            } else {
                Task::center_of_mass("com", target, PRIORITY_COM)
            };
            solver.add_task(&m, task).unwrap();
            solver
                .add_task(
                    &m,
                    Task::frame_orientation("torso", torso, torso_rot, PRIORITY_TORSO),
                )
                .unwrap();
            let mut q = q0.clone();
            for _ in 0..50 {
                solver.step(&m, &mut q, &base, 0.01).unwrap();
            }
            results.push(q);
        }
        assert!(results[0].max_abs_diff(&results[1]) < 1e-12);
        m.forward_kinematics(&results[0], &base, &mut kin).unwrap();
        assert!((m.center_of_mass(&mut kin).unwrap() - target).norm() < 1e-6);
    }

    #[test]
    fn configuration_outside_limits_moves_back_at_bounded_speed() {
        let m = RobotModel::nao_v50().unwrap();
        let mut solver = ClikSolver::new(&m, ClikParams::default()).unwrap();
        let head = m.frame_id("Head").unwrap();
        solver
            .add_task(
                &m,
                Task::frame_orientation("head", head, Quat::identity(), PRIORITY_HEAD),
            )
            .unwrap();
        let k = m.joint_index("LKneePitch").unwrap();
        let mut q = m.neutral();
        q.set(k, -0.5).unwrap(); // below -0.0923
        let dt = 0.01;
        let vmax = m.velocity_max().get(k).unwrap();
        let mut prev = -0.5;
        for _ in 0..20 {
            solver.step(&m, &mut q, &Base::fixed_root(), dt).unwrap();
            let v = q.get(k).unwrap();
            assert!(v >= prev && v - prev <= vmax * dt * (1.0 + 1e-12));
            prev = v;
        }
        assert!(m.within_limits(&q, 0.0));
    }

    #[test]
    fn bad_inputs_are_errors() {
        let m = RobotModel::nao_v50().unwrap();
        let mut solver = ClikSolver::new(&m, ClikParams::default()).unwrap();
        let f = m.frame_id("Head").unwrap();
        assert!(solver
            .add_task(
                &m,
                Task::frame_position("x", f, Vec3::new(f64::NAN, 0.0, 0.0), 0)
            )
            .is_err());
        assert!(solver
            .add_task(
                &m,
                Task::frame_position("x", f, Vec3::zeros(), 0).with_gain(0.0)
            )
            .is_err());
        assert!(solver
            .add_task(
                &m,
                Task::frame_position("x", f, Vec3::zeros(), 0).with_weight(-1.0)
            )
            .is_err());
        let id = solver
            .add_task(&m, Task::frame_position("x", f, Vec3::zeros(), 0))
            .unwrap();
        assert!(matches!(
            solver.set_target(id, FrameTarget::Orientation(Quat::identity())),
            Err(ClikError::TargetKind { .. })
        ));
        assert!(solver.set_com_target(id, Vec3::zeros()).is_err());
        assert!(matches!(
            solver.set_target(TaskId(9), FrameTarget::Position(Vec3::zeros())),
            Err(ClikError::UnknownTask { id: 9 })
        ));
        let mut q = m.neutral();
        assert!(matches!(
            solver.step(&m, &mut q, &Base::fixed_root(), 0.0),
            Err(ClikError::BadTimeStep { .. })
        ));
        let op3 = RobotModel::robotis_op3().unwrap();
        let mut q3 = op3.neutral();
        assert!(solver
            .step(&op3, &mut q3, &Base::fixed_root(), 0.01)
            .is_err());
        assert!(ClikSolver::new(
            &m,
            ClikParams {
                velocity_scale: 2.0,
                ..ClikParams::default()
            }
        )
        .is_err());
    }

    #[test]
    fn rotation_log_is_accurate_near_zero_and_pi() {
        for angle in [1e-9, 1e-5, 0.3, 3.0, std::f64::consts::PI - 1e-7] {
            let axis = na::Unit::new_normalize(Vec3::new(0.3, -0.5, 0.8));
            let r = na::Rotation3::from_axis_angle(&axis, angle);
            let v = rotation_log(&r);
            assert!(
                (v - axis.into_inner() * angle).norm() < 1e-12 * angle.max(1.0),
                "{angle}: {v}"
            );
        }
    }

    fn full_body_solver(
        m: &RobotModel,
        kin: &mut KinematicsScratch,
        q: &JointVec,
        base: &Base,
    ) -> ClikSolver {
        m.forward_kinematics(q, base, kin).unwrap();
        let mut s = ClikSolver::new(m, ClikParams::default()).unwrap();
        let fr = |n: &str| m.frame_id(n).unwrap();
        s.add_task(
            m,
            Task::frame_pose(
                "r_sole",
                fr("r_sole"),
                pose(kin, m, "r_sole"),
                PRIORITY_SWING_FOOT,
            ),
        )
        .unwrap();
        let com = m.center_of_mass(kin).unwrap();
        s.add_task(
            m,
            Task::center_of_mass("com", com, PRIORITY_COM)
                .with_axis_weights([1.0, 1.0, 0.0, 0.0, 0.0, 0.0]),
        )
        .unwrap();
        s.add_task(
            m,
            Task::frame_orientation(
                "torso",
                fr("torso"),
                pose(kin, m, "torso").rotation,
                PRIORITY_TORSO,
            ),
        )
        .unwrap();
        s.add_task(
            m,
            Task::frame_pose(
                "l_hand",
                fr("l_gripper"),
                pose(kin, m, "l_gripper"),
                PRIORITY_HANDS,
            ),
        )
        .unwrap();
        s.add_task(
            m,
            Task::frame_pose(
                "r_hand",
                fr("r_gripper"),
                pose(kin, m, "r_gripper"),
                PRIORITY_HANDS,
            ),
        )
        .unwrap();
        s.add_task(
            m,
            Task::frame_orientation(
                "head",
                fr("Head"),
                pose(kin, m, "Head").rotation,
                PRIORITY_HEAD,
            ),
        )
        .unwrap();
        s
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 40, ..ProptestConfig::default() })]
        /// Random reachable (FK of a random configuration) and unreachable (offset by up to
        /// 0.6 m and a random rotation) targets for the full-body task set: every command
        /// stays inside the position limits and within the velocity limits.
        #[test]
        fn commands_never_leave_limits(seed in 0u64..1_000_000, unreachable in 0.0f64..0.6, dt in 0.002f64..0.05, rot in -3.0f64..3.0) {
            let m = RobotModel::nao_v50().unwrap();
            let mut next = lcg(seed);
            let base = Base::new(m.frame_id("l_sole").unwrap(), Iso3::identity());
            let mut kin = KinematicsScratch::new(&m);
            let q_target = random_q(&m, &mut next, 0.0);
            let mut solver = full_body_solver(&m, &mut kin, &q_target, &base);
            // Perturb every frame target.
            let offset = Vec3::new(next() - 0.5, next() - 0.5, next() - 0.5) * (2.0 * unreachable);
            let spin = Quat::from_scaled_axis(Vec3::new(rot, 0.5 * rot, -rot) * (unreachable / 0.6));
            for id in [0usize, 3, 4] {
                let t = solver.task(TaskId(id)).unwrap();
                if let TaskKind::Frame { target: FrameTarget::Pose(p), .. } = t.kind {
                    let moved = Iso3::from_parts((p.translation.vector + offset).into(), spin * p.rotation);
                    solver.set_target(TaskId(id), FrameTarget::Pose(moved)).unwrap();
                }
            }
            let mut q = random_q(&m, &mut next, 0.0);
            let vmax = m.velocity_max().clone();
            for _ in 0..30 {
                let before = q.clone();
                solver.step(&m, &mut q, &base, dt).unwrap();
                prop_assert!(m.within_limits(&q, 0.0), "left the position limits");
                for k in 0..m.dof() {
                    let dq = (q.get(k).unwrap() - before.get(k).unwrap()).abs();
                    prop_assert!(dq <= vmax.get(k).unwrap() * dt * (1.0 + 1e-12), "joint {k} moved {dq} in {dt} s");
                }
            }
        }
    }
}
