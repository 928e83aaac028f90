//! Building the rapier3d world of a robot from its [`RobotModel`]: rigid bodies with the URDF
//! inertials, a reduced-coordinate multibody with revolute joints and implicit PD motors,
//! generated collision shapes, a flat ground.
//!
//! Conventions:
//! * a *sim body* is one rigid body; URDF links joined by fixed joints (or by light mimic joints,
//!   the NAO fingers) are merged into the body of their parent, at a fixed `body_from_frame`
//!   (mimic joints frozen at the value they take when their master is 0); their inertials are
//!   summed (parallel-axis theorem) into one mass, centre of mass and inertia;
//! * a body's origin is the URDF frame of the link that starts it (`world_from_body` =
//!   `world_from_frame` of that link), so the simulated poses compare directly with
//!   [`RobotModel::forward_kinematics`];
//! * each independent revolute joint becomes a rapier revolute joint whose local
//!   frames carry the URDF origin and a rotation taking rapier's joint X axis onto the URDF
//!   axis, so the rapier joint coordinate equals the URDF angle; a heavy mimic joint (NAO
//!   `RHipYawPitch`) is a second revolute joint tied to its master by a rapier DoF coupling
//!   and has no motor of its own (one motor drives both, as on the robot);
//! * motors are rapier `ForceBased` implicit spring-dampers: `tau = kp (q_d - q) + kd (v_d - v)`
//!   clamped to the effort limit times the stiffness fraction (N m, rad, rad/s);
//! * collision shapes: soles are boxes ([`SoleGeometry`](crate::gait::SoleGeometry) size, `sole_thickness_m` thick, bottom
//!   on the sole plane); other links get a capsule from their origin to their child joint, a
//!   box around several child joints (torso), or a ball at the centre of mass (head, hands).
//!   Robot shapes touch only the ground (no self-collision);
//! * the world is Z up with gravity `-g z`; the ground is a box whose top face is z = 0.
//!
//! Conversions between our nalgebra types ([`crate::spatial`]) and rapier's glam math live here.

use nalgebra as na;
use rapier3d::prelude::{
    ColliderBuilder, ColliderHandle, Group, ImpulseJointHandle, InteractionGroups,
    InteractionTestMode, JointAxesMask, JointAxis, MassProperties, MotorModel,
    MultibodyDofCoupling, MultibodyJointHandle, PhysicsWorld, RigidBodyBuilder, RigidBodyHandle,
};

use super::{SimConfig, SimError};
use crate::gait::Side as Foot;
use crate::kinematics::{Base, FrameId, JointCoupling, JointKind, JointVec, KinematicsScratch};
use crate::kinematics::{Inertial, RobotModel};
use crate::spatial::{Iso3, Quat, Vec3};

/// rapier's vector type (glam `DVec3`).
pub type RVec = rapier3d::math::Vector;
/// rapier's pose type (glam `DPose3`).
pub type RPose = rapier3d::math::Pose;

/// nalgebra vector to rapier vector.
pub fn to_rvec(v: &Vec3) -> RVec {
    RVec::new(v.x, v.y, v.z)
}

/// rapier vector to nalgebra vector.
pub fn from_rvec(v: RVec) -> Vec3 {
    Vec3::new(v.x, v.y, v.z)
}

/// nalgebra isometry to rapier pose.
pub fn to_rpose(iso: &Iso3) -> RPose {
    RPose::from(*iso)
}

/// rapier pose to nalgebra isometry.
pub fn from_rpose(pose: &RPose) -> Iso3 {
    Iso3::from(*pose)
}

/// Collision group of the robot's shapes.
const ROBOT_GROUP: Group = Group::GROUP_1;
/// Collision group of the ground.
const GROUND_GROUP: Group = Group::GROUP_2;
/// Half the side of the square ground plate (m).
const GROUND_HALF_SIDE_M: f64 = 20.0;
/// The ground plate is moved under the robot when the robot's root is this far from the
/// plate's centre along x or y (m): it walks about 4 m a minute, and a fixed 40 m plate had
/// the looped demo walk off its edge after five minutes and fall. Within this distance of the
/// start the plate never moves, so short runs are exactly what they were on the fixed plate.
const GROUND_RECENTRE_M: f64 = 10.0;

/// One rigid body of the simulated robot.
#[derive(Debug, Clone)]
pub struct SimBody {
    /// rapier handle.
    pub handle: RigidBodyHandle,
    /// The URDF frame at the body origin.
    pub frame: FrameId,
    /// Merged mass (kg).
    pub mass_kg: f64,
}

/// How a simulated joint is held in rapier.
#[derive(Debug, Clone, Copy)]
pub enum SimJointHandle {
    /// A joint of a reduced-coordinate multibody.
    Multibody(MultibodyJointHandle),
    /// An impulse joint between two bodies (the child roots a multibody of its own).
    Impulse {
        /// rapier impulse joint handle.
        handle: ImpulseJointHandle,
        /// Parent body.
        parent: RigidBodyHandle,
        /// `parent_body_from_joint`: the joint frame (X = axis) on the parent.
        parent_from_joint: Iso3,
        /// `child_body_from_joint`: the joint frame on the child.
        child_from_joint: Iso3,
    },
}

