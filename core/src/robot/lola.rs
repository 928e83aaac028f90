//! # LoLA (NAO V6 low-level interface): message codec and backend
//!
//! LoLA facts honoured here (from the RoboCup teams' public clients: HULKs' `hula` proxy and
//! `nidhogg` in Rust, Nao Devils' base, the ROS `nao_lola` client):
//! * a Unix **stream** socket, [`LOLA_SOCKET_PATH`] = `/tmp/robocup`;
//! * LoLA writes one MessagePack map per cycle, read as one [`LOLA_STATE_FRAME_BYTES`] = 896
//!   byte message, every [`LOLA_CYCLE_S`] = 12 ms (≈ 83 Hz);
//! * state keys: `RobotConfig` [4 strings], `Battery` [4], `Accelerometer` [3], `Gyroscope`
//!   [3], `Angles` [2], `Sonar` [2], `FSR` [8], `Touch` [14], and `Position`, `Stiffness`,
//!   `Current`, `Temperature`, `Status` [25 each, LoLA joint order], floats as float32;
//!   `Status` is documented as integers, observed as either (both decode);
//! * the client answers each state with exactly one command map: `Position` [25],
//!   `Stiffness` [25], `Chest` [3], `LEar`/`REar` [10], `LEye`/`REye` [24], `LFoot`/`RFoot` [3],
//!   `Skull` [12], `Sonar` [2 bools];
//! * consistency check: with 20-character body/head ids and 5-character versions, float32
//!   arrays and integer `Status`, the state map encodes to exactly 896 bytes
//!   (tested in `mock`).
//!
//! Sources disagree on the `Battery` field order: [`BatteryLayout`] makes it configurable,
//! and on which status bit means "charging": [`ChargingFlag`].
//!
//! Framing: the backend reads until it has 896 bytes. A message that stops short and is then
//! followed by a silence longer than `frame_gap_timeout_s` is a truncated message; after any
//! faulty message the backend discards whatever else is already queued, so the next read
//! starts at a message boundary. Faulty messages are typed errors, counted in
//! [`LinkStats`](super::LinkStats), and never panic.
//!
//! Per-cycle work does not allocate: frames are read into a fixed buffer, decoded with borrowed
//! strings into a stack struct and copied into a reused [`RobotState`]; commands are encoded
//! into a reused `Vec` whose capacity is reserved up front.

use super::{
    BatteryReading, Capabilities, FsrReading, JointArray, LinkStats, RobotCommand, RobotError,
    RobotInterface, RobotState, JOINT_COUNT,
};
use serde::{Deserialize, Serialize};
use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::UnixStream;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Default LoLA socket path on the NAO.
pub const LOLA_SOCKET_PATH: &str = "/tmp/robocup";
/// Size of one LoLA state message (bytes).
pub const LOLA_STATE_FRAME_BYTES: usize = 896;
/// LoLA cycle (s): one state every 12 ms.
pub const LOLA_CYCLE_S: f64 = 0.012;
/// Capacity reserved for an encoded command (an encoded command is about 790 bytes).
pub const LOLA_COMMAND_CAPACITY_BYTES: usize = 1024;
/// Nesting depth allowed when decoding (a LoLA map nests 2 deep).
const MAX_DECODE_DEPTH: usize = 8;

/// Order of the four `Battery` values. Sources disagree:
/// * [`ChargeCurrentStatusTemperature`](Self::ChargeCurrentStatusTemperature): the ROS
///   `nao_lola` enums (stated to follow the official "LoLA RoboCupper documentation") and
///   `nidhogg` (HULKs-derived Rust);
/// * [`ChargeStatusCurrentTemperature`](Self::ChargeStatusCurrentTemperature): HULKs' `hula`
///   LoLA proxy.
///
/// Default: the first, which two independent sources and the official naming share.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum BatteryLayout {
    /// `[charge, current, status, temperature]`.
    #[default]
    ChargeCurrentStatusTemperature,
    /// `[charge, status, current, temperature]`.
    ChargeStatusCurrentTemperature,
}

impl BatteryLayout {
    /// Indices of (charge, current, status, temperature) in the `Battery` array.
    pub fn indices(self) -> [usize; 4] {
        match self {
            Self::ChargeCurrentStatusTemperature => [0, 1, 2, 3],
            Self::ChargeStatusCurrentTemperature => [0, 2, 1, 3],
        }
    }

    /// Decode the raw array.
    pub fn decode(self, raw: [f32; 4], charging_flag: ChargingFlag) -> BatteryReading {
        let [c, i, s, t] = self.indices();
        let status_raw = f64::from(raw[s]);
        BatteryReading {
            charge_fraction: f64::from(raw[c]),
            current_a: f64::from(raw[i]),
            status_raw,
            temperature: f64::from(raw[t]),
            charging: charging_flag.is_charging(status_raw),
        }
    }

    /// Encode into the raw array (the `charging` flag is not written: it lives in the status).
    pub fn encode(self, battery: &BatteryReading) -> [f32; 4] {
        let [c, i, s, t] = self.indices();
        let mut raw = [0.0f32; 4];
        raw[c] = battery.charge_fraction as f32;
        raw[i] = battery.current_a as f32;
        raw[s] = battery.status_raw as f32;
        raw[t] = battery.temperature as f32;
        raw
    }
}

/// Which bit of the battery status word means "charging". Sources disagree:
/// * [`Bit7Set`](Self::Bit7Set): B-Human's NaoProvider, as quoted by `nao_lola`
///   (`status & 0x80 != 0`);
/// * [`Bit5Clear`](Self::Bit5Clear): Nao Devils' base (`!(status & 0b10_0000)`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum ChargingFlag {
    /// Charging when bit 7 (0x80) is set.
    #[default]
    Bit7Set,
    /// Charging when bit 5 (0x20) is clear.
    Bit5Clear,
}

