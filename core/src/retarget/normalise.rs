//! Normalisation of the human motion to the robot (source paper §3.1, eq. 8): motion descriptors
//! (feet, hands and head poses, torso pose) in the robot's world.
//!
//! * **Lengths.** Along every limb the human's relative translations between consecutive
//!   keypoints `x_i` (segment origins: hip, knee, ankle; shoulder, elbow, wrist; neck, head)
//!   are rescaled by the ratio of the robot's to the human's segment length:
//!   `p_N = p_0 + Σ_i (l^r_i / l^h_i) R_w (x_{i+1} - x_i)`. Human lengths are the medians
//!   over the clip, robot lengths the distances between the keypoints at the calibration
//!   configuration. `p_0`, the robot's proximal keypoint (hip, shoulder, neck), moves with
//!   the robot torso.
//! * **Rotations.** `R_w` turns the human's heading at calibration (from the hip joints)
//!   onto the robot's +x. Every driven frame `X` (torso and limb ends) gets a constant
//!   offset `R^rh_X = (R_w R^h_X(calib))^T R^r_X(calib)` from a calibration pose, so that
//!   `R^r_X(t) = R_w R^h_X(t) R^rh_X`. The human calibration frame is a T-pose found in
//!   the first two seconds of the clip (robot: the mapping's `tpose`), else an N-pose
//!   (arms and legs straight down; robot: `npose`), else the frame of the first two
//!   seconds closest to an N-pose (robot: `npose`).
//! * **Anchoring.** The robot's world placement follows its support foot: given the
//!   support sole's placement, the torso target is placed so that the scaled support leg
//!   ends exactly there (`p_torso = p_sole + R_sole k_N - Σ ... - R_torso k_0`), and every
//!   other descriptor hangs off that torso target.
//! * **Chest.** A robot with waist joints has a chest target too: its orientation follows
//!   the human chest segment (offset from calibration as above), its position turns about
//!   the first waist joint, which moves with the torso target. The arms and the head hang
//!   off the chest target.
//!
//! Units: metres, radians; the robot's body world: Z up, x forward (the calibration places
//! the root link by the mapping's `world_from_root`).

use nalgebra as na;

use crate::kinematics::{Base, FrameId, JointVec, KinematicsError, KinematicsScratch, RobotModel};
use crate::mocap::{HumanClip, HumanFrame, Segment, Side};
use crate::spatial::{Iso3, Quat, Vec3};

use super::mapping::{chain, moved_by_joint, Chest, Limb, LimbKind, Mapping};

/// Errors of normalisation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NormaliseError {
    /// The clip has no frames.
    #[error("the clip has no frames")]
    EmptyClip,
    /// A segment the mapping needs is absent.
    #[error("human segment {segment} is absent (needed by {needed_by}) at t = {t_s} s")]
    MissingSegment {
        /// Segment name.
        segment: &'static str,
        /// Limb or descriptor that needs it.
        needed_by: String,
        /// Frame time, s.
        t_s: f64,
    },
    /// A human segment between two keypoints has (near) zero length.
    #[error("limb {limb:?}: human length between keypoints {index} and {next} is {length_m} m")]
    ZeroHumanLength {
        /// Limb name.
        limb: String,
        /// First keypoint.
        index: usize,
        /// Second keypoint.
        next: usize,
        /// Median length found.
        length_m: f64,
    },
    /// Kinematics failed.
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
}

/// Which human frame gave the rotational offsets.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum CalibrationSource {
    /// A T-pose at this frame index (robot: the mapping's `tpose`).
    Tpose {
        /// Frame index.
        frame: usize,
    },
    /// An N-pose at this frame index (robot: `npose`).
    Npose {
        /// Frame index.
        frame: usize,
    },
    /// No calibration pose found: of the first two seconds, the frame closest to an
    /// N-pose (robot: `npose`).
    FirstFrames {
        /// Frame index.
        frame: usize,
    },
}