/// One simulated revolute joint.
#[derive(Debug, Clone)]
pub struct SimJoint {
    /// URDF joint name.
    pub name: String,
    /// Index in the model's [`JointVec`] (the master's index for a mimic joint).
    pub model_index: usize,
    /// Child body handle.
    pub body: RigidBodyHandle,
    /// rapier joint handle.
    pub handle: SimJointHandle,
    /// `true` for a coupled mimic joint without a motor.
    pub coupled: bool,
    /// Lower position limit (rad).
    pub position_min: f64,
    /// Upper position limit (rad).
    pub position_max: f64,
    /// Effort limit (N m).
    pub effort_max_nm: f64,
    /// Proportional gain at stiffness 1 (N m / rad).
    pub kp_nm_per_rad: f64,
    /// Damping gain at stiffness 1 (N m s / rad).
    pub kd_nm_s_per_rad: f64,
}

/// The rapier world of one robot, with the mapping to the URDF model.
pub struct RobotWorld {
    /// rapier's world (bodies, colliders, multibody joints, pipeline).
    pub physics: PhysicsWorld,
    /// Sim bodies; index 0 is the root (torso).
    pub bodies: Vec<SimBody>,
    /// For every URDF frame: its sim body index and `body_from_frame`.
    pub frame_body: Vec<(usize, Iso3)>,
    /// Simulated joints in model (URDF) order: first every independent joint, then coupled
    /// mimic joints.
    pub joints: Vec<SimJoint>,
    /// For each model joint index, the position in [`RobotWorld::joints`] of its motor.
    pub joint_of_model_index: Vec<Option<usize>>,
    /// Sole colliders `[left, right]`.
    pub sole_colliders: [ColliderHandle; 2],
    /// Sim body index of each sole `[left, right]`.
    pub sole_bodies: [usize; 2],
    /// `body_from_sole` of each sole frame `[left, right]` (the sole frame sits on the sole plane
    /// under the ankle).
    pub body_from_sole: [Iso3; 2],
    /// Total mass (kg).
    pub total_mass_kg: f64,
    /// The ground plate's fixed body.
    pub ground: RigidBodyHandle,
}

impl std::fmt::Debug for RobotWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RobotWorld")
            .field("bodies", &self.bodies.len())
            .field("joints", &self.joints.len())
            .field("total_mass_kg", &self.total_mass_kg)
            .finish()
    }
}

/// Mass accumulator about a body origin.
#[derive(Debug, Clone, Copy)]
struct MassSum {
    mass_kg: f64,
    first_moment: Vec3,
    inertia_about_origin: na::Matrix3<f64>,
}

impl MassSum {
    fn zero() -> Self {
        Self {
            mass_kg: 0.0,
            first_moment: Vec3::zeros(),
            inertia_about_origin: na::Matrix3::zeros(),
        }
    }

    /// Adds `inertial` (given in a frame placed at `body_from_frame`).
    fn add(&mut self, inertial: &Inertial, body_from_frame: &Iso3) {
        let m = inertial.mass_kg;
        if m <= 0.0 {
            return;
        }
        let r = body_from_frame.rotation.to_rotation_matrix();
        let c = body_from_frame * na::Point3::from(inertial.com_in_link);
        let c = c.coords;
        let i_rot = r.matrix() * inertial.inertia_in_link * r.matrix().transpose();
        let shift = (na::Matrix3::identity() * c.dot(&c) - c * c.transpose()) * m;
        self.mass_kg += m;
        self.first_moment += c * m;
        self.inertia_about_origin += i_rot + shift;
    }

    /// `(mass, com, inertia about com)`, with floors so a massless body stays simulable.
    fn finish(&self, min_mass_kg: f64, min_inertia: f64) -> (f64, Vec3, na::Matrix3<f64>) {
        if self.mass_kg <= 0.0 {
            return (
                min_mass_kg,
                Vec3::zeros(),
                na::Matrix3::identity() * min_inertia,
            );
        }
        let m = self.mass_kg;
        let c = self.first_moment / m;
        let shift = (na::Matrix3::identity() * c.dot(&c) - c * c.transpose()) * m;
        let mut i = self.inertia_about_origin - shift;
        // Symmetrise and floor the diagonal.
        i = (i + i.transpose()) * 0.5;
        for k in 0..3 {
            if i[(k, k)] < min_inertia {
                i[(k, k)] = min_inertia;
            }
        }
        (m.max(min_mass_kg), c, i)
    }
}

/// Which simulated body each URDF frame belongs to: a body per simulated joint's child and
/// per root, the frames behind merged (fixed, or light mimic) joints folded into their parent.
struct BodyLayout {
    /// For every frame: its body and `body_from_frame`.
    frame_body: Vec<(usize, Iso3)>,
    /// The frame of every body.
    body_frames: Vec<FrameId>,
    /// The joint of every body (model joint index, coupled), `None` for a root.
    body_joint: Vec<Option<(usize, bool)>>,
}

