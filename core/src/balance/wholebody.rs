//! Whole-body coordination: partially specified embedded motion (PSEM, Choi et al. 2007) on
//! top of the CLIK solver.
//!
//! PSEM splits the joints into a *specified* part and an *embedded* part. The specified joints
//! (head, arms, hands: the upper body) take the mapped human motion as given; the embedded
//! joints (the legs) solve the CoM Jacobian task for the desired CoM *given* the specified motion
//! (`c' = J_emb q'_emb + J_spec q'_spec`, solved for `q'_emb`), together with the feet. Here the
//! specified joints are written into the joint vector and locked in the [`ClikSolver`], so every
//! CLIK step sees their contribution to the CoM in its forward kinematics and only the legs move
//! to realise the CoM.
//!
//! Task hierarchy (CLIK priorities): the base support foot is the kinematic base (held fixed at
//! its world pose); in double support the other foot is a pose task of priority
//! [`PRIORITY_SUPPORT_FOOT`] (flat and fixed); CoM ([`PRIORITY_COM`]); the swing foot
//! ([`PRIORITY_SWING_FOOT`]) follows the mapped human foot *limited to what the robot can
//! step* ([`StepLimits`], relative to the support foot: forward/backward length, width,
//! turn, height; flat sole, yaw only); torso orientation ([`PRIORITY_TORSO`]).
//!
//! Conventions: foot poses are `world_from_foot` of the ankle frames (`l_ankle`, `r_ankle`), as
//! in [`crate::balance::support`]; the sole plane is the world ground (z of the ankle =
//! `-sole_z_in_foot_m` when flat on the ground); joint vectors are in the model's order; per-tick
//! calls do not allocate.

use crate::balance::support::SoleGeometry;
use crate::balance::{support_foot, swing_foot, Foot, Stance};
use crate::kinematics::clik::{
    ClikError, ClikParams, ClikSolver, FrameTarget, Task, TaskId, PRIORITY_COM,
    PRIORITY_SUPPORT_FOOT, PRIORITY_SWING_FOOT, PRIORITY_TORSO,
};
use crate::kinematics::{Base, FrameId, JointVec, KinematicsError, KinematicsScratch, RobotModel};
use crate::spatial::{Iso3, Quat, Vec2, Vec3};
use nalgebra as na;

/// Errors of the whole-body controller.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WholeBodyError {
    /// The CLIK solver failed.
    #[error(transparent)]
    Clik(#[from] ClikError),
    /// Kinematics failed.
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
    /// A parameter is out of range.
    #[error("whole-body parameter {name} = {value} is out of range")]
    InvalidParameter {
        /// Field name.
        name: &'static str,
        /// Value.
        value: f64,
    },
}

/// What the robot can step, relative to the support foot (ankle frames).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StepLimits {
    /// Largest forward step of the swing ankle ahead of the support ankle (m).
    pub max_forward_m: f64,
    /// Largest backward step (m, positive).
    pub max_backward_m: f64,
    /// Smallest lateral distance between the ankles (m).
    pub min_width_m: f64,
    /// Largest lateral distance between the ankles (m).
    pub max_width_m: f64,
    /// Largest inward turn of the swing foot (rad, positive).
    pub max_turn_in_rad: f64,
    /// Largest outward turn of the swing foot (rad).
    pub max_turn_out_rad: f64,
    /// Largest lift of the swing sole above the ground (m).
    pub max_height_m: f64,
}

impl Default for StepLimits {
    /// NAO: 0.04 m forward and back, ankle distance 0.09-0.16 m, turn 0.1 rad in and out,
    /// 0.04 m high. NAO's legs share one hip yaw-pitch joint: a swing foot copying a human's
    /// toe-out (0.2-0.3 rad between the feet; the limit was 0.5 rad out) drove the support
    /// hip roll into its limit and the whole-body solver tilted the torso (`docs/tuning.md`). NAO can step 0.08 m (the figure) but not at a human's
    /// cadence: its default walk takes at most 0.04 m (NAOqi's `MaxStepX`) in 0.4-0.5 s steps,
    /// while the imitated swing lasts as long as the human's, 0.2-0.35 s. Measured in the
    /// simulator over CMU 07_01-12 without prediction, with the oracle and with the HMM
    /// predictor (36 runs): 0.08 / 0.05 m forward / back had 11 falls (the swing leg's reaction
    /// pitched the torso at landing, the new support foot bounced, the robot tipped), 0.05 m
    /// 3, 0.04 / 0.04 m 1 (also 1 with 1 solver substep instead of 2), 0.03 m 1.
    fn default() -> Self {
        Self {
            max_forward_m: 0.04,
            max_backward_m: 0.04,
            min_width_m: 0.09,
            max_width_m: 0.16,
            max_turn_in_rad: 0.1,
            max_turn_out_rad: 0.1,
            max_height_m: 0.04,
        }
    }
}