impl CalibrationSource {
    /// The frame index used.
    pub fn frame(&self) -> usize {
        match *self {
            CalibrationSource::Tpose { frame }
            | CalibrationSource::Npose { frame }
            | CalibrationSource::FirstFrames { frame } => frame,
        }
    }
}

/// Per-limb normalisation constants.
#[derive(Debug, Clone, PartialEq)]
pub struct LimbScaling {
    /// Limb name.
    pub name: String,
    /// Human segments of the keypoints.
    pub human_keypoints: Vec<Segment>,
    /// Human segment driving the end frame's orientation.
    pub human_end: Segment,
    /// Robot lengths between consecutive keypoints, m.
    pub robot_lengths_m: Vec<f64>,
    /// Human lengths (clip medians), m.
    pub human_lengths_m: Vec<f64>,
    /// Proximal keypoint in the robot torso frame, m.
    pub proximal_in_torso: Vec3,
    /// Distal keypoint in the end frame, m.
    pub distal_in_end: Vec3,
    /// Tracked point in the end frame, m.
    pub end_point_in_frame: Vec3,
    /// `R^rh`: `end_rotation = R_w * human_rotation * offset`.
    pub orientation_offset: Quat,
}

impl LimbScaling {
    /// Ratios robot / human per segment.
    pub fn ratios(&self) -> impl Iterator<Item = f64> + '_ {
        self.robot_lengths_m
            .iter()
            .zip(&self.human_lengths_m)
            .map(|(r, h)| r / h)
    }
}

/// A target for one limb end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndTarget {
    /// World position of the tracked point, m.
    pub point_in_world: Vec3,
    /// World orientation of the end frame.
    pub rotation: Quat,
}

/// Motion descriptors of one frame in the robot's world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Descriptors {
    /// Torso placement target (`world_from_torso`).
    pub world_from_torso: Iso3,
    /// Chest placement target (the torso's where the robot has no waist joints).
    pub world_from_chest: Iso3,
    /// Feet (sole frames), index 0 left, 1 right.
    pub feet: [EndTarget; 2],
    /// Hands, index 0 left, 1 right (robots with arms).
    pub hands: Option<[EndTarget; 2]>,
    /// Head (robots with a head joint).
    pub head: Option<EndTarget>,
}

/// Normalisation constants of a chest frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ChestScaling {
    /// Human segment driving the chest's orientation.
    pub human: Segment,
    /// `R^rh` of the chest.
    pub orientation_offset: Quat,
    /// The first waist joint's point in the torso frame, m.
    pub pivot_in_torso: Vec3,
    /// From that point to the chest origin, in the chest frame, m.
    pub pivot_to_chest_in_chest: Vec3,
}

/// Normalisation of one clip onto one robot (constants from the calibration).
#[derive(Debug, Clone, PartialEq)]
pub struct Normaliser {
    /// Which human frame calibrated.
    pub calibration: CalibrationSource,
    /// `R_w`: human world to robot world (a yaw).
    pub world_rotation: Quat,
    /// Human torso segment.
    pub human_torso: Segment,
    /// `R^rh` of the torso.
    pub torso_offset: Quat,
    /// The chest (robots with waist joints).
    pub chest: Option<ChestScaling>,
    /// Legs (0 left, 1 right), arms, head.
    pub legs: [LimbScaling; 2],
    /// Arms, 0 left, 1 right.
    pub arms: Option<[LimbScaling; 2]>,
    /// Head.
    pub head: Option<LimbScaling>,
}

/// Finds the calibration frame of a clip (see the module docs).
pub fn find_calibration(clip: &HumanClip) -> CalibrationSource {
    let horizon = ((2.0 * clip.rate_hz).ceil() as usize).max(1);
    let frames = clip.frames.iter().take(horizon);
    if let Some(i) = frames.clone().position(HumanClip::is_tpose) {
        return CalibrationSource::Tpose { frame: i };
    }
    let mut best: Option<(usize, f64)> = None;
    for (i, f) in frames.enumerate() {
        if let Some(s) = npose_straightness(f) {
            if best.is_none_or(|(_, b)| s > b) {
                best = Some((i, s));
            }
        }
    }
    match best {
        Some((frame, s)) if s >= NPOSE_STRAIGHTNESS => CalibrationSource::Npose { frame },
        Some((frame, _)) => CalibrationSource::FirstFrames { frame },
        None => CalibrationSource::FirstFrames { frame: 0 },
    }
}