impl BodyLayout {
    fn of(model: &RobotModel, config: &SimConfig) -> Result<Self, SimError> {
        let frames = model.frames();
        let mut frame_body: Vec<(usize, Iso3)> = Vec::with_capacity(frames.len());
        let mut body_frames: Vec<FrameId> = Vec::new();
        let mut body_joint: Vec<Option<(usize, bool)>> = Vec::new();
        for (fi, frame) in frames.iter().enumerate() {
            let id = model
                .frame_id(&frame.name)
                .map_err(|_| SimError::MissingFrame {
                    frame: frame.name.clone(),
                })?;
            let assigned = match (frame.parent, frame.parent_joint) {
                (Some(parent), Some(joint)) => match joint_is_simulated(model, joint, config) {
                    Some(coupled) => {
                        body_frames.push(id);
                        body_joint.push(Some((joint, coupled)));
                        (body_frames.len() - 1, Iso3::identity())
                    }
                    None => {
                        let (pb, body_from_parent) = frame_body
                            .get(parent.index())
                            .cloned()
                            .ok_or(SimError::MissingFrame {
                                frame: frame.name.clone(),
                            })?;
                        let j = model.joints().get(joint).ok_or(SimError::MissingFrame {
                            frame: frame.name.clone(),
                        })?;
                        let motion = match j.coupling.linear_map() {
                            Some((_, _, offset)) if j.kind.is_movable() => Iso3::from_parts(
                                na::Translation3::identity(),
                                Quat::from_axis_angle(&j.axis, offset),
                            ),
                            _ => Iso3::identity(),
                        };
                        (pb, body_from_parent * j.parent_from_joint * motion)
                    }
                },
                _ => {
                    body_frames.push(id);
                    body_joint.push(None);
                    (body_frames.len() - 1, Iso3::identity())
                }
            };
            debug_assert_eq!(fi, frame_body.len());
            frame_body.push(assigned);
        }

        Ok(BodyLayout {
            frame_body,
            body_frames,
            body_joint,
        })
    }

    /// The mass properties of every body: its frames' inertials, moved into the body frame.
    fn mass_sums(&self, model: &RobotModel) -> Vec<MassSum> {
        let frames = model.frames();
        let mut sums = vec![MassSum::zero(); self.body_frames.len()];
        for (frame, (b, body_from_frame)) in frames.iter().zip(&self.frame_body) {
            if let Some(s) = sums.get_mut(*b) {
                s.add(&frame.inertial, body_from_frame);
            }
        }

        sums
    }
}

/// The physics world with its ground: a fixed box whose top face is z = 0.
fn new_physics(config: &SimConfig) -> (PhysicsWorld, RigidBodyHandle) {
    let mut physics = PhysicsWorld::new();
    physics.gravity = RVec::new(0.0, 0.0, -config.gravity_m_s2);
    physics.integration_parameters.dt = config.physics_dt_s;
    physics.integration_parameters.num_solver_iterations = config.solver_iterations;
    physics.integration_parameters.contact_clustering = false;

    // Ground.
    let ground = physics.bodies.insert(RigidBodyBuilder::fixed().build());
    let ground_collider = ColliderBuilder::cuboid(GROUND_HALF_SIDE_M, GROUND_HALF_SIDE_M, 0.5)
        .translation(RVec::new(0.0, 0.0, -0.5))
        .friction(config.friction)
        .collision_groups(InteractionGroups::new(
            GROUND_GROUP,
            ROBOT_GROUP,
            InteractionTestMode::And,
        ))
        .build();
    physics
        .colliders
        .insert_with_parent(ground_collider, ground, &mut physics.bodies);

    (physics, ground)
}

/// A dynamic rigid body per simulated body, at its pose in `q0`; returns them and the robot's
/// total mass (kg).
fn insert_bodies(
    physics: &mut PhysicsWorld,
    layout: &BodyLayout,
    sums: &[MassSum],
    scratch: &KinematicsScratch,
    world_shift: Iso3,
    config: &SimConfig,
) -> Result<(Vec<SimBody>, f64), SimError> {
    let mut bodies = Vec::with_capacity(layout.body_frames.len());
    let mut total_mass_kg = 0.0;
    for (b, frame) in layout.body_frames.iter().enumerate() {
        let world_from_body = world_shift * scratch.world_from_frame(*frame)?;
        let sum = sums.get(b).copied().unwrap_or_else(MassSum::zero);
        total_mass_kg += sum.mass_kg;
        let (mass, com, inertia) = sum.finish(config.min_body_mass_kg, config.min_inertia_kg_m2);
        let mprops = MassProperties::with_inertia_matrix(to_rvec(&com), mass, glam_mat3(&inertia));
        let rb = RigidBodyBuilder::dynamic()
            .pose(to_rpose(&world_from_body))
            .additional_mass_properties(mprops)
            .can_sleep(false)
            .build();
        let handle = physics.bodies.insert(rb);
        bodies.push(SimBody {
            handle,
            frame: *frame,
            mass_kg: mass,
        });
    }

    Ok((bodies, total_mass_kg))
}

