//! # Safety layer between the controller and the robot
//!
//! [`SafetyLayer::apply`] turns a controller output into the command actually sent, once per
//! robot state. Invariants of every command it writes (tested over 10^5 random inputs):
//! * each joint position is inside `[min_position_rad, max_position_rad]`;
//! * each joint moves at most `max_velocity_radps × dt` from the previous command, where `dt`
//!   is the time between the two states, capped at `max_dt_s` (a non-finite or backwards
//!   state time counts as `dt = 0`: no motion);
//! * stiffness is finite and inside `[0, max_stiffness]`.
//!
//! Behaviour, all durations in seconds of the layer's own clock (the sum of the sanitised
//! `dt`s, so a broken state clock can never make it move faster):
//! * stiffness ramps: [`SafetyLayer::start`] ramps the stiffness scale from 0 to 1 over
//!   `stiffness_ramp_up_s`; [`SafetyLayer::stop`] holds the current pose and ramps it to 0
//!   over `stiffness_ramp_down_s`. A new layer is off (stiffness 0) until `start`;
//! * input dropout (the controller reports `input_fresh = false`, e.g. no mocap frame): hold
//!   the last command for `dropout_hold_s` (default 100 ms), then blend (smoothstep) to
//!   `stand_pose_rad` over `dropout_blend_s` and stay there; when input returns, blend back to
//!   the controller's target over `recovery_blend_s`;
//! * fall detection: `|torso angle x|` or `|y|` above `fall_angle_threshold_rad` moves to
//!   `fallen_pose_rad` at `fallen_stiffness` and latches until [`SafetyLayer::reset_fall`];
//! * sensor sanity: FSR values must be finite and in `[fsr_min_kg, fsr_max_kg]`; IMU values
//!   finite, `|acc| ≤ accel_max_mps2`, `|gyro| ≤ gyro_max_radps`, `|angle| ≤ π`. Invalid
//!   readings are flagged in [`SafetyStatus`]; an IMU invalid for longer than
//!   `imu_invalid_timeout_s` blinds fall detection and is treated like an input dropout;
//! * non-finite controller targets hold the joint's previous command.
//!
//! Every intervention increments a counter in [`SafetyEvents`] (clamps count joint-ticks);
//! the onset of each intervention is appended to a fixed-capacity ring [`EventLog`] that the
//! UI reads by sequence number. `apply` does not allocate.

use super::{JointArray, RobotCommand, RobotState, JOINT_COUNT};
use serde::{Deserialize, Serialize};

/// Errors of the safety configuration.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SafetyError {
    /// A per-joint value is invalid.
    #[error("safety config: {field} of joint {joint} ({name}) {reason}")]
    InvalidJointValue {
        /// Field name.
        field: &'static str,
        /// Joint index.
        joint: usize,
        /// Joint name.
        name: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
    /// A scalar is invalid.
    #[error("safety config: {field} {reason}")]
    InvalidValue {
        /// Field name.
        field: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
}

/// Joint limits, per joint in LoLA order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointLimits {
    /// Lower position limit (rad).
    pub min_position_rad: JointArray,
    /// Upper position limit (rad).
    pub max_position_rad: JointArray,
    /// Velocity limit (rad/s, > 0).
    pub max_velocity_radps: JointArray,
}

impl JointLimits {
    /// Checked constructor: finite values, `min ≤ max`, velocity > 0.
    pub fn new(
        min_position_rad: JointArray,
        max_position_rad: JointArray,
        max_velocity_radps: JointArray,
    ) -> Result<Self, SafetyError> {
        let limits = Self {
            min_position_rad,
            max_position_rad,
            max_velocity_radps,
        };
        limits.validate()?;
        Ok(limits)
    }

    fn validate(&self) -> Result<(), SafetyError> {
        for j in 0..JOINT_COUNT {
            let name = super::LOLA_JOINT_NAMES[j];
            let (lo, hi, v) = (
                self.min_position_rad[j],
                self.max_position_rad[j],
                self.max_velocity_radps[j],
            );
            if !lo.is_finite() || !hi.is_finite() || lo > hi {
                return Err(SafetyError::InvalidJointValue {
                    field: "min/max_position_rad",
                    joint: j,
                    name,
                    reason: "must be finite with min <= max",
                });
            }
            if !v.is_finite() || v <= 0.0 {
                return Err(SafetyError::InvalidJointValue {
                    field: "max_velocity_radps",
                    joint: j,
                    name,
                    reason: "must be finite and > 0",
                });
            }
        }
        Ok(())
    }

    /// Whether every position is inside the limits.
    pub fn contains(&self, position_rad: &JointArray) -> bool {
        (0..JOINT_COUNT).all(|j| {
            position_rad[j] >= self.min_position_rad[j]
                && position_rad[j] <= self.max_position_rad[j]
        })
    }

    /// Clamp one joint's position into its limits (NaN maps to the middle of the range).
    pub fn clamp_position(&self, joint: usize, position_rad: f64) -> f64 {
        let (lo, hi) = (self.min_position_rad[joint], self.max_position_rad[joint]);
        if position_rad.is_nan() {
            0.5 * (lo + hi)
        } else {
            position_rad.clamp(lo, hi)
        }
    }
}

/// Safety parameters. Durations in s, angles in rad, FSR in kg.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SafetyConfig {
    /// Joint limits.
    pub limits: JointLimits,
    /// Largest `dt` used for the velocity clamp (s).
    pub max_dt_s: f64,
    /// Upper stiffness bound, `(0, 1]`.
    pub max_stiffness: f64,
    /// Stiffness ramp-up duration after `start` (s).
    pub stiffness_ramp_up_s: f64,
    /// Stiffness ramp-down duration after `stop` (s).
    pub stiffness_ramp_down_s: f64,
    /// Hold time after input dropout before blending to the stand pose (s).
    pub dropout_hold_s: f64,
    /// Blend duration from the held pose to the stand pose (s).
    pub dropout_blend_s: f64,
    /// Blend duration from the current pose back to the controller after recovery (s).
    pub recovery_blend_s: f64,
    /// Safe stand pose (rad), inside the limits: the pose without a measured one.
    pub stand_pose_rad: JointArray,
    /// The pose blended to and held while the input is lost (rad), inside the limits: the
    /// stand pose unless set otherwise (the real robot crouches).
    pub dropout_pose_rad: JointArray,
    /// Stiffness used in the stand pose.
    pub stand_stiffness: f64,
    /// Torso angle beyond which the robot is falling (rad).
    pub fall_angle_threshold_rad: f64,
    /// Pose taken when falling (rad), inside the limits.
    pub fallen_pose_rad: JointArray,
    /// Low stiffness used when falling.
    pub fallen_stiffness: f64,
    /// Lowest plausible FSR value (kg; sensors read slightly negative unloaded).
    pub fsr_min_kg: f64,
    /// Highest plausible FSR value (kg).
    pub fsr_max_kg: f64,
    /// Highest plausible acceleration component (m/s²).
    pub accel_max_mps2: f64,
    /// Highest plausible angular rate component (rad/s).
    pub gyro_max_radps: f64,
    /// After this long with an invalid IMU, act as on input dropout (s).
    pub imu_invalid_timeout_s: f64,
    /// Show the safety mode on the chest LED.
    pub indicate_on_chest: bool,
}

impl SafetyConfig {
    /// Defaults for everything but the limits and poses: 50 ms max dt, stiffness ≤ 1, 1 s
    /// ramps, 100 ms hold, 1 s blend to stand, 0.5 s recovery blend, stand stiffness 0.8,
    /// fall at 0.7 rad (40°) to stiffness 0.1, FSR in [-0.5, 10] kg, |acc| ≤ 80 m/s² (≈ 8 g),
    /// |gyro| ≤ 40 rad/s, IMU timeout 100 ms, chest LED on.
    pub fn new(
        limits: JointLimits,
        stand_pose_rad: JointArray,
        fallen_pose_rad: JointArray,
    ) -> Self {
        Self {
            limits,
            max_dt_s: 0.05,
            max_stiffness: 1.0,
            stiffness_ramp_up_s: 1.0,
            stiffness_ramp_down_s: 1.0,
            dropout_hold_s: 0.1,
            dropout_blend_s: 1.0,
            recovery_blend_s: 0.5,
            stand_pose_rad,
            dropout_pose_rad: stand_pose_rad,
            stand_stiffness: 0.8,
            fall_angle_threshold_rad: 0.7,
            fallen_pose_rad,
            fallen_stiffness: 0.1,
            fsr_min_kg: -0.5,
            fsr_max_kg: 10.0,
            accel_max_mps2: 80.0,
            gyro_max_radps: 40.0,
            imu_invalid_timeout_s: 0.1,
            indicate_on_chest: true,
        }
    }

