//! # Mock LoLA server for tests
//!
//! [`MockLolaServer::start`] binds a Unix stream socket (any path, e.g. in a temp dir), accepts
//! one client and, on its own thread, sends a LoLA state map every `cycle_s` (default 12 ms,
//! ≈ 83 Hz) in 896-byte frames, exactly as LoLA does. States come from a simple internal
//! model ([`MockWorld`]): each joint follows the last commanded position with a first-order
//! lag (time constant `joint_time_constant_s`) while its commanded stiffness is above
//! `min_moving_stiffness`, and stays put otherwise; IMU, FSR, battery are plausible constants
//! that a test may change at any time through [`MockLolaServer::with_world`].
//!
//! A second thread decodes the command maps the client writes back and records each one with
//! its arrival time and the index of the latest state sent before it ([`ReceivedCommand`]).
//!
//! Faults are injected on a schedule by message index ([`ScheduledFault`]): truncated
//! messages (a short write followed by silence), malformed maps (garbage, missing key, short
//! array, wrong type, map cut inside a full frame) and late messages (sent `delay_s` late;
//! the schedule after them is unchanged, like a real late LoLA tick).
//!
//! Times are seconds since the server started (monotonic). The mock allocates freely: it is a
//! test tool, not on the controller's hot path.

use super::lola::{
    encode_state_frame, BatteryLayout, CommandWire, LOLA_CYCLE_S, LOLA_STATE_FRAME_BYTES,
};
use super::{
    BatteryReading, FsrReading, JointArray, RobotCommand, RobotError, RobotState, JOINT_COUNT,
    STANDARD_GRAVITY_MPS2,
};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::{BufReader, ErrorKind, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How a malformed message is made.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum MalformedKind {
    /// 896 pseudo-random bytes.
    Garbage {
        /// Seed of the byte generator.
        seed: u64,
    },
    /// A valid map without the `Position` key.
    MissingKey,
    /// `Position` with 24 instead of 25 values.
    ShortArray,
    /// `Position` sent as a string.
    WrongType,
    /// A valid map cut after `keep_bytes` and zero padded to a full frame.
    CutInFrame {
        /// Bytes of the map kept.
        keep_bytes: usize,
    },
}

/// A fault the mock can inject into one message.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum MockFault {
    /// Write only the first `keep_bytes` of the frame, then nothing until the next message.
    Truncated {
        /// Bytes written (less than 896).
        keep_bytes: usize,
    },
    /// Send a full 896-byte frame that is not a valid state map.
    Malformed(MalformedKind),
    /// Send the message `delay_s` late.
    Late {
        /// Delay (s).
        delay_s: f64,
    },
}

/// A fault injected at message `cycle`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScheduledFault {
    /// Message index (0-based).
    pub cycle: u64,
    /// The fault.
    pub fault: MockFault,
}

/// Mock server configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MockConfig {
    /// Socket path to bind (an existing socket file there is replaced).
    pub socket_path: PathBuf,
    /// Time between state messages (s).
    pub cycle_s: f64,
    /// First-order lag of the joint model (s).
    pub joint_time_constant_s: f64,
    /// Below this commanded stiffness a joint does not move.
    pub min_moving_stiffness: f64,
    /// Initial joint positions (rad).
    pub initial_position_rad: JointArray,
    /// Battery field order written.
    pub battery_layout: BatteryLayout,
    /// Faults to inject.
    pub faults: Vec<ScheduledFault>,
    /// Stop after this many messages (None: until stopped).
    pub max_cycles: Option<u64>,
    /// Give up waiting for a client after this long (s).
    pub accept_timeout_s: f64,
}

impl MockConfig {
    /// Defaults (12 ms cycle, 30 ms joint lag, no faults) for a socket path.
    pub fn new(socket_path: impl Into<PathBuf>) -> Self {
        Self {
            socket_path: socket_path.into(),
            cycle_s: LOLA_CYCLE_S,
            joint_time_constant_s: 0.03,
            min_moving_stiffness: 0.05,
            initial_position_rad: [0.0; JOINT_COUNT],
            battery_layout: BatteryLayout::default(),
            faults: Vec::new(),
            max_cycles: None,
            accept_timeout_s: 10.0,
        }
    }
}

/// The mock's simulated robot; tests may edit it while the server runs.
#[derive(Clone, Debug, PartialEq)]
pub struct MockWorld {
    /// Joint positions (rad).
    pub position_rad: JointArray,
    /// Last command received.
    pub command: RobotCommand,
    /// Whether any command was received yet (before that the joints hold still).
    pub commanded: bool,
    /// Torso angles reported (rad).
    pub torso_angles_rad: [f64; 2],
    /// Accelerometer reported (m/s²).
    pub accelerometer_mps2: [f64; 3],
    /// Gyroscope reported (rad/s).
    pub gyroscope_radps: [f64; 3],
    /// FSRs reported (kg).
    pub fsr: FsrReading,
    /// Battery reported.
    pub battery: BatteryReading,
    /// Thermal status of each joint reported (LoLA: 0 normal … 3 critical).
    pub joint_status: [i32; JOINT_COUNT],
    /// Touch sensors reported (LoLA order, chest button first; 1.0 pressed).
    pub touch: [f64; 14],
}