/// The soles' box colliders (the only contacts with the ground of the soles' bodies).
struct SoleColliders {
    /// The body of each sole.
    bodies: [usize; 2],
    body_from_sole: [Iso3; 2],
    colliders: [ColliderHandle; 2],
}

/// Inserts a box collider under each ankle, at the sole plane.
fn insert_sole_colliders(
    physics: &mut PhysicsWorld,
    layout: &BodyLayout,
    bodies: &[SimBody],
    sole_frames: [FrameId; 2],
    config: &SimConfig,
) -> Result<SoleColliders, SimError> {
    let robot_groups = InteractionGroups::new(ROBOT_GROUP, GROUND_GROUP, InteractionTestMode::And);
    let sole = config.sole;
    let mut sole_bodies = [0usize; 2];
    let mut body_from_sole = [Iso3::identity(); 2];
    let mut sole_colliders = [ColliderHandle::invalid(); 2];
    for (k, (foot, sole_frame)) in [Foot::Left, Foot::Right]
        .into_iter()
        .zip(sole_frames)
        .enumerate()
    {
        let (b, body_from_frame) =
            layout
                .frame_body
                .get(sole_frame.index())
                .cloned()
                .ok_or(SimError::MissingFrame {
                    frame: config.left_sole_frame.clone(),
                })?;
        let handle = bodies
            .get(b)
            .map(|x| x.handle)
            .ok_or(SimError::MissingFrame {
                frame: config.left_sole_frame.clone(),
            })?;
        // Box centre: sole centre (x, y in the ankle frame) at half thickness above the sole
        // plane. The sole frame sits at the sole plane under the ankle, axes as the ankle's.
        let c = sole.centre_in_foot(foot);
        let centre_in_sole = Vec3::new(c.x, c.y, config.sole_thickness_m / 2.0);
        let centre_in_body = body_from_frame * na::Point3::from(centre_in_sole);
        let pose = Iso3::from_parts(
            na::Translation3::from(centre_in_body.coords),
            body_from_frame.rotation,
        );
        let collider = ColliderBuilder::cuboid(
            sole.length_m / 2.0,
            sole.width_m / 2.0,
            config.sole_thickness_m / 2.0,
        )
        .position(to_rpose(&pose))
        .density(0.0)
        .friction(config.friction)
        .collision_groups(robot_groups)
        .build();
        sole_colliders[k] =
            physics
                .colliders
                .insert_with_parent(collider, handle, &mut physics.bodies);
        sole_bodies[k] = b;
        body_from_sole[k] = body_from_frame;
    }
    Ok(SoleColliders {
        bodies: sole_bodies,
        body_from_sole,
        colliders: sole_colliders,
    })
}

/// A collider for every other body, from its child joint origins: a ball for a leaf (sized
/// by its mass), a capsule to its one child, a box around several.
fn insert_link_colliders(
    physics: &mut PhysicsWorld,
    model: &RobotModel,
    layout: &BodyLayout,
    bodies: &[SimBody],
    sums: &[MassSum],
    sole_bodies: &[usize; 2],
    config: &SimConfig,
) {
    let robot_groups = InteractionGroups::new(ROBOT_GROUP, GROUND_GROUP, InteractionTestMode::And);
    // Children joint origins of every body, in the body frame.
    let mut child_points: Vec<Vec<Vec3>> = vec![Vec::new(); bodies.len()];
    for (b, joint) in layout.body_joint.iter().enumerate() {
        let Some((j, _)) = joint else { continue };
        let Some(jd) = model.joints().get(*j) else {
            continue;
        };
        let Some((pb, body_from_parent)) = layout.frame_body.get(jd.parent.index()).cloned() else {
            continue;
        };
        if pb != b {
            let p = (body_from_parent * jd.parent_from_joint).translation.vector;
            if let Some(v) = child_points.get_mut(pb) {
                v.push(p);
            }
        }
    }
    for (b, body) in bodies.iter().enumerate() {
        if sole_bodies.contains(&b) {
            continue;
        }
        let points = child_points.get(b).cloned().unwrap_or_default();
        let r = config.link_radius_m;
        let builder = match points.len() {
            0 => {
                let com = sums
                    .get(b)
                    .map(|s| {
                        if s.mass_kg > 0.0 {
                            s.first_moment / s.mass_kg
                        } else {
                            Vec3::zeros()
                        }
                    })
                    .unwrap_or_else(Vec3::zeros);
                let mass = sums.get(b).map(|s| s.mass_kg).unwrap_or(0.0);
                let radius = (3.0 * mass / (4.0 * std::f64::consts::PI * 1000.0))
                    .cbrt()
                    .clamp(0.015, 0.06);
                ColliderBuilder::ball(radius).translation(to_rvec(&com))
            }
            1 => {
                let p = points.first().copied().unwrap_or_else(Vec3::zeros);
                if p.norm() < 1e-3 {
                    ColliderBuilder::ball(r)
                } else {
                    ColliderBuilder::capsule_from_endpoints(RVec::ZERO, to_rvec(&p), r)
                }
            }
            _ => {
                let mut lo = Vec3::zeros();
                let mut hi = Vec3::zeros();
                for p in &points {
                    lo = lo.inf(p);
                    hi = hi.sup(p);
                }
                let half = (hi - lo) / 2.0 + Vec3::repeat(r);
                let centre = (hi + lo) / 2.0;
                ColliderBuilder::cuboid(half.x, half.y, half.z).translation(to_rvec(&centre))
            }
        };
        let collider = builder
            .density(0.0)
            .friction(config.friction)
            .collision_groups(robot_groups)
            .build();
        physics
            .colliders
            .insert_with_parent(collider, body.handle, &mut physics.bodies);
    }
}

