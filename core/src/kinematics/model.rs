//! [`RobotModel`]: the kinematic tree of a robot, built from a URDF (see `urdf.rs`, the
//! only place that reads URDF) and validated here.
//!
//! * Frames are the URDF links, in topological order (root first, `FrameId(0)`).
//! * Joints keep the URDF order; each has a [`JointCoupling`]: fixed, independent (an
//!   index into [`JointVec`](super::JointVec)) or mimic (multiplier and offset on an
//!   independent joint; chains of mimics are resolved here).
//! * Axes are unit vectors in the joint frame. Limits are rad (m for prismatic), rad/s,
//!   N m; a revolute joint whose `<limit>` is all zeros (absent) is unbounded, a zero
//!   velocity or effort limit means "not given" and becomes infinite.
//! * Inertials: mass (kg), centre of mass in the link frame (m), inertia about the centre
//!   of mass in link axes (kg m²).

use std::collections::HashMap;
use std::path::Path;

use nalgebra as na;

use super::joints::JointVec;
use super::KinematicsError;
use crate::spatial::{Iso3, Quat, Vec3};

/// NAO's 25 independent joints in LoLA (actuator) order.
pub const NAO_LOLA_JOINT_ORDER: [&str; 25] = [
    "HeadYaw",
    "HeadPitch",
    "LShoulderPitch",
    "LShoulderRoll",
    "LElbowYaw",
    "LElbowRoll",
    "LWristYaw",
    "LHipYawPitch",
    "LHipRoll",
    "LHipPitch",
    "LKneePitch",
    "LAnklePitch",
    "LAnkleRoll",
    "RHipRoll",
    "RHipPitch",
    "RKneePitch",
    "RAnklePitch",
    "RAnkleRoll",
    "RShoulderPitch",
    "RShoulderRoll",
    "RElbowYaw",
    "RElbowRoll",
    "RWristYaw",
    "LHand",
    "RHand",
];

/// ROBOTIS OP3 servo speed used instead of the URDF's placeholder 100 rad/s: Dynamixel
/// XM430-W350 no-load speed, 46 rev/min at 12 V (ROBOTIS e-manual) = 4.817 rad/s.
pub const OP3_XM430_VELOCITY_MAX_RAD_S: f64 = 46.0 * std::f64::consts::TAU / 60.0;
/// ROBOTIS OP3 servo torque used instead of the URDF's placeholder 1000: Dynamixel
/// XM430-W350 stall torque, 4.1 N m at 12 V (ROBOTIS e-manual).
pub const OP3_XM430_EFFORT_MAX_NM: f64 = 4.1;

const NAO_V50_URDF: &str = include_str!("../../../assets/nao/naoV50.urdf");
const NAO_V40_URDF: &str = include_str!("../../../assets/nao/naoV40.urdf");
const OP3_URDF: &str = include_str!("../../../assets/robots/robotis_op3.urdf");

/// Index of a frame (URDF link) in a [`RobotModel`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct FrameId(pub(crate) usize);

impl FrameId {
    /// Position in [`RobotModel::frames`].
    pub fn index(self) -> usize {
        self.0
    }
}

/// Mass properties of a link.
#[derive(Debug, Clone, PartialEq)]
pub struct Inertial {
    /// Mass in kg (0 for links without `<inertial>`).
    pub mass_kg: f64,
    /// Centre of mass in the link frame, m.
    pub com_in_link: Vec3,
    /// Inertia about the centre of mass, in link axes, kg m².
    pub inertia_in_link: na::Matrix3<f64>,
}

/// A frame: one URDF link.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Link name.
    pub name: String,
    /// Parent frame (`None` for the root).
    pub parent: Option<FrameId>,
    /// Index into [`RobotModel::joints`] of the joint whose child this link is.
    pub parent_joint: Option<usize>,
    /// Mass properties.
    pub inertial: Inertial,
    /// Mass of this link and everything below it, kg.
    pub subtree_mass_kg: f64,
}

/// URDF joint types that the model supports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis, bounded.
    Revolute,
    /// Rotation about the axis, unbounded.
    Continuous,
    /// Translation along the axis.
    Prismatic,
    /// Rigid.
    Fixed,
}

impl JointKind {
    /// True for revolute, continuous and prismatic joints.
    pub fn is_movable(self) -> bool {
        !matches!(self, JointKind::Fixed)
    }
}

/// Limits of one joint. Positions in rad (m for prismatic), velocity rad/s (m/s),
/// effort N m (N). Unbounded values are infinite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lower position limit.
    pub position_min: f64,
    /// Upper position limit.
    pub position_max: f64,
    /// Maximum speed (positive).
    pub velocity_max: f64,
    /// Maximum effort (positive).
    pub effort_max: f64,
}

impl JointLimits {
    /// No limits at all.
    pub const UNBOUNDED: JointLimits = JointLimits {
        position_min: f64::NEG_INFINITY,
        position_max: f64::INFINITY,
        velocity_max: f64::INFINITY,
        effort_max: f64::INFINITY,
    };
}

/// `<mimic>` as written in the URDF.
#[derive(Debug, Clone, PartialEq)]
pub struct MimicSpec {
    /// Joint followed.
    pub master: String,
    /// Multiplier (URDF default 1).
    pub multiplier: f64,
    /// Offset (URDF default 0), rad or m.
    pub offset: f64,
}

/// How a joint's position follows the independent joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JointCoupling {
    /// Fixed joint: no position.
    Fixed,
    /// An independent joint: `q_joint = q[index]`.
    Independent {
        /// Index in [`JointVec`].
        index: usize,
    },
    /// A mimic joint, resolved to an independent one: `q_joint = multiplier * q[index] + offset`.
    Mimic {
        /// Index in [`JointVec`] of the (ultimate) master.
        index: usize,
        /// Combined multiplier.
        multiplier: f64,
        /// Combined offset.
        offset: f64,
    },
}

impl JointCoupling {
    /// `(index, multiplier, offset)` for movable joints.
    pub fn linear_map(&self) -> Option<(usize, f64, f64)> {
        match *self {
            JointCoupling::Fixed => None,
            JointCoupling::Independent { index } => Some((index, 1.0, 0.0)),
            JointCoupling::Mimic {
                index,
                multiplier,
                offset,
            } => Some((index, multiplier, offset)),
        }
    }
}

/// A URDF joint.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    /// Joint name.
    pub name: String,
    /// Type.
    pub kind: JointKind,
    /// Parent frame.
    pub parent: FrameId,
    /// Child frame.
    pub child: FrameId,
    /// `<origin>`: the joint frame in the parent link frame.
    pub parent_from_joint: Iso3,
    /// Unit axis in the joint frame (x for fixed joints).
    pub axis: na::Unit<Vec3>,
    /// Limits (unbounded for fixed joints).
    pub limits: JointLimits,
    /// `<mimic>` as written.
    pub mimic: Option<MimicSpec>,
    /// Resolved coupling to the independent joints.
    pub coupling: JointCoupling,
}

// ----- neutral description, filled by urdf.rs -----

/// Joint type as read (crate-internal).
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum RawJointType {
    Revolute,
    Continuous,
    Prismatic,
    Fixed,
    Other(String),
}

#[derive(Debug, Clone)]
pub(crate) struct RawInertial {
    pub xyz: [f64; 3],
    pub rpy: [f64; 3],
    pub mass: f64,
    /// ixx, ixy, ixz, iyy, iyz, izz
    pub inertia: [f64; 6],
}

