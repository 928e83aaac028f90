//! The per-tick imitation pipeline: one robot state (plus the latest mocap frame) in, one
//! safe robot command out.
//!
//! [`Pipeline::tick`] is a pure function of its inputs and its own state: everything it
//! reads is in [`TickInput`] (robot state with its timestamp, the new mocap frame if one
//! arrived, the frame's age on the local clock) and the parameter snapshot in force. So a
//! session that recorded the inputs and the parameter changes replays bit for bit.
//!
//! Stages: stance estimation (causal [`StanceEstimator`]) → recognition/prediction or
//! reproduction (by [`Mode`], below) → mapping (the CLIK [`Retargeter`], built on the first
//! mocap frame, which also calibrates the normaliser on that frame) → robot joint targets in
//! the LoLA order (stand pose + `imitation_gain` × retargeted offset) → balance stage (the
//! [`ImitationController`]: stance-phase ZMP/CoM planner with preview control, CoM-ZMP
//! feedback, timed swing, PSEM whole body; the mapping's head and arm targets are its
//! specified joints) → safety ([`SafetyLayer`]) → command. The balance stage runs in every
//! mode; `kinematic_only` (an expert option) sends the mapped pose without it.
//!
//! Modes are the three switches of the source paper ([`Mode`]; switched with
//! [`Pipeline::set_mode`] or a parameter snapshot whose `mode` is set, from the next tick,
//! without stopping the loop):
//! * `direct`: the retargeted human pose, balanced on the reference delayed by the preview
//!   length (the robot lags the human by it and shifts its ZMP before the delayed lift);
//! * `predict`: every new mocap frame also goes through the primitives [`Predictor`] (online
//!   recognition, phase, velocity factor, the predicted stance changes of the recognised
//!   primitive's timeline), reported in [`TickOutput::primitive`]; the predicted lifts and
//!   touchdowns within the preview horizon drive the planner on the live reference, so the
//!   robot moves its ZMP before the human lifts a foot. `prediction = "oracle"` takes the
//!   source's own future changes instead ([`TickInput::oracle`], for evaluation), `"none"`
//!   none. With `predict_lead_s > 0` a change due within that time already sets the support
//!   foot given to the mapping. The predictor is built once, after the first 10 mocap frames
//!   (their mean interval is the input rate it adapts its transitions to);
//! * `reproduce`: the learned primitive `reproduce_primitive` is played on the robot clock by a
//!   [`PrimitivePlayer`] (GMR mean over the cycle, turned into a human frame on the body of the
//!   latest mocap frame when the mode started) and mapped instead of the mocap frames, its
//!   own stance changes driving the planner; the mocap stream is then only needed for that
//!   first frame (its dropouts do not stop the reproduction).
//!
//! `predict` and `reproduce` need a primitive database ([`Pipeline::with_primitives`]);
//! without one they are refused with [`RuntimeError::ModeUnavailable`].
//!
//! Allocation: after the warm-up (retargeter construction and calibration on the first mocap
//! frame; the predictor after the tenth), a tick copies fixed-size arrays only; the stance
//! estimator, the predictor, the player, the CLIK step and the safety layer are
//! allocation-free by their modules' contracts (checked by a counting allocator in
//! `core/tests/runtime_alloc.rs`).
//!
//! Conventions: joints in the LoLA order ([`crate::robot::LOLA_JOINT_NAMES`]), radians,
//! seconds; `time_s` is the robot state's clock; predicted change times are on the mocap
//! frames' clock in predict mode and on the robot clock in reproduce mode.

use serde::{Deserialize, Serialize};

use super::params::{PredictionSource, RuntimeParams};
use super::reproduce::{state_at_phase, upcoming_changes, PrimitivePlayer};
use super::RuntimeError;
use crate::balance::planner::{LiftEvent, StanceChange};
use crate::balance::Foot;
use crate::imitation::ImitationController;
use crate::kinematics::{Base, JointVec, KinematicsScratch, RobotModel};
use crate::mocap::skeleton::{ClipMeta, HumanClip, HumanFrame};
use crate::mocap::stance::{Stance, StanceEstimator};
use crate::primitives::{
    PredictedChange, Predictor, PredictorOptions, PrimitiveDatabase, Recognition,
};
use crate::retarget::mapping::{Mapping, MappingFile};
use crate::retarget::normalise::Normaliser;
use crate::retarget::retargeter::{RetargetError, RetargetOptions, Retargeter};
use crate::robot::safety::{
    ControllerOutput, JointLimits, SafetyConfig, SafetyLayer, SafetyMode, SafetyStatus,
};
use crate::robot::{
    joint_index, JointArray, RobotCommand, RobotState, JOINT_COUNT, LOLA_JOINT_NAMES,
};
use crate::spatial::Iso3;

/// The source paper's three switches, all balanced (see the module docs).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// The retargeted human pose, balanced on the reference delayed by the preview length.
    #[default]
    Direct,
    /// The retargeted human pose, balanced with the predicted stance changes (needs a
    /// primitive database for the HMM predictor).
    Predict,
    /// A learned primitive reproduced by GMR, balanced with its own stance changes (needs a
    /// primitive database).
    Reproduce,
}

impl Mode {
    /// Parse `direct`, `predict` or `reproduce`.
    pub fn parse(text: &str) -> Result<Mode, RuntimeError> {
        match text {
            "direct" => Ok(Mode::Direct),
            "predict" => Ok(Mode::Predict),
            "reproduce" => Ok(Mode::Reproduce),
            _ => Err(RuntimeError::UnknownMode {
                mode: text.to_owned(),
            }),
        }
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Direct => "direct",
            Mode::Predict => "predict",
            Mode::Reproduce => "reproduce",
        }
    }
}

/// Everything one tick reads.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TickInput {
    /// Tick index from 0.
    pub tick: u64,
    /// The robot state answered by this tick (its `time_s` is the tick's clock).
    pub robot: RobotState,
    /// Whether `mocap` is a frame that arrived since the previous tick.
    pub mocap_new: bool,
    /// The latest mocap frame (meaningful once one arrived).
    pub mocap: HumanFrame,
    /// Age of the latest mocap frame on the local clock (s); infinite before the first.
    pub mocap_age_s: f64,
    /// The source's own coming stance changes (a recorded clip knows its future; a live
    /// stream has none): predict mode's oracle ([`PredictionSource::Oracle`]).
    pub oracle: ChangeList,
}

/// Up to [`TICK_CHANGES`] stance changes, soonest first, without allocation.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChangeList {
    count: usize,
    items: [PredictedChange; TICK_CHANGES],
}

impl ChangeList {
    /// No change.
    pub fn empty() -> Self {
        Self {
            count: 0,
            items: [PredictedChange {
                t_s: 0.0,
                ahead_s: 0.0,
                from: Stance::DS,
                to: Stance::DS,
            }; TICK_CHANGES],
        }
    }

