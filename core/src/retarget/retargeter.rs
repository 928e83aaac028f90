//! Whole-body kinematic retargeting: human frames → robot joint positions, with reports.
//!
//! Per frame ([`Retargeter::step`]):
//! 1. The support foot comes from the human stance (offline: `mocap::stance::estimate_clip`;
//!    live: the causal `StanceEstimator`). The robot's *base* is the sole of the foot that
//!    supports alone; in double support the base stays. When the base changes, the new
//!    sole becomes the base where it is, flattened (yaw only) at the old base height.
//! 2. Motion descriptors ([`super::normalise`], source paper eq. 8) anchored on the base sole.
//! 3. CLIK tasks, highest priority first: support feet (the base is held by construction;
//!    the other foot, when it supports too, is held flat where it touched down) >
//!    centre of mass (level [`PRIORITY_COM`], left free for the balance layer: add it with
//!    [`Retargeter::solver_mut`]) > swing foot pose > torso pose (orientation from the
//!    human; position from the scaled support leg, standing in for the CoM task until
//!    balance provides it) and, on a robot with waist joints, the chest orientation > hand
//!    positions > head orientation > hand orientations
//!    (level [`PRIORITY_HAND_ORIENTATION`]: robot arms with fewer than six joints cannot
//!    follow them all, and they must not spoil the hand positions). A robot without arms
//!    or without a head joint has no such tasks.
//! 4. `iterations_per_frame` CLIK steps of `dt / iterations_per_frame`: every command is
//!    inside the position limits and within the velocity limits (see `clik`).
//!
//! [`retarget_clip`] runs a whole clip (after a settling phase on the first frame that is
//! not recorded) and returns a [`JointTrajectory`] (time + independent joints in actuator
//! order, rad) and a [`RetargetReport`]: limit violations counted on the output, tracking
//! errors (normalised targets vs achieved) per descriptor group, solve times.
//!
//! Units: metres, radians, seconds; joint vectors in actuator order.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::kinematics::{
    Base, JointVec, KinematicsError, KinematicsScratch, RobotModel, OP3_XM430_EFFORT_MAX_NM,
    OP3_XM430_VELOCITY_MAX_RAD_S,
};
use crate::mocap::load::{load_clip, LoadError};
use crate::mocap::stance::{estimate_clip, StanceParams};
use crate::mocap::{HumanClip, HumanFrame, Side};
use crate::spatial::{heading_rad, Iso3, Quat, Vec3};

use super::auto::{auto_mapping, AutoMapError};
use super::mapping::{Mapping, MappingError, MappingFile};
use super::normalise::{CalibrationSource, Descriptors, NormaliseError, Normaliser};
use crate::kinematics::clik::{
    ClikError, ClikParams, ClikSolver, FrameTarget, StepReport, Task, TaskId, PRIORITY_HANDS,
    PRIORITY_HEAD, PRIORITY_SUPPORT_FOOT, PRIORITY_SWING_FOOT, PRIORITY_TORSO,
};

pub use crate::kinematics::clik::PRIORITY_COM;

/// Priority of the hand-orientation tasks (below the head).
pub const PRIORITY_HAND_ORIENTATION: u32 = PRIORITY_HEAD + 1;