/// The simulated joints as built: rapier joints with their servos, and what the couplings and
/// the initial coordinates still need.
struct BuiltJoints {
    joints: Vec<SimJoint>,
    /// The slot in `joints` of every model joint index that is simulated independently.
    joint_of_model_index: Vec<Option<usize>>,
    /// Mimic joints with their own body: (master model index, slot, multiplier, offset).
    pending_couplings: Vec<(usize, usize, f64, f64)>,
    /// The initial coordinate of every multibody joint's child body.
    coords: Vec<(RigidBodyHandle, f64)>,
}

/// A revolute rapier joint (multibody, or impulse where the configuration asks) with a PD
/// servo per simulated joint.
fn insert_joints(
    physics: &mut PhysicsWorld,
    model: &RobotModel,
    layout: &BodyLayout,
    bodies: &[SimBody],
    q0: &JointVec,
    config: &SimConfig,
) -> Result<BuiltJoints, SimError> {
    let mut joints = Vec::new();
    let mut joint_of_model_index = vec![None; model.dof()];
    let mut pending_couplings: Vec<(usize, usize, f64, f64)> = Vec::new();
    let mut coords: Vec<(RigidBodyHandle, f64)> = Vec::new();
    for (b, joint) in layout.body_joint.iter().enumerate() {
        let Some((j, coupled)) = *joint else { continue };
        let jd = model.joints().get(j).ok_or(SimError::Build {
            joint: format!("#{j}"),
            reason: "joint index out of range",
        })?;
        let (pb, body_from_parent) =
            layout
                .frame_body
                .get(jd.parent.index())
                .cloned()
                .ok_or(SimError::Build {
                    joint: jd.name.clone(),
                    reason: "parent frame has no body",
                })?;
        let (Some(parent_body), Some(child_body)) = (bodies.get(pb), bodies.get(b)) else {
            return Err(SimError::Build {
                joint: jd.name.clone(),
                reason: "missing body",
            });
        };
        let a = Iso3::from_parts(na::Translation3::identity(), x_to_axis(&jd.axis));
        let frame1 = body_from_parent * jd.parent_from_joint * a;
        let frame2 = a;
        let Some((index, multiplier, offset)) = jd.coupling.linear_map() else {
            continue;
        };
        let limits = jd.limits;
        let effort = if limits.effort_max.is_finite() {
            limits.effort_max
        } else {
            config.default_effort_nm
        };
        let kp = effort / config.servo_error_at_max_effort_rad;
        let kd = kp * config.servo_damping_time_s;
        let q_init = multiplier * q0.get(index).unwrap_or(0.0) + offset;
        let mut data =
            rapier3d::prelude::GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                .local_frame1(to_rpose(&frame1))
                .local_frame2(to_rpose(&frame2))
                .contacts_enabled(false);
        if limits.position_min.is_finite() && limits.position_max.is_finite() {
            data = data.limits(JointAxis::AngX, [limits.position_min, limits.position_max]);
        }
        if !coupled {
            data = data
                .motor_model(JointAxis::AngX, MotorModel::ForceBased)
                .motor_position(JointAxis::AngX, q_init, kp, kd)
                .motor_max_force(JointAxis::AngX, effort);
        }
        let handle = if config.impulse_joints.contains(&jd.name) {
            if coupled {
                return Err(SimError::Build {
                    joint: jd.name.clone(),
                    reason: "a coupled mimic joint cannot be an impulse joint",
                });
            }
            SimJointHandle::Impulse {
                handle: physics.impulse_joints.insert(
                    parent_body.handle,
                    child_body.handle,
                    data.build(),
                    true,
                ),
                parent: parent_body.handle,
                parent_from_joint: frame1,
                child_from_joint: frame2,
            }
        } else {
            let handle: Option<MultibodyJointHandle> = physics.multibody_joints.insert(
                parent_body.handle,
                child_body.handle,
                data.build(),
                true,
            );
            let Some(handle) = handle else {
                return Err(SimError::Build {
                    joint: jd.name.clone(),
                    reason: "rapier refused the multibody joint",
                });
            };
            coords.push((child_body.handle, q_init));
            SimJointHandle::Multibody(handle)
        };
        let slot = joints.len();
        if coupled {
            // Master's body is found after all joints exist.
            pending_couplings.push((index, slot, multiplier, offset));
        } else if let Some(s) = joint_of_model_index.get_mut(index) {
            *s = Some(slot);
        }
        joints.push(SimJoint {
            name: jd.name.clone(),
            model_index: index,
            body: child_body.handle,
            handle,
            coupled,
            position_min: limits.position_min,
            position_max: limits.position_max,
            effort_max_nm: effort,
            kp_nm_per_rad: kp,
            kd_nm_s_per_rad: kd,
        });
    }

    if let Some(missing) = config
        .impulse_joints
        .iter()
        .find(|n| !joints.iter().any(|j: &SimJoint| j.name == **n))
    {
        return Err(SimError::MissingJoint {
            joint: missing.clone(),
        });
    }

    Ok(BuiltJoints {
        joints,
        joint_of_model_index,
        pending_couplings,
        coords,
    })
}

