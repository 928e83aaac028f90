//! The balanced imitation controller: one control tick from a human frame and a robot state to
//! a joint command. It is the balance stage of the runtime pipeline
//! ([`crate::runtime::Pipeline`]), on every robot behind [`crate::robot::RobotInterface`]
//! (the simulated NAO, LoLA, the mock).
//!
//! Per tick: measured robot (joint angles, FSR centre of pressure, foot loads, IMU) → human
//! stance estimation → stance-phase ZMP/CoM planner (preview control; predicted stance changes
//! from the caller: none, the HMM predictor or the clip's own future) → CoM-ZMP feedback
//! (source paper eq. 10) → swing-foot target → PSEM whole-body step → command.
//!
//! Motion mapping used here (a plain, documented one; the upper body takes the pipeline's
//! mapped head and arm joints, [`ImitationController::set_upper_body_rad`], or holds the
//! stand pose):
//! * the human is scaled by `k = robot torso height / human pelvis height` (first frame);
//! * horizontal quantities are mapped *relative to the feet*: the CoM target is the robot's
//!   supporting feet's midpoint plus `k` times the human pelvis offset from the human
//!   supporting feet's midpoint, rotated by the human's initial heading; its height is the
//!   robot's initial CoM height plus `k` times the pelvis height change (squats), limited
//!   to `[-com_max_drop_m, com_max_rise_m]` (the stand pose is near straight legs);
//! * the swing foot follows a timed trajectory ([`crate::balance::swing`]): from its lift-off
//!   pose to a foothold limited to NAO's steps, landing at the planner's touchdown (or the
//!   predicted one; hovering at the apex while none is known), 2 cm clearance; the foothold is
//!   the human touchdown mapped relative to the support foot (direct mode: the delayed human
//!   feet hold it) or, with prediction, the human step at lift-off mirrored ahead of the
//!   support foot (a foot lifting `d` behind lands `d` ahead), yaw from the last human double
//!   support; the planner gets the footholds so a landing does not move the previewed ZMP; a
//!   swing foot carrying `touchdown_load_fraction` of the weight in its second half has
//!   landed early.
//!
//! Conventions: world Z up; the world is fixed by the pose of the robot's left ankle given at
//! construction (the simulator's ground truth, or a flat-foot estimate on a real robot); robot
//! foot poses are the controller's own (commanded) `world_from_foot` of the ankle frames; joint
//! commands in the LoLA order. [`ImitationController::tick`] does not allocate.

use crate::balance::compliance::{ComplianceCompensator, ComplianceParams};
use crate::balance::feedback::{ComZmpFeedback, FeedbackError, FeedbackInput};
use crate::balance::planner::{
    LiftEvent, PlannerError, PlannerInput, PlannerOutput, StanceChange, StancePlanner,
};
use crate::balance::support::{SoleGeometry, SupportPolygon};
use crate::balance::swing::{Swing, SwingParams};
use crate::balance::wholebody::{
    limit_swing_target, WholeBodyController, WholeBodyError, WholeBodyInput, WholeBodyParams,
};
use crate::balance::{single_support, support_foot, swing_foot, BalanceParams, Foot, Stance};
use crate::kinematics::{JointVec, KinematicsError, RobotModel};
use crate::mocap::skeleton::{HumanFrame, Segment, Side};
use crate::mocap::stance::{StanceEstimator, StanceParams};
use crate::robot::{RobotCommand, RobotState, LOLA_JOINT_NAMES, STANDARD_GRAVITY_MPS2};
use crate::spatial::{heading_rad, wrap_angle_rad, Iso3, Quat, Vec2, Vec3};
use nalgebra as na;

/// Errors of the imitation controller.
#[derive(Debug, thiserror::Error)]
pub enum ImitationError {
    /// Planner.
    #[error(transparent)]
    Planner(#[from] PlannerError),
    /// Feedback.
    #[error(transparent)]
    Feedback(#[from] FeedbackError),
    /// Whole body.
    #[error(transparent)]
    WholeBody(#[from] WholeBodyError),
    /// Kinematics.
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
    /// Compliance compensation.
    #[error(transparent)]
    Compliance(#[from] crate::balance::compliance::ComplianceError),
    /// A parameter is out of range.
    #[error("imitation parameter {name} = {value} is out of range")]
    InvalidParameter {
        /// Field name.
        name: &'static str,
        /// Value.
        value: f64,
    },
}

/// Parameters of the balanced imitation controller (unknown fields are errors, missing ones
/// take the defaults): the balance stage's shared parts (planner, preview, feedback, sole),
/// the stance estimator, the control period, and the controller's own [`ControllerParams`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImitationParams {
    /// Balance (preview, planner, feedback, filter, sole, FSR layout).
    pub balance: BalanceParams,
    /// Stance estimator.
    pub stance: StanceParams,
    /// Control period (s).
    pub dt_s: f64,
    /// Whole body, swing, footholds, contact thresholds and compliance.
    pub controller: ControllerParams,
}

impl Default for ImitationParams {
    fn default() -> Self {
        Self {
            balance: BalanceParams::default(),
            stance: StanceParams::default(),
            dt_s: 0.01,
            controller: ControllerParams::default(),
        }
    }
}

impl ImitationParams {
    /// Check ranges (fractions and times positive, the CoM height offset within the drop
    /// limit, the swing's own ranges).
    ///
    /// # Errors
    /// [`ImitationError::InvalidParameter`] naming the field.
    pub fn validate(&self) -> Result<(), ImitationError> {
        let c = &self.controller;
        for (name, value) in [
            ("contact_fraction", c.contact_fraction),
            ("dt_s", self.dt_s),
            ("lift_max_load_fraction", c.lift_max_load_fraction),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(ImitationError::InvalidParameter { name, value });
            }
        }
        for (name, value) in [
            ("com_max_rise_m", c.com_max_rise_m),
            ("com_max_drop_m", c.com_max_drop_m),
            ("unload_lift_m", c.unload_lift_m),
            ("lift_wait_max_s", c.lift_wait_max_s),
            ("touchdown_load_fraction", c.touchdown_load_fraction),
            ("capture_point_filter_s", c.capture_point_filter_s),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ImitationError::InvalidParameter { name, value });
            }
        }
        let offset = c.com_height_offset_m;
        if !(offset.is_finite() && offset.abs() <= c.com_max_drop_m.max(0.0)) {
            return Err(ImitationError::InvalidParameter {
                name: "com_height_offset_m",
                value: offset,
            });
        }
        c.swing.validate().map_err(
            |crate::balance::swing::SwingError::InvalidParameter { name, value }| {
                ImitationError::InvalidParameter { name, value }
            },
        )?;
        Ok(())
    }
}

