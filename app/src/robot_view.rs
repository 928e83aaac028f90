//! The robot as the workbench draws it: every link's `world_from_link` pose (from the
//! core's forward kinematics) plus the tree, and generated geometry per link. The
//! official NAO meshes are not redistributable (and the URDF's visual elements reference
//! them), so the body is generated from the URDF alone ([`link_shapes`]): one rounded shape
//! per link from its frames, its link lengths and its mass — capsules along the limbs
//! (radius from the link's mass over its length, at the density of water), a sphere for a
//! head (a leaf of the torso's upward chain, at its centre of mass), a shell around the
//! torso's joints, plates under the soles — the same for any humanoid URDF. Units: metres,
//! world Z up.

use mimic_core::robot::JointArray;
use mimic_core::spatial::{Iso3, Vec3};

/// One link's pose.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotLinkPose {
    pub name: String,
    /// Index of the parent link in the same list.
    pub parent: Option<usize>,
    pub world_from_link: Iso3,
    /// Whether the joint above this link moves (drawn as a joint sphere).
    pub movable: bool,
    /// The link's own mass (URDF inertial), kg.
    pub mass_kg: f64,
    /// Its centre of mass in the link frame, m.
    pub com_in_link: Vec3,
    /// Not drawn: a sensor or camera frame (fixed, with no mass below it), or a finger.
    pub decorative: bool,
}

/// Where the drawn joint positions come from (shown in the robot panel).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum PoseSource {
    /// The model's neutral configuration.
    Neutral,
    /// The retargeter's output for the playhead frame (offline run over the clip).
    Retargeted,
    /// The command the running control loop sent last.
    LoopCommand,
}

impl PoseSource {
    /// Text for the robot panel.
    pub fn label(self) -> &'static str {
        match self {
            PoseSource::Neutral => "neutral (no retargeting yet)",
            PoseSource::Retargeted => "retargeted at the playhead",
            PoseSource::LoopCommand => "control loop command",
        }
    }
}

/// Robot facts, joint positions and link poses, as drawn and listed. Link poses are
/// updated in place by [`RobotView::set_model_joints`] / [`RobotView::set_lola_joints`]
/// (forward kinematics of the core model; no allocation after construction).
#[derive(Clone, Debug)]
pub struct RobotView {
    pub model_name: String,
    pub mass_kg: f64,
    /// Independent joints in the model's actuator order.
    pub joint_names: Vec<String>,
    /// Joint positions, radians, in `joint_names` order.
    pub q: Vec<f64>,
    pub links: Vec<RobotLinkPose>,
    /// Standing height at the neutral pose, metres.
    pub height_m: f64,
    /// What the joint positions come from, shown in the robot panel.
    pub pose_source: PoseSource,
    /// Where the robot stands: `None` puts the lowest sole on the ground under the torso at
    /// the origin; `Some` places the torso there (the simulated robot's true torso pose).
    pub world_from_torso: Option<Iso3>,
    /// Index in `links` of the torso (the mapping's torso frame).
    pub torso_link: usize,
    /// Indices in `links` of the soles (the mapping's foot frames), left first.
    pub sole_links: [usize; 2],
    kin: view_fk::Kinematics,
}

/// NAO's links that only carry sensors or fingers: not drawn (other robots' sensor frames
/// are found by their lack of mass, see [`RobotLinkPose::decorative`]).
fn is_decorative(name: &str) -> bool {
    name.ends_with("_frame")
        || name.contains("Finger")
        || name.contains("Thumb")
        || name == "gaze"
        || name.contains("gripper")
        || name == "base_link"
}

impl RobotView {
    /// Puts the lowest sole on the ground with the torso above the origin.
    pub fn stand_on_ground(&mut self) {
        let lowest = self
            .sole_links
            .iter()
            .filter_map(|&i| self.links.get(i))
            .map(|l| l.world_from_link.translation.vector.z)
            .fold(f64::INFINITY, f64::min);
        let torso = self
            .links
            .get(self.torso_link)
            .map(|l| l.world_from_link.translation.vector)
            .unwrap_or_else(Vec3::zeros);
        if lowest.is_finite() {
            let d = Vec3::new(-torso.x, -torso.y, -lowest);
            for l in &mut self.links {
                l.world_from_link.translation.vector += d;
            }
        }
    }

