//! The per-tick imitation pipeline: one robot state (plus the latest mocap frame) in, one
//! safe robot command out.
//!
//! [`Pipeline::tick`] is a pure function of its inputs and its own state: everything it
//! reads is in [`TickInput`] (robot state with its timestamp, the new mocap frame if one
//! arrived, the frame's age on the local clock) and the parameter snapshot in force. So a
//! session that recorded the inputs and the parameter changes replays bit for bit.
//!
//! Stages: stance estimation (causal [`StanceEstimator`]) → (prediction: not available yet,
//! see [`Mode`]) → mapping (the CLIK [`Retargeter`], built on the first mocap frame, which
//! also calibrates the normaliser on that frame) → robot joint targets in the LoLA order
//! (stand pose + `imitation_gain` × retargeted offset) → safety ([`SafetyLayer`]) → command.
//! Balance (ZMP preview) is not in the loop yet: the retargeter's support-foot task and the
//! safety layer's dropout/fall handling are what keeps the robot standing.
//!
//! Allocation: after the first mocap frame (retargeter construction and calibration, done
//! once), a tick copies fixed-size arrays only; the stance estimator, the CLIK step and the
//! safety layer are allocation-free by their modules' contracts (checked by a counting
//! allocator in `core/tests/runtime_alloc.rs`).
//!
//! Conventions: joints in the LoLA order ([`crate::robot::LOLA_JOINT_NAMES`]), radians,
//! seconds; `time_s` is the robot state's clock.

use serde::{Deserialize, Serialize};

use super::params::RuntimeParams;
use super::RuntimeError;
use crate::kinematics::RobotModel;
use crate::mocap::skeleton::{ClipMeta, HumanClip, HumanFrame, LengthUnit};
use crate::mocap::stance::{Stance, StanceEstimator};
use crate::retarget::mapping::{Mapping, MappingFile};
use crate::retarget::normalise::Normaliser;
use crate::retarget::retargeter::{RetargetOptions, Retargeter};
use crate::robot::safety::{
    ControllerOutput, JointLimits, SafetyConfig, SafetyLayer, SafetyMode, SafetyStatus,
};
use crate::robot::{
    joint_index, JointArray, RobotCommand, RobotState, JOINT_COUNT, LOLA_JOINT_NAMES,
};

/// The seed's three switches.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Direct pass-through: the retargeted human pose, through safety.
    #[default]
    Direct,
    /// Recognition/prediction with the HMM primitives (needs the primitives predictor).
    Predict,
    /// Reproduce a learned primitive (needs primitive → joint reproduction).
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
        }
    }
}

/// Safety configuration for a model: position and velocity limits of each LoLA joint from
/// the model (a LoLA joint the model lacks is pinned at 0 rad), stand pose from
/// [`crate::sim::nao_stand_pose`] clamped into the limits (also used as the fallen pose).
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
    let mut stand = crate::sim::nao_stand_pose();
    for (j, v) in stand.iter_mut().enumerate() {
        *v = limits.clamp_position(j, *v);
    }
    let mut config = SafetyConfig::new(limits, stand, stand);
    apply_safety_params(&mut config, params);
    config.validate().map_err(RuntimeError::Safety)?;
    Ok(config)
}