    /// The changes held.
    pub fn as_slice(&self) -> &[PredictedChange] {
        self.items.get(..self.count).unwrap_or(&[])
    }

    /// Remove every change.
    pub fn clear(&mut self) {
        self.count = 0;
    }

    /// Append a change; `false` (and nothing kept) when full.
    pub fn push(&mut self, change: PredictedChange) -> bool {
        match self.items.get_mut(self.count) {
            Some(slot) => {
                *slot = change;
                self.count += 1;
                true
            }
            None => false,
        }
    }
}

impl TickInput {
    /// An input before any state or frame.
    pub fn empty() -> Self {
        Self {
            tick: 0,
            robot: RobotState::default(),
            mocap_new: false,
            mocap: HumanFrame::empty(0.0),
            mocap_age_s: f64::INFINITY,
            oracle: ChangeList::empty(),
        }
    }

    /// Copy a robot state in without allocating (identity strings are rewritten only when
    /// they change).
    pub fn set_robot(&mut self, state: &RobotState) {
        let dst = &mut self.robot;
        dst.cycle = state.cycle;
        dst.time_s = state.time_s;
        dst.joints.clone_from(&state.joints);
        dst.fsr = state.fsr;
        dst.imu = state.imu;
        dst.battery = state.battery;
        dst.sonar_m = state.sonar_m;
        dst.touch = state.touch;
        dst.identity.update_from(state.identity.as_array());
    }
}

/// Predicted stance changes kept per tick.
pub const TICK_CHANGES: usize = 8;

/// What the primitives stage said this tick (predict: the recognised primitive; reproduce:
/// the primitive played).
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PrimitiveStatus {
    /// Whether the fields below are meaningful (false in direct mode and before the first
    /// recognition).
    pub valid: bool,
    /// Index of the primitive in the database.
    pub primitive: usize,
    /// Its current HMM state (predict: online Viterbi; reproduce: by phase).
    pub state: usize,
    /// Phase (s of the learned cycle).
    pub phase_s: f64,
    /// Velocity factor (1 at the learned cadence).
    pub velocity_factor: f64,
    /// The primitive's stance now (predict: the observed one as the predictor saw it;
    /// reproduce: the reproduced one).
    pub stance: Stance,
    /// Valid entries of `changes`.
    pub change_count: usize,
    /// The next stance changes, in time order.
    pub changes: [PredictedChange; TICK_CHANGES],
    /// Frames the predictor rejected so far (no pelvis or foot, or no primitive fits).
    pub rejected_frames: u64,
    /// Predict: how well the recognised primitive explains the motion (reproduce: not
    /// measured, `uncalibrated`).
    #[serde(default)]
    pub recognition: Recognition,
}

impl PrimitiveStatus {
    /// Nothing known.
    pub fn empty() -> Self {
        Self {
            valid: false,
            primitive: 0,
            state: 0,
            phase_s: 0.0,
            velocity_factor: 1.0,
            stance: Stance::DS,
            change_count: 0,
            changes: [PredictedChange {
                t_s: 0.0,
                ahead_s: 0.0,
                from: Stance::DS,
                to: Stance::DS,
            }; TICK_CHANGES],
            rejected_frames: 0,
            recognition: Recognition::Filling,
        }
    }

    /// The valid predicted changes.
    pub fn changes(&self) -> &[PredictedChange] {
        self.changes.get(..self.change_count).unwrap_or(&[])
    }
}

/// Everything one tick decided.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TickOutput {
    /// Tick index.
    pub tick: u64,
    /// Robot state time (s).
    pub time_s: f64,
    /// The command sent.
    pub command: RobotCommand,
    /// Controller target before safety (rad, LoLA order).
    pub target_rad: JointArray,
    /// Human stance after this tick.
    pub stance: Stance,
    /// Per-foot human support (0 left).
    pub support: [bool; 2],
    /// Whether the controller's input counted as live.
    pub input_fresh: bool,
    /// Safety summary.
    pub safety: SafetyStatus,
    /// Retargeting failures so far.
    pub retarget_errors: u64,
    /// Mode in force this tick.
    pub mode: Mode,
    /// The primitives stage (predict and reproduce modes).
    pub primitive: PrimitiveStatus,
    /// The balance stage (every mode, unless `kinematic_only` is set).
    pub balance: BalanceStatus,
}

/// What the balance stage did in one tick (world frame of the balance controller: Z up,
/// fixed by the robot's left sole at the stand pose when the stage started).
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BalanceStatus {
    /// Whether the balance controller produced this tick's joint targets.
    pub active: bool,
    /// Robot stance the controller planned for.
    pub robot_stance: Stance,
    /// Desired ZMP (m).
    pub zmp_desired_in_world: [f64; 2],
    /// ZMP measured from the FSRs (centre of pressure), when a foot is loaded.
    pub zmp_measured_in_world: Option<[f64; 2]>,
    /// Desired CoM (m).
    pub com_desired_in_world: [f64; 3],
    /// CoM of the measured joint angles (m).
    pub com_measured_in_world: [f64; 3],
    /// Signed distance of the measured ZMP inside the measured support polygon (m).
    pub zmp_margin_m: Option<f64>,
    /// Predicted DS→SS changes handed to the planner this tick.
    pub predicted_lifts: u32,
    /// Predicted stance changes of any kind (lifts and touchdowns) handed to the planner.
    pub predicted_changes: u32,
    /// Whether the planner runs on the reference delayed by the preview length (direct mode,
    /// or predict mode without a prediction source).
    pub delayed_reference: bool,
    /// Set on the tick the planner lifts a robot foot: which support, the human lift it
    /// follows and its delay.
    pub lift: Option<LiftEvent>,
    /// The planner's next lift `(time s, support foot)`, when one is planned.
    pub next_lift: Option<(f64, Foot)>,
    /// Ticks the balance controller failed so far (its targets then fall back to the mapping).
    pub errors: u64,
    /// Predict mode has set the predictions aside: they contradicted the human's observed
    /// lifts, or no primitive explains the motion ([`super::trust`]), so the planner runs on
    /// the delayed reference for now.
    #[serde(default)]
    pub prediction_fallback: bool,
    /// Of that fall-back: no primitive explains the motion (the recognised one's recognition
    /// margin is below its floor, or its window is still filling).
    #[serde(default)]
    pub prediction_unrecognised: bool,
}

impl BalanceStatus {
    /// Nothing run.
    pub fn empty() -> Self {
        Self {
            active: false,
            robot_stance: Stance::DS,
            zmp_desired_in_world: [0.0; 2],
            zmp_measured_in_world: None,
            com_desired_in_world: [0.0; 3],
            com_measured_in_world: [0.0; 3],
            zmp_margin_m: None,
            predicted_lifts: 0,
            predicted_changes: 0,
            delayed_reference: true,
            lift: None,
            next_lift: None,
            errors: 0,
            prediction_fallback: false,
            prediction_unrecognised: false,
        }
    }
}