impl MockWorld {
    fn new(initial: JointArray) -> Self {
        // A 5.3 kg robot standing evenly on eight sensors.
        let per_sensor_kg = 5.3 / 8.0;
        Self {
            position_rad: initial,
            command: RobotCommand::default(),
            commanded: false,
            torso_angles_rad: [0.0; 2],
            accelerometer_mps2: [0.0, 0.0, STANDARD_GRAVITY_MPS2],
            gyroscope_radps: [0.0; 3],
            fsr: FsrReading::from_array([per_sensor_kg; 8]),
            battery: BatteryReading {
                charge_fraction: 0.9,
                current_a: -1.5,
                status_raw: 0.0,
                temperature: 30.0,
                charging: false,
            },
            joint_status: [0; JOINT_COUNT],
            touch: [0.0; 14],
        }
    }

    fn step(&mut self, dt_s: f64, tau_s: f64, min_stiffness: f64) {
        if !self.commanded || dt_s.is_nan() || dt_s <= 0.0 {
            return;
        }
        let alpha = 1.0 - (-dt_s / tau_s.max(1e-6)).exp();
        for i in 0..JOINT_COUNT {
            let target = self.command.position_rad[i];
            if self.command.stiffness[i] >= min_stiffness && target.is_finite() {
                self.position_rad[i] += (target - self.position_rad[i]) * alpha;
            }
        }
    }

    fn fill_state(&self, state: &mut RobotState) {
        state.joints.position_rad = self.position_rad;
        state.joints.stiffness = self.command.stiffness;
        for i in 0..JOINT_COUNT {
            let error = (self.command.position_rad[i] - self.position_rad[i]).abs();
            state.joints.current_a[i] = if error.is_finite() {
                (error * self.command.stiffness[i]).min(2.0)
            } else {
                0.0
            };
            state.joints.temperature_c[i] = 30.0;
            state.joints.status[i] = self.joint_status[i];
        }
        state.touch = self.touch;
        state.imu.torso_angles_rad = self.torso_angles_rad;
        state.imu.accelerometer_mps2 = self.accelerometer_mps2;
        state.imu.gyroscope_radps = self.gyroscope_radps;
        state.fsr = self.fsr;
        state.battery = self.battery;
        state.sonar_m = [2.55, 2.55];
    }
}

/// One command as the mock received it.
#[derive(Clone, Debug, PartialEq)]
pub struct ReceivedCommand {
    /// Arrival time (s since the server started).
    pub arrival_s: f64,
    /// Index of the latest state message sent before this command arrived (None: before any).
    pub after_state: Option<u64>,
    /// The command, decoded.
    pub command: RobotCommand,
}

/// What the mock did, returned by [`MockLolaServer::stop`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MockReport {
    /// Messages sent (including faulty ones).
    pub states_sent: u64,
    /// Send time of each message (s since start), by index.
    pub state_send_times_s: Vec<f64>,
    /// Faults injected, by message index.
    pub faults_injected: Vec<ScheduledFault>,
    /// Every command received, in order.
    pub commands: Vec<ReceivedCommand>,
    /// Bytes from the client that did not decode as a command map (the reader stops there).
    pub command_decode_errors: u64,
    /// Whether a client connected.
    pub client_connected: bool,
}

struct Shared {
    stop: AtomicBool,
    states_sent: AtomicU64,
    world: Mutex<MockWorld>,
    report: Mutex<MockReport>,
    epoch: Instant,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panicking test thread must not take the mock down with it.
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// A running mock LoLA server.
pub struct MockLolaServer {
    shared: Arc<Shared>,
    socket_path: PathBuf,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for MockLolaServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MockLolaServer")
            .field("socket_path", &self.socket_path)
            .field("states_sent", &self.states_sent())
            .finish()
    }
}