/// The controller's own parameters (the runtime parameters' `[controller]` table): whole-body
/// solver, timed swing, footholds, the foot-contact thresholds and servo compliance.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerParams {
    /// Whole-body controller.
    pub wholebody: WholeBodyParams,
    /// A robot foot is in contact when its FSRs carry more than this fraction of the weight.
    pub contact_fraction: f64,
    /// The swing foot stays on the ground until its sole carries less than this fraction of
    /// the weight, so the robot never lifts a foot it still stands on (measured by the FSRs).
    pub lift_max_load_fraction: f64,
    /// The timed swing (clearance, nominal and shortest duration).
    pub swing: SwingParams,
    /// Largest rise of the CoM height target above the stand pose's (m). NAO's stand pose
    /// bends the knees by 0.8 rad, only about 2 cm short of straight legs: a human pelvis
    /// rising by a few centimetres while walking would otherwise straighten the robot's
    /// knees into their limit, where the whole-body solver loses the leg's DoF (measured on
    /// CMU 07_01: knees at the -5.3 degree limit, torso rolled 8-20 degrees, a fall).
    pub com_max_rise_m: f64,
    /// Largest drop of the CoM height target below the stand pose's (m, squats). NAO's knee
    /// and ankle pitch limits stop the simulated robot's CoM about 7 cm below the stand
    /// pose; asking for 10 cm saturated the legs at the bottom of the built squat clip, the
    /// CoM task failed and the robot tipped over (measured); 6 cm keeps a margin.
    pub com_max_drop_m: f64,
    /// The CoM height target is the stand pose's moved by this much (m; negative: lower), plus
    /// the human's height change (at most `com_max_drop_m` in magnitude). Default −0.01 m. Why
    /// this default: `docs/tuning.md`, "Defaults".
    pub com_height_offset_m: f64,
    /// While the swing foot still carries more than `lift_max_load_fraction` of the weight
    /// its target is its ground pose raised by this much (m), so the servos unload it.
    /// Default 0: 4 mm lets the built single-leg clip lift its foot (it then falls after
    /// 1 s on one leg) but made CMU 07_01 and 07_03 fall.
    pub unload_lift_m: f64,
    /// Give the planner the footstep plan: the foothold of the coming or current swing (direct
    /// mode: the delayed human touchdown; with prediction: the human step at lift-off mirrored
    /// ahead of the support foot), limited to NAO's steps. The timed swing lands on it, so a
    /// landing does not move the previewed ZMP. Why this default: `docs/tuning.md`, "Defaults".
    pub plan_footholds: bool,
    /// Longest wait for the swing foot's load to drop below `lift_max_load_fraction` before it
    /// lifts anyway (s): two position-controlled legs press against each other, and a foot
    /// holding 30 % of the weight with the CoM over the other one would never lift. Default 0.
    /// Why this default: `docs/tuning.md`, "Defaults".
    pub lift_wait_max_s: f64,
    /// In its second half a swing foot carrying more than this fraction of the weight has
    /// touched down (early): the swing ends there.
    pub touchdown_load_fraction: f64,
    /// Time constant of the first-order filter on the measured CoM velocity of the measured
    /// capture point given to the planner (s).
    pub capture_point_filter_s: f64,
    /// Servo compliance compensation: every command is offset by the deflection its servo
    /// will have under the joint's static load (weights and measured FSR forces).
    pub compliance: ComplianceParams,
}

impl Default for ControllerParams {
    fn default() -> Self {
        Self {
            wholebody: WholeBodyParams::default(),
            contact_fraction: 0.05,
            lift_max_load_fraction: 0.15,
            swing: SwingParams::default(),
            com_max_rise_m: 0.005,
            com_max_drop_m: 0.06,
            com_height_offset_m: -0.01,
            unload_lift_m: 0.0,
            plan_footholds: true,
            lift_wait_max_s: 0.0,
            touchdown_load_fraction: 0.1,
            capture_point_filter_s: 0.03,
            compliance: ComplianceParams::default(),
        }
    }
}

/// What one tick saw and decided (for reports, rerun logging and the workbench).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImitationTelemetry {
    /// Controller time (s).
    pub t_s: f64,
    /// Human stance (estimated this tick).
    pub human_stance: Stance,
    /// Stance the planner gives the robot.
    pub robot_stance: Stance,
    /// Stance measured from the robot's foot loads (`None`: no foot loaded).
    pub measured_stance: Option<Stance>,
    /// Force on each foot (N), `[left, right]`.
    pub foot_force_n: [f64; 2],
    /// Desired ZMP (preview output).
    pub zmp_desired_in_world: Vec2,
    /// Reference ZMP (planner step input).
    pub zmp_reference_in_world: Vec2,
    /// Measured ZMP (FSR centre of pressure), when the feet carry load.
    pub zmp_measured_in_world: Option<Vec2>,
    /// Desired CoM.
    pub com_desired_in_world: Vec3,
    /// CoM commanded to the whole-body controller (after feedback).
    pub com_command_in_world: Vec3,
    /// CoM estimated from the measured joints and IMU.
    pub com_measured_in_world: Vec3,
    /// Swing-foot target after the step limits (if a foot swings).
    pub swing_target: Option<Iso3>,
    /// Robot feet (ankle frames), `[left, right]`.
    pub world_from_foot: [Iso3; 2],
    /// Margin of the measured ZMP to the measured support polygon (m, positive inside): the
    /// centre of pressure of the feet in contact (each carrying more than `contact_fraction`
    /// of the weight) to their polygon.
    pub zmp_margin_m: Option<f64>,
    /// The robot's next planned lift, `(time, foot)`.
    pub next_lift: Option<(f64, Foot)>,
    /// CoM of the commanded joint positions (the whole-body solution).
    pub com_solved_in_world: Vec3,
    /// Torso pose of the commanded joint positions.
    pub world_from_torso_solved: Iso3,
    /// Swing-foot pose the commanded joint positions reach.
    pub swing_solved: Option<Iso3>,
    /// Set on the tick the planner lifts a robot foot (human lift time, delay).
    pub lift: Option<LiftEvent>,
}