impl TickOutput {
    /// An output before any tick.
    pub fn empty() -> Self {
        Self {
            tick: 0,
            time_s: 0.0,
            command: RobotCommand::default(),
            target_rad: [0.0; JOINT_COUNT],
            stance: Stance::DS,
            support: [true; 2],
            input_fresh: false,
            safety: SafetyStatus {
                mode: SafetyMode::Tracking,
                power: crate::robot::safety::PowerPhase::Off,
                stiffness_scale: 0.0,
                dt_s: 0.0,
                fsr_valid: true,
                imu_valid: true,
                interventions: 0,
            },
            retarget_errors: 0,
            mode: Mode::Direct,
            primitive: PrimitiveStatus::empty(),
            balance: BalanceStatus::empty(),
        }
    }
}

/// Safety configuration for a model: position and velocity limits of each LoLA joint from
/// the model (a LoLA joint the model lacks is pinned at 0 rad), stand pose from
/// [`crate::robot::nao_stand_pose`] clamped into the limits (also used as the fallen pose).
pub fn safety_config_for(
    model: &RobotModel,
    params: &RuntimeParams,
) -> Result<SafetyConfig, RuntimeError> {
    let mut min = [0.0; JOINT_COUNT];
    let mut max = [0.0; JOINT_COUNT];
    let mut vel = [1.0; JOINT_COUNT];
    for (j, name) in LOLA_JOINT_NAMES.iter().enumerate() {
        if let Ok(i) = model.joint_index(name) {
            if let Some(l) = model.limits(i) {
                min[j] = l.position_min;
                max[j] = l.position_max;
                vel[j] = l.velocity_max;
            }
        }
    }
    let limits = JointLimits::new(min, max, vel).map_err(RuntimeError::Safety)?;
    let clamped = |mut pose: JointArray| {
        for (j, v) in pose.iter_mut().enumerate() {
            *v = limits.clamp_position(j, *v);
        }
        pose
    };
    let stand = clamped(crate::robot::nao_stand_pose());
    // The pose the layer blends to when the input is lost: the stand, or the real robot's
    // crouch.
    let dropout = match params.safety.dropout_pose {
        super::params::SafePose::Stand => stand,
        super::params::SafePose::Crouch => clamped(crate::robot::nao_crouch_pose()),
    };
    let mut config = SafetyConfig::new(limits, stand, stand);
    config.dropout_pose_rad = dropout;
    apply_safety_params(&mut config, params);
    config.validate().map_err(RuntimeError::Safety)?;
    Ok(config)
}

fn apply_safety_params(config: &mut SafetyConfig, params: &RuntimeParams) {
    let s = &params.safety;
    // The robot executes each command over one cycle, however long ago the last good state
    // came: a joint moves at most its velocity limit times one cycle per command (after
    // missed or malformed states, a longer step was a catch-up jump faster than the limit).
    // The balance period is the robot's cycle (checked before the first tick).
    config.max_dt_s = params.balance.preview.dt_s;
    config.max_stiffness = s.max_stiffness;
    config.stiffness_ramp_up_s = s.stiffness_ramp_up_s;
    config.stiffness_ramp_down_s = s.stiffness_ramp_down_s;
    config.dropout_hold_s = s.dropout_hold_s;
    config.dropout_blend_s = s.dropout_blend_s;
    config.recovery_blend_s = s.recovery_blend_s;
    config.stand_stiffness = s.stand_stiffness;
    config.fall_angle_threshold_rad = s.fall_angle_threshold_rad;
    config.fallen_stiffness = s.fallen_stiffness;
}

/// Mocap frames whose mean interval sets the predictor's input rate.
const RATE_FRAMES: u32 = 10;

/// Mean interval of the first mocap frames (the predictor's input rate).
#[derive(Copy, Clone, Debug, Default)]
struct RateEstimate {
    first_t_s: Option<f64>,
    last_t_s: f64,
    intervals: u32,
}

impl RateEstimate {
    fn observe(&mut self, t_s: f64) {
        match self.first_t_s {
            None => {
                self.first_t_s = Some(t_s);
                self.last_t_s = t_s;
            }
            Some(_) if self.intervals < RATE_FRAMES && t_s > self.last_t_s => {
                self.intervals += 1;
                self.last_t_s = t_s;
            }
            Some(_) => {}
        }
    }

    fn rate_hz(&self) -> Option<f64> {
        let first = self.first_t_s?;
        let span = self.last_t_s - first;
        (self.intervals >= RATE_FRAMES && span > 0.0).then(|| f64::from(self.intervals) / span)
    }
}

/// The per-tick pipeline (see the module docs).
#[derive(Debug)]
pub struct Pipeline {
    model: RobotModel,
    mapping: Mapping,
    params: RuntimeParams,
    mode: Mode,
    stance: StanceEstimator,
    retargeter: Option<Retargeter>,
    safety: SafetyLayer,
    /// Per LoLA joint: index in the model's joint vector.
    model_index: [Option<usize>; JOINT_COUNT],
    stand_rad: JointArray,
    last_mocap_t_s: Option<f64>,
    last_tick_time_s: Option<f64>,
    controller: ControllerOutput,
    retarget_errors: u64,
    last_retarget_ok: bool,
    emergency_stopped: bool,
    /// The chest button was held on the last tick (its press latches the emergency stop).
    chest_pressed: bool,
    primitives: Option<PrimitiveDatabase>,
    predictor: Option<Predictor>,
    predictor_failed: bool,
    rate: RateEstimate,
    player: PrimitivePlayer,
    status: PrimitiveStatus,
    /// The balance stage (built on the first mocap frame unless `kinematic_only` is set).
    balance: Option<ImitationController>,
    balance_failed: bool,
    balance_t0_s: Option<f64>,
    balance_changes: Vec<StanceChange>,
    prediction_check: super::trust::PredictionCheck,
    balance_status: BalanceStatus,
    /// The latest mocap frame (the balance stage reads it every tick).
    last_frame: HumanFrame,
    have_frame: bool,
    upper_q: JointVec,
}

/// An operator's request to the running loop (workbench robot panel, CLI key).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum OperatorRequest {
    /// Ramp stiffness up (ignored while an emergency stop is latched).
    StiffnessOn,
    /// Hold the pose and ramp stiffness down.
    StiffnessOff,
    /// Stiffness off, latched.
    EmergencyStop,
    /// Clear the emergency-stop latch (stiffness stays off).
    ClearEmergencyStop,
    /// Clear a latched fall.
    ResetFall,
}

impl Pipeline {
    /// The pipeline for the bundled NAO V5 with its shipped mapping.
    pub fn nao_v50(params: RuntimeParams, mode: Mode) -> Result<Self, RuntimeError> {
        Self::nao_v50_with(params, mode, None)
    }