/// Errors of retargeting.
#[derive(Debug, thiserror::Error)]
pub enum RetargetError {
    /// The motion file could not be loaded.
    #[error(transparent)]
    Load(#[from] LoadError),
    /// The robot model failed.
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
    /// The mapping file is bad.
    #[error(transparent)]
    Mapping(#[from] MappingError),
    /// Automatic mapping failed.
    #[error(transparent)]
    AutoMap(#[from] AutoMapError),
    /// Normalisation failed.
    #[error(transparent)]
    Normalise(#[from] NormaliseError),
    /// The IK failed.
    #[error(transparent)]
    Clik(#[from] ClikError),
    /// The clip has no frames.
    #[error("motion {source_name} has no frames")]
    EmptyClip {
        /// Source.
        source_name: String,
    },
    /// Options out of range.
    #[error("retarget option {name} is invalid ({value})")]
    InvalidOption {
        /// Option.
        name: &'static str,
        /// Value.
        value: f64,
    },
    /// Writing the output failed.
    #[error("cannot write {path}: {message}")]
    Io {
        /// Path.
        path: String,
        /// OS message.
        message: String,
    },
}

/// Options of retargeting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetargetOptions {
    /// CLIK steps per frame (each of `dt / iterations_per_frame`). Default 2.
    pub iterations_per_frame: usize,
    /// CLIK steps on the first frame before recording (at the frame period). Default 600.
    pub settle_steps: usize,
    /// CLIK parameters.
    pub clik: ClikParams,
    /// Stance estimation parameters.
    pub stance: StanceParams,
    /// Weight of the orientation rows of the swing-foot and torso tasks relative to their
    /// position rows (rad are weighed as this many metres). Default 0.1.
    pub orientation_weight_m: f64,
}

impl Default for RetargetOptions {
    fn default() -> Self {
        Self {
            iterations_per_frame: 2,
            settle_steps: 600,
            clik: ClikParams::default(),
            stance: StanceParams::default(),
            orientation_weight_m: 0.1,
        }
    }
}

/// The live-tunable part of the retargeter: CLIK damping and the task weights within their
/// priority levels (a weight scales the task's rows, so a heavier task is damped less
/// relative to its error). Applied with [`Retargeter::set_tuning`]; the runtime carries it in
/// its parameter snapshot. Unknown fields are errors, missing ones take the defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RetargetTuning {
    /// Largest damping λ_max of the damped least squares (at an exact singularity), >= 0.
    pub damping_max: f64,
    /// σ_min below which damping starts (ε), > 0.
    pub singular_threshold: f64,
    /// Weight of the two foot tasks (support and swing), > 0.
    pub feet_weight: f64,
    /// Weight of the torso task, > 0.
    pub torso_weight: f64,
    /// Weight of the two hand-position tasks, > 0.
    pub hands_weight: f64,
    /// Weight of the head-orientation task, > 0.
    pub head_weight: f64,
}

impl Default for RetargetTuning {
    fn default() -> Self {
        let c = ClikParams::default();
        Self {
            damping_max: c.damping_max,
            singular_threshold: c.singular_threshold,
            feet_weight: 1.0,
            torso_weight: 1.0,
            hands_weight: 1.0,
            head_weight: 1.0,
        }
    }
}

impl RetargetTuning {
    /// Checks ranges; the first bad field is named.
    pub fn validate(&self) -> Result<(), RetargetError> {
        let checks = [
            ("damping_max", self.damping_max, self.damping_max >= 0.0),
            (
                "singular_threshold",
                self.singular_threshold,
                self.singular_threshold > 0.0,
            ),
            ("feet_weight", self.feet_weight, self.feet_weight > 0.0),
            ("torso_weight", self.torso_weight, self.torso_weight > 0.0),
            ("hands_weight", self.hands_weight, self.hands_weight > 0.0),
            ("head_weight", self.head_weight, self.head_weight > 0.0),
        ];
        for (name, value, ok) in checks {
            if !(ok && value.is_finite()) {
                return Err(RetargetError::InvalidOption { name, value });
            }
        }
        Ok(())
    }

    /// These damping values over `base` (the other solver parameters kept).
    pub fn clik_params(&self, base: ClikParams) -> ClikParams {
        ClikParams {
            damping_max: self.damping_max,
            singular_threshold: self.singular_threshold,
            ..base
        }
    }
}

/// Median and maximum.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Stat {
    /// Median.
    pub median: f64,
    /// Maximum.
    pub max: f64,
}

/// Median and 99th percentile.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct TimeStat {
    /// Median.
    pub median: f64,
    /// 99th percentile.
    pub p99: f64,
}

/// What a retargeting run did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RetargetReport {
    /// Robot name.
    pub robot: String,
    /// Mapping used (`shipped:<file>`, `auto`, or a path).
    pub mapping: String,
    /// Calibration frame used for the rotational offsets.
    pub calibration: CalibrationSource,
    /// Frames written.
    pub frames: usize,
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// (frame, joint) pairs outside the position limits.
    pub joint_limit_violations: usize,
    /// (frame, joint) pairs whose speed from the previous frame exceeds the limit.
    pub velocity_limit_violations: usize,
    /// Position error of the tracked points (normalised target vs achieved) per group:
    /// `feet`, `torso`, and `hands`, `head`, `chest` where the robot has them. Metres.
    pub tracking_error_m: BTreeMap<String, Stat>,
    /// Orientation error per group, rad.
    pub tracking_error_rad: BTreeMap<String, Stat>,
    /// Time of one frame's solve (descriptors + CLIK), µs.
    pub solve_time_us: TimeStat,
    /// Times the support base moved to the other foot.
    pub base_switches: usize,
    /// What loading the robot changed (limits the URDF lacks).
    pub warnings: Vec<String>,
}

/// Joint trajectories: one row per frame, independent joints in actuator order (rad).
#[derive(Debug, Clone, PartialEq)]
pub struct JointTrajectory {
    /// Joint names (actuator order).
    pub joint_names: Vec<String>,
    /// Frame times, s.
    pub t_s: Vec<f64>,
    /// Joint positions, row-major (`t_s.len() x joint_names.len()`).
    pub positions: Vec<f64>,
}