#[derive(Debug, Clone)]
pub(crate) struct RawLink {
    pub name: String,
    pub inertial: RawInertial,
}

#[derive(Debug, Clone)]
pub(crate) struct RawJoint {
    pub name: String,
    pub joint_type: RawJointType,
    pub parent: String,
    pub child: String,
    pub xyz: [f64; 3],
    pub rpy: [f64; 3],
    pub axis: [f64; 3],
    /// lower, upper, effort, velocity
    pub limit: [f64; 4],
    pub mimic: Option<(String, Option<f64>, Option<f64>)>,
}

#[derive(Debug, Clone)]
pub(crate) struct RawRobot {
    pub name: String,
    pub links: Vec<RawLink>,
    pub joints: Vec<RawJoint>,
}

// ----- precomputed forward-kinematics program -----

/// Direction of a joint axis, specialised for speed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum AxisDir {
    X(f64),
    Y(f64),
    Z(f64),
    General(Vec3),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Motion {
    Fixed,
    /// Revolute or continuous; `slot` indexes the (sin, cos) cache.
    Revolute {
        axis: AxisDir,
        slot: usize,
    },
    Prismatic {
        axis: Vec3,
        index: usize,
        multiplier: f64,
        offset: f64,
    },
}

/// One step of forward kinematics: frame `frame` from frame `parent` through `joint`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct FkStep {
    pub frame: usize,
    pub parent: usize,
    pub origin_rot: na::Matrix3<f64>,
    pub origin_rot_identity: bool,
    pub origin_trans: Vec3,
    pub origin_trans_zero: bool,
    pub motion: Motion,
}

/// A (sin, cos) slot: angle = multiplier * q[index] + offset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct AngleSlot {
    pub index: usize,
    pub multiplier: f64,
    pub offset: f64,
}

/// A movable joint as seen by the Jacobians: the child frame carries the joint point and
/// axis; `axis_in_child` is the axis in child-link coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct JacJoint {
    pub child: usize,
    pub parent: usize,
    pub index: usize,
    pub multiplier: f64,
    pub prismatic: bool,
    pub axis_in_child: Vec3,
    /// `axis_in_child`, specialised (a unit axis picks a column of the rotation).
    pub axis_dir: AxisDir,
    /// Mass of the child link's subtree, kg.
    pub subtree_mass_kg: f64,
}

impl AxisDir {
    /// The axis in world axes for a frame whose rotation is `world_from_child`.
    #[inline]
    pub(crate) fn in_world(&self, world_from_child: &na::Matrix3<f64>) -> Vec3 {
        match *self {
            AxisDir::X(s) => world_from_child.column(0) * s,
            AxisDir::Y(s) => world_from_child.column(1) * s,
            AxisDir::Z(s) => world_from_child.column(2) * s,
            AxisDir::General(a) => world_from_child * a,
        }
    }
}

/// The kinematic model of a robot.
#[derive(Debug, Clone)]
pub struct RobotModel {
    name: String,
    frames: Vec<Frame>,
    frame_by_name: HashMap<String, FrameId>,
    joints: Vec<Joint>,
    joint_names: Vec<String>,
    joint_index_by_name: HashMap<String, usize>,
    indep_urdf_joint: Vec<usize>,
    position_min: JointVec,
    position_max: JointVec,
    velocity_max: JointVec,
    effort_max: JointVec,
    total_mass_kg: f64,
    pub(crate) steps: Vec<FkStep>,
    pub(crate) slots: Vec<AngleSlot>,
    /// Per frame: the movable joint directly above it (index into `jac_joints`).
    pub(crate) frame_jac_joint: Vec<Option<usize>>,
    /// Per frame: the nearest ancestor frame (or itself excluded) whose parent joint is
    /// movable, i.e. where the walk up the tree continues.
    pub(crate) jac_joints: Vec<JacJoint>,
    /// Links with mass: (frame, mass kg, mass times the centre of mass in link axes).
    pub(crate) mass_frames: Vec<(usize, f64, Vec3)>,
    /// (frame, parent) of the steps whose subtree has mass, in step order.
    pub(crate) mass_links: Vec<(usize, usize)>,
}

impl RobotModel {
    /// The embedded NAO V50 model (`assets/nao/naoV50.urdf`), LoLA joint order.
    pub fn nao_v50() -> Result<Self, KinematicsError> {
        Self::from_urdf_str(NAO_V50_URDF)
    }

    /// The embedded NAO V40 model (`assets/nao/naoV40.urdf`), LoLA joint order.
    pub fn nao_v40() -> Result<Self, KinematicsError> {
        Self::from_urdf_str(NAO_V40_URDF)
    }

    /// The embedded ROBOTIS OP3 model (`assets/robots/robotis_op3.urdf`), URDF joint
    /// order, with the placeholder velocity/effort limits of its URDF replaced by the
    /// Dynamixel XM430-W350 figures [`OP3_XM430_VELOCITY_MAX_RAD_S`] and
    /// [`OP3_XM430_EFFORT_MAX_NM`] (position limits kept: ±0.9π).
    pub fn robotis_op3() -> Result<Self, KinematicsError> {
        let mut m = Self::from_urdf_str(OP3_URDF)?;
        for i in 0..m.dof() {
            let Some(&j) = m.indep_urdf_joint.get(i) else {
                continue;
            };
            let Some(joint) = m.joints.get(j) else {
                continue;
            };
            let mut lim = joint.limits;
            lim.velocity_max = OP3_XM430_VELOCITY_MAX_RAD_S;
            lim.effort_max = OP3_XM430_EFFORT_MAX_NM;
            let name = joint.name.clone();
            m.set_joint_limits(&name, lim)?;
        }
        Ok(m)
    }

    /// Parses URDF text. Joint order: LoLA when the independent joints are NAO's 25,
    /// otherwise the URDF order of non-mimic movable joints.
    pub fn from_urdf_str(text: &str) -> Result<Self, KinematicsError> {
        let raw = super::urdf::parse_str(text, "<string>")?;
        Self::from_raw(&raw, None)
    }

    /// Parses URDF text with an explicit independent-joint order (every independent joint
    /// exactly once).
    pub fn from_urdf_str_with_order(text: &str, order: &[&str]) -> Result<Self, KinematicsError> {
        let raw = super::urdf::parse_str(text, "<string>")?;
        Self::from_raw(&raw, Some(order))
    }

    /// Reads a URDF file (see [`RobotModel::from_urdf_str`]).
    pub fn from_urdf_file(path: &Path) -> Result<Self, KinematicsError> {
        let raw = super::urdf::parse_file(path)?;
        Self::from_raw(&raw, None)
    }

    /// Reads a URDF file with an explicit joint order.
    pub fn from_urdf_file_with_order(path: &Path, order: &[&str]) -> Result<Self, KinematicsError> {
        let raw = super::urdf::parse_file(path)?;
        Self::from_raw(&raw, Some(order))
    }

    /// Robot name (`<robot name>`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Number of independent joints (length of a [`JointVec`]).
    pub fn dof(&self) -> usize {
        self.joint_names.len()
    }

    /// Independent joint names in actuator order.
    pub fn joint_names(&self) -> &[String] {
        &self.joint_names
    }