/// An N-pose has every limb at least this straight down (`-dz / length`, cos 18°).
pub const NPOSE_STRAIGHTNESS: f64 = 0.95;

/// Smallest of `-dz / length` over both arms (hanging down) and legs (straight down).
fn npose_straightness(f: &HumanFrame) -> Option<f64> {
    use Segment::*;
    let limbs = [
        [LeftUpperArm, LeftForeArm, LeftHand],
        [RightUpperArm, RightForeArm, RightHand],
        [LeftUpperLeg, LeftLowerLeg, LeftFoot],
        [RightUpperLeg, RightLowerLeg, RightFoot],
    ];
    let mut worst = f64::INFINITY;
    for [a, b, c] in limbs {
        let (pa, pb, pc) = (f.position(a)?, f.position(b)?, f.position(c)?);
        let len = (pb - pa).norm() + (pc - pb).norm();
        if len <= 1e-6 {
            return None;
        }
        worst = worst.min(-(pc - pa).z / len);
    }
    Some(worst)
}

fn seg_rotation(f: &HumanFrame, s: Segment, needed_by: &str) -> Result<Quat, NormaliseError> {
    f.pose(s)
        .map(|p| p.rotation)
        .ok_or_else(|| missing(s, needed_by, f.t_s))
}

fn seg_position(f: &HumanFrame, s: Segment, needed_by: &str) -> Result<Vec3, NormaliseError> {
    f.position(s).ok_or_else(|| missing(s, needed_by, f.t_s))
}

fn missing(s: Segment, needed_by: &str, t_s: f64) -> NormaliseError {
    NormaliseError::MissingSegment {
        segment: s.name(),
        needed_by: needed_by.to_owned(),
        t_s,
    }
}

fn point_in_world(
    kin: &KinematicsScratch,
    frame: FrameId,
    p: &Vec3,
) -> Result<Vec3, KinematicsError> {
    let w = kin.placement(frame)?;
    Ok(w.rotation * p + w.translation.vector)
}