/// The initial joint coordinates, the couplings of mimic joints with their own body, and the
/// rotor armature on every joint DoF.
fn finish_multibodies(
    physics: &mut PhysicsWorld,
    bodies: &[SimBody],
    built: &BuiltJoints,
    config: &SimConfig,
) -> Result<(), SimError> {
    let root_handle = bodies
        .first()
        .map(|b| b.handle)
        .ok_or(SimError::MissingFrame {
            frame: "root".to_string(),
        })?;
    for (handle, q) in &built.coords {
        let link = physics
            .multibody_joints
            .rigid_body_link(*handle)
            .copied()
            .ok_or(SimError::Build {
                joint: "?".to_string(),
                reason: "body is not in a multibody",
            })?;
        if let Some(mb) = physics.multibody_joints.get_multibody_mut(link.multibody) {
            if let Some(l) = mb.link_mut(link.id) {
                l.joint.apply_displacement(&[*q]);
            }
        }
    }
    if physics
        .multibody_joints
        .rigid_body_link(root_handle)
        .is_none()
    {
        return Err(SimError::Build {
            joint: "root".to_string(),
            reason: "root is not in a multibody",
        });
    }
    let mut coupling_links = Vec::new();
    for (master_index, slot, multiplier, offset) in &built.pending_couplings {
        let master_slot = built
            .joint_of_model_index
            .get(*master_index)
            .copied()
            .flatten()
            .ok_or(SimError::Build {
                joint: built
                    .joints
                    .get(*slot)
                    .map(|j| j.name.clone())
                    .unwrap_or_default(),
                reason: "mimic master is not simulated",
            })?;
        let (Some(master), Some(mimic)) = (built.joints.get(master_slot), built.joints.get(*slot))
        else {
            continue;
        };
        let l1 = physics
            .multibody_joints
            .rigid_body_link(master.body)
            .copied();
        let l2 = physics
            .multibody_joints
            .rigid_body_link(mimic.body)
            .copied();
        match (l1, l2) {
            (Some(l1), Some(l2)) if l1.multibody == l2.multibody => {
                coupling_links.push((l1.multibody, l1.id, l2.id, *multiplier, *offset));
            }
            _ => {
                return Err(SimError::Build {
                    joint: mimic.name.clone(),
                    reason: "a coupled joint and its master must share a multibody",
                })
            }
        }
    }
    for (multibody, link1, link2, coeff, offset) in coupling_links {
        if let Some(mb) = physics.multibody_joints.get_multibody_mut(multibody) {
            mb.add_dof_coupling(MultibodyDofCoupling {
                link1,
                dof1: 0,
                axis1: 3,
                link2,
                dof2: 0,
                axis2: 3,
                coeff,
                offset,
            });
        }
    }
    // Every multibody root is a body; each is floating (its 6 root DoFs come first).
    let mut roots: Vec<RigidBodyHandle> = Vec::new();
    for b in bodies {
        if let Some(link) = physics.multibody_joints.rigid_body_link(b.handle) {
            if link.id == 0 {
                roots.push(b.handle);
            }
        }
    }
    for root in roots {
        let Some(link) = physics.multibody_joints.rigid_body_link(root).copied() else {
            continue;
        };
        if let Some(mb) = physics.multibody_joints.get_multibody_mut(link.multibody) {
            // Reflected rotor inertia on every joint DoF.
            let n = mb.ndofs();
            for k in 6..n {
                if let Some(a) = mb.armature_mut().get_mut(k) {
                    *a = config.armature_kg_m2;
                }
            }
            mb.forward_kinematics(&physics.bodies, true);
            mb.update_rigid_bodies(&mut physics.bodies, true);
        }
    }

    Ok(())
}

fn glam_mat3(m: &na::Matrix3<f64>) -> rapier3d::math::Matrix {
    rapier3d::math::Matrix::from_cols(
        RVec::new(m[(0, 0)], m[(1, 0)], m[(2, 0)]),
        RVec::new(m[(0, 1)], m[(1, 1)], m[(2, 1)]),
        RVec::new(m[(0, 2)], m[(1, 2)], m[(2, 2)]),
    )
}