/// Limits a swing-foot target (`world_from_target`, ankle frame) to what the robot can step
/// from the support foot `world_from_support`; the result is flat (yaw only) with its sole at
/// most `max_height_m` above the ground and never below it. `sole_z_in_foot_m` is the sole
/// plane height in the ankle frame (negative).
pub fn limit_swing_target(
    support: Foot,
    world_from_support: &Iso3,
    world_from_target: &Iso3,
    limits: &StepLimits,
    sole_z_in_foot_m: f64,
) -> Iso3 {
    let support_yaw = crate::spatial::heading_rad(&world_from_support.rotation);
    let target_yaw = crate::spatial::heading_rad(&world_from_target.rotation);
    let rot_support = Quat::from_axis_angle(&Vec3::z_axis(), support_yaw);
    let d = rot_support.inverse()
        * (world_from_target.translation.vector - world_from_support.translation.vector);
    // Swing foot side: +y for a right support foot (left swings), -y otherwise.
    let side = match support {
        Foot::Right => 1.0,
        Foot::Left => -1.0,
    };
    let x = d.x.clamp(-limits.max_backward_m, limits.max_forward_m);
    let width = (d.y * side).clamp(limits.min_width_m, limits.max_width_m);
    let y = width * side;
    // Relative yaw: outward is +yaw for the left foot (side +1).
    let rel_yaw = crate::spatial::wrap_angle_rad(target_yaw - support_yaw);
    let outward = rel_yaw * side;
    let yaw = support_yaw + side * outward.clamp(-limits.max_turn_in_rad, limits.max_turn_out_rad);
    let ground_z = -sole_z_in_foot_m;
    let z = world_from_target
        .translation
        .vector
        .z
        .clamp(ground_z, ground_z + limits.max_height_m);
    let p = world_from_support.translation.vector + rot_support * Vec3::new(x, y, 0.0);
    Iso3::from_parts(
        na::Translation3::new(p.x, p.y, z),
        Quat::from_axis_angle(&Vec3::z_axis(), yaw),
    )
}

/// Whole-body parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WholeBodyParams {
    /// Step limits of the swing foot.
    pub step_limits: StepLimits,
    /// Sole geometry (sole plane height).
    pub sole: SoleGeometry,
    /// CLIK solver parameters.
    pub clik: ClikParams,
    /// CLIK steps per control tick (the velocity bound of each is `dt / steps`).
    pub clik_steps_per_tick: usize,
    /// CoM task per-axis weights `[x, y, z]`.
    pub com_axis_weights: [f64; 3],
    /// Torso orientation task weight.
    pub torso_weight: f64,
    /// Torso orientation task per-axis weights about the world `[x, y, z]` axes (roll,
    /// pitch, yaw). In single support NAO's 11 leg joints meet exactly the swing foot (6),
    /// the CoM (3) and the torso's roll and pitch (2); a zero yaw weight frees the yaw
    /// (measured on CMU 07_01-06 in simulation it did not help: default all 1).
    pub torso_axis_weights: [f64; 3],
    /// Priority level of the torso orientation task.
    pub torso_priority: u32,
    /// Solve the swing foot at the support feet's priority, above the CoM, so the CoM task
    /// cannot drag the swing foot (its leg then serves the CoM only in its null space).
    pub swing_over_com: bool,
}

impl Default for WholeBodyParams {
    fn default() -> Self {
        Self {
            step_limits: StepLimits::default(),
            sole: SoleGeometry::default(),
            clik: ClikParams::default(),
            clik_steps_per_tick: 2,
            com_axis_weights: [1.0, 1.0, 1.0],
            torso_weight: 0.3,
            torso_axis_weights: [1.0, 1.0, 1.0],
            torso_priority: PRIORITY_TORSO,
            swing_over_com: false,
        }
    }
}

