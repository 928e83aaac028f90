//! # Robot hardware abstraction: capability traits, per-cycle state and command
//!
//! This module is the boundary between the Mimic controller and a robot body. Three backends
//! implement [`RobotInterface`]: the LoLA backend for a real NAO V6 ([`lola::LolaBackend`]), the
//! mock LoLA server used in tests ([`mock::MockLolaServer`], spoken to through the same
//! `LolaBackend`), and the simulated NAO (balance issue, written elsewhere). Between the
//! controller and any of them sits the [`safety::SafetyLayer`].
//!
//! Conventions:
//! * joints are always indexed in the LoLA order [`LOLA_JOINT_NAMES`] ([`JOINT_COUNT`] = 25),
//!   held in a plain [`JointArray`] (`[f64; 25]`); positions in radians, velocities in rad/s,
//!   stiffness as a fraction in `[0, 1]`, motor currents in amperes, temperatures in °C;
//! * IMU: accelerometer in m/s² (reads about +9.81 on z when upright and still), gyroscope in
//!   rad/s, torso angles in radians (`[x (roll), y (pitch)]`, both zero when upright);
//! * FSR values are in **kilograms** as LoLA reports them (the ROS `nao_lola` documentation
//!   gives kg per sensor); use [`FsrReading::total_n`] for newtons (×[`STANDARD_GRAVITY_MPS2`]);
//! * battery charge is a fraction in `[0, 1]`, current in A (negative when discharging);
//!   the raw status word is kept as LoLA sends it (see `lola::ChargingFlag`);
//! * time: [`RobotState::time_s`] is the clock of the current state, seconds since the backend
//!   started (monotonic), and [`RobotState::cycle`] counts state messages from 0;
//! * one state in, one command out: after every [`RobotInterface::wait_for_state`] the caller
//!   sends exactly one [`RobotCommand`] (backends enforce or repair this, see `lola`).
//!
//! Nothing here allocates per cycle: states and commands are fixed-size arrays, and the only
//! strings ([`RobotIdentity`]) are rewritten in place only when they change.
//!
//! A loop against the mock LoLA server (on the robot: `LolaConfig::default()`, which uses
//! `/tmp/robocup`):
//!
//! ```
//! use mimic_core::robot::lola::{LolaBackend, LolaConfig};
//! use mimic_core::robot::mock::{MockConfig, MockLolaServer};
//! use mimic_core::robot::{RobotCommand, RobotInterface};
//!
//! let path = std::env::temp_dir().join(format!("mimic-doc-{}.sock", std::process::id()));
//! let mut mock_config = MockConfig::new(&path);
//! mock_config.max_cycles = Some(3);
//! let server = MockLolaServer::start(mock_config)?;
//! let mut robot = LolaBackend::connect(LolaConfig::with_socket_path(&path))?;
//! for _ in 0..3 {
//!     let state = robot.wait_for_state()?;
//!     let mut command = RobotCommand::default();
//!     command.position_rad = state.joints.position_rad;
//!     robot.send_command(&command)?;
//! }
//! drop(robot);
//! let report = server.stop();
//! assert_eq!(report.commands.len(), 3);
//! # Ok::<(), mimic_core::robot::RobotError>(())
//! ```

pub mod lola;
pub mod mock;
pub mod preflight;
pub mod safety;

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Number of joints in the LoLA joint order.
pub const JOINT_COUNT: usize = 25;

/// Standard gravity (m/s²), used to convert FSR kilograms to newtons.
pub const STANDARD_GRAVITY_MPS2: f64 = 9.806_65;

/// Joint names in the order of every LoLA `Position`/`Stiffness`/`Current`/`Temperature`/
/// `Status` array (NAO V6; there is no `RHipYawPitch`: it is coupled to `LHipYawPitch`).
pub const LOLA_JOINT_NAMES: [&str; JOINT_COUNT] = crate::kinematics::NAO_LOLA_JOINT_ORDER;

/// One value per joint, in the LoLA order.
pub type JointArray = [f64; JOINT_COUNT];

/// Index of a joint name in [`LOLA_JOINT_NAMES`].
pub fn joint_index(name: &str) -> Option<usize> {
    LOLA_JOINT_NAMES.iter().position(|n| *n == name)
}