/// Rotation taking the X axis onto `axis`.
fn x_to_axis(axis: &na::Unit<Vec3>) -> Quat {
    Quat::rotation_between(&Vec3::x(), axis.as_ref())
        .unwrap_or_else(|| Quat::from_axis_angle(&Vec3::z_axis(), std::f64::consts::PI))
}

/// Finds a frame by name, as a sim error.
fn frame_named(model: &RobotModel, name: &str) -> Result<FrameId, SimError> {
    model.frame_id(name).map_err(|_| SimError::MissingFrame {
        frame: name.to_string(),
    })
}

/// Decides, for a URDF joint, whether it is simulated: `Some(coupled)` for a revolute joint
/// (coupled = mimic with its own body), `None` when it is merged into its parent.
fn joint_is_simulated(model: &RobotModel, joint: usize, config: &SimConfig) -> Option<bool> {
    let j = model.joints().get(joint)?;
    if !matches!(j.kind, JointKind::Revolute | JointKind::Continuous) {
        return None;
    }
    match j.coupling {
        JointCoupling::Independent { .. } => Some(false),
        JointCoupling::Mimic { .. } => {
            let mass = model
                .frame(j.child)
                .map(|f| f.subtree_mass_kg)
                .unwrap_or(0.0);
            (mass >= config.min_coupled_subtree_mass_kg).then_some(true)
        }
        JointCoupling::Fixed => None,
    }
}

impl RobotWorld {
    /// Builds the world with the robot standing at joint positions `q0`, the lower sole resting
    /// on the ground (z = 0) at the world origin (x, y of the torso origin at 0).
    ///
    /// # Errors
    /// [`SimError::MissingFrame`] when the soles (`l_sole`, `r_sole`) are absent,
    /// [`SimError::Kinematics`] on a bad `q0`, [`SimError::Build`] when rapier refuses a joint.
    pub fn build(model: &RobotModel, q0: &JointVec, config: &SimConfig) -> Result<Self, SimError> {
        let sole_frames = [
            frame_named(model, &config.left_sole_frame)?,
            frame_named(model, &config.right_sole_frame)?,
        ];
        let mut scratch = KinematicsScratch::new(model);
        model.forward_kinematics(q0, &Base::fixed_root(), &mut scratch)?;
        let mut min_z = f64::INFINITY;
        for f in sole_frames {
            min_z = min_z.min(scratch.position_in_world(f)?.z);
        }
        let world_shift = Iso3::translation(0.0, 0.0, -min_z + config.initial_clearance_m);

        let layout = BodyLayout::of(model, config)?;
        let sums = layout.mass_sums(model);
        let (mut physics, ground) = new_physics(config);
        let (bodies, total_mass_kg) =
            insert_bodies(&mut physics, &layout, &sums, &scratch, world_shift, config)?;
        let soles = insert_sole_colliders(&mut physics, &layout, &bodies, sole_frames, config)?;
        insert_link_colliders(
            &mut physics,
            model,
            &layout,
            &bodies,
            &sums,
            &soles.bodies,
            config,
        );
        let built = insert_joints(&mut physics, model, &layout, &bodies, q0, config)?;
        finish_multibodies(&mut physics, &bodies, &built, config)?;
        Ok(Self {
            physics,
            bodies,
            frame_body: layout.frame_body,
            joints: built.joints,
            joint_of_model_index: built.joint_of_model_index,
            sole_colliders: soles.colliders,
            sole_bodies: soles.bodies,
            body_from_sole: soles.body_from_sole,
            total_mass_kg,
            ground,
        })
    }

    /// Moves the ground plate under the robot once its root is [`GROUND_RECENTRE_M`] from the
    /// plate's centre (to whole metres under the root; the plate's top face stays at z = 0).
    pub fn keep_ground_under_robot(&mut self) {
        let Some(root) = self.world_from_body(0) else {
            return;
        };
        let Some(g) = self.physics.bodies.get_mut(self.ground) else {
            return;
        };
        let at = from_rpose(g.position()).translation.vector;
        let r = root.translation.vector;
        if (r.x - at.x).abs() > GROUND_RECENTRE_M || (r.y - at.y).abs() > GROUND_RECENTRE_M {
            let to = Iso3::translation(r.x.round(), r.y.round(), 0.0);
            g.set_position(to_rpose(&to), true);
        }
    }

    /// `world_from_body` of a sim body.
    pub fn world_from_body(&self, body: usize) -> Option<Iso3> {
        let b = self.bodies.get(body)?;
        self.physics
            .bodies
            .get(b.handle)
            .map(|rb| from_rpose(rb.position()))
    }

    /// `world_from_frame` of a URDF frame, from the simulated body poses.
    pub fn world_from_frame(&self, frame: FrameId) -> Option<Iso3> {
        let (b, body_from_frame) = self.frame_body.get(frame.index())?;
        Some(self.world_from_body(*b)? * body_from_frame)
    }

