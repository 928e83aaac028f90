//! The robot as the workbench draws it: every link's `world_from_link` pose (from the
//! core's forward kinematics) plus the tree, and generated geometry per link. The
//! official NAO meshes are not redistributable and the URDF's collision elements
//! reference them, so link shapes are generated: a box along each parent→child offset
//! (limbs), and named boxes for the torso, head and feet sized from NAO's published
//! dimensions. Units: metres, world Z up.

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
    kin: nao_fk::Kinematics,
}

/// Links that only carry sensors or fingers: not drawn.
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
            .links
            .iter()
            .filter(|l| l.name.ends_with("sole"))
            .map(|l| l.world_from_link.translation.vector.z)
            .fold(f64::INFINITY, f64::min);
        let torso = self
            .links
            .iter()
            .find(|l| l.name == "torso")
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
                .filter(|l| !is_decorative(&l.name))
                .map(|l| l.world_from_link.translation.vector.z)
                .fold(0.0, f64::max)
        });
    }

    /// Ground point under the torso.
    pub fn centre_in_world(&self) -> [f32; 2] {
        self.links
            .iter()
            .find(|l| l.name == "torso")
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
        nao_fk::nao_neutral()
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
                let Some(fk_torso) = self
                    .links
                    .iter()
                    .find(|l| l.name == "torso")
                    .map(|l| l.world_from_link)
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

mod nao_fk {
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

    pub(super) fn nao_neutral() -> Option<RobotView> {
        let model = RobotModel::nao_v50().ok()?;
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
            links.push(RobotLinkPose {
                name: f.name.clone(),
                parent: f.parent.map(|p| p.index()),
                world_from_link,
                movable,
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
    /// Box centred at `centre_in_link` with half extents along the link axes.
    Box {
        centre_in_link: Vec3,
        half_extents_m: Vec3,
    },
    /// Box from the link origin to `end_in_link` with the given half width.
    Limb {
        end_in_link: Vec3,
        half_width_m: f64,
    },
}

/// Named shapes from NAO's published dimensions (H25 V5 datasheet: torso 0.1 m deep,
/// shoulders 0.098 m off the centre line, hips 0.085 m below the torso origin, foot
/// about 0.16 × 0.09 m).
pub fn named_shape(name: &str) -> Option<LinkShape> {
    let b = |c: [f64; 3], h: [f64; 3]| LinkShape::Box {
        centre_in_link: Vec3::new(c[0], c[1], c[2]),
        half_extents_m: Vec3::new(h[0], h[1], h[2]),
    };
    match name {
        "torso" => Some(b([-0.005, 0.0, 0.02], [0.048, 0.072, 0.1])),
        "Head" => Some(b([0.0, 0.0, 0.06], [0.058, 0.064, 0.058])),
        "l_sole" | "r_sole" => Some(b([0.025, 0.0, 0.012], [0.08, 0.045, 0.012])),
        "l_wrist" | "r_wrist" => Some(b([0.035, 0.0, 0.0], [0.035, 0.018, 0.022])),
        _ => None,
    }
}

/// The shapes drawn for every link: named ones plus limbs to each drawn child.
pub fn link_shapes(links: &[RobotLinkPose], out: &mut Vec<(usize, LinkShape)>) {
    out.clear();
    for (i, l) in links.iter().enumerate() {
        if is_decorative(&l.name) {
            continue;
        }
        if let Some(s) = named_shape(&l.name) {
            out.push((i, s));
        }
        let Some(p) = l.parent else { continue };
        let Some(parent) = links.get(p) else { continue };
        if parent.name == "torso" || parent.name.ends_with("sole") {
            continue;
        }
        let end_in_parent =
            parent
                .world_from_link
                .inverse_transform_point(&nalgebra::Point3::from(
                    l.world_from_link.translation.vector,
                ));
        if end_in_parent.coords.norm() < 0.012 {
            continue;
        }
        let leg = parent.name.contains("Thigh")
            || parent.name.contains("Tibia")
            || parent.name.contains("Hip")
            || parent.name.contains("Pelvis");
        out.push((
            p,
            LinkShape::Limb {
                end_in_link: end_in_parent.coords,
                half_width_m: if leg { 0.032 } else { 0.024 },
            },
        ));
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
        let limbs = shapes
            .iter()
            .filter(|(_, s)| matches!(s, LinkShape::Limb { .. }))
            .count();
        assert!(limbs >= 8, "thighs, tibias, arms: {limbs}");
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