/// One tick of whole-body input.
#[derive(Debug, Clone, Copy)]
pub struct WholeBodyInput<'a> {
    /// Robot stance (from the planner).
    pub stance: Stance,
    /// Desired CoM (world).
    pub com_in_world: Vec3,
    /// Mapped human target of the swing foot (ankle frame); `None` keeps it where it is.
    pub swing_target: Option<Iso3>,
    /// `swing_target` is a point of a planned swing trajectory whose foothold was already
    /// limited to the robot's steps: it is only made flat and kept between the ground and
    /// `max_height_m` (limiting every point would make a foot that starts outside the
    /// limits, behind a long step, jump).
    pub swing_target_planned: bool,
    /// Desired torso orientation (`world_from_torso`); `None`: upright, heading of the feet.
    pub torso_orientation: Option<Quat>,
    /// Specified (upper-body) joint positions, model order; only the specified joints are read.
    /// `None` keeps them.
    pub specified_rad: Option<&'a JointVec>,
}

/// What one tick did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WholeBodyOutput {
    /// Stance used.
    pub stance: Stance,
    /// Robot foot poses used (`[left, right]`, ankle frames).
    pub world_from_foot: [Iso3; 2],
    /// The limited swing-foot target, in single support.
    pub swing_target: Option<Iso3>,
    /// CoM of the new joint positions (world).
    pub com_in_world: Vec3,
    /// `|c_d - c|` after the tick (m).
    pub com_error_m: f64,
    /// Torso pose of the new joint positions (`world_from_torso`).
    pub world_from_torso: Iso3,
    /// Swing-foot (ankle) pose the new joint positions reach, in single support.
    pub swing_reached: Option<Iso3>,
}

/// PSEM whole-body controller (see the module docs).
#[derive(Debug)]
pub struct WholeBodyController {
    params: WholeBodyParams,
    solver: ClikSolver,
    feet: [FrameId; 2],
    torso: FrameId,
    task_foot: [TaskId; 2],
    task_com: TaskId,
    task_torso: TaskId,
    specified: Vec<bool>,
    q: JointVec,
    /// Latest measured joint positions (see [`WholeBodyController::set_measured`]).
    q_measured: JointVec,
    has_measured: bool,
    world_from_foot: [Iso3; 2],
    stance: Stance,
    scratch: KinematicsScratch,
}

/// Joint names of NAO's lower body (the embedded part); every other joint is specified.
pub const NAO_LOWER_BODY_JOINTS: [&str; 11] = [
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
];

impl WholeBodyController {
    /// A controller for `model` starting at `q0` in double support, with the left foot placed at
    /// `world_from_left_foot`. `lower_body` names the embedded joints; `foot_frames` the ankle
    /// frames `[left, right]`; `torso_frame` the torso.
    ///
    /// # Errors
    /// Unknown frames or joints, bad parameters.
    pub fn new(
        model: &RobotModel,
        params: WholeBodyParams,
        q0: &JointVec,
        world_from_left_foot: &Iso3,
        lower_body: &[&str],
        foot_frames: [&str; 2],
        torso_frame: &str,
    ) -> Result<Self, WholeBodyError> {
        if params.clik_steps_per_tick == 0 {
            return Err(WholeBodyError::InvalidParameter {
                name: "clik_steps_per_tick",
                value: 0.0,
            });
        }
        let feet = [
            model.frame_id(foot_frames[0])?,
            model.frame_id(foot_frames[1])?,
        ];
        let torso = model.frame_id(torso_frame)?;
        let mut scratch = KinematicsScratch::new(model);
        model.forward_kinematics(q0, &Base::new(feet[0], *world_from_left_foot), &mut scratch)?;
        let world_from_foot = [
            scratch.world_from_frame(feet[0])?,
            scratch.world_from_frame(feet[1])?,
        ];
        let com = model.center_of_mass(&mut scratch)?;
        let mut solver = ClikSolver::new(model, params.clik)?;
        let task_foot = [
            solver.add_task(
                model,
                Task::frame_pose(
                    "left_foot",
                    feet[0],
                    world_from_foot[0],
                    PRIORITY_SUPPORT_FOOT,
                ),
            )?,
            solver.add_task(
                model,
                Task::frame_pose(
                    "right_foot",
                    feet[1],
                    world_from_foot[1],
                    PRIORITY_SUPPORT_FOOT,
                ),
            )?,
        ];
        let [wx, wy, wz] = params.com_axis_weights;
        let task_com = solver.add_task(
            model,
            Task::center_of_mass("com", com, PRIORITY_COM)
                .with_axis_weights([wx, wy, wz, 0.0, 0.0, 0.0]),
        )?;
        let task_torso = solver.add_task(
            model,
            Task::frame_orientation("torso", torso, Quat::identity(), params.torso_priority)
                .with_weight(params.torso_weight)
                .with_axis_weights({
                    let [rx, ry, rz] = params.torso_axis_weights;
                    [0.0, 0.0, 0.0, rx, ry, rz]
                }),
        )?;
        let mut specified = vec![true; model.dof()];
        for name in lower_body {
            let i = model.joint_index(name)?;
            if let Some(s) = specified.get_mut(i) {
                *s = false;
            }
        }
        for (i, s) in specified.iter().enumerate() {
            solver.set_joint_locked(i, *s)?;
        }
        let mut c = Self {
            params,
            solver,
            feet,
            torso,
            task_foot,
            task_com,
            task_torso,
            specified,
            q: q0.clone(),
            q_measured: q0.clone(),
            has_measured: false,
            world_from_foot,
            stance: Stance::DS,
            scratch,
        };
        c.configure_stance(Stance::DS)?;
        Ok(c)
    }