    fn measure_height(&mut self) {
        // Top of the head box (see `named_shape`), else the highest drawn link.
        let head_top = self
            .links
            .iter()
            .find(|l| l.name == "Head")
            .map(|l| l.world_from_link.translation.vector.z + 0.118);
        self.height_m = head_top.unwrap_or_else(|| {
            self.links
                .iter()
                .filter(|l| !l.decorative)
                .map(|l| l.world_from_link.translation.vector.z)
                .fold(0.0, f64::max)
        });
    }

    /// Ground point under the torso.
    pub fn centre_in_world(&self) -> [f32; 2] {
        self.links
            .get(self.torso_link)
            .map(|l| {
                let p = l.world_from_link.translation.vector;
                [p.x as f32, p.y as f32]
            })
            .unwrap_or([0.0, 0.0])
    }

    /// NAO V5 at its neutral pose, soles on the ground at the origin,
    /// from the core's URDF model and forward kinematics. `None` when the model is not
    /// available (the robot panel says so).
    pub fn nao() -> Option<RobotView> {
        let robot = crate::analysis::ViewedRobot::nao().ok()?;
        Self::of_robot(&robot)
    }

    /// Any humanoid at its neutral pose, soles on the ground at the origin: the mapping
    /// names its torso and soles.
    pub fn of_robot(robot: &crate::analysis::ViewedRobot) -> Option<RobotView> {
        let m = &robot.mapping;
        view_fk::neutral(
            robot.model.clone(),
            m.torso_frame.index(),
            [m.legs[0].end_frame.index(), m.legs[1].end_frame.index()],
        )
    }

    /// Sets the joints (model order; a shorter slice leaves the rest) and recomputes the
    /// link poses. Returns whether anything changed.
    pub fn set_model_joints(&mut self, q: &[f64], source: PoseSource) -> bool {
        let same = self.pose_source == source
            && self.q.iter().zip(q).all(|(a, b)| a == b)
            && !self.kin.placement_changed(self.world_from_torso);
        if same {
            return false;
        }
        for (d, s) in self.q.iter_mut().zip(q) {
            *d = *s;
        }
        self.pose_source = source;
        self.update_links();
        true
    }

    /// Sets the joints from a LoLA-order array (joints the model lacks are ignored,
    /// model joints LoLA lacks keep their value) and recomputes the link poses.
    pub fn set_lola_joints(&mut self, lola_rad: &JointArray, source: PoseSource) -> bool {
        let mut changed =
            self.pose_source != source || self.kin.placement_changed(self.world_from_torso);
        for (i, slot) in self.kin.lola_of_model.iter().enumerate() {
            let (Some(j), Some(q)) = (slot, self.q.get_mut(i)) else {
                continue;
            };
            if let Some(v) = lola_rad.get(*j) {
                if *q != *v {
                    *q = *v;
                    changed = true;
                }
            }
        }
        if !changed {
            return false;
        }
        self.pose_source = source;
        self.update_links();
        true
    }

    /// Back to the neutral pose.
    pub fn set_neutral(&mut self) -> bool {
        if self.pose_source == PoseSource::Neutral
            && !self.kin.placement_changed(self.world_from_torso)
        {
            return false;
        }
        for (q, n) in self.q.iter_mut().zip(&self.kin.neutral) {
            *q = *n;
        }
        self.pose_source = PoseSource::Neutral;
        self.update_links();
        true
    }

    fn update_links(&mut self) {
        if self.kin.fk(&self.q, &mut self.links).is_err() {
            return;
        }
        self.kin.last_placement = self.world_from_torso;
        match self.world_from_torso {
            Some(w) => {
                let Some(fk_torso) = self.links.get(self.torso_link).map(|l| l.world_from_link)
                else {
                    return self.stand_on_ground();
                };
                let correction = w * fk_torso.inverse();
                for l in &mut self.links {
                    l.world_from_link = correction * l.world_from_link;
                }
            }
            None => self.stand_on_ground(),
        }
    }
}

mod view_fk {
    use super::{RobotLinkPose, RobotView};
    use mimic_core::kinematics::{JointVec, KinematicsScratch, RobotModel};
    use mimic_core::robot::{joint_index, JOINT_COUNT};
    use mimic_core::spatial::Iso3;