impl ChargingFlag {
    /// Interpret a raw status value (a float carrying an integer bit field).
    pub fn is_charging(self, status_raw: f64) -> bool {
        if !status_raw.is_finite() {
            return false;
        }
        // Saturating float-to-int conversion; the value is a small bit field.
        let bits = status_raw as i64;
        match self {
            Self::Bit7Set => bits & 0x80 != 0,
            Self::Bit5Clear => bits & 0x20 == 0,
        }
    }
}

/// A state map as it arrives (borrowed strings, float32 arrays).
#[derive(Debug, Deserialize)]
struct StateWireIn<'a> {
    #[serde(rename = "RobotConfig", borrow)]
    robot_config: [&'a str; 4],
    #[serde(rename = "Battery")]
    battery: [f32; 4],
    #[serde(rename = "Accelerometer")]
    accelerometer: [f32; 3],
    #[serde(rename = "Gyroscope")]
    gyroscope: [f32; 3],
    #[serde(rename = "Angles")]
    angles: [f32; 2],
    #[serde(rename = "Sonar")]
    sonar: [f32; 2],
    #[serde(rename = "FSR")]
    fsr: [f32; 8],
    #[serde(rename = "Touch")]
    touch: [f32; 14],
    #[serde(rename = "Position")]
    position: [f32; JOINT_COUNT],
    #[serde(rename = "Stiffness")]
    stiffness: [f32; JOINT_COUNT],
    #[serde(rename = "Current")]
    current: [f32; JOINT_COUNT],
    #[serde(rename = "Temperature")]
    temperature: [f32; JOINT_COUNT],
    /// Integers or floats on the wire; serde's f32 accepts both.
    #[serde(rename = "Status")]
    status: [f32; JOINT_COUNT],
}

/// A state map as the mock writes it (integer `Status`, as documented).
#[derive(Debug, Serialize)]
struct StateWireOut<'a> {
    #[serde(rename = "RobotConfig")]
    robot_config: [&'a str; 4],
    #[serde(rename = "Battery")]
    battery: [f32; 4],
    #[serde(rename = "Accelerometer")]
    accelerometer: [f32; 3],
    #[serde(rename = "Gyroscope")]
    gyroscope: [f32; 3],
    #[serde(rename = "Angles")]
    angles: [f32; 2],
    #[serde(rename = "Sonar")]
    sonar: [f32; 2],
    #[serde(rename = "FSR")]
    fsr: [f32; 8],
    #[serde(rename = "Touch")]
    touch: [f32; 14],
    #[serde(rename = "Position")]
    position: [f32; JOINT_COUNT],
    #[serde(rename = "Stiffness")]
    stiffness: [f32; JOINT_COUNT],
    #[serde(rename = "Current")]
    current: [f32; JOINT_COUNT],
    #[serde(rename = "Temperature")]
    temperature: [f32; JOINT_COUNT],
    #[serde(rename = "Status")]
    status: [i32; JOINT_COUNT],
}

/// A command map on the wire.
#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct CommandWire {
    #[serde(rename = "Position")]
    position: [f32; JOINT_COUNT],
    #[serde(rename = "Stiffness")]
    stiffness: [f32; JOINT_COUNT],
    #[serde(rename = "Chest")]
    chest: [f32; 3],
    #[serde(rename = "LEar")]
    left_ear: [f32; 10],
    #[serde(rename = "REar")]
    right_ear: [f32; 10],
    #[serde(rename = "LEye")]
    left_eye: [f32; 24],
    #[serde(rename = "REye")]
    right_eye: [f32; 24],
    #[serde(rename = "LFoot")]
    left_foot: [f32; 3],
    #[serde(rename = "RFoot")]
    right_foot: [f32; 3],
    #[serde(rename = "Skull")]
    skull: [f32; 12],
    #[serde(rename = "Sonar")]
    sonar: [bool; 2],
}

fn to_f32<const N: usize>(values: &[f64; N]) -> [f32; N] {
    let mut out = [0.0f32; N];
    for (o, v) in out.iter_mut().zip(values) {
        *o = *v as f32;
    }
    out
}

fn to_f64<const N: usize>(values: &[f32; N], out: &mut [f64; N]) {
    for (o, v) in out.iter_mut().zip(values) {
        *o = f64::from(*v);
    }
}

impl CommandWire {
    pub(crate) fn from_command(cmd: &RobotCommand) -> Self {
        Self {
            position: to_f32(&cmd.position_rad),
            stiffness: to_f32(&cmd.stiffness),
            chest: to_f32(&cmd.leds.chest_rgb),
            left_ear: to_f32(&cmd.leds.left_ear),
            right_ear: to_f32(&cmd.leds.right_ear),
            left_eye: to_f32(&cmd.leds.left_eye),
            right_eye: to_f32(&cmd.leds.right_eye),
            left_foot: to_f32(&cmd.leds.left_foot_rgb),
            right_foot: to_f32(&cmd.leds.right_foot_rgb),
            skull: to_f32(&cmd.leds.skull),
            sonar: cmd.sonar_enabled,
        }
    }