impl JointTrajectory {
    /// Row `i` (joint positions of frame `i`).
    pub fn row(&self, i: usize) -> Option<&[f64]> {
        let n = self.joint_names.len();
        self.positions.get(i * n..(i + 1) * n)
    }

    /// Writes CSV: header `time_s,<joints>`, one line per frame.
    pub fn write_csv<W: Write>(&self, mut w: W) -> std::io::Result<()> {
        write!(w, "time_s")?;
        for n in &self.joint_names {
            write!(w, ",{n}")?;
        }
        writeln!(w)?;
        for (i, t) in self.t_s.iter().enumerate() {
            write!(w, "{t:.6}")?;
            for v in self.row(i).unwrap_or(&[]) {
                write!(w, ",{v:.9}")?;
            }
            writeln!(w)?;
        }
        Ok(())
    }

    /// Writes the CSV to a file.
    pub fn write_csv_file(&self, path: &Path) -> Result<(), RetargetError> {
        let io = |e: std::io::Error| RetargetError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        };
        let f = std::fs::File::create(path).map_err(io)?;
        let mut w = std::io::BufWriter::new(f);
        self.write_csv(&mut w).map_err(io)?;
        w.flush().map_err(io)
    }
}

/// Errors of one frame: position (m) and orientation (rad) of each descriptor.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameErrors {
    /// Feet (0 left, 1 right): m, rad.
    pub feet: [(f64, f64); 2],
    /// Hands: m, rad (robots with arms).
    pub hands: Option<[(f64, f64); 2]>,
    /// Head: m, rad (robots with a head joint).
    pub head: Option<(f64, f64)>,
    /// Torso: m, rad.
    pub torso: (f64, f64),
    /// Chest: m, rad (robots with waist joints).
    pub chest: Option<(f64, f64)>,
}

#[derive(Debug, Clone, Copy)]
struct TaskIds {
    feet: [TaskId; 2],
    torso: TaskId,
    chest: Option<TaskId>,
    /// Hand positions, then orientations.
    hands: Option<[(TaskId, TaskId); 2]>,
    head: Option<TaskId>,
}

/// Per-frame retargeting of one human onto one robot (see the module docs).
#[derive(Debug)]
pub struct Retargeter {
    model: RobotModel,
    mapping: Mapping,
    normaliser: Normaliser,
    options: RetargetOptions,
    solver: ClikSolver,
    tasks: TaskIds,
    q: JointVec,
    kin: KinematicsScratch,
    base_side: Side,
    base: Base,
    hold: [Option<Iso3>; 2],
    base_switches: usize,
    last: Option<Descriptors>,
    last_step: StepReport,
}

/// `pose` standing level at height `z`: the sole's `level` orientation turned to the
/// pose's heading.
fn flat(pose: &Iso3, level: &Quat, z: f64) -> Iso3 {
    let yaw = heading_rad(&(pose.rotation * level.inverse()));
    let mut p = pose.translation.vector;
    p.z = z;
    Iso3::from_parts(
        p.into(),
        Quat::from_axis_angle(&Vec3::z_axis(), yaw) * level,
    )
}