    /// The NAO controller (`l_ankle`/`r_ankle`, `torso`, [`NAO_LOWER_BODY_JOINTS`]).
    ///
    /// # Errors
    /// As [`WholeBodyController::new`].
    pub fn nao(
        model: &RobotModel,
        params: WholeBodyParams,
        q0: &JointVec,
        world_from_left_foot: &Iso3,
    ) -> Result<Self, WholeBodyError> {
        Self::new(
            model,
            params,
            q0,
            world_from_left_foot,
            &NAO_LOWER_BODY_JOINTS,
            ["l_ankle", "r_ankle"],
            "torso",
        )
    }

    /// Current joint positions (model order).
    pub fn q(&self) -> &JointVec {
        &self.q
    }

    /// Current robot foot poses `[left, right]`.
    pub fn world_from_foot(&self) -> &[Iso3; 2] {
        &self.world_from_foot
    }

    /// Current stance.
    pub fn stance(&self) -> Stance {
        self.stance
    }

    /// Parameters.
    pub fn params(&self) -> &WholeBodyParams {
        &self.params
    }

    /// The kinematic base: the support foot, or the left foot in double support.
    fn base(&self) -> Base {
        let k = support_foot(self.stance).unwrap_or(Foot::Left).index();
        let frame = self.feet.get(k).copied().unwrap_or(self.feet[0]);
        let pose = self
            .world_from_foot
            .get(k)
            .copied()
            .unwrap_or_else(Iso3::identity);
        Base::new(frame, pose)
    }

    fn configure_stance(&mut self, stance: Stance) -> Result<(), WholeBodyError> {
        self.stance = stance;
        let base_foot = support_foot(stance).unwrap_or(Foot::Left);
        for foot in [Foot::Left, Foot::Right] {
            let k = foot.index();
            let id = self.task_foot[k];
            if foot == base_foot {
                self.solver.set_enabled(id, false)?;
                continue;
            }
            self.solver.set_enabled(id, true)?;
            let priority = if swing_foot(stance) == Some(foot) && !self.params.swing_over_com {
                PRIORITY_SWING_FOOT
            } else {
                PRIORITY_SUPPORT_FOOT
            };
            self.solver.set_priority(id, priority)?;
            let pose = self
                .world_from_foot
                .get(k)
                .copied()
                .unwrap_or_else(Iso3::identity);
            self.solver.set_target(id, FrameTarget::Pose(pose))?;
        }
        Ok(())
    }

    /// Places a foot flat on the ground where it is now (x, y, yaw kept).
    fn land(&mut self, model: &RobotModel, foot: Foot) -> Result<(), WholeBodyError> {
        let base = self.base();
        let q = if self.has_measured {
            &self.q_measured
        } else {
            &self.q
        };
        model.forward_kinematics(q, &base, &mut self.scratch)?;
        let k = foot.index();
        let frame = self.feet.get(k).copied().unwrap_or(self.feet[0]);
        let pose = self.scratch.world_from_frame(frame)?;
        let yaw = crate::spatial::heading_rad(&pose.rotation);
        let p = pose.translation.vector;
        let landed = Iso3::from_parts(
            na::Translation3::new(p.x, p.y, -self.params.sole.sole_z_in_foot_m),
            Quat::from_axis_angle(&Vec3::z_axis(), yaw),
        );
        if let Some(w) = self.world_from_foot.get_mut(k) {
            *w = landed;
        }
        Ok(())
    }

