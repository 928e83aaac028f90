//! `--mapping auto`: a [`MappingFile`] inferred from the URDF tree alone, so that a
//! humanoid nobody has mapped yet can be retargeted at once (and the result written out
//! as TOML to edit).
//!
//! Rules (geometry at the zero configuration, root link at the origin; up is +z, which is
//! checked; forward is found):
//! * *Tips* are the ends of the independent-joint chains (mimic joints, e.g. fingers that
//!   follow a gripper, do not count as joints of their own).
//! * **Legs**: the lowest tip (its subtree reaching lowest) and the lowest tip that forks
//!   from it with at least three joints on each side. Where they fork is the **pelvis**
//!   (the torso frame); legs must hang down along −z from it, else the URDF is refused.
//! * **Forward** is perpendicular to the line between the feet, on the side a knee's
//!   flexion (the side of its larger limit) does not move the ankle to; failing that
//!   (symmetric or no knee limits), where the feet's mass, then their sole frames, lie
//!   well ahead of the ankles; then nearer the root's +x. It is written as `forward_in_root` (iCub's root x points
//!   backwards, Poppy's forward is −y). Left is up × forward.
//! * **Arms**: of the other tips, the ones farthest to the left and to the right (beyond
//!   a quarter of the feet's spacing) that fork with at least two joints each. Where they
//!   fork is the **chest**; joints between pelvis and chest are the **waist** (Unitree G1,
//!   iCub, JVRC-1, Poppy), driven by the human chest (`T8`) through the mapping's
//!   `chest_frame`. No such pair: the robot has no arms (Berkeley Humanoid).
//! * An arm's or the head's own chain starts where its tips leave the torso chain, so a
//!   limb may hang from any link between pelvis and chest; its keypoints lie on its own
//!   chain, while its joints may include waist joints above it.
//! * **Head**: the highest remaining tip on the torso reached through a joint; none
//!   when the head is not a joint (Unitree G1), and its target is then dropped.
//! * Each limb is followed from its first link while its moving joints (mimic ones
//!   included) do not branch: it ends at its last joint's child link, or where it
//!   branches (a palm with fingers: NAO's wrist, JVRC-1's).
//! * Joints that no limb or waist drives (fingers, grippers, toes) are locked, and so is
//!   a joint that others mimic where it moves only the end of an arm (a gripper).
//! * A knee whose URDF range reaches past straight (the side opposite its flexion) is
//!   retargeted from straight on (`joint_ranges`): JVRC-1's zero configuration is 9° past
//!   straight, and from there the IK settled on a backwards knee.
//! * The **foot frame** is the lowest frame rigidly attached to the leg end (NAO `l_sole`),
//!   ties broken by the smallest horizontal offset; hand and head frames are the limb ends.
//!   Where the hand link reaches well beyond its origin (its mass centre farther out than
//!   [`FOREARM_REACH`] of the shoulder distance: ROBOTIS OP3's forearm link, whose origin is
//!   the elbow axis), the tracked hand point is put at twice the link's centre of mass
//!   (the far end of a uniform forearm).
//! * **Keypoints** (source paper eq. 8 segments): proximal = the last joint point before the middle
//!   one (hip / shoulder centre), middle = the intermediate joint point closest to half
//!   the chain's length (knee / elbow), distal = the leg end (ankle) or the tracked hand
//!   point; the head uses its first joint and its end.
//! * **Calibration poses** come from CLIK at set-up with the waist and head held at zero:
//!   N-pose = arms straight down and legs straight down with the soles as at the zero
//!   configuration, T-pose = arms straight out sideways.

use std::collections::BTreeMap;

use crate::kinematics::{Base, FrameId, JointCoupling, JointVec, KinematicsScratch, RobotModel};
use crate::spatial::{Iso3, Quat, Vec3};

use super::mapping::{
    body_world_from_root, chain, moved_by_joint, CalibrationSpec, KeypointSpec, LimbKind, LimbSide,
    LimbSpec, MappingFile, DEFAULT_HUMAN_CHEST,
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
    /// Where the limb's chain starts (the torso side: pelvis for legs, chest otherwise).
    root: FrameId,
    /// The first frame of the limb's own chain (below it, only this limb): its keypoints
    /// lie from here on, while its joints may include torso-chain joints above.
    branch: FrameId,
    /// Limb end (the last frame of its unbranched chain).
    end: FrameId,
}

/// The kinematic tree with the counts the search needs.
struct Tree {
    children: Vec<Vec<usize>>,
    parent: Vec<Option<usize>>,
    /// The frame's parent joint is independent.
    own: Vec<bool>,
    /// The frame's parent joint moves (independent or mimic).
    movable: Vec<bool>,
    /// Independent joints in the subtree below the frame.
    below: Vec<usize>,
    /// Movable joints in the subtree below the frame.
    movable_below: Vec<usize>,
}