    /// The bundled NAO V5 pipeline with an optional primitive database (needed by the predict
    /// and reproduce modes).
    pub fn nao_v50_with(
        params: RuntimeParams,
        mode: Mode,
        primitives: Option<PrimitiveDatabase>,
    ) -> Result<Self, RuntimeError> {
        let model = RobotModel::nao_v50().map_err(|e| RuntimeError::Setup {
            what: "robot model nao-v50",
            message: e.to_string(),
        })?;
        let mapping = MappingFile::nao()
            .and_then(|f| f.resolve(&model))
            .map_err(|e| RuntimeError::Setup {
                what: "NAO mapping",
                message: e.to_string(),
            })?;
        Self::with_primitives(model, mapping, params, mode, primitives)
    }

    /// A pipeline for any model and mapping, without primitives (direct mode only); the
    /// safety layer starts ramping stiffness up.
    pub fn new(
        model: RobotModel,
        mapping: Mapping,
        params: RuntimeParams,
        mode: Mode,
    ) -> Result<Self, RuntimeError> {
        Self::with_primitives(model, mapping, params, mode, None)
    }

    /// A pipeline for any model and mapping with an optional primitive database. The mode is
    /// `params.mode` if set, else `mode`.
    pub fn with_primitives(
        model: RobotModel,
        mapping: Mapping,
        params: RuntimeParams,
        mode: Mode,
        primitives: Option<PrimitiveDatabase>,
    ) -> Result<Self, RuntimeError> {
        params.validate()?;
        let mode = params.mode.unwrap_or(mode);
        check_mode(mode, primitives.as_ref(), &params)?;
        let mut safety =
            SafetyLayer::new(safety_config_for(&model, &params)?).map_err(RuntimeError::Safety)?;
        safety.start();
        let stand_rad = safety.config().stand_pose_rad;
        let upper_q = JointVec::zeros(&model);
        let mut model_index = [None; JOINT_COUNT];
        for (i, name) in model.joint_names().iter().enumerate() {
            if let Some(j) = joint_index(name) {
                if let Some(slot) = model_index.get_mut(j) {
                    *slot = Some(i);
                }
            }
        }
        Ok(Self {
            model,
            mapping,
            params,
            mode,
            stance: StanceEstimator::new(params.stance),
            retargeter: None,
            safety,
            model_index,
            stand_rad,
            last_mocap_t_s: None,
            last_tick_time_s: None,
            controller: ControllerOutput {
                position_rad: stand_rad,
                stiffness: [0.0; JOINT_COUNT],
                input_fresh: false,
            },
            retarget_errors: 0,
            last_retarget_ok: false,
            emergency_stopped: false,
            chest_pressed: false,
            primitives,
            predictor: None,
            predictor_failed: false,
            rate: RateEstimate::default(),
            player: PrimitivePlayer::new(),
            status: PrimitiveStatus::empty(),
            balance: None,
            balance_failed: false,
            balance_t0_s: None,
            balance_changes: Vec::with_capacity(TICK_CHANGES),
            prediction_check: super::trust::PredictionCheck::default(),
            balance_status: BalanceStatus::empty(),
            last_frame: HumanFrame::empty(0.0),
            have_frame: false,
            upper_q,
        })
    }

    /// Parameters in force.
    pub fn params(&self) -> &RuntimeParams {
        &self.params
    }

    /// Replace the parameters from the next tick on (does not allocate). A snapshot with
    /// `mode` set also switches the mode; a snapshot the pipeline cannot run is refused whole.
    pub fn set_params(&mut self, params: RuntimeParams) -> Result<(), RuntimeError> {
        params.validate()?;
        // The balance period is the robot's cycle, fixed for the run.
        let (dt_s, running_s) = (
            params.balance.preview.dt_s,
            self.params.balance.preview.dt_s,
        );
        if (dt_s - running_s).abs() > 1e-9 {
            return Err(RuntimeError::CycleMismatch {
                dt_s,
                robot_cycle_s: running_s,
            });
        }
        let mode = params.mode.unwrap_or(self.mode);
        check_mode(mode, self.primitives.as_ref(), &params)?;
        if let Some(b) = self.balance.as_mut() {
            b.set_tuning(&params.imitation())
                .map_err(|e| RuntimeError::Setup {
                    what: "balance stage tuning",
                    message: e.to_string(),
                })?;
        }
        let mut config = self.safety.config().clone();
        apply_safety_params(&mut config, &params);
        self.safety
            .set_config(config)
            .map_err(RuntimeError::Safety)?;
        if let Some(rt) = self.retargeter.as_mut() {
            rt.set_tuning(&params.retarget)
                .map_err(|e| RuntimeError::Setup {
                    what: "retarget tuning",
                    message: e.to_string(),
                })?;
        }
        self.stance.set_params(params.stance);
        if params.reproduce_primitive != self.params.reproduce_primitive {
            self.player.reset();
        }
        self.params = params;
        self.switch_mode(mode);
        Ok(())
    }

    /// Applies an operator request from the next tick on: stiffness on (the safety layer
    /// ramps it up), stiffness off (hold the pose, ramp down), or an emergency stop (as
    /// off, and latched: stiffness-on requests are ignored until [`Pipeline::clear_emergency_stop`]).
    pub fn operator_request(&mut self, request: OperatorRequest) {
        match request {
            OperatorRequest::StiffnessOn if !self.emergency_stopped => self.safety.start(),
            OperatorRequest::StiffnessOn => {}
            OperatorRequest::StiffnessOff => self.safety.stop(),
            OperatorRequest::EmergencyStop => {
                self.emergency_stopped = true;
                self.safety.stop();
            }
            OperatorRequest::ClearEmergencyStop => self.emergency_stopped = false,
            OperatorRequest::ResetFall => self.safety.reset_fall(),
        }
    }

    /// The robot was put back standing in the stand pose (a simulator's respawn): the
    /// balance stage is rebuilt from it on the next tick (its world, planner and whole-body
    /// state start anew) and the safety layer ramps stiffness up again. The mapping, the
    /// predictor and the mode go on.
    pub fn restart_after_respawn(&mut self) {
        self.restart_balance_stage();
        self.safety.reset_fall();
        if !self.emergency_stopped {
            self.safety.start();
        }
    }

    /// The robot link was connected again after it closed (LoLA restarted): the balance
    /// stage is rebuilt from the next state, and the safety layer starts over as at
    /// power-on: the next command holds the measured pose and stiffness ramps up from zero
    /// (unless an emergency stop is latched). The mapping, the predictor and the mode go on.
    pub fn restart_after_reconnect(&mut self) {
        self.restart_balance_stage();
        self.safety.restart_from_measured();
        if !self.emergency_stopped {
            self.safety.start();
        }
    }