    /// Index in a [`JointVec`] of the named independent joint.
    pub fn joint_index(&self, name: &str) -> Result<usize, KinematicsError> {
        self.joint_index_by_name
            .get(name)
            .copied()
            .ok_or_else(|| KinematicsError::UnknownJoint {
                joint: name.to_owned(),
            })
    }

    /// The URDF joint behind independent joint `index`.
    pub fn independent_joint(&self, index: usize) -> Option<&Joint> {
        self.indep_urdf_joint
            .get(index)
            .and_then(|&j| self.joints.get(j))
    }

    /// All URDF joints (fixed and mimic included), URDF order.
    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    /// A URDF joint by name.
    pub fn urdf_joint(&self, name: &str) -> Option<&Joint> {
        self.joints.iter().find(|j| j.name == name)
    }

    /// All frames in topological order (root first).
    pub fn frames(&self) -> &[Frame] {
        &self.frames
    }

    /// Frame by id.
    pub fn frame(&self, id: FrameId) -> Result<&Frame, KinematicsError> {
        self.frames
            .get(id.0)
            .ok_or(KinematicsError::FrameOutOfRange {
                index: id.0,
                count: self.frames.len(),
            })
    }

    /// Frame id by link name.
    pub fn frame_id(&self, name: &str) -> Result<FrameId, KinematicsError> {
        self.frame_by_name
            .get(name)
            .copied()
            .ok_or_else(|| KinematicsError::UnknownFrame {
                frame: name.to_owned(),
            })
    }

    /// Name of a frame (`""` for an id out of range).
    pub fn frame_name(&self, id: FrameId) -> &str {
        self.frames.get(id.0).map_or("", |f| f.name.as_str())
    }

    /// The root frame (URDF root link; NAO: `base_link`, rigidly the torso).
    pub fn root(&self) -> FrameId {
        FrameId(0)
    }

    /// Number of frames.
    pub fn frame_count(&self) -> usize {
        self.frames.len()
    }

    /// Total mass in kg (all links, root included).
    pub fn total_mass_kg(&self) -> f64 {
        self.total_mass_kg
    }

    /// Lower position limits in actuator order.
    pub fn position_min(&self) -> &JointVec {
        &self.position_min
    }

    /// Upper position limits in actuator order.
    pub fn position_max(&self) -> &JointVec {
        &self.position_max
    }

    /// Speed limits (rad/s) in actuator order.
    pub fn velocity_max(&self) -> &JointVec {
        &self.velocity_max
    }

    /// Effort limits in actuator order.
    pub fn effort_max(&self) -> &JointVec {
        &self.effort_max
    }

    /// Limits of independent joint `index`.
    pub fn limits(&self, index: usize) -> Option<JointLimits> {
        self.independent_joint(index).map(|j| j.limits)
    }

    /// Replaces the limits of a joint (independent or not), e.g. servo data that the URDF
    /// lacks. Checked like URDF limits.
    pub fn set_joint_limits(
        &mut self,
        name: &str,
        limits: JointLimits,
    ) -> Result<(), KinematicsError> {
        check_limits(name, &limits)?;
        let Some(j) = self.joints.iter().position(|j| j.name == name) else {
            return Err(KinematicsError::UnknownJoint {
                joint: name.to_owned(),
            });
        };
        if let Some(joint) = self.joints.get_mut(j) {
            joint.limits = limits;
        }
        if let Some(i) = self.indep_urdf_joint.iter().position(|&u| u == j) {
            self.position_min.set(i, limits.position_min)?;
            self.position_max.set(i, limits.position_max)?;
            self.velocity_max.set(i, limits.velocity_max)?;
            self.effort_max.set(i, limits.effort_max)?;
        }
        Ok(())
    }

    /// All zeros, clamped into the position limits.
    pub fn neutral(&self) -> JointVec {
        let mut q = JointVec::zeros(self);
        self.clamp_to_limits(&mut q);
        q
    }

    /// Clamps `q` into the position limits (no-op on a length mismatch).
    pub fn clamp_to_limits(&self, q: &mut JointVec) {
        let lo = self.position_min.as_slice();
        let hi = self.position_max.as_slice();
        for ((v, &l), &h) in q.as_mut_slice().iter_mut().zip(lo).zip(hi) {
            *v = v.clamp(l, h);
        }
    }

    /// True when `q` has the right length and is within the limits (with `tol`).
    pub fn within_limits(&self, q: &JointVec, tol: f64) -> bool {
        q.len() == self.dof()
            && q.as_slice()
                .iter()
                .zip(self.position_min.as_slice())
                .zip(self.position_max.as_slice())
                .all(|((&v, &l), &h)| v >= l - tol && v <= h + tol)
    }

    /// Positions of every URDF joint (URDF order; fixed joints 0, mimic joints from their
    /// masters) into `out` (length [`RobotModel::joints`]`.len()`).
    pub fn urdf_joint_positions(
        &self,
        q: &JointVec,
        out: &mut [f64],
    ) -> Result<(), KinematicsError> {
        super::joints::check_len("joint vector", self.dof(), q.len())?;
        super::joints::check_len("URDF joint buffer", self.joints.len(), out.len())?;
        for (o, j) in out.iter_mut().zip(&self.joints) {
            *o = match j.coupling.linear_map() {
                Some((i, a, b)) => a * q.get(i).unwrap_or(0.0) + b,
                None => 0.0,
            };
        }
        Ok(())
    }

    // ----- construction -----

    pub(crate) fn from_raw(
        raw: &RawRobot,
        order: Option<&[&str]>,
    ) -> Result<Self, KinematicsError> {
        validate_numbers(raw)?;
        if raw.links.is_empty() {
            return Err(KinematicsError::NoLinks);
        }
        let topology = Topology::of(raw)?;
        let (kinds, axes, limits) = joint_geometry(raw)?;
        let (couplings, chosen) = resolve_couplings(raw, &topology, &kinds, order)?;
        let frames = build_frames(raw, &topology)?;
        let total_mass_kg = frames.first().map_or(0.0, |f| f.subtree_mass_kg);
        let joints = build_joints(raw, &topology, (&kinds, &axes, &limits), &couplings)?;
        let fk = FkProgram::of(raw, &frames, &joints);

        // Independent joint tables.
        let joint_names: Vec<String> = chosen
            .iter()
            .filter_map(|&ji| raw.joints.get(ji).map(|j| j.name.clone()))
            .collect();
        let joint_index_by_name = joint_names
            .iter()
            .enumerate()
            .map(|(i, n)| (n.clone(), i))
            .collect();
        let pick = |f: fn(&JointLimits) -> f64| {
            let v: Vec<f64> = chosen
                .iter()
                .map(|&ji| limits.get(ji).map_or(0.0, f))
                .collect();
            JointVec::from_values(v)
        };
        let frame_by_name = frames
            .iter()
            .enumerate()
            .map(|(i, f)| (f.name.clone(), FrameId(i)))
            .collect();
        Ok(Self {
            name: raw.name.clone(),
            position_min: pick(|l| l.position_min),
            position_max: pick(|l| l.position_max),
            velocity_max: pick(|l| l.velocity_max),
            effort_max: pick(|l| l.effort_max),
            frames,
            frame_by_name,
            joints,
            joint_names,
            joint_index_by_name,
            indep_urdf_joint: chosen,
            total_mass_kg,
            steps: fk.steps,
            slots: fk.slots,
            frame_jac_joint: fk.frame_jac_joint,
            jac_joints: fk.jac_joints,
            mass_frames: fk.mass_frames,
            mass_links: fk.mass_links,
        })
    }
}