/// Model joint index of each LoLA joint.
type LolaIndex = [usize; LOLA_JOINT_NAMES.len()];

fn index_lola_joints(model: &RobotModel) -> Result<LolaIndex, KinematicsError> {
    let mut index = [0usize; LOLA_JOINT_NAMES.len()];
    for (slot, name) in index.iter_mut().zip(LOLA_JOINT_NAMES) {
        *slot = model.joint_index(name)?;
    }
    Ok(index)
}

/// What the swing-foot mapping needs of one human frame (kept for the delayed reference).
#[derive(Debug, Clone, Copy)]
struct HumanFeet {
    centre: [Option<Vec3>; 2],
    yaw_rad: [Option<f64>; 2],
    lift_m: [f64; 2],
    stance: Stance,
}

impl Default for HumanFeet {
    fn default() -> Self {
        Self {
            centre: [None; 2],
            yaw_rad: [None; 2],
            lift_m: [0.0; 2],
            stance: Stance::DS,
        }
    }
}

/// The robot pose (ankle frame, on the ground) of the human swing foot `kw` mapped relative
/// to the human support foot `ks`, placed relative to the robot support foot
/// `support_pose`, before the step limits; `None` without both human feet.
fn mapped_foot(
    map: &Mapping,
    human: &HumanFeet,
    ks: usize,
    kw: usize,
    support_pose: &Iso3,
    ground_z_m: f64,
) -> Option<Iso3> {
    let s = human.centre.get(ks).copied().flatten()?;
    let w = human.centre.get(kw).copied().flatten()?;
    let d = (map.heading_inv * (w - s)) * map.scale;
    let lift = human.lift_m.get(kw).copied().unwrap_or(0.0);
    let yaw_rel = match (
        human.yaw_rad.get(kw).copied().flatten(),
        human.yaw_rad.get(ks).copied().flatten(),
    ) {
        (Some(a), Some(c)) => wrap_angle_rad(a - c),
        _ => 0.0,
    };
    let support_yaw = heading_rad(&support_pose.rotation);
    let p = support_pose.translation.vector
        + Quat::from_axis_angle(&Vec3::z_axis(), support_yaw) * Vec3::new(d.x, d.y, 0.0);
    Some(Iso3::from_parts(
        na::Translation3::new(p.x, p.y, ground_z_m + map.scale * lift),
        Quat::from_axis_angle(&Vec3::z_axis(), support_yaw + yaw_rel),
    ))
}

impl HumanFeet {
    fn of(frame: &HumanFrame) -> Self {
        let sides = [Side::Left, Side::Right];
        Self {
            centre: sides.map(|s| foot_centre(frame, s)),
            yaw_rad: sides.map(|s| foot_yaw(frame, s)),
            lift_m: sides.map(|s| {
                frame
                    .foot(s)
                    .map(|f| f.min_height_m())
                    .unwrap_or(0.0)
                    .max(0.0)
            }),
            stance: Stance::DS,
        }
    }
}

/// Human → robot scaling, fixed on the first usable human frame.
#[derive(Debug, Clone, Copy)]
struct Mapping {
    scale: f64,
    heading_inv: Quat,
    pelvis_z0: f64,
}

/// What a tick measured of the robot ([`ImitationController::measure`]).
#[derive(Debug, Clone, Copy)]
struct Measured {
    /// Each foot's total force (N).
    foot_n: [f64; 2],
    /// The measured foot poses.
    feet: [Iso3; 2],
    /// IMU torso roll and pitch (rad).
    torso_angles: [f64; 2],
    /// Measured centre of pressure (world XY, m).
    zmp: Option<Vec2>,
    /// Which feet carry load.
    loaded: [bool; 2],
    /// Stance from the foot loads (none: no foot loaded).
    stance: Option<Stance>,
    /// The margin of the loaded feet's own centre of pressure in their polygon (m).
    zmp_margin_m: Option<f64>,
}

/// The per-tick balanced imitation controller (see the module docs).
#[derive(Debug)]
pub struct ImitationController {
    params: ImitationParams,
    index: LolaIndex,
    wb: WholeBodyController,
    compliance: ComplianceCompensator,
    planner: StancePlanner,
    feedback: ComZmpFeedback,
    estimator: StanceEstimator,
    mapping: Option<Mapping>,
    robot_com0: Vec3,
    robot_torso_z0: f64,
    weight_n: f64,
    q_meas: JointVec,
    /// Upper-body (specified) joints from the caller's motion mapping, model order.
    upper_body_rad: JointVec,
    upper_body_set: bool,
    feet_history: Vec<HumanFeet>,
    feet_head: usize,
    /// The timed swing in progress (or landed, until the next lift).
    swing: Option<Swing>,
    /// Robot lift delay of the swing in progress (s).
    swing_delay_s: f64,
    /// When the swing foot started waiting to unload (s).
    unload_wait_since_s: Option<f64>,
    /// Deadline of a landing the planner's touchdown came before (s).
    landing_deadline_s: Option<f64>,
    /// The human feet when the human last lifted each foot (`[left, right]`).
    human_at_lift: [Option<HumanFeet>; 2],
    /// The human feet in the last double-support frame (both flat: their yaws are sound).
    human_last_ds: Option<HumanFeet>,
    last_human_stance: Stance,
    /// Measured CoM of the last tick (m) and its filtered velocity (m/s).
    com_meas_last: Option<Vec2>,
    com_vel_meas_m_s: Vec2,
    /// Measured capture point of the last tick (for the planner's lift condition).
    capture_point_meas: Option<Vec2>,
    c_cmd: Option<Vec2>,
    command: RobotCommand,
    telemetry: ImitationTelemetry,
}