impl Retargeter {
    /// A retargeter starting at the robot's neutral configuration, base on the support
    /// foot of `support` (left in double support), the base sole at the world origin.
    pub fn new(
        model: RobotModel,
        mapping: Mapping,
        normaliser: Normaliser,
        options: RetargetOptions,
        support: [bool; 2],
    ) -> Result<Self, RetargetError> {
        if options.iterations_per_frame == 0 {
            return Err(RetargetError::InvalidOption {
                name: "iterations_per_frame",
                value: 0.0,
            });
        }
        let ow = options.orientation_weight_m;
        if !(ow.is_finite() && ow >= 0.0) {
            return Err(RetargetError::InvalidOption {
                name: "orientation_weight_m",
                value: ow,
            });
        }
        let mut model = model;
        for &(i, lo, hi) in &mapping.joint_ranges {
            let name = model.joint_names().get(i).cloned().unwrap_or_default();
            if let Some(mut lim) = model.limits(i) {
                lim.position_min = lo;
                lim.position_max = hi;
                model.set_joint_limits(&name, lim)?;
            }
        }
        let mut solver = ClikSolver::new(&model, options.clik)?;
        for &j in &mapping.locked_joints {
            solver.set_joint_locked(j, true)?;
        }
        let id = Iso3::identity();
        let ori = [1.0, 1.0, 1.0, ow, ow, ow];
        let mut foot = |i: usize| -> Result<TaskId, ClikError> {
            let l = &mapping.legs[i];
            solver.add_task(
                &model,
                Task::frame_pose(&l.name, l.end_frame, id, PRIORITY_SWING_FOOT)
                    .with_point_in_frame(l.end_point_in_frame)
                    .with_axis_weights(ori),
            )
        };
        let feet = [foot(0)?, foot(1)?];
        let torso = solver.add_task(
            &model,
            Task::frame_pose("torso", mapping.torso_frame, id, PRIORITY_TORSO)
                .with_axis_weights(ori),
        )?;
        let chest = match &mapping.chest {
            Some(c) => Some(
                solver.add_task(
                    &model,
                    Task::frame_orientation("chest", c.frame, Quat::identity(), PRIORITY_TORSO)
                        .with_axis_weights([ow; 6]),
                )?,
            ),
            None => None,
        };
        let mut hand = |l: &super::mapping::Limb| -> Result<(TaskId, TaskId), ClikError> {
            let p = solver.add_task(
                &model,
                Task::frame_position(&l.name, l.end_frame, Vec3::zeros(), PRIORITY_HANDS)
                    .with_point_in_frame(l.end_point_in_frame),
            )?;
            let r = solver.add_task(
                &model,
                Task::frame_orientation(
                    &format!("{} orientation", l.name),
                    l.end_frame,
                    Quat::identity(),
                    PRIORITY_HAND_ORIENTATION,
                ),
            )?;
            Ok((p, r))
        };
        let hands = match &mapping.arms {
            Some(arms) => Some([hand(&arms[0])?, hand(&arms[1])?]),
            None => None,
        };
        let head = match &mapping.head {
            Some(h) => Some(solver.add_task(
                &model,
                Task::frame_orientation(&h.name, h.end_frame, Quat::identity(), PRIORITY_HEAD),
            )?),
            None => None,
        };
        let base_side = if support == [false, true] {
            Side::Right
        } else {
            Side::Left
        };
        let level = mapping.level_sole_rotation[base_side.index()];
        let base = Base::new(
            mapping.legs[base_side.index()].end_frame,
            Iso3::from_parts(Vec3::zeros().into(), level),
        );
        let q = model.neutral();
        let kin = KinematicsScratch::new(&model);
        Ok(Self {
            model,
            mapping,
            normaliser,
            options,
            solver,
            tasks: TaskIds {
                feet,
                torso,
                chest,
                hands,
                head,
            },
            q,
            kin,
            base_side,
            base,
            hold: [None, None],
            base_switches: 0,
            last: None,
            last_step: StepReport::default(),
        })
    }

    /// The robot model.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// The checked mapping.
    pub fn mapping(&self) -> &Mapping {
        &self.mapping
    }

    /// The normalisation constants.
    pub fn normaliser(&self) -> &Normaliser {
        &self.normaliser
    }

    /// Current joint positions (actuator order).
    pub fn joints(&self) -> &JointVec {
        &self.q
    }

    /// The current base (support sole held fixed).
    pub fn base(&self) -> &Base {
        &self.base
    }

    /// The side of the base sole.
    pub fn base_side(&self) -> Side {
        self.base_side
    }

    /// The descriptors of the last frame.
    pub fn last_descriptors(&self) -> Option<&Descriptors> {
        self.last.as_ref()
    }

    /// The CLIK report of the last step.
    pub fn last_step_report(&self) -> &StepReport {
        &self.last_step
    }

    /// Times the base moved to the other foot.
    pub fn base_switches(&self) -> usize {
        self.base_switches
    }

    /// The CLIK solver (e.g. to add the balance layer's CoM task at [`PRIORITY_COM`], or
    /// to replace the torso-orientation target with the IMU's).
    pub fn solver_mut(&mut self) -> &mut ClikSolver {
        &mut self.solver
    }

    fn sole_pose(&mut self, side: Side) -> Result<Iso3, RetargetError> {
        self.model
            .forward_kinematics(&self.q, &self.base, &mut self.kin)?;
        let f = self.mapping.legs[side.index()].end_frame;
        Ok(self.kin.world_from_frame(f)?)
    }

    /// Retargets one human frame: `support` is the human's per-foot support (0 left),
    /// `dt_s` the time since the previous frame. Returns the errors after the step.
    pub fn step(
        &mut self,
        frame: &HumanFrame,
        support: [bool; 2],
        dt_s: f64,
    ) -> Result<FrameErrors, RetargetError> {
        self.update_base(support)?;
        let d = self
            .normaliser
            .descriptors(frame, self.base_side, &self.base.world_from_base)?;
        self.set_targets(&d)?;
        let k = self.options.iterations_per_frame;
        let dt = dt_s / k as f64;
        for _ in 0..k {
            self.last_step = self.solver.step(&self.model, &mut self.q, &self.base, dt)?;
        }
        self.last = Some(d);
        self.errors(&d)
    }