/// Measured joint state.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointSensors {
    /// Measured joint angles (rad).
    pub position_rad: JointArray,
    /// Stiffness currently applied by the motor boards, `[0, 1]`.
    pub stiffness: JointArray,
    /// Motor currents (A).
    pub current_a: JointArray,
    /// Motor temperatures (°C).
    pub temperature_c: JointArray,
    /// Thermal status per joint as LoLA reports it (0 normal, 1 hot, 2 very hot, 3 critical).
    pub status: [i32; JOINT_COUNT],
}

/// The four force-sensitive resistors of one foot (kg, as LoLA reports them).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FootFsr {
    /// Front left sensor (kg).
    pub front_left_kg: f64,
    /// Front right sensor (kg).
    pub front_right_kg: f64,
    /// Rear left sensor (kg).
    pub rear_left_kg: f64,
    /// Rear right sensor (kg).
    pub rear_right_kg: f64,
}

impl FootFsr {
    /// The four values in LoLA order (FL, FR, RL, RR).
    pub fn as_array(&self) -> [f64; 4] {
        [
            self.front_left_kg,
            self.front_right_kg,
            self.rear_left_kg,
            self.rear_right_kg,
        ]
    }

    /// Build from LoLA order (FL, FR, RL, RR).
    pub fn from_array(values: [f64; 4]) -> Self {
        Self {
            front_left_kg: values[0],
            front_right_kg: values[1],
            rear_left_kg: values[2],
            rear_right_kg: values[3],
        }
    }

    /// Sum of the four sensors (kg).
    pub fn total_kg(&self) -> f64 {
        self.front_left_kg + self.front_right_kg + self.rear_left_kg + self.rear_right_kg
    }
}

/// Both feet's FSRs. LoLA order: left FL, FR, RL, RR, then right FL, FR, RL, RR.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FsrReading {
    /// Left foot (kg).
    pub left: FootFsr,
    /// Right foot (kg).
    pub right: FootFsr,
}

impl FsrReading {
    /// All eight values in LoLA order.
    pub fn as_array(&self) -> [f64; 8] {
        let l = self.left.as_array();
        let r = self.right.as_array();
        [l[0], l[1], l[2], l[3], r[0], r[1], r[2], r[3]]
    }

    /// Build from the eight values in LoLA order.
    pub fn from_array(v: [f64; 8]) -> Self {
        Self {
            left: FootFsr::from_array([v[0], v[1], v[2], v[3]]),
            right: FootFsr::from_array([v[4], v[5], v[6], v[7]]),
        }
    }

    /// Total load on both feet (kg).
    pub fn total_kg(&self) -> f64 {
        self.left.total_kg() + self.right.total_kg()
    }

    /// Total load on both feet converted to newtons.
    pub fn total_n(&self) -> f64 {
        self.total_kg() * STANDARD_GRAVITY_MPS2
    }
}

/// Inertial measurement unit of the torso.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ImuReading {
    /// Linear acceleration in the torso frame (m/s²), `[x, y, z]`.
    pub accelerometer_mps2: [f64; 3],
    /// Angular velocity in the torso frame (rad/s), `[x, y, z]`.
    pub gyroscope_radps: [f64; 3],
    /// Torso orientation estimate (rad), `[x (roll), y (pitch)]`, zero when upright.
    pub torso_angles_rad: [f64; 2],
}

/// Battery state.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BatteryReading {
    /// State of charge, fraction in `[0, 1]`.
    pub charge_fraction: f64,
    /// Battery current (A), negative while discharging.
    pub current_a: f64,
    /// Raw status word as LoLA sends it (bit flags, sent as a float).
    pub status_raw: f64,
    /// Battery temperature as LoLA sends it (documented as °C; some teams report values
    /// around 3 that are clearly not °C, so treat it as indicative only).
    pub temperature: f64,
    /// Charging flag derived from `status_raw` with the configured `lola::ChargingFlag`.
    pub charging: bool,
}

/// The robot's identity strings (LoLA `RobotConfig`: body id, body version, head id, head
/// version).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RobotIdentity {
    /// Body serial id (20 characters on a NAO V6).
    pub body_id: String,
    /// Body version string (e.g. `6.0.0`).
    pub body_version: String,
    /// Head serial id (20 characters on a NAO V6).
    pub head_id: String,
    /// Head version string.
    pub head_version: String,
}