/// The tree of a URDF: links by name, each joint's endpoints, each link's parent joint, and
/// the links in breadth-first order from the root (the frame order).
struct Topology<'a> {
    joint_by_name: HashMap<&'a str, usize>,
    parent_joint_of_link: Vec<Option<usize>>,
    /// `(parent link, child link)` of every joint.
    endpoints: Vec<(usize, usize)>,
    /// Links in frame order.
    order_links: Vec<usize>,
    /// The frame of every link.
    frame_of_link: Vec<Option<usize>>,
}

impl<'a> Topology<'a> {
    /// The tree of `raw`: unique link and joint names, known endpoints, one parent per link,
    /// one root, no cycle.
    fn of(raw: &'a RawRobot) -> Result<Self, KinematicsError> {
        let mut link_by_name: HashMap<&str, usize> = HashMap::new();
        for (i, l) in raw.links.iter().enumerate() {
            if link_by_name.insert(l.name.as_str(), i).is_some() {
                return Err(KinematicsError::DuplicateLink {
                    link: l.name.clone(),
                });
            }
        }
        let mut joint_by_name: HashMap<&str, usize> = HashMap::new();
        let mut parent_joint_of_link: Vec<Option<usize>> = vec![None; raw.links.len()];
        let mut children_of_link: Vec<Vec<usize>> = vec![Vec::new(); raw.links.len()];
        let mut endpoints: Vec<(usize, usize)> = Vec::with_capacity(raw.joints.len());
        for (ji, j) in raw.joints.iter().enumerate() {
            if joint_by_name.insert(j.name.as_str(), ji).is_some() {
                return Err(KinematicsError::DuplicateJoint {
                    joint: j.name.clone(),
                });
            }
            let parent = *link_by_name.get(j.parent.as_str()).ok_or_else(|| {
                KinematicsError::UnknownLink {
                    joint: j.name.clone(),
                    role: "parent",
                    link: j.parent.clone(),
                }
            })?;
            let child = *link_by_name.get(j.child.as_str()).ok_or_else(|| {
                KinematicsError::UnknownLink {
                    joint: j.name.clone(),
                    role: "child",
                    link: j.child.clone(),
                }
            })?;
            if parent == child {
                return Err(KinematicsError::Cycle {
                    link: j.child.clone(),
                });
            }
            if let Some(slot) = parent_joint_of_link.get_mut(child) {
                if let Some(first) = *slot {
                    return Err(KinematicsError::MultipleParents {
                        link: j.child.clone(),
                        first_joint: raw
                            .joints
                            .get(first)
                            .map(|f| f.name.clone())
                            .unwrap_or_default(),
                        second_joint: j.name.clone(),
                    });
                }
                *slot = Some(ji);
            }
            if let Some(c) = children_of_link.get_mut(parent) {
                c.push(ji);
            }
            endpoints.push((parent, child));
        }
        let (order_links, frame_of_link) =
            Self::breadth_first(raw, &parent_joint_of_link, &children_of_link, &endpoints)?;
        Ok(Topology {
            joint_by_name,
            parent_joint_of_link,
            endpoints,
            order_links,
            frame_of_link,
        })
    }

    /// The links in breadth-first order from the one root, and the frame of every link.
    fn breadth_first(
        raw: &RawRobot,
        parent_joint_of_link: &[Option<usize>],
        children_of_link: &[Vec<usize>],
        endpoints: &[(usize, usize)],
    ) -> Result<(Vec<usize>, Vec<Option<usize>>), KinematicsError> {
        let roots: Vec<usize> = (0..raw.links.len())
            .filter(|&i| parent_joint_of_link.get(i).is_some_and(|p| p.is_none()))
            .collect();
        let root = match roots.as_slice() {
            [] => {
                return Err(KinematicsError::Cycle {
                    link: raw
                        .links
                        .first()
                        .map(|l| l.name.clone())
                        .unwrap_or_default(),
                })
            }
            [r] => *r,
            many => {
                return Err(KinematicsError::MultipleRoots {
                    roots: many
                        .iter()
                        .filter_map(|&i| raw.links.get(i).map(|l| l.name.clone()))
                        .collect(),
                })
            }
        };
        let mut order_links: Vec<usize> = Vec::with_capacity(raw.links.len());
        let mut frame_of_link: Vec<Option<usize>> = vec![None; raw.links.len()];
        order_links.push(root);
        if let Some(f) = frame_of_link.get_mut(root) {
            *f = Some(0);
        }
        let mut head = 0;
        while let Some(&link) = order_links.get(head) {
            head += 1;
            let Some(children) = children_of_link.get(link) else {
                continue;
            };
            for &ji in children {
                let Some(&(_, child)) = endpoints.get(ji) else {
                    continue;
                };
                if let Some(slot) = frame_of_link.get_mut(child) {
                    if slot.is_none() {
                        *slot = Some(order_links.len());
                        order_links.push(child);
                    }
                }
            }
        }
        if order_links.len() != raw.links.len() {
            let stray = frame_of_link
                .iter()
                .position(|f| f.is_none())
                .and_then(|i| raw.links.get(i))
                .map(|l| l.name.clone())
                .unwrap_or_default();
            return Err(KinematicsError::Cycle { link: stray });
        }
        Ok((order_links, frame_of_link))
    }

    /// The frame index of a link.
    fn frame_index(&self, link: usize) -> usize {
        self.frame_of_link.get(link).copied().flatten().unwrap_or(0)
    }
}

/// Every joint's kind, unit axis and limits, checked.
#[allow(clippy::type_complexity)]
fn joint_geometry(
    raw: &RawRobot,
) -> Result<(Vec<JointKind>, Vec<na::Unit<Vec3>>, Vec<JointLimits>), KinematicsError> {
    let mut kinds = Vec::with_capacity(raw.joints.len());
    let mut axes = Vec::with_capacity(raw.joints.len());
    let mut limits = Vec::with_capacity(raw.joints.len());
    for j in &raw.joints {
        let kind = match &j.joint_type {
            RawJointType::Revolute => JointKind::Revolute,
            RawJointType::Continuous => JointKind::Continuous,
            RawJointType::Prismatic => JointKind::Prismatic,
            RawJointType::Fixed => JointKind::Fixed,
            RawJointType::Other(t) => {
                return Err(KinematicsError::UnsupportedJointType {
                    joint: j.name.clone(),
                    joint_type: t.clone(),
                })
            }
        };
        let a = Vec3::new(j.axis[0], j.axis[1], j.axis[2]);
        let axis = if kind.is_movable() {
            let n = a.norm();
            if n < 1e-9 {
                return Err(KinematicsError::ZeroAxis {
                    joint: j.name.clone(),
                });
            }
            na::Unit::new_unchecked(a / n)
        } else {
            Vec3::x_axis()
        };
        let lim = joint_limits(kind, j.limit);
        check_limits(&j.name, &lim)?;
        kinds.push(kind);
        axes.push(axis);
        limits.push(lim);
    }

    Ok((kinds, axes, limits))
}