    pub(crate) fn write_into(&self, out: &mut RobotCommand) {
        to_f64(&self.position, &mut out.position_rad);
        to_f64(&self.stiffness, &mut out.stiffness);
        to_f64(&self.chest, &mut out.leds.chest_rgb);
        to_f64(&self.left_ear, &mut out.leds.left_ear);
        to_f64(&self.right_ear, &mut out.leds.right_ear);
        to_f64(&self.left_eye, &mut out.leds.left_eye);
        to_f64(&self.right_eye, &mut out.leds.right_eye);
        to_f64(&self.left_foot, &mut out.leds.left_foot_rgb);
        to_f64(&self.right_foot, &mut out.leds.right_foot_rgb);
        to_f64(&self.skull, &mut out.leds.skull);
        out.sonar_enabled = self.sonar;
    }
}

/// Decode one LoLA state message into `out` (all fields except `cycle` and `time_s`, which
/// the backend sets). On error `out` is left untouched. Trailing bytes after the map (frame
/// padding) are ignored. Does not allocate unless an identity string changed (or on error).
pub fn decode_state(
    frame: &[u8],
    layout: BatteryLayout,
    charging_flag: ChargingFlag,
    out: &mut RobotState,
) -> Result<(), rmp_serde::decode::Error> {
    let mut de = rmp_serde::Deserializer::from_read_ref(frame);
    de.set_max_depth(MAX_DECODE_DEPTH);
    let wire = StateWireIn::deserialize(&mut de)?;
    out.identity.update_from(wire.robot_config);
    out.battery = layout.decode(wire.battery, charging_flag);
    to_f64(&wire.accelerometer, &mut out.imu.accelerometer_mps2);
    to_f64(&wire.gyroscope, &mut out.imu.gyroscope_radps);
    to_f64(&wire.angles, &mut out.imu.torso_angles_rad);
    to_f64(&wire.sonar, &mut out.sonar_m);
    let mut fsr = [0.0; 8];
    to_f64(&wire.fsr, &mut fsr);
    out.fsr = FsrReading::from_array(fsr);
    to_f64(&wire.touch, &mut out.touch);
    to_f64(&wire.position, &mut out.joints.position_rad);
    to_f64(&wire.stiffness, &mut out.joints.stiffness);
    to_f64(&wire.current, &mut out.joints.current_a);
    to_f64(&wire.temperature, &mut out.joints.temperature_c);
    for (o, s) in out.joints.status.iter_mut().zip(wire.status) {
        // Saturating conversion (NaN becomes 0); status codes are 0..=3.
        *o = s as i32;
    }
    Ok(())
}

/// Encode a state as LoLA would send it (named map, float32, integer `Status`) into `buf`
/// (cleared first). No padding is added; see [`encode_state_frame`].
pub fn encode_state(
    state: &RobotState,
    layout: BatteryLayout,
    buf: &mut Vec<u8>,
) -> Result<(), RobotError> {
    buf.clear();
    let wire = StateWireOut {
        robot_config: state.identity.as_array(),
        battery: layout.encode(&state.battery),
        accelerometer: to_f32(&state.imu.accelerometer_mps2),
        gyroscope: to_f32(&state.imu.gyroscope_radps),
        angles: to_f32(&state.imu.torso_angles_rad),
        sonar: to_f32(&state.sonar_m),
        fsr: to_f32(&state.fsr.as_array()),
        touch: to_f32(&state.touch),
        position: to_f32(&state.joints.position_rad),
        stiffness: to_f32(&state.joints.stiffness),
        current: to_f32(&state.joints.current_a),
        temperature: to_f32(&state.joints.temperature_c),
        status: state.joints.status,
    };
    rmp_serde::encode::write_named(buf, &wire).map_err(|source| RobotError::Encode {
        what: "state",
        source,
    })
}

/// Encode a state into a full 896-byte frame, zero padded after the map; returns the length
/// of the map itself. Fails with `OversizedState` if the map does not fit.
pub fn encode_state_frame(
    state: &RobotState,
    layout: BatteryLayout,
    scratch: &mut Vec<u8>,
    frame: &mut [u8; LOLA_STATE_FRAME_BYTES],
) -> Result<usize, RobotError> {
    encode_state(state, layout, scratch)?;
    let n = scratch.len();
    let (head, tail) = frame.split_at_mut(n.min(LOLA_STATE_FRAME_BYTES));
    if n > LOLA_STATE_FRAME_BYTES {
        return Err(RobotError::OversizedState {
            bytes: n,
            limit: LOLA_STATE_FRAME_BYTES,
        });
    }
    head.copy_from_slice(scratch);
    tail.fill(0);
    Ok(n)
}

/// Encode a command map into `buf` (cleared first).
pub fn encode_command(cmd: &RobotCommand, buf: &mut Vec<u8>) -> Result<(), RobotError> {
    buf.clear();
    let wire = CommandWire::from_command(cmd);
    rmp_serde::encode::write_named(buf, &wire).map_err(|source| RobotError::Encode {
        what: "command",
        source,
    })
}

/// Decode a command map from bytes into `out` (untouched on error).
pub fn decode_command(
    bytes: &[u8],
    out: &mut RobotCommand,
) -> Result<(), rmp_serde::decode::Error> {
    let mut de = rmp_serde::Deserializer::from_read_ref(bytes);
    de.set_max_depth(MAX_DECODE_DEPTH);
    let wire = CommandWire::deserialize(&mut de)?;
    wire.write_into(out);
    Ok(())
}