impl RobotIdentity {
    /// Overwrite the four strings, touching (and possibly allocating) only those that changed.
    pub fn update_from(&mut self, values: [&str; 4]) {
        let fields = [
            &mut self.body_id,
            &mut self.body_version,
            &mut self.head_id,
            &mut self.head_version,
        ];
        for (field, value) in fields.into_iter().zip(values) {
            if field.as_str() != value {
                field.clear();
                field.push_str(value);
            }
        }
    }

    /// The four strings in LoLA order.
    pub fn as_array(&self) -> [&str; 4] {
        [
            self.body_id.as_str(),
            self.body_version.as_str(),
            self.head_id.as_str(),
            self.head_version.as_str(),
        ]
    }
}

/// Everything the robot reports in one cycle.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RobotState {
    /// Index of this state message since the backend started (0-based, counts every message
    /// the backend received, including faulty ones it had to skip).
    pub cycle: u64,
    /// Time of this state (s): for LoLA, monotonic seconds since the backend connected, taken
    /// when the whole message had arrived; for a simulation, the simulated time.
    pub time_s: f64,
    /// Joint sensors.
    pub joints: JointSensors,
    /// Foot force-sensitive resistors (kg).
    pub fsr: FsrReading,
    /// Torso IMU.
    pub imu: ImuReading,
    /// Battery.
    pub battery: BatteryReading,
    /// Sonar distances (m), `[left, right]`.
    pub sonar_m: [f64; 2],
    /// Touch sensors as LoLA sends them (1.0 pressed), in LoLA order: chest button, head
    /// front, middle, rear, left foot bumper left, right, left hand back, left, right, right
    /// foot bumper left, right, right hand back, left, right.
    pub touch: [f64; 14],
    /// Identity strings.
    pub identity: RobotIdentity,
}

/// A touch reading at or above this is a press (LoLA reports 0 or 1).
pub const TOUCH_PRESSED: f64 = 0.5;

impl RobotState {
    /// Whether the chest button (`touch[0]`) is pressed.
    pub fn chest_button_pressed(&self) -> bool {
        self.touch.first().is_some_and(|&v| v >= TOUCH_PRESSED)
    }
}

/// The pressure centre of the soles selected by `include` (`[left, right]`): their own
/// centres `sole_cop_in_world` weighted by their forces `sole_force_n`; `None` when the
/// selected soles carry under a micronewton.
pub fn pressure_centre(
    sole_force_n: [f64; 2],
    sole_cop_in_world: [Option<crate::spatial::Vec2>; 2],
    include: [bool; 2],
) -> Option<crate::spatial::Vec2> {
    let mut weighted = crate::spatial::Vec2::zeros();
    let mut total_n = 0.0;
    for ((f, c), on) in sole_force_n.iter().zip(sole_cop_in_world).zip(include) {
        if let (true, Some(c)) = (on, c) {
            weighted += c * *f;
            total_n += f;
        }
    }
    (total_n > 1e-6).then(|| weighted / total_n)
}

/// LED intensities in `[0, 1]`, arrays in the LoLA index order of each key.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Leds {
    /// Chest RGB.
    pub chest_rgb: [f64; 3],
    /// Left ear, 10 intensities (LoLA order 0°, 36°, … 324°).
    pub left_ear: [f64; 10],
    /// Right ear, 10 intensities (LoLA order 324°, 288°, … 0°).
    pub right_ear: [f64; 10],
    /// Left eye, 8 reds then 8 greens then 8 blues (LoLA order 45°, 0°, 315°, … 90°).
    pub left_eye: [f64; 24],
    /// Right eye, 8 reds then 8 greens then 8 blues (LoLA order 0°, 45°, … 315°).
    pub right_eye: [f64; 24],
    /// Left foot RGB.
    pub left_foot_rgb: [f64; 3],
    /// Right foot RGB.
    pub right_foot_rgb: [f64; 3],
    /// Skull, 12 intensities in LoLA order.
    pub skull: [f64; 12],
}

/// What the controller sends each cycle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotCommand {
    /// Joint position targets (rad).
    pub position_rad: JointArray,
    /// Joint stiffness, `[0, 1]`.
    pub stiffness: JointArray,
    /// LEDs.
    pub leds: Leds,
    /// Sonar enable flags `[left, right]` (LoLA `Sonar` command key).
    pub sonar_enabled: [bool; 2],
}