    fn update_base(&mut self, support: [bool; 2]) -> Result<(), RetargetError> {
        let wanted = match support {
            [true, false] => Some(Side::Left),
            [false, true] => Some(Side::Right),
            _ => None,
        };
        if let Some(side) = wanted {
            if side != self.base_side {
                let pose = self.sole_pose(side)?;
                let z = self.base.world_from_base.translation.vector.z;
                let level = &self.mapping.level_sole_rotation[side.index()];
                self.base = Base::new(
                    self.mapping.legs[side.index()].end_frame,
                    flat(&pose, level, z),
                );
                self.base_side = side;
                self.base_switches += 1;
            }
        }
        for side in [Side::Left, Side::Right] {
            let i = side.index();
            let supporting = support.get(i).copied().unwrap_or(false);
            if side == self.base_side || !supporting {
                self.hold[i] = None;
            } else if self.hold[i].is_none() {
                let pose = self.sole_pose(side)?;
                let z = self.base.world_from_base.translation.vector.z;
                self.hold[i] = Some(flat(&pose, &self.mapping.level_sole_rotation[i], z));
            }
        }
        Ok(())
    }

    fn set_targets(&mut self, d: &Descriptors) -> Result<(), RetargetError> {
        let s = &mut self.solver;
        for side in [Side::Left, Side::Right] {
            let i = side.index();
            let id = self.tasks.feet[i];
            if side == self.base_side {
                s.set_enabled(id, false)?;
                continue;
            }
            s.set_enabled(id, true)?;
            let end_point = self.mapping.legs[i].end_point_in_frame;
            match self.hold[i] {
                Some(h) => {
                    let p = h * nalgebra::Point3::from(end_point);
                    s.set_target(
                        id,
                        FrameTarget::Pose(Iso3::from_parts(p.coords.into(), h.rotation)),
                    )?;
                    s.set_priority(id, PRIORITY_SUPPORT_FOOT)?;
                }
                None => {
                    let t = &d.feet[i];
                    s.set_target(
                        id,
                        FrameTarget::Pose(Iso3::from_parts(t.point_in_world.into(), t.rotation)),
                    )?;
                    s.set_priority(id, PRIORITY_SWING_FOOT)?;
                }
            }
        }
        s.set_target(self.tasks.torso, FrameTarget::Pose(d.world_from_torso))?;
        if let Some(id) = self.tasks.chest {
            s.set_target(id, FrameTarget::Orientation(d.world_from_chest.rotation))?;
        }
        if let (Some(ids), Some(hands)) = (self.tasks.hands, d.hands) {
            for ((position, rotation), t) in ids.into_iter().zip(hands) {
                s.set_target(position, FrameTarget::Position(t.point_in_world))?;
                s.set_target(rotation, FrameTarget::Orientation(t.rotation))?;
            }
        }
        if let (Some(id), Some(t)) = (self.tasks.head, d.head) {
            s.set_target(id, FrameTarget::Orientation(t.rotation))?;
        }
        Ok(())
    }

    /// Errors of the current configuration against descriptors `d`.
    pub fn errors(&mut self, d: &Descriptors) -> Result<FrameErrors, RetargetError> {
        self.model
            .forward_kinematics(&self.q, &self.base, &mut self.kin)?;
        let kin = &self.kin;
        let err = |frame,
                   point: &Vec3,
                   t: &super::normalise::EndTarget|
         -> Result<(f64, f64), KinematicsError> {
            let w = kin.world_from_frame(frame)?;
            let p = w * nalgebra::Point3::from(*point);
            Ok((
                (p.coords - t.point_in_world).norm(),
                w.rotation.angle_to(&t.rotation),
            ))
        };
        let m = &self.mapping;
        let mut out = FrameErrors::default();
        for i in 0..2 {
            out.feet[i] = err(
                m.legs[i].end_frame,
                &m.legs[i].end_point_in_frame,
                &d.feet[i],
            )?;
        }
        if let (Some(arms), Some(hands)) = (&m.arms, &d.hands) {
            out.hands = Some([
                err(arms[0].end_frame, &arms[0].end_point_in_frame, &hands[0])?,
                err(arms[1].end_frame, &arms[1].end_point_in_frame, &hands[1])?,
            ]);
        }
        if let (Some(h), Some(t)) = (&m.head, &d.head) {
            out.head = Some(err(h.end_frame, &h.end_point_in_frame, t)?);
        }
        let placement_error = |frame, target: &Iso3| -> Result<(f64, f64), KinematicsError> {
            let w = kin.world_from_frame(frame)?;
            Ok((
                (w.translation.vector - target.translation.vector).norm(),
                w.rotation.angle_to(&target.rotation),
            ))
        };
        out.torso = placement_error(m.torso_frame, &d.world_from_torso)?;
        if let Some(c) = &m.chest {
            out.chest = Some(placement_error(c.frame, &d.world_from_chest)?);
        }
        Ok(out)
    }