    /// One control tick of `dt_s`: updates the joint positions and returns what was done.
    ///
    /// # Errors
    /// CLIK or kinematics errors (bad input lengths, non-finite targets).
    pub fn step(
        &mut self,
        model: &RobotModel,
        input: &WholeBodyInput<'_>,
        dt_s: f64,
    ) -> Result<WholeBodyOutput, WholeBodyError> {
        if input.stance != self.stance {
            // A foot that swung lands where it is; feet that support stay.
            if let Some(swing) = swing_foot(self.stance) {
                self.land(model, swing)?;
            }
            self.configure_stance(input.stance)?;
        }
        if let Some(spec) = input.specified_rad {
            for (i, s) in self.specified.iter().enumerate() {
                if *s {
                    if let Some(v) = spec.get(i) {
                        self.q.set(i, v)?;
                    }
                }
            }
        }
        let mut swing_target = None;
        if let (Some(support), Some(swing)) = (support_foot(self.stance), swing_foot(self.stance)) {
            let ks = support.index();
            let kw = swing.index();
            let support_pose = self
                .world_from_foot
                .get(ks)
                .copied()
                .unwrap_or_else(Iso3::identity);
            let raw = input.swing_target.unwrap_or_else(|| {
                self.world_from_foot
                    .get(kw)
                    .copied()
                    .unwrap_or(support_pose)
            });
            let limited = if input.swing_target_planned {
                let ground_z = -self.params.sole.sole_z_in_foot_m;
                let p = raw.translation.vector;
                Iso3::from_parts(
                    na::Translation3::new(
                        p.x,
                        p.y,
                        p.z.clamp(ground_z, ground_z + self.params.step_limits.max_height_m),
                    ),
                    Quat::from_axis_angle(
                        &Vec3::z_axis(),
                        crate::spatial::heading_rad(&raw.rotation),
                    ),
                )
            } else {
                limit_swing_target(
                    support,
                    &support_pose,
                    &raw,
                    &self.params.step_limits,
                    self.params.sole.sole_z_in_foot_m,
                )
            };
            if let Some(id) = self.task_foot.get(kw) {
                self.solver.set_target(*id, FrameTarget::Pose(limited))?;
            }
            if let Some(w) = self.world_from_foot.get_mut(kw) {
                *w = limited;
            }
            swing_target = Some(limited);
        }
        self.solver
            .set_com_target(self.task_com, input.com_in_world)?;
        let torso = input.torso_orientation.unwrap_or_else(|| {
            let [l, r] = self.world_from_foot;
            let yaw = crate::spatial::mid_heading_rad(
                crate::spatial::heading_rad(&l.rotation),
                crate::spatial::heading_rad(&r.rotation),
            );
            Quat::from_axis_angle(&Vec3::z_axis(), yaw)
        });
        self.solver
            .set_target(self.task_torso, FrameTarget::Orientation(torso))?;
        let base = self.base();
        let steps = self.params.clik_steps_per_tick;
        let step_dt = dt_s / steps as f64;
        for _ in 0..steps {
            self.solver.step(model, &mut self.q, &base, step_dt)?;
        }
        model.forward_kinematics(&self.q, &base, &mut self.scratch)?;
        let com = model.center_of_mass(&mut self.scratch)?;
        let world_from_torso = self.scratch.world_from_frame(self.torso)?;
        let swing_reached = match swing_foot(self.stance) {
            Some(f) => {
                let frame = self.feet.get(f.index()).copied();
                frame
                    .map(|fr| self.scratch.world_from_frame(fr))
                    .transpose()?
            }
            None => None,
        };
        Ok(WholeBodyOutput {
            stance: self.stance,
            world_from_foot: self.world_from_foot,
            swing_target,
            com_in_world: com,
            com_error_m: (input.com_in_world - com).norm(),
            world_from_torso,
            swing_reached,
        })
    }

    /// Measured CoM (world) from measured joint positions and the IMU torso angles: kinematic
    /// CoM with the current base foot fixed, rotated about `pivot_xy` on the ground by the
    /// difference between the measured torso tilt (`[roll, pitch]`) and the kinematic one.
    ///
    /// # Errors
    /// Kinematics errors (lengths).
    pub fn measured_com_in_world(
        &mut self,
        model: &RobotModel,
        q_measured: &JointVec,
        torso_angles_rad: [f64; 2],
        pivot_xy: Vec2,
    ) -> Result<Vec3, WholeBodyError> {
        let base = self.base();
        model.forward_kinematics(q_measured, &base, &mut self.scratch)?;
        let com = model.center_of_mass(&mut self.scratch)?;
        let kin = self.scratch.world_from_frame(self.torso)?.rotation;
        let (_, _, yaw) = kin.euler_angles();
        let measured = Quat::from_euler_angles(torso_angles_rad[0], torso_angles_rad[1], yaw);
        let err = measured * kin.inverse();
        let pivot = Vec3::new(pivot_xy.x, pivot_xy.y, 0.0);
        Ok(pivot + err * (com - pivot))
    }