impl Default for RobotCommand {
    /// Zero positions, zero stiffness (motors limp), LEDs off, sonars on.
    fn default() -> Self {
        Self {
            position_rad: [0.0; JOINT_COUNT],
            stiffness: [0.0; JOINT_COUNT],
            leds: Leds::default(),
            sonar_enabled: [true; 2],
        }
    }
}

/// Read access to measured joints.
pub trait JointSensing {
    /// Measured joint state.
    fn joints(&self) -> &JointSensors;
}

/// Read access to the foot force sensors.
pub trait ForceSensing {
    /// FSR values (kg).
    fn fsr(&self) -> &FsrReading;
}

/// Read access to the torso IMU.
pub trait InertialSensing {
    /// IMU values.
    fn imu(&self) -> &ImuReading;
}

/// Read access to battery and joint temperatures.
pub trait PowerSensing {
    /// Battery values.
    fn battery(&self) -> &BatteryReading;
    /// Joint temperatures (°C).
    fn joint_temperature_c(&self) -> &JointArray;
}

/// The clock of a state.
pub trait StateClock {
    /// Time of the state (s).
    fn time_s(&self) -> f64;
    /// Message index of the state.
    fn cycle(&self) -> u64;
}

impl JointSensing for RobotState {
    fn joints(&self) -> &JointSensors {
        &self.joints
    }
}

impl ForceSensing for RobotState {
    fn fsr(&self) -> &FsrReading {
        &self.fsr
    }
}

impl InertialSensing for RobotState {
    fn imu(&self) -> &ImuReading {
        &self.imu
    }
}

impl PowerSensing for RobotState {
    fn battery(&self) -> &BatteryReading {
        &self.battery
    }
    fn joint_temperature_c(&self) -> &JointArray {
        &self.joints.temperature_c
    }
}

impl StateClock for RobotState {
    fn time_s(&self) -> f64 {
        self.time_s
    }
    fn cycle(&self) -> u64 {
        self.cycle
    }
}

/// Which parts of [`RobotState`] a backend really measures (a simulation may not model the
/// battery or sonars; those fields then stay at their defaults).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Capabilities {
    /// Joint position/stiffness/current/temperature/status.
    pub joints: bool,
    /// Foot FSRs.
    pub fsr: bool,
    /// Accelerometer, gyroscope, torso angles.
    pub imu: bool,
    /// Battery.
    pub battery: bool,
    /// Sonars.
    pub sonar: bool,
    /// Touch sensors.
    pub touch: bool,
    /// LEDs are shown.
    pub leds: bool,
}

impl Capabilities {
    /// Everything (a real NAO V6 or the mock LoLA server).
    pub const ALL: Capabilities = Capabilities {
        joints: true,
        fsr: true,
        imu: true,
        battery: true,
        sonar: true,
        touch: true,
        leds: true,
    };
}

/// Counters of the link between controller and robot.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LinkStats {
    /// State messages decoded successfully.
    pub states_received: u64,
    /// Messages that stopped short of the full frame (then a silence), skipped.
    pub truncated_states: u64,
    /// Full frames that did not decode as a LoLA state map, skipped.
    pub malformed_states: u64,
    /// States that arrived later than the late threshold after the previous one.
    pub late_states: u64,
    /// `wait_for_state` calls that timed out with no data at all.
    pub timeouts: u64,
    /// Commands written to the robot (caller's and automatic).
    pub commands_sent: u64,
    /// Commands the backend sent itself (last command repeated) because the caller skipped a
    /// cycle, keeping one command per state.
    pub auto_replies: u64,
    /// `send_command` calls refused because no state was waiting for an answer.
    pub rejected_commands: u64,
    /// Bytes discarded while resynchronising after a faulty message.
    pub drained_bytes: u64,
    /// Time between the last two states (s).
    pub last_inter_arrival_s: f64,
    /// Largest time between two consecutive states (s).
    pub max_inter_arrival_s: f64,
    /// Times the link was connected again after it closed.
    #[serde(default)]
    pub reconnects: u64,
}