    /// Check every value.
    pub fn validate(&self) -> Result<(), SafetyError> {
        self.limits.validate()?;
        let nonneg = |field: &'static str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(SafetyError::InvalidValue {
                    field,
                    reason: "must be finite and >= 0",
                })
            }
        };
        let positive = |field: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(SafetyError::InvalidValue {
                    field,
                    reason: "must be finite and > 0",
                })
            }
        };
        positive("max_dt_s", self.max_dt_s)?;
        positive("max_stiffness", self.max_stiffness)?;
        if self.max_stiffness > 1.0 {
            return Err(SafetyError::InvalidValue {
                field: "max_stiffness",
                reason: "must be <= 1",
            });
        }
        nonneg("stiffness_ramp_up_s", self.stiffness_ramp_up_s)?;
        nonneg("stiffness_ramp_down_s", self.stiffness_ramp_down_s)?;
        nonneg("dropout_hold_s", self.dropout_hold_s)?;
        nonneg("dropout_blend_s", self.dropout_blend_s)?;
        nonneg("recovery_blend_s", self.recovery_blend_s)?;
        nonneg("stand_stiffness", self.stand_stiffness)?;
        nonneg("fallen_stiffness", self.fallen_stiffness)?;
        positive("fall_angle_threshold_rad", self.fall_angle_threshold_rad)?;
        positive("accel_max_mps2", self.accel_max_mps2)?;
        positive("gyro_max_radps", self.gyro_max_radps)?;
        nonneg("imu_invalid_timeout_s", self.imu_invalid_timeout_s)?;
        if !(self.fsr_min_kg.is_finite() && self.fsr_max_kg.is_finite())
            || self.fsr_min_kg >= self.fsr_max_kg
        {
            return Err(SafetyError::InvalidValue {
                field: "fsr_min_kg/fsr_max_kg",
                reason: "must be finite with min < max",
            });
        }
        for (field, pose) in [
            ("stand_pose_rad", &self.stand_pose_rad),
            ("dropout_pose_rad", &self.dropout_pose_rad),
            ("fallen_pose_rad", &self.fallen_pose_rad),
        ] {
            for (j, &p) in pose.iter().enumerate() {
                if !(p >= self.limits.min_position_rad[j] && p <= self.limits.max_position_rad[j]) {
                    return Err(SafetyError::InvalidJointValue {
                        field,
                        joint: j,
                        name: super::LOLA_JOINT_NAMES[j],
                        reason: "must lie inside the joint limits",
                    });
                }
            }
        }
        Ok(())
    }
}

/// What the controller wants this tick.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControllerOutput {
    /// Target joint positions (rad); may be anything, including NaN.
    pub position_rad: JointArray,
    /// Target stiffness; may be anything.
    pub stiffness: JointArray,
    /// Whether the controller's input (mocap) is live this tick.
    pub input_fresh: bool,
}

/// Motion mode of the layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum SafetyMode {
    /// Following the controller.
    Tracking,
    /// Input lost: holding the last command.
    DropoutHold,
    /// Input lost for longer than the hold: blending to the stand pose.
    BlendToStand,
    /// In the stand pose, waiting for input.
    SafeStand,
    /// Input back: blending to the controller's target.
    Recovering,
    /// A fall was detected: low-stiffness fallen pose, latched.
    Fallen,
}

/// Stiffness phase of the layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum PowerPhase {
    /// Stiffness 0 (before `start`, after the ramp-down).
    Off,
    /// Ramping up after `start`.
    RampingUp,
    /// Full scale.
    On,
    /// Ramping down after `stop`.
    RampingDown,
}

/// Kinds of interventions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum SafetyEventKind {
    /// A target position was outside the joint limits.
    PositionClamped,
    /// A step exceeded the velocity limit.
    VelocityClamped,
    /// A target position or stiffness was NaN or infinite.
    NonFiniteTarget,
    /// A target stiffness was outside `[0, max_stiffness]`.
    StiffnessClamped,
    /// The state time was non-finite or went backwards.
    TimeInvalid,
    /// The time step exceeded `max_dt_s`.
    DtClamped,
    /// Input dropout began: holding.
    DropoutStarted,
    /// Hold expired: blending to stand.
    BlendToStandStarted,
    /// Stand pose reached.
    SafeStandReached,
    /// Input returned: blending back.
    InputRecovered,
    /// Recovery blend finished: tracking.
    TrackingResumed,
    /// Fall detected.
    FallDetected,
    /// Fall latch cleared by the operator.
    FallReset,
    /// FSR reading invalid.
    FsrInvalid,
    /// IMU reading invalid.
    ImuInvalid,
    /// IMU invalid for longer than the timeout.
    ImuTimeout,
    /// Stiffness ramp-up started.
    RampUpStarted,
    /// Stiffness ramp-down started.
    RampDownStarted,
    /// Stiffness reached 0 after a ramp-down.
    StiffnessOff,
}

/// Number of [`SafetyEventKind`]s.
pub const SAFETY_EVENT_KINDS: usize = 19;

impl SafetyEventKind {
    /// All kinds, in declaration order.
    pub const ALL: [SafetyEventKind; SAFETY_EVENT_KINDS] = [
        Self::PositionClamped,
        Self::VelocityClamped,
        Self::NonFiniteTarget,
        Self::StiffnessClamped,
        Self::TimeInvalid,
        Self::DtClamped,
        Self::DropoutStarted,
        Self::BlendToStandStarted,
        Self::SafeStandReached,
        Self::InputRecovered,
        Self::TrackingResumed,
        Self::FallDetected,
        Self::FallReset,
        Self::FsrInvalid,
        Self::ImuInvalid,
        Self::ImuTimeout,
        Self::RampUpStarted,
        Self::RampDownStarted,
        Self::StiffnessOff,
    ];

    fn index(self) -> usize {
        self as usize
    }

    /// Short name for logs and the UI.
    pub fn name(self) -> &'static str {
        match self {
            Self::PositionClamped => "position clamped",
            Self::VelocityClamped => "velocity clamped",
            Self::NonFiniteTarget => "non-finite target",
            Self::StiffnessClamped => "stiffness clamped",
            Self::TimeInvalid => "state time invalid",
            Self::DtClamped => "dt clamped",
            Self::DropoutStarted => "input dropout: hold",
            Self::BlendToStandStarted => "input dropout: blend to stand",
            Self::SafeStandReached => "safe stand reached",
            Self::InputRecovered => "input recovered",
            Self::TrackingResumed => "tracking resumed",
            Self::FallDetected => "fall detected",
            Self::FallReset => "fall reset",
            Self::FsrInvalid => "FSR invalid",
            Self::ImuInvalid => "IMU invalid",
            Self::ImuTimeout => "IMU invalid too long",
            Self::RampUpStarted => "stiffness ramp up",
            Self::RampDownStarted => "stiffness ramp down",
            Self::StiffnessOff => "stiffness off",
        }
    }
}

/// Intervention counters, one per [`SafetyEventKind`] (clamps count joint-ticks, the others
/// count occurrences or ticks with the condition).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SafetyEvents {
    counts: [u64; SAFETY_EVENT_KINDS],
}

impl SafetyEvents {
    /// Counter of one kind.
    pub fn count(&self, kind: SafetyEventKind) -> u64 {
        self.counts[kind.index()]
    }

    /// Sum of all counters.
    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }

    /// `(kind, count)` for every kind.
    pub fn iter(&self) -> impl Iterator<Item = (SafetyEventKind, u64)> + '_ {
        SafetyEventKind::ALL.iter().map(|k| (*k, self.count(*k)))
    }

    fn bump(&mut self, kind: SafetyEventKind) {
        let c = &mut self.counts[kind.index()];
        *c = c.saturating_add(1);
    }
}

/// One logged intervention onset.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SafetyEvent {
    /// Sequence number (0, 1, 2, ... over the layer's life).
    pub seq: u64,
    /// State time of the tick (s; the layer's clock if the state time was not finite).
    pub time_s: f64,
    /// Kind.
    pub kind: SafetyEventKind,
    /// Joint index, for per-joint kinds.
    pub joint: Option<usize>,
    /// The offending value (target, dt, angle ...), or 0.
    pub value: f64,
}