    /// `world_from_frame` of `frame` for the joint configuration `q` (the controller's base
    /// foot at its world pose).
    ///
    /// # Errors
    /// [`WholeBodyError::Kinematics`] for a wrong-length `q` or an unknown frame.
    pub fn world_from_frame(
        &mut self,
        model: &RobotModel,
        q: &JointVec,
        frame: FrameId,
    ) -> Result<Iso3, WholeBodyError> {
        let base = self.base();
        model.forward_kinematics(q, &base, &mut self.scratch)?;
        Ok(self.scratch.world_from_frame(frame)?)
    }

    /// Gives the measured joint positions (model order): a swinging foot then lands where the
    /// measured kinematics put it relative to the support foot, not where it was commanded
    /// (they differ when the swing foot lagged or touched down early). Copies, no allocation.
    ///
    /// # Errors
    /// [`WholeBodyError::Kinematics`] for a wrong-length vector.
    pub fn set_measured(&mut self, q_measured: &JointVec) -> Result<(), WholeBodyError> {
        for i in 0..self.q_measured.len() {
            if let Some(v) = q_measured.get(i) {
                self.q_measured.set(i, v)?;
            }
        }
        self.has_measured = true;
        Ok(())
    }

    /// The torso frame id.
    pub fn torso_frame(&self) -> FrameId {
        self.torso
    }

    /// The foot (ankle) frame ids `[left, right]`.
    pub fn foot_frames(&self) -> [FrameId; 2] {
        self.feet
    }