    /// The model, FK buffers and the LoLA index of each model joint.
    #[derive(Clone, Debug)]
    pub(super) struct Kinematics {
        model: RobotModel,
        scratch: KinematicsScratch,
        q: JointVec,
        pub(super) lola_of_model: Vec<Option<usize>>,
        pub(super) last_placement: Option<Iso3>,
        pub(super) neutral: Vec<f64>,
    }

    impl Kinematics {
        pub(super) fn placement_changed(&self, placement: Option<Iso3>) -> bool {
            self.last_placement != placement
        }

        /// Link poses for `q` (model order) into `links` (same frames, same order).
        pub(super) fn fk(
            &mut self,
            q: &[f64],
            links: &mut [RobotLinkPose],
        ) -> Result<(), mimic_core::kinematics::KinematicsError> {
            for (d, s) in self.q.as_mut_slice().iter_mut().zip(q) {
                *d = *s;
            }
            self.model
                .forward_kinematics_fixed(&self.q, &mut self.scratch)?;
            for (l, placement) in links.iter_mut().zip(self.scratch.placements()) {
                l.world_from_link = Iso3::from_parts(
                    placement.translation,
                    nalgebra::UnitQuaternion::from_rotation_matrix(&placement.rotation),
                );
            }
            Ok(())
        }
    }

    /// `model` at its neutral pose; `torso` and `soles` are frame indices.
    pub(super) fn neutral(model: RobotModel, torso: usize, soles: [usize; 2]) -> Option<RobotView> {
        let q = model.neutral();
        let mut scratch = KinematicsScratch::new(&model);
        model.forward_kinematics_fixed(&q, &mut scratch).ok()?;
        let mut links = Vec::with_capacity(model.frame_count());
        for (f, placement) in model.frames().iter().zip(scratch.placements()) {
            let world_from_link = Iso3::from_parts(
                placement.translation,
                nalgebra::UnitQuaternion::from_rotation_matrix(&placement.rotation),
            );
            let movable = f
                .parent_joint
                .and_then(|j| model.joints().get(j))
                .is_some_and(|j| j.kind.is_movable());
            // A fixed frame with no mass below it is a sensor or camera frame (iCub's skin
            // patches), unless it is a sole.
            let sole = soles.contains(&links.len());
            let sensor = !movable && f.subtree_mass_kg < 1e-3 && !sole;
            links.push(RobotLinkPose {
                name: f.name.clone(),
                parent: f.parent.map(|p| p.index()),
                world_from_link,
                movable,
                mass_kg: f.inertial.mass_kg,
                com_in_link: f.inertial.com_in_link,
                decorative: sensor || super::is_decorative(&f.name),
            });
        }
        let lola_of_model = model
            .joint_names()
            .iter()
            .map(|n| joint_index(n).filter(|j| *j < JOINT_COUNT))
            .collect();
        let mut view = RobotView {
            model_name: model.name().to_owned(),
            mass_kg: model.total_mass_kg(),
            joint_names: model.joint_names().to_vec(),
            q: q.as_slice().to_vec(),
            links,
            height_m: 0.0,
            pose_source: super::PoseSource::Neutral,
            world_from_torso: None,
            torso_link: torso,
            sole_links: soles,
            kin: Kinematics {
                neutral: q.as_slice().to_vec(),
                q: q.clone(),
                model,
                scratch,
                lola_of_model,
                last_placement: None,
            },
        };
        view.stand_on_ground();
        view.measure_height();
        Some(view)
    }
}

/// Shape of one drawn piece, in the frame of a link.
#[derive(Copy, Clone, Debug, PartialEq)]
pub enum LinkShape {
    /// A rounded box (the torso shell, a sole plate) centred at `centre_in_link` with half
    /// extents along the link axes; `round_m` of its edges are rounded off.
    Shell {
        centre_in_link: Vec3,
        half_extents_m: Vec3,
        round_m: f64,
    },
    /// A capsule from the link origin to `end_in_link` (a limb to its child joint).
    Capsule { end_in_link: Vec3, radius_m: f64 },
    /// A sphere (a head) at `centre_in_link`.
    Sphere { centre_in_link: Vec3, radius_m: f64 },
}

/// Density the limb and head sizes are computed at (kg/m³): water, about a robot's mean.
const BODY_DENSITY_KG_M3: f64 = 1000.0;
/// Limb capsule radius range (m).
const LIMB_RADIUS_M: (f64, f64) = (0.012, 0.045);