    /// Applies CLIK damping and task weights from the next step on (does not allocate).
    pub fn set_tuning(&mut self, tuning: &RetargetTuning) -> Result<(), RetargetError> {
        tuning.validate()?;
        let params = tuning.clik_params(*self.solver.params());
        self.solver.set_params(params)?;
        let t = self.tasks;
        for id in t.feet {
            self.solver.set_weight(id, tuning.feet_weight)?;
        }
        self.solver.set_weight(t.torso, tuning.torso_weight)?;
        if let Some(id) = t.chest {
            self.solver.set_weight(id, tuning.torso_weight)?;
        }
        for (id, _) in t.hands.into_iter().flatten() {
            self.solver.set_weight(id, tuning.hands_weight)?;
        }
        if let Some(id) = t.head {
            self.solver.set_weight(id, tuning.head_weight)?;
        }
        self.options.clik = params;
        Ok(())
    }

    /// The CLIK parameters in use.
    pub fn clik_params(&self) -> &ClikParams {
        self.solver.params()
    }

    /// Settles on a frame without recording: `steps` CLIK steps of `dt_s`.
    pub fn settle(
        &mut self,
        frame: &HumanFrame,
        support: [bool; 2],
        dt_s: f64,
        steps: usize,
    ) -> Result<(), RetargetError> {
        self.update_base(support)?;
        for _ in 0..steps {
            let d =
                self.normaliser
                    .descriptors(frame, self.base_side, &self.base.world_from_base)?;
            self.set_targets(&d)?;
            self.solver
                .step(&self.model, &mut self.q, &self.base, dt_s)?;
        }
        Ok(())
    }
}

/// Output of [`retarget_clip`].
#[derive(Debug, Clone, PartialEq)]
pub struct RetargetOutput {
    /// Joint trajectories.
    pub trajectory: JointTrajectory,
    /// Report.
    pub report: RetargetReport,
}

fn stat(v: &mut [f64]) -> Stat {
    v.sort_by(f64::total_cmp);
    Stat {
        median: v.get(v.len() / 2).copied().unwrap_or(0.0),
        max: v.last().copied().unwrap_or(0.0),
    }
}

/// Counts (frame, joint) pairs outside the position limits and above the speed limits
/// (speeds by differences of consecutive rows over `dt_s`).
pub fn count_violations(model: &RobotModel, traj: &JointTrajectory) -> (usize, usize) {
    let lo = model.position_min().as_slice();
    let hi = model.position_max().as_slice();
    let vmax = model.velocity_max().as_slice();
    let mut joint = 0;
    let mut speed = 0;
    let mut prev: Option<(&[f64], f64)> = None;
    for (i, &t) in traj.t_s.iter().enumerate() {
        let Some(row) = traj.row(i) else { continue };
        for ((v, l), h) in row.iter().zip(lo).zip(hi) {
            if *v < l - 1e-9 || *v > h + 1e-9 || !v.is_finite() {
                joint += 1;
            }
        }
        if let Some((p, tp)) = prev {
            let dt = t - tp;
            for ((a, b), vm) in row.iter().zip(p).zip(vmax) {
                if (a - b).abs() > vm * dt * (1.0 + 1e-9) + 1e-12 {
                    speed += 1;
                }
            }
        }
        prev = Some((row, t));
    }
    (joint, speed)
}

