//! `--mapping auto`: a [`MappingFile`] inferred from the URDF tree alone, so that a
//! humanoid nobody has mapped yet can be retargeted at once (and the result written out
//! as TOML to edit).
//!
//! Rules (geometry at the zero configuration, root link at the world origin, REP-103 axes:
//! x forward, y left, z up):
//! * *Joint-bearing* branches contain independent joints (mimic joints, e.g. fingers that
//!   follow a gripper, do not count). The **torso** is the first frame from the root with
//!   at least three joint-bearing branches; if it has exactly three and one of them leads
//!   to another frame with three or more (a waist joint between pelvis and chest), that
//!   frame is the torso and the limbs are its branches plus the other two.
//! * Each branch is followed while it does not branch; it ends at its last independent
//!   joint's child link, or at the frame where it branches (a palm with fingers).
//! * **Legs** are the two limbs whose subtrees reach lowest; **arms** the two remaining
//!   limbs whose ends are most lateral (largest +y: left, most negative y: right);
//!   the **head** the highest of the rest. Other limbs are not mapped.
//! * The **foot frame** is the lowest frame rigidly attached to the leg end (NAO `l_sole`),
//!   ties broken by the smallest horizontal offset; hand and head frames are the limb ends.
//!   When no free joint of an arm moves its hand frame origin (ROBOTIS OP3's forearm link
//!   ends at the elbow axis), the tracked hand point is put at twice the link's centre of
//!   mass (the far end of a uniform forearm).
//! * A joint that other joints mimic and that moves only the end of an arm is a
//!   **gripper** and is locked (NAO `LHand`/`RHand`).
//! * **Keypoints** (source paper eq. 8 segments): proximal = the last joint point before the middle
//!   one (hip / shoulder centre), middle = the intermediate joint point closest to half
//!   the chain's length (knee / elbow), distal = the leg end (ankle) or the tracked hand
//!   point; the head uses its first joint and its end.
//! * **Calibration poses** come from CLIK at set-up: N-pose = arms straight down and legs
//!   straight down with flat feet, T-pose = arms straight out sideways.

use std::collections::BTreeMap;

use crate::kinematics::{Base, FrameId, JointCoupling, JointVec, KinematicsScratch, RobotModel};
use crate::spatial::{Iso3, Quat, Vec3};

use super::mapping::{
    chain, CalibrationSpec, KeypointSpec, LimbKind, LimbSide, LimbSpec, MappingFile,
};
use crate::kinematics::clik::{ClikError, ClikParams, ClikSolver, Task};