/// The feedback's standing gains apply in double support with no step planned and the
/// desired CoM slower than this (m/s): a walk that ends keeps the walking gains until the
/// CoM has settled (switching at the last step's touchdown made CMU 07_04 fall there with
/// the HMM predictor).
const STANDING_MAX_COM_SPEED_M_S: f64 = 0.01;

/// The share of the weight each foot (`[left, right]`) carries by the plan: the single
/// support's foot, or in double support where the desired ZMP lies on the segment between
/// the sole centres.
fn planned_load_share(plan: &PlannerOutput, sole: &SoleGeometry, feet: &[Iso3; 2]) -> [f64; 2] {
    match plan.robot_stance {
        Stance::LS => [1.0, 0.0],
        Stance::RS => [0.0, 1.0],
        Stance::DS => {
            let l = sole.centre_in_world(Foot::Left, &feet[0]);
            let r = sole.centre_in_world(Foot::Right, &feet[1]);
            let d = r - l;
            let len2 = d.norm_squared();
            let t = if len2 > 1e-12 {
                ((plan.zmp_in_world - l).dot(&d) / len2).clamp(0.0, 1.0)
            } else {
                0.5
            };
            [1.0 - t, t]
        }
    }
}

fn foot_centre(frame: &HumanFrame, side: Side) -> Option<Vec3> {
    frame.foot(side).map(|f| f.centre_in_world())
}

fn foot_yaw(frame: &HumanFrame, side: Side) -> Option<f64> {
    let f = frame.foot(side)?;
    let d = f.toe_in_world - f.heel_in_world;
    (d.x.hypot(d.y) > 1e-6).then(|| d.y.atan2(d.x))
}

impl ImitationController {
    /// A controller for `model` standing in the joint configuration `stand_lola` (LoLA order)
    /// with its left ankle at `world_from_left_ankle` and total mass `mass_kg`.
    ///
    /// # Errors
    /// [`ImitationError`] for invalid parameters or a model without NAO's frames.
    pub fn new(
        model: &RobotModel,
        params: &ImitationParams,
        stand_lola: &[f64; LOLA_JOINT_NAMES.len()],
        world_from_left_ankle: &Iso3,
    ) -> Result<Self, ImitationError> {
        params.validate()?;
        let index = index_lola_joints(model)?;
        let mut q0 = JointVec::zeros(model);
        for (k, &i) in index.iter().enumerate() {
            q0.set(i, stand_lola.get(k).copied().unwrap_or(0.0))?;
        }
        let mut wb = WholeBodyController::nao(
            model,
            params.controller.wholebody,
            &q0,
            world_from_left_ankle,
        )?;
        let feet = *wb.world_from_foot();
        let mid = 0.5 * (feet[0].translation.vector + feet[1].translation.vector);
        let robot_com0 =
            wb.measured_com_in_world(model, &q0, [0.0, 0.0], Vec2::new(mid.x, mid.y))?;
        let torso = wb.torso_frame();
        let robot_torso_z0 = wb.world_from_frame(model, &q0, torso)?.translation.vector.z;
        // One settle step so the controller's own state starts at the stand pose.
        wb.step(
            model,
            &WholeBodyInput {
                stance: Stance::DS,
                com_in_world: robot_com0,
                swing_target: None,
                swing_target_planned: false,
                torso_orientation: None,
                specified_rad: None,
            },
            params.dt_s,
        )?;
        let b = &params.balance;
        let mut planner = StancePlanner::new(&b.preview, &b.planner, &b.sole)?;
        planner.start_at(robot_com0);
        let feedback = ComZmpFeedback::new(
            &b.feedback,
            &b.zmp_filter,
            params.dt_s,
            b.preview.com_height_m,
            STANDARD_GRAVITY_MPS2,
        )?;
        let mass_kg = model.total_mass_kg();
        let c2 = Vec2::new(robot_com0.x, robot_com0.y);
        let compliance =
            ComplianceCompensator::new(model, params.controller.compliance, wb.foot_frames())?;
        Ok(Self {
            params: *params,
            index,
            compliance,
            planner,
            feedback,
            estimator: StanceEstimator::new(params.stance),
            mapping: None,
            robot_com0,
            robot_torso_z0,
            weight_n: mass_kg * STANDARD_GRAVITY_MPS2,
            q_meas: q0.clone(),
            upper_body_rad: q0.clone(),
            upper_body_set: false,
            feet_history: vec![
                HumanFeet::default();
                ((b.preview.preview_s / params.dt_s).round() as usize).max(1) + 1
            ],
            feet_head: 0,
            swing: None,
            swing_delay_s: 0.0,
            unload_wait_since_s: None,
            landing_deadline_s: None,
            human_at_lift: [None; 2],
            human_last_ds: None,
            last_human_stance: Stance::DS,
            com_meas_last: None,
            com_vel_meas_m_s: Vec2::zeros(),
            capture_point_meas: None,
            c_cmd: None,
            command: RobotCommand {
                position_rad: *stand_lola,
                stiffness: [1.0; LOLA_JOINT_NAMES.len()],
                ..RobotCommand::default()
            },
            telemetry: ImitationTelemetry {
                t_s: 0.0,
                human_stance: Stance::DS,
                robot_stance: Stance::DS,
                measured_stance: Some(Stance::DS),
                foot_force_n: [0.0; 2],
                zmp_desired_in_world: c2,
                zmp_reference_in_world: c2,
                zmp_measured_in_world: None,
                com_desired_in_world: robot_com0,
                com_command_in_world: robot_com0,
                com_measured_in_world: robot_com0,
                swing_target: None,
                world_from_foot: feet,
                zmp_margin_m: None,
                next_lift: None,
                com_solved_in_world: robot_com0,
                world_from_torso_solved: Iso3::identity(),
                swing_solved: None,
                lift: None,
            },
            wb,
        })
    }

    /// Parameters in use.
    pub fn params(&self) -> &ImitationParams {
        &self.params
    }

    /// The last tick's telemetry.
    pub fn telemetry(&self) -> &ImitationTelemetry {
        &self.telemetry
    }

    /// The last command.
    pub fn command(&self) -> &RobotCommand {
        &self.command
    }