impl Normaliser {
    /// Calibrates on `clip` for `model` and `mapping`.
    pub fn calibrate(
        model: &RobotModel,
        mapping: &Mapping,
        clip: &HumanClip,
    ) -> Result<Self, NormaliseError> {
        let calibration = find_calibration(clip);
        let human = clip
            .frames
            .get(calibration.frame())
            .ok_or(NormaliseError::EmptyClip)?;
        let robot_q: &JointVec = match calibration {
            CalibrationSource::Tpose { .. } => &mapping.tpose,
            _ => &mapping.npose,
        };
        let mut kin = KinematicsScratch::new(model);
        let base = Base::new(FrameId(0), mapping.world_from_root);
        model.forward_kinematics(robot_q, &base, &mut kin)?;

        // Heading from the hip joints.
        let lh = seg_position(human, Segment::LeftUpperLeg, "heading")?;
        let rh = seg_position(human, Segment::RightUpperLeg, "heading")?;
        let left = lh - rh;
        let forward_yaw = left.y.atan2(left.x) - std::f64::consts::FRAC_PI_2;
        let world_rotation = Quat::from_axis_angle(&Vec3::z_axis(), -forward_yaw);

        let world_from_torso = kin.placement(mapping.torso_frame)?;
        let torso_rot_robot = Quat::from_rotation_matrix(&world_from_torso.rotation);
        let torso_rot_human = seg_rotation(human, mapping.human_torso, "torso")?;
        let torso_offset = (world_rotation * torso_rot_human).inverse() * torso_rot_robot;
        let chest = match &mapping.chest {
            Some(c) => Some(chest_scaling(
                model,
                mapping,
                &kin,
                c,
                human,
                &world_rotation,
            )?),
            None => None,
        };
        let torso_inv = world_from_torso.inverse();
        let upper_inv = kin.placement(mapping.upper_body_frame())?.inverse();

        let limb = |l: &Limb| -> Result<LimbScaling, NormaliseError> {
            let mut robot_pts = Vec::with_capacity(l.keypoints.len());
            for k in &l.keypoints {
                robot_pts.push(point_in_world(&kin, k.frame, &k.point_in_frame)?);
            }
            let robot_lengths_m: Vec<f64> =
                robot_pts.windows(2).map(|w| (w[1] - w[0]).norm()).collect();
            let mut human_lengths_m = Vec::with_capacity(robot_lengths_m.len());
            for (i, w) in l.keypoints.windows(2).enumerate() {
                let (a, b) = (w[0].human, w[1].human);
                let mut v: Vec<f64> = clip
                    .frames
                    .iter()
                    .filter_map(|f| Some((f.position(b)? - f.position(a)?).norm()))
                    .collect();
                v.sort_by(f64::total_cmp);
                let median = v.get(v.len() / 2).copied().unwrap_or(0.0);
                if median.is_nan() || median <= 1e-6 {
                    return Err(NormaliseError::ZeroHumanLength {
                        limb: l.name.clone(),
                        index: i,
                        next: i + 1,
                        length_m: median,
                    });
                }
                human_lengths_m.push(median);
            }
            let first = robot_pts.first().copied().unwrap_or_default();
            let last = robot_pts.last().copied().unwrap_or_default();
            let root_inv = match l.kind {
                LimbKind::Leg => &torso_inv,
                LimbKind::Arm | LimbKind::Head => &upper_inv,
            };
            let proximal_in_torso = root_inv * na::Point3::from(first);
            let world_from_end = kin.placement(l.end_frame)?;
            let distal_in_end = world_from_end.inverse() * na::Point3::from(last);
            let end_rot_robot = Quat::from_rotation_matrix(&world_from_end.rotation);
            let end_rot_human = seg_rotation(human, l.human_end, &l.name)?;
            Ok(LimbScaling {
                name: l.name.clone(),
                human_keypoints: l.keypoints.iter().map(|k| k.human).collect(),
                human_end: l.human_end,
                robot_lengths_m,
                human_lengths_m,
                proximal_in_torso: proximal_in_torso.coords,
                distal_in_end: distal_in_end.coords,
                end_point_in_frame: l.end_point_in_frame,
                orientation_offset: (world_rotation * end_rot_human).inverse() * end_rot_robot,
            })
        };
        Ok(Self {
            calibration,
            world_rotation,
            human_torso: mapping.human_torso,
            torso_offset,
            chest,
            legs: [limb(&mapping.legs[0])?, limb(&mapping.legs[1])?],
            arms: match &mapping.arms {
                Some([l, r]) => Some([limb(l)?, limb(r)?]),
                None => None,
            },
            head: mapping.head.as_ref().map(limb).transpose()?,
        })
    }

    /// Scaled vector from the proximal to the distal keypoint, robot world axes.
    fn scaled_chain(&self, l: &LimbScaling, f: &HumanFrame) -> Result<Vec3, NormaliseError> {
        let mut v = Vec3::zeros();
        for (w, ratio) in l.human_keypoints.windows(2).zip(l.ratios()) {
            let a = seg_position(f, w[0], &l.name)?;
            let b = seg_position(f, w[1], &l.name)?;
            v += ratio * (self.world_rotation * (b - a));
        }
        Ok(v)
    }

