//! Robot kinematics from URDF: the model, joint vectors, forward kinematics, frame
//! Jacobians, whole-body centre of mass and its Jacobian.
//!
//! Conventions (the same as the Pinocchio oracle in `shared/oracles/kin_oracle.py`):
//! * Every URDF link is a *frame* ([`FrameId`]); frames are stored in topological order
//!   (root first), so a frame's parent always comes before it.
//! * Joint vectors ([`JointVec`]) hold the *independent* joints only, in the robot's
//!   actuator order (NAO: the 25-joint LoLA order [`NAO_LOLA_JOINT_ORDER`]; other robots:
//!   the URDF order of non-mimic movable joints, or an explicit order). Mimic joints are
//!   enforced: `q[j] = multiplier * q[master] + offset`, and their Jacobian columns are
//!   folded onto the master's column.
//! * Placements are `world_from_frame` rigid transforms. A [`Base`] names the frame that
//!   is held fixed in the world (the root link — NAO torso — or a sole) and where it is.
//!   Jacobians are taken with that base frame fixed.
//! * Frame Jacobians are 6 x n, world-aligned at the frame origin (Pinocchio
//!   `LOCAL_WORLD_ALIGNED`): rows 0-2 linear velocity of the frame origin, rows 3-5 angular
//!   velocity, both in world axes; columns are the independent joints.
//! * The centre of mass sums every link with an `<inertial>`, the root link included (NAO
//!   V50: 5.305402 kg).
//! * URDF joint axes are normalised (NAO's hip axes are written `0 0.707106 -0.707106`).
//! * Units: metres, radians (metres for prismatic joints), kilograms, seconds.
//!
//! The hot paths ([`RobotModel::forward_kinematics`], [`RobotModel::frame_jacobian`],
//! [`RobotModel::center_of_mass`], [`RobotModel::com_jacobian`]) write into a
//! [`KinematicsScratch`] and caller-owned matrices and never allocate.
//!
//! `urdf` is the only module that sees `urdf-rs`; its types never leave it. [`clik`] is the
//! closed-loop inverse kinematics over these models (prioritised tasks within joint and
//! velocity limits), used by the retargeter and the balance stage alike.

pub mod clik;
pub mod com;
pub mod fk;
mod hierarchy;
pub mod jacobian;
pub mod joints;
pub mod model;
pub mod urdf;

pub use fk::{Base, KinematicsScratch};
pub use jacobian::{ComJacobian, FrameJacobian};
pub use joints::JointVec;
pub use model::{
    Frame, FrameId, Inertial, Joint, JointCoupling, JointKind, JointLimits, MimicSpec, RobotModel,
    NAO_LOLA_JOINT_ORDER, OP3_XM430_EFFORT_MAX_NM, OP3_XM430_VELOCITY_MAX_RAD_S,
};