    /// Upper-body joint positions (model order; only the whole-body controller's specified,
    /// non-leg joints are read) for the following ticks, e.g. the retargeted human arms and
    /// head; `None` holds the stand pose. Does not allocate.
    ///
    /// # Errors
    /// [`ImitationError::Kinematics`] when `q` is not the model's length.
    pub fn set_upper_body_rad(&mut self, q: Option<&JointVec>) -> Result<(), ImitationError> {
        match q {
            Some(q) => {
                if q.len() != self.upper_body_rad.len() {
                    return Err(ImitationError::Kinematics(
                        KinematicsError::LengthMismatch {
                            what: "upper-body joint vector",
                            expected: self.upper_body_rad.len(),
                            got: q.len(),
                        },
                    ));
                }
                self.upper_body_rad
                    .as_mut_slice()
                    .copy_from_slice(q.as_slice());
                self.upper_body_set = true;
            }
            None => self.upper_body_set = false,
        }
        Ok(())
    }

    /// Live tuning from a parameter snapshot: the CoM-ZMP feedback gains and ZMP filter, and
    /// the controller's per-tick thresholds and swing (contact and lift fractions, CoM
    /// height limits, swing timing). The whole-body solver, the compliance model, the
    /// planner and the preview gains keep the values they were built with (read when the
    /// stage is built).
    ///
    /// # Errors
    /// [`ImitationError`] for a snapshot out of range or unstable gains; unchanged then.
    pub fn set_tuning(&mut self, params: &ImitationParams) -> Result<(), ImitationError> {
        params.validate()?;
        self.feedback
            .set_tuning(&params.balance.feedback, &params.balance.zmp_filter)?;
        let built = self.params.controller;
        self.params.balance.feedback = params.balance.feedback;
        self.params.balance.zmp_filter = params.balance.zmp_filter;
        self.params.controller = ControllerParams {
            wholebody: built.wholebody,
            compliance: built.compliance,
            ..params.controller
        };
        Ok(())
    }

    /// Asks for the reference delayed by the preview length (direct mode) or the live one
    /// (predict and reproduce modes); the planner makes the switch at the robot's next double
    /// support ([`StancePlanner::request_delayed_reference`]) and the human-feet history of
    /// the delayed footholds restarts from the feet of that tick.
    pub fn request_delayed_reference(&mut self, delayed: bool) {
        self.planner.request_delayed_reference(delayed);
    }

    /// Whether the planner runs on the delayed reference now.
    pub fn delayed_reference(&self) -> bool {
        self.planner.delayed_reference()
    }

    /// The whole-body controller (its joint state and feet).
    pub fn wholebody(&self) -> &WholeBodyController {
        &self.wb
    }

    /// Where `foot` lands at the end of its coming or current swing, limited to NAO's steps:
    /// in direct mode the delayed human touchdown (the history holds it); otherwise, or when
    /// the history has none, the human step at lift-off (or now, before the human lifts)
    /// mirrored ahead of the support foot: a foot that lifts `d` behind lands `d` ahead.
    fn foothold_estimate(
        &self,
        map: &Mapping,
        feet: &[Iso3; 2],
        foot: Foot,
        now_feet: &HumanFeet,
    ) -> Option<Iso3> {
        let kw = foot.index();
        let ks = 1 - kw;
        let support_pose = *feet.get(ks)?;
        let limits = &self.params.controller.wholebody.step_limits;
        let sole_z = self.params.controller.wholebody.sole.sole_z_in_foot_m;
        let delayed = self.planner.delayed_reference();
        if delayed {
            if let Some(hold) = self.footholds(map, feet).get(kw).copied().flatten() {
                return Some(hold);
            }
        }
        let mut human = if delayed {
            let n = self.feet_history.len().max(1);
            self.feet_history
                .get((self.feet_head + 1) % n)
                .copied()
                .unwrap_or(*now_feet)
        } else if swing_foot(now_feet.stance) == Some(foot) {
            self.human_at_lift
                .get(kw)
                .copied()
                .flatten()
                .unwrap_or(*now_feet)
        } else {
            *now_feet
        };
        human.lift_m = [0.0; 2];
        // Yaw from the last double support: a foot at toe-off has its heel up and its
        // heel-toe yaw is noise.
        if let Some(ds) = self.human_last_ds {
            human.yaw_rad = ds.yaw_rad;
        }
        let ground = -self.params.balance.sole.sole_z_in_foot_m;
        let mapped = mapped_foot(map, &human, ks, kw, &support_pose, ground)?;
        let yaw = heading_rad(&support_pose.rotation);
        let r = Quat::from_axis_angle(&Vec3::z_axis(), yaw);
        let mut rel = r.inverse() * (mapped.translation.vector - support_pose.translation.vector);
        rel.x = -rel.x;
        let p = support_pose.translation.vector + r * rel;
        let target = Iso3::from_parts(na::Translation3::new(p.x, p.y, ground), mapped.rotation);
        Some(limit_swing_target(
            foot.other(),
            &support_pose,
            &target,
            limits,
            sole_z,
        ))
    }

    /// The footstep plan in direct mode: for each foot, where it lands at the end of its
    /// current swing (or its next one within the human history, which is the robot's next
    /// `preview_s`): the human foot at its touchdown mapped relative to the other foot,
    /// limited to NAO's steps (the swing target the robot will follow then). `None` when the
    /// history holds no touchdown of that foot.
    fn footholds(&self, map: &Mapping, feet: &[Iso3; 2]) -> [Option<Iso3>; 2] {
        let n = self.feet_history.len().max(1);
        let ground = -self.params.balance.sole.sole_z_in_foot_m;
        let mut out = [None; 2];
        for (kw, foot) in [Foot::Left, Foot::Right].into_iter().enumerate() {
            let ks = 1 - kw;
            let mut swinging = swing_foot(self.telemetry.robot_stance) == Some(foot);
            for i in 0..n {
                let Some(h) = self.feet_history.get((self.feet_head + 1 + i) % n) else {
                    break;
                };
                if swing_foot(h.stance) == Some(foot) {
                    swinging = true;
                } else if swinging {
                    let Some(support_pose) = feet.get(ks) else {
                        break;
                    };
                    let mut landing = *h;
                    landing.lift_m = [0.0; 2];
                    if let (Some(target), Some(slot)) = (
                        mapped_foot(map, &landing, ks, kw, support_pose, ground),
                        out.get_mut(kw),
                    ) {
                        *slot = Some(limit_swing_target(
                            foot.other(),
                            support_pose,
                            &target,
                            &self.params.controller.wholebody.step_limits,
                            self.params.controller.wholebody.sole.sole_z_in_foot_m,
                        ));
                    }
                    break;
                }
            }
        }
        out
    }