/// The couplings of the joints: the independent ones numbered in `order` (or URDF order), mimic
/// joints resolved through their chains to an independent one; returns the couplings and the
/// URDF index of every independent joint in order.
fn resolve_couplings(
    raw: &RawRobot,
    topology: &Topology<'_>,
    kinds: &[JointKind],
    order: Option<&[&str]>,
) -> Result<(Vec<JointCoupling>, Vec<usize>), KinematicsError> {
    let mut couplings = vec![JointCoupling::Fixed; raw.joints.len()];
    let mut indep_urdf: Vec<usize> = Vec::new();
    for (ji, j) in raw.joints.iter().enumerate() {
        if kinds.get(ji).is_some_and(|k| k.is_movable()) && j.mimic.is_none() {
            indep_urdf.push(ji);
        }
    }
    let indep_names_urdf: Vec<&str> = indep_urdf
        .iter()
        .filter_map(|&ji| raw.joints.get(ji).map(|j| j.name.as_str()))
        .collect();
    let chosen: Vec<usize> = choose_order(&indep_names_urdf, order)?
        .into_iter()
        .filter_map(|k| indep_urdf.get(k).copied())
        .collect();
    for (i, &ji) in chosen.iter().enumerate() {
        if let Some(c) = couplings.get_mut(ji) {
            *c = JointCoupling::Independent { index: i };
        }
    }
    for (ji, j) in raw.joints.iter().enumerate() {
        if j.mimic.is_none() || !kinds.get(ji).is_some_and(|k| k.is_movable()) {
            continue;
        }
        let mut a = 1.0;
        let mut b = 0.0;
        let mut cur = ji;
        let mut hops = 0;
        while let Some((cj, Some((master, mult, off)))) =
            raw.joints.get(cur).map(|cj| (cj, &cj.mimic))
        {
            let m = mult.unwrap_or(1.0);
            let o = off.unwrap_or(0.0);
            // q_cur = m q_master + o; q_j = a q_cur + b
            b += a * o;
            a *= m;
            let Some(&mi) = topology.joint_by_name.get(master.as_str()) else {
                return Err(KinematicsError::MimicUnknownJoint {
                    joint: cj.name.clone(),
                    master: master.clone(),
                });
            };
            if !kinds.get(mi).is_some_and(|k| k.is_movable()) {
                return Err(KinematicsError::MimicUnknownJoint {
                    joint: cj.name.clone(),
                    master: master.clone(),
                });
            }
            cur = mi;
            hops += 1;
            if hops > raw.joints.len() {
                return Err(KinematicsError::MimicCycle {
                    joint: j.name.clone(),
                });
            }
        }
        let index = match couplings.get(cur) {
            Some(JointCoupling::Independent { index }) => *index,
            _ => {
                return Err(KinematicsError::MimicCycle {
                    joint: j.name.clone(),
                })
            }
        };
        if let Some(c) = couplings.get_mut(ji) {
            *c = JointCoupling::Mimic {
                index,
                multiplier: a,
                offset: b,
            };
        }
    }

    Ok((couplings, chosen))
}

/// A frame per link in frame order, with its inertial in the link frame and the mass of its
/// subtree.
fn build_frames(raw: &RawRobot, topology: &Topology<'_>) -> Result<Vec<Frame>, KinematicsError> {
    let mut frames: Vec<Frame> = Vec::with_capacity(raw.links.len());
    for &li in &topology.order_links {
        let Some(l) = raw.links.get(li) else { continue };
        let pj = topology.parent_joint_of_link.get(li).copied().flatten();
        let parent = pj
            .and_then(|ji| topology.endpoints.get(ji))
            .map(|&(p, _)| FrameId(topology.frame_index(p)));
        let ri = &l.inertial;
        let rot = rpy_matrix(ri.rpy);
        let [ixx, ixy, ixz, iyy, iyz, izz] = ri.inertia;
        let i_local = na::Matrix3::new(ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz);
        if ri.mass < 0.0 {
            return Err(KinematicsError::NegativeMass {
                link: l.name.clone(),
                mass_kg: ri.mass,
            });
        }
        frames.push(Frame {
            name: l.name.clone(),
            parent,
            parent_joint: pj,
            inertial: Inertial {
                mass_kg: ri.mass,
                com_in_link: Vec3::new(ri.xyz[0], ri.xyz[1], ri.xyz[2]),
                inertia_in_link: rot * i_local * rot.transpose(),
            },
            subtree_mass_kg: 0.0,
        });
    }
    for i in (0..frames.len()).rev() {
        let (m, parent) = match frames.get(i) {
            Some(f) => (f.inertial.mass_kg + f.subtree_mass_kg, f.parent),
            None => continue,
        };
        if let Some(f) = frames.get_mut(i) {
            f.subtree_mass_kg = m;
        }
        if let Some(p) = parent.and_then(|p| frames.get_mut(p.0)) {
            p.subtree_mass_kg += m;
        }
    }

    Ok(frames)
}

/// The model's joints from the URDF's, with their kinds, axes, limits and couplings.
fn build_joints(
    raw: &RawRobot,
    topology: &Topology<'_>,
    (kinds, axes, limits): (&[JointKind], &[na::Unit<Vec3>], &[JointLimits]),
    couplings: &[JointCoupling],
) -> Result<Vec<Joint>, KinematicsError> {
    let mut joints = Vec::with_capacity(raw.joints.len());
    for (ji, j) in raw.joints.iter().enumerate() {
        let &(p, c) = topology.endpoints.get(ji).ok_or(KinematicsError::NoLinks)?;
        let rot =
            Quat::from_rotation_matrix(&na::Rotation3::from_matrix_unchecked(rpy_matrix(j.rpy)));
        joints.push(Joint {
            name: j.name.clone(),
            kind: kinds.get(ji).copied().unwrap_or(JointKind::Fixed),
            parent: FrameId(topology.frame_index(p)),
            child: FrameId(topology.frame_index(c)),
            parent_from_joint: Iso3::from_parts(
                na::Translation3::new(j.xyz[0], j.xyz[1], j.xyz[2]),
                rot,
            ),
            axis: axes.get(ji).copied().unwrap_or_else(Vec3::x_axis),
            limits: limits.get(ji).copied().unwrap_or(JointLimits::UNBOUNDED),
            mimic: j.mimic.as_ref().map(|(m, a, b)| MimicSpec {
                master: m.clone(),
                multiplier: a.unwrap_or(1.0),
                offset: b.unwrap_or(0.0),
            }),
            coupling: couplings.get(ji).copied().unwrap_or(JointCoupling::Fixed),
        });
    }

    Ok(joints)
}

/// The forward-kinematics program of a model: a step per moving frame, the shared angle
/// slots, the Jacobian's joints, and the frames and links that carry mass.
struct FkProgram {
    steps: Vec<FkStep>,
    slots: Vec<AngleSlot>,
    frame_jac_joint: Vec<Option<usize>>,
    jac_joints: Vec<JacJoint>,
    mass_frames: Vec<(usize, f64, Vec3)>,
    mass_links: Vec<(usize, usize)>,
}