/// Configuration of the LoLA backend.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LolaConfig {
    /// Socket path (default `/tmp/robocup`).
    pub socket_path: PathBuf,
    /// Order of the `Battery` values.
    pub battery_layout: BatteryLayout,
    /// Charging bit of the battery status.
    pub charging_flag: ChargingFlag,
    /// `wait_for_state` gives up with `Timeout` after this long without any byte (s).
    pub state_timeout_s: f64,
    /// A partial message followed by this long a silence is truncated (s); well under a cycle.
    pub frame_gap_timeout_s: f64,
    /// A state arriving more than this after the previous one counts as late (s).
    pub late_threshold_s: f64,
}

impl Default for LolaConfig {
    fn default() -> Self {
        Self {
            socket_path: PathBuf::from(LOLA_SOCKET_PATH),
            battery_layout: BatteryLayout::default(),
            charging_flag: ChargingFlag::default(),
            state_timeout_s: 1.0,
            frame_gap_timeout_s: 0.004,
            late_threshold_s: 1.5 * LOLA_CYCLE_S,
        }
    }
}

impl LolaConfig {
    /// Default configuration for another socket path (e.g. a mock server's).
    pub fn with_socket_path(path: impl Into<PathBuf>) -> Self {
        Self {
            socket_path: path.into(),
            ..Self::default()
        }
    }

    fn validate(&self) -> Result<(), RobotError> {
        super::require_positive("state_timeout_s", self.state_timeout_s)?;
        super::require_positive("frame_gap_timeout_s", self.frame_gap_timeout_s)?;
        super::require_positive("late_threshold_s", self.late_threshold_s)?;
        Ok(())
    }
}

/// Why reading one frame failed.
enum FrameError {
    Timeout,
    Truncated(usize),
    Disconnected,
    Io(std::io::Error),
}

/// LoLA backend over a Unix stream socket.
pub struct LolaBackend {
    stream: UnixStream,
    config: LolaConfig,
    frame: Box<[u8; LOLA_STATE_FRAME_BYTES]>,
    command_buf: Vec<u8>,
    state: RobotState,
    last_command: RobotCommand,
    stats: LinkStats,
    epoch: Instant,
    last_arrival: Option<Instant>,
    /// Messages seen (good or faulty); the next message gets this index.
    messages: u64,
    reply_owed: bool,
    current_timeout: Option<Duration>,
    state_timeout: Duration,
    frame_gap_timeout: Duration,
}

impl std::fmt::Debug for LolaBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LolaBackend")
            .field("socket_path", &self.config.socket_path)
            .field("messages", &self.messages)
            .field("stats", &self.stats)
            .finish()
    }
}

impl LolaBackend {
    /// Connect once to the socket in `config`.
    pub fn connect(config: LolaConfig) -> Result<Self, RobotError> {
        config.validate()?;
        let stream =
            UnixStream::connect(&config.socket_path).map_err(|source| RobotError::Connect {
                path: config.socket_path.clone(),
                source,
            })?;
        let state_timeout = Duration::from_secs_f64(config.state_timeout_s);
        let frame_gap_timeout = Duration::from_secs_f64(config.frame_gap_timeout_s);
        Ok(Self {
            stream,
            config,
            frame: Box::new([0; LOLA_STATE_FRAME_BYTES]),
            command_buf: Vec::with_capacity(LOLA_COMMAND_CAPACITY_BYTES),
            state: RobotState::default(),
            last_command: RobotCommand::default(),
            stats: LinkStats::default(),
            epoch: Instant::now(),
            last_arrival: None,
            messages: 0,
            reply_owed: false,
            current_timeout: None,
            state_timeout,
            frame_gap_timeout,
        })
    }

    /// Connect, retrying `attempts` times with `interval_s` between tries (LoLA may start
    /// after the controller).
    pub fn connect_with_retry(
        config: LolaConfig,
        attempts: u32,
        interval_s: f64,
    ) -> Result<Self, RobotError> {
        let interval = Duration::from_secs_f64(interval_s.max(0.0));
        let mut tries = 0;
        loop {
            match Self::connect(config.clone()) {
                Ok(backend) => return Ok(backend),
                Err(RobotError::Connect { path, source }) => {
                    tries += 1;
                    if tries >= attempts.max(1) {
                        return Err(RobotError::Connect { path, source });
                    }
                    tracing::info!(path = %path.display(), tries, "LoLA socket not ready, retrying");
                    std::thread::sleep(interval);
                }
                Err(other) => return Err(other),
            }
        }
    }

    /// The configuration in use.
    pub fn config(&self) -> &LolaConfig {
        &self.config
    }

    /// The last decoded state.
    pub fn state(&self) -> &RobotState {
        &self.state
    }

    /// The last command written (by the caller or repeated automatically).
    pub fn last_command(&self) -> &RobotCommand {
        &self.last_command
    }

    fn set_timeout(&mut self, timeout: Duration) -> Result<(), RobotError> {
        if self.current_timeout != Some(timeout) {
            self.stream
                .set_read_timeout(Some(timeout))
                .map_err(|source| RobotError::Io {
                    operation: "set read timeout",
                    cycle: self.messages,
                    source,
                })?;
            self.current_timeout = Some(timeout);
        }
        Ok(())
    }

    fn read_frame(&mut self) -> Result<(), FrameError> {
        let mut filled = 0;
        let timeout = self.state_timeout;
        self.set_timeout(timeout).map_err(|e| match e {
            RobotError::Io { source, .. } => FrameError::Io(source),
            _ => FrameError::Io(std::io::Error::other("set read timeout")),
        })?;
        while filled < LOLA_STATE_FRAME_BYTES {
            match self.stream.read(&mut self.frame[filled..]) {
                Ok(0) => return Err(FrameError::Disconnected),
                Ok(n) => {
                    filled += n;
                    if filled < LOLA_STATE_FRAME_BYTES {
                        let gap = self.frame_gap_timeout;
                        self.set_timeout(gap).map_err(|e| match e {
                            RobotError::Io { source, .. } => FrameError::Io(source),
                            _ => FrameError::Io(std::io::Error::other("set read timeout")),
                        })?;
                    }
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    return Err(if filled == 0 {
                        FrameError::Timeout
                    } else {
                        FrameError::Truncated(filled)
                    });
                }
                Err(e) if link_closed(&e) => return Err(FrameError::Disconnected),
                Err(e) => return Err(FrameError::Io(e)),
            }
        }
        Ok(())
    }