/// Fixed-capacity ring of the latest events (allocated once).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EventLog {
    ring: Vec<SafetyEvent>,
    capacity: usize,
    next_seq: u64,
}

impl EventLog {
    /// A log keeping the latest `capacity` (≥ 1) events.
    pub fn with_capacity(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            ring: Vec::with_capacity(capacity),
            capacity,
            next_seq: 0,
        }
    }

    fn push(&mut self, time_s: f64, kind: SafetyEventKind, joint: Option<usize>, value: f64) {
        let event = SafetyEvent {
            seq: self.next_seq,
            time_s,
            kind,
            joint,
            value,
        };
        if self.ring.len() < self.capacity {
            self.ring.push(event);
        } else {
            let slot = (self.next_seq % self.capacity as u64) as usize;
            if let Some(s) = self.ring.get_mut(slot) {
                *s = event;
            }
        }
        self.next_seq += 1;
    }

    /// Sequence number the next event will get.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// Events with `seq >= from_seq` still in the ring, oldest first.
    pub fn since(&self, from_seq: u64) -> impl Iterator<Item = &SafetyEvent> + '_ {
        let oldest = self.next_seq.saturating_sub(self.ring.len() as u64);
        let start = from_seq.max(oldest);
        let cap = self.capacity as u64;
        (start..self.next_seq).filter_map(move |seq| self.ring.get((seq % cap) as usize))
    }

    /// Number of events held.
    pub fn len(&self) -> usize {
        self.ring.len()
    }

    /// Whether no event was logged yet.
    pub fn is_empty(&self) -> bool {
        self.ring.is_empty()
    }
}

/// Summary of one `apply`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SafetyStatus {
    /// Motion mode after this tick.
    pub mode: SafetyMode,
    /// Stiffness phase after this tick.
    pub power: PowerPhase,
    /// Stiffness scale applied, `[0, 1]`.
    pub stiffness_scale: f64,
    /// `dt` used for the velocity clamp (s).
    pub dt_s: f64,
    /// FSR reading passed the sanity check.
    pub fsr_valid: bool,
    /// IMU reading passed the sanity check.
    pub imu_valid: bool,
    /// Interventions counted this tick.
    pub interventions: u64,
}

/// Number of events the log keeps by default.
pub const DEFAULT_EVENT_CAPACITY: usize = 512;

/// The safety layer. See the module documentation.
#[derive(Clone, Debug)]
pub struct SafetyLayer {
    config: SafetyConfig,
    events: SafetyEvents,
    log: EventLog,
    mode: SafetyMode,
    mode_since_s: f64,
    blend_from_rad: JointArray,
    power: PowerPhase,
    power_since_s: f64,
    ramp_down_from: f64,
    start_requested: bool,
    stop_requested: bool,
    fall_reset_requested: bool,
    clock_s: f64,
    last_state_time_s: Option<f64>,
    last_output_rad: Option<JointArray>,
    last_stiffness: JointArray,
    imu_invalid_since_s: Option<f64>,
    position_clamp_active: [bool; JOINT_COUNT],
    velocity_clamp_active: [bool; JOINT_COUNT],
    non_finite_active: [bool; JOINT_COUNT],
    stiffness_clamp_active: [bool; JOINT_COUNT],
    fsr_invalid_active: bool,
    imu_invalid_active: bool,
}

fn smoothstep(x: f64) -> f64 {
    let x = if x.is_nan() { 1.0 } else { x.clamp(0.0, 1.0) };
    x * x * (3.0 - 2.0 * x)
}

/// The sensor checks of a tick ([`SafetyLayer::check_sensors`]).
#[derive(Debug, Clone, Copy)]
struct SensorCheck {
    fsr_valid: bool,
    imu_valid: bool,
    /// The IMU has been invalid for longer than `imu_invalid_timeout_s`.
    imu_timed_out: bool,
}

/// The limited command of a tick per joint, and what was clamped
/// ([`SafetyLayer::limit_joints`]).
#[derive(Debug, Clone, Copy)]
struct JointPlan {
    position_rad: JointArray,
    stiffness: JointArray,
    position_clamped: [bool; JOINT_COUNT],
    velocity_clamped: [bool; JOINT_COUNT],
    non_finite: [bool; JOINT_COUNT],
    stiffness_clamped: [bool; JOINT_COUNT],
}

impl SafetyLayer {
    /// A layer with the default event capacity; power off until [`start`](Self::start).
    pub fn new(config: SafetyConfig) -> Result<Self, SafetyError> {
        Self::with_event_capacity(config, DEFAULT_EVENT_CAPACITY)
    }

    /// A layer keeping the latest `event_capacity` events.
    pub fn with_event_capacity(
        config: SafetyConfig,
        event_capacity: usize,
    ) -> Result<Self, SafetyError> {
        config.validate()?;
        let stand = config.stand_pose_rad;
        // Before any command the joints hold at the stand stiffness, scaled by the power
        // ramp: a layer that starts without input (a live stream not yet arrived) holds the
        // measured pose and blends to the safe pose instead of holding it limp.
        let hold_stiffness = [config.stand_stiffness; JOINT_COUNT];
        Ok(Self {
            config,
            events: SafetyEvents::default(),
            log: EventLog::with_capacity(event_capacity),
            mode: SafetyMode::Tracking,
            mode_since_s: 0.0,
            blend_from_rad: stand,
            power: PowerPhase::Off,
            power_since_s: 0.0,
            ramp_down_from: 0.0,
            start_requested: false,
            stop_requested: false,
            fall_reset_requested: false,
            clock_s: 0.0,
            last_state_time_s: None,
            last_output_rad: None,
            last_stiffness: hold_stiffness,
            imu_invalid_since_s: None,
            position_clamp_active: [false; JOINT_COUNT],
            velocity_clamp_active: [false; JOINT_COUNT],
            non_finite_active: [false; JOINT_COUNT],
            stiffness_clamp_active: [false; JOINT_COUNT],
            fsr_invalid_active: false,
            imu_invalid_active: false,
        })
    }

    /// Replace the parameters (e.g. a UI snapshot) without resetting the state machine.
    pub fn set_config(&mut self, config: SafetyConfig) -> Result<(), SafetyError> {
        config.validate()?;
        self.config = config;
        Ok(())
    }

    /// The parameters in use.
    pub fn config(&self) -> &SafetyConfig {
        &self.config
    }

    /// Ramp stiffness up from the next tick.
    pub fn start(&mut self) {
        self.start_requested = true;
        self.stop_requested = false;
    }

    /// Hold the pose and ramp stiffness down from the next tick.
    pub fn stop(&mut self) {
        self.stop_requested = true;
        self.start_requested = false;
    }

    /// The link to the robot was connected again after it closed: start over as at power-on.
    /// The next command holds the measured pose with stiffness from zero (ramping up once
    /// [`start`](Self::start) is called), as if no command had been sent; a latched fall
    /// stays latched.
    pub fn restart_from_measured(&mut self) {
        self.power = PowerPhase::Off;
        self.power_since_s = self.clock_s;
        self.ramp_down_from = 0.0;
        self.start_requested = false;
        self.stop_requested = false;
        self.last_state_time_s = None;
        self.last_output_rad = None;
        self.last_stiffness = [self.config.stand_stiffness; JOINT_COUNT];
        if self.mode != SafetyMode::Fallen {
            self.mode = SafetyMode::Tracking;
            self.mode_since_s = self.clock_s;
        }
    }

    /// Clear a latched fall from the next tick (the layer then blends to the stand pose).
    pub fn reset_fall(&mut self) {
        self.fall_reset_requested = true;
    }

    /// Intervention counters.
    pub fn events(&self) -> &SafetyEvents {
        &self.events
    }

    /// Event log.
    pub fn log(&self) -> &EventLog {
        &self.log
    }

    /// Current motion mode.
    pub fn mode(&self) -> SafetyMode {
        self.mode
    }

    /// Current stiffness phase.
    pub fn power(&self) -> PowerPhase {
        self.power
    }

    /// The layer's clock (s).
    pub fn clock_s(&self) -> f64 {
        self.clock_s
    }

    /// Last commanded positions (None before the first tick).
    pub fn last_output_rad(&self) -> Option<&JointArray> {
        self.last_output_rad.as_ref()
    }

