//! Mapping files: which human segments drive which robot frames (source paper §3.1), one TOML file
//! per robot (`assets/mappings/nao.toml`, `assets/mappings/op3.toml`), or inferred from the
//! URDF alone by [`super::auto`].
//!
//! A mapping names
//! * the robot's torso frame (where the legs hang) and the human segment whose pose drives
//!   it; for a robot with waist joints, also its chest frame (where the arms and the head
//!   hang) and the human segment whose orientation drives that (`T8`), so that the human
//!   torso's bend and twist go to the waist joints;
//! * the robot's forward direction in its root link's axes (`forward_in_root`, default +x:
//!   REP-103). Up is +z in every URDF this reads (checked by [`super::auto`]);
//! * two legs, and two arms and a head where the robot has them, each with the robot joints of its chain
//!   (independent joints, actuator names), the end frame whose pose is tracked (a sole, a
//!   hand, the head) with an optional tracked point in it, the human segment whose
//!   orientation drives the end frame, and *keypoints*: pairs (human segment origin, robot
//!   point) along the chain, proximal first. Consecutive keypoints define the segments
//!   whose length ratios rescale the human motion (source paper eq. 8, see [`super::normalise`]);
//! * joints held still (grippers such as NAO's `LHand`/`RHand`);
//! * robot calibration poses (`npose`: arms hanging down, `tpose`: arms straight out
//!   sideways), joint values in rad for the joints that differ from zero. They are used
//!   for forward kinematics only (so values beyond the joint limits are allowed) to find
//!   the rotational offsets between human and robot frames.
//!
//! Conventions: metres, radians; points are in the named frame's axes. Unknown fields are
//! errors (`deny_unknown_fields`). [`MappingFile::resolve`] checks a mapping against a
//! [`RobotModel`] and returns typed errors ([`MappingError`]) that name the limb and the
//! element at fault.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::kinematics::{Base, FrameId, JointVec, KinematicsError, KinematicsScratch, RobotModel};
use crate::mocap::{Segment, Side};
use crate::spatial::{Iso3, Quat, Vec3};

/// The shipped NAO (V40/V50) mapping.
pub const NAO_MAPPING_TOML: &str = include_str!("../../../assets/mappings/nao.toml");
/// The shipped ROBOTIS OP3 mapping.
pub const OP3_MAPPING_TOML: &str = include_str!("../../../assets/mappings/op3.toml");