impl FkProgram {
    fn of(raw: &RawRobot, frames: &[Frame], joints: &[Joint]) -> Self {
        let mut slots: Vec<AngleSlot> = Vec::new();
        let mut steps = Vec::with_capacity(frames.len().saturating_sub(1));
        let mut frame_jac_joint = vec![None; frames.len()];
        let mut jac_joints = Vec::new();
        for (fi, f) in frames.iter().enumerate().skip(1) {
            let (Some(ji), Some(parent)) = (f.parent_joint, f.parent) else {
                continue;
            };
            let (Some(rj), Some(joint)) = (raw.joints.get(ji), joints.get(ji)) else {
                continue;
            };
            let origin_rot = rpy_matrix(rj.rpy);
            let origin_rot_identity = rj.rpy == [0.0; 3];
            let axis = joint.axis.into_inner();
            let motion = match (joint.kind, joint.coupling.linear_map()) {
                (
                    JointKind::Revolute | JointKind::Continuous,
                    Some((index, multiplier, offset)),
                ) => {
                    let slot = AngleSlot {
                        index,
                        multiplier,
                        offset,
                    };
                    let s = match slots.iter().position(|x| *x == slot) {
                        Some(s) => s,
                        None => {
                            slots.push(slot);
                            slots.len() - 1
                        }
                    };
                    Motion::Revolute {
                        axis: axis_dir(axis),
                        slot: s,
                    }
                }
                (JointKind::Prismatic, Some((index, multiplier, offset))) => Motion::Prismatic {
                    axis,
                    index,
                    multiplier,
                    offset,
                },
                _ => Motion::Fixed,
            };
            if let Some((index, multiplier, _)) = joint.coupling.linear_map() {
                if let Some(slot) = frame_jac_joint.get_mut(fi) {
                    *slot = Some(jac_joints.len());
                }
                jac_joints.push(JacJoint {
                    child: fi,
                    parent: parent.0,
                    index,
                    multiplier,
                    prismatic: joint.kind == JointKind::Prismatic,
                    axis_in_child: axis,
                    axis_dir: axis_dir(axis),
                    subtree_mass_kg: 0.0,
                });
            }
            steps.push(FkStep {
                frame: fi,
                parent: parent.0,
                origin_rot,
                origin_rot_identity,
                origin_trans: Vec3::new(rj.xyz[0], rj.xyz[1], rj.xyz[2]),
                origin_trans_zero: rj.xyz == [0.0; 3],
                motion,
            });
        }
        let mass_frames = frames
            .iter()
            .enumerate()
            .filter(|(_, f)| f.inertial.mass_kg > 0.0)
            .map(|(i, f)| {
                (
                    i,
                    f.inertial.mass_kg,
                    f.inertial.com_in_link * f.inertial.mass_kg,
                )
            })
            .collect();
        let mass_links = steps
            .iter()
            .filter(|s| frames.get(s.frame).is_some_and(|f| f.subtree_mass_kg > 0.0))
            .map(|s| (s.frame, s.parent))
            .collect();
        for jj in &mut jac_joints {
            jj.subtree_mass_kg = frames.get(jj.child).map_or(0.0, |f| f.subtree_mass_kg);
        }

        FkProgram {
            steps,
            slots,
            frame_jac_joint,
            jac_joints,
            mass_frames,
            mass_links,
        }
    }
}

impl JointVec {
    pub(crate) fn from_values(v: Vec<f64>) -> Self {
        let mut q = JointVec::zeros_len(v.len());
        q.as_mut_slice().copy_from_slice(&v);
        q
    }
}

/// Index permutation into `urdf_names` for the independent joints.
fn choose_order(
    urdf_names: &[&str],
    order: Option<&[&str]>,
) -> Result<Vec<usize>, KinematicsError> {
    let find = |n: &str| urdf_names.iter().position(|u| *u == n);
    let explicit: Option<&[&str]> = match order {
        Some(o) => Some(o),
        None => {
            let is_nao = urdf_names.len() == NAO_LOLA_JOINT_ORDER.len()
                && NAO_LOLA_JOINT_ORDER.iter().all(|n| find(n).is_some());
            is_nao.then_some(&NAO_LOLA_JOINT_ORDER[..])
        }
    };
    let Some(explicit) = explicit else {
        return Ok((0..urdf_names.len()).collect());
    };
    let mut out = Vec::with_capacity(explicit.len());
    for n in explicit {
        let k = find(n).ok_or_else(|| KinematicsError::UnknownJointInOrder {
            joint: (*n).to_owned(),
        })?;
        if out.contains(&k) {
            return Err(KinematicsError::BadJointOrder {
                expected: urdf_names.len(),
                joint: (*n).to_owned(),
            });
        }
        out.push(k);
    }
    if let Some(missing) = urdf_names
        .iter()
        .enumerate()
        .find(|(k, _)| !out.contains(k))
    {
        return Err(KinematicsError::BadJointOrder {
            expected: urdf_names.len(),
            joint: (*missing.1).to_owned(),
        });
    }
    Ok(out)
}

fn joint_limits(kind: JointKind, [lower, upper, effort, velocity]: [f64; 4]) -> JointLimits {
    let unspecified = |v: f64| if v == 0.0 { f64::INFINITY } else { v };
    match kind {
        JointKind::Fixed => JointLimits::UNBOUNDED,
        JointKind::Continuous => JointLimits {
            velocity_max: unspecified(velocity),
            effort_max: unspecified(effort),
            ..JointLimits::UNBOUNDED
        },
        JointKind::Revolute | JointKind::Prismatic => {
            let absent = lower == 0.0 && upper == 0.0;
            JointLimits {
                position_min: if absent { f64::NEG_INFINITY } else { lower },
                position_max: if absent { f64::INFINITY } else { upper },
                velocity_max: unspecified(velocity),
                effort_max: unspecified(effort),
            }
        }
    }
}

fn check_limits(joint: &str, l: &JointLimits) -> Result<(), KinematicsError> {
    let bad = |message: String| {
        Err(KinematicsError::InvalidLimits {
            joint: joint.to_owned(),
            message,
        })
    };
    if l.position_min.is_nan()
        || l.position_max.is_nan()
        || l.velocity_max.is_nan()
        || l.effort_max.is_nan()
    {
        return bad("NaN limit".to_owned());
    }
    if l.position_min > l.position_max {
        return bad(format!(
            "lower {} > upper {}",
            l.position_min, l.position_max
        ));
    }
    if l.velocity_max <= 0.0 {
        return bad(format!("velocity {} is not positive", l.velocity_max));
    }
    if l.effort_max < 0.0 {
        return bad(format!("effort {} is negative", l.effort_max));
    }
    Ok(())
}

fn validate_numbers(raw: &RawRobot) -> Result<(), KinematicsError> {
    let check =
        |element: &dyn Fn() -> String, field: &'static str, vals: &[f64], allow_inf: bool| {
            for &v in vals {
                if v.is_nan() || (!allow_inf && v.is_infinite()) {
                    return Err(KinematicsError::NonFinite {
                        element: element(),
                        field,
                        value: v,
                    });
                }
            }
            Ok(())
        };
    for l in &raw.links {
        let el = || format!("link {:?}", l.name);
        check(&el, "inertial origin xyz", &l.inertial.xyz, false)?;
        check(&el, "inertial origin rpy", &l.inertial.rpy, false)?;
        check(&el, "mass", &[l.inertial.mass], false)?;
        check(&el, "inertia", &l.inertial.inertia, false)?;
    }
    for j in &raw.joints {
        let el = || format!("joint {:?}", j.name);
        check(&el, "origin xyz", &j.xyz, false)?;
        check(&el, "origin rpy", &j.rpy, false)?;
        check(&el, "axis", &j.axis, false)?;
        // URDF 1.2 writes absent limits as infinities; NaN is never valid.
        check(&el, "limit", &j.limit, true)?;
        if let Some((_, m, o)) = &j.mimic {
            check(
                &el,
                "mimic multiplier/offset",
                &[m.unwrap_or(1.0), o.unwrap_or(0.0)],
                false,
            )?;
        }
    }
    Ok(())
}