    /// Discard bytes already queued so the next read starts at a message boundary.
    fn drain(&mut self) -> Result<(), RobotError> {
        let cycle = self.messages;
        let io = |source| RobotError::Io {
            operation: "drain after faulty message",
            cycle,
            source,
        };
        self.stream.set_nonblocking(true).map_err(io)?;
        let mut result = Ok(());
        loop {
            match self.stream.read(&mut self.frame[..]) {
                Ok(0) => break,
                Ok(n) => self.stats.drained_bytes += n as u64,
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) => {
                    result = Err(io(e));
                    break;
                }
            }
        }
        self.stream.set_nonblocking(false).map_err(io)?;
        result
    }

    fn write_command(&mut self, cmd: &RobotCommand) -> Result<(), RobotError> {
        encode_command(cmd, &mut self.command_buf)?;
        let cycle = self.messages;
        self.stream.write_all(&self.command_buf).map_err(|source| {
            if link_closed(&source) {
                RobotError::Disconnected { cycle }
            } else {
                RobotError::Io {
                    operation: "write command",
                    cycle,
                    source,
                }
            }
        })?;
        self.stats.commands_sent += 1;
        self.reply_owed = false;
        Ok(())
    }
}

/// Whether an I/O error means the other end closed the link (LoLA stopped or restarted).
fn link_closed(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        ErrorKind::ConnectionReset
            | ErrorKind::ConnectionAborted
            | ErrorKind::BrokenPipe
            | ErrorKind::NotConnected
    )
}

impl RobotInterface for LolaBackend {
    /// Connects to the socket again (LoLA restarted), every 50 ms until `timeout_s` has
    /// passed. The clock and the counters go on; no reply is owed on the new link.
    fn reconnect(&mut self, timeout_s: f64) -> Result<bool, RobotError> {
        let deadline = Instant::now() + Duration::from_secs_f64(timeout_s.max(0.0));
        loop {
            match UnixStream::connect(&self.config.socket_path) {
                Ok(stream) => {
                    self.stream = stream;
                    self.current_timeout = None;
                    self.reply_owed = false;
                    self.last_arrival = None;
                    self.stats.reconnects += 1;
                    tracing::info!(path = %self.config.socket_path.display(), "LoLA link connected again");
                    return Ok(true);
                }
                Err(_) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(50));
                }
                Err(_) => return Ok(false),
            }
        }
    }

    fn wait_for_state(&mut self) -> Result<&RobotState, RobotError> {
        if self.reply_owed {
            // The caller skipped the last answer: repeat the last command so LoLA still gets
            // exactly one command per state.
            let last = self.last_command;
            self.write_command(&last)?;
            self.stats.auto_replies += 1;
        }
        let cycle = self.messages;
        match self.read_frame() {
            Ok(()) => {}
            Err(FrameError::Timeout) => {
                self.stats.timeouts += 1;
                return Err(RobotError::Timeout {
                    cycle,
                    waited_s: self.config.state_timeout_s,
                });
            }
            Err(FrameError::Disconnected) => return Err(RobotError::Disconnected { cycle }),
            Err(FrameError::Io(source)) => {
                return Err(RobotError::Io {
                    operation: "read state",
                    cycle,
                    source,
                })
            }
            Err(FrameError::Truncated(received_bytes)) => {
                self.messages += 1;
                self.stats.truncated_states += 1;
                self.reply_owed = true;
                self.drain()?;
                return Err(RobotError::TruncatedState {
                    cycle,
                    received_bytes,
                    expected_bytes: LOLA_STATE_FRAME_BYTES,
                });
            }
        }
        let arrival = Instant::now();
        self.messages += 1;
        self.reply_owed = true;
        if let Some(prev) = self.last_arrival {
            let dt = arrival.duration_since(prev).as_secs_f64();
            self.stats.last_inter_arrival_s = dt;
            if dt > self.stats.max_inter_arrival_s {
                self.stats.max_inter_arrival_s = dt;
            }
            if dt > self.config.late_threshold_s {
                self.stats.late_states += 1;
            }
        }
        self.last_arrival = Some(arrival);
        let decoded = decode_state(
            &self.frame[..],
            self.config.battery_layout,
            self.config.charging_flag,
            &mut self.state,
        );
        if let Err(source) = decoded {
            self.stats.malformed_states += 1;
            self.drain()?;
            return Err(RobotError::MalformedState { cycle, source });
        }
        self.stats.states_received += 1;
        self.state.cycle = cycle;
        self.state.time_s = arrival.duration_since(self.epoch).as_secs_f64();
        Ok(&self.state)
    }

    fn send_command(&mut self, command: &RobotCommand) -> Result<(), RobotError> {
        if !self.reply_owed {
            self.stats.rejected_commands += 1;
            return Err(RobotError::CommandWithoutState {
                cycle: self.messages,
            });
        }
        self.write_command(command)?;
        self.last_command = *command;
        Ok(())
    }

    fn capabilities(&self) -> Capabilities {
        Capabilities::ALL
    }

    fn nominal_cycle_s(&self) -> f64 {
        LOLA_CYCLE_S
    }

    fn link_stats(&self) -> LinkStats {
        self.stats
    }
}