    fn restart_balance_stage(&mut self) {
        self.balance = None;
        self.balance_failed = false;
        self.balance_t0_s = None;
        self.balance_status = BalanceStatus::empty();
        self.last_tick_time_s = None;
    }

    /// Whether an emergency stop is latched.
    pub fn is_emergency_stopped(&self) -> bool {
        self.emergency_stopped
    }

    /// Clears a latched emergency stop (stiffness stays off until a stiffness-on request).
    pub fn clear_emergency_stop(&mut self) {
        self.emergency_stopped = false;
    }

    /// Current joint positions of the retargeter (model order), once it is built.
    pub fn retargeted_joints(&self) -> Option<&[f64]> {
        self.retargeter.as_ref().map(|rt| rt.joints().as_slice())
    }

    /// Mode in force.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Switch mode (from the next tick).
    pub fn set_mode(&mut self, mode: Mode) -> Result<(), RuntimeError> {
        check_mode(mode, self.primitives.as_ref(), &self.params)?;
        self.switch_mode(mode);
        Ok(())
    }

    fn switch_mode(&mut self, mode: Mode) {
        if mode == self.mode {
            return;
        }
        if let Some(p) = self.predictor.as_mut() {
            p.reset();
        }
        self.player.reset();
        self.status.valid = false;
        self.status.change_count = 0;
        self.mode = mode;
    }

    /// The primitive database, if one was given.
    pub fn primitives(&self) -> Option<&PrimitiveDatabase> {
        self.primitives.as_ref()
    }

    /// The robot model.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// The safety layer (counters, event log).
    pub fn safety(&self) -> &SafetyLayer {
        &self.safety
    }

    /// A command for a cycle whose robot state was unusable: the safety layer's response to
    /// lost input (hold, then blend to the safe stand at the velocity limits) computed from
    /// `last_good`, the last valid state, with its clock advanced to `time_s`. The run loop
    /// answers a stream of bad states with it once the stream has stayed bad too long.
    pub fn safe_stand_tick(
        &mut self,
        last_good: &RobotState,
        time_s: f64,
        out: &mut crate::robot::RobotCommand,
    ) {
        let mut state = last_good.clone();
        state.time_s = time_s;
        self.controller.input_fresh = false;
        self.safety.apply(&state, &self.controller, out);
    }

    /// Stand pose of the safety layer (rad, LoLA order).
    pub fn stand_pose_rad(&self) -> &JointArray {
        &self.stand_rad
    }

    /// Whether the retargeter has been built (after the first mocap frame).
    pub fn is_tracking_ready(&self) -> bool {
        self.retargeter.is_some()
    }

    /// Whether the predictor has been built (predict mode, after the first mocap frames).
    pub fn is_predictor_ready(&self) -> bool {
        self.predictor.is_some()
    }

    fn build_retargeter(
        &mut self,
        frame: &HumanFrame,
        support: [bool; 2],
    ) -> Result<Retargeter, RetargetError> {
        let clip = HumanClip {
            meta: ClipMeta::in_metres("runtime", "first mocap frame", ""),
            rate_hz: 100.0,
            frames: vec![frame.clone()],
            contacts: None,
        };
        let normaliser = Normaliser::calibrate(&self.model, &self.mapping, &clip)?;
        let defaults = RetargetOptions::default();
        let options = RetargetOptions {
            iterations_per_frame: self.params.retarget_iterations,
            settle_steps: self.params.settle_steps,
            stance: self.params.stance,
            clik: self.params.retarget.clik_params(defaults.clik),
            ..defaults
        };
        let mut rt = Retargeter::new(
            self.model.clone(),
            self.mapping.clone(),
            normaliser,
            options,
            support,
        )?;
        rt.set_tuning(&self.params.retarget)?;
        rt.settle(frame, support, 0.01, self.params.settle_steps)?;
        Ok(rt)
    }

    /// Step (or, on the first frame, build) the retargeter; returns whether it succeeded.
    fn retarget(&mut self, frame: &HumanFrame, support: [bool; 2], dt_s: f64) -> bool {
        match self.retargeter.as_mut() {
            Some(rt) => rt.step(frame, support, dt_s).is_ok(),
            None => match self.build_retargeter(frame, support) {
                Ok(rt) => {
                    self.retargeter = Some(rt);
                    true
                }
                Err(error) => {
                    tracing::warn!(%error, "cannot build the retargeter on this frame");
                    false
                }
            },
        }
    }

    /// Predict mode, on a new mocap frame: build the predictor once the rate is known, step
    /// it and copy its output into the status.
    fn predict(&mut self, frame: &HumanFrame) {
        if self.predictor.is_none() && !self.predictor_failed {
            if let (Some(rate_hz), Some(db)) = (self.rate.rate_hz(), self.primitives.as_ref()) {
                match Predictor::new(db.clone(), rate_hz, PredictorOptions::default()) {
                    Ok(p) => self.predictor = Some(p),
                    Err(e) => {
                        tracing::warn!(error = %e, "cannot build the predictor");
                        self.predictor_failed = true;
                    }
                }
            }
        }
        let Some(predictor) = self.predictor.as_mut() else {
            return;
        };
        match predictor.step(frame) {
            Ok(p) => {
                let s = &mut self.status;
                s.valid = true;
                s.primitive = p.primitive;
                s.state = p.state;
                s.phase_s = p.phase_s;
                s.velocity_factor = p.velocity_factor;
                s.stance = p.stance;
                s.recognition = p.recognition;
                s.change_count = 0;
                for (slot, c) in s.changes.iter_mut().zip(&p.changes) {
                    *slot = *c;
                    s.change_count += 1;
                }
            }
            Err(_) => self.status.rejected_frames += 1,
        }
    }

    /// The support handed to the mapping in predict mode: the observed one, or the target of
    /// a predicted change due within `predict_lead_s`.
    fn anticipated_support(&self, observed: [bool; 2], frame_t_s: f64) -> [bool; 2] {
        let lead = self.params.predict_lead_s;
        if lead <= 0.0 || !self.status.valid {
            return observed;
        }
        match self.status.changes().first() {
            Some(c) if c.t_s - frame_t_s <= lead => c.to.support(),
            _ => observed,
        }
    }