    fn end_target(
        &self,
        l: &LimbScaling,
        f: &HumanFrame,
        world_from_torso: &Iso3,
    ) -> Result<EndTarget, NormaliseError> {
        let proximal = world_from_torso * na::Point3::from(l.proximal_in_torso);
        let distal = proximal.coords + self.scaled_chain(l, f)?;
        let rotation =
            self.world_rotation * seg_rotation(f, l.human_end, &l.name)? * l.orientation_offset;
        let origin = distal - rotation * l.distal_in_end;
        Ok(EndTarget {
            point_in_world: origin + rotation * l.end_point_in_frame,
            rotation,
        })
    }

    /// Target rotation of the torso for a frame.
    pub fn torso_rotation(&self, f: &HumanFrame) -> Result<Quat, NormaliseError> {
        Ok(self.world_rotation * seg_rotation(f, self.human_torso, "torso")? * self.torso_offset)
    }

    /// The descriptors of human frame `f`, anchored on the robot's support sole `support`
    /// at `world_from_sole`.
    pub fn descriptors(
        &self,
        f: &HumanFrame,
        support: Side,
        world_from_sole: &Iso3,
    ) -> Result<Descriptors, NormaliseError> {
        let torso_rotation = self.torso_rotation(f)?;
        let leg = &self.legs[support.index()];
        let ankle = world_from_sole * na::Point3::from(leg.distal_in_end);
        let hip = ankle.coords - self.scaled_chain(leg, f)?;
        let torso_position = hip - torso_rotation * leg.proximal_in_torso;
        let world_from_torso = Iso3::from_parts(torso_position.into(), torso_rotation);
        let world_from_chest = match &self.chest {
            Some(c) => {
                let rotation =
                    self.world_rotation * seg_rotation(f, c.human, "chest")? * c.orientation_offset;
                let pivot = world_from_torso * na::Point3::from(c.pivot_in_torso);
                let origin = pivot.coords + rotation * c.pivot_to_chest_in_chest;
                Iso3::from_parts(origin.into(), rotation)
            }
            None => world_from_torso,
        };
        let hands = match &self.arms {
            Some([l, r]) => Some([
                self.end_target(l, f, &world_from_chest)?,
                self.end_target(r, f, &world_from_chest)?,
            ]),
            None => None,
        };
        let head = match &self.head {
            Some(h) => Some(self.end_target(h, f, &world_from_chest)?),
            None => None,
        };
        Ok(Descriptors {
            world_from_torso,
            world_from_chest,
            feet: [
                self.end_target(&self.legs[0], f, &world_from_torso)?,
                self.end_target(&self.legs[1], f, &world_from_torso)?,
            ],
            hands,
            head,
        })
    }
}

/// The chest's constants at calibration (`kin` holds the calibration configuration).
fn chest_scaling(
    model: &RobotModel,
    mapping: &Mapping,
    kin: &KinematicsScratch,
    chest: &Chest,
    human: &HumanFrame,
    world_rotation: &Quat,
) -> Result<ChestScaling, NormaliseError> {
    let world_from_torso = kin.placement(mapping.torso_frame)?;
    let world_from_chest = kin.placement(chest.frame)?;
    // The first frame on the way to the chest that a joint moves: the waist's pivot.
    let (frames, _) = chain(model, mapping.torso_frame, chest.frame);
    let pivot_frame = frames
        .iter()
        .copied()
        .find(|&f| moved_by_joint(model, f))
        .unwrap_or(chest.frame);
    let pivot = kin.placement(pivot_frame)?.translation.vector;
    let chest_origin = world_from_chest.translation.vector;
    let robot_rotation = Quat::from_rotation_matrix(&world_from_chest.rotation);
    let human_rotation = seg_rotation(human, chest.human, "chest")?;
    Ok(ChestScaling {
        human: chest.human,
        orientation_offset: (world_rotation * human_rotation).inverse() * robot_rotation,
        pivot_in_torso: (world_from_torso.inverse() * na::Point3::from(pivot)).coords,
        pivot_to_chest_in_chest: world_from_chest.rotation.inverse() * (chest_origin - pivot),
    })
}