impl Tree {
    fn new(model: &RobotModel) -> Self {
        let n = model.frame_count();
        let mut children = vec![Vec::new(); n];
        let mut parent = vec![None; n];
        let mut own = vec![false; n];
        let mut movable = vec![false; n];
        for (i, f) in model.frames().iter().enumerate() {
            if let Some(p) = f.parent {
                if let Some(c) = children.get_mut(p.index()) {
                    c.push(i);
                }
                if let Some(x) = parent.get_mut(i) {
                    *x = Some(p.index());
                }
            }
            let coupling = f
                .parent_joint
                .and_then(|ji| model.joints().get(ji))
                .map(|j| j.coupling);
            if let (Some(o), Some(m)) = (own.get_mut(i), movable.get_mut(i)) {
                *o = matches!(coupling, Some(JointCoupling::Independent { .. }));
                *m = coupling.is_some_and(|c| c.linear_map().is_some());
            }
        }
        let mut below = vec![0usize; n];
        let mut movable_below = vec![0usize; n];
        // Frames are topologically ordered: children after parents.
        for i in (0..n).rev() {
            let add = below.get(i).copied().unwrap_or(0) + usize::from(own.get(i) == Some(&true));
            let add_m = movable_below.get(i).copied().unwrap_or(0)
                + usize::from(movable.get(i) == Some(&true));
            if let Some(p) = parent.get(i).copied().flatten() {
                if let Some(b) = below.get_mut(p) {
                    *b += add;
                }
                if let Some(b) = movable_below.get_mut(p) {
                    *b += add_m;
                }
            }
        }
        Self {
            children,
            parent,
            own,
            movable,
            below,
            movable_below,
        }
    }

    /// Children that carry a moving joint (mimic ones too) or lead to one.
    fn movable_branches(&self, f: usize) -> Vec<usize> {
        self.branches_where(f, |t, c| {
            t.movable.get(c) == Some(&true) || t.movable_below.get(c).is_some_and(|b| *b > 0)
        })
    }

    fn branches_where(&self, f: usize, keep: impl Fn(&Self, usize) -> bool) -> Vec<usize> {
        self.children
            .get(f)
            .map(|c| c.iter().copied().filter(|&c| keep(self, c)).collect())
            .unwrap_or_default()
    }

    /// Follows a limb from `start` while its moving joints do not branch: its end (the
    /// last frame a joint moves, or a palm with fingers).
    fn follow(&self, start: usize) -> usize {
        let mut f = start;
        loop {
            match self.movable_branches(f).as_slice() {
                [only] => f = *only,
                _ => return f,
            }
        }
    }

    /// Ends of the independent-joint chains: frames an independent joint moves with no
    /// independent joint below.
    fn tips(&self) -> Vec<usize> {
        (0..self.children.len())
            .filter(|&f| self.own.get(f) == Some(&true) && self.below.get(f) == Some(&0))
            .collect()
    }

    /// `f` and its ancestors, `f` first.
    fn up(&self, f: usize) -> Vec<usize> {
        let mut out = vec![f];
        let mut x = f;
        while let Some(p) = self.parent.get(x).copied().flatten() {
            out.push(p);
            x = p;
        }
        out
    }

    fn lowest_common_ancestor(&self, a: usize, b: usize) -> usize {
        let up_b = self.up(b);
        self.up(a)
            .into_iter()
            .find(|x| up_b.contains(x))
            .unwrap_or(0)
    }

    /// The child of `ancestor` on the way down to `f` (`f` itself if it is a child).
    fn child_towards(&self, ancestor: usize, f: usize) -> Option<usize> {
        let up = self.up(f);
        let k = up.iter().position(|&x| x == ancestor)?;
        k.checked_sub(1).and_then(|i| up.get(i).copied())
    }

    fn is_under(&self, f: usize, ancestor: usize) -> bool {
        self.up(f).contains(&ancestor)
    }