/// Errors of automatic mapping.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AutoMapError {
    /// The tree does not look like a humanoid (fewer than five limbs from a torso).
    #[error("URDF {robot:?} does not look like a humanoid: {message}")]
    NotHumanoid {
        /// Robot name.
        robot: String,
        /// What was found.
        message: String,
    },
    /// Kinematics failed.
    #[error(transparent)]
    Kinematics(#[from] crate::kinematics::KinematicsError),
    /// The calibration-pose IK failed.
    #[error(transparent)]
    Clik(#[from] ClikError),
}

/// One limb found in the tree.
#[derive(Debug, Clone)]
struct FoundLimb {
    /// First frame of the branch (child of the torso side).
    branch: FrameId,
    /// Limb end (last joint's child or branching frame).
    end: FrameId,
    /// Lowest z of any frame in the branch subtree at the zero configuration.
    lowest_z: f64,
}

struct Tree {
    children: Vec<Vec<usize>>,
    own: Vec<bool>,
    below: Vec<usize>,
}

impl Tree {
    fn new(model: &RobotModel) -> Self {
        let n = model.frame_count();
        let mut children = vec![Vec::new(); n];
        let mut own = vec![false; n];
        for (i, f) in model.frames().iter().enumerate() {
            if let Some(p) = f.parent {
                if let Some(c) = children.get_mut(p.index()) {
                    c.push(i);
                }
            }
            if let (Some(ji), Some(o)) = (f.parent_joint, own.get_mut(i)) {
                *o = matches!(
                    model.joints().get(ji).map(|j| j.coupling),
                    Some(JointCoupling::Independent { .. })
                );
            }
        }
        let mut below = vec![0usize; n];
        // Frames are topologically ordered: children after parents.
        for i in (0..n).rev() {
            let add = below.get(i).copied().unwrap_or(0) + usize::from(own.get(i) == Some(&true));
            if let Some(p) = model.frames().get(i).and_then(|f| f.parent) {
                if let Some(b) = below.get_mut(p.index()) {
                    *b += add;
                }
            }
        }
        Self {
            children,
            own,
            below,
        }
    }

    fn joint_branches(&self, f: usize) -> Vec<usize> {
        self.children
            .get(f)
            .map(|c| {
                c.iter()
                    .copied()
                    .filter(|&c| {
                        self.own.get(c) == Some(&true) || self.below.get(c).is_some_and(|b| *b > 0)
                    })
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Follows a branch while it does not branch: (end, branches at the end).
    fn follow(&self, start: usize) -> (usize, usize) {
        let mut f = start;
        loop {
            let b = self.joint_branches(f);
            match b.as_slice() {
                [only] => f = *only,
                _ => return (f, b.len()),
            }
        }
    }

    fn subtree(&self, f: usize, out: &mut Vec<usize>) {
        out.push(f);
        if let Some(c) = self.children.get(f) {
            for &c in c {
                self.subtree(c, out);
            }
        }
    }
}

/// Infers a mapping for `model` (see the module docs for the rules).
pub fn auto_mapping(model: &RobotModel) -> Result<MappingFile, AutoMapError> {
    let not_humanoid = |message: String| AutoMapError::NotHumanoid {
        robot: model.name().to_owned(),
        message,
    };
    let tree = Tree::new(model);
    let mut kin = KinematicsScratch::new(model);
    let zero = JointVec::zeros(model);
    model.forward_kinematics(&zero, &Base::fixed_root(), &mut kin)?;
    let pos = |f: usize| -> Vec3 {
        kin.placements()
            .get(f)
            .map_or(Vec3::zeros(), |p| p.translation.vector)
    };

    // Torso.
    let mut torso = model.root().index();
    loop {
        let b = tree.joint_branches(torso);
        match b.as_slice() {
            [only] => torso = *only,
            b if b.len() >= 3 => break,
            b => {
                return Err(not_humanoid(format!(
                    "frame {:?} has {} joint-bearing branches",
                    model.frame_name(FrameId(torso)),
                    b.len()
                )))
            }
        }
    }
    let mut branches = tree.joint_branches(torso);
    if branches.len() == 3 {
        let waist = branches.iter().position(|&b| tree.follow(b).1 >= 3);
        if let Some(w) = waist {
            if let Some(&wb) = branches.get(w) {
                let (chest, _) = tree.follow(wb);
                let mut limbs: Vec<usize> = branches
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| *i != w)
                    .map(|(_, &b)| b)
                    .collect();
                limbs.extend(tree.joint_branches(chest));
                torso = chest;
                branches = limbs;
            }
        }
    }
    let mut found: Vec<FoundLimb> = Vec::new();
    for &b in &branches {
        let (end, _) = tree.follow(b);
        let mut sub = Vec::new();
        tree.subtree(b, &mut sub);
        let lowest_z = sub.iter().map(|&f| pos(f).z).fold(f64::INFINITY, f64::min);
        found.push(FoundLimb {
            branch: FrameId(b),
            end: FrameId(end),
            lowest_z,
        });
    }
    if found.len() < 5 {
        return Err(not_humanoid(format!(
            "torso {:?} has {} limbs, five are needed (two legs, two arms, a head)",
            model.frame_name(FrameId(torso)),
            found.len()
        )));
    }
    // Legs: the two lowest.
    found.sort_by(|a, b| a.lowest_z.total_cmp(&b.lowest_z));
    let mut rest = found.split_off(2);
    let mut legs = found;
    legs.sort_by(|a, b| pos(b.end.index()).y.total_cmp(&pos(a.end.index()).y));
    // Arms: most lateral.
    rest.sort_by(|a, b| pos(b.end.index()).y.total_cmp(&pos(a.end.index()).y));
    let right_arm = rest.pop();
    let left_arm = if rest.is_empty() {
        None
    } else {
        Some(rest.remove(0))
    };
    rest.sort_by(|a, b| pos(b.end.index()).z.total_cmp(&pos(a.end.index()).z));
    let head = rest.first().cloned();
    let (Some(left_arm), Some(right_arm), Some(head), [left_leg, right_leg]) =
        (left_arm, right_arm, head, legs.as_slice())
    else {
        return Err(not_humanoid("could not classify five limbs".to_owned()));
    };
    let _ = (left_leg.branch, right_leg.branch, head.branch);

    let torso_id = FrameId(torso);
    let mut locked: Vec<String> = Vec::new();
    let mut limbs = Vec::new();
    for (kind, side, limb) in [
        (LimbKind::Leg, Some(LimbSide::Left), left_leg),
        (LimbKind::Leg, Some(LimbSide::Right), right_leg),
        (LimbKind::Arm, Some(LimbSide::Left), &left_arm),
        (LimbKind::Arm, Some(LimbSide::Right), &right_arm),
        (LimbKind::Head, None, &head),
    ] {
        limbs.push(limb_spec(
            model,
            &tree,
            &kin,
            torso_id,
            kind,
            side,
            limb,
            &mut locked,
        )?);
    }
    let mut file = MappingFile {
        robot: model.name().to_owned(),
        torso_frame: model.frame_name(torso_id).to_owned(),
        human_torso: "Pelvis".to_owned(),
        locked_joints: locked,
        calibration: CalibrationSpec::default(),
        limbs,
    };
    file.calibration = calibration_poses(model, &file)?;
    Ok(file)
}

fn name_of_joint(model: &RobotModel, i: usize) -> String {
    model.joint_names().get(i).cloned().unwrap_or_default()
}

/// The last frame of a limb that moves freely: an arm whose end joint others mimic ends in a
/// gripper, whose joint is locked (added to `locked`), and the limb's free end is its parent.
fn free_end_of(
    model: &RobotModel,
    kind: LimbKind,
    limb: &FoundLimb,
    locked: &mut Vec<String>,
) -> FrameId {
    let mut free_end = limb.end;
    if kind == LimbKind::Arm {
        let end_joint = model
            .frames()
            .get(limb.end.index())
            .and_then(|f| f.parent_joint)
            .and_then(|j| model.joints().get(j));
        if let Some(JointCoupling::Independent { index }) = end_joint.map(|j| j.coupling) {
            let mimicked = model
                .joints()
                .iter()
                .any(|j| matches!(j.coupling, JointCoupling::Mimic { index: m, .. } if m == index));
            if mimicked {
                let name = name_of_joint(model, index);
                if !locked.contains(&name) {
                    locked.push(name);
                }
                if let Some(p) = model.frames().get(limb.end.index()).and_then(|f| f.parent) {
                    free_end = p;
                }
            }
        }
    }
    free_end
}

#[allow(clippy::too_many_arguments)]
fn limb_spec(
    model: &RobotModel,
    tree: &Tree,
    kin: &KinematicsScratch,
    torso: FrameId,
    kind: LimbKind,
    side: Option<LimbSide>,
    limb: &FoundLimb,
    locked: &mut Vec<String>,
) -> Result<LimbSpec, AutoMapError> {
    let placement = |f: FrameId| kin.world_from_frame(f);
    let side_word = match side {
        Some(LimbSide::Left) => "left",
        Some(LimbSide::Right) => "right",
        None => "",
    };
    let human = |stem: &str| -> String {
        match side {
            Some(LimbSide::Left) => format!("Left{stem}"),
            Some(LimbSide::Right) => format!("Right{stem}"),
            None => stem.to_owned(),
        }
    };
    let (path_frames, _) = chain(model, torso, limb.end);
    let free_end = free_end_of(model, kind, limb, locked);
    // End frame and tracked point.
    let (end_frame, end_point) = match kind {
        LimbKind::Leg => (
            lowest_rigid_frame(model, tree, kin, limb.end)?,
            Vec3::zeros(),
        ),
        LimbKind::Head => (limb.end, Vec3::zeros()),
        LimbKind::Arm => {
            let w_end = placement(limb.end)?;
            let last_free_joint_point = placement(free_end)?.translation.vector;
            let moved = (w_end.translation.vector - last_free_joint_point).norm() > 0.01;
            if free_end != limb.end || moved {
                (limb.end, Vec3::zeros())
            } else {
                let inertial = model
                    .frames()
                    .get(limb.end.index())
                    .map(|f| f.inertial.clone());
                let p = match inertial {
                    Some(i) if i.mass_kg > 0.0 && i.com_in_link.norm() > 0.01 => {
                        2.0 * i.com_in_link
                    }
                    _ => Vec3::zeros(),
                };
                (limb.end, p)
            }
        }
    };
    // Joint points along the chain (child frames of movable joints), then the end point.
    let mut points: Vec<(FrameId, Vec3, Vec3)> = Vec::new(); // (frame, point in frame, world)
    for &f in &path_frames {
        let movable = model
            .frames()
            .get(f.index())
            .and_then(|fr| fr.parent_joint)
            .and_then(|j| model.joints().get(j))
            .is_some_and(|j| j.coupling.linear_map().is_some());
        if movable {
            points.push((f, Vec3::zeros(), placement(f)?.translation.vector));
        }
    }
    let distal = match kind {
        LimbKind::Leg => (limb.end, Vec3::zeros()),
        _ => (end_frame, end_point),
    };
    let w_distal = placement(distal.0)? * nalgebra::Point3::from(distal.1);
    let coincident = points
        .last()
        .is_some_and(|l| (l.2 - w_distal.coords).norm() < 1e-6);
    if coincident {
        points.pop();
    }
    points.push((distal.0, distal.1, w_distal.coords));
    let keypoints = match kind {
        LimbKind::Head => {
            let first =
                points
                    .first()
                    .cloned()
                    .unwrap_or((limb.end, Vec3::zeros(), w_distal.coords));
            vec![
                KeypointSpec {
                    human: "Neck".to_owned(),
                    frame: model.frame_name(first.0).to_owned(),
                    point: round3(first.1),
                },
                KeypointSpec {
                    human: "Head".to_owned(),
                    frame: model.frame_name(distal.0).to_owned(),
                    point: round3(distal.1),
                },
            ]
        }
        LimbKind::Leg | LimbKind::Arm => {
            let (proximal, middle) = split_chain(&points);
            let names = if kind == LimbKind::Leg {
                ["UpperLeg", "LowerLeg", "Foot"]
            } else {
                ["UpperArm", "ForeArm", "Hand"]
            };
            let mk = |k: usize, stem: &str| -> KeypointSpec {
                let (f, p, _) =
                    points
                        .get(k)
                        .cloned()
                        .unwrap_or((limb.end, Vec3::zeros(), Vec3::zeros()));
                KeypointSpec {
                    human: human(stem),
                    frame: model.frame_name(f).to_owned(),
                    point: round3(p),
                }
            };
            vec![
                mk(proximal, names[0]),
                mk(middle, names[1]),
                mk(points.len().saturating_sub(1), names[2]),
            ]
        }
    };
    let (_, joints) = chain(model, torso, end_frame);
    let (name, human_end) = match kind {
        LimbKind::Leg => (format!("{side_word}_leg"), human("Foot")),
        LimbKind::Arm => (format!("{side_word}_arm"), human("Hand")),
        LimbKind::Head => ("head".to_owned(), "Head".to_owned()),
    };
    Ok(LimbSpec {
        name,
        kind,
        side,
        joints: joints
            .into_iter()
            .map(|i| name_of_joint(model, i))
            .collect(),
        end_frame: model.frame_name(end_frame).to_owned(),
        end_point: round3(end_point),
        human_end,
        keypoints,
    })
}

fn round3(v: Vec3) -> [f64; 3] {
    let r = |x: f64| (x * 1e6).round() / 1e6;
    [r(v.x), r(v.y), r(v.z)]
}

/// (proximal index, middle index) into the chain points (last one = distal).
fn split_chain(points: &[(FrameId, Vec3, Vec3)]) -> (usize, usize) {
    let n = points.len();
    if n < 3 {
        return (0, n.saturating_sub(1) / 2);
    }
    let mut cum = vec![0.0; n];
    for i in 1..n {
        let d = match (points.get(i), points.get(i - 1)) {
            (Some(a), Some(b)) => (a.2 - b.2).norm(),
            _ => 0.0,
        };
        cum[i] = cum[i - 1] + d;
    }
    let total = cum[n - 1].max(1e-12);
    let first = cum[0];
    let last = cum[n - 1];
    let mut middle = None;
    let mut best = f64::INFINITY;
    for (i, &c) in cum.iter().enumerate().take(n - 1).skip(1) {
        if c - first < 1e-6 || last - c < 1e-6 {
            continue;
        }
        let score = (c / total - 0.5).abs();
        if score < best {
            best = score;
            middle = Some(i);
        }
    }
    let Some(middle) = middle else {
        return (0, n / 2);
    };
    let proximal = (0..middle)
        .rev()
        .find(|&i| cum[middle] - cum[i] > 1e-6)
        .unwrap_or(0);
    (proximal, middle)
}

/// The lowest frame rigidly attached to `end` (ties: smallest horizontal offset).
fn lowest_rigid_frame(
    model: &RobotModel,
    tree: &Tree,
    kin: &KinematicsScratch,
    end: FrameId,
) -> Result<FrameId, AutoMapError> {
    let origin = kin.position_in_world(end)?;
    let mut best = (end, origin.z, 0.0);
    let mut stack = vec![end.index()];
    while let Some(f) = stack.pop() {
        let Some(children) = tree.children.get(f) else {
            continue;
        };
        for &c in children {
            let fixed = model
                .frames()
                .get(c)
                .and_then(|fr| fr.parent_joint)
                .and_then(|j| model.joints().get(j))
                .is_some_and(|j| j.coupling.linear_map().is_none());
            if !fixed {
                continue;
            }
            stack.push(c);
            let p = kin.position_in_world(FrameId(c))?;
            let horizontal = ((p.x - origin.x).powi(2) + (p.y - origin.y).powi(2)).sqrt();
            let lower = p.z < best.1 - 1e-6;
            let tie = (p.z - best.1).abs() <= 1e-6 && horizontal < best.2 - 1e-9;
            if lower || tie {
                best = (FrameId(c), p.z, horizontal);
            }
        }
    }
    Ok(best.0)
}

/// Calibration poses by CLIK from the zero configuration (torso fixed, upright).
fn calibration_poses(
    model: &RobotModel,
    file: &MappingFile,
) -> Result<CalibrationSpec, AutoMapError> {
    let mut kin = KinematicsScratch::new(model);
    let base = Base::fixed_root();
    let mut out = CalibrationSpec::default();
    for tpose in [false, true] {
        let mut q = model.neutral();
        model.forward_kinematics(&q, &base, &mut kin)?;
        let mut solver = ClikSolver::new(
            model,
            ClikParams {
                max_position_step_m: 0.02,
                ..ClikParams::default()
            },
        )?;
        for name in &file.locked_joints {
            if let Ok(i) = model.joint_index(name) {
                solver.set_joint_locked(i, true)?;
            }
        }
        for limb in &file.limbs {
            if limb.kind == LimbKind::Head {
                continue;
            }
            let frame = |n: &str| model.frame_id(n);
            let kp: Vec<Vec3> = limb
                .keypoints
                .iter()
                .map(|k| {
                    let f = frame(&k.frame)?;
                    let w = kin.world_from_frame(f)?;
                    Ok((w * nalgebra::Point3::new(k.point[0], k.point[1], k.point[2])).coords)
                })
                .collect::<Result<_, crate::kinematics::KinematicsError>>()?;
            let (Some(first), Some(last)) = (kp.first(), kp.last()) else {
                continue;
            };
            let length: f64 = kp.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
            let end = frame(&limb.end_frame)?;
            let end_w = kin.world_from_frame(end)?;
            let end_point = Vec3::new(limb.end_point[0], limb.end_point[1], limb.end_point[2]);
            let tracked = (end_w * nalgebra::Point3::from(end_point)).coords;
            // The tracked point keeps its offset from the distal keypoint.
            let offset = tracked - last;
            let dir = match (limb.kind, tpose, limb.side) {
                (LimbKind::Arm, true, Some(LimbSide::Left)) => Vec3::y(),
                (LimbKind::Arm, true, Some(LimbSide::Right)) => -Vec3::y(),
                _ => -Vec3::z(),
            };
            let target = first + dir * (0.999 * length) + offset;
            let task = if limb.kind == LimbKind::Leg {
                let pose = Iso3::from_parts(target.into(), Quat::identity());
                Task::frame_pose(&limb.name, end, pose, 0).with_point_in_frame(end_point)
            } else {
                Task::frame_position(&limb.name, end, target, 1).with_point_in_frame(end_point)
            };
            solver.add_task(model, task)?;
        }
        solver.solve(model, &mut q, &base, 1.0, 400, 1e-6, 1e-6)?;
        let map: BTreeMap<String, f64> = model
            .joint_names()
            .iter()
            .zip(q.as_slice())
            .filter(|(_, v)| v.abs() > 1e-6)
            .map(|(n, v)| (n.clone(), (v * 1e6).round() / 1e6))
            .collect();
        if tpose {
            out.tpose = map;
        } else {
            out.npose = map;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::retarget::mapping::{Limb, Mapping};

    const OP3_URDF: &str = include_str!("../../../assets/robots/robotis_op3.urdf");

    fn sorted(v: &[usize]) -> Vec<usize> {
        let mut v = v.to_vec();
        v.sort_unstable();
        v
    }

    /// Same joints, end frame and keypoint frames/segments, limb by limb.
    fn assert_equivalent(a: &Mapping, b: &Mapping) {
        assert_eq!(a.torso_frame, b.torso_frame);
        assert_eq!(sorted(&a.locked_joints), sorted(&b.locked_joints));
        let la: [&Limb; 5] = a.limbs();
        let lb: [&Limb; 5] = b.limbs();
        for (x, y) in la.iter().zip(lb.iter()) {
            assert_eq!(x.kind, y.kind);
            assert_eq!(x.side, y.side);
            assert_eq!(sorted(&x.joints), sorted(&y.joints), "{}", x.name);
            assert_eq!(x.end_frame, y.end_frame, "{}", x.name);
            assert_eq!(x.human_end, y.human_end);
            let kx: Vec<_> = x.keypoints.iter().map(|k| (k.human, k.frame)).collect();
            let ky: Vec<_> = y.keypoints.iter().map(|k| (k.human, k.frame)).collect();
            assert_eq!(kx, ky, "{}", x.name);
        }
    }

    #[test]
    fn nao_auto_mapping_matches_the_shipped_one() {
        let m = RobotModel::nao_v50().unwrap();
        let auto = auto_mapping(&m).unwrap().resolve(&m).unwrap();
        let shipped = MappingFile::nao().unwrap().resolve(&m).unwrap();
        assert_equivalent(&auto, &shipped);
        // The inferred N-pose hangs the arms down: hands below the shoulders.
        let mut kin = KinematicsScratch::new(&m);
        m.forward_kinematics(&auto.npose, &Base::fixed_root(), &mut kin)
            .unwrap();
        for arm in &auto.arms {
            let sh = kin.position_in_world(arm.keypoints[0].frame).unwrap();
            let hand = kin.position_in_world(arm.end_frame).unwrap();
            assert!(sh.z - hand.z > 0.18, "{}: {sh} {hand}", arm.name);
        }
        // The T-pose raises them (NAO's shoulder roll stops at 76 degrees).
        m.forward_kinematics(&auto.tpose, &Base::fixed_root(), &mut kin)
            .unwrap();
        let sh = kin
            .position_in_world(auto.arms[0].keypoints[0].frame)
            .unwrap();
        let hand = kin.position_in_world(auto.arms[0].end_frame).unwrap();
        assert!(hand.y - sh.y > 0.15, "{sh} {hand}");
    }

    #[test]
    fn op3_auto_mapping_matches_the_shipped_one() {
        let m = RobotModel::robotis_op3().unwrap();
        let file = auto_mapping(&m).unwrap();
        let auto = file.resolve(&m).unwrap();
        let shipped = MappingFile::op3().unwrap().resolve(&m).unwrap();
        assert_equivalent(&auto, &shipped);
        // Virtual hand point beyond the elbow axis, about 0.14 m along the forearm.
        let p = auto.arms[0].end_point_in_frame;
        assert!((p.norm() - 0.146).abs() < 0.01, "{p}");
        // Written out and read back, it is the same mapping.
        let text = file.to_toml_string().unwrap();
        let back = MappingFile::from_toml_str(&text, "auto").unwrap();
        assert_eq!(back, file);
    }

    #[test]
    fn crlf_urdf_and_other_joint_order_work() {
        let crlf = OP3_URDF.replace("\r\n", "\n").replace('\n', "\r\n");
        let m = RobotModel::from_urdf_str(&crlf).unwrap();
        let a = auto_mapping(&m).unwrap();
        assert_eq!(
            a,
            auto_mapping(&RobotModel::robotis_op3().unwrap()).unwrap()
        );
        let reference = RobotModel::robotis_op3().unwrap();
        let mut order: Vec<&str> = reference.joint_names().iter().map(String::as_str).collect();
        order.reverse();
        let rev = RobotModel::from_urdf_str_with_order(OP3_URDF, &order).unwrap();
        let b = auto_mapping(&rev).unwrap().resolve(&rev).unwrap();
        assert_eq!(b.legs[0].joints.len(), 6);
        assert_eq!(
            rev.joint_names()[0],
            reference.joint_names()[reference.dof() - 1]
        );
    }

    #[test]
    fn pitch_only_ankles_work() {
        let text = OP3_URDF
            .replace(
                "<joint name=\"l_ank_roll\" type=\"revolute\">",
                "<joint name=\"l_ank_roll\" type=\"fixed\">",
            )
            .replace(
                "<joint name=\"r_ank_roll\" type=\"revolute\">",
                "<joint name=\"r_ank_roll\" type=\"fixed\">",
            );
        let m = RobotModel::from_urdf_str(&text).unwrap();
        assert_eq!(m.dof(), 18);
        let a = auto_mapping(&m).unwrap().resolve(&m).unwrap();
        assert_eq!(a.legs[0].joints.len(), 5);
        assert_eq!(a.legs[1].joints.len(), 5);
        assert_eq!(a.arms[0].joints.len(), 3);
    }

    #[test]
    fn a_single_arm_is_not_a_humanoid() {
        let urdf = r#"<robot name="arm">
            <link name="base"/><link name="a"/><link name="b"/>
            <joint name="j1" type="revolute"><parent link="base"/><child link="a"/>
              <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
            <joint name="j2" type="revolute"><parent link="a"/><child link="b"/>
              <origin xyz="0 0 0.2"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
            </robot>"#;
        let m = RobotModel::from_urdf_str(urdf).unwrap();
        assert!(matches!(
            auto_mapping(&m),
            Err(AutoMapError::NotHumanoid { .. })
        ));
    }
}