impl MockLolaServer {
    /// Bind the socket and start serving on a background thread. The socket exists when this
    /// returns, so a backend may connect right away.
    pub fn start(config: MockConfig) -> Result<Self, RobotError> {
        super::require_positive("cycle_s", config.cycle_s)?;
        super::require_positive("accept_timeout_s", config.accept_timeout_s)?;
        let path = config.socket_path.clone();
        let setup = |source| RobotError::MockSetup {
            path: path.clone(),
            source,
        };
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == ErrorKind::NotFound => {}
            Err(e) => return Err(setup(e)),
        }
        let listener = UnixListener::bind(&path).map_err(setup)?;
        listener.set_nonblocking(true).map_err(setup)?;
        let shared = Arc::new(Shared {
            stop: AtomicBool::new(false),
            states_sent: AtomicU64::new(0),
            world: Mutex::new(MockWorld::new(config.initial_position_rad)),
            report: Mutex::new(MockReport::default()),
            epoch: Instant::now(),
        });
        let thread_shared = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("mock-lola".into())
            .spawn(move || serve(listener, config, thread_shared))
            .map_err(setup)?;
        Ok(Self {
            shared,
            socket_path: path,
            thread: Some(thread),
        })
    }

    /// The socket path.
    pub fn socket_path(&self) -> &Path {
        &self.socket_path
    }

    /// Messages sent so far.
    pub fn states_sent(&self) -> u64 {
        self.shared.states_sent.load(Ordering::Acquire)
    }

    /// Commands received so far (a copy).
    pub fn commands(&self) -> Vec<ReceivedCommand> {
        lock(&self.shared.report).commands.clone()
    }

    /// Read or change the simulated robot (e.g. tilt the torso to simulate a fall).
    pub fn with_world<R>(&self, f: impl FnOnce(&mut MockWorld) -> R) -> R {
        f(&mut lock(&self.shared.world))
    }

    /// Whether the serving thread has finished (max cycles reached, client gone, or stopped).
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }

    /// Stop serving, close the connection, remove the socket file and return the report.
    pub fn stop(mut self) -> MockReport {
        self.shutdown();
        std::mem::take(&mut *lock(&self.shared.report))
    }

    fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(thread) = self.thread.take() {
            if thread.join().is_err() {
                tracing::error!("mock LoLA server thread panicked");
            }
        }
        let _ = std::fs::remove_file(&self.socket_path);
    }
}

impl Drop for MockLolaServer {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn elapsed_s(shared: &Shared) -> f64 {
    shared.epoch.elapsed().as_secs_f64()
}

fn serve(listener: UnixListener, config: MockConfig, shared: Arc<Shared>) {
    let deadline = Instant::now() + Duration::from_secs_f64(config.accept_timeout_s);
    let stream = loop {
        if shared.stop.load(Ordering::Acquire) || Instant::now() > deadline {
            return;
        }
        match listener.accept() {
            Ok((stream, _)) => break stream,
            Err(e) if e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::Interrupted => {
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(e) => {
                tracing::error!(error = %e, "mock LoLA accept failed");
                return;
            }
        }
    };
    // One client: stop listening, so that a client connecting again after this one's link
    // closes is refused rather than queued on a listener nobody accepts from.
    drop(listener);
    if stream.set_nonblocking(false).is_err() {
        return;
    }
    lock(&shared.report).client_connected = true;
    let reader = match stream.try_clone() {
        Ok(read_half) => {
            let reader_shared = Arc::clone(&shared);
            std::thread::Builder::new()
                .name("mock-lola-commands".into())
                .spawn(move || read_commands(read_half, reader_shared))
                .ok()
        }
        Err(_) => None,
    };
    write_states(&stream, &config, &shared);
    let _ = stream.shutdown(std::net::Shutdown::Both);
    if let Some(reader) = reader {
        if reader.join().is_err() {
            tracing::error!("mock LoLA command reader panicked");
        }
    }
}

fn write_states(mut stream: &UnixStream, config: &MockConfig, shared: &Shared) {
    let faults: BTreeMap<u64, MockFault> =
        config.faults.iter().map(|f| (f.cycle, f.fault)).collect();
    let cycle = Duration::from_secs_f64(config.cycle_s);
    let mut state = RobotState::default();
    state.identity.update_from([
        "MIMICMOCKBODY0000001",
        "6.0.0",
        "MIMICMOCKHEAD0000001",
        "6.0.0",
    ]);
    let mut scratch = Vec::with_capacity(2 * LOLA_STATE_FRAME_BYTES);
    let mut frame = [0u8; LOLA_STATE_FRAME_BYTES];
    let mut next_send = Instant::now();
    let mut last_step = Instant::now();
    let mut index: u64 = 0;
    loop {
        if shared.stop.load(Ordering::Acquire) {
            return;
        }
        if config.max_cycles.is_some_and(|max| index >= max) {
            // Give the client one cycle to answer the last state before closing.
            std::thread::sleep(cycle);
            return;
        }
        let fault = faults.get(&index).copied();
        let mut send_at = next_send;
        if let Some(MockFault::Late { delay_s }) = fault {
            send_at += Duration::from_secs_f64(delay_s.max(0.0));
        }
        let now = Instant::now();
        if send_at > now {
            std::thread::sleep(send_at - now);
        }
        {
            let mut world = lock(&shared.world);
            let now = Instant::now();
            world.step(
                now.duration_since(last_step).as_secs_f64(),
                config.joint_time_constant_s,
                config.min_moving_stiffness,
            );
            last_step = now;
            world.fill_state(&mut state);
        }
        state.cycle = index;
        if encode_state_frame(&state, config.battery_layout, &mut scratch, &mut frame).is_err() {
            tracing::error!("mock LoLA state does not fit 896 bytes");
            return;
        }
        // Published before the write so a fast reply is attributed to this state.
        shared.states_sent.store(index + 1, Ordering::Release);
        let written = match fault {
            Some(MockFault::Truncated { keep_bytes }) => {
                let keep = keep_bytes.min(LOLA_STATE_FRAME_BYTES - 1);
                stream.write_all(&frame[..keep])
            }
            Some(MockFault::Malformed(kind)) => {
                let bad = malformed_frame(kind, &state, config.battery_layout);
                stream.write_all(&bad)
            }
            _ => stream.write_all(&frame),
        };
        let sent_s = elapsed_s(shared);
        if written.is_err() {
            // Client gone.
            return;
        }
        {
            let mut report = lock(&shared.report);
            report.states_sent = index + 1;
            report.state_send_times_s.push(sent_s);
            if let Some(fault) = fault {
                report.faults_injected.push(ScheduledFault {
                    cycle: index,
                    fault,
                });
            }
        }
        index += 1;
        next_send += cycle;
        // If we fell far behind (machine stalled), restart the schedule from now.
        let now = Instant::now();
        if now > next_send + 4 * cycle {
            next_send = now + cycle;
        }
    }
}

fn read_commands(stream: UnixStream, shared: Arc<Shared>) {
    let mut de = rmp_serde::Deserializer::new(BufReader::new(stream));
    loop {
        match CommandWire::deserialize(&mut de) {
            Ok(wire) => {
                let arrival_s = elapsed_s(&shared);
                let sent = shared.states_sent.load(Ordering::Acquire);
                let mut command = RobotCommand::default();
                wire.write_into(&mut command);
                {
                    let mut world = lock(&shared.world);
                    world.command = command;
                    world.commanded = true;
                }
                lock(&shared.report).commands.push(ReceivedCommand {
                    arrival_s,
                    after_state: sent.checked_sub(1),
                    command,
                });
            }
            Err(rmp_serde::decode::Error::InvalidMarkerRead(e))
                if e.kind() == ErrorKind::UnexpectedEof =>
            {
                return;
            }
            Err(e) => {
                if !shared.stop.load(Ordering::Acquire) {
                    tracing::warn!(error = %e, "mock LoLA: undecodable command, reader stops");
                    lock(&shared.report).command_decode_errors += 1;
                }
                return;
            }
        }
    }
}

/// One entry of a hand-built (possibly malformed) map.
enum Value<'a> {
    Floats(&'a [f32]),
    Ints(&'a [i32]),
    Strs(&'a [&'a str]),
    Str(&'a str),
}

impl Serialize for Value<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Value::Floats(v) => v.serialize(s),
            Value::Ints(v) => v.serialize(s),
            Value::Strs(v) => v.serialize(s),
            Value::Str(v) => v.serialize(s),
        }
    }
}