/// Joint positions of a state as `f32`-rounded values (what survives the wire).
pub fn f32_rounded(values: &JointArray) -> JointArray {
    let mut out = *values;
    for v in out.iter_mut() {
        *v = f64::from(*v as f32);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{FootFsr, ImuReading, JointSensors, Leds, RobotIdentity};
    use proptest::prelude::*;

    fn round(v: f64) -> f64 {
        f64::from(v as f32)
    }

    fn sample_state() -> RobotState {
        let mut s = RobotState::default();
        for i in 0..JOINT_COUNT {
            s.joints.position_rad[i] = 0.1 * i as f64 - 1.0;
            s.joints.stiffness[i] = i as f64 / 25.0;
            s.joints.current_a[i] = 0.01 * i as f64;
            s.joints.temperature_c[i] = 30.0 + i as f64;
            s.joints.status[i] = (i % 4) as i32;
        }
        s.fsr = FsrReading::from_array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8]);
        s.imu.accelerometer_mps2 = [0.1, -0.2, 9.81];
        s.imu.gyroscope_radps = [0.01, 0.02, -0.03];
        s.imu.torso_angles_rad = [0.05, -0.04];
        s.battery = BatteryReading {
            charge_fraction: 0.8,
            current_a: -1.2,
            status_raw: 128.0,
            temperature: 31.0,
            charging: true,
        };
        s.sonar_m = [0.5, 2.5];
        s.touch[0] = 1.0;
        s.identity.update_from([
            "BODY0123456789ABCDEF",
            "6.0.0",
            "HEAD0123456789ABCDEF",
            "6.0.0",
        ]);
        s
    }

    fn rounded_state(s: &RobotState) -> RobotState {
        let mut r = s.clone();
        let round_arr = |a: &mut [f64]| a.iter_mut().for_each(|v| *v = round(*v));
        round_arr(&mut r.joints.position_rad);
        round_arr(&mut r.joints.stiffness);
        round_arr(&mut r.joints.current_a);
        round_arr(&mut r.joints.temperature_c);
        let mut f = r.fsr.as_array();
        round_arr(&mut f);
        r.fsr = FsrReading::from_array(f);
        round_arr(&mut r.imu.accelerometer_mps2);
        round_arr(&mut r.imu.gyroscope_radps);
        round_arr(&mut r.imu.torso_angles_rad);
        round_arr(&mut r.sonar_m);
        round_arr(&mut r.touch);
        r.battery.charge_fraction = round(r.battery.charge_fraction);
        r.battery.current_a = round(r.battery.current_a);
        r.battery.status_raw = round(r.battery.status_raw);
        r.battery.temperature = round(r.battery.temperature);
        r
    }

    #[test]
    fn state_round_trip_and_frame_is_896_bytes() {
        let s = sample_state();
        let mut scratch = Vec::new();
        let mut frame = [0u8; LOLA_STATE_FRAME_BYTES];
        let n = encode_state_frame(&s, BatteryLayout::default(), &mut scratch, &mut frame).unwrap();
        // 20-character ids, 5-character versions, float32 arrays, integer status: exactly the
        // 896 bytes LoLA sends.
        assert_eq!(n, LOLA_STATE_FRAME_BYTES);
        let mut out = RobotState::default();
        decode_state(
            &frame,
            BatteryLayout::default(),
            ChargingFlag::Bit7Set,
            &mut out,
        )
        .unwrap();
        assert_eq!(out, rounded_state(&s));
    }

    #[test]
    fn battery_layouts_differ_and_round_trip() {
        let b = BatteryReading {
            charge_fraction: 0.5,
            current_a: -2.0,
            status_raw: 32.0,
            temperature: 3.0,
            charging: false,
        };
        let a = BatteryLayout::ChargeCurrentStatusTemperature.encode(&b);
        let h = BatteryLayout::ChargeStatusCurrentTemperature.encode(&b);
        assert_eq!(a, [0.5, -2.0, 32.0, 3.0]);
        assert_eq!(h, [0.5, 32.0, -2.0, 3.0]);
        for layout in [
            BatteryLayout::ChargeCurrentStatusTemperature,
            BatteryLayout::ChargeStatusCurrentTemperature,
        ] {
            let d = layout.decode(layout.encode(&b), ChargingFlag::Bit7Set);
            assert_eq!(d.current_a, -2.0);
            assert_eq!(d.status_raw, 32.0);
            assert!(!d.charging);
        }
        // Decoding with the wrong layout swaps current and status.
        let wrong = BatteryLayout::ChargeStatusCurrentTemperature.decode(a, ChargingFlag::Bit7Set);
        assert_eq!(wrong.current_a, 32.0);
    }

    #[test]
    fn charging_flags() {
        assert!(ChargingFlag::Bit7Set.is_charging(128.0 + 32.0));
        assert!(!ChargingFlag::Bit7Set.is_charging(32.0));
        assert!(ChargingFlag::Bit5Clear.is_charging(0.0));
        assert!(!ChargingFlag::Bit5Clear.is_charging(32.0));
        assert!(!ChargingFlag::Bit5Clear.is_charging(f64::NAN));
    }

    #[test]
    fn status_as_floats_also_decodes() {
        // Some LoLA versions send Status as float32; decode must accept both.
        #[derive(Serialize)]
        struct FloatStatus<'a> {
            #[serde(rename = "RobotConfig")]
            robot_config: [&'a str; 4],
            #[serde(rename = "Battery")]
            battery: [f32; 4],
            #[serde(rename = "Accelerometer")]
            accelerometer: [f32; 3],
            #[serde(rename = "Gyroscope")]
            gyroscope: [f32; 3],
            #[serde(rename = "Angles")]
            angles: [f32; 2],
            #[serde(rename = "Sonar")]
            sonar: [f32; 2],
            #[serde(rename = "FSR")]
            fsr: [f32; 8],
            #[serde(rename = "Touch")]
            touch: [f32; 14],
            #[serde(rename = "Position")]
            position: [f32; 25],
            #[serde(rename = "Stiffness")]
            stiffness: [f32; 25],
            #[serde(rename = "Current")]
            current: [f32; 25],
            #[serde(rename = "Temperature")]
            temperature: [f32; 25],
            #[serde(rename = "Status")]
            status: [f32; 25],
        }
        let mut status = [0.0f32; 25];
        status[3] = 2.0;
        let msg = FloatStatus {
            robot_config: ["a", "b", "c", "d"],
            battery: [0.9, -1.0, 0.0, 30.0],
            accelerometer: [0.0, 0.0, 9.8],
            gyroscope: [0.0; 3],
            angles: [0.0; 2],
            sonar: [0.0; 2],
            fsr: [0.0; 8],
            touch: [0.0; 14],
            position: [0.25; 25],
            stiffness: [1.0; 25],
            current: [0.0; 25],
            temperature: [0.0; 25],
            status,
        };
        let bytes = rmp_serde::to_vec_named(&msg).unwrap();
        let mut out = RobotState::default();
        decode_state(
            &bytes,
            BatteryLayout::default(),
            ChargingFlag::Bit7Set,
            &mut out,
        )
        .unwrap();
        assert_eq!(out.joints.status[3], 2);
        assert_eq!(out.joints.position_rad[24], 0.25);
        assert_eq!(out.identity.head_id, "c");
    }

    #[test]
    fn command_round_trip_and_size() {
        let mut cmd = RobotCommand::default();
        for i in 0..JOINT_COUNT {
            cmd.position_rad[i] = -0.5 + 0.03 * i as f64;
            cmd.stiffness[i] = 0.7;
        }
        cmd.leds.chest_rgb = [1.0, 0.5, 0.0];
        cmd.leds.right_eye[23] = 0.25;
        cmd.leds.skull[11] = 1.0;
        cmd.sonar_enabled = [true, false];
        let mut buf = Vec::new();
        encode_command(&cmd, &mut buf).unwrap();
        assert!(buf.len() < LOLA_COMMAND_CAPACITY_BYTES, "{}", buf.len());
        assert_eq!(buf.len(), 786);
        let mut out = RobotCommand::default();
        decode_command(&buf, &mut out).unwrap();
        assert_eq!(out.position_rad, f32_rounded(&cmd.position_rad));
        assert_eq!(out.leds.right_eye[23], 0.25);
        assert_eq!(out.sonar_enabled, [true, false]);
    }

    #[test]
    fn malformed_maps_are_errors_and_leave_state_untouched() {
        let s = sample_state();
        let mut bytes = Vec::new();
        encode_state(&s, BatteryLayout::default(), &mut bytes).unwrap();
        let mut out = RobotState::default();
        let before = out.clone();
        // Truncated at every length.
        for cut in 0..bytes.len() {
            let r = decode_state(
                &bytes[..cut],
                BatteryLayout::default(),
                ChargingFlag::Bit7Set,
                &mut out,
            );
            assert!(r.is_err(), "cut {cut}");
            assert_eq!(out, before);
        }
        // Not a map.
        assert!(decode_state(
            &[0xc1; 896],
            BatteryLayout::default(),
            ChargingFlag::Bit7Set,
            &mut out
        )
        .is_err());
        // An empty map (missing keys).
        assert!(decode_state(
            &[0x80],
            BatteryLayout::default(),
            ChargingFlag::Bit7Set,
            &mut out
        )
        .is_err());
        // Deep nesting is bounded, not a stack overflow.
        let deep = vec![0x91u8; 4096];
        assert!(decode_state(
            &deep,
            BatteryLayout::default(),
            ChargingFlag::Bit7Set,
            &mut out
        )
        .is_err());
        assert_eq!(out, before);
    }

    fn arb_f32() -> impl Strategy<Value = f64> {
        prop_oneof![
            8 => (-1.0e4f32..1.0e4f32).prop_map(f64::from),
            1 => Just(0.0),
            1 => any::<f32>().prop_filter("finite", |v| v.is_finite()).prop_map(f64::from),
        ]
    }

    fn arb_joint_array() -> impl Strategy<Value = JointArray> {
        prop::array::uniform25(arb_f32())
    }

    fn arb_state() -> impl Strategy<Value = RobotState> {
        (
            (
                arb_joint_array(),
                arb_joint_array(),
                arb_joint_array(),
                arb_joint_array(),
            ),
            prop::array::uniform25(0i32..=3),
            prop::array::uniform8(arb_f32()),
            (
                prop::array::uniform3(arb_f32()),
                prop::array::uniform3(arb_f32()),
                prop::array::uniform2(arb_f32()),
            ),
            (
                prop::array::uniform4(arb_f32()),
                prop::array::uniform2(arb_f32()),
                prop::array::uniform14(arb_f32()),
            ),
            prop::array::uniform4("[A-Za-z0-9.]{0,20}"),
        )
            .prop_map(
                |(j, status, fsr, (acc, gyr, ang), (bat, sonar, touch), ids)| {
                    let battery = BatteryReading {
                        charge_fraction: bat[0],
                        current_a: bat[1],
                        status_raw: bat[2],
                        temperature: bat[3],
                        charging: ChargingFlag::Bit7Set.is_charging(bat[2]),
                    };
                    let mut identity = RobotIdentity::default();
                    identity.update_from([&ids[0], &ids[1], &ids[2], &ids[3]]);
                    RobotState {
                        cycle: 0,
                        time_s: 0.0,
                        joints: JointSensors {
                            position_rad: j.0,
                            stiffness: j.1,
                            current_a: j.2,
                            temperature_c: j.3,
                            status,
                        },
                        fsr: FsrReading::from_array(fsr),
                        imu: ImuReading {
                            accelerometer_mps2: acc,
                            gyroscope_radps: gyr,
                            torso_angles_rad: ang,
                        },
                        battery,
                        sonar_m: sonar,
                        touch,
                        identity,
                    }
                },
            )
    }

    fn arb_command() -> impl Strategy<Value = RobotCommand> {
        (
            arb_joint_array(),
            arb_joint_array(),
            (
                prop::array::uniform3(arb_f32()),
                prop::array::uniform10(arb_f32()),
                prop::array::uniform10(arb_f32()),
            ),
            (
                prop::array::uniform24(arb_f32()),
                prop::array::uniform24(arb_f32()),
            ),
            (
                prop::array::uniform3(arb_f32()),
                prop::array::uniform3(arb_f32()),
                prop::array::uniform12(arb_f32()),
            ),
            any::<[bool; 2]>(),
        )
            .prop_map(
                |(p, s, (chest, le, re), (ley, rey), (lf, rf, skull), sonar)| RobotCommand {
                    position_rad: p,
                    stiffness: s,
                    leds: Leds {
                        chest_rgb: chest,
                        left_ear: le,
                        right_ear: re,
                        left_eye: ley,
                        right_eye: rey,
                        left_foot_rgb: lf,
                        right_foot_rgb: rf,
                        skull,
                    },
                    sonar_enabled: sonar,
                },
            )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn prop_state_round_trip(s in arb_state(), hulks_order in any::<bool>()) {
            let layout = if hulks_order {
                BatteryLayout::ChargeStatusCurrentTemperature
            } else {
                BatteryLayout::ChargeCurrentStatusTemperature
            };
            let mut buf = Vec::new();
            encode_state(&s, layout, &mut buf).unwrap();
            let mut out = RobotState::default();
            decode_state(&buf, layout, ChargingFlag::Bit7Set, &mut out).unwrap();
            prop_assert_eq!(out, rounded_state(&s));
        }

        #[test]
        fn prop_command_round_trip(c in arb_command()) {
            let mut buf = Vec::new();
            encode_command(&c, &mut buf).unwrap();
            let mut out = RobotCommand::default();
            decode_command(&buf, &mut out).unwrap();
            prop_assert_eq!(out.position_rad, f32_rounded(&c.position_rad));
            prop_assert_eq!(out.stiffness, f32_rounded(&c.stiffness));
            prop_assert_eq!(out.leds.left_eye, f32_rounded_any(&c.leds.left_eye));
            prop_assert_eq!(out.sonar_enabled, c.sonar_enabled);
        }

        #[test]
        fn prop_arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..1200)) {
            let mut out = RobotState::default();
            let _ = decode_state(&bytes, BatteryLayout::default(), ChargingFlag::Bit7Set, &mut out);
            let mut cmd = RobotCommand::default();
            let _ = decode_command(&bytes, &mut cmd);
        }

        #[test]
        fn prop_mutated_frames_never_panic(
            flips in prop::collection::vec((0usize..LOLA_STATE_FRAME_BYTES, any::<u8>()), 1..16),
            cut in 0usize..=LOLA_STATE_FRAME_BYTES,
        ) {
            let s = sample_state();
            let mut scratch = Vec::new();
            let mut frame = [0u8; LOLA_STATE_FRAME_BYTES];
            encode_state_frame(&s, BatteryLayout::default(), &mut scratch, &mut frame).unwrap();
            for (i, b) in flips {
                frame[i] = b;
            }
            let mut out = RobotState::default();
            let before = out.clone();
            match decode_state(&frame[..cut], BatteryLayout::default(), ChargingFlag::Bit7Set, &mut out) {
                Ok(()) => {}
                Err(_) => prop_assert_eq!(out, before),
            }
        }
    }

    fn f32_rounded_any<const N: usize>(v: &[f64; N]) -> [f64; N] {
        let mut out = *v;
        out.iter_mut().for_each(|x| *x = round(*x));
        out
    }

    #[test]
    fn foot_fsr_order_in_wire() {
        let mut s = sample_state();
        s.fsr.left = FootFsr {
            front_left_kg: 1.0,
            front_right_kg: 2.0,
            rear_left_kg: 3.0,
            rear_right_kg: 4.0,
        };
        let mut buf = Vec::new();
        encode_state(&s, BatteryLayout::default(), &mut buf).unwrap();
        // Find the FSR array: key "FSR" (fixstr 0xa3) then fixarray of 8 (0x98) then float32s.
        let pos = buf
            .windows(5)
            .position(|w| w == [0xa3, b'F', b'S', b'R', 0x98])
            .unwrap();
        let first = f32::from_be_bytes([buf[pos + 6], buf[pos + 7], buf[pos + 8], buf[pos + 9]]);
        assert_eq!(buf[pos + 5], 0xca);
        assert_eq!(first, 1.0);
    }
}