/// Radius of a cylinder of the link's mass over `length_m`.
fn limb_radius_m(mass_kg: f64, length_m: f64) -> f64 {
    let r = (mass_kg.max(0.0) / (BODY_DENSITY_KG_M3 * std::f64::consts::PI * length_m.max(0.02)))
        .sqrt();
    r.clamp(LIMB_RADIUS_M.0, LIMB_RADIUS_M.1)
}

/// The point `p` (world) in the frame of `link`.
fn in_link(link: &RobotLinkPose, p: &Vec3) -> Vec3 {
    link.world_from_link
        .inverse_transform_point(&nalgebra::Point3::from(*p))
        .coords
}

/// The drawn links below `i` (through decorative and massless fixed frames) with their
/// origin: `(child index, origin in the world)`.
fn drawn_children(links: &[RobotLinkPose], i: usize, out: &mut Vec<usize>) {
    out.clear();
    for (k, l) in links.iter().enumerate() {
        if l.parent == Some(i) && !l.decorative {
            out.push(k);
        }
    }
}

/// The shapes drawn for every link (see the module docs): the torso (the link with the
/// most drawn children) as a shell around its child joints, a head sphere on a leaf link
/// above the torso, a sole plate on each lowest leaf, a capsule from every other link to
/// each drawn child.
pub fn link_shapes(links: &[RobotLinkPose], out: &mut Vec<(usize, LinkShape)>) {
    out.clear();
    let mut children = Vec::with_capacity(8);
    let torso = (0..links.len())
        .filter(|&i| links.get(i).is_some_and(|l| !l.decorative))
        .max_by_key(|&i| {
            drawn_children(links, i, &mut children);
            children.len()
        });
    let lowest = links
        .iter()
        .map(|l| l.world_from_link.translation.vector.z)
        .fold(f64::INFINITY, f64::min);
    let torso_z = torso
        .and_then(|t| links.get(t))
        .map_or(0.0, |l| l.world_from_link.translation.vector.z);
    for (i, l) in links.iter().enumerate() {
        if l.decorative {
            continue;
        }
        drawn_children(links, i, &mut children);
        let z = l.world_from_link.translation.vector.z;
        if Some(i) == torso {
            // A shell around the joints the torso carries (shoulders, hips, neck).
            let mut lo = Vec3::repeat(f64::INFINITY);
            let mut hi = Vec3::repeat(f64::NEG_INFINITY);
            for &c in &children {
                if let Some(child) = links.get(c) {
                    let p = in_link(l, &child.world_from_link.translation.vector);
                    lo = lo.inf(&p);
                    hi = hi.sup(&p);
                }
            }
            if lo.x.is_finite() {
                let depth = 0.5 * (hi.y - lo.y).max(0.05);
                let centre = Vec3::new(0.5 * (lo.x + hi.x) - 0.005, 0.0, 0.5 * (lo.z + hi.z));
                let half = Vec3::new(
                    (0.5 * (hi.x - lo.x)).max(0.45 * depth),
                    0.5 * (hi.y - lo.y) * 0.78,
                    0.5 * (hi.z - lo.z) * 0.92,
                );
                out.push((
                    i,
                    LinkShape::Shell {
                        centre_in_link: centre,
                        half_extents_m: half,
                        round_m: 0.35 * half.x.min(half.y),
                    },
                ));
            }
            continue;
        }
        if children.is_empty() {
            if z > torso_z && l.mass_kg > 0.0 {
                // A head: a ball of its mass, at its centre of mass, a little larger.
                let r =
                    (3.0 * l.mass_kg / (4.0 * std::f64::consts::PI * BODY_DENSITY_KG_M3)).cbrt();
                out.push((
                    i,
                    LinkShape::Sphere {
                        centre_in_link: l.com_in_link,
                        radius_m: 1.15 * r.clamp(0.03, 0.12),
                    },
                ));
            } else if (z - lowest).abs() < 0.01 {
                // A sole: a plate forward of the ankle's vertical.
                out.push((
                    i,
                    LinkShape::Shell {
                        centre_in_link: Vec3::new(0.02, 0.0, 0.01),
                        half_extents_m: Vec3::new(0.08, 0.045, 0.01),
                        round_m: 0.01,
                    },
                ));
            } else if l.mass_kg > 0.0 {
                // A hand (or any other end link): a ball of its mass.
                let r =
                    (3.0 * l.mass_kg / (4.0 * std::f64::consts::PI * BODY_DENSITY_KG_M3)).cbrt();
                out.push((
                    i,
                    LinkShape::Sphere {
                        centre_in_link: l.com_in_link,
                        radius_m: r.clamp(LIMB_RADIUS_M.0, LIMB_RADIUS_M.1),
                    },
                ));
            }
            continue;
        }
        for &c in &children {
            let Some(child) = links.get(c) else { continue };
            let end = in_link(l, &child.world_from_link.translation.vector);
            let len = end.norm();
            if len < 0.012 {
                continue;
            }
            // The heaviest of the link and its (short-offset) child carries the segment.
            let mass = l.mass_kg.max(child.mass_kg);
            out.push((
                i,
                LinkShape::Capsule {
                    end_in_link: end,
                    radius_m: limb_radius_m(mass, len),
                },
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nao_stands_on_the_ground_and_has_limbs() {
        let r = RobotView::nao().unwrap();
        let sole_z: Vec<f64> = r
            .links
            .iter()
            .filter(|l| l.name.ends_with("sole"))
            .map(|l| l.world_from_link.translation.vector.z)
            .collect();
        assert_eq!(sole_z.len(), 2);
        assert!(sole_z.iter().all(|z| z.abs() < 1e-9), "{sole_z:?}");
        // NAO H25 is 0.574 m tall.
        assert!((r.height_m - 0.574).abs() < 0.03, "{}", r.height_m);
        let mut shapes = Vec::new();
        link_shapes(&r.links, &mut shapes);
        let count = |f: fn(&LinkShape) -> bool| shapes.iter().filter(|(_, s)| f(s)).count();
        let capsules = count(|s| matches!(s, LinkShape::Capsule { .. }));
        assert!(capsules >= 8, "thighs, tibias, arms: {capsules}");
        // A head and two hands, one torso shell and two sole plates, from the URDF alone.
        assert_eq!(
            count(|s| matches!(s, LinkShape::Sphere { .. })),
            3,
            "{shapes:?}"
        );
        assert_eq!(
            count(|s| matches!(s, LinkShape::Shell { .. })),
            3,
            "{shapes:?}"
        );
        let mut balls: Vec<&str> = shapes
            .iter()
            .filter(|(_, s)| matches!(s, LinkShape::Sphere { .. }))
            .map(|(i, _)| r.links[*i].name.as_str())
            .collect();
        balls.sort_unstable();
        assert_eq!(balls, ["Head", "l_wrist", "r_wrist"]);
        // A thigh (0.39 kg over 0.1 m) is thicker than an upper arm (0.16 kg over 0.1 m).
        let radius_of = |name: &str| {
            shapes.iter().find_map(|(i, s)| match s {
                LinkShape::Capsule { radius_m, .. } if r.links[*i].name == name => Some(*radius_m),
                _ => None,
            })
        };
        let (thigh, arm) = (radius_of("LThigh").unwrap(), radius_of("LBicep").unwrap());
        assert!(thigh > arm + 0.005, "thigh {thigh} arm {arm}");
    }

    #[test]
    fn joints_move_the_links_and_keep_the_soles_down() {
        let mut r = RobotView::nao().unwrap();
        let wrist = |r: &RobotView| {
            r.links
                .iter()
                .find(|l| l.name == "l_wrist")
                .map(|l| l.world_from_link.translation.vector)
                .unwrap()
        };
        let before = wrist(&r);
        let mut lola = [0.0; mimic_core::robot::JOINT_COUNT];
        let i = mimic_core::robot::joint_index("LShoulderPitch").unwrap();
        lola[i] = -1.2; // arm forward and up
        assert!(r.set_lola_joints(&lola, PoseSource::LoopCommand));
        assert!(
            !r.set_lola_joints(&lola, PoseSource::LoopCommand),
            "no change, no FK"
        );
        let after = wrist(&r);
        assert!(after.z > before.z + 0.1, "{before} -> {after}");
        assert_eq!(r.pose_source, PoseSource::LoopCommand);
        let lowest = r
            .links
            .iter()
            .filter(|l| l.name.ends_with("sole"))
            .map(|l| l.world_from_link.translation.vector.z)
            .fold(f64::INFINITY, f64::min);
        assert!(lowest.abs() < 1e-9);
        assert!(r.set_neutral());
        assert!((wrist(&r) - before).norm() < 1e-9);
    }
}