/// URDF `rpy`: `R = Rz(yaw) Ry(pitch) Rx(roll)`.
pub(crate) fn rpy_matrix(rpy: [f64; 3]) -> na::Matrix3<f64> {
    *na::Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]).matrix()
}

fn axis_dir(a: Vec3) -> AxisDir {
    let exact = |v: f64| v == 1.0 || v == -1.0;
    if exact(a.x) && a.y == 0.0 && a.z == 0.0 {
        AxisDir::X(a.x)
    } else if exact(a.y) && a.x == 0.0 && a.z == 0.0 {
        AxisDir::Y(a.y)
    } else if exact(a.z) && a.x == 0.0 && a.y == 0.0 {
        AxisDir::Z(a.z)
    } else {
        AxisDir::General(a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const TWO_LINK: &str = r#"<?xml version="1.0"?>
<robot name="two">
  <link name="base"><inertial><origin xyz="0 0 0.1" rpy="0 0 0"/><mass value="1.0"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="arm"><inertial><origin xyz="0.1 0 0" rpy="0 0 0"/><mass value="0.5"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="tip"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="arm"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="2" velocity="3"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="arm"/><child link="tip"/><origin xyz="0.2 0 0" rpy="0 0 0"/>
  </joint>
</robot>"#;

    fn err(text: &str) -> KinematicsError {
        RobotModel::from_urdf_str(text).unwrap_err()
    }

    #[test]
    fn nao_v50_uses_lola_order_limits_and_mimics() {
        let m = RobotModel::nao_v50().unwrap();
        assert_eq!(m.name(), "NaoH25V50");
        assert_eq!(m.dof(), 25);
        let names: Vec<&str> = m.joint_names().iter().map(String::as_str).collect();
        assert_eq!(names, NAO_LOLA_JOINT_ORDER.to_vec());
        assert!(
            (m.total_mass_kg() - 5.305402).abs() < 1e-9,
            "{}",
            m.total_mass_kg()
        );
        let torso = m.frame(m.frame_id("torso").unwrap()).unwrap();
        assert!((torso.inertial.mass_kg - 1.04956).abs() < 1e-12);
        // Limits from SOURCES.md.
        let k = m.joint_index("LKneePitch").unwrap();
        assert_eq!(m.position_min().get(k), Some(-0.0923279));
        assert_eq!(m.position_max().get(k), Some(2.11255));
        assert_eq!(m.velocity_max().get(k), Some(6.40239));
        let h = m.joint_index("LHipYawPitch").unwrap();
        assert_eq!(m.velocity_max().get(h), Some(4.16174));
        // Hip axis normalised.
        let hyp = m.urdf_joint("LHipYawPitch").unwrap();
        assert!((hyp.axis.norm() - 1.0).abs() < 1e-15);
        assert!((hyp.axis.y - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-15);
        // Mimics.
        let r = m.urdf_joint("RHipYawPitch").unwrap();
        assert_eq!(
            r.coupling,
            JointCoupling::Mimic {
                index: h,
                multiplier: 1.0,
                offset: 0.0
            }
        );
        let f = m.urdf_joint("LFinger21").unwrap();
        assert_eq!(
            f.coupling,
            JointCoupling::Mimic {
                index: m.joint_index("LHand").unwrap(),
                multiplier: 0.999899,
                offset: 0.0
            }
        );
        // Fixed frames exist.
        for name in [
            "l_sole",
            "r_sole",
            "LFsrFL_frame",
            "RFsrRR_frame",
            "CameraTop_frame",
            "l_gripper",
            "gaze",
        ] {
            m.frame_id(name).unwrap();
        }
        // Topological order: parents first.
        for (i, fr) in m.frames().iter().enumerate() {
            if let Some(p) = fr.parent {
                assert!(p.index() < i);
            }
        }
    }

    #[test]
    fn nao_v40_and_op3_load() {
        let v40 = RobotModel::nao_v40().unwrap();
        assert_eq!(v40.dof(), 25);
        assert_eq!(v40.joint_names()[0], "HeadYaw");
        let op3 = RobotModel::robotis_op3().unwrap();
        assert_eq!(op3.dof(), 20);
        assert_eq!(op3.joint_names()[0], "l_hip_yaw");
        assert_eq!(op3.frame_name(op3.root()), "body_link");
        assert!((op3.total_mass_kg() - 3.14747).abs() < 1e-9);
        for i in 0..op3.dof() {
            assert!((op3.velocity_max().get(i).unwrap() - 4.817108735504342).abs() < 1e-12);
            assert_eq!(op3.effort_max().get(i), Some(4.1));
            assert!(
                (op3.position_max().get(i).unwrap() - 0.9 * std::f64::consts::PI).abs() < 1e-12
            );
        }
    }

    #[test]
    fn explicit_order_and_its_errors() {
        let op3 = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../assets/robots/robotis_op3.urdf"
        ));
        // The scratch crate lives elsewhere; fall back to the embedded text.
        let text = op3.unwrap_or_else(|_| OP3_URDF.to_owned());
        let base = RobotModel::from_urdf_str(&text).unwrap();
        let mut order: Vec<&str> = base.joint_names().iter().map(String::as_str).collect();
        order.reverse();
        let m = RobotModel::from_urdf_str_with_order(&text, &order).unwrap();
        assert_eq!(m.joint_names()[0], "head_tilt");
        let short = &order[1..];
        assert!(matches!(
            RobotModel::from_urdf_str_with_order(&text, short),
            Err(KinematicsError::BadJointOrder { .. })
        ));
        let mut dup = order.clone();
        dup[1] = dup[0];
        assert!(matches!(
            RobotModel::from_urdf_str_with_order(&text, &dup),
            Err(KinematicsError::BadJointOrder { .. })
        ));
        let mut unknown = order.clone();
        unknown[0] = "nope";
        assert_eq!(
            RobotModel::from_urdf_str_with_order(&text, &unknown).unwrap_err(),
            KinematicsError::UnknownJointInOrder {
                joint: "nope".into()
            }
        );
    }

    #[test]
    fn two_link_model_and_crlf() {
        let m = RobotModel::from_urdf_str(TWO_LINK).unwrap();
        assert_eq!(m.dof(), 1);
        assert_eq!(m.frame_count(), 3);
        assert_eq!(m.total_mass_kg(), 1.5);
        let crlf = TWO_LINK.replace('\n', "\r\n");
        let m2 = RobotModel::from_urdf_str(&crlf).unwrap();
        assert_eq!(m2.frame_count(), 3);
    }

    #[test]
    fn bad_urdfs_give_typed_errors_naming_the_element() {
        assert_eq!(
            err(&TWO_LINK.replace(r#"<child link="arm"/>"#, r#"<child link="forearm"/>"#)),
            KinematicsError::UnknownLink {
                joint: "shoulder".into(),
                role: "child",
                link: "forearm".into()
            }
        );
        let orphan = TWO_LINK.replace(
            r#"<link name="tip"/>"#,
            r#"<link name="tip"/><link name="loose"/>"#,
        );
        assert_eq!(
            err(&orphan),
            KinematicsError::MultipleRoots {
                roots: vec!["base".into(), "loose".into()]
            }
        );
        // A real cycle: base -> arm -> tip -> arm is caught as two parents; a loop with
        // one parent each: arm -> tip, tip -> arm, base alone.
        let cyc = TWO_LINK.replace(
            r#"<parent link="base"/><child link="arm"/>"#,
            r#"<parent link="tip"/><child link="arm"/>"#,
        );
        assert!(
            matches!(
                err(&cyc),
                KinematicsError::Cycle { .. } | KinematicsError::MultipleRoots { .. }
            ),
            "{:?}",
            err(&cyc)
        );
        let self_loop = TWO_LINK.replace(
            r#"<parent link="arm"/><child link="tip"/>"#,
            r#"<parent link="tip"/><child link="tip"/>"#,
        );
        assert_eq!(
            err(&self_loop),
            KinematicsError::Cycle { link: "tip".into() }
        );
        let nan = TWO_LINK.replace(r#"xyz="0 0 0.2""#, r#"xyz="0 NaN 0.2""#);
        assert!(
            matches!(err(&nan), KinematicsError::NonFinite { ref element, field: "origin xyz", .. } if element.contains("shoulder"))
        );
        let nan_mass = TWO_LINK.replace(r#"<mass value="0.5"/>"#, r#"<mass value="nan"/>"#);
        assert!(
            matches!(err(&nan_mass), KinematicsError::NonFinite { ref element, field: "mass", .. } if element.contains("arm"))
        );
        let zero_axis = TWO_LINK.replace(r#"<axis xyz="0 1 0"/>"#, r#"<axis xyz="0 0 0"/>"#);
        assert_eq!(
            err(&zero_axis),
            KinematicsError::ZeroAxis {
                joint: "shoulder".into()
            }
        );
        let bad_lim = TWO_LINK.replace(r#"lower="-1" upper="1""#, r#"lower="1" upper="-1""#);
        assert!(
            matches!(err(&bad_lim), KinematicsError::InvalidLimits { ref joint, .. } if joint == "shoulder")
        );
        let dup_link = TWO_LINK.replace(r#"<link name="tip"/>"#, r#"<link name="arm"/>"#);
        assert_eq!(
            err(&dup_link),
            KinematicsError::DuplicateLink { link: "arm".into() }
        );
        let two_parents = TWO_LINK.replace(
            r#"<parent link="arm"/><child link="tip"/>"#,
            r#"<parent link="base"/><child link="arm"/>"#,
        );
        assert!(
            matches!(err(&two_parents), KinematicsError::MultipleParents { ref link, .. } if link == "arm")
        );
        let mimic = TWO_LINK.replace(
            r#"<limit lower="-1""#,
            r#"<mimic joint="elbow"/><limit lower="-1""#,
        );
        assert_eq!(
            err(&mimic),
            KinematicsError::MimicUnknownJoint {
                joint: "shoulder".into(),
                master: "elbow".into()
            }
        );
        let self_mimic = TWO_LINK.replace(
            r#"<limit lower="-1""#,
            r#"<mimic joint="shoulder"/><limit lower="-1""#,
        );
        assert!(matches!(
            err(&self_mimic),
            KinematicsError::MimicCycle { .. }
        ));
        let floating = TWO_LINK.replace(r#"type="revolute""#, r#"type="floating""#);
        assert!(
            matches!(err(&floating), KinematicsError::UnsupportedJointType { ref joint, .. } if joint == "shoulder")
        );
        let neg_mass = TWO_LINK.replace(r#"<mass value="0.5"/>"#, r#"<mass value="-0.5"/>"#);
        assert!(
            matches!(err(&neg_mass), KinematicsError::NegativeMass { ref link, .. } if link == "arm")
        );
        assert!(matches!(
            err("<robot name=\"x\"><link name=\"a\"/>"),
            KinematicsError::Parse { .. }
        ));
        assert!(matches!(
            err("not xml at all"),
            KinematicsError::Parse { .. }
        ));
        assert_eq!(
            err("<robot name=\"empty\"></robot>"),
            KinematicsError::NoLinks
        );
        let missing = RobotModel::from_urdf_file(Path::new("/nonexistent/robot.urdf")).unwrap_err();
        assert!(matches!(missing, KinematicsError::Io { .. }));
        // Unknown names at run time.
        let m = RobotModel::from_urdf_str(TWO_LINK).unwrap();
        assert_eq!(
            m.frame_id("hand").unwrap_err(),
            KinematicsError::UnknownFrame {
                frame: "hand".into()
            }
        );
        assert_eq!(
            m.joint_index("elbow").unwrap_err(),
            KinematicsError::UnknownJoint {
                joint: "elbow".into()
            }
        );
    }

    /// Mutations of real URDF text: deleted ranges, duplicated ranges, numbers replaced by
    /// NaN/inf/garbage, names swapped. Loading must return Ok or a typed error, never panic.
    fn mutate(text: &str, kind: u8, a: usize, b: usize, c: usize) -> String {
        let len = text.len();
        let mut i = a % len;
        let mut j = (i + b % 400).min(len);
        while !text.is_char_boundary(i) {
            i -= 1;
        }
        while !text.is_char_boundary(j) {
            j -= 1;
        }
        let (head, mid, tail) = (&text[..i], &text[i..j], &text[j..]);
        match kind % 6 {
            0 => format!("{head}{tail}"),
            1 => format!("{head}{mid}{mid}{tail}"),
            2 => {
                // Replace the n-th number-looking token.
                let tokens: Vec<(usize, usize)> = text
                    .match_indices(|ch: char| ch.is_ascii_digit())
                    .map(|(p, _)| (p, p + 1))
                    .collect();
                let Some(&(p, q)) = tokens.get(c % tokens.len().max(1)) else { return text.to_owned() };
                let repl = ["NaN", "inf", "-inf", "1e309", "x", "", "0", "-1"][c % 8];
                format!("{}{}{}", &text[..p], repl, &text[q..])
            }
            3 => text.replacen("link=\"", "link=\"x", 1 + c % 5),
            4 => {
                let names: Vec<usize> = text.match_indices("name=\"").map(|(p, _)| p).collect();
                let Some(&p) = names.get(c % names.len().max(1)) else { return text.to_owned() };
                format!("{}name=\"torso{}", &text[..p], &text[p + 6..])
            }
            _ => format!("{head}<joint name=\"j{c}\" type=\"revolute\"><parent link=\"torso\"/><child link=\"torso\"/></joint>{tail}"),
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]
        #[test]
        fn mutated_urdf_never_panics(kind in 0u8..6, a in 0usize..200_000, b in 0usize..400, c in 0usize..10_000) {
            let text = mutate(NAO_V50_URDF, kind, a, b, c);
            match RobotModel::from_urdf_str(&text) {
                Ok(m) => {
                    // Whatever loads must be usable.
                    let mut s = crate::kinematics::KinematicsScratch::new(&m);
                    let q = m.neutral();
                    m.forward_kinematics_fixed(&q, &mut s).unwrap();
                }
                Err(e) => prop_assert!(!e.to_string().is_empty()),
            }
        }
    }
}