/// Retargets a whole clip (see the module docs). `mapping_name` is copied to the report.
pub fn retarget_clip(
    model: &RobotModel,
    mapping: &Mapping,
    mapping_name: &str,
    clip: &HumanClip,
    options: &RetargetOptions,
) -> Result<RetargetOutput, RetargetError> {
    let first = clip
        .frames
        .first()
        .ok_or_else(|| RetargetError::EmptyClip {
            source_name: clip.meta.source.clone(),
        })?;
    let normaliser = Normaliser::calibrate(model, mapping, clip)?;
    let calibration = normaliser.calibration;
    let stance = estimate_clip(clip, &options.stance);
    let support_at = |i: usize| stance.support.get(i).copied().unwrap_or([true, true]);
    let mut rt = Retargeter::new(
        model.clone(),
        mapping.clone(),
        normaliser,
        *options,
        support_at(0),
    )?;
    let frame_dt = if clip.rate_hz > 0.0 {
        1.0 / clip.rate_hz
    } else {
        0.01
    };
    rt.settle(first, support_at(0), frame_dt, options.settle_steps)?;

    let n = clip.frames.len();
    let dof = model.dof();
    let mut traj = JointTrajectory {
        joint_names: model.joint_names().to_vec(),
        t_s: Vec::with_capacity(n),
        positions: Vec::with_capacity(n * dof),
    };
    let mut groups: BTreeMap<&str, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    let mut times = Vec::with_capacity(n);
    let mut prev_t = first.t_s - frame_dt;
    for (i, f) in clip.frames.iter().enumerate() {
        let dt = if f.t_s > prev_t {
            f.t_s - prev_t
        } else {
            frame_dt
        };
        prev_t = f.t_s;
        let start = Instant::now();
        let e = rt.step(f, support_at(i), dt)?;
        times.push(start.elapsed().as_secs_f64() * 1e6);
        traj.t_s.push(f.t_s);
        traj.positions.extend_from_slice(rt.joints().as_slice());
        let mut add = |g: &'static str, (p, r): (f64, f64)| {
            let entry = groups.entry(g).or_default();
            entry.0.push(p);
            entry.1.push(r);
        };
        add("feet", e.feet[0]);
        add("feet", e.feet[1]);
        for h in e.hands.into_iter().flatten() {
            add("hands", h);
        }
        if let Some(h) = e.head {
            add("head", h);
        }
        add("torso", e.torso);
        if let Some(c) = e.chest {
            add("chest", c);
        }
    }
    let (joint_limit_violations, velocity_limit_violations) = count_violations(model, &traj);
    let mut tracking_error_m = BTreeMap::new();
    let mut tracking_error_rad = BTreeMap::new();
    for (g, (mut p, mut r)) in groups {
        tracking_error_m.insert(g.to_owned(), stat(&mut p));
        tracking_error_rad.insert(g.to_owned(), stat(&mut r));
    }
    times.sort_by(f64::total_cmp);
    let p99 = times
        .get(((times.len() as f64) * 0.99).floor() as usize)
        .or(times.last())
        .copied()
        .unwrap_or(0.0);
    let report = RetargetReport {
        robot: model.name().to_owned(),
        mapping: mapping_name.to_owned(),
        calibration,
        frames: n,
        rate_hz: clip.rate_hz,
        joint_limit_violations,
        velocity_limit_violations,
        tracking_error_m,
        tracking_error_rad,
        solve_time_us: TimeStat {
            median: times.get(times.len() / 2).copied().unwrap_or(0.0),
            p99,
        },
        base_switches: rt.base_switches(),
        warnings: Vec::new(),
    };
    Ok(RetargetOutput {
        trajectory: traj,
        report,
    })
}

/// Position range given to a revolute joint whose URDF has no limits, rad (a half turn
/// each way: the IK cannot wind a joint around).
pub const DEFAULT_POSITION_LIMIT_RAD: f64 = std::f64::consts::PI;
/// Speed given to a joint whose URDF has none or an implausible one (above
/// [`PLAUSIBLE_VELOCITY_MAX_RAD_S`]), rad/s.
pub const DEFAULT_VELOCITY_LIMIT_RAD_S: f64 = 2.0 * std::f64::consts::PI;
/// Fastest joint speed taken from a URDF as written, rad/s (iCub's torso and neck carry
/// placeholders of 50000).
pub const PLAUSIBLE_VELOCITY_MAX_RAD_S: f64 = 100.0;

/// Loads a robot (see [`load_robot_with_warnings`]); warnings go to the log.
pub fn load_robot(path: Option<&Path>) -> Result<RobotModel, RetargetError> {
    let (model, warnings) = load_robot_with_warnings(path)?;
    for w in &warnings {
        tracing::warn!("{w}");
    }
    Ok(model)
}

/// Loads a robot: `None` is the embedded NAO V50; a URDF whose robot name is that of the
/// ROBOTIS OP3 gets the Dynamixel XM430-W350 speed and torque limits instead of the
/// URDF's placeholders (as [`RobotModel::robotis_op3`]). A revolute joint without position
/// limits gets ±[`DEFAULT_POSITION_LIMIT_RAD`], a joint without a plausible speed limit
/// [`DEFAULT_VELOCITY_LIMIT_RAD_S`]; each such change is returned as a warning.
pub fn load_robot_with_warnings(
    path: Option<&Path>,
) -> Result<(RobotModel, Vec<String>), RetargetError> {
    let Some(path) = path else {
        return Ok((RobotModel::nao_v50()?, Vec::new()));
    };
    let mut model = RobotModel::from_urdf_file(path)?;
    if model.name() == RobotModel::robotis_op3()?.name() {
        let names: Vec<String> = model.joint_names().to_vec();
        for (i, name) in names.iter().enumerate() {
            if let Some(mut lim) = model.limits(i) {
                lim.velocity_max = OP3_XM430_VELOCITY_MAX_RAD_S;
                lim.effort_max = OP3_XM430_EFFORT_MAX_NM;
                model.set_joint_limits(name, lim)?;
            }
        }
    }
    let warnings = default_missing_limits(&mut model, &path.display().to_string())?;
    Ok((model, warnings))
}