    fn record(&mut self, time_s: f64, kind: SafetyEventKind, joint: Option<usize>, value: f64) {
        self.events.bump(kind);
        self.log.push(time_s, kind, joint, value);
    }

    fn set_mode(
        &mut self,
        mode: SafetyMode,
        blend_from: &JointArray,
        kind: SafetyEventKind,
        t: f64,
    ) {
        self.mode = mode;
        self.mode_since_s = self.clock_s;
        self.blend_from_rad = *blend_from;
        self.record(t, kind, None, 0.0);
    }

    /// Sanitised time step from the state clock.
    fn time_step(&mut self, state_time_s: f64, event_time_s: f64) -> f64 {
        let Some(prev) = self.last_state_time_s else {
            if state_time_s.is_finite() {
                self.last_state_time_s = Some(state_time_s);
            }
            return 0.0;
        };
        if !state_time_s.is_finite() {
            self.record(
                event_time_s,
                SafetyEventKind::TimeInvalid,
                None,
                state_time_s,
            );
            return 0.0;
        }
        self.last_state_time_s = Some(state_time_s);
        let dt = state_time_s - prev;
        if dt < 0.0 {
            self.record(event_time_s, SafetyEventKind::TimeInvalid, None, dt);
            0.0
        } else if dt > self.config.max_dt_s {
            // A state a little late is the clock's jitter; one or more missing cycles is an
            // event worth logging. Either way the command moves one cycle's worth.
            if dt > 1.5 * self.config.max_dt_s {
                self.record(event_time_s, SafetyEventKind::DtClamped, None, dt);
            }
            self.config.max_dt_s
        } else {
            dt
        }
    }

    fn fsr_ok(&self, state: &RobotState) -> bool {
        let (lo, hi) = (self.config.fsr_min_kg, self.config.fsr_max_kg);
        state
            .fsr
            .as_array()
            .iter()
            .all(|v| v.is_finite() && *v >= lo && *v <= hi)
    }

    fn imu_ok(&self, state: &RobotState) -> bool {
        let imu = &state.imu;
        let acc = self.config.accel_max_mps2;
        let gyr = self.config.gyro_max_radps;
        imu.accelerometer_mps2
            .iter()
            .all(|v| v.is_finite() && v.abs() <= acc)
            && imu
                .gyroscope_radps
                .iter()
                .all(|v| v.is_finite() && v.abs() <= gyr)
            && imu
                .torso_angles_rad
                .iter()
                .all(|v| v.is_finite() && v.abs() <= std::f64::consts::PI)
    }

    /// Compute the safe command for this tick into `out.position_rad`, `out.stiffness` (and
    /// `out.leds.chest_rgb` when `indicate_on_chest`); other fields of `out` are left as the
    /// caller set them. Does not allocate.
    pub fn apply(
        &mut self,
        state: &RobotState,
        controller: &ControllerOutput,
        out: &mut RobotCommand,
    ) -> SafetyStatus {
        let before = self.events.total();
        let t_event = if state.time_s.is_finite() {
            state.time_s
        } else {
            self.clock_s
        };
        let dt = self.time_step(state.time_s, t_event);
        self.clock_s += dt;
        let now = self.clock_s;

        let reference = self.reference_rad(state);
        self.update_power(now, t_event);
        let scale = self.power_scale(now);
        let sensors = self.check_sensors(state, now, t_event);
        self.detect_fall(state, sensors.imu_valid, &reference, now, t_event);
        let input_ok = controller.input_fresh && !sensors.imu_timed_out;
        self.update_dropout(input_ok, &reference, now, t_event);
        let elapsed = now - self.mode_since_s;
        let mut plan = self.limit_joints(controller, &reference, dt, elapsed);
        self.apply_power_to(state, &reference, dt, &mut plan);
        self.note_interventions(controller, &plan, &reference, t_event);
        self.last_stiffness = plan.stiffness;
        self.last_output_rad = Some(plan.position_rad);
        out.position_rad = plan.position_rad;
        for (o, k) in out.stiffness.iter_mut().zip(plan.stiffness) {
            *o = (k * scale).clamp(0.0, self.config.max_stiffness);
        }
        if self.config.indicate_on_chest {
            out.leds.chest_rgb = match (self.mode, self.power) {
                (SafetyMode::Fallen, _) => [1.0, 0.0, 0.0],
                (_, PowerPhase::Off) => [0.1, 0.1, 0.1],
                (SafetyMode::Tracking, _) => [0.0, 1.0, 0.0],
                (SafetyMode::Recovering, _) => [0.0, 1.0, 1.0],
                (SafetyMode::DropoutHold | SafetyMode::BlendToStand, _) => [1.0, 1.0, 0.0],
                (SafetyMode::SafeStand, _) => [0.0, 0.0, 1.0],
            };
        }
        SafetyStatus {
            mode: self.mode,
            power: self.power,
            stiffness_scale: scale,
            dt_s: dt,
            fsr_valid: sensors.fsr_valid,
            imu_valid: sensors.imu_valid,
            interventions: self.events.total() - before,
        }
    }

    /// The pose this tick starts from: the last command, or at the first tick the measured
    /// pose clamped into the limits (the stand pose for joints not measured).
    fn reference_rad(&self, state: &RobotState) -> JointArray {
        match self.last_output_rad {
            Some(r) => r,
            None => {
                let mut r = self.config.stand_pose_rad;
                for (j, r_j) in r.iter_mut().enumerate() {
                    let m = state.joints.position_rad[j];
                    if m.is_finite() {
                        *r_j = self.config.limits.clamp_position(j, m);
                    }
                }
                r
            }
        }
    }

    /// Power phase transitions: a requested start ramps the stiffness up from its present
    /// scale, a requested stop ramps it down; a ramp ends after its duration.
    fn update_power(&mut self, now: f64, t_event: f64) {
        if self.start_requested {
            self.start_requested = false;
            if matches!(self.power, PowerPhase::Off | PowerPhase::RampingDown) {
                // Continue from the present scale so a stop/start does not jump.
                let scale = self.power_scale(now);
                self.power = PowerPhase::RampingUp;
                let ramp = self.config.stiffness_ramp_up_s;
                self.power_since_s = now - scale * ramp;
                self.record(t_event, SafetyEventKind::RampUpStarted, None, scale);
            }
        }
        if self.stop_requested {
            self.stop_requested = false;
            if matches!(self.power, PowerPhase::On | PowerPhase::RampingUp) {
                self.ramp_down_from = self.power_scale(now);
                self.power = PowerPhase::RampingDown;
                self.power_since_s = now;
                self.record(
                    t_event,
                    SafetyEventKind::RampDownStarted,
                    None,
                    self.ramp_down_from,
                );
            }
        }
        match self.power {
            PowerPhase::RampingUp
                if now - self.power_since_s >= self.config.stiffness_ramp_up_s =>
            {
                self.power = PowerPhase::On;
            }
            PowerPhase::RampingDown
                if now - self.power_since_s >= self.config.stiffness_ramp_down_s =>
            {
                self.power = PowerPhase::Off;
                self.record(t_event, SafetyEventKind::StiffnessOff, None, 0.0);
            }
            _ => {}
        }
    }

    /// Sensor sanity: whether the FSRs and the IMU read plausible values, and whether the IMU
    /// has been invalid for longer than its timeout (which counts as an input dropout).
    fn check_sensors(&mut self, state: &RobotState, now: f64, t_event: f64) -> SensorCheck {
        let fsr_valid = self.fsr_ok(state);
        if !fsr_valid {
            if !self.fsr_invalid_active {
                self.log
                    .push(t_event, SafetyEventKind::FsrInvalid, None, 0.0);
            }
            self.events.bump(SafetyEventKind::FsrInvalid);
        }
        self.fsr_invalid_active = !fsr_valid;
        let imu_valid = self.imu_ok(state);
        let mut imu_timed_out = false;
        if imu_valid {
            self.imu_invalid_since_s = None;
        } else {
            if !self.imu_invalid_active {
                self.log
                    .push(t_event, SafetyEventKind::ImuInvalid, None, 0.0);
            }
            self.events.bump(SafetyEventKind::ImuInvalid);
            let since = *self.imu_invalid_since_s.get_or_insert(now);
            if now - since >= self.config.imu_invalid_timeout_s {
                imu_timed_out = true;
                if self.mode == SafetyMode::Tracking || self.mode == SafetyMode::Recovering {
                    self.record(t_event, SafetyEventKind::ImuTimeout, None, now - since);
                }
            }
        }
        self.imu_invalid_active = !imu_valid;

        SensorCheck {
            fsr_valid,
            imu_valid,
            imu_timed_out,
        }
    }