    /// One control tick at controller time `t_s`: `frame` is the human now, `predicted` the
    /// stance changes expected within the preview horizon (empty without prediction),
    /// `state` the robot's latest state. Returns the command to send.
    ///
    /// # Errors
    /// [`ImitationError`] when a component fails (kinematics, planner, whole body).
    pub fn tick(
        &mut self,
        model: &RobotModel,
        t_s: f64,
        frame: &HumanFrame,
        predicted: &[StanceChange],
        state: &RobotState,
    ) -> Result<&RobotCommand, ImitationError> {
        let dt = self.params.dt_s;
        let b = self.params.balance;
        let m = self.measure(state)?;
        let feet = m.feet;
        // --- human ---
        let human_stance = self.estimator.update(frame).stance;
        let map = self.human_mapping(frame);
        let com_target = self.com_target(frame, &map, human_stance, &feet);
        let now_feet = self.track_human_feet(frame, human_stance, t_s);
        let footholds = self.planned_footholds(&map, &feet, &now_feet);
        let landing_pending = self.swing.is_some_and(|sw| !sw.landed());
        let delayed_before = self.planner.delayed_reference();
        let plan: PlannerOutput = self.planner.update(&PlannerInput {
            t_s,
            human_stance,
            com_target_in_world: com_target,
            world_from_left_foot: feet[0],
            world_from_right_foot: feet[1],
            predicted_changes: predicted,
            footholds,
            landing_pending,
            capture_point_measured_in_world: self.capture_point_meas,
            support_loaded: Some(m.loaded),
        })?;
        if self.planner.delayed_reference() != delayed_before {
            // The reference switched: the delayed footholds start from the feet now.
            self.feet_history.iter_mut().for_each(|h| *h = now_feet);
        }
        let (cmd, c_meas) = self.feedback_step(model, &plan, &m)?;
        self.start_swing(&plan, &map, &feet, &now_feet, t_s);
        let (wb_stance, swing_target) = self.swing_step(&plan, &m, predicted, t_s);
        let com_command = Vec3::new(cmd.x, cmd.y, plan.com_in_world.z);
        let out = self.wb.step(
            model,
            &WholeBodyInput {
                stance: wb_stance,
                com_in_world: com_command,
                swing_target,
                swing_target_planned: true,
                torso_orientation: None,
                specified_rad: self.upper_body_set.then_some(&self.upper_body_rad),
            },
            dt,
        )?;
        // Off by default (see `ComplianceParams::enabled`): then no torques are computed.
        if self.compliance.params().enabled {
            self.compliance.update(
                model,
                self.wb.last_kinematics(),
                planned_load_share(&plan, &b.sole, &out.world_from_foot),
                plan.com_acc_m_s2,
                dt,
            )?;
        }
        let q = self.wb.q();
        for (k, &i) in self.index.iter().enumerate() {
            if let (Some(c), Some(v)) = (self.command.position_rad.get_mut(k), q.get(i)) {
                *c = v + self.compliance.offset_of(i);
            }
        }
        self.telemetry = ImitationTelemetry {
            t_s,
            human_stance,
            robot_stance: plan.robot_stance,
            measured_stance: m.stance,
            foot_force_n: m.foot_n,
            zmp_desired_in_world: plan.zmp_in_world,
            zmp_reference_in_world: plan.zmp_ref_in_world,
            zmp_measured_in_world: m.zmp,
            com_desired_in_world: plan.com_in_world,
            com_command_in_world: com_command,
            com_measured_in_world: c_meas,
            swing_target: out.swing_target,
            world_from_foot: out.world_from_foot,
            zmp_margin_m: m.zmp_margin_m,
            next_lift: plan.next_lift,
            com_solved_in_world: out.com_in_world,
            world_from_torso_solved: out.world_from_torso,
            swing_solved: out.swing_reached,
            lift: plan.lift,
        };
        Ok(&self.command)
    }

    /// The measured robot of a tick: joints into the whole-body model, foot loads, the
    /// measured stance, centre of pressure and its margin.
    fn measure(&mut self, state: &RobotState) -> Result<Measured, ImitationError> {
        let b = self.params.balance;
        for (k, &i) in self.index.iter().enumerate() {
            self.q_meas
                .set(i, state.joints.position_rad.get(k).copied().unwrap_or(0.0))?;
        }
        let fsr_n = state.fsr.as_array().map(|kg| kg * STANDARD_GRAVITY_MPS2);
        let foot_n = [
            state.fsr.left.total_kg() * STANDARD_GRAVITY_MPS2,
            state.fsr.right.total_kg() * STANDARD_GRAVITY_MPS2,
        ];
        self.wb.set_measured(&self.q_meas)?;
        let torso_angles = state.imu.torso_angles_rad;
        let feet = *self.wb.world_from_foot();
        let zmp = b
            .fsr
            .centre_of_pressure_in_world(&fsr_n, &feet[0], &feet[1])
            .ok();
        let loaded = foot_n.map(|f| f > self.params.controller.contact_fraction * self.weight_n);
        let measured_stance = match loaded {
            [true, true] => Some(Stance::DS),
            [true, false] => Some(Stance::LS),
            [false, true] => Some(Stance::RS),
            [false, false] => None,
        };
        // The margin is that of the feet in contact: their own centre of pressure to their
        // support polygon (a lifting foot's last newtons, under `contact_fraction`, would pull
        // the all-sensor centre of pressure between the feet, outside the polygon of the foot
        // that supports). In double support that is the all-sensor one.
        let zmp_support = if loaded == [true, true] {
            zmp
        } else {
            let mut fsr_support_n = fsr_n;
            for (i, f) in fsr_support_n.iter_mut().enumerate() {
                if !loaded.get(i / 4).copied().unwrap_or(false) {
                    *f = 0.0;
                }
            }
            b.fsr
                .centre_of_pressure_in_world(&fsr_support_n, &feet[0], &feet[1])
                .ok()
        };
        let zmp_margin_m = match (measured_stance, zmp_support) {
            (Some(st), Some(p)) => SupportPolygon::of_stance(st, &b.sole, &feet[0], &feet[1])
                .ok()
                .map(|poly| poly.signed_distance_m(p)),
            _ => None,
        };
        Ok(Measured {
            foot_n,
            feet,
            torso_angles,
            zmp,
            loaded,
            stance: measured_stance,
            zmp_margin_m,
        })
    }