    /// Reproduce mode, every tick: start the player on the latest mocap frame once the
    /// retargeter exists, advance it and map its frame. Returns whether the mapping ran.
    fn reproduce(&mut self, input: &TickInput, dt_s: f64) -> bool {
        if self.retargeter.is_none() {
            return false;
        }
        let index = self.params.reproduce_primitive;
        let speed = self.params.reproduce_speed;
        let Some(primitive) = self
            .primitives
            .as_ref()
            .and_then(|db| db.primitives().get(index))
        else {
            return false;
        };
        if !self.player.is_started() {
            if let Err(e) = self
                .player
                .start(primitive, &input.mocap, input.robot.time_s)
            {
                tracing::warn!(error = %e, "cannot start the reproduction on this frame");
                return false;
            }
        }
        if self
            .player
            .advance(primitive, input.robot.time_s, speed)
            .is_err()
        {
            return false;
        }
        let phase = self.player.phase_s();
        let stance = self.player.stance();
        let s = &mut self.status;
        s.valid = true;
        s.primitive = index;
        s.state = state_at_phase(primitive, phase);
        s.phase_s = phase;
        s.velocity_factor = speed;
        s.stance = stance;
        s.recognition = Recognition::Uncalibrated;
        s.change_count = upcoming_changes(
            &primitive.meta().stance_events,
            primitive.period_s(),
            phase,
            speed,
            input.robot.time_s,
            PredictorOptions::default().lookahead_s(),
            &mut s.changes,
        );
        let support = stance.support();
        let Some(rt) = self.retargeter.as_mut() else {
            return false;
        };
        rt.step(self.player.frame(), support, dt_s.max(1e-3))
            .is_ok()
    }

    fn update_targets(&mut self) {
        if let Some(rt) = self.retargeter.as_ref() {
            let q = rt.joints().as_slice();
            let g = self.params.imitation_gain;
            for (j, target) in self.controller.position_rad.iter_mut().enumerate() {
                let stand = self.stand_rad[j];
                *target = match self.model_index[j].and_then(|i| q.get(i)) {
                    Some(&qi) => stand + g * (qi - stand),
                    None => stand,
                };
            }
        }
    }

    /// One tick: see the module docs. Writes every field of `out`.
    pub fn tick(&mut self, input: &TickInput, out: &mut TickOutput) {
        // The chest button (LoLA's `Touch[0]`) is the robot's own emergency stop: a press
        // latches it as the workbench's does, from this tick on.
        let chest = input.robot.chest_button_pressed();
        if chest && !self.chest_pressed {
            self.operator_request(OperatorRequest::EmergencyStop);
        }
        self.chest_pressed = chest;
        let tick_dt_s = match self.last_tick_time_s {
            Some(prev) if input.robot.time_s > prev => input.robot.time_s - prev,
            _ => 0.0,
        };
        self.last_tick_time_s = Some(input.robot.time_s);
        let reproducing = self.mode == Mode::Reproduce && self.retargeter.is_some();
        if input.mocap_new {
            self.last_frame.clone_from(&input.mocap);
            self.have_frame = true;
            let sample = self.stance.update(&input.mocap);
            out.support = sample.support;
            self.rate.observe(input.mocap.t_s);
            let dt_s = match self.last_mocap_t_s {
                Some(prev) if input.mocap.t_s > prev => input.mocap.t_s - prev,
                _ => 0.01,
            };
            self.last_mocap_t_s = Some(input.mocap.t_s);
            let support = if self.mode == Mode::Predict {
                self.predict(&input.mocap);
                self.anticipated_support(sample.support, input.mocap.t_s)
            } else {
                sample.support
            };
            if !reproducing {
                let ok = self.retarget(&input.mocap, support, dt_s);
                if !ok {
                    self.retarget_errors += 1;
                }
                self.last_retarget_ok = ok;
                if ok {
                    self.update_targets();
                }
            }
        }
        let mapped = if self.mode == Mode::Reproduce {
            let ok = self.reproduce(input, tick_dt_s);
            if self.retargeter.is_some() && self.player.is_started() {
                if !ok {
                    self.retarget_errors += 1;
                }
                self.last_retarget_ok = ok;
                if ok {
                    self.update_targets();
                }
            }
            ok
        } else {
            self.retargeter.is_some()
                && self.last_retarget_ok
                && input.mocap_age_s <= self.params.input_timeout_s
        };
        // Live input: the mapping's targets when copying kinematically; otherwise the
        // balance stage's (a frame the retargeter cannot map, say a marker set without
        // arms, leaves the head and arms at their last targets while the legs balance).
        let fresh = if self.params.kinematic_only {
            self.balance_status.active = false;
            mapped
        } else {
            self.balance_tick(input);
            let balanced = self.balance_status.active;
            match self.mode {
                Mode::Reproduce => mapped && balanced,
                Mode::Direct | Mode::Predict => {
                    balanced && input.mocap_age_s <= self.params.input_timeout_s
                }
            }
        };
        self.controller.stiffness = [self.params.command_stiffness; JOINT_COUNT];
        self.controller.input_fresh = fresh;
        out.tick = input.tick;
        out.time_s = input.robot.time_s;
        out.target_rad = self.controller.position_rad;
        out.stance = self.stance.stance();
        out.input_fresh = self.controller.input_fresh;
        out.safety = self
            .safety
            .apply(&input.robot, &self.controller, &mut out.command);
        out.retarget_errors = self.retarget_errors;
        out.mode = self.mode;
        out.primitive = self.status;
        out.balance = self.balance_status;
    }

    /// Where this tick's predicted stance changes come from: none in direct mode, the
    /// parameter's source in predict mode, the primitive played in reproduce mode.
    pub fn prediction_source(&self) -> PredictionSource {
        match self.mode {
            Mode::Direct => PredictionSource::None,
            Mode::Predict => self.params.prediction,
            Mode::Reproduce => PredictionSource::Hmm,
        }
    }