fn apply_safety_params(config: &mut SafetyConfig, params: &RuntimeParams) {
    let s = &params.safety;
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
    controller: ControllerOutput,
    retarget_errors: u64,
    last_retarget_ok: bool,
    emergency_stopped: bool,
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
        Self::new(model, mapping, params, mode)
    }

    /// A pipeline for any model and mapping; the safety layer starts ramping stiffness up.
    pub fn new(
        model: RobotModel,
        mapping: Mapping,
        params: RuntimeParams,
        mode: Mode,
    ) -> Result<Self, RuntimeError> {
        params.validate()?;
        check_mode(mode)?;
        let mut safety =
            SafetyLayer::new(safety_config_for(&model, &params)?).map_err(RuntimeError::Safety)?;
        safety.start();
        let stand_rad = safety.config().stand_pose_rad;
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
            controller: ControllerOutput {
                position_rad: stand_rad,
                stiffness: [0.0; JOINT_COUNT],
                input_fresh: false,
            },
            retarget_errors: 0,
            last_retarget_ok: false,
            emergency_stopped: false,
        })
    }

    /// Parameters in force.
    pub fn params(&self) -> &RuntimeParams {
        &self.params
    }

    /// Replace the parameters from the next tick on (does not allocate).
    pub fn set_params(&mut self, params: RuntimeParams) -> Result<(), RuntimeError> {
        params.validate()?;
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
        self.params = params;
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
        check_mode(mode)?;
        self.mode = mode;
        Ok(())
    }

    /// The safety layer (counters, event log).
    pub fn safety(&self) -> &SafetyLayer {
        &self.safety
    }

    /// Stand pose of the safety layer (rad, LoLA order).
    pub fn stand_pose_rad(&self) -> &JointArray {
        &self.stand_rad
    }

    /// Whether the retargeter has been built (after the first mocap frame).
    pub fn is_tracking_ready(&self) -> bool {
        self.retargeter.is_some()
    }

    fn build_retargeter(
        &mut self,
        frame: &HumanFrame,
        support: [bool; 2],
    ) -> Result<Retargeter, String> {
        let clip = HumanClip {
            meta: ClipMeta {
                format: "runtime".to_owned(),
                source: "first mocap frame".to_owned(),
                unit: LengthUnit::Metres,
                converted_from_y_up: false,
                ground_offset_m: 0.0,
                dropped_calibration_frames: 0,
                skeleton: String::new(),
            },
            rate_hz: 100.0,
            frames: vec![frame.clone()],
            contacts: None,
        };
        let normaliser =
            Normaliser::calibrate(&self.model, &self.mapping, &clip).map_err(|e| e.to_string())?;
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
        )
        .map_err(|e| e.to_string())?;
        rt.set_tuning(&self.params.retarget)
            .map_err(|e| e.to_string())?;
        rt.settle(frame, support, 0.01, self.params.settle_steps)
            .map_err(|e| e.to_string())?;
        Ok(rt)
    }

    /// One tick: see the module docs. Writes every field of `out`.
    pub fn tick(&mut self, input: &TickInput, out: &mut TickOutput) {
        if input.mocap_new {
            let sample = self.stance.update(&input.mocap);
            out.support = sample.support;
            let dt_s = match self.last_mocap_t_s {
                Some(prev) if input.mocap.t_s > prev => input.mocap.t_s - prev,
                _ => 0.01,
            };
            self.last_mocap_t_s = Some(input.mocap.t_s);
            let ok = match self.retargeter.as_mut() {
                Some(rt) => rt.step(&input.mocap, sample.support, dt_s).is_ok(),
                None => match self.build_retargeter(&input.mocap, sample.support) {
                    Ok(rt) => {
                        self.retargeter = Some(rt);
                        true
                    }
                    Err(message) => {
                        tracing::warn!(%message, "cannot build the retargeter on this frame");
                        false
                    }
                },
            };
            if !ok {
                self.retarget_errors += 1;
            }
            self.last_retarget_ok = ok;
            if ok {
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
        }
        self.controller.stiffness = [self.params.command_stiffness; JOINT_COUNT];
        self.controller.input_fresh = self.retargeter.is_some()
            && self.last_retarget_ok
            && input.mocap_age_s <= self.params.input_timeout_s;
        out.tick = input.tick;
        out.time_s = input.robot.time_s;
        out.target_rad = self.controller.position_rad;
        out.stance = self.stance.stance();
        out.input_fresh = self.controller.input_fresh;
        out.safety = self
            .safety
            .apply(&input.robot, &self.controller, &mut out.command);
        out.retarget_errors = self.retarget_errors;
    }
}

fn check_mode(mode: Mode) -> Result<(), RuntimeError> {
    match mode {
        Mode::Direct => Ok(()),
        Mode::Predict => Err(RuntimeError::ModeUnavailable {
            mode: mode.name(),
            reason: "the HMM predictor is not wired into the runtime yet",
        }),
        Mode::Reproduce => Err(RuntimeError::ModeUnavailable {
            mode: mode.name(),
            reason: "primitive reproduction to joint targets is not available yet",
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