struct Entries<'a>(Vec<(&'static str, Value<'a>)>);

impl Serialize for Entries<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_map(self.0.iter().map(|(k, v)| (*k, v)))
    }
}

fn f32s<const N: usize>(v: &[f64; N]) -> [f32; N] {
    let mut out = [0.0f32; N];
    for (o, x) in out.iter_mut().zip(v) {
        *o = *x as f32;
    }
    out
}

/// Build a full 896-byte frame that is not a valid LoLA state map.
fn malformed_frame(
    kind: MalformedKind,
    state: &RobotState,
    layout: BatteryLayout,
) -> [u8; LOLA_STATE_FRAME_BYTES] {
    let mut frame = [0u8; LOLA_STATE_FRAME_BYTES];
    if let MalformedKind::Garbage { seed } = kind {
        let mut x = seed | 1;
        for b in frame.iter_mut() {
            // xorshift64
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            *b = (x >> 24) as u8;
        }
        return frame;
    }
    let ids = state.identity.as_array();
    let battery = layout.encode(&state.battery);
    let acc = f32s(&state.imu.accelerometer_mps2);
    let gyr = f32s(&state.imu.gyroscope_radps);
    let ang = f32s(&state.imu.torso_angles_rad);
    let sonar = f32s(&state.sonar_m);
    let fsr = f32s(&state.fsr.as_array());
    let touch = f32s(&state.touch);
    let pos = f32s(&state.joints.position_rad);
    let stiff = f32s(&state.joints.stiffness);
    let cur = f32s(&state.joints.current_a);
    let temp = f32s(&state.joints.temperature_c);
    let mut entries = vec![
        ("RobotConfig", Value::Strs(&ids)),
        ("Battery", Value::Floats(&battery)),
        ("Accelerometer", Value::Floats(&acc)),
        ("Gyroscope", Value::Floats(&gyr)),
        ("Angles", Value::Floats(&ang)),
        ("Sonar", Value::Floats(&sonar)),
        ("FSR", Value::Floats(&fsr)),
        ("Touch", Value::Floats(&touch)),
        ("Position", Value::Floats(&pos)),
        ("Stiffness", Value::Floats(&stiff)),
        ("Current", Value::Floats(&cur)),
        ("Temperature", Value::Floats(&temp)),
        ("Status", Value::Ints(&state.joints.status)),
    ];
    match kind {
        MalformedKind::MissingKey => entries.retain(|(k, _)| *k != "Position"),
        MalformedKind::ShortArray => {
            for e in entries.iter_mut() {
                if e.0 == "Position" {
                    e.1 = Value::Floats(&pos[..JOINT_COUNT - 1]);
                }
            }
        }
        MalformedKind::WrongType => {
            for e in entries.iter_mut() {
                if e.0 == "Position" {
                    e.1 = Value::Str("not a joint array");
                }
            }
        }
        MalformedKind::CutInFrame { .. } | MalformedKind::Garbage { .. } => {}
    }
    let mut bytes = Vec::new();
    if rmp_serde::encode::write_named(&mut bytes, &Entries(entries)).is_err() {
        return frame;
    }
    let keep = match kind {
        MalformedKind::CutInFrame { keep_bytes } => keep_bytes,
        _ => bytes.len(),
    }
    .min(bytes.len())
    .min(LOLA_STATE_FRAME_BYTES);
    frame[..keep].copy_from_slice(&bytes[..keep]);
    frame
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::lola::{decode_state, ChargingFlag, LolaBackend, LolaConfig};
    use crate::robot::{RobotInterface, RobotState};

    /// A fresh socket path in the temp dir (unique per test and process).
    pub(crate) fn temp_socket(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("mimic-lola-{}-{}.sock", name, std::process::id()))
    }

    #[test]
    fn mock_state_frame_is_exactly_896_bytes() {
        let world = MockWorld::new([0.1; JOINT_COUNT]);
        let mut state = RobotState::default();
        state.identity.update_from([
            "MIMICMOCKBODY0000001",
            "6.0.0",
            "MIMICMOCKHEAD0000001",
            "6.0.0",
        ]);
        world.fill_state(&mut state);
        let mut scratch = Vec::new();
        let mut frame = [0u8; LOLA_STATE_FRAME_BYTES];
        let n =
            encode_state_frame(&state, BatteryLayout::default(), &mut scratch, &mut frame).unwrap();
        assert_eq!(n, LOLA_STATE_FRAME_BYTES);
    }

    #[test]
    fn malformed_frames_do_not_decode() {
        let world = MockWorld::new([0.1; JOINT_COUNT]);
        let mut state = RobotState::default();
        world.fill_state(&mut state);
        let kinds = [
            MalformedKind::Garbage { seed: 7 },
            MalformedKind::MissingKey,
            MalformedKind::ShortArray,
            MalformedKind::WrongType,
            MalformedKind::CutInFrame { keep_bytes: 300 },
        ];
        for kind in kinds {
            let frame = malformed_frame(kind, &state, BatteryLayout::default());
            let mut out = RobotState::default();
            let r = decode_state(
                &frame,
                BatteryLayout::default(),
                ChargingFlag::Bit7Set,
                &mut out,
            );
            assert!(r.is_err(), "{kind:?} decoded");
        }
        // The untouched hand-built map does decode (so the faults above are the cause).
        let mut good = Vec::new();
        let mut frame = [0u8; LOLA_STATE_FRAME_BYTES];
        encode_state_frame(&state, BatteryLayout::default(), &mut good, &mut frame).unwrap();
        let mut out = RobotState::default();
        decode_state(
            &frame,
            BatteryLayout::default(),
            ChargingFlag::Bit7Set,
            &mut out,
        )
        .unwrap();
    }

    #[test]
    fn joint_model_follows_commands_with_lag() {
        let mut w = MockWorld::new([0.0; JOINT_COUNT]);
        w.command.position_rad = [1.0; JOINT_COUNT];
        w.command.stiffness = [1.0; JOINT_COUNT];
        w.command.stiffness[0] = 0.0;
        w.commanded = true;
        w.step(0.03, 0.03, 0.05);
        // One time constant: 1 - 1/e.
        assert!((w.position_rad[1] - (1.0 - (-1.0f64).exp())).abs() < 1e-12);
        assert_eq!(w.position_rad[0], 0.0, "limp joint must not move");
    }

    #[test]
    fn stop_before_client_connects_is_clean() {
        let path = temp_socket("noclient");
        let server = MockLolaServer::start(MockConfig::new(&path)).unwrap();
        assert!(path.exists());
        let report = server.stop();
        assert!(!report.client_connected);
        assert_eq!(report.states_sent, 0);
        assert!(!path.exists());
    }

    #[test]
    fn backend_gets_states_and_mock_gets_commands() {
        let path = temp_socket("smoke");
        let mut cfg = MockConfig::new(&path);
        cfg.max_cycles = Some(20);
        let server = MockLolaServer::start(cfg).unwrap();
        let mut backend = LolaBackend::connect(LolaConfig::with_socket_path(&path)).unwrap();
        let cmd = RobotCommand {
            stiffness: [1.0; JOINT_COUNT],
            position_rad: [0.5; JOINT_COUNT],
            ..RobotCommand::default()
        };
        let mut cycles = Vec::new();
        for _ in 0..20 {
            let state = backend.wait_for_state().unwrap();
            cycles.push(state.cycle);
            assert_eq!(state.identity.body_id, "MIMICMOCKBODY0000001");
            backend.send_command(&cmd).unwrap();
        }
        assert_eq!(cycles, (0..20).collect::<Vec<_>>());
        // A second command for the same state is refused.
        assert!(matches!(
            backend.send_command(&cmd),
            Err(RobotError::CommandWithoutState { .. })
        ));
        let last = backend.state().joints.position_rad[3];
        assert!(last > 0.1 && last < 0.5, "joint lag model: {last}");
        drop(backend);
        let report = server.stop();
        assert_eq!(report.states_sent, 20);
        assert_eq!(report.commands.len(), 20);
        assert_eq!(report.command_decode_errors, 0);
    }
    fn median(values: &mut [f64]) -> f64 {
        values.sort_by(|a, b| a.total_cmp(b));
        values[values.len() / 2]
    }

    #[test]
    fn loop_runs_at_83_hz_with_one_command_per_state() {
        let path = temp_socket("rate");
        let n = 250u64;
        let mut cfg = MockConfig::new(&path);
        cfg.max_cycles = Some(n);
        let server = MockLolaServer::start(cfg).unwrap();
        let mut backend = LolaBackend::connect(LolaConfig::with_socket_path(&path)).unwrap();
        let mut cmd = RobotCommand {
            stiffness: [0.5; JOINT_COUNT],
            ..RobotCommand::default()
        };
        let mut times = Vec::new();
        loop {
            match backend.wait_for_state() {
                Ok(state) => times.push(state.time_s),
                Err(RobotError::Disconnected { .. }) => break,
                Err(e) => panic!("unexpected {e}"),
            }
            cmd.position_rad[0] = 0.001 * times.len() as f64;
            backend.send_command(&cmd).unwrap();
        }
        let stats = backend.link_stats();
        drop(backend);
        let report = server.stop();
        assert_eq!(times.len() as u64, n);
        assert_eq!(stats.states_received, n);
        assert_eq!(stats.commands_sent, n);
        assert_eq!(stats.truncated_states + stats.malformed_states, 0);
        // Every state got exactly one command, in order.
        assert_eq!(report.commands.len() as u64, n);
        let mut per_state = vec![0u32; n as usize];
        for c in &report.commands {
            if let Some(i) = c.after_state {
                per_state[i as usize] += 1;
            }
        }
        let exactly_one = per_state.iter().filter(|c| **c == 1).count();
        assert!(
            exactly_one as f64 >= 0.95 * n as f64,
            "{exactly_one} of {n}"
        );
        for (i, c) in report.commands.iter().enumerate() {
            assert_eq!(
                c.command.position_rad[0],
                f64::from((0.001 * (i + 1) as f64) as f32)
            );
        }
        // Rate: states every 12 ms on average (≈ 83 Hz), as sent and as received.
        let sent = &report.state_send_times_s;
        let sent_period = (sent[sent.len() - 1] - sent[0]) / (sent.len() - 1) as f64;
        let recv_period = (times[times.len() - 1] - times[0]) / (times.len() - 1) as f64;
        let arrivals: Vec<f64> = report.commands.iter().map(|c| c.arrival_s).collect();
        let cmd_period = (arrivals[arrivals.len() - 1] - arrivals[0]) / (arrivals.len() - 1) as f64;
        let mut latency: Vec<f64> = report
            .commands
            .iter()
            .filter_map(|c| c.after_state.map(|i| c.arrival_s - sent[i as usize]))
            .collect();
        let median_latency = median(&mut latency);
        println!(
            "mock period {:.3} ms, backend period {:.3} ms, command period {:.3} ms ({:.1} Hz), \
             median state->command latency {:.3} ms, max inter-arrival {:.3} ms, late {}",
            sent_period * 1e3,
            recv_period * 1e3,
            cmd_period * 1e3,
            1.0 / cmd_period,
            median_latency * 1e3,
            stats.max_inter_arrival_s * 1e3,
            stats.late_states
        );
        for period in [sent_period, recv_period, cmd_period] {
            assert!((period - 0.012).abs() < 0.0015, "period {period}");
        }
        assert!(median_latency < 0.006, "latency {median_latency}");
    }

    #[test]
    fn faults_are_counted_skipped_and_answered() {
        let path = temp_socket("faults");
        let n = 200u64;
        let mut cfg = MockConfig::new(&path);
        cfg.max_cycles = Some(n);
        let faults = [
            (20, MockFault::Truncated { keep_bytes: 400 }),
            (40, MockFault::Malformed(MalformedKind::Garbage { seed: 3 })),
            (60, MockFault::Malformed(MalformedKind::MissingKey)),
            (80, MockFault::Malformed(MalformedKind::ShortArray)),
            (100, MockFault::Malformed(MalformedKind::WrongType)),
            (
                120,
                MockFault::Malformed(MalformedKind::CutInFrame { keep_bytes: 500 }),
            ),
            (140, MockFault::Late { delay_s: 0.030 }),
            (160, MockFault::Late { delay_s: 0.025 }),
            (180, MockFault::Truncated { keep_bytes: 1 }),
        ];
        cfg.faults = faults
            .iter()
            .map(|(cycle, fault)| ScheduledFault {
                cycle: *cycle,
                fault: *fault,
            })
            .collect();
        let server = MockLolaServer::start(cfg).unwrap();
        let mut backend = LolaBackend::connect(LolaConfig::with_socket_path(&path)).unwrap();
        let cmd = RobotCommand::default();
        let mut truncated = Vec::new();
        let mut malformed = Vec::new();
        let mut good = 0u64;
        loop {
            match backend.wait_for_state() {
                Ok(_) => {
                    good += 1;
                    backend.send_command(&cmd).unwrap();
                }
                // Skipped cycle: no command; the backend repeats the last one itself.
                Err(RobotError::TruncatedState {
                    cycle,
                    received_bytes,
                    ..
                }) => {
                    truncated.push((cycle, received_bytes));
                }
                Err(RobotError::MalformedState { cycle, .. }) => malformed.push(cycle),
                Err(RobotError::Disconnected { .. }) => break,
                Err(e) => panic!("unexpected {e}"),
            }
        }
        let stats = backend.link_stats();
        drop(backend);
        let report = server.stop();
        println!("fault run: {stats:?}");
        assert_eq!(truncated, vec![(20, 400), (180, 1)]);
        assert_eq!(malformed, vec![40, 60, 80, 100, 120]);
        assert_eq!(good, n - 7);
        assert_eq!(stats.states_received, n - 7);
        assert_eq!(stats.truncated_states, 2);
        assert_eq!(stats.malformed_states, 5);
        assert!(stats.late_states >= 2, "late {}", stats.late_states);
        assert!(stats.max_inter_arrival_s > 0.030);
        // One command per message all the same: 193 by the caller, 7 repeated by the backend
        // (the last skip is answered when the caller waits again).
        assert_eq!(stats.auto_replies, 7);
        assert_eq!(stats.commands_sent, n);
        assert_eq!(report.commands.len() as u64, n);
        assert_eq!(report.faults_injected.len(), faults.len());
        assert_eq!(report.command_decode_errors, 0);
    }

    #[test]
    fn safety_layer_in_the_loop_keeps_limits_and_reacts_to_a_fall() {
        use crate::robot::safety::{
            ControllerOutput, JointLimits, SafetyConfig, SafetyLayer, SafetyMode,
        };
        let limits =
            JointLimits::new([-1.0; JOINT_COUNT], [1.0; JOINT_COUNT], [2.0; JOINT_COUNT]).unwrap();
        let mut cfg = SafetyConfig::new(limits.clone(), [0.2; JOINT_COUNT], [0.0; JOINT_COUNT]);
        cfg.stiffness_ramp_up_s = 0.2;
        let mut safety = SafetyLayer::new(cfg).unwrap();
        let path = temp_socket("safety");
        let mut mcfg = MockConfig::new(&path);
        mcfg.max_cycles = Some(160);
        let server = MockLolaServer::start(mcfg).unwrap();
        let mut backend = LolaBackend::connect(LolaConfig::with_socket_path(&path)).unwrap();
        safety.start();
        let mut out = RobotCommand::default();
        let mut sent = Vec::new();
        loop {
            let state = match backend.wait_for_state() {
                Ok(s) => s.clone(),
                Err(RobotError::Disconnected { .. }) => break,
                Err(e) => panic!("unexpected {e}"),
            };
            if state.cycle == 120 {
                server.with_world(|w| w.torso_angles_rad = [0.0, 1.0]);
            }
            // A wild controller: huge square wave, NaN every 7th cycle.
            let wild = if state.cycle % 20 < 10 { 50.0 } else { -50.0 };
            let mut target = [wild; JOINT_COUNT];
            if state.cycle % 7 == 0 {
                target[3] = f64::NAN;
            }
            let c = ControllerOutput {
                position_rad: target,
                stiffness: [1.0; JOINT_COUNT],
                input_fresh: true,
            };
            safety.apply(&state, &c, &mut out);
            backend.send_command(&out).unwrap();
            sent.push((state.time_s, out.position_rad));
        }
        drop(backend);
        let report = server.stop();
        assert_eq!(safety.mode(), SafetyMode::Fallen);
        let last = report.commands.last().unwrap();
        assert_eq!(last.command.stiffness, [f64::from(0.1f32); JOINT_COUNT]);
        // Every command the robot received is in limits and velocity-limited (f32 rounding).
        for w in report.commands.windows(2) {
            assert!(limits.contains(&w[1].command.position_rad));
        }
        for w in sent.windows(2) {
            let dt = (w[1].0 - w[0].0).min(0.05);
            for j in 0..JOINT_COUNT {
                assert!((w[1].1[j] - w[0].1[j]).abs() <= 2.0 * dt + 1e-12);
            }
        }
        assert!(
            safety
                .events()
                .count(crate::robot::safety::SafetyEventKind::VelocityClamped)
                > 0
        );
        assert!(
            safety
                .events()
                .count(crate::robot::safety::SafetyEventKind::PositionClamped)
                > 0
        );
    }
    #[test]
    fn timeout_is_typed_and_the_loop_resumes() {
        let path = temp_socket("timeout");
        let mut cfg = MockConfig::new(&path);
        cfg.max_cycles = Some(10);
        cfg.faults = vec![ScheduledFault {
            cycle: 5,
            fault: MockFault::Late { delay_s: 0.3 },
        }];
        let server = MockLolaServer::start(cfg).unwrap();
        let mut lola = LolaConfig::with_socket_path(&path);
        lola.state_timeout_s = 0.2;
        let mut backend = LolaBackend::connect(lola).unwrap();
        let cmd = RobotCommand::default();
        let mut cycles = Vec::new();
        let mut timeouts = 0;
        loop {
            match backend.wait_for_state() {
                Ok(s) => {
                    cycles.push(s.cycle);
                    backend.send_command(&cmd).unwrap();
                }
                Err(RobotError::Timeout { waited_s, .. }) => {
                    assert_eq!(waited_s, 0.2);
                    timeouts += 1;
                }
                Err(RobotError::Disconnected { .. }) => break,
                Err(e) => panic!("unexpected {e}"),
            }
        }
        assert_eq!(cycles, (0..10).collect::<Vec<_>>());
        assert_eq!(timeouts, 1);
        assert_eq!(backend.link_stats().timeouts, 1);
        assert_eq!(backend.link_stats().auto_replies, 0);
        drop(backend);
        assert_eq!(server.stop().commands.len(), 10);
    }

    #[test]
    fn connect_with_retry_waits_for_a_late_server() {
        let path = temp_socket("retry");
        let _ = std::fs::remove_file(&path);
        let err = LolaBackend::connect_with_retry(LolaConfig::with_socket_path(&path), 2, 0.01);
        assert!(matches!(err, Err(RobotError::Connect { .. })));
        let p2 = path.clone();
        let starter = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(60));
            let mut cfg = MockConfig::new(&p2);
            cfg.max_cycles = Some(3);
            MockLolaServer::start(cfg).unwrap()
        });
        let mut backend =
            LolaBackend::connect_with_retry(LolaConfig::with_socket_path(&path), 100, 0.01)
                .unwrap();
        let server = starter.join().unwrap();
        assert_eq!(backend.wait_for_state().unwrap().cycle, 0);
        backend.send_command(&RobotCommand::default()).unwrap();
        drop(backend);
        server.stop();
    }

    #[test]
    fn hulks_battery_order_round_trips_through_the_socket() {
        let path = temp_socket("battery");
        let mut cfg = MockConfig::new(&path);
        cfg.max_cycles = Some(2);
        cfg.battery_layout = BatteryLayout::ChargeStatusCurrentTemperature;
        let server = MockLolaServer::start(cfg).unwrap();
        server.with_world(|w| {
            w.battery.current_a = -2.5;
            w.battery.status_raw = 128.0;
        });
        let mut lola = LolaConfig::with_socket_path(&path);
        lola.battery_layout = BatteryLayout::ChargeStatusCurrentTemperature;
        let mut backend = LolaBackend::connect(lola).unwrap();
        let s = backend.wait_for_state().unwrap();
        assert_eq!(s.battery.current_a, -2.5);
        assert_eq!(s.battery.status_raw, 128.0);
        assert!(s.battery.charging);
        assert!((s.fsr.total_kg() - 5.3).abs() < 1e-5);
        assert!((s.imu.accelerometer_mps2[2] - STANDARD_GRAVITY_MPS2).abs() < 1e-5);
        backend.send_command(&RobotCommand::default()).unwrap();
        drop(backend);
        server.stop();
    }
}