    /// The human-to-robot mapping, fixed at the first frame with a pelvis (scale from the
    /// pelvis height, heading of the first pose).
    fn human_mapping(&mut self, frame: &HumanFrame) -> Mapping {
        match self.mapping {
            Some(m) => m,
            None => {
                let m = match (frame.position(Segment::Pelvis), frame.pose(Segment::Pelvis)) {
                    (Some(p), Some(pose)) if p.z > 0.1 => Mapping {
                        scale: self.robot_torso_z0 / p.z,
                        heading_inv: Quat::from_axis_angle(
                            &Vec3::z_axis(),
                            -heading_rad(&pose.rotation),
                        ),
                        pelvis_z0: p.z,
                    },
                    (p, _) => Mapping {
                        scale: 0.3,
                        heading_inv: Quat::identity(),
                        pelvis_z0: p.map(|p| p.z).unwrap_or(1.0),
                    },
                };
                if frame.position(Segment::Pelvis).is_some() {
                    self.mapping = Some(m);
                }
                m
            }
        }
    }

    /// The CoM target of the robot: the human pelvis relative to the support foot (or the
    /// feet's middle), turned and scaled onto the robot's feet, its height from the pelvis's.
    fn com_target(
        &self,
        frame: &HumanFrame,
        map: &Mapping,
        human_stance: Stance,
        feet: &[Iso3; 2],
    ) -> Vec3 {
        let lf = foot_centre(frame, Side::Left);
        let rf = foot_centre(frame, Side::Right);
        let pelvis = frame.position(Segment::Pelvis);
        let (human_ref, robot_ref) = match (support_foot(human_stance), lf, rf) {
            (Some(Foot::Left), Some(l), _) => (l, feet[0].translation.vector),
            (Some(Foot::Right), _, Some(r)) => (r, feet[1].translation.vector),
            (_, Some(l), Some(r)) => (
                0.5 * (l + r),
                0.5 * (feet[0].translation.vector + feet[1].translation.vector),
            ),
            _ => (pelvis.unwrap_or_else(Vec3::zeros), self.robot_com0),
        };
        match pelvis {
            Some(p) => {
                let d = (map.heading_inv * (p - human_ref)) * map.scale;
                Vec3::new(
                    robot_ref.x + d.x,
                    robot_ref.y + d.y,
                    self.robot_com0.z
                        + self.params.controller.com_height_offset_m
                        + (map.scale * (p.z - map.pelvis_z0)).clamp(
                            -self.params.controller.com_max_drop_m,
                            self.params.controller.com_max_rise_m,
                        ),
                )
            }
            None => self.robot_com0,
        }
    }

    /// The human feet now, into the delayed history (the robot's future in direct mode), and
    /// at each human lift (the step the robot mirrors ahead with prediction).
    fn track_human_feet(
        &mut self,
        frame: &HumanFrame,
        human_stance: Stance,
        t_s: f64,
    ) -> HumanFeet {
        let dt = self.params.dt_s;
        let n_hist = self.feet_history.len().max(1);
        let mut now_feet = HumanFeet::of(frame);
        now_feet.stance = human_stance;
        if self.telemetry.t_s == 0.0 && t_s <= dt {
            self.feet_history.iter_mut().for_each(|h| *h = now_feet);
        }
        self.feet_head = (self.feet_head + 1) % n_hist;
        if let Some(h) = self.feet_history.get_mut(self.feet_head) {
            *h = now_feet;
        }
        // The human feet at each human lift: the step the robot mirrors ahead (prediction).
        if human_stance == Stance::DS {
            self.human_last_ds = Some(now_feet);
        }
        if human_stance != self.last_human_stance {
            if let Some(f) = swing_foot(human_stance) {
                if let Some(slot) = self.human_at_lift.get_mut(f.index()) {
                    *slot = Some(now_feet);
                }
            }
            self.last_human_stance = human_stance;
        }
        now_feet
    }

    /// The footholds the planner plans the ZMP with: the current swing's goal, or the coming
    /// step's estimate.
    fn planned_footholds(
        &self,
        map: &Mapping,
        feet: &[Iso3; 2],
        now_feet: &HumanFeet,
    ) -> [Option<Iso3>; 2] {
        let mut footholds = [None; 2];
        if self.params.controller.plan_footholds {
            let swinging = self.swing.filter(|sw| {
                swing_foot(self.telemetry.robot_stance) == Some(sw.foot()) || !sw.landed()
            });
            match (swinging, self.telemetry.next_lift) {
                (Some(sw), _) => {
                    if let Some(slot) = footholds.get_mut(sw.foot().index()) {
                        *slot = Some(*sw.goal());
                    }
                }
                (None, Some((_, support))) => {
                    let foot = support.other();
                    if let Some(slot) = footholds.get_mut(foot.index()) {
                        *slot = self.foothold_estimate(map, feet, foot, now_feet);
                    }
                }
                (None, None) => {}
            }
        }
        footholds
    }