/// Errors of mapping files: reading, parsing and checking against a robot.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MappingError {
    /// The file could not be read.
    #[error("cannot read mapping file {path}: {message}")]
    Io {
        /// Path as given.
        path: String,
        /// OS error text.
        message: String,
    },
    /// TOML syntax or schema error (the message has the line and column).
    #[error("mapping {source_name} does not parse: {message}")]
    Parse {
        /// File path or `<string>`.
        source_name: String,
        /// Parser message.
        message: String,
    },
    /// The mapping could not be written as TOML.
    #[error("mapping cannot be written as TOML: {message}")]
    Serialize {
        /// Serializer message.
        message: String,
    },
    /// A frame (URDF link) that the robot does not have.
    #[error("{element}: the robot has no link {frame:?}")]
    UnknownFrame {
        /// Element, e.g. `limb "left_arm" end_frame`.
        element: String,
        /// Link name.
        frame: String,
    },
    /// A joint that is not an independent joint of the robot.
    #[error("{element}: the robot has no independent joint {joint:?}")]
    UnknownJoint {
        /// Element, e.g. `limb "left_leg" joints`.
        element: String,
        /// Joint name.
        joint: String,
    },
    /// A human segment name that is not one of the 23 MVN segments.
    #[error("{element}: {segment:?} is not a human segment (MVN names such as LeftUpperArm)")]
    UnknownSegment {
        /// Element.
        element: String,
        /// Name given.
        segment: String,
    },
    /// A number is NaN or infinite.
    #[error("{element}: value {value} is not finite")]
    NonFinite {
        /// Element.
        element: String,
        /// Offending value.
        value: f64,
    },
    /// A joint on the chain from the torso to the end frame is not listed.
    #[error("limb {limb:?}: joint {joint:?} moves the chain to {end_frame:?} but is not listed in joints")]
    MissingJoint {
        /// Limb name.
        limb: String,
        /// Joint on the chain.
        joint: String,
        /// End frame.
        end_frame: String,
    },
    /// A listed joint is not on the chain from the torso to the end frame.
    #[error("limb {limb:?}: joint {joint:?} is not on the chain from the torso to {end_frame:?}")]
    JointNotOnChain {
        /// Limb name.
        limb: String,
        /// Joint listed.
        joint: String,
        /// End frame.
        end_frame: String,
    },
    /// A joint is listed twice in a limb.
    #[error("limb {limb:?}: joint {joint:?} is listed twice")]
    DuplicateJoint {
        /// Limb name.
        limb: String,
        /// Joint name.
        joint: String,
    },
    /// A keypoint frame that is neither the torso nor on the limb's chain.
    #[error("limb {limb:?} keypoint {index}: frame {frame:?} is not on the chain from the torso to {end_frame:?}")]
    KeypointNotOnChain {
        /// Limb name.
        limb: String,
        /// Keypoint index (0-based).
        index: usize,
        /// Frame named.
        frame: String,
        /// End frame.
        end_frame: String,
    },
    /// A limb has fewer than two keypoints.
    #[error("limb {limb:?} needs at least two keypoints, has {count}")]
    TooFewKeypoints {
        /// Limb name.
        limb: String,
        /// Keypoints given.
        count: usize,
    },
    /// A leg or arm without a side, or a head with one.
    #[error("limb {limb:?}: {message}")]
    BadSide {
        /// Limb name.
        limb: String,
        /// What is wrong.
        message: &'static str,
    },
    /// A required limb (a leg, or one arm of a pair) is missing.
    #[error("the mapping has no {what}")]
    MissingLimb {
        /// Which limb.
        what: &'static str,
    },
    /// Two limbs of the same kind and side.
    #[error("the mapping has two {what} limbs ({first:?} and {second:?})")]
    DuplicateLimb {
        /// Which limb.
        what: &'static str,
        /// First limb name.
        first: String,
        /// Second limb name.
        second: String,
    },
    /// A joint range that is empty, not finite, or outside the joint's URDF limits.
    #[error("joint_ranges.{joint}: {range:?} is not a range within the joint's limits")]
    BadRange {
        /// Joint name.
        joint: String,
        /// Range given, rad.
        range: [f64; 2],
    },
    /// The forward direction is not a horizontal unit direction.
    #[error("forward_in_root {value:?} is not a horizontal direction (x, y not both zero, z = 0)")]
    BadForward {
        /// Value given.
        value: [f64; 3],
    },
    /// A chest segment without a chest frame, or the chest frame is the torso frame.
    #[error("chest_frame: {message}")]
    BadChest {
        /// What is wrong.
        message: &'static str,
    },
    /// A kinematics query failed.
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
}

/// Kind of limb.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LimbKind {
    /// A leg: its end frame is a sole (support or swing foot).
    Leg,
    /// An arm: its end frame is a hand.
    Arm,
    /// The head.
    Head,
}

/// Body side in a mapping file (`"left"` / `"right"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LimbSide {
    /// Left (+y in the robot frame).
    Left,
    /// Right.
    Right,
}

impl LimbSide {
    /// The mocap side.
    pub fn side(self) -> Side {
        match self {
            LimbSide::Left => Side::Left,
            LimbSide::Right => Side::Right,
        }
    }
}

/// A (human segment origin, robot point) pair along a limb.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeypointSpec {
    /// Human segment whose origin (proximal joint) is the keypoint, e.g. `LeftForeArm`
    /// for the elbow.
    pub human: String,
    /// Robot frame (URDF link) carrying the point.
    pub frame: String,
    /// The point in `frame`, m (default: the frame origin).
    #[serde(default, skip_serializing_if = "is_zero3")]
    pub point: [f64; 3],
}

/// One limb of a mapping file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimbSpec {
    /// Name used in reports (`left_leg`, ...).
    pub name: String,
    /// Kind.
    pub kind: LimbKind,
    /// Side (legs and arms only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub side: Option<LimbSide>,
    /// Independent joints that move the chain from the torso to the end frame (mimic
    /// joints appear as their master).
    pub joints: Vec<String>,
    /// Frame whose pose is tracked (sole, hand, head).
    pub end_frame: String,
    /// Tracked point in the end frame, m (default: its origin).
    #[serde(default, skip_serializing_if = "is_zero3")]
    pub end_point: [f64; 3],
    /// Human segment whose orientation drives the end frame (`LeftFoot`, `LeftHand`, `Head`).
    pub human_end: String,
    /// Keypoints, proximal first (at least two; the last one is carried by the end frame or
    /// rigidly with it).
    pub keypoints: Vec<KeypointSpec>,
}

/// Robot calibration poses: joint values (rad) of the joints that are not zero.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationSpec {
    /// Arms hanging down by the sides, legs straight (the human N-pose).
    #[serde(default)]
    pub npose: BTreeMap<String, f64>,
    /// Arms straight out sideways, legs straight (the human T-pose).
    #[serde(default)]
    pub tpose: BTreeMap<String, f64>,
}