/// Errors of the kinematics module: model loading (every variant names the URDF element)
/// and run-time misuse (wrong vector lengths, unknown names, stale scratch buffers).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KinematicsError {
    /// The file could not be read.
    #[error("cannot read URDF file {path}: {message}")]
    Io {
        /// Path as given.
        path: String,
        /// OS error text.
        message: String,
    },
    /// The XML or the URDF schema could not be parsed.
    #[error("URDF {source_name} does not parse: {message}")]
    Parse {
        /// File path or `<string>`.
        source_name: String,
        /// Parser message.
        message: String,
    },
    /// The URDF has no `<link>`.
    #[error("URDF has no links")]
    NoLinks,
    /// Two links share a name.
    #[error("duplicate link name {link:?}")]
    DuplicateLink {
        /// Link name.
        link: String,
    },
    /// Two joints share a name.
    #[error("duplicate joint name {joint:?}")]
    DuplicateJoint {
        /// Joint name.
        joint: String,
    },
    /// A joint's parent or child link does not exist.
    #[error("joint {joint:?}: {role} link {link:?} is not defined")]
    UnknownLink {
        /// Joint name.
        joint: String,
        /// `"parent"` or `"child"`.
        role: &'static str,
        /// Link name that is missing.
        link: String,
    },
    /// A link is the child of two joints.
    #[error("link {link:?} is the child of two joints, {first_joint:?} and {second_joint:?}")]
    MultipleParents {
        /// Link name.
        link: String,
        /// First joint naming it as child.
        first_joint: String,
        /// Second joint naming it as child.
        second_joint: String,
    },
    /// The joint graph has a cycle through this link.
    #[error("kinematic cycle through link {link:?}")]
    Cycle {
        /// A link on the cycle.
        link: String,
    },
    /// More than one link has no parent joint (the tree is disconnected).
    #[error("more than one root link (no parent joint): {roots:?}")]
    MultipleRoots {
        /// Root link names.
        roots: Vec<String>,
    },
    /// A number is NaN or infinite where a finite value is required.
    #[error("{element}: {field} is not finite ({value})")]
    NonFinite {
        /// Element, e.g. `joint "LHipPitch"` or `link "torso"`.
        element: String,
        /// Field, e.g. `origin xyz`.
        field: &'static str,
        /// Offending value.
        value: f64,
    },
    /// A movable joint has a zero (or near zero) axis.
    #[error("joint {joint:?} has a zero axis")]
    ZeroAxis {
        /// Joint name.
        joint: String,
    },
    /// Limits are inconsistent (lower > upper, negative velocity or effort).
    #[error("joint {joint:?} has invalid limits: {message}")]
    InvalidLimits {
        /// Joint name.
        joint: String,
        /// What is wrong.
        message: String,
    },
    /// A link has a negative mass.
    #[error("link {link:?} has negative mass {mass_kg} kg")]
    NegativeMass {
        /// Link name.
        link: String,
        /// Mass in kg.
        mass_kg: f64,
    },
    /// Floating, planar or spherical joints are not supported inside the tree.
    #[error("joint {joint:?} has unsupported type {joint_type}")]
    UnsupportedJointType {
        /// Joint name.
        joint: String,
        /// URDF type.
        joint_type: String,
    },
    /// A mimic joint names a joint that does not exist or is not movable.
    #[error("joint {joint:?} mimics {master:?}, which is not a movable joint of this URDF")]
    MimicUnknownJoint {
        /// Mimicking joint.
        joint: String,
        /// Named master.
        master: String,
    },
    /// Mimic joints refer to each other in a loop.
    #[error("mimic joints form a loop through {joint:?}")]
    MimicCycle {
        /// A joint on the loop.
        joint: String,
    },
    /// An explicit joint order names a joint that is not an independent movable joint.
    #[error("joint order names {joint:?}, which is not an independent movable joint")]
    UnknownJointInOrder {
        /// Joint name.
        joint: String,
    },
    /// An explicit joint order misses an independent joint or repeats one.
    #[error("joint order must list each of the {expected} independent joints once; problem with {joint:?}")]
    BadJointOrder {
        /// Number of independent joints.
        expected: usize,
        /// Joint missing or repeated.
        joint: String,
    },
    /// A vector or matrix has the wrong size.
    #[error("{what}: expected {expected}, got {got}")]
    LengthMismatch {
        /// What was passed.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// No frame (link) of that name.
    #[error("no frame named {frame:?}")]
    UnknownFrame {
        /// Frame name.
        frame: String,
    },
    /// No independent joint of that name.
    #[error("no independent joint named {joint:?}")]
    UnknownJoint {
        /// Joint name.
        joint: String,
    },
    /// A frame id from another model.
    #[error("frame id {index} out of range ({count} frames)")]
    FrameOutOfRange {
        /// Index given.
        index: usize,
        /// Frames in the model.
        count: usize,
    },
    /// The scratch buffer was made for another model or forward kinematics has not run.
    #[error("kinematics scratch is stale or belongs to another model: {message}")]
    StaleScratch {
        /// What is wrong.
        message: &'static str,
    },
    /// The model has no mass, so it has no centre of mass.
    #[error("the model has zero total mass")]
    ZeroMass,
    /// A value given at run time is not finite.
    #[error("{what} is not finite")]
    NonFiniteInput {
        /// What was passed.
        what: &'static str,
    },
}