    /// Independent joints on the way from `ancestor` down to `f`.
    fn joints_between(&self, ancestor: usize, f: usize) -> usize {
        self.up(f)
            .iter()
            .take_while(|&&x| x != ancestor)
            .filter(|&&x| self.own.get(x) == Some(&true))
            .count()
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

/// The humanoid found in a tree.
#[derive(Debug, Clone)]
struct Body {
    /// Where the legs hang.
    pelvis: FrameId,
    /// Where the arms and the head hang (the pelvis when there are no arms).
    chest: FrameId,
    /// Left, right.
    legs: [FoundLimb; 2],
    /// Left, right.
    arms: Option<[FoundLimb; 2]>,
    head: Option<FoundLimb>,
    /// The robot's forward direction in the root's axes (horizontal unit vector).
    forward_in_root: Vec3,
}

/// Frame `f`'s origin from the last forward kinematics (the origin for an unknown frame).
fn frame_position(kin: &KinematicsScratch, f: usize) -> Vec3 {
    kin.placements()
        .get(f)
        .map_or(Vec3::zeros(), |p| p.translation.vector)
}

/// Limbs need at least this many independent joints.
const MIN_LEG_JOINTS: usize = 3;
const MIN_ARM_JOINTS: usize = 2;

/// Finds legs, arms, head and the forward direction (see the module docs).
fn find_body(
    model: &RobotModel,
    tree: &Tree,
    kin: &KinematicsScratch,
) -> Result<Body, AutoMapError> {
    let not_humanoid = |message: String| AutoMapError::NotHumanoid {
        robot: model.name().to_owned(),
        message,
    };
    let name = |f: usize| model.frame_name(FrameId(f)).to_owned();
    let pos = |f: usize| frame_position(kin, f);
    let lowest = |f: usize| -> f64 {
        let mut sub = Vec::new();
        tree.subtree(f, &mut sub);
        sub.iter().map(|&x| pos(x).z).fold(f64::INFINITY, f64::min)
    };

    // Legs: the lowest tip, and the lowest one that forks from it with a leg's joints.
    let mut tips: Vec<(usize, f64)> = tree.tips().into_iter().map(|t| (t, lowest(t))).collect();
    tips.sort_by(|a, b| a.1.total_cmp(&b.1));
    let Some(&(a, _)) = tips.first() else {
        return Err(not_humanoid("it has no joint chains".to_owned()));
    };
    let b = tips.iter().skip(1).map(|t| t.0).find(|&t| {
        let lca = tree.lowest_common_ancestor(a, t);
        tree.joints_between(lca, a) >= MIN_LEG_JOINTS
            && tree.joints_between(lca, t) >= MIN_LEG_JOINTS
    });
    let Some(b) = b else {
        return Err(not_humanoid(format!(
            "no second leg: no chain of {MIN_LEG_JOINTS} or more joints forks from the one to {:?}",
            name(a)
        )));
    };
    let pelvis = tree.lowest_common_ancestor(a, b);
    let leg = |t: usize| -> Option<FoundLimb> {
        let branch = tree.child_towards(pelvis, t)?;
        Some(FoundLimb {
            root: FrameId(pelvis),
            branch: FrameId(branch),
            end: FrameId(tree.follow(branch)),
        })
    };
    let (Some(leg_a), Some(leg_b)) = (leg(a), leg(b)) else {
        return Err(not_humanoid(
            "the legs' chains could not be followed".to_owned(),
        ));
    };
    // Up is +z: the legs hang down from the pelvis.
    for l in [&leg_a, &leg_b] {
        let d = pos(pelvis) - pos(l.end.index());
        if d.z < 0.7 * d.norm() || d.norm() < 1e-6 {
            return Err(not_humanoid(format!(
                "the leg to {:?} does not hang down along -z from {:?} (the URDF's up axis must be +z)",
                name(l.end.index()),
                name(pelvis)
            )));
        }
    }
    let across = pos(leg_a.end.index()) - pos(leg_b.end.index());
    let across = Vec3::new(across.x, across.y, 0.0);
    if across.norm() < 1e-4 {
        return Err(not_humanoid(
            "the two feet are at the same place".to_owned(),
        ));
    }
    let u = across.normalize();
    let g = u.cross(&Vec3::z());
    let s = forward_sign(model, tree, kin, [&leg_a, &leg_b], &g);
    let forward = g * s;
    let left = Vec3::z().cross(&forward);
    let legs = if s > 0.0 {
        [leg_a, leg_b]
    } else {
        [leg_b, leg_a]
    };

    // Arms: the tips farthest to each side that fork from each other with an arm's joints.
    let half_feet = 0.5 * across.norm();
    let in_legs = |t: usize| {
        legs.iter().any(|l| {
            tree.child_towards(pelvis, l.end.index())
                .is_some_and(|branch| tree.is_under(t, branch))
        })
    };
    let others: Vec<usize> = tips.iter().map(|t| t.0).filter(|&t| !in_legs(t)).collect();
    let lateral = |t: usize| (pos(t) - pos(pelvis)).dot(&left);
    let min_lateral_m = 0.5 * half_feet;
    let arms = find_arms(tree, &others, &lateral, min_lateral_m);
    let chest = arms.as_ref().map_or(pelvis, |(_, _, c)| *c);
    // An arm's own chain starts where its tips leave the torso chain: the highest frame
    // below the chest whose tips are all on its side (the arm may hang from a link of the
    // torso chain below the chest, beside the head).
    let all_tips: Vec<usize> = tips.iter().map(|t| t.0).collect();
    let arm_branches: Option<[usize; 2]> = arms.and_then(|(l, r, c)| {
        let side = |t: usize| lateral(t).signum();
        let branch = |t: usize| {
            own_branch(tree, &all_tips, c, t, &|x| {
                side(x) == side(t) && lateral(x).abs() > min_lateral_m
            })
        };
        Some([branch(l)?, branch(r)?])
    });
    let arms = arm_branches.map(|b| {
        b.map(|branch| FoundLimb {
            root: FrameId(chest),
            branch: FrameId(branch),
            end: FrameId(tree.follow(branch)),
        })
    });
    // Head: the highest other tip on the torso, reached through a joint.
    let in_arms = |t: usize| {
        arm_branches
            .iter()
            .flatten()
            .any(|&branch| tree.is_under(t, branch))
    };
    // It may hang from the chest or from a link of the torso chain below it.
    let head_root = |t: usize| tree.lowest_common_ancestor(chest, t);
    let on_torso = |t: usize| tree.is_under(t, pelvis) || tree.is_under(t, chest);
    let head = others
        .iter()
        .copied()
        .filter(|&t| !in_arms(t) && on_torso(t) && tree.joints_between(head_root(t), t) >= 1)
        .max_by(|&x, &y| pos(x).z.total_cmp(&pos(y).z))
        .and_then(|t| {
            let belongs = |x: usize| !in_arms(x) && !in_legs(x);
            let branch = own_branch(tree, &all_tips, head_root(t), t, &belongs)?;
            Some(FoundLimb {
                root: FrameId(chest),
                branch: FrameId(branch),
                end: FrameId(tree.follow(branch)),
            })
        });
    Ok(Body {
        pelvis: FrameId(pelvis),
        chest: FrameId(chest),
        legs,
        arms,
        head,
        forward_in_root: forward,
    })
}

/// The highest frame on the way from `root` (excluded) down to tip `t` under which every
/// tip `belongs` to `t`'s limb; `None` if `t` is not under `root`.
fn own_branch(
    tree: &Tree,
    tips: &[usize],
    root: usize,
    t: usize,
    belongs: &dyn Fn(usize) -> bool,
) -> Option<usize> {
    let up = tree.up(t);
    let k = up.iter().position(|&x| x == root)?;
    let mut branch = *up.get(k.checked_sub(1)?)?;
    // Walking down from the root's child: the first frame whose tips are all the limb's.
    for &f in up.iter().take(k).rev() {
        branch = f;
        let own = tips
            .iter()
            .filter(|&&x| tree.is_under(x, f))
            .all(|&x| belongs(x));
        if own {
            break;
        }
    }
    Some(branch)
}

/// (left tip, right tip, their common ancestor): the tips farthest out on each side
/// (`lateral` beyond `min_lateral_m`) that fork with [`MIN_ARM_JOINTS`] joints each.
fn find_arms(
    tree: &Tree,
    tips: &[usize],
    lateral: &dyn Fn(usize) -> f64,
    min_lateral_m: f64,
) -> Option<(usize, usize, usize)> {
    let mut lefts: Vec<usize> = tips
        .iter()
        .copied()
        .filter(|&t| lateral(t) > min_lateral_m)
        .collect();
    let mut rights: Vec<usize> = tips
        .iter()
        .copied()
        .filter(|&t| lateral(t) < -min_lateral_m)
        .collect();
    lefts.sort_by(|&a, &b| lateral(b).total_cmp(&lateral(a)));
    rights.sort_by(|&a, &b| lateral(a).total_cmp(&lateral(b)));
    for &l in &lefts {
        for &r in &rights {
            let c = tree.lowest_common_ancestor(l, r);
            if tree.joints_between(c, l) >= MIN_ARM_JOINTS
                && tree.joints_between(c, r) >= MIN_ARM_JOINTS
            {
                return Some((l, r, c));
            }
        }
    }
    None
}

/// +1 if `g` is the robot's forward direction, -1 if it points backwards. Cues in order:
/// a knee flexes the ankle backwards (its larger joint limit, by [`KNEE_ASYMMETRY_RAD`],
/// is the flexion); the feet's centre of mass lies ahead of the ankles, then their sole
/// frames do (by more than [`FOOT_COM_CUE_LEGS`] leg lengths: SigmaBan's foot tip frame);
/// else the direction nearer the root's +x (REP-103).
fn forward_sign(
    model: &RobotModel,
    tree: &Tree,
    kin: &KinematicsScratch,
    legs: [&FoundLimb; 2],
    g: &Vec3,
) -> f64 {
    let pos = |f: usize| frame_position(kin, f);
    let knee = knee_cue(model, tree, kin, legs, g);
    if knee.abs() > 1e-6 {
        return knee.signum();
    }
    // The feet's mass centre: the leg end link and what is rigidly attached to it.
    let mut com_cue = 0.0;
    let mut sole_cue = 0.0;
    let mut leg_m = 0.0;
    for l in legs {
        let end = l.end.index();
        let ankle = pos(end);
        leg_m += 0.5 * (pos(l.root.index()) - ankle).norm();
        let mut mass = 0.0;
        let mut moment = Vec3::zeros();
        let mut stack = vec![end];
        while let Some(f) = stack.pop() {
            if let (Some(fr), Some(p)) = (model.frames().get(f), kin.placements().get(f)) {
                let m = fr.inertial.mass_kg;
                if m > 0.0 {
                    mass += m;
                    moment += m * (p * nalgebra::Point3::from(fr.inertial.com_in_link)).coords;
                }
            }
            for &c in tree.children.get(f).into_iter().flatten() {
                if tree.movable.get(c) != Some(&true) {
                    stack.push(c);
                }
            }
        }
        if mass > 0.0 {
            com_cue += 0.5 * (moment / mass - ankle).dot(g);
        }
        if let Ok(sole) = lowest_rigid_frame(model, tree, kin, l.end) {
            sole_cue += 0.5 * (pos(sole.index()) - ankle).dot(g);
        }
    }
    if com_cue.abs() > FOOT_COM_CUE_LEGS * leg_m {
        return com_cue.signum();
    }
    if sole_cue.abs() > FOOT_COM_CUE_LEGS * leg_m {
        return sole_cue.signum();
    }
    if g.x.abs() > 1e-9 {
        g.x.signum()
    } else {
        g.y.signum()
    }
}

/// A knee's limits must differ by this much to tell its flexion, rad.
const KNEE_ASYMMETRY_RAD: f64 = 0.3;
/// The feet's mass centre or sole frame must lie this far ahead of the ankles, in leg
/// lengths, to tell forward.
const FOOT_COM_CUE_LEGS: f64 = 0.02;

/// A leg's knee at the zero configuration: the flexing joint (axis across the body)
/// nearest the middle between the first flexing joint (the hip) and the ankle.
struct Knee<'a> {
    joint: &'a crate::kinematics::Joint,
    point: Vec3,
    axis: Vec3,
    hip: Vec3,
    ankle: Vec3,
}

fn find_knee<'a>(
    model: &'a RobotModel,
    tree: &Tree,
    kin: &KinematicsScratch,
    leg: &FoundLimb,
    g: &Vec3,
) -> Option<Knee<'a>> {
    let end = leg.end.index();
    let frames: Vec<usize> = tree
        .up(end)
        .into_iter()
        .take_while(|&f| f != leg.root.index())
        .filter(|&f| tree.own.get(f) == Some(&true))
        .collect();
    let joint_of = |f: usize| {
        model
            .frames()
            .get(f)
            .and_then(|fr| fr.parent_joint)
            .and_then(|j| model.joints().get(j))
    };
    let axis_of = |f: usize| -> Option<Vec3> {
        Some(kin.placements().get(f)?.rotation * joint_of(f)?.axis.into_inner())
    };
    let point_of = |f: usize| kin.placements().get(f).map(|p| p.translation.vector);
    let across = g.cross(&Vec3::z());
    let flexing: Vec<usize> = frames
        .iter()
        .copied()
        .filter(|&f| axis_of(f).is_some_and(|a| a.dot(&across).abs() > 0.7))
        .collect();
    // The hip is the first flexing joint from the pelvis (the last one walking up).
    let (ankle, hip) = (point_of(end)?, point_of(*flexing.last()?)?);
    let middle = 0.5 * (ankle + hip);
    let knee = flexing.iter().copied().min_by(|&a, &b| {
        let d = |f: usize| point_of(f).map_or(f64::INFINITY, |p| (p - middle).norm());
        d(a).total_cmp(&d(b))
    })?;
    Some(Knee {
        joint: joint_of(knee)?,
        point: point_of(knee)?,
        axis: axis_of(knee)?,
        hip,
        ankle,
    })
}