/// A mapping file as written (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MappingFile {
    /// Robot the mapping was written for (informational).
    #[serde(default)]
    pub robot: String,
    /// Robot torso frame: where the legs hang (its pose is the torso descriptor).
    pub torso_frame: String,
    /// Human segment driving the torso (usually `Pelvis`).
    pub human_torso: String,
    /// Robot chest frame, where the arms and head hang, for a robot with waist joints
    /// between it and the torso frame (default: none, the arms hang from the torso).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub chest_frame: Option<String>,
    /// Human segment driving the chest's orientation (default `T8`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub human_chest: Option<String>,
    /// The robot's forward direction in its root link's axes at the zero configuration
    /// (horizontal; default `[1, 0, 0]`).
    #[serde(
        default = "default_forward",
        skip_serializing_if = "is_default_forward"
    )]
    pub forward_in_root: [f64; 3],
    /// Joints held at their start position (grippers).
    #[serde(default)]
    pub locked_joints: Vec<String>,
    /// Position ranges `[lower, upper]` (rad) the retargeter keeps joints in, within
    /// their URDF limits: a knee that the URDF lets bend backwards past straight.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub joint_ranges: BTreeMap<String, [f64; 2]>,
    /// Calibration poses.
    #[serde(default)]
    pub calibration: CalibrationSpec,
    /// The limbs.
    pub limbs: Vec<LimbSpec>,
}

fn is_zero3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| *x == 0.0)
}

fn default_forward() -> [f64; 3] {
    [1.0, 0.0, 0.0]
}

fn is_default_forward(v: &[f64; 3]) -> bool {
    *v == default_forward()
}

/// A keypoint checked against the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Keypoint {
    /// Human segment whose origin is the keypoint.
    pub human: Segment,
    /// Robot frame.
    pub frame: FrameId,
    /// Point in the frame, m.
    pub point_in_frame: Vec3,
}

/// A limb checked against the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Limb {
    /// Name.
    pub name: String,
    /// Kind.
    pub kind: LimbKind,
    /// Side (legs, arms).
    pub side: Option<Side>,
    /// Joint indices ([`JointVec`] order), as listed.
    pub joints: Vec<usize>,
    /// End frame.
    pub end_frame: FrameId,
    /// Tracked point in the end frame, m.
    pub end_point_in_frame: Vec3,
    /// Human segment driving the end frame's orientation.
    pub human_end: Segment,
    /// Keypoints, proximal first.
    pub keypoints: Vec<Keypoint>,
}

/// The chest of a robot with waist joints, checked against the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Chest {
    /// Chest frame (the arms and the head hang from it).
    pub frame: FrameId,
    /// Human segment driving its orientation.
    pub human: Segment,
    /// The independent joints between the torso and the chest frame, torso side first.
    pub waist_joints: Vec<usize>,
}

/// A mapping checked against a robot model: frame ids and joint indices.
#[derive(Debug, Clone, PartialEq)]
pub struct Mapping {
    /// Torso frame.
    pub torso_frame: FrameId,
    /// Human segment driving the torso.
    pub human_torso: Segment,
    /// The chest, for robots with waist joints.
    pub chest: Option<Chest>,
    /// The root link in the body world (x forward, y left, z up), at calibration: a yaw
    /// from `forward_in_root` (identity for REP-103 robots).
    pub world_from_root: Iso3,
    /// Each sole's orientation standing level, in the body world (its orientation at the
    /// zero configuration; identity where the sole frame is REP-103), 0 left.
    pub level_sole_rotation: [Quat; 2],
    /// Locked joint indices.
    pub locked_joints: Vec<usize>,
    /// Narrower position ranges: (joint index, lower, upper), rad.
    pub joint_ranges: Vec<(usize, f64, f64)>,
    /// N-pose configuration (all joints; zero where not given).
    pub npose: JointVec,
    /// T-pose configuration.
    pub tpose: JointVec,
    /// Legs, index 0 left, 1 right.
    pub legs: [Limb; 2],
    /// Arms, index 0 left, 1 right (none for a robot without arms).
    pub arms: Option<[Limb; 2]>,
    /// Head (none for a robot without a head joint).
    pub head: Option<Limb>,
}

impl Mapping {
    /// The limbs: left leg, right leg, then left arm, right arm and head where mapped.
    pub fn limbs(&self) -> impl Iterator<Item = &Limb> {
        self.legs
            .iter()
            .chain(self.arms.iter().flatten())
            .chain(self.head.iter())
    }