    /// Fall detection and its latch: a torso tilt over the threshold latches the fallen mode
    /// until a reset is requested, which blends to the stand pose from `reference`.
    fn detect_fall(
        &mut self,
        state: &RobotState,
        imu_valid: bool,
        reference: &JointArray,
        now: f64,
        t_event: f64,
    ) {
        if self.fall_reset_requested {
            self.fall_reset_requested = false;
            if self.mode == SafetyMode::Fallen {
                self.set_mode(
                    SafetyMode::BlendToStand,
                    reference,
                    SafetyEventKind::FallReset,
                    t_event,
                );
            }
        }
        if imu_valid && self.mode != SafetyMode::Fallen {
            let [ax, ay] = state.imu.torso_angles_rad;
            let tilt = ax.abs().max(ay.abs());
            if tilt > self.config.fall_angle_threshold_rad {
                self.mode = SafetyMode::Fallen;
                self.mode_since_s = now;
                self.record(t_event, SafetyEventKind::FallDetected, None, tilt);
            }
        }
    }

    /// The input dropout state machine: tracking → hold → blend to the safe pose → safe
    /// stand on a stale input, back through a recovery blend when it returns.
    fn update_dropout(&mut self, input_ok: bool, reference: &JointArray, now: f64, t_event: f64) {
        let elapsed = now - self.mode_since_s;
        match self.mode {
            SafetyMode::Tracking if !input_ok => {
                self.set_mode(
                    SafetyMode::DropoutHold,
                    reference,
                    SafetyEventKind::DropoutStarted,
                    t_event,
                );
            }
            SafetyMode::DropoutHold if input_ok => {
                self.set_mode(
                    SafetyMode::Recovering,
                    reference,
                    SafetyEventKind::InputRecovered,
                    t_event,
                );
            }
            SafetyMode::DropoutHold if elapsed >= self.config.dropout_hold_s => {
                // The blend starts when the hold expired, not at this (later) tick, so the
                // stand pose is reached hold + blend after the dropout began.
                let blend_start = self.mode_since_s + self.config.dropout_hold_s;
                let from = self.blend_from_rad;
                self.set_mode(
                    SafetyMode::BlendToStand,
                    &from,
                    SafetyEventKind::BlendToStandStarted,
                    t_event,
                );
                self.mode_since_s = blend_start;
            }
            SafetyMode::BlendToStand | SafetyMode::SafeStand if input_ok => {
                self.set_mode(
                    SafetyMode::Recovering,
                    reference,
                    SafetyEventKind::InputRecovered,
                    t_event,
                );
            }
            SafetyMode::BlendToStand if elapsed >= self.config.dropout_blend_s => {
                let stand = self.config.dropout_pose_rad;
                self.set_mode(
                    SafetyMode::SafeStand,
                    &stand,
                    SafetyEventKind::SafeStandReached,
                    t_event,
                );
            }
            SafetyMode::Recovering if !input_ok => {
                self.set_mode(
                    SafetyMode::DropoutHold,
                    reference,
                    SafetyEventKind::DropoutStarted,
                    t_event,
                );
            }
            SafetyMode::Recovering if elapsed >= self.config.recovery_blend_s => {
                self.set_mode(
                    SafetyMode::Tracking,
                    reference,
                    SafetyEventKind::TrackingResumed,
                    t_event,
                );
            }
            _ => {}
        }
    }