impl Knee<'_> {
    /// +1 or -1: the sign of the knee's flexion (the side of its larger limit), if its
    /// limits tell (by [`KNEE_ASYMMETRY_RAD`]).
    fn flexion(&self) -> Option<f64> {
        let (lo, hi) = (
            self.joint.limits.position_min,
            self.joint.limits.position_max,
        );
        let tells =
            lo.is_finite() && hi.is_finite() && (hi.abs() - lo.abs()).abs() >= KNEE_ASYMMETRY_RAD;
        tells.then(|| if hi.abs() > lo.abs() { 1.0 } else { -1.0 })
    }

    /// The joint value (from the zero configuration's 0) at which hip, knee and ankle
    /// line up: the leg straight.
    fn straight_rad(&self) -> f64 {
        let a = self.axis.normalize();
        let across = |v: Vec3| v - a * a.dot(&v);
        let up = across(self.hip - self.point);
        let down = across(self.ankle - self.point);
        // Turning `down` about the axis until it points away from the hip.
        let target = -up;
        a.dot(&down.cross(&target)).atan2(down.dot(&target))
    }
}

/// How far along `g` a small flexion of each knee moves its ankle, negated. Zero where
/// the limits do not tell the flexion.
fn knee_cue(
    model: &RobotModel,
    tree: &Tree,
    kin: &KinematicsScratch,
    legs: [&FoundLimb; 2],
    g: &Vec3,
) -> f64 {
    let mut cue = 0.0;
    for leg in legs {
        let Some(knee) = find_knee(model, tree, kin, leg, g) else {
            continue;
        };
        let Some(flexion) = knee.flexion() else {
            continue;
        };
        let moved = flexion * knee.axis.cross(&(knee.ankle - knee.point));
        cue -= moved.dot(g);
    }
    cue
}