    /// The balance stage: the imitation controller ([`ImitationController`]: stance-phase
    /// ZMP/CoM planning with preview control, CoM-ZMP feedback from the FSRs, PSEM whole-body
    /// step) turns the human frame and the measured robot state into the joint targets; the
    /// upper body (head, arms) keeps the mapping's targets as PSEM's specified joints. Built on
    /// the first tick with a frame (warm-up: it allocates then, never after).
    ///
    /// The modes are the paper's three switches: in *predict* mode the predicted stance
    /// changes (lifts and touchdowns, from the HMM predictor or the oracle) within the
    /// preview horizon go to the planner, which runs on the live reference, so the robot's
    /// ZMP moves over the new support foot before the human lifts; in *reproduce* mode the
    /// played primitive's own changes do the same; in *direct* mode (and predict mode with
    /// no source) the reference is delayed by the preview length and the ZMP shifts before
    /// the delayed lift. A switch between the live and the delayed reference takes effect
    /// at the robot's next double support ([`ImitationController::request_delayed_reference`]).
    /// A failure falls back to the mapping's targets and is counted.
    fn balance_tick(&mut self, input: &TickInput) {
        let reproducing = self.mode == Mode::Reproduce && self.player.is_started();
        if self.balance_failed || !(self.have_frame || reproducing) {
            self.balance_status.active = false;
            return;
        }
        if self.balance.is_none() {
            match self.build_balance() {
                Ok(b) => self.balance = Some(b),
                Err(e) => {
                    tracing::warn!(error = %e, "balance stage unavailable; mapping only");
                    self.balance_failed = true;
                    self.balance_status.active = false;
                    return;
                }
            }
        }
        let source = self.prediction_source();
        let Some(bal) = self.balance.as_mut() else {
            return;
        };
        let t0 = *self.balance_t0_s.get_or_insert(input.robot.time_s);
        let t_s = input.robot.time_s - t0;
        let preview_s = bal.params().balance.preview.preview_s;
        // The predictor's `ahead_s` count from the frame it saw (as old as the input's age;
        // in reproduce mode the player runs on this tick), the oracle's from this tick.
        let (changes, age_s): (&[PredictedChange], f64) = match source {
            PredictionSource::None => (&[], 0.0),
            PredictionSource::Hmm if self.status.valid && self.mode == Mode::Reproduce => {
                (self.status.changes(), 0.0)
            }
            PredictionSource::Hmm if self.status.valid => (
                self.status.changes(),
                input.mocap_age_s.clamp(0.0, preview_s),
            ),
            PredictionSource::Hmm => (&[], 0.0),
            PredictionSource::Oracle => (input.oracle.as_slice(), 0.0),
        };
        self.balance_changes.clear();
        let mut lifts = 0u32;
        for c in changes {
            let ahead_s = c.ahead_s - age_s;
            if c.from != c.to
                && ahead_s > 0.0
                && ahead_s <= preview_s
                && self.balance_changes.len() < self.balance_changes.capacity()
            {
                lifts += u32::from(c.from == Stance::DS);
                self.balance_changes.push(StanceChange {
                    t_s: t_s + ahead_s,
                    stance: c.to,
                });
            }
        }
        // Predictions are hints: while they contradict the human's observed lifts, or while
        // no primitive explains the motion, predict mode sets them aside and runs on the
        // delayed reference.
        let checked = self.mode == Mode::Predict && source != PredictionSource::None;
        let contradicted = checked
            && self.prediction_check.update(
                &self.params.prediction_check,
                t_s,
                &self.balance_changes,
                self.stance.stance(),
            );
        let unrecognised = checked
            && source == PredictionSource::Hmm
            && self.prediction_check.update_recognition(
                &self.params.prediction_check,
                t_s,
                self.status.recognition,
            );
        let fallback = contradicted || unrecognised;
        if fallback {
            self.balance_changes.clear();
            lifts = 0;
        }
        bal.request_delayed_reference(source == PredictionSource::None || fallback);
        for (j, index) in self.model_index.iter().enumerate() {
            if let Some(i) = *index {
                // the model's length was checked when `upper_q` was made
                let _ = self.upper_q.set(i, self.controller.position_rad[j]);
            }
        }
        let frame = if reproducing {
            self.player.frame()
        } else {
            &self.last_frame
        };
        let result = bal
            .set_upper_body_rad(Some(&self.upper_q))
            .and_then(|()| bal.tick(&self.model, t_s, frame, &self.balance_changes, &input.robot));
        match result {
            Ok(cmd) => {
                self.controller.position_rad = cmd.position_rad;
                let t = bal.telemetry();
                let b = &mut self.balance_status;
                b.active = true;
                b.robot_stance = t.robot_stance;
                b.zmp_desired_in_world = [t.zmp_desired_in_world.x, t.zmp_desired_in_world.y];
                b.zmp_measured_in_world = t.zmp_measured_in_world.map(|p| [p.x, p.y]);
                b.com_desired_in_world = [
                    t.com_desired_in_world.x,
                    t.com_desired_in_world.y,
                    t.com_desired_in_world.z,
                ];
                b.com_measured_in_world = [
                    t.com_measured_in_world.x,
                    t.com_measured_in_world.y,
                    t.com_measured_in_world.z,
                ];
                b.zmp_margin_m = t.zmp_margin_m;
                b.predicted_lifts = lifts;
                b.predicted_changes = u32::try_from(self.balance_changes.len()).unwrap_or(u32::MAX);
                b.delayed_reference = bal.delayed_reference();
                b.prediction_fallback = fallback;
                b.prediction_unrecognised = unrecognised;
                b.lift = t.lift;
                b.next_lift = t.next_lift;
            }
            Err(_) => {
                self.balance_status.active = false;
                self.balance_status.errors += 1;
            }
        }
    }

    /// The balance controller for the stand pose, its world fixed by the left sole flat on
    /// the ground at the origin (a flat-foot estimate, as on the real robot).
    fn build_balance(&self) -> Result<ImitationController, RuntimeError> {
        let setup = |e: &dyn std::fmt::Display| RuntimeError::Setup {
            what: "balance stage",
            message: e.to_string(),
        };
        let mut q = JointVec::zeros(&self.model);
        for (j, index) in self.model_index.iter().enumerate() {
            if let Some(i) = *index {
                q.set(i, self.stand_rad[j]).map_err(|e| setup(&e))?;
            }
        }
        let sole = self.model.frame_id("l_sole").map_err(|e| setup(&e))?;
        let ankle = self.model.frame_id("l_ankle").map_err(|e| setup(&e))?;
        let mut scratch = KinematicsScratch::new(&self.model);
        self.model
            .forward_kinematics(&q, &Base::new(sole, Iso3::identity()), &mut scratch)
            .map_err(|e| setup(&e))?;
        let world_from_left_ankle = scratch.world_from_frame(ankle).map_err(|e| setup(&e))?;
        let params = self.params.imitation();
        ImitationController::new(
            &self.model,
            &params,
            &self.stand_rad,
            &world_from_left_ankle,
        )
        .map_err(|e| setup(&e))
    }
}