/// Gives joints without limits the stated defaults; one warning per kind of change.
fn default_missing_limits(
    model: &mut RobotModel,
    source: &str,
) -> Result<Vec<String>, RetargetError> {
    let names: Vec<String> = model.joint_names().to_vec();
    let (mut no_range, mut no_speed) = (Vec::new(), Vec::new());
    for (i, name) in names.iter().enumerate() {
        let Some(mut lim) = model.limits(i) else {
            continue;
        };
        let continuous = model
            .joints()
            .iter()
            .find(|j| &j.name == name)
            .is_some_and(|j| j.kind == crate::kinematics::JointKind::Continuous);
        let mut changed = false;
        let bounded = lim.position_min.is_finite() && lim.position_max.is_finite();
        if !(continuous || bounded) {
            lim.position_min = -DEFAULT_POSITION_LIMIT_RAD;
            lim.position_max = DEFAULT_POSITION_LIMIT_RAD;
            no_range.push(name.clone());
            changed = true;
        }
        let plausible =
            lim.velocity_max.is_finite() && lim.velocity_max <= PLAUSIBLE_VELOCITY_MAX_RAD_S;
        if !plausible {
            lim.velocity_max = DEFAULT_VELOCITY_LIMIT_RAD_S;
            no_speed.push(name.clone());
            changed = true;
        }
        if changed {
            model.set_joint_limits(name, lim)?;
        }
    }
    let mut warnings = Vec::new();
    if !no_range.is_empty() {
        warnings.push(format!(
            "{source}: {} joints have no position limits ({}); using ±{DEFAULT_POSITION_LIMIT_RAD:.4} rad",
            no_range.len(),
            no_range.join(", ")
        ));
    }
    if !no_speed.is_empty() {
        warnings.push(format!(
            "{source}: {} joints have no speed limit or one above {PLAUSIBLE_VELOCITY_MAX_RAD_S} rad/s ({}); using {DEFAULT_VELOCITY_LIMIT_RAD_S:.4} rad/s",
            no_speed.len(),
            no_speed.join(", ")
        ));
    }
    Ok(warnings)
}

/// Which mapping to use.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MappingChoice<'a> {
    /// The shipped mapping for NAO or OP3, automatic for other robots.
    Default,
    /// Inferred from the URDF ([`auto_mapping`]).
    Auto,
    /// A TOML file.
    File(&'a Path),
}

/// The mapping file for `model` and a name for reports.
pub fn choose_mapping(
    model: &RobotModel,
    choice: MappingChoice<'_>,
) -> Result<(MappingFile, String), RetargetError> {
    Ok(match choice {
        MappingChoice::File(p) => (MappingFile::load(p)?, p.display().to_string()),
        MappingChoice::Auto => (auto_mapping(model)?, "auto".to_owned()),
        MappingChoice::Default => {
            let nao = MappingFile::nao()?;
            let op3 = MappingFile::op3()?;
            if model.name().starts_with("NaoH25") {
                (nao, "shipped:assets/mappings/nao.toml".to_owned())
            } else if model.name() == op3.robot {
                (op3, "shipped:assets/mappings/op3.toml".to_owned())
            } else {
                (auto_mapping(model)?, "auto".to_owned())
            }
        }
    })
}

/// `mimic retarget`: loads the motion, the robot and the mapping, retargets, and writes
/// the CSV to `out` when given.
pub fn retarget_file(
    motion: &Path,
    robot: Option<&Path>,
    mapping: MappingChoice<'_>,
    out: Option<&Path>,
    options: &RetargetOptions,
) -> Result<RetargetOutput, RetargetError> {
    let clip = load_clip(motion)?;
    let (model, warnings) = load_robot_with_warnings(robot)?;
    let (file, name) = choose_mapping(&model, mapping)?;
    let resolved = file.resolve(&model)?;
    let mut output = retarget_clip(&model, &resolved, &name, &clip, options)?;
    output.report.warnings = warnings;
    if let Some(p) = out {
        output.trajectory.write_csv_file(p)?;
    }
    Ok(output)
}