    /// Forward kinematics of the joint positions the last [`WholeBodyController::step`]
    /// returned, placed on the controller's base foot (valid until the next call that
    /// computes kinematics).
    pub fn last_kinematics(&self) -> &KinematicsScratch {
        &self.scratch
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::LOLA_JOINT_NAMES;

    fn stand(model: &RobotModel) -> JointVec {
        let pose = crate::robot::nao_stand_pose();
        let mut q = JointVec::zeros(model);
        for (name, v) in LOLA_JOINT_NAMES.iter().zip(pose) {
            q.set_by_name(model, name, v).unwrap();
        }
        q
    }

    #[test]
    fn swing_target_is_limited() {
        let l = StepLimits::default();
        let support = Iso3::translation(0.0, -0.05, 0.045);
        // Left foot 0.2 m ahead, 0.3 m out, 0.1 m up, turned 1 rad out.
        let target = Iso3::from_parts(
            na::Translation3::new(0.2, 0.25, 0.145),
            Quat::from_euler_angles(0.3, 0.2, 1.0),
        );
        let t = limit_swing_target(Foot::Right, &support, &target, &l, -0.045);
        let p = t.translation.vector;
        assert!((p.x - l.max_forward_m).abs() < 1e-12, "{p}");
        assert!((p.y - (-0.05 + 0.16)).abs() < 1e-12, "{p}");
        assert!((p.z - (0.045 + 0.04)).abs() < 1e-12, "{p}");
        let (r, pi, y) = t.rotation.euler_angles();
        assert!(r.abs() < 1e-12 && pi.abs() < 1e-12 && (y - l.max_turn_out_rad).abs() < 1e-12);
        // Crossing the feet is refused: minimum width; below the ground clamps to the ground.
        let cross = Iso3::translation(-0.2, -0.2, 0.0);
        let t = limit_swing_target(Foot::Right, &support, &cross, &l, -0.045);
        let p = t.translation.vector;
        assert!(
            (p.x + l.max_backward_m).abs() < 1e-12
                && (p.y - 0.04).abs() < 1e-12
                && (p.z - 0.045).abs() < 1e-12
        );
        // Right foot swinging: turned inward (positive yaw for the right foot) is limited.
        let support = Iso3::translation(0.0, 0.05, 0.045);
        let target = Iso3::from_parts(
            na::Translation3::new(0.0, -0.05, 0.045),
            Quat::from_axis_angle(&Vec3::z_axis(), 0.4),
        );
        let t = limit_swing_target(Foot::Left, &support, &target, &l, -0.045);
        assert!((t.rotation.euler_angles().2 - 0.1).abs() < 1e-12);
    }

    #[test]
    fn com_moves_with_feet_fixed_and_arms_specified() {
        let model = RobotModel::nao_v50().unwrap();
        let q0 = stand(&model);
        let left = Iso3::translation(0.0, 0.05, 0.04511);
        let mut wb =
            WholeBodyController::nao(&model, WholeBodyParams::default(), &q0, &left).unwrap();
        let feet0 = *wb.world_from_foot();
        let mut scratch = KinematicsScratch::new(&model);
        model
            .forward_kinematics(&q0, &Base::new(wb.feet[0], left), &mut scratch)
            .unwrap();
        let c0 = model.center_of_mass(&mut scratch).unwrap();
        // Arms forward (specified), CoM 2 cm towards the left foot and 1 cm forward.
        let mut arms = q0.clone();
        arms.set_by_name(&model, "LShoulderPitch", 0.3).unwrap();
        arms.set_by_name(&model, "RShoulderPitch", 0.3).unwrap();
        let target = c0 + Vec3::new(0.01, 0.02, 0.0);
        let mut out = None;
        for _ in 0..100 {
            out = Some(
                wb.step(
                    &model,
                    &WholeBodyInput {
                        stance: Stance::DS,
                        com_in_world: target,
                        swing_target: None,
                        swing_target_planned: false,
                        torso_orientation: None,
                        specified_rad: Some(&arms),
                    },
                    0.01,
                )
                .unwrap(),
            );
        }
        let out = out.unwrap();
        assert!(out.com_error_m < 2e-3, "CoM error {}", out.com_error_m);
        // Arms took the specified values; feet stayed where they were.
        let i = model.joint_index("LShoulderPitch").unwrap();
        assert_eq!(wb.q().get(i), Some(0.3));
        model
            .forward_kinematics(wb.q(), &Base::new(wb.feet[0], left), &mut scratch)
            .unwrap();
        let r = scratch.world_from_frame(wb.feet[1]).unwrap();
        assert!((r.translation.vector - feet0[1].translation.vector).norm() < 1e-3);
        assert!(r.rotation.angle_to(&feet0[1].rotation) < 1e-2);
    }

    #[test]
    fn a_planned_swing_point_is_only_made_flat_and_kept_above_the_ground() {
        let model = RobotModel::nao_v50().unwrap();
        let q0 = stand(&model);
        let left = Iso3::translation(0.0, 0.05, 0.04511);
        // A point 9 cm behind the support ankle (the start of a swing after a long step,
        // outside the step limits), tilted and below the ground: x, y kept, flat, z on the
        // ground. The same point as a mapped human target is clamped to the limits.
        let tilted = Quat::from_euler_angles(0.2, 0.1, 0.05);
        let behind = Iso3::from_parts(na::Translation3::new(-0.09, -0.05, 0.03), tilted);
        let heading = crate::spatial::heading_rad(&tilted);
        let back = StepLimits::default().max_backward_m;
        for (planned, expect_x) in [(true, -0.09), (false, -back)] {
            let mut wb =
                WholeBodyController::nao(&model, WholeBodyParams::default(), &q0, &left).unwrap();
            let out = wb
                .step(
                    &model,
                    &WholeBodyInput {
                        stance: Stance::LS,
                        com_in_world: Vec3::new(0.02, 0.05, 0.26),
                        swing_target: Some(behind),
                        swing_target_planned: planned,
                        torso_orientation: None,
                        specified_rad: None,
                    },
                    0.01,
                )
                .unwrap();
            let t = out.swing_target.unwrap();
            assert!((t.translation.x - expect_x).abs() < 1e-9, "{planned}: {t}");
            assert!((t.translation.z - 0.04511).abs() < 1e-9, "{planned}: {t}");
            let (r, p, y) = t.rotation.euler_angles();
            assert!(r.abs() < 1e-9 && p.abs() < 1e-9, "{planned}: {r} {p}");
            assert!(
                (y - heading).abs() < 1e-9,
                "{planned}: yaw {y} vs {heading}"
            );
        }
    }

    #[test]
    fn swing_foot_steps_at_most_the_limit() {
        let model = RobotModel::nao_v50().unwrap();
        let q0 = stand(&model);
        let left = Iso3::translation(0.0, 0.05, 0.04511);
        let mut wb =
            WholeBodyController::nao(&model, WholeBodyParams::default(), &q0, &left).unwrap();
        let feet0 = *wb.world_from_foot();
        let mut scratch = KinematicsScratch::new(&model);
        model
            .forward_kinematics(&q0, &Base::new(wb.feet[0], left), &mut scratch)
            .unwrap();
        let c0 = model.center_of_mass(&mut scratch).unwrap();
        // Shift the CoM over the left foot, then lift the right foot towards a far target.
        let over_left = Vec3::new(feet0[0].translation.x + 0.02, feet0[0].translation.y, c0.z);
        let far = Iso3::translation(0.3, -0.05, 0.06);
        for k in 0..200 {
            let stance = if k < 60 { Stance::DS } else { Stance::LS };
            wb.step(
                &model,
                &WholeBodyInput {
                    stance,
                    com_in_world: over_left,
                    swing_target: Some(far),
                    swing_target_planned: false,
                    torso_orientation: None,
                    specified_rad: None,
                },
                0.01,
            )
            .unwrap();
        }
        model
            .forward_kinematics(wb.q(), &Base::new(wb.feet[0], feet0[0]), &mut scratch)
            .unwrap();
        let r = scratch
            .world_from_frame(wb.feet[1])
            .unwrap()
            .translation
            .vector;
        let dx = r.x - feet0[0].translation.x;
        let limit = StepLimits::default().max_forward_m;
        assert!(dx <= limit + 1e-3 && dx > limit - 0.02, "step {dx}");
        assert!(r.z > 0.04511 + 0.01, "lift {}", r.z);
    }

    /// Runs a step in place (weight onto the left foot, the right foot lifted and turned
    /// 0.01 rad) with the robot facing `heading_rad`: the solved torso's tilt (rad) and its
    /// heading relative to `heading_rad` of every tick, and the right foot at the end.
    fn step_in_place_facing(model: &RobotModel, heading_rad: f64) -> (Vec<[f64; 2]>, Iso3) {
        let q0 = stand(model);
        let left = Iso3::from_parts(
            na::Translation3::new(0.0, 0.05, 0.04511),
            Quat::from_axis_angle(&Vec3::z_axis(), heading_rad),
        );
        let mut wb =
            WholeBodyController::nao(model, WholeBodyParams::default(), &q0, &left).unwrap();
        let feet0 = *wb.world_from_foot();
        let mut scratch = KinematicsScratch::new(model);
        model
            .forward_kinematics(&q0, &Base::new(wb.feet[0], left), &mut scratch)
            .unwrap();
        let c0 = model.center_of_mass(&mut scratch).unwrap();
        let over_left = Vec3::new(feet0[0].translation.x, feet0[0].translation.y, c0.z);
        let turned = Iso3::from_parts(
            na::Translation3::from(feet0[1].translation.vector + Vec3::new(0.0, 0.0, 0.02)),
            Quat::from_axis_angle(&Vec3::z_axis(), 0.01) * feet0[1].rotation,
        );
        let mut torso = Vec::new();
        for k in 0..160 {
            let stance = if k < 60 { Stance::DS } else { Stance::LS };
            let out = wb
                .step(
                    model,
                    &WholeBodyInput {
                        stance,
                        com_in_world: over_left,
                        swing_target: Some(turned),
                        swing_target_planned: false,
                        torso_orientation: None,
                        specified_rad: None,
                    },
                    0.01,
                )
                .unwrap();
            let r = out.world_from_torso.rotation;
            let up = r * Vec3::z();
            let tilt = up.z.clamp(-1.0, 1.0).acos();
            let yaw = crate::spatial::wrap_angle_rad(crate::spatial::heading_rad(&r) - heading_rad);
            torso.push([tilt, yaw]);
        }
        (torso, wb.world_from_foot()[1])
    }

    /// A robot that has turned round, its feet either side of the ±π heading, keeps its
    /// torso as it does facing another way. (The torso's heading was the plain mean of the
    /// feet's: with the feet at +3.14 and -3.14 rad it was 0, half a turn away, and the
    /// solver pitched the torso over within 0.2 s; the demo fell after about ten minutes of
    /// walking, when its slow turn reached that heading.)
    #[test]
    fn a_robot_facing_the_other_way_keeps_its_torso_as_facing_any_way() {
        let model = RobotModel::nao_v50().unwrap();
        let (reference, _) = step_in_place_facing(&model, 0.3);
        let (round, right) = step_in_place_facing(&model, std::f64::consts::PI - 0.004);
        assert!(
            crate::spatial::heading_rad(&right.rotation) < 0.0,
            "the right foot's heading wrapped past +π"
        );
        for (k, (a, b)) in reference.iter().zip(&round).enumerate() {
            assert!(
                (a[0] - b[0]).abs() < 0.01 && (a[1] - b[1]).abs() < 0.01,
                "tick {k}: torso tilt and heading {b:?} facing round, {a:?} facing 0.3 rad"
            );
        }
    }
}