    /// Whole-body centre of mass (world, m) from the simulated bodies.
    pub fn center_of_mass(&self) -> Vec3 {
        let mut m = 0.0;
        let mut c = Vec3::zeros();
        for b in &self.bodies {
            if let Some(rb) = self.physics.bodies.get(b.handle) {
                m += rb.mass();
                c += from_rvec(rb.center_of_mass()) * rb.mass();
            }
        }
        if m > 0.0 {
            c / m
        } else {
            c
        }
    }

    /// Joint angle (rad) and velocity (rad/s) of simulated joint `slot`.
    ///
    /// For an impulse joint the angle is the rotation about the joint axis of the child's joint
    /// frame relative to the parent's (`2 atan2(q_x, q_w)` of the relative quaternion), the
    /// velocity the relative angular velocity along the axis.
    pub fn joint_position_velocity(&self, slot: usize) -> Option<(f64, f64)> {
        let j = self.joints.get(slot)?;
        match j.handle {
            SimJointHandle::Multibody(handle) => {
                let (mb, link_id) = self.physics.multibody_joints.get(handle)?;
                let link = mb.link(link_id)?;
                let q = link.joint().coords()[3];
                let v = mb.joint_velocity(link).get(0).copied().unwrap_or(0.0);
                Some((q, v))
            }
            SimJointHandle::Impulse {
                parent,
                parent_from_joint,
                child_from_joint,
                ..
            } => {
                let p = self.physics.bodies.get(parent)?;
                let c = self.physics.bodies.get(j.body)?;
                let world_from_parent_joint = from_rpose(p.position()) * parent_from_joint;
                let world_from_child_joint = from_rpose(c.position()) * child_from_joint;
                let rel = (world_from_parent_joint.inverse() * world_from_child_joint).rotation;
                let q = 2.0 * rel.i.atan2(rel.w);
                let q = (q + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                    - std::f64::consts::PI;
                let axis = world_from_parent_joint.rotation * Vec3::x();
                let v = (from_rvec(c.angvel()) - from_rvec(p.angvel())).dot(&axis);
                Some((q, v))
            }
        }
    }

    /// Sets the servo of simulated joint `slot`: position target (rad), velocity target (rad/s),
    /// gains and torque limit (N m). Coupled joints have no servo (nothing happens).
    pub fn set_servo(
        &mut self,
        slot: usize,
        target_rad: f64,
        target_rad_s: f64,
        torque_max_nm: f64,
    ) {
        let Some(j) = self.joints.get(slot) else {
            return;
        };
        if j.coupled {
            return;
        }
        let (kp, kd) = (j.kp_nm_per_rad, j.kd_nm_s_per_rad);
        let data = match j.handle {
            SimJointHandle::Multibody(handle) => self
                .physics
                .multibody_joints
                .get_mut(handle)
                .and_then(|(mb, link_id)| mb.link_mut(link_id))
                .map(|link| &mut link.joint.data),
            SimJointHandle::Impulse { handle, .. } => self
                .physics
                .impulse_joints
                .get_mut(handle, false)
                .map(|joint| &mut joint.data),
        };
        if let Some(data) = data {
            data.set_motor(JointAxis::AngX, target_rad, target_rad_s, kp, kd)
                .set_motor_max_force(JointAxis::AngX, torque_max_nm);
        }
    }

    /// Number of DoFs of each multibody (the root's 6 included), largest first.
    pub fn multibody_dofs(&self) -> Vec<usize> {
        let mut d: Vec<usize> = self
            .physics
            .multibody_joints
            .multibodies()
            .map(|mb| mb.ndofs())
            .collect();
        d.sort_unstable_by(|a, b| b.cmp(a));
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ground_follows_a_robot_that_walks_far() {
        // Regression: the ground was a fixed 40 m plate, and the looped demo, after five
        // minutes of walking 20 m forward, stepped off its edge and fell.
        let model = RobotModel::nao_v50().unwrap();
        let q0 = JointVec::zeros(&model);
        let mut world = RobotWorld::build(&model, &q0, &SimConfig::default()).unwrap();
        let ground_x = |w: &RobotWorld| {
            from_rpose(w.physics.bodies[w.ground].position())
                .translation
                .x
        };
        world.keep_ground_under_robot();
        assert_eq!(
            ground_x(&world),
            0.0,
            "a robot near the start leaves the plate where it is"
        );
        // The robot 25 m ahead (every body moved, as walking would).
        for b in &world.bodies {
            let rb = &mut world.physics.bodies[b.handle];
            let mut p = from_rpose(rb.position());
            p.translation.vector.x += 25.0;
            rb.set_position(to_rpose(&p), true);
        }
        world.keep_ground_under_robot();
        let x = ground_x(&world);
        assert!(
            (x - 25.0).abs() <= 1.0,
            "the plate moved under the robot: {x}"
        );
        assert!(x + GROUND_HALF_SIDE_M > 35.0);
    }
}