fn check_mode(
    mode: Mode,
    primitives: Option<&PrimitiveDatabase>,
    params: &RuntimeParams,
) -> Result<(), RuntimeError> {
    match (mode, primitives) {
        (Mode::Direct, _) => Ok(()),
        // The oracle and "none" need no primitive model.
        (Mode::Predict, None) if params.prediction != PredictionSource::Hmm => Ok(()),
        (Mode::Predict | Mode::Reproduce, None) => Err(RuntimeError::ModeUnavailable {
            mode: mode.name(),
            reason: "no primitive model was given (--model FILE or `model` in session.toml)",
        }),
        (Mode::Predict, Some(_)) => Ok(()),
        (Mode::Reproduce, Some(db)) => {
            if params.reproduce_primitive >= db.len() {
                Err(RuntimeError::NoSuchPrimitive {
                    index: params.reproduce_primitive,
                    count: db.len(),
                })
            } else {
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_after_missed_states_moves_one_cycle_at_most() {
        // Regression: after malformed or missing LoLA states the first command moved as far
        // as the whole gap allowed (2x the velocity limit over the one cycle the robot
        // executes it in after one bad frame, 4.17x after 50).
        use crate::robot::safety::{ControllerOutput, SafetyLayer};
        use crate::robot::{RobotCommand, RobotState};
        let params = RuntimeParams::for_backend(&crate::runtime::Backend::Lola(None)).unwrap();
        let config = safety_config_for(&RobotModel::nao_v50().unwrap(), &params).unwrap();
        assert_eq!(config.max_dt_s, 0.012);
        let limits = config.limits.clone();
        let stand = config.stand_pose_rad;
        let mut layer = SafetyLayer::new(config).unwrap();
        layer.start();
        let mut state = RobotState::default();
        state.imu.accelerometer_mps2 = [0.0, 0.0, 9.81];
        state.joints.position_rad = stand;
        let mut out = RobotCommand::default();
        let mut target = ControllerOutput {
            position_rad: stand,
            stiffness: [1.0; JOINT_COUNT],
            input_fresh: true,
        };
        for k in 0..200 {
            state.time_s = k as f64 * 0.012;
            layer.apply(&state, &target, &mut out);
        }
        // The target jumps far, and the next good state comes 50 cycles later.
        for (j, q) in target.position_rad.iter_mut().enumerate() {
            *q = limits.max_position_rad[j];
        }
        let before = out.position_rad;
        state.time_s += 50.0 * 0.012;
        layer.apply(&state, &target, &mut out);
        for (j, (q, q0)) in out.position_rad.iter().zip(&before).enumerate() {
            let step = (q - q0).abs();
            assert!(
                step <= limits.max_velocity_radps[j] * 0.012 * (1.0 + 1e-9),
                "joint {j} moved {step} rad in one command"
            );
        }
    }

    #[test]
    fn modes_parse_and_unavailable_modes_are_typed_errors() {
        assert_eq!(Mode::parse("direct").unwrap(), Mode::Direct);
        assert_eq!(Mode::parse("predict").unwrap(), Mode::Predict);
        assert_eq!(Mode::parse("reproduce").unwrap(), Mode::Reproduce);
        assert!(matches!(
            Mode::parse("fly"),
            Err(RuntimeError::UnknownMode { .. })
        ));
        let mut p = Pipeline::nao_v50(RuntimeParams::default(), Mode::Direct).unwrap();
        assert!(matches!(
            p.set_mode(Mode::Predict),
            Err(RuntimeError::ModeUnavailable {
                mode: "predict",
                ..
            })
        ));
        assert_eq!(p.mode(), Mode::Direct);
    }

    #[test]
    fn mode_snapshots_switch_or_are_refused_whole() {
        let predict = RuntimeParams {
            mode: Some(Mode::Predict),
            command_stiffness: 0.3,
            ..RuntimeParams::default()
        };
        let mut p = Pipeline::nao_v50(RuntimeParams::default(), Mode::Direct).unwrap();
        assert!(matches!(
            p.set_params(predict),
            Err(RuntimeError::ModeUnavailable {
                mode: "predict",
                ..
            })
        ));
        assert_eq!(p.mode(), Mode::Direct);
        assert_eq!(p.params().command_stiffness, 0.8);

        let walking = std::path::PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../assets/models/walking.json"
        ));
        let db = PrimitiveDatabase::load(&[walking]).unwrap();
        let mut p =
            Pipeline::nao_v50_with(RuntimeParams::default(), Mode::Direct, Some(db)).unwrap();
        p.set_params(predict).unwrap();
        assert_eq!(p.mode(), Mode::Predict);
        let missing = RuntimeParams {
            mode: Some(Mode::Reproduce),
            reproduce_primitive: 3,
            ..RuntimeParams::default()
        };
        assert!(matches!(
            p.set_params(missing),
            Err(RuntimeError::NoSuchPrimitive { index: 3, count: 1 })
        ));
        assert_eq!(p.mode(), Mode::Predict);
        // A snapshot without a mode keeps the one in force.
        p.set_params(RuntimeParams::default()).unwrap();
        assert_eq!(p.mode(), Mode::Predict);
        p.set_mode(Mode::Reproduce).unwrap();
        assert_eq!(p.mode(), Mode::Reproduce);
    }

    #[test]
    fn without_mocap_the_safety_layer_holds_then_stands_and_limits_hold() {
        let mut p = Pipeline::nao_v50(RuntimeParams::default(), Mode::Direct).unwrap();
        let stand = *p.stand_pose_rad();
        let limits = p.safety().config().limits.clone();
        let mut input = TickInput::empty();
        input.robot.joints.position_rad = stand;
        input.robot.joints.position_rad[0] = 0.3; // head turned
        let mut out = TickOutput::empty();
        for k in 0..300u64 {
            input.tick = k;
            input.robot.time_s = k as f64 * 0.012;
            p.tick(&input, &mut out);
            assert!(!out.input_fresh);
            assert!(limits.contains(&out.command.position_rad));
        }
        assert_eq!(out.safety.mode, SafetyMode::SafeStand);
        assert_eq!(out.command.position_rad, stand);
        assert!(!p.is_tracking_ready());
    }

    #[test]
    fn emergency_stop_latches_against_stiffness_on() {
        let mut p = Pipeline::nao_v50(RuntimeParams::default(), Mode::Direct).unwrap();
        let mut input = TickInput::empty();
        input.robot.joints.position_rad = *p.stand_pose_rad();
        let mut out = TickOutput::empty();
        let mut run = |p: &mut Pipeline, from: u64, n: u64, out: &mut TickOutput| {
            for k in from..from + n {
                input.tick = k;
                input.robot.time_s = k as f64 * 0.01;
                p.tick(&input, out);
            }
        };
        run(&mut p, 0, 150, &mut out);
        assert!(out.safety.stiffness_scale > 0.99, "{:?}", out.safety);
        p.operator_request(OperatorRequest::EmergencyStop);
        p.operator_request(OperatorRequest::StiffnessOn);
        run(&mut p, 150, 150, &mut out);
        assert!(p.is_emergency_stopped());
        assert_eq!(out.safety.stiffness_scale, 0.0, "{:?}", out.safety);
        assert!(out.command.stiffness.iter().all(|s| *s == 0.0));
        p.operator_request(OperatorRequest::ClearEmergencyStop);
        p.operator_request(OperatorRequest::StiffnessOn);
        run(&mut p, 300, 150, &mut out);
        assert!(out.safety.stiffness_scale > 0.99, "{:?}", out.safety);
    }

    #[test]
    fn set_params_applies_to_the_next_tick() {
        let mut p = Pipeline::nao_v50(RuntimeParams::default(), Mode::Direct).unwrap();
        let changed = RuntimeParams {
            command_stiffness: 0.3,
            ..RuntimeParams::default()
        };
        p.set_params(changed).unwrap();
        assert_eq!(p.params().command_stiffness, 0.3);
        let bad = RuntimeParams {
            imitation_gain: 3.0,
            ..RuntimeParams::default()
        };
        assert!(p.set_params(bad).is_err());
        assert_eq!(
            p.params().command_stiffness,
            0.3,
            "a refused snapshot changes nothing"
        );
    }
}