/// The range a knee is retargeted in: its URDF limits cut at straight where they let it
/// bend backwards (JVRC-1's zero configuration is 9° past straight, from where the IK
/// settles on a backwards knee). `None` when nothing is cut.
fn knee_range(knee: &Knee<'_>) -> Option<(String, [f64; 2])> {
    let flexion = knee.flexion()?;
    let straight = knee.straight_rad();
    let (lo, hi) = (
        knee.joint.limits.position_min,
        knee.joint.limits.position_max,
    );
    if !(lo..=hi).contains(&straight) {
        return None;
    }
    // The cut is written to a micro-radian; the URDF's own limit is kept exactly.
    let straight = (straight * 1e6).round() / 1e6;
    let range = if flexion > 0.0 && lo < straight - 1e-3 {
        [straight, hi]
    } else if flexion < 0.0 && hi > straight + 1e-3 {
        [lo, straight]
    } else {
        return None;
    };
    Some((knee.joint.name.clone(), range))
}

/// Infers a mapping for `model` (see the module docs for the rules).
pub fn auto_mapping(model: &RobotModel) -> Result<MappingFile, AutoMapError> {
    let tree = Tree::new(model);
    let mut kin = KinematicsScratch::new(model);
    let zero = JointVec::zeros(model);
    model.forward_kinematics(&zero, &Base::fixed_root(), &mut kin)?;
    let body = find_body(model, &tree, &kin)?;
    // Positions from here on are in the body world (x forward).
    let world_from_root = body_world_from_root(round3(body.forward_in_root)).map_err(|e| {
        AutoMapError::NotHumanoid {
            robot: model.name().to_owned(),
            message: e.to_string(),
        }
    })?;
    model.forward_kinematics(&zero, &Base::new(FrameId(0), world_from_root), &mut kin)?;

    let mut locked: Vec<String> = Vec::new();
    let mut limbs = Vec::new();
    let [left_leg, right_leg] = &body.legs;
    let mut found: Vec<(LimbKind, Option<LimbSide>, &FoundLimb)> = vec![
        (LimbKind::Leg, Some(LimbSide::Left), left_leg),
        (LimbKind::Leg, Some(LimbSide::Right), right_leg),
    ];
    if let Some([l, r]) = &body.arms {
        found.push((LimbKind::Arm, Some(LimbSide::Left), l));
        found.push((LimbKind::Arm, Some(LimbSide::Right), r));
    }
    if let Some(h) = &body.head {
        found.push((LimbKind::Head, None, h));
    }
    for (kind, side, limb) in found {
        limbs.push(limb_spec(
            model,
            &tree,
            &kin,
            kind,
            side,
            limb,
            &mut locked,
        )?);
    }
    // Joints the mapping does not drive are held still (fingers, toes, eyes).
    let (_, waist) = chain(model, body.pelvis, body.chest);
    let driven: Vec<&String> = limbs.iter().flat_map(|l| l.joints.iter()).collect();
    for i in 0..model.dof() {
        let n = name_of_joint(model, i);
        if !waist.contains(&i) && !driven.contains(&&n) && !locked.contains(&n) {
            locked.push(n);
        }
    }
    let has_waist = !waist.is_empty();
    let forward = body.forward_in_root;
    let joint_ranges = body
        .legs
        .iter()
        .filter_map(|leg| find_knee(model, &tree, &kin, leg, &(world_from_root * forward)))
        .filter_map(|knee| knee_range(&knee))
        .collect();
    let mut file = MappingFile {
        robot: model.name().to_owned(),
        torso_frame: model.frame_name(body.pelvis).to_owned(),
        human_torso: "Pelvis".to_owned(),
        chest_frame: has_waist.then(|| model.frame_name(body.chest).to_owned()),
        human_chest: has_waist.then(|| DEFAULT_HUMAN_CHEST.to_owned()),
        forward_in_root: round3(body.forward_in_root),
        locked_joints: locked,
        joint_ranges,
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
    let (path_frames, _) = chain(model, limb.root, limb.end);
    let free_end = free_end_of(model, kind, limb, locked);
    // End frame and tracked point.
    let (end_frame, end_point) = match kind {
        LimbKind::Leg => (
            lowest_rigid_frame(model, tree, kin, limb.end)?,
            Vec3::zeros(),
        ),
        LimbKind::Head => (limb.end, Vec3::zeros()),
        LimbKind::Arm => (
            limb.end,
            arm_end_point(model, kin, &path_frames, limb.end, free_end)?,
        ),
    };
    // Joint points along the chain (child frames of movable joints), then the end point.
    let mut points: Vec<(FrameId, Vec3, Vec3)> = Vec::new(); // (frame, point in frame, world)
    let own = |f: FrameId| tree.is_under(f.index(), limb.branch.index());
    for &f in path_frames.iter().filter(|&&f| own(f)) {
        if moved_by_joint(model, f) {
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
    let (_, joints) = chain(model, limb.root, end_frame);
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

/// The tracked hand point in the arm's end frame: its origin, unless the end link reaches
/// well beyond it (the link's mass centre lies farther out than [`FOREARM_REACH`] of the
/// shoulder-to-origin distance, as ROBOTIS OP3's forearm link, whose origin is the elbow
/// axis): then twice its mass centre, the far end of a uniform forearm.
fn arm_end_point(
    model: &RobotModel,
    kin: &KinematicsScratch,
    path_frames: &[FrameId],
    end: FrameId,
    free_end: FrameId,
) -> Result<Vec3, AutoMapError> {
    if free_end != end {
        return Ok(Vec3::zeros());
    }
    let Some(inertial) = model.frames().get(end.index()).map(|f| &f.inertial) else {
        return Ok(Vec3::zeros());
    };
    let shoulder = path_frames
        .iter()
        .copied()
        .find(|&f| moved_by_joint(model, f));
    let Some(shoulder) = shoulder else {
        return Ok(Vec3::zeros());
    };
    let reach = (kin.position_in_world(end)? - kin.position_in_world(shoulder)?).norm();
    let beyond = 2.0 * inertial.com_in_link.norm();
    if inertial.mass_kg > 0.0 && beyond > FOREARM_REACH * reach {
        Ok(2.0 * inertial.com_in_link)
    } else {
        Ok(Vec3::zeros())
    }
}

/// See [`arm_end_point`]. On the shipped URDFs the ratio is at most 0.45 where the end
/// frame is a wrist or a palm (NAO, iCub, JVRC-1, Unitree G1) and at least 1.21 where it
/// is a forearm (OP3, Poppy, SigmaBan).
const FOREARM_REACH: f64 = 0.8;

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
                .is_some()
                && !moved_by_joint(model, FrameId(c));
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
    let world_from_root =
        body_world_from_root(file.forward_in_root).map_err(|e| AutoMapError::NotHumanoid {
            robot: model.name().to_owned(),
            message: e.to_string(),
        })?;
    let base = Base::new(FrameId(0), world_from_root);
    // The soles stand level as they are at the zero configuration.
    model.forward_kinematics(&JointVec::zeros(model), &base, &mut kin)?;
    let mut level = BTreeMap::new();
    for limb in file.limbs.iter().filter(|l| l.kind == LimbKind::Leg) {
        let f = model.frame_id(&limb.end_frame)?;
        level.insert(limb.name.clone(), kin.world_from_frame(f)?.rotation);
    }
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
        // Only the legs and arms move to their poses (the waist and the head stay).
        let posed: Vec<&String> = file
            .limbs
            .iter()
            .filter(|l| l.kind != LimbKind::Head)
            .flat_map(|l| l.joints.iter())
            .collect();
        for (i, name) in model.joint_names().iter().enumerate() {
            if file.locked_joints.contains(name) || !posed.contains(&name) {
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
                let rotation = level
                    .get(&limb.name)
                    .copied()
                    .unwrap_or_else(Quat::identity);
                let pose = Iso3::from_parts(target.into(), rotation);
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

    /// Same joints, end frame and keypoint frames/segments, limb by limb; except that an
    /// auto-mapped hand may end at the palm that `b`'s hand frame (a locked gripper's
    /// link) hangs from.
    fn assert_equivalent(model: &RobotModel, a: &Mapping, b: &Mapping) {
        assert_eq!(a.torso_frame, b.torso_frame);
        assert_eq!(sorted(&a.locked_joints), sorted(&b.locked_joints));
        let la: Vec<&Limb> = a.limbs().collect();
        let lb: Vec<&Limb> = b.limbs().collect();
        assert_eq!(la.len(), lb.len());
        assert_eq!(a.chest, b.chest);
        for (x, y) in la.iter().zip(lb.iter()) {
            assert_eq!(x.kind, y.kind);
            assert_eq!(x.side, y.side);
            assert_eq!(x.human_end, y.human_end);
            let gripper = model.frames()[y.end_frame.index()]
                .parent_joint
                .and_then(|j| model.joints()[j].coupling.linear_map())
                .map(|(i, _, _)| i)
                .filter(|i| b.locked_joints.contains(i));
            let palm = model.frames()[y.end_frame.index()].parent;
            let mut yj = y.joints.clone();
            let mut ky: Vec<_> = y.keypoints.iter().map(|k| (k.human, k.frame)).collect();
            if x.end_frame != y.end_frame && Some(x.end_frame) == palm && gripper.is_some() {
                yj.retain(|j| Some(*j) != gripper);
                if let Some(last) = ky.last_mut() {
                    last.1 = x.end_frame;
                }
            } else {
                assert_eq!(x.end_frame, y.end_frame, "{}", x.name);
            }
            assert_eq!(sorted(&x.joints), sorted(&yj), "{}", x.name);
            let kx: Vec<_> = x.keypoints.iter().map(|k| (k.human, k.frame)).collect();
            assert_eq!(kx, ky, "{}", x.name);
        }
    }

    #[test]
    fn nao_auto_mapping_matches_the_shipped_one() {
        let m = RobotModel::nao_v50().unwrap();
        let auto = auto_mapping(&m).unwrap().resolve(&m).unwrap();
        let shipped = MappingFile::nao().unwrap().resolve(&m).unwrap();
        assert_equivalent(&m, &auto, &shipped);
        // The hands end at the wrist, where the fingers branch.
        let arms = auto.arms.as_ref().unwrap();
        assert_eq!(m.frame_name(arms[0].end_frame), "l_wrist");
        // The inferred N-pose hangs the arms down: hands below the shoulders.
        let mut kin = KinematicsScratch::new(&m);
        m.forward_kinematics(&auto.npose, &Base::fixed_root(), &mut kin)
            .unwrap();
        for arm in arms {
            let sh = kin.position_in_world(arm.keypoints[0].frame).unwrap();
            let hand = kin.position_in_world(arm.end_frame).unwrap();
            // Upper arm and forearm to the wrist: 0.161 m.
            assert!(sh.z - hand.z > 0.15, "{}: {sh} {hand}", arm.name);
        }
        // The T-pose raises them (NAO's shoulder roll stops at 76 degrees).
        m.forward_kinematics(&auto.tpose, &Base::fixed_root(), &mut kin)
            .unwrap();
        let sh = kin.position_in_world(arms[0].keypoints[0].frame).unwrap();
        let hand = kin.position_in_world(arms[0].end_frame).unwrap();
        assert!(hand.y - sh.y > 0.13, "{sh} {hand}");
    }

    #[test]
    fn op3_auto_mapping_matches_the_shipped_one() {
        let m = RobotModel::robotis_op3().unwrap();
        let file = auto_mapping(&m).unwrap();
        let auto = file.resolve(&m).unwrap();
        let shipped = MappingFile::op3().unwrap().resolve(&m).unwrap();
        assert_equivalent(&m, &auto, &shipped);
        // Virtual hand point beyond the elbow axis, about 0.14 m along the forearm.
        let p = auto.arms.as_ref().unwrap()[0].end_point_in_frame;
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
        assert_eq!(a.arms.as_ref().unwrap()[0].joints.len(), 3);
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

    const OP3_LINKS: [&str; 21] = [
        "body_link",
        "l_hip_yaw_link",
        "l_hip_roll_link",
        "l_hip_pitch_link",
        "l_knee_link",
        "l_ank_pitch_link",
        "l_ank_roll_link",
        "r_hip_yaw_link",
        "r_hip_roll_link",
        "r_hip_pitch_link",
        "r_knee_link",
        "r_ank_pitch_link",
        "r_ank_roll_link",
        "l_sho_pitch_link",
        "l_sho_roll_link",
        "l_el_link",
        "r_sho_pitch_link",
        "r_sho_roll_link",
        "r_el_link",
        "head_pan_link",
        "head_tilt_link",
    ];

    /// OP3 with extra massless fixed frames (sensor frames) hung from the given links.
    fn op3_with_frames(extra: &[(usize, [f64; 3])]) -> String {
        let mut add = String::new();
        for (k, (link, xyz)) in extra.iter().enumerate() {
            let parent = OP3_LINKS[link % OP3_LINKS.len()];
            add += &format!(
                "<link name=\"extra_{k}\"/><joint name=\"extra_joint_{k}\" type=\"fixed\">\
                 <parent link=\"{parent}\"/><child link=\"extra_{k}\"/>\
                 <origin xyz=\"{} {} {}\"/></joint>",
                xyz[0], xyz[1], xyz[2]
            );
        }
        OP3_URDF.replace("</robot>", &format!("{add}</robot>"))
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]

        /// Sensor frames anywhere (above the soles) change nothing of the mapping.
        #[test]
        fn extra_fixed_frames_map_the_same(
            extra in proptest::collection::vec(
                (0usize..21, [-0.02f64..0.02, -0.02f64..0.02, 0.0f64..0.03]), 0..6),
        ) {
            let reference = RobotModel::robotis_op3().unwrap();
            let expected = auto_mapping(&reference).unwrap().resolve(&reference).unwrap();
            let m = RobotModel::from_urdf_str(&op3_with_frames(&extra)).unwrap();
            let got = auto_mapping(&m).unwrap().resolve(&m).unwrap();
            let names = |map: &Mapping, model: &RobotModel| -> Vec<(String, Vec<String>)> {
                map.limbs()
                    .map(|l| {
                        let mut j: Vec<String> =
                            l.joints.iter().map(|&i| model.joint_names()[i].clone()).collect();
                        j.sort();
                        (model.frame_name(l.end_frame).to_owned(), j)
                    })
                    .collect()
            };
            proptest::prop_assert_eq!(names(&got, &m), names(&expected, &reference));
        }

        /// A joint axis flipped or a limb joint made fixed: a mapping that resolves, or a
        /// typed error, never a panic.
        #[test]
        fn mutated_joints_map_or_fail_with_a_typed_error(link in 1usize..21, fix in proptest::bool::ANY) {
            let joint = OP3_LINKS[link].trim_end_matches("_link");
            let tag = format!("<joint name=\"{joint}\" type=\"revolute\">");
            let text = if fix {
                OP3_URDF.replace(&tag, &format!("<joint name=\"{joint}\" type=\"fixed\">"))
            } else {
                let start = OP3_URDF.find(&tag).unwrap();
                let axis = start + OP3_URDF[start..].find("<axis xyz=\"").unwrap();
                let at = axis + "<axis xyz=\"".len();
                let mut t = OP3_URDF.to_owned();
                if t[at..].starts_with('-') {
                    t.remove(at);
                } else {
                    t.insert(at, '-');
                }
                t
            };
            let m = RobotModel::from_urdf_str(&text).unwrap();
            match auto_mapping(&m) {
                Ok(file) => {
                    let mapped = file.resolve(&m).unwrap();
                    proptest::prop_assert_eq!(mapped.legs.len(), 2);
                }
                Err(e) => proptest::prop_assert!(matches!(e, AutoMapError::NotHumanoid { .. }), "{e}"),
            }
        }
    }

    #[test]
    fn legs_only_and_headless_robots_map_what_they_have() {
        // OP3 without its head joints: the head is dropped.
        let headless = OP3_URDF
            .replace(
                "<joint name=\"head_pan\" type=\"revolute\">",
                "<joint name=\"head_pan\" type=\"fixed\">",
            )
            .replace(
                "<joint name=\"head_tilt\" type=\"revolute\">",
                "<joint name=\"head_tilt\" type=\"fixed\">",
            );
        let m = RobotModel::from_urdf_str(&headless).unwrap();
        let a = auto_mapping(&m).unwrap().resolve(&m).unwrap();
        assert!(a.head.is_none());
        assert!(a.arms.is_some());
        // Without arm joints: legs only (and the head).
        let mut armless = OP3_URDF.to_owned();
        for j in [
            "l_sho_pitch",
            "l_sho_roll",
            "l_el",
            "r_sho_pitch",
            "r_sho_roll",
            "r_el",
        ] {
            armless = armless.replace(
                &format!("<joint name=\"{j}\" type=\"revolute\">"),
                &format!("<joint name=\"{j}\" type=\"fixed\">"),
            );
        }
        let m = RobotModel::from_urdf_str(&armless).unwrap();
        let a = auto_mapping(&m).unwrap().resolve(&m).unwrap();
        assert!(a.arms.is_none());
        assert_eq!(a.legs[0].joints.len(), 6);
    }

    #[test]
    fn a_robot_lying_down_is_refused_with_a_reason() {
        // Hung from a new root turned a quarter turn about x: the legs point along y.
        let tilted = OP3_URDF.replace(
            "</robot>",
            "<link name=\"ground\"/><joint name=\"lay\" type=\"fixed\"><parent link=\"ground\"/>\
             <child link=\"body_link\"/><origin rpy=\"1.5708 0 0\" xyz=\"0 0 0\"/></joint></robot>",
        );
        let m = RobotModel::from_urdf_str(&tilted).unwrap();
        match auto_mapping(&m) {
            Err(AutoMapError::NotHumanoid { message, .. }) => {
                assert!(message.contains("up axis"), "{message}")
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn knees_that_bend_backwards_are_retargeted_from_straight() {
        // JVRC-1's zero configuration is 9 degrees past straight; its URDF allows it.
        let m =
            RobotModel::from_urdf_str(include_str!("../../../assets/robots/jvrc1.urdf")).unwrap();
        let file = auto_mapping(&m).unwrap();
        for knee in ["L_KNEE", "R_KNEE"] {
            let [lo, hi] = file.joint_ranges[knee];
            assert!((lo - 0.163).abs() < 0.002, "{knee}: {lo}");
            assert_eq!(
                hi,
                m.limits(m.joint_index(knee).unwrap()).unwrap().position_max
            );
        }
        let mapped = file.resolve(&m).unwrap();
        assert_eq!(mapped.joint_ranges.len(), 2);
        // The retargeter keeps to the range.
        let rt_model = {
            let mut mm = m.clone();
            for &(i, lo, hi) in &mapped.joint_ranges {
                let mut l = mm.limits(i).unwrap();
                l.position_min = lo;
                l.position_max = hi;
                mm.set_joint_limits(&m.joint_names()[i].clone(), l).unwrap();
            }
            mm
        };
        assert!(
            rt_model
                .neutral()
                .get(m.joint_index("L_KNEE").unwrap())
                .unwrap()
                > 0.16
        );
        // A range outside the joint's limits is refused.
        let mut bad = file.clone();
        bad.joint_ranges.insert("L_KNEE".into(), [-1.0, 1.0]);
        assert!(matches!(
            bad.resolve(&m),
            Err(crate::retarget::mapping::MappingError::BadRange { .. })
        ));
        // NAO's knee allows 5 degrees past straight: cut at straight (0) too.
        let nao = RobotModel::nao_v50().unwrap();
        let ranges = auto_mapping(&nao).unwrap().joint_ranges;
        assert!(ranges["LKneePitch"][0].abs() < 1e-6, "{ranges:?}");
    }
}