/// Errors of the robot module.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// Could not connect to the robot socket.
    #[error("cannot connect to robot socket {path}: {source}")]
    Connect {
        /// Socket path.
        path: PathBuf,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// Socket I/O failed.
    #[error("robot socket {operation} failed at cycle {cycle}: {source}")]
    Io {
        /// What was being done (`read state`, `write command`, ...).
        operation: &'static str,
        /// Message index at the time.
        cycle: u64,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The robot closed the connection.
    #[error("robot closed the connection at cycle {cycle}")]
    Disconnected {
        /// Message index at the time.
        cycle: u64,
    },
    /// No state arrived in time.
    #[error("no robot state within {waited_s} s (after cycle {cycle})")]
    Timeout {
        /// Message index of the last state.
        cycle: u64,
        /// How long the backend waited (s).
        waited_s: f64,
    },
    /// A state message stopped before its full size; the cycle was skipped.
    #[error(
        "truncated state message at cycle {cycle}: {received_bytes} of {expected_bytes} bytes"
    )]
    TruncatedState {
        /// Message index.
        cycle: u64,
        /// Bytes received.
        received_bytes: usize,
        /// Full frame size.
        expected_bytes: usize,
    },
    /// A state message did not decode as a LoLA map; the cycle was skipped.
    #[error("malformed state message at cycle {cycle}: {source}")]
    MalformedState {
        /// Message index.
        cycle: u64,
        /// Decoder error.
        #[source]
        source: rmp_serde::decode::Error,
    },
    /// A message could not be encoded.
    #[error("cannot encode {what}: {source}")]
    Encode {
        /// `state` or `command`.
        what: &'static str,
        /// Encoder error.
        #[source]
        source: rmp_serde::encode::Error,
    },
    /// An encoded state does not fit the fixed LoLA frame.
    #[error("encoded state is {bytes} bytes, more than the {limit}-byte LoLA frame")]
    OversizedState {
        /// Encoded size.
        bytes: usize,
        /// Frame size.
        limit: usize,
    },
    /// `send_command` without a state waiting for its answer (one command per state).
    #[error("command without a pending state (cycle {cycle}): one command per state")]
    CommandWithoutState {
        /// Message index of the last state.
        cycle: u64,
    },
    /// A configuration value is out of range.
    #[error("invalid robot configuration: {field} {reason}")]
    InvalidConfig {
        /// Field name.
        field: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
    /// A simulated robot could not be rebuilt standing.
    #[error("cannot respawn the simulated robot: {message}")]
    Respawn {
        /// Why.
        message: String,
    },
    /// The mock server could not be set up.
    #[error("mock LoLA server at {path}: {source}")]
    MockSetup {
        /// Socket path.
        path: PathBuf,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
}

/// A robot body the controller can drive: one state in, one command out.
///
/// Contract: call [`wait_for_state`](RobotInterface::wait_for_state), then
/// [`send_command`](RobotInterface::send_command) exactly once. A `wait_for_state` that fails
/// with a skipped-cycle error (`TruncatedState`, `MalformedState`) still leaves a reply owed:
/// the caller may send a (safe) command, or call `wait_for_state` again and let the backend
/// repeat the last command. Fatal errors are `Connect`, `Io` and `Disconnected`.
pub trait RobotInterface {
    /// Block until the next state and return it (valid until the next call).
    fn wait_for_state(&mut self) -> Result<&RobotState, RobotError>;
    /// Send the answer to the last state.
    fn send_command(&mut self, command: &RobotCommand) -> Result<(), RobotError>;
    /// Which sensors are real.
    fn capabilities(&self) -> Capabilities;
    /// Nominal time between states (s): 0.012 for LoLA.
    fn nominal_cycle_s(&self) -> f64;
    /// Link counters.
    fn link_stats(&self) -> LinkStats;
    /// What only a simulator knows (contact forces, true poses), as of the state just
    /// answered; `None` on a real robot (the default).
    fn ground_truth(&self) -> Option<GroundTruth> {
        None
    }
    /// A simulator stands the robot up again where it began (after a fall) and returns the
    /// state it answers now, the command still owed; a real robot cannot (`None`, the
    /// default).
    fn respawn(&mut self) -> Result<Option<&RobotState>, RobotError> {
        Ok(None)
    }
    /// After [`RobotError::Disconnected`]: connect to the robot again, trying for up to
    /// `timeout_s`. `Ok(true)` once connected (the next state comes from the new link),
    /// `Ok(false)` when the time ran out or this robot cannot reconnect (the default).
    fn reconnect(&mut self, _timeout_s: f64) -> Result<bool, RobotError> {
        Ok(false)
    }
}

/// A simulated robot's ground truth after one control period: what the figures of a run are
/// measured against (the controller itself only sees [`RobotState`]).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct GroundTruth {
    /// Normal force on each sole `[left, right]` over the period (N).
    pub sole_force_n: [f64; 2],
    /// Centre of pressure of the contact forces (world XY, m); `None` without contact.
    pub cop_in_world: Option<crate::spatial::Vec2>,
    /// Each sole's own centre of pressure `[left, right]` (world XY, m); `None` for a sole
    /// without contact force.
    pub sole_cop_in_world: [Option<crate::spatial::Vec2>; 2],
    /// Pose of each sole frame `[left, right]` in the world.
    pub world_from_sole: [crate::spatial::Iso3; 2],
    /// Torso pose in the world.
    pub world_from_torso: crate::spatial::Iso3,
    /// Whole-body centre of mass (world, m).
    pub com_in_world: crate::spatial::Vec3,
    /// Tilt of the torso's up axis from the vertical (rad).
    pub torso_tilt_rad: f64,
    /// The simulator's fall criterion holds (torso too low or too tilted).
    pub fallen: bool,
}