    /// The frame the arms and head hang from: the chest, else the torso.
    pub fn upper_body_frame(&self) -> FrameId {
        self.chest.as_ref().map_or(self.torso_frame, |c| c.frame)
    }
}

impl MappingFile {
    /// Parses TOML text; `source_name` names it in errors.
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<Self, MappingError> {
        toml::from_str(text).map_err(|e| MappingError::Parse {
            source_name: source_name.to_owned(),
            message: e.to_string(),
        })
    }

    /// Reads a TOML mapping file.
    pub fn load(path: &Path) -> Result<Self, MappingError> {
        let text = std::fs::read_to_string(path).map_err(|e| MappingError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The shipped NAO mapping.
    pub fn nao() -> Result<Self, MappingError> {
        Self::from_toml_str(NAO_MAPPING_TOML, "assets/mappings/nao.toml")
    }

    /// The shipped ROBOTIS OP3 mapping.
    pub fn op3() -> Result<Self, MappingError> {
        Self::from_toml_str(OP3_MAPPING_TOML, "assets/mappings/op3.toml")
    }

    /// The mapping as TOML text.
    pub fn to_toml_string(&self) -> Result<String, MappingError> {
        toml::to_string_pretty(self).map_err(|e| MappingError::Serialize {
            message: e.to_string(),
        })
    }

    /// Checks the mapping against `model` (see [`MappingError`] for what is checked).
    pub fn resolve(&self, model: &RobotModel) -> Result<Mapping, MappingError> {
        let torso_frame = frame(model, "torso_frame", &self.torso_frame)?;
        let human_torso = segment("human_torso", &self.human_torso)?;
        let chest = self.resolve_chest(model, torso_frame)?;
        let upper = chest.as_ref().map_or(torso_frame, |c| c.frame);
        let world_from_root = body_world_from_root(self.forward_in_root)?;
        let mut locked_joints = Vec::with_capacity(self.locked_joints.len());
        for j in &self.locked_joints {
            locked_joints.push(joint(model, "locked_joints", j)?);
        }
        let mut joint_ranges = Vec::with_capacity(self.joint_ranges.len());
        for (name, &[lo, hi]) in &self.joint_ranges {
            let i = joint(model, "joint_ranges", name)?;
            let lim = model.limits(i);
            let inside =
                lim.is_some_and(|l| lo >= l.position_min - 1e-9 && hi <= l.position_max + 1e-9);
            if !(lo.is_finite() && hi.is_finite() && lo < hi && inside) {
                return Err(MappingError::BadRange {
                    joint: name.clone(),
                    range: [lo, hi],
                });
            }
            joint_ranges.push((i, lo, hi));
        }
        let npose = pose(model, "calibration.npose", &self.calibration.npose)?;
        let tpose = pose(model, "calibration.tpose", &self.calibration.tpose)?;
        let mut legs: [Option<Limb>; 2] = [None, None];
        let mut arms: [Option<Limb>; 2] = [None, None];
        let mut head: Option<Limb> = None;
        for spec in &self.limbs {
            let root = match spec.kind {
                LimbKind::Leg => torso_frame,
                LimbKind::Arm | LimbKind::Head => upper,
            };
            let limb = resolve_limb(model, root, spec)?;
            let (slot, what) = match (limb.kind, limb.side) {
                (LimbKind::Leg, Some(Side::Left)) => (&mut legs[0], "left leg"),
                (LimbKind::Leg, Some(Side::Right)) => (&mut legs[1], "right leg"),
                (LimbKind::Arm, Some(Side::Left)) => (&mut arms[0], "left arm"),
                (LimbKind::Arm, Some(Side::Right)) => (&mut arms[1], "right arm"),
                (LimbKind::Head, _) => (&mut head, "head"),
                (_, None) => {
                    return Err(MappingError::BadSide {
                        limb: spec.name.clone(),
                        message: "legs and arms need side = \"left\" or \"right\"",
                    })
                }
            };
            if let Some(first) = slot {
                return Err(MappingError::DuplicateLimb {
                    what,
                    first: first.name.clone(),
                    second: limb.name,
                });
            }
            *slot = Some(limb);
        }
        let [ll, rl] = legs;
        let need =
            |l: Option<Limb>, what: &'static str| l.ok_or(MappingError::MissingLimb { what });
        let legs = [need(ll, "left leg")?, need(rl, "right leg")?];
        let arms = match arms {
            [None, None] => None,
            [la, ra] => Some([need(la, "left arm")?, need(ra, "right arm")?]),
        };
        let level_sole_rotation = level_soles(model, &world_from_root, &legs)?;
        Ok(Mapping {
            torso_frame,
            human_torso,
            chest,
            world_from_root,
            level_sole_rotation,
            locked_joints,
            joint_ranges,
            npose,
            tpose,
            legs,
            arms,
            head,
        })
    }

    fn resolve_chest(
        &self,
        model: &RobotModel,
        torso: FrameId,
    ) -> Result<Option<Chest>, MappingError> {
        let Some(name) = &self.chest_frame else {
            if self.human_chest.is_some() {
                return Err(MappingError::BadChest {
                    message: "human_chest is given without a chest_frame",
                });
            }
            return Ok(None);
        };
        let f = frame(model, "chest_frame", name)?;
        if f == torso {
            return Err(MappingError::BadChest {
                message: "the chest frame is the torso frame",
            });
        }
        let human = segment(
            "human_chest",
            self.human_chest.as_deref().unwrap_or(DEFAULT_HUMAN_CHEST),
        )?;
        let (_, waist_joints) = chain(model, torso, f);
        Ok(Some(Chest {
            frame: f,
            human,
            waist_joints,
        }))
    }
}

/// The human segment that drives a chest frame unless the mapping names another.
pub const DEFAULT_HUMAN_CHEST: &str = "T8";

/// The body world's root placement from the forward direction in the root's axes.
pub(crate) fn body_world_from_root(forward: [f64; 3]) -> Result<Iso3, MappingError> {
    let [x, y, z] = forward;
    let horizontal = (x * x + y * y).sqrt();
    if !(forward.iter().all(|v| v.is_finite()) && z.abs() <= 1e-9 && horizontal > 1e-9) {
        return Err(MappingError::BadForward { value: forward });
    }
    if forward == default_forward() {
        return Ok(Iso3::identity());
    }
    // Rotates the forward direction onto +x.
    let yaw = y.atan2(x);
    Ok(Iso3::from_parts(
        Vec3::zeros().into(),
        Quat::from_axis_angle(&Vec3::z_axis(), -yaw),
    ))
}

/// The soles' orientations at the zero configuration in the body world.
fn level_soles(
    model: &RobotModel,
    world_from_root: &Iso3,
    legs: &[Limb; 2],
) -> Result<[Quat; 2], MappingError> {
    let mut kin = KinematicsScratch::new(model);
    let base = Base::new(FrameId(0), *world_from_root);
    model.forward_kinematics(&JointVec::zeros(model), &base, &mut kin)?;
    let rot = |l: &Limb| -> Result<Quat, MappingError> {
        Ok(kin.world_from_frame(l.end_frame)?.rotation)
    };
    Ok([rot(&legs[0])?, rot(&legs[1])?])
}

fn frame(model: &RobotModel, element: &str, name: &str) -> Result<FrameId, MappingError> {
    model
        .frame_id(name)
        .map_err(|_| MappingError::UnknownFrame {
            element: element.to_owned(),
            frame: name.to_owned(),
        })
}

fn joint(model: &RobotModel, element: &str, name: &str) -> Result<usize, MappingError> {
    model
        .joint_index(name)
        .map_err(|_| MappingError::UnknownJoint {
            element: element.to_owned(),
            joint: name.to_owned(),
        })
}

fn segment(element: &str, name: &str) -> Result<Segment, MappingError> {
    Segment::from_name(name).ok_or_else(|| MappingError::UnknownSegment {
        element: element.to_owned(),
        segment: name.to_owned(),
    })
}

fn point(element: &str, p: &[f64; 3]) -> Result<Vec3, MappingError> {
    if let Some(&value) = p.iter().find(|v| !v.is_finite()) {
        return Err(MappingError::NonFinite {
            element: element.to_owned(),
            value,
        });
    }
    Ok(Vec3::new(p[0], p[1], p[2]))
}

fn pose(
    model: &RobotModel,
    element: &str,
    values: &BTreeMap<String, f64>,
) -> Result<JointVec, MappingError> {
    let mut q = JointVec::zeros(model);
    for (name, &v) in values {
        let i = joint(model, element, name)?;
        if !v.is_finite() {
            return Err(MappingError::NonFinite {
                element: format!("{element}.{name}"),
                value: v,
            });
        }
        q.set(i, v)?;
    }
    Ok(q)
}

/// Whether a joint moves `frame` relative to its parent (independent or mimic; false for
/// fixed joints and the root).
pub(crate) fn moved_by_joint(model: &RobotModel, frame: FrameId) -> bool {
    model
        .frames()
        .get(frame.index())
        .and_then(|fr| fr.parent_joint)
        .and_then(|j| model.joints().get(j))
        .is_some_and(|j| j.coupling.linear_map().is_some())
}

/// Frames from `frame` up to the root, `frame` first.
pub(crate) fn ancestors(model: &RobotModel, frame: FrameId) -> Vec<FrameId> {
    let mut out = vec![frame];
    let mut f = frame;
    while let Some(p) = model.frames().get(f.index()).and_then(|fr| fr.parent) {
        out.push(p);
        f = p;
    }
    out
}

/// The frames strictly between `from` and `to` plus `to` (the path through their lowest
/// common ancestor, `from` excluded), and the independent joint indices that move `to`
/// relative to `from`, in path order (from the `from` side), without repeats.
pub(crate) fn chain(model: &RobotModel, from: FrameId, to: FrameId) -> (Vec<FrameId>, Vec<usize>) {
    let up_from = ancestors(model, from);
    let up_to = ancestors(model, to);
    // Frames whose parent joint lies on the path: those above `from` not above `to`
    // (walked up from `from`), then those above `to` not above `from` (walked down).
    let mut moving: Vec<FrameId> = up_from
        .iter()
        .copied()
        .filter(|f| !up_to.contains(f))
        .collect();
    let down: Vec<FrameId> = up_to
        .iter()
        .rev()
        .copied()
        .filter(|f| !up_from.contains(f))
        .collect();
    let mut frames: Vec<FrameId> = Vec::new();
    // Path frames: from's side (excluding `from` itself), the common ancestor, to's side.
    frames.extend(moving.iter().skip(1).copied());
    if let Some(lca) = up_to.iter().find(|f| up_from.contains(f)) {
        if *lca != from {
            frames.push(*lca);
        }
    }
    frames.extend(down.iter().copied());
    moving.extend(down);
    let mut joints = Vec::new();
    for f in moving {
        let Some(ji) = model.frames().get(f.index()).and_then(|fr| fr.parent_joint) else {
            continue;
        };
        if let Some((index, _, _)) = model.joints().get(ji).and_then(|j| j.coupling.linear_map()) {
            if !joints.contains(&index) {
                joints.push(index);
            }
        }
    }
    (frames, joints)
}

/// Checks one limb, whose chain starts at `torso` (the torso frame for legs, the chest
/// frame, where there is one, for arms and the head).
fn resolve_limb(model: &RobotModel, torso: FrameId, spec: &LimbSpec) -> Result<Limb, MappingError> {
    let el = |what: &str| format!("limb {:?} {what}", spec.name);
    let side = match (spec.kind, spec.side) {
        (LimbKind::Head, Some(_)) => {
            return Err(MappingError::BadSide {
                limb: spec.name.clone(),
                message: "the head has no side",
            })
        }
        (_, s) => s.map(LimbSide::side),
    };
    let end_frame = frame(model, &el("end_frame"), &spec.end_frame)?;
    let end_point_in_frame = point(&el("end_point"), &spec.end_point)?;
    let human_end = segment(&el("human_end"), &spec.human_end)?;
    let mut joints = Vec::with_capacity(spec.joints.len());
    for j in &spec.joints {
        let i = joint(model, &el("joints"), j)?;
        if joints.contains(&i) {
            return Err(MappingError::DuplicateJoint {
                limb: spec.name.clone(),
                joint: j.clone(),
            });
        }
        joints.push(i);
    }
    let (path_frames, path_joints) = chain(model, torso, end_frame);
    let name_of = |i: usize| model.joint_names().get(i).cloned().unwrap_or_default();
    if let Some(&i) = joints.iter().find(|i| !path_joints.contains(i)) {
        return Err(MappingError::JointNotOnChain {
            limb: spec.name.clone(),
            joint: name_of(i),
            end_frame: spec.end_frame.clone(),
        });
    }
    if let Some(&i) = path_joints.iter().find(|i| !joints.contains(i)) {
        return Err(MappingError::MissingJoint {
            limb: spec.name.clone(),
            joint: name_of(i),
            end_frame: spec.end_frame.clone(),
        });
    }
    if spec.keypoints.len() < 2 {
        return Err(MappingError::TooFewKeypoints {
            limb: spec.name.clone(),
            count: spec.keypoints.len(),
        });
    }
    let mut keypoints = Vec::with_capacity(spec.keypoints.len());
    for (k, kp) in spec.keypoints.iter().enumerate() {
        let e = el(&format!("keypoint {k}"));
        let f = frame(model, &e, &kp.frame)?;
        if f != torso && !path_frames.contains(&f) {
            return Err(MappingError::KeypointNotOnChain {
                limb: spec.name.clone(),
                index: k,
                frame: kp.frame.clone(),
                end_frame: spec.end_frame.clone(),
            });
        }
        keypoints.push(Keypoint {
            human: segment(&format!("{e} human"), &kp.human)?,
            frame: f,
            point_in_frame: point(&format!("{e} point"), &kp.point)?,
        });
    }
    Ok(Limb {
        name: spec.name.clone(),
        kind: spec.kind,
        side,
        joints,
        end_frame,
        end_point_in_frame,
        human_end,
        keypoints,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nao() -> RobotModel {
        RobotModel::nao_v50().unwrap()
    }

    fn resolve_nao(text: &str) -> Result<Mapping, MappingError> {
        MappingFile::from_toml_str(text, "test.toml")?.resolve(&nao())
    }

    #[test]
    fn shipped_mappings_resolve() {
        let m = MappingFile::nao().unwrap();
        let r = m.resolve(&nao()).unwrap();
        assert_eq!(r.locked_joints.len(), 2);
        assert_eq!(r.legs[0].joints.len(), 6);
        assert_eq!(r.arms.as_ref().unwrap()[1].joints.len(), 6);
        assert_eq!(r.head.as_ref().unwrap().joints.len(), 2);
        assert!(r.chest.is_none());
        assert_eq!(r.world_from_root, Iso3::identity());
        assert_eq!(r.level_sole_rotation, [Quat::identity(); 2]);
        assert_eq!(r.legs[1].side, Some(Side::Right));
        let v40 = RobotModel::nao_v40().unwrap();
        m.resolve(&v40).unwrap();
        let op3 = RobotModel::robotis_op3().unwrap();
        let r = MappingFile::op3().unwrap().resolve(&op3).unwrap();
        let arms = r.arms.as_ref().unwrap();
        assert_eq!(arms[0].joints.len(), 3);
        assert!((arms[0].end_point_in_frame - Vec3::new(0.0, 0.14, 0.0)).norm() < 1e-12);
        // The NAO mapping does not fit the OP3.
        assert!(matches!(
            m.resolve(&op3),
            Err(MappingError::UnknownFrame { .. })
        ));
    }

    #[test]
    fn toml_round_trip() {
        for m in [MappingFile::nao().unwrap(), MappingFile::op3().unwrap()] {
            let text = m.to_toml_string().unwrap();
            let back = MappingFile::from_toml_str(&text, "round trip").unwrap();
            assert_eq!(back, m);
        }
    }

    #[test]
    fn unknown_link_names_the_element() {
        let text = NAO_MAPPING_TOML.replace("end_frame = \"l_sole\"", "end_frame = \"l_foot\"");
        match resolve_nao(&text) {
            Err(MappingError::UnknownFrame { element, frame }) => {
                assert_eq!(frame, "l_foot");
                assert!(element.contains("left_leg") && element.contains("end_frame"));
            }
            other => panic!("{other:?}"),
        }
        let text = NAO_MAPPING_TOML.replace("frame = \"LTibia\"", "frame = \"LShin\"");
        match resolve_nao(&text) {
            Err(MappingError::UnknownFrame { element, frame }) => {
                assert_eq!(frame, "LShin");
                assert!(element.contains("keypoint 1"), "{element}");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn missing_and_foreign_joints_are_errors() {
        let text = NAO_MAPPING_TOML.replace(
            "\"LKneePitch\", \"LAnklePitch\", \"LAnkleRoll\"]",
            "\"LKneePitch\", \"LAnklePitch\"]",
        );
        assert_eq!(
            resolve_nao(&text),
            Err(MappingError::MissingJoint {
                limb: "left_leg".into(),
                joint: "LAnkleRoll".into(),
                end_frame: "l_sole".into()
            })
        );
        let text =
            NAO_MAPPING_TOML.replace("\"HeadYaw\", \"HeadPitch\"", "\"HeadYaw\", \"HeadTilt\"");
        assert!(matches!(
            resolve_nao(&text),
            Err(MappingError::UnknownJoint { joint, .. }) if joint == "HeadTilt"
        ));
        let text = NAO_MAPPING_TOML.replace(
            "\"HeadYaw\", \"HeadPitch\"",
            "\"HeadYaw\", \"HeadPitch\", \"LHipRoll\"",
        );
        assert!(matches!(
            resolve_nao(&text),
            Err(MappingError::JointNotOnChain { joint, limb, .. }) if joint == "LHipRoll" && limb == "head"
        ));
        let text = NAO_MAPPING_TOML.replace(
            "locked_joints = [\"LHand\", \"RHand\"]",
            "locked_joints = [\"LHand\", \"RGripper\"]",
        );
        assert!(matches!(
            resolve_nao(&text),
            Err(MappingError::UnknownJoint { element, .. }) if element == "locked_joints"
        ));
    }

    #[test]
    fn nan_and_bad_values_are_errors() {
        let text = NAO_MAPPING_TOML.replace(
            "{ human = \"LeftLowerLeg\", frame = \"LTibia\" }",
            "{ human = \"LeftLowerLeg\", frame = \"LTibia\", point = [nan, 0.0, 0.0] }",
        );
        match resolve_nao(&text) {
            Err(MappingError::NonFinite { element, value }) => {
                assert!(value.is_nan());
                assert!(element.contains("left_leg") && element.contains("keypoint 1"));
            }
            other => panic!("{other:?}"),
        }
        let text = NAO_MAPPING_TOML.replace("LShoulderPitch = 1.570796", "LShoulderPitch = inf");
        assert!(matches!(
            resolve_nao(&text),
            Err(MappingError::NonFinite { element, .. }) if element.contains("npose")
        ));
        let text = NAO_MAPPING_TOML.replace("human_end = \"LeftFoot\"", "human_end = \"LeftPaw\"");
        assert!(matches!(
            resolve_nao(&text),
            Err(MappingError::UnknownSegment { segment, .. }) if segment == "LeftPaw"
        ));
    }

    #[test]
    fn schema_errors_are_parse_errors() {
        // Unknown field.
        let text = NAO_MAPPING_TOML.replace(
            "human_torso = \"Pelvis\"",
            "human_torso = \"Pelvis\"\nscale = 2.0",
        );
        match resolve_nao(&text) {
            Err(MappingError::Parse { message, .. }) => {
                assert!(message.contains("scale"), "{message}")
            }
            other => panic!("{other:?}"),
        }
        // Bad kind.
        let text = NAO_MAPPING_TOML.replace("kind = \"head\"", "kind = \"tail\"");
        assert!(matches!(
            resolve_nao(&text),
            Err(MappingError::Parse { .. })
        ));
        assert!(matches!(
            MappingFile::load(Path::new("/nonexistent/nao.toml")),
            Err(MappingError::Io { .. })
        ));
    }

    #[test]
    fn limb_set_is_checked() {
        let text = NAO_MAPPING_TOML.replace("kind = \"head\"", "kind = \"arm\"\nside = \"left\"");
        assert!(matches!(
            resolve_nao(&text),
            Err(MappingError::DuplicateLimb {
                what: "left arm",
                ..
            })
        ));
        // A robot without a head joint maps what it has; arms come in pairs.
        let cut = NAO_MAPPING_TOML.find("[[limbs]]\nname = \"head\"").unwrap();
        let headless = resolve_nao(&NAO_MAPPING_TOML[..cut]).unwrap();
        assert!(headless.head.is_none());
        assert_eq!(headless.limbs().count(), 4);
        let right_arm = NAO_MAPPING_TOML
            .find("[[limbs]]\nname = \"right_arm\"")
            .unwrap();
        let one_arm = format!(
            "{}{}",
            &NAO_MAPPING_TOML[..right_arm],
            &NAO_MAPPING_TOML[cut..]
        );
        assert_eq!(
            resolve_nao(&one_arm),
            Err(MappingError::MissingLimb { what: "right arm" })
        );
        let legs = NAO_MAPPING_TOML
            .find("[[limbs]]\nname = \"left_arm\"")
            .unwrap();
        let legs_only = resolve_nao(&NAO_MAPPING_TOML[..legs]).unwrap();
        assert!(legs_only.arms.is_none() && legs_only.head.is_none());
        let no_leg = NAO_MAPPING_TOML.replacen(
            "kind = \"leg\"\nside = \"left\"",
            "kind = \"arm\"\nside = \"left\"",
            1,
        );
        assert!(resolve_nao(&no_leg).is_err());
        let text = NAO_MAPPING_TOML.replace(
            "side = \"right\"\njoints = [\"RShoulderPitch\"",
            "joints = [\"RShoulderPitch\"",
        );
        assert!(matches!(
            resolve_nao(&text),
            Err(MappingError::BadSide { .. })
        ));
        let text = NAO_MAPPING_TOML.replace(
            "{ human = \"Neck\", frame = \"Neck\" },",
            "{ human = \"Neck\", frame = \"LThigh\" },",
        );
        assert!(matches!(
            resolve_nao(&text),
            Err(MappingError::KeypointNotOnChain { index: 0, .. })
        ));
    }

    #[test]
    fn chain_crosses_the_common_ancestor() {
        let m = nao();
        let l = m.frame_id("l_sole").unwrap();
        let r = m.frame_id("r_sole").unwrap();
        let (_, joints) = chain(&m, l, r);
        // 6 joints down the right leg + 5 free ones up the left (LHipYawPitch shared).
        assert_eq!(joints.len(), 11);
    }
}