    /// The desired pose and stiffness of every joint in the present mode (`elapsed` s into
    /// it), within the position, velocity and stiffness limits, with what was clamped.
    #[allow(
        clippy::needless_range_loop,
        reason = "one joint index over the command, the plan, the reference and the limits"
    )]
    fn limit_joints(
        &self,
        controller: &ControllerOutput,
        reference: &JointArray,
        dt: f64,
        elapsed: f64,
    ) -> JointPlan {
        let cfg = &self.config;
        let mut plan = JointPlan {
            position_rad: *reference,
            stiffness: [0.0; JOINT_COUNT],
            position_clamped: [false; JOINT_COUNT],
            velocity_clamped: [false; JOINT_COUNT],
            non_finite: [false; JOINT_COUNT],
            stiffness_clamped: [false; JOINT_COUNT],
        };
        for j in 0..JOINT_COUNT {
            let target_raw = controller.position_rad[j];
            let target = if target_raw.is_finite() {
                target_raw
            } else {
                plan.non_finite[j] = true;
                reference[j]
            };
            let stiff_raw = controller.stiffness[j];
            let target_stiffness = if stiff_raw.is_finite() {
                if stiff_raw < 0.0 || stiff_raw > cfg.max_stiffness {
                    plan.stiffness_clamped[j] = true;
                }
                stiff_raw.clamp(0.0, cfg.max_stiffness)
            } else {
                plan.non_finite[j] = true;
                self.last_stiffness[j].clamp(0.0, cfg.max_stiffness)
            };
            let (desired, stiffness) = match self.mode {
                SafetyMode::Tracking => (target, target_stiffness),
                SafetyMode::DropoutHold => (self.blend_from_rad[j], self.last_stiffness[j]),
                SafetyMode::BlendToStand => {
                    let s = if cfg.dropout_blend_s > 0.0 {
                        smoothstep(elapsed / cfg.dropout_blend_s)
                    } else {
                        1.0
                    };
                    let from = self.blend_from_rad[j];
                    let k = self.last_stiffness[j];
                    if s >= 1.0 {
                        (cfg.dropout_pose_rad[j], cfg.stand_stiffness)
                    } else {
                        (
                            from + (cfg.dropout_pose_rad[j] - from) * s,
                            k + (cfg.stand_stiffness - k) * s,
                        )
                    }
                }
                SafetyMode::SafeStand => (cfg.dropout_pose_rad[j], cfg.stand_stiffness),
                SafetyMode::Recovering => {
                    let s = if cfg.recovery_blend_s > 0.0 {
                        smoothstep(elapsed / cfg.recovery_blend_s)
                    } else {
                        1.0
                    };
                    let from = self.blend_from_rad[j];
                    if s >= 1.0 {
                        (target, target_stiffness)
                    } else {
                        (from + (target - from) * s, target_stiffness)
                    }
                }
                SafetyMode::Fallen => (cfg.fallen_pose_rad[j], cfg.fallen_stiffness),
            };
            // Position limits.
            let lo = cfg.limits.min_position_rad[j];
            let hi = cfg.limits.max_position_rad[j];
            let mut p = if desired.is_finite() {
                desired
            } else {
                reference[j]
            };
            if p < lo || p > hi {
                plan.position_clamped[j] = true;
                p = p.clamp(lo, hi);
            }
            // Velocity limit relative to the previous command.
            let max_step = cfg.limits.max_velocity_radps[j] * dt;
            let step = p - reference[j];
            if step.abs() > max_step {
                plan.velocity_clamped[j] = true;
                p = reference[j] + max_step.copysign(step);
                // Stay inside the limits despite rounding.
                p = p.clamp(lo, hi);
            }
            plan.position_rad[j] = p;
            let k = if stiffness.is_finite() {
                stiffness
            } else {
                0.0
            };
            plan.stiffness[j] = k.clamp(0.0, cfg.max_stiffness);
        }

        plan
    }

    /// While the stiffness is off the command follows the measured pose (velocity-limited) so
    /// a later start does not jump; while it ramps down the pose is held.
    #[allow(
        clippy::needless_range_loop,
        reason = "one joint index over the command, the plan, the reference and the limits"
    )]
    fn apply_power_to(
        &self,
        state: &RobotState,
        reference: &JointArray,
        dt: f64,
        plan: &mut JointPlan,
    ) {
        if self.power == PowerPhase::Off {
            for j in 0..JOINT_COUNT {
                let m = state.joints.position_rad[j];
                let goal = if m.is_finite() {
                    self.config.limits.clamp_position(j, m)
                } else {
                    reference[j]
                };
                let max_step = self.config.limits.max_velocity_radps[j] * dt;
                let step = goal - reference[j];
                // Final clamp: `reference + (goal - reference)` may round past the limit.
                plan.position_rad[j] = self
                    .config
                    .limits
                    .clamp_position(j, reference[j] + step.clamp(-max_step, max_step));
                plan.velocity_clamped[j] = false;
                plan.position_clamped[j] = false;
            }
        } else if self.power == PowerPhase::RampingDown {
            // Hold the pose while the stiffness decays.
            plan.position_rad = *reference;
            plan.velocity_clamped = [false; JOINT_COUNT];
            plan.position_clamped = [false; JOINT_COUNT];
        }
    }

    /// Events for the joints whose clamping began this tick.
    #[allow(
        clippy::needless_range_loop,
        reason = "one joint index over the command, the plan, the reference and the limits"
    )]
    fn note_interventions(
        &mut self,
        controller: &ControllerOutput,
        plan: &JointPlan,
        reference: &JointArray,
        t_event: f64,
    ) {
        for j in 0..JOINT_COUNT {
            self.note_joint(
                j,
                t_event,
                plan.position_clamped[j],
                SafetyEventKind::PositionClamped,
                controller.position_rad[j],
            );
            self.note_joint(
                j,
                t_event,
                plan.velocity_clamped[j],
                SafetyEventKind::VelocityClamped,
                plan.position_rad[j] - reference[j],
            );
            self.note_joint(
                j,
                t_event,
                plan.non_finite[j],
                SafetyEventKind::NonFiniteTarget,
                controller.position_rad[j],
            );
            self.note_joint(
                j,
                t_event,
                plan.stiffness_clamped[j],
                SafetyEventKind::StiffnessClamped,
                controller.stiffness[j],
            );
        }
    }

    fn note_joint(&mut self, j: usize, t: f64, active: bool, kind: SafetyEventKind, value: f64) {
        let flags = match kind {
            SafetyEventKind::PositionClamped => &mut self.position_clamp_active,
            SafetyEventKind::VelocityClamped => &mut self.velocity_clamp_active,
            SafetyEventKind::NonFiniteTarget => &mut self.non_finite_active,
            _ => &mut self.stiffness_clamp_active,
        };
        let was = flags[j];
        flags[j] = active;
        if active {
            self.events.bump(kind);
            if !was {
                self.log.push(t, kind, Some(j), value);
            }
        }
    }

    fn power_scale(&self, now: f64) -> f64 {
        match self.power {
            PowerPhase::Off => 0.0,
            PowerPhase::On => 1.0,
            PowerPhase::RampingUp => {
                let ramp = self.config.stiffness_ramp_up_s;
                if ramp > 0.0 {
                    ((now - self.power_since_s) / ramp).clamp(0.0, 1.0)
                } else {
                    1.0
                }
            }
            PowerPhase::RampingDown => {
                let ramp = self.config.stiffness_ramp_down_s;
                let s = if ramp > 0.0 {
                    1.0 - ((now - self.power_since_s) / ramp).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                s * self.ramp_down_from
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{RobotState, LOLA_JOINT_NAMES};
    use proptest::prelude::*;

    /// NAO limits from the bundled URDF (assets/nao/naoV50.urdf), matched by joint name.
    pub(crate) fn nao_limits() -> JointLimits {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/nao/naoV50.urdf");
        let path = path.to_string();
        let robot = urdf_rs::read_file(&path).unwrap();
        let mut min = [0.0; JOINT_COUNT];
        let mut max = [0.0; JOINT_COUNT];
        let mut vel = [0.0; JOINT_COUNT];
        let mut found = [false; JOINT_COUNT];
        for joint in &robot.joints {
            if let Some(j) = LOLA_JOINT_NAMES.iter().position(|n| *n == joint.name) {
                min[j] = joint.limit.lower;
                max[j] = joint.limit.upper;
                vel[j] = joint.limit.velocity;
                found[j] = true;
            }
        }
        assert!(
            found.iter().all(|f| *f),
            "joints missing in URDF: {found:?}"
        );
        JointLimits::new(min, max, vel).unwrap()
    }

    /// A stand pose: knees bent a little, arms down, clamped into the limits.
    pub(crate) fn stand_pose(limits: &JointLimits) -> JointArray {
        let mut p = [0.0; JOINT_COUNT];
        let set = |p: &mut JointArray, name: &str, v: f64| {
            if let Some(j) = crate::robot::joint_index(name) {
                p[j] = v;
            }
        };
        set(&mut p, "LShoulderPitch", 1.5);
        set(&mut p, "RShoulderPitch", 1.5);
        set(&mut p, "LShoulderRoll", 0.1);
        set(&mut p, "RShoulderRoll", -0.1);
        set(&mut p, "LHipPitch", -0.4);
        set(&mut p, "RHipPitch", -0.4);
        set(&mut p, "LKneePitch", 0.8);
        set(&mut p, "RKneePitch", 0.8);
        set(&mut p, "LAnklePitch", -0.4);
        set(&mut p, "RAnklePitch", -0.4);
        for (j, v) in p.iter_mut().enumerate() {
            *v = limits.clamp_position(j, *v);
        }
        p
    }

    fn config() -> SafetyConfig {
        let limits = nao_limits();
        let stand = stand_pose(&limits);
        let mut fallen = [0.0; JOINT_COUNT];
        for (j, v) in fallen.iter_mut().enumerate() {
            *v = limits.clamp_position(j, 0.0);
        }
        SafetyConfig::new(limits, stand, fallen)
    }

    fn upright_state(t: f64) -> RobotState {
        let mut s = RobotState {
            time_s: t,
            ..RobotState::default()
        };
        s.imu.accelerometer_mps2 = [0.0, 0.0, 9.81];
        s.fsr = crate::robot::FsrReading::from_array([0.6; 8]);
        s
    }

    fn tracking(pos: JointArray) -> ControllerOutput {
        ControllerOutput {
            position_rad: pos,
            stiffness: [1.0; JOINT_COUNT],
            input_fresh: true,
        }
    }

    /// Run a started layer for `seconds` at 12 ms with a fixed controller output.
    fn run(
        layer: &mut SafetyLayer,
        t: &mut f64,
        seconds: f64,
        c: &ControllerOutput,
    ) -> RobotCommand {
        let mut out = RobotCommand::default();
        let steps = (seconds / 0.012).round() as usize;
        for _ in 0..steps {
            *t += 0.012;
            layer.apply(&upright_state(*t), c, &mut out);
        }
        out
    }

    #[test]
    fn urdf_limits_look_like_a_nao() {
        let l = nao_limits();
        let j = crate::robot::joint_index("LShoulderPitch").unwrap();
        assert!((l.max_position_rad[j] - 2.08567).abs() < 1e-6);
        assert!((l.max_velocity_radps[j] - 8.26797).abs() < 1e-6);
        let k = crate::robot::joint_index("LKneePitch").unwrap();
        assert!(l.min_position_rad[k] < 0.0 && l.max_position_rad[k] > 2.0);
    }

    #[test]
    fn config_validation_rejects_bad_values() {
        let mut c = config();
        c.stand_pose_rad[10] = 10.0;
        assert!(matches!(
            SafetyLayer::new(c),
            Err(SafetyError::InvalidJointValue {
                field: "stand_pose_rad",
                joint: 10,
                ..
            })
        ));
        let mut c = config();
        c.dropout_hold_s = f64::NAN;
        assert!(SafetyLayer::new(c).is_err());
        let mut l = nao_limits();
        l.max_velocity_radps[3] = 0.0;
        assert!(
            JointLimits::new(l.min_position_rad, l.max_position_rad, l.max_velocity_radps).is_err()
        );
    }

    #[test]
    fn stiffness_ramps_up_and_down() {
        let mut layer = SafetyLayer::new(config()).unwrap();
        let stand = layer.config().stand_pose_rad;
        let c = tracking(stand);
        let mut t = 0.0;
        let out = run(&mut layer, &mut t, 0.1, &c);
        assert_eq!(out.stiffness, [0.0; JOINT_COUNT], "off before start");
        layer.start();
        let out = run(&mut layer, &mut t, 0.504, &c);
        // About half way up the 1 s ramp.
        assert!(
            (out.stiffness[0] - 0.5).abs() < 0.03,
            "{}",
            out.stiffness[0]
        );
        let out = run(&mut layer, &mut t, 0.6, &c);
        assert_eq!(out.stiffness[0], 1.0);
        assert_eq!(layer.power(), PowerPhase::On);
        layer.stop();
        let held = *layer.last_output_rad().unwrap();
        let out = run(&mut layer, &mut t, 0.504, &c);
        assert!(
            (out.stiffness[0] - 0.5).abs() < 0.03,
            "{}",
            out.stiffness[0]
        );
        assert_eq!(out.position_rad, held, "pose held while ramping down");
        let out = run(&mut layer, &mut t, 0.6, &c);
        assert_eq!(out.stiffness, [0.0; JOINT_COUNT]);
        assert_eq!(layer.power(), PowerPhase::Off);
        assert_eq!(layer.events().count(SafetyEventKind::RampUpStarted), 1);
        assert_eq!(layer.events().count(SafetyEventKind::RampDownStarted), 1);
        assert_eq!(layer.events().count(SafetyEventKind::StiffnessOff), 1);
    }

    /// A run whose input has not arrived yet (a live stream that starts seconds after the
    /// loop) holds the measured pose at the stand stiffness, then blends to the safe pose.
    /// (The layer used to hold the pose at stiffness 0, the stiffness it had never
    /// commanded: the simulated NAO collapsed backwards before the first frame came.)
    #[test]
    fn without_input_from_the_start_the_pose_is_held_stiff() {
        let mut c = config();
        c.stiffness_ramp_up_s = 0.05;
        c.dropout_hold_s = 0.5;
        let hold = c.dropout_hold_s;
        let stand_stiffness = c.stand_stiffness;
        let mut layer = SafetyLayer::new(c).unwrap();
        layer.start();
        let waiting = ControllerOutput {
            input_fresh: false,
            ..tracking([f64::NAN; JOINT_COUNT])
        };
        let mut out = RobotCommand::default();
        let mut t = 0.0;
        let mut measured = upright_state(t);
        measured.joints.position_rad = layer.config().stand_pose_rad;
        measured.joints.position_rad[2] += 0.05; // the left hip pitch as it settled
        let mut steps = 0;
        while t < hold * 0.9 {
            t += 0.012;
            measured.time_s = t;
            layer.apply(&measured, &waiting, &mut out);
            steps += 1;
            assert_eq!(layer.mode(), SafetyMode::DropoutHold);
            assert_eq!(out.position_rad[2], measured.joints.position_rad[2]);
        }
        assert!(steps > 10, "{steps} ticks");
        assert_eq!(out.stiffness, [stand_stiffness; JOINT_COUNT], "held stiff");
    }

    #[test]
    fn dropout_holds_then_reaches_stand_then_recovers() {
        let cfg = config();
        let (hold, blend) = (cfg.dropout_hold_s, cfg.dropout_blend_s);
        let mut layer = SafetyLayer::new(cfg).unwrap();
        let stand = layer.config().stand_pose_rad;
        let limits = layer.config().limits.clone();
        // A tracked pose away from the stand pose, inside the limits.
        let mut pose = stand;
        for j in 0..JOINT_COUNT {
            pose[j] =
                limits.clamp_position(j, stand[j] + 0.4 * if j % 2 == 0 { 1.0 } else { -1.0 });
        }
        layer.start();
        let mut t = 0.0;
        let out = run(&mut layer, &mut t, 2.0, &tracking(pose));
        assert_eq!(out.position_rad, pose);
        // Dropout.
        let lost = ControllerOutput {
            input_fresh: false,
            ..tracking([f64::NAN; JOINT_COUNT])
        };
        // t0: time of the first state without input.
        let t0 = t + 0.012;
        let mut out = RobotCommand::default();
        let mut reached_at = None;
        while t < t0 + hold + blend + 0.5 {
            t += 0.012;
            layer.apply(&upright_state(t), &lost, &mut out);
            if t - t0 < hold - 1e-9 {
                assert_eq!(out.position_rad, pose, "held during the hold time");
                assert_eq!(layer.mode(), SafetyMode::DropoutHold);
            }
            if reached_at.is_none() && out.position_rad == stand {
                reached_at = Some(t - t0);
            }
        }
        let reached = reached_at.unwrap();
        // Within hold + blend (plus one tick for the discrete mode switch).
        assert!(
            reached <= hold + blend + 0.012 + 1e-9,
            "stand after {reached} s"
        );
        assert!(reached >= hold, "stand after {reached} s");
        assert_eq!(layer.mode(), SafetyMode::SafeStand);
        assert_eq!(out.stiffness, [layer.config().stand_stiffness; JOINT_COUNT]);
        // Recovery: back to tracking the pose.
        let out = run(&mut layer, &mut t, 1.0, &tracking(pose));
        assert_eq!(layer.mode(), SafetyMode::Tracking);
        assert_eq!(out.position_rad, pose);
        let ev = layer.events();
        assert_eq!(ev.count(SafetyEventKind::DropoutStarted), 1);
        assert_eq!(ev.count(SafetyEventKind::BlendToStandStarted), 1);
        assert_eq!(ev.count(SafetyEventKind::SafeStandReached), 1);
        assert_eq!(ev.count(SafetyEventKind::InputRecovered), 1);
        assert_eq!(ev.count(SafetyEventKind::TrackingResumed), 1);
        let kinds: Vec<_> = layer.log().since(0).map(|e| e.kind).collect();
        let i_drop = kinds
            .iter()
            .position(|k| *k == SafetyEventKind::DropoutStarted)
            .unwrap();
        let i_stand = kinds
            .iter()
            .position(|k| *k == SafetyEventKind::SafeStandReached)
            .unwrap();
        assert!(i_drop < i_stand);
    }

    #[test]
    fn short_dropout_recovers_without_reaching_stand() {
        let mut layer = SafetyLayer::new(config()).unwrap();
        let stand = layer.config().stand_pose_rad;
        layer.start();
        let mut t = 0.0;
        let mut pose = stand;
        pose[0] = 0.5;
        run(&mut layer, &mut t, 1.5, &tracking(pose));
        let lost = ControllerOutput {
            input_fresh: false,
            ..tracking(pose)
        };
        let out = run(&mut layer, &mut t, 0.06, &lost);
        assert_eq!(out.position_rad, pose);
        let out = run(&mut layer, &mut t, 0.6, &tracking(pose));
        assert_eq!(out.position_rad, pose);
        assert_eq!(
            layer.events().count(SafetyEventKind::BlendToStandStarted),
            0
        );
    }

    #[test]
    fn fall_detection_latches_low_stiffness_pose() {
        let mut layer = SafetyLayer::new(config()).unwrap();
        let stand = layer.config().stand_pose_rad;
        let fallen = layer.config().fallen_pose_rad;
        layer.start();
        let mut t = 0.0;
        run(&mut layer, &mut t, 1.5, &tracking(stand));
        let mut out = RobotCommand::default();
        for _ in 0..100 {
            t += 0.012;
            let mut s = upright_state(t);
            s.imu.torso_angles_rad = [0.0, 1.2];
            layer.apply(&s, &tracking(stand), &mut out);
        }
        assert_eq!(layer.mode(), SafetyMode::Fallen);
        assert_eq!(out.position_rad, fallen);
        assert_eq!(
            out.stiffness,
            [layer.config().fallen_stiffness; JOINT_COUNT]
        );
        assert_eq!(out.leds.chest_rgb, [1.0, 0.0, 0.0]);
        // Upright again: still latched until reset.
        let out = run(&mut layer, &mut t, 0.5, &tracking(stand));
        assert_eq!(layer.mode(), SafetyMode::Fallen);
        assert_eq!(out.position_rad, fallen);
        layer.reset_fall();
        run(&mut layer, &mut t, 2.0, &tracking(stand));
        assert_eq!(layer.mode(), SafetyMode::Tracking);
        assert_eq!(layer.events().count(SafetyEventKind::FallDetected), 1);
        assert_eq!(layer.events().count(SafetyEventKind::FallReset), 1);
    }

    #[test]
    fn sensor_sanity_flags_and_imu_timeout() {
        let mut layer = SafetyLayer::new(config()).unwrap();
        let stand = layer.config().stand_pose_rad;
        layer.start();
        let mut t = 0.0;
        run(&mut layer, &mut t, 1.5, &tracking(stand));
        let mut out = RobotCommand::default();
        t += 0.012;
        let mut s = upright_state(t);
        s.fsr.left.front_left_kg = f64::NAN;
        let st = layer.apply(&s, &tracking(stand), &mut out);
        assert!(!st.fsr_valid && st.imu_valid);
        for _ in 0..20 {
            t += 0.012;
            let mut s = upright_state(t);
            s.imu.gyroscope_radps[2] = 1.0e6;
            let st = layer.apply(&s, &tracking(stand), &mut out);
            assert!(!st.imu_valid);
        }
        // 240 ms of invalid IMU > 100 ms timeout: treated as a dropout.
        assert_ne!(layer.mode(), SafetyMode::Tracking);
        assert_eq!(layer.events().count(SafetyEventKind::FsrInvalid), 1);
        assert_eq!(layer.events().count(SafetyEventKind::ImuInvalid), 20);
        assert!(layer.events().count(SafetyEventKind::ImuTimeout) >= 1);
        // Only the onset is logged.
        let imu_logged = layer
            .log()
            .since(0)
            .filter(|e| e.kind == SafetyEventKind::ImuInvalid)
            .count();
        assert_eq!(imu_logged, 1);
    }

    #[test]
    fn event_log_ring_keeps_latest() {
        let mut log = EventLog::with_capacity(4);
        for i in 0..10 {
            log.push(i as f64, SafetyEventKind::DtClamped, None, 0.0);
        }
        let seqs: Vec<u64> = log.since(0).map(|e| e.seq).collect();
        assert_eq!(seqs, vec![6, 7, 8, 9]);
        let seqs: Vec<u64> = log.since(8).map(|e| e.seq).collect();
        assert_eq!(seqs, vec![8, 9]);
        assert_eq!(log.since(10).count(), 0);
        assert_eq!(log.len(), 4);
    }

    fn wild_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            6 => -3.0f64..3.0,
            1 => -1.0e300f64..1.0e300,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(f64::NEG_INFINITY),
            1 => any::<f64>(),
        ]
    }

    fn wild_dt() -> impl Strategy<Value = f64> {
        prop_oneof![
            6 => 0.0f64..0.03,
            1 => 0.03f64..5.0,
            1 => -1.0f64..0.0,
            1 => Just(f64::NAN),
            1 => Just(0.0),
        ]
    }

    #[derive(Clone, Debug)]
    struct Step {
        dt: f64,
        target: JointArray,
        stiffness: JointArray,
        fresh: bool,
        angles: [f64; 2],
        measured: JointArray,
    }

    fn step_strategy() -> impl Strategy<Value = Step> {
        (
            wild_dt(),
            prop::array::uniform25(wild_f64()),
            prop::array::uniform25(wild_f64()),
            prop::bool::weighted(0.9),
            prop::array::uniform2(prop_oneof![9 => -0.3f64..0.3, 1 => wild_f64()]),
            prop::array::uniform25(wild_f64()),
        )
            .prop_map(|(dt, target, stiffness, fresh, angles, measured)| Step {
                dt,
                target,
                stiffness,
                fresh,
                angles,
                measured,
            })
    }

    /// Drive a fresh layer (NAO URDF limits) through `steps` and check the invariants of
    /// every command: inside the position limits, moved at most `v_max × dt` (dt from the true
    /// state times, capped at `max_dt_s`, 0 when the time is invalid), stiffness in range.
    /// `action(i)`: 1 = start, 2 = stop, 3 = reset fall. Returns the number of commands checked.
    fn run_and_check(
        steps: impl Iterator<Item = Step>,
        action: impl Fn(usize) -> u8,
    ) -> Result<usize, TestCaseError> {
        let cfg = config();
        let limits = cfg.limits.clone();
        let max_dt = cfg.max_dt_s;
        let max_k = cfg.max_stiffness;
        let mut layer = SafetyLayer::new(cfg).unwrap();
        let mut out = RobotCommand::default();
        let mut t = 0.0f64;
        let mut prev_t: Option<f64> = None;
        let mut prev_pos: Option<JointArray> = None;
        let mut checked = 0;
        for (i, st) in steps.enumerate() {
            match action(i) {
                1 => layer.start(),
                2 => layer.stop(),
                3 => layer.reset_fall(),
                _ => {}
            }
            // The state clock advances by dt; a NaN dt gives a NaN time this tick.
            let time_s = if st.dt.is_nan() { f64::NAN } else { t + st.dt };
            let mut s = upright_state(time_s);
            s.imu.torso_angles_rad = st.angles;
            s.joints.position_rad = st.measured;
            let c = ControllerOutput {
                position_rad: st.target,
                stiffness: st.stiffness,
                input_fresh: st.fresh,
            };
            layer.apply(&s, &c, &mut out);
            let dt_true = match (prev_t, time_s.is_finite()) {
                (Some(p), true) => (time_s - p).clamp(0.0, max_dt),
                _ => 0.0,
            };
            prop_assert!(
                limits.contains(&out.position_rad),
                "step {i}: {:?}",
                out.position_rad
            );
            for j in 0..JOINT_COUNT {
                let k = out.stiffness[j];
                prop_assert!(k.is_finite() && (0.0..=max_k).contains(&k), "stiffness {k}");
                if let Some(p) = prev_pos {
                    let dv = (out.position_rad[j] - p[j]).abs();
                    prop_assert!(
                        dv <= limits.max_velocity_radps[j] * dt_true + 1e-12,
                        "step {i} joint {j}: moved {dv} in {dt_true} s"
                    );
                }
            }
            if time_s.is_finite() {
                prev_t = Some(time_s);
                t = time_s;
            }
            prev_pos = Some(out.position_rad);
            checked += 1;
        }
        Ok(checked)
    }

    /// xorshift64 source of wild values for the 10^5-output sweep.
    struct Wild(u64);

    impl Wild {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
        fn unit(&mut self) -> f64 {
            (self.next() >> 11) as f64 / (1u64 << 53) as f64
        }
        fn value(&mut self) -> f64 {
            match self.next() % 16 {
                0 => f64::NAN,
                1 => f64::INFINITY,
                2 => f64::NEG_INFINITY,
                3 => f64::from_bits(self.next()),
                4 => (self.unit() - 0.5) * 2.0e300,
                5 => (self.unit() - 0.5) * 2.0e3,
                _ => (self.unit() - 0.5) * 6.0,
            }
        }
        fn dt(&mut self) -> f64 {
            match self.next() % 20 {
                0 => f64::NAN,
                1 => -self.unit(),
                2 => 5.0 * self.unit(),
                3 => 0.0,
                _ => 0.024 * self.unit(),
            }
        }
        fn step(&mut self, fresh: bool) -> Step {
            let mut target = [0.0; JOINT_COUNT];
            let mut stiffness = [0.0; JOINT_COUNT];
            let mut measured = [0.0; JOINT_COUNT];
            for j in 0..JOINT_COUNT {
                target[j] = self.value();
                stiffness[j] = self.value();
                measured[j] = self.value();
            }
            let angles = if self.next().is_multiple_of(50) {
                [self.value(), self.value()]
            } else {
                [0.2 * (self.unit() - 0.5), 0.2 * (self.unit() - 0.5)]
            };
            Step {
                dt: self.dt(),
                target,
                stiffness,
                fresh,
                angles,
                measured,
            }
        }
    }

    #[test]
    fn sweep_1e5_random_controller_outputs_stay_within_limits() {
        // 100 seeded sequences × 1000 ticks = 10^5 random controller outputs, with input
        // dropouts in bursts, falls, start/stop and fall resets at random ticks.
        let mut total = 0;
        for seed in 1..=100u64 {
            let mut wild = Wild(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
            let mut plan = Wild(seed ^ 0xdead_beef);
            let actions: Vec<u8> = (0..1000)
                .map(|i| {
                    if i == 3 {
                        1
                    } else {
                        match plan.next() % 200 {
                            0 => 1,
                            1 => 2,
                            2 => 3,
                            _ => 0,
                        }
                    }
                })
                .collect();
            let mut fresh = true;
            let steps: Vec<Step> = (0..1000)
                .map(|_| {
                    if wild.next().is_multiple_of(40) {
                        fresh = !fresh;
                    }
                    wild.step(fresh)
                })
                .collect();
            let checked = run_and_check(steps.into_iter(), |i| actions[i])
                .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
            total += checked;
        }
        assert_eq!(total, 100_000);
    }

    proptest! {
        // Shrinkable companion of the sweep: structured random sequences.
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn prop_commands_stay_within_position_and_velocity_limits(
            steps in prop::collection::vec(step_strategy(), 150),
            start_at in 0usize..20,
            stop_at in 60usize..200,
            reset_at in 0usize..150,
        ) {
            let n = run_and_check(steps.into_iter(), |i| {
                if i == start_at { 1 } else if i == stop_at { 2 } else if i == reset_at { 3 } else { 0 }
            })?;
            prop_assert_eq!(n, 150);
        }
    }
}