/// `Ok` when `value` is finite and positive, else [`RobotError::InvalidConfig`] naming `field`.
pub(crate) fn require_positive(field: &'static str, value: f64) -> Result<(), RobotError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(RobotError::InvalidConfig {
            field,
            reason: "must be finite and > 0",
        })
    }
}

/// A NAO stand pose in LoLA order (knees bent 0.8 rad, torso upright, arms down at the sides).
pub fn nao_stand_pose() -> JointArray {
    let mut q = [0.0; JOINT_COUNT];
    let set = |q: &mut JointArray, name: &str, v: f64| {
        if let Some(i) = joint_index(name) {
            if let Some(x) = q.get_mut(i) {
                *x = v;
            }
        }
    };
    for (side, s) in [("L", 1.0), ("R", -1.0)] {
        set(&mut q, &format!("{side}HipPitch"), -0.4);
        set(&mut q, &format!("{side}KneePitch"), 0.8);
        set(&mut q, &format!("{side}AnklePitch"), -0.4);
        set(&mut q, &format!("{side}ShoulderPitch"), 1.45);
        set(&mut q, &format!("{side}ShoulderRoll"), 0.2 * s);
        set(&mut q, &format!("{side}ElbowYaw"), -1.2 * s);
        set(&mut q, &format!("{side}ElbowRoll"), -0.5 * s);
    }
    q
}

/// A NAO crouch in LoLA order: hips −1.0, knees 2.0, ankles −1.0 rad (thigh and tibia are
/// nearly equally long, so the hip stays over the ankle with the torso upright and the soles
/// flat; the hips 7.6 cm lower than in [`nao_stand_pose`]), arms as in the stand. The safe
/// pose of the real robot when its motion input is lost.
pub fn nao_crouch_pose() -> JointArray {
    let mut q = nao_stand_pose();
    for (name, v) in [("HipPitch", -1.0), ("KneePitch", 2.0), ("AnklePitch", -1.0)] {
        for side in ["L", "R"] {
            if let Some(x) = joint_index(&format!("{side}{name}")).and_then(|i| q.get_mut(i)) {
                *x = v;
            }
        }
    }
    q
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_names_are_unique_and_indexed() {
        for (i, name) in LOLA_JOINT_NAMES.iter().enumerate() {
            assert_eq!(joint_index(name), Some(i));
        }
        assert_eq!(joint_index("RHipYawPitch"), None);
        assert_eq!(joint_index("LHipYawPitch"), Some(7));
        assert_eq!(joint_index("RHand"), Some(24));
    }

    #[test]
    fn fsr_array_order_round_trips() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0];
        let f = FsrReading::from_array(v);
        assert_eq!(f.left.front_right_kg, 2.0);
        assert_eq!(f.right.rear_left_kg, 7.0);
        assert_eq!(f.as_array(), v);
        assert!((f.total_n() - 36.0 * STANDARD_GRAVITY_MPS2).abs() < 1e-12);
    }

    #[test]
    fn identity_update_only_rewrites_changed_strings() {
        let mut id = RobotIdentity::default();
        id.update_from(["a", "b", "c", "d"]);
        assert_eq!(id.as_array(), ["a", "b", "c", "d"]);
        let ptr = id.body_id.as_ptr();
        id.update_from(["a", "x", "c", "d"]);
        assert_eq!(id.body_id.as_ptr(), ptr);
        assert_eq!(id.body_version, "x");
    }
}