    /// The CoM-ZMP feedback: the measured CoM (and the capture point for the next tick's
    /// lift condition) and the integrated CoM command; returns the command and the measured
    /// CoM.
    fn feedback_step(
        &mut self,
        model: &RobotModel,
        plan: &PlannerOutput,
        m: &Measured,
    ) -> Result<(Vec2, Vec3), ImitationError> {
        let dt = self.params.dt_s;
        let b = self.params.balance;
        let c_d = Vec2::new(plan.com_in_world.x, plan.com_in_world.y);
        let pivot = m.zmp.unwrap_or(c_d);
        let c_meas = self
            .wb
            .measured_com_in_world(model, &self.q_meas, m.torso_angles, pivot)?;
        // Measured capture point for the next tick's lift condition.
        let c_meas_xy = Vec2::new(c_meas.x, c_meas.y);
        if let Some(last) = self.com_meas_last {
            let v = (c_meas_xy - last) / dt;
            let alpha = dt / (self.params.controller.capture_point_filter_s + dt);
            self.com_vel_meas_m_s += (v - self.com_vel_meas_m_s) * alpha;
        }
        self.com_meas_last = Some(c_meas_xy);
        // ω of the planner's cart-table model (its gravity and current CoM height).
        let omega = (b.preview.gravity_m_s2 / plan.model_com_height_m.max(0.05)).sqrt();
        self.capture_point_meas = Some(c_meas_xy + self.com_vel_meas_m_s / omega);
        let fb = self.feedback.update(&FeedbackInput {
            com_vel_desired_m_s: Vec2::new(plan.com_vel_m_s.x, plan.com_vel_m_s.y),
            com_desired_in_world: c_d,
            zmp_desired_in_world: plan.zmp_in_world,
            com_measured_in_world: Vec2::new(c_meas.x, c_meas.y),
            zmp_measured_in_world: m.zmp,
            standing: plan.robot_stance == Stance::DS
                && plan.next_lift.is_none()
                && plan.com_vel_m_s.xy().norm() < STANDING_MAX_COM_SPEED_M_S,
        });
        let cmd = self.feedback.integrate_command(self.c_cmd, &fb, c_d);
        self.c_cmd = Some(cmd);
        Ok((cmd, c_meas))
    }

    /// A lift of this tick starts the timed swing of the other foot towards its foothold.
    fn start_swing(
        &mut self,
        plan: &PlannerOutput,
        map: &Mapping,
        feet: &[Iso3; 2],
        now_feet: &HumanFeet,
        t_s: f64,
    ) {
        let sp = self.params.controller.swing;
        if let Some(lift) = plan.lift {
            let foot = lift.support.other();
            let start = feet
                .get(foot.index())
                .copied()
                .unwrap_or_else(Iso3::identity);
            let goal = self
                .foothold_estimate(map, feet, foot, now_feet)
                .unwrap_or(start);
            self.swing = Some(
                Swing::new(foot, t_s, &start, &goal, sp.height_m)
                    .with_lift_off_exponent(sp.lift_off_exponent),
            );
            self.swing_delay_s = lift.delay_s.max(0.0);
            self.unload_wait_since_s = Some(t_s);
            self.landing_deadline_s = None;
        }
    }

    /// The swing in progress: unloading, early touchdown, or advanced towards its touchdown;
    /// returns the stance the whole-body solver holds and the swing foot's target.
    fn swing_step(
        &mut self,
        plan: &PlannerOutput,
        m: &Measured,
        predicted: &[StanceChange],
        t_s: f64,
    ) -> (Stance, Option<Iso3>) {
        let dt = self.params.dt_s;
        let sp = self.params.controller.swing;
        let mut wb_stance = plan.robot_stance;
        let mut swing_target = None;
        let active = self
            .swing
            .filter(|sw| !sw.landed() || swing_foot(plan.robot_stance) == Some(sw.foot()));
        match (active, self.swing.as_mut()) {
            (Some(_), Some(sw)) => {
                let foot = sw.foot();
                let kw = foot.index();
                wb_stance = single_support(foot.other());
                let loaded = m.foot_n.get(kw).copied().unwrap_or(0.0)
                    > self.params.controller.lift_max_load_fraction * self.weight_n;
                let may_wait = self
                    .unload_wait_since_s
                    .is_some_and(|t0| t_s - t0 < self.params.controller.lift_wait_max_s);
                let touching = m.foot_n.get(kw).copied().unwrap_or(0.0)
                    > self.params.controller.touchdown_load_fraction * self.weight_n;
                if sw.landed() {
                    // Down on its foothold (or early, on the ground): both feet support.
                    wb_stance = Stance::DS;
                } else if sw.phase() >= 0.5 && touching {
                    // Early touchdown (the robot leans, the ground came sooner): the foot
                    // stays where it touched and both feet support from now on.
                    sw.touch_down();
                    wb_stance = Stance::DS;
                } else if sw.phase() <= 0.0 && loaded && may_wait {
                    // Still carrying weight: hold it down (raised by `unload_lift_m`) and start
                    // the swing from here once it has unloaded.
                    let start = m.feet.get(kw).copied().unwrap_or_else(Iso3::identity);
                    *sw = Swing::new(foot, t_s, &start, sw.goal(), sp.height_m)
                        .with_lift_off_exponent(sp.lift_off_exponent);
                    let mut hold = start;
                    hold.translation.vector.z += self.params.controller.unload_lift_m;
                    swing_target = Some(hold);
                } else {
                    self.unload_wait_since_s = None;
                    let (phase_goal, at_s) = if swing_foot(plan.robot_stance) == Some(foot) {
                        let planned = plan.next_touchdown_s.or_else(|| {
                            predicted
                                .iter()
                                .find(|c| c.stance == Stance::DS && c.t_s > t_s)
                                .map(|c| c.t_s + self.swing_delay_s)
                        });
                        match planned {
                            Some(td) => (1.0, td.max(sw.started_s() + sp.min_duration_s)),
                            // Touchdown unknown (a long human single support): rise to the
                            // apex and hover there.
                            None => (0.5, sw.started_s() + 0.5 * sp.nominal_duration_s),
                        }
                    } else {
                        // The robot's touchdown came first: land within `late_landing_s`.
                        let deadline = *self
                            .landing_deadline_s
                            .get_or_insert(t_s + sp.late_landing_s);
                        (1.0, deadline)
                    };
                    swing_target = Some(sw.advance_to(phase_goal, at_s - t_s + dt, dt));
                }
            }
            _ => {
                self.swing = None;
                self.landing_deadline_s = None;
            }
        }
        (wb_stance, swing_target)
    }
}
