//! The robot's remote channel: the workbench watches and steers a `mimic run` on another
//! machine (the real NAO) over UDP.
//!
//! `mimic run --remote 0.0.0.0:9764?from=WORKBENCH_IP` binds the channel where told; it
//! admits one peer through the same allow-list as the MVN stream ([`crate::net`]: the
//! configured address, else the first valid sender, kept). Every datagram is
//! `MIMR`, a version byte and one MessagePack-encoded [`RemoteMessage`]:
//!
//! * workbench → robot: [`RemoteMessage::Hello`] about every 0.25 s (telemetry goes to the
//!   address of the latest hello and stops [`PEER_SILENCE_S`] after the last one), operator
//!   requests (stiffness on/off, emergency stop, reset fall; each numbered, sent more than
//!   once, applied once) and parameter snapshots (validated, and checked against the robot's
//!   cycle, before they reach the loop; a refused one is answered with the reason);
//! * robot → workbench: one [`RemoteTelemetry`] per tick (what the tick decided, the
//!   measured joints, battery, foot loads, the emergency-stop latch) and the parameter
//!   snapshot in force ([`RemoteMessage::ParamsInForce`], on every change and once a second).
//!
//! Threads: a receiver (blocking reads with a short timeout) and a sender (waits for the
//! tick's telemetry). The loop sees the channel as a [`TickObserver`]
//! ([`RemoteObserver`]): an emergency stop is an atomic flag read before the next tick, so
//! it reaches the robot with the next command; the tick copies its telemetry into a
//! preallocated slot and never blocks, allocates or touches the socket.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, Sender, SyncSender};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::{
    check_cycle, OperatorRequest, ParamsSender, RuntimeParams, TickInput, TickObserver, TickOutput,
};
use crate::net::{Admission, PeerPin, PeerPolicy, PeerStats};
use crate::robot::{BatteryReading, JointArray, RobotState};

/// First bytes of every datagram of the channel.
pub const REMOTE_MAGIC: [u8; 4] = *b"MIMR";
/// Version byte after the magic.
pub const REMOTE_VERSION: u8 = 1;
/// Largest datagram either side sends or reads (bytes).
pub const MAX_DATAGRAM_BYTES: usize = 16 * 1024;
/// The channel's default port.
pub const DEFAULT_REMOTE_PORT: u16 = 9764;
/// Telemetry stops this long after the peer's last hello (s).
pub const PEER_SILENCE_S: f64 = 2.0;
/// How often the snapshot in force is sent again (s).
const PARAMS_REPEAT_S: f64 = 1.0;
/// The receiver's read timeout (s): how soon it sees a stop request.
const READ_TIMEOUT_S: f64 = 0.02;

/// What went wrong on the remote channel.
#[derive(Debug, Error)]
pub enum RemoteError {
    /// The channel's address is not `IP:PORT[?from=PEER]`.
    #[error("remote channel address {text:?}: {reason}")]
    Address {
        /// The text given.
        text: String,
        /// Why it does not parse.
        reason: String,
    },
    /// The socket could not be bound or set up.
    #[error("remote channel {addr}: cannot {op}: {source}")]
    Socket {
        /// The address.
        addr: SocketAddr,
        /// What failed.
        op: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A datagram shorter than the header.
    #[error("datagram of {len} bytes is shorter than the 5-byte header")]
    TooShort {
        /// Its length.
        len: usize,
    },
    /// A datagram that does not start with `MIMR`.
    #[error("datagram starts with {found:?}, not MIMR")]
    BadMagic {
        /// Its first four bytes.
        found: [u8; 4],
    },
    /// Another version of the channel.
    #[error("datagram of channel version {found}; this build speaks version {REMOTE_VERSION}")]
    Version {
        /// The version byte.
        found: u8,
    },
    /// The payload is not a message.
    #[error("datagram payload ({len} bytes from byte 5) is not a remote message: {reason}")]
    Payload {
        /// Payload length.
        len: usize,
        /// The decoder's message.
        reason: String,
    },
    /// A message too large for one datagram.
    #[error("message of {len} bytes exceeds the {MAX_DATAGRAM_BYTES}-byte datagram limit")]
    TooLong {
        /// Its encoded length.
        len: usize,
    },
    /// A message could not be encoded.
    #[error("cannot encode a remote message: {reason}")]
    Encode {
        /// The encoder's message.
        reason: String,
    },
    /// A thread could not be started.
    #[error("cannot start the remote channel's {what} thread: {source}")]
    Thread {
        /// Which thread.
        what: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}

/// One tick of the robot as the workbench sees it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RemoteTelemetry {
    /// What the tick decided (the command sent, targets, stance, safety, mode, balance).
    pub output: TickOutput,
    /// Measured joint positions (rad, LoLA order).
    pub measured_rad: JointArray,
    /// Battery.
    pub battery: BatteryReading,
    /// Total load on each foot's FSRs `[left, right]` (kg).
    pub foot_load_kg: [f64; 2],
    /// Whether an emergency stop is latched (the workbench's, or the chest button's).
    pub emergency_stopped: bool,
    /// The tick the parameter snapshot in force came into force.
    pub params_since_tick: u64,
}

impl RemoteTelemetry {
    /// An empty record (before the first tick).
    pub fn empty() -> Self {
        RemoteTelemetry {
            output: TickOutput::empty(),
            measured_rad: [0.0; crate::robot::JOINT_COUNT],
            battery: BatteryReading::default(),
            foot_load_kg: [0.0; 2],
            emergency_stopped: false,
            params_since_tick: 0,
        }
    }

    fn fill(&mut self, input: &TickInput, output: &TickOutput) {
        self.output.clone_from(output);
        let robot: &RobotState = &input.robot;
        self.measured_rad = robot.joints.position_rad;
        self.battery = robot.battery;
        self.foot_load_kg = [robot.fsr.left.total_kg(), robot.fsr.right.total_kg()];
    }
}

/// A message of the channel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum RemoteMessage {
    /// Workbench → robot: here I am; send telemetry to this datagram's source.
    Hello,
    /// Workbench → robot: an operator request, numbered so that repeats apply once.
    Request {
        /// Sequence number (wrapping).
        seq: u32,
        /// The request.
        request: OperatorRequest,
    },
    /// Workbench → robot: a parameter snapshot, in force from the robot's next tick.
    Params {
        /// Sequence number, echoed by a refusal.
        seq: u32,
        /// The snapshot.
        params: Box<RuntimeParams>,
    },
    /// Robot → workbench: one tick.
    Telemetry(Box<RemoteTelemetry>),
    /// Robot → workbench: the snapshot in force since `tick`.
    ParamsInForce {
        /// The tick it came into force.
        tick: u64,
        /// The snapshot.
        params: Box<RuntimeParams>,
    },
    /// Robot → workbench: a snapshot the robot refused, and why.
    Refused {
        /// The snapshot's sequence number.
        seq: u32,
        /// Why.
        reason: String,
    },
}

/// Writes `message` as one datagram into `out` (cleared first).
pub fn encode(message: &RemoteMessage, out: &mut Vec<u8>) -> Result<(), RemoteError> {
    out.clear();
    out.extend_from_slice(&REMOTE_MAGIC);
    out.push(REMOTE_VERSION);
    rmp_serde::encode::write(out, message).map_err(|e| RemoteError::Encode {
        reason: e.to_string(),
    })?;
    if out.len() > MAX_DATAGRAM_BYTES {
        return Err(RemoteError::TooLong { len: out.len() });
    }
    Ok(())
}

/// Reads one datagram. Any byte string gives a message or a typed error, never a panic.
pub fn decode(datagram: &[u8]) -> Result<RemoteMessage, RemoteError> {
    let (Some(magic), Some(&version), Some(payload)) =
        (datagram.get(..4), datagram.get(4), datagram.get(5..))
    else {
        return Err(RemoteError::TooShort {
            len: datagram.len(),
        });
    };
    if magic != REMOTE_MAGIC {
        let mut found = [0u8; 4];
        found.copy_from_slice(magic);
        return Err(RemoteError::BadMagic { found });
    }
    if version != REMOTE_VERSION {
        return Err(RemoteError::Version { found: version });
    }
    let mut de = rmp_serde::Deserializer::new(std::io::Cursor::new(payload));
    let message = RemoteMessage::deserialize(&mut de).map_err(|e| RemoteError::Payload {
        len: payload.len(),
        reason: e.to_string(),
    })?;
    if de.position() as usize != payload.len() {
        return Err(RemoteError::Payload {
            len: payload.len(),
            reason: format!(
                "{} bytes after the message",
                payload.len() - de.position() as usize
            ),
        });
    }
    Ok(message)
}

/// Where the channel binds and whom it admits: `IP:PORT`, optionally `?from=PEER`.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct RemoteAddress {
    /// Address to bind.
    pub bind: SocketAddr,
    /// The peer admitted.
    pub peer: PeerPolicy,
}

impl std::str::FromStr for RemoteAddress {
    type Err = RemoteError;

    fn from_str(text: &str) -> Result<Self, RemoteError> {
        let err = |reason: String| RemoteError::Address {
            text: text.to_owned(),
            reason,
        };
        let (head, peer) =
            crate::net::split_from_query(text.trim()).map_err(|e| err(e.to_string()))?;
        let bind = head
            .parse::<SocketAddr>()
            .map_err(|_| err("expected IP:PORT to bind, e.g. 0.0.0.0:9764".to_owned()))?;
        Ok(RemoteAddress { bind, peer })
    }
}

/// Counters of the channel (in the run summary).
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RemoteStats {
    /// The address bound.
    pub bound: Option<SocketAddr>,
    /// The peer admitted, and datagrams dropped from others.
    pub peer: PeerStats,
    /// Datagrams from the admitted peer.
    pub datagrams: u64,
    /// Datagrams that did not decode (from the admitted peer, or before one was pinned).
    pub bad_datagrams: u64,
    /// Operator requests applied (repeats not counted), emergency stops among them.
    pub requests: u64,
    pub emergency_stops: u64,
    /// Parameter snapshots passed to the loop, and refused.
    pub snapshots: u64,
    pub snapshots_refused: u64,
    /// Telemetry datagrams sent, and sends that failed.
    pub telemetry_sent: u64,
    pub send_errors: u64,
}

/// Robot → workbench messages the tick queues (no allocation: a bounded channel of copies).
#[derive(Clone, Copy, Debug)]
enum Outgoing {
    ParamsInForce { tick: u64, params: RuntimeParams },
}

/// The tick's latest telemetry, handed to the sender thread.
struct TelemetrySlot {
    telemetry: RemoteTelemetry,
    seq: u64,
}

struct Shared {
    stop: AtomicBool,
    emergency_stop: AtomicBool,
    slot: Mutex<TelemetrySlot>,
    slot_ready: Condvar,
    /// Where telemetry goes, and when the peer last said hello.
    peer: Mutex<Option<(SocketAddr, Instant)>>,
    stats: Mutex<RemoteStats>,
    sent: AtomicU64,
    send_errors: AtomicU64,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The robot's end of the channel: its two threads, stopped on drop.
pub struct RemoteServer {
    shared: Arc<Shared>,
    local: SocketAddr,
    threads: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for RemoteServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RemoteServer")
            .field("local", &self.local)
            .finish()
    }
}

impl RemoteServer {
    /// Binds the channel. Snapshots that arrive go to `params` once they are valid and their
    /// balance period is `robot_cycle_s`; the returned observer joins the loop.
    pub fn bind(
        address: RemoteAddress,
        params: ParamsSender,
        robot_cycle_s: f64,
    ) -> Result<(RemoteServer, RemoteObserver), RemoteError> {
        let addr = address.bind;
        let socket_err = |op, source| RemoteError::Socket { addr, op, source };
        let socket = UdpSocket::bind(addr).map_err(|e| socket_err("bind", e))?;
        socket
            .set_read_timeout(Some(Duration::from_secs_f64(READ_TIMEOUT_S)))
            .map_err(|e| socket_err("set_read_timeout", e))?;
        let local = socket
            .local_addr()
            .map_err(|e| socket_err("local_addr", e))?;
        let send_socket = socket.try_clone().map_err(|e| socket_err("try_clone", e))?;
        let shared = Arc::new(Shared {
            stop: AtomicBool::new(false),
            emergency_stop: AtomicBool::new(false),
            slot: Mutex::new(TelemetrySlot {
                telemetry: RemoteTelemetry::empty(),
                seq: 0,
            }),
            slot_ready: Condvar::new(),
            peer: Mutex::new(None),
            stats: Mutex::new(RemoteStats {
                bound: Some(local),
                ..RemoteStats::default()
            }),
            sent: AtomicU64::new(0),
            send_errors: AtomicU64::new(0),
        });
        let (requests_tx, requests_rx) = mpsc::channel();
        let (outgoing_tx, outgoing_rx) = mpsc::sync_channel(16);
        let (refusals_tx, refusals_rx) = mpsc::channel();
        let receiver = Receiving {
            socket,
            shared: Arc::clone(&shared),
            pin: PeerPin::new(address.peer),
            params,
            robot_cycle_s,
            requests: requests_tx,
            refusals: refusals_tx,
            last_request_seq: None,
        };
        let sender = Sending {
            socket: send_socket,
            shared: Arc::clone(&shared),
            outgoing: outgoing_rx,
            refusals: refusals_rx,
            in_force: None,
            last_params_sent: None,
            last_peer: None,
            seen_seq: 0,
            telemetry: RemoteTelemetry::empty(),
            buf: Vec::with_capacity(MAX_DATAGRAM_BYTES),
        };
        let thread = |name: &'static str, f: Box<dyn FnOnce() + Send>| {
            std::thread::Builder::new()
                .name(name.into())
                .spawn(f)
                .map_err(|source| RemoteError::Thread { what: name, source })
        };
        let mut threads = Vec::with_capacity(2);
        threads.push(thread("mimic-remote-rx", Box::new(move || receiver.run()))?);
        match thread("mimic-remote-tx", Box::new(move || sender.run())) {
            Ok(t) => threads.push(t),
            Err(e) => {
                shared.stop.store(true, Ordering::Relaxed);
                return Err(e);
            }
        }
        let observer = RemoteObserver {
            shared: Arc::clone(&shared),
            requests: requests_rx,
            outgoing: outgoing_tx,
            emergency_stopped: false,
            chest_pressed: false,
            params_since_tick: 0,
        };
        Ok((
            RemoteServer {
                shared,
                local,
                threads,
            },
            observer,
        ))
    }

    /// The address the channel is bound to.
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    /// The counters so far.
    pub fn stats(&self) -> RemoteStats {
        let mut s = *lock(&self.shared.stats);
        s.telemetry_sent = self.shared.sent.load(Ordering::Relaxed);
        s.send_errors = self.shared.send_errors.load(Ordering::Relaxed);
        s
    }

    /// Stops both threads and returns the counters.
    pub fn stop(mut self) -> RemoteStats {
        self.shutdown();
        self.stats()
    }

    fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        self.shared.slot_ready.notify_all();
        for t in self.threads.drain(..) {
            if t.join().is_err() {
                tracing::error!("a remote channel thread panicked");
            }
        }
    }
}

impl Drop for RemoteServer {
    fn drop(&mut self) {
        self.shutdown();
    }
}

struct Receiving {
    socket: UdpSocket,
    shared: Arc<Shared>,
    pin: PeerPin,
    params: ParamsSender,
    robot_cycle_s: f64,
    requests: Sender<OperatorRequest>,
    refusals: Sender<(u32, String)>,
    last_request_seq: Option<u32>,
}

impl Receiving {
    fn run(mut self) {
        let mut buf = vec![0u8; MAX_DATAGRAM_BYTES];
        while !self.shared.stop.load(Ordering::Relaxed) {
            let (len, from) = match self.socket.recv_from(&mut buf) {
                Ok(r) => r,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::Interrupted
                    ) =>
                {
                    continue
                }
                Err(e) => {
                    tracing::warn!(error = %e, "remote channel read failed");
                    std::thread::sleep(Duration::from_secs_f64(READ_TIMEOUT_S));
                    continue;
                }
            };
            let admission = self.pin.check(from);
            if admission == Admission::Drop {
                lock(&self.shared.stats).peer = self.pin.stats();
                continue;
            }
            let message = buf.get(..len).map(decode);
            let mut stats = lock(&self.shared.stats);
            match message {
                Some(Ok(m)) => {
                    if admission == Admission::Unpinned {
                        self.pin.pin(from);
                    }
                    stats.datagrams += 1;
                    stats.peer = self.pin.stats();
                    drop(stats);
                    self.handle(m, from);
                }
                _ => {
                    stats.bad_datagrams += 1;
                    stats.peer = self.pin.stats();
                }
            }
        }
    }

    fn handle(&mut self, message: RemoteMessage, from: SocketAddr) {
        match message {
            RemoteMessage::Hello => {
                *lock(&self.shared.peer) = Some((from, Instant::now()));
            }
            RemoteMessage::Request { seq, request } => {
                // Repeats of a request carry its number: apply it once.
                let fresh = self
                    .last_request_seq
                    .is_none_or(|last| (seq.wrapping_sub(last) as i32) > 0);
                if !fresh {
                    return;
                }
                self.last_request_seq = Some(seq);
                let mut stats = lock(&self.shared.stats);
                stats.requests += 1;
                if request == OperatorRequest::EmergencyStop {
                    stats.emergency_stops += 1;
                    self.shared.emergency_stop.store(true, Ordering::Release);
                } else {
                    let _ = self.requests.send(request);
                }
            }
            RemoteMessage::Params { seq, params } => {
                let checked = check_cycle(&params, self.robot_cycle_s)
                    .map_err(|e| e.to_string())
                    .and_then(|()| self.params.send(*params).map_err(|e| e.to_string()));
                let mut stats = lock(&self.shared.stats);
                match checked {
                    Ok(_) => stats.snapshots += 1,
                    Err(reason) => {
                        stats.snapshots_refused += 1;
                        let _ = self.refusals.send((seq, reason));
                    }
                }
            }
            // Robot → workbench messages arriving here are the peer's mistake.
            RemoteMessage::Telemetry(_)
            | RemoteMessage::ParamsInForce { .. }
            | RemoteMessage::Refused { .. } => {
                lock(&self.shared.stats).bad_datagrams += 1;
            }
        }
    }
}

struct Sending {
    socket: UdpSocket,
    shared: Arc<Shared>,
    outgoing: Receiver<Outgoing>,
    refusals: Receiver<(u32, String)>,
    in_force: Option<(u64, RuntimeParams)>,
    last_params_sent: Option<Instant>,
    last_peer: Option<SocketAddr>,
    seen_seq: u64,
    telemetry: RemoteTelemetry,
    buf: Vec<u8>,
}

impl Sending {
    fn run(mut self) {
        loop {
            let fresh = {
                let slot = lock(&self.shared.slot);
                let (slot, _) = self
                    .shared
                    .slot_ready
                    .wait_timeout_while(slot, Duration::from_millis(100), |s| {
                        s.seq == self.seen_seq && !self.shared.stop.load(Ordering::Relaxed)
                    })
                    .unwrap_or_else(std::sync::PoisonError::into_inner);
                let fresh = slot.seq != self.seen_seq;
                if fresh {
                    self.telemetry.clone_from(&slot.telemetry);
                    self.seen_seq = slot.seq;
                }
                fresh
            };
            if self.shared.stop.load(Ordering::Relaxed) {
                return;
            }
            while let Ok(Outgoing::ParamsInForce { tick, params }) = self.outgoing.try_recv() {
                self.in_force = Some((tick, params));
                self.last_params_sent = None;
            }
            let Some(peer) = self.peer() else {
                continue;
            };
            if self.last_peer != Some(peer) {
                // A new peer gets the snapshot in force at once.
                self.last_peer = Some(peer);
                self.last_params_sent = None;
            }
            while let Ok((seq, reason)) = self.refusals.try_recv() {
                self.send(peer, &RemoteMessage::Refused { seq, reason });
            }
            let params_due = self
                .last_params_sent
                .is_none_or(|t| t.elapsed().as_secs_f64() >= PARAMS_REPEAT_S);
            if let (true, Some((tick, params))) = (params_due, self.in_force) {
                self.send(
                    peer,
                    &RemoteMessage::ParamsInForce {
                        tick,
                        params: Box::new(params),
                    },
                );
                self.last_params_sent = Some(Instant::now());
            }
            if fresh {
                let message = RemoteMessage::Telemetry(Box::new(self.telemetry.clone()));
                if self.send(peer, &message) {
                    self.shared.sent.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    /// The peer telemetry goes to, while it says hello.
    fn peer(&self) -> Option<SocketAddr> {
        let p = *lock(&self.shared.peer);
        p.filter(|(_, at)| at.elapsed().as_secs_f64() < PEER_SILENCE_S)
            .map(|(a, _)| a)
    }

    fn send(&mut self, peer: SocketAddr, message: &RemoteMessage) -> bool {
        let sent = encode(message, &mut self.buf)
            .ok()
            .and_then(|()| self.socket.send_to(&self.buf, peer).ok())
            .is_some();
        if !sent {
            self.shared.send_errors.fetch_add(1, Ordering::Relaxed);
        }
        sent
    }
}

/// The loop's side of the channel: requests in before each tick, telemetry out after it.
pub struct RemoteObserver {
    shared: Arc<Shared>,
    requests: Receiver<OperatorRequest>,
    outgoing: SyncSender<Outgoing>,
    emergency_stopped: bool,
    chest_pressed: bool,
    params_since_tick: u64,
}

impl std::fmt::Debug for RemoteObserver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RemoteObserver")
            .field("emergency_stopped", &self.emergency_stopped)
            .finish()
    }
}

impl TickObserver for RemoteObserver {
    fn on_params(&mut self, tick: u64, params: &RuntimeParams) -> std::io::Result<()> {
        self.params_since_tick = tick;
        // A full queue drops the notice: the snapshot is sent again within a second anyway
        // once a newer one gets through.
        let _ = self.outgoing.try_send(Outgoing::ParamsInForce {
            tick,
            params: *params,
        });
        Ok(())
    }

    fn poll_request(&mut self) -> Option<OperatorRequest> {
        if self.shared.emergency_stop.swap(false, Ordering::Acquire) {
            self.emergency_stopped = true;
            return Some(OperatorRequest::EmergencyStop);
        }
        let r = self.requests.try_recv().ok()?;
        if r == OperatorRequest::ClearEmergencyStop {
            self.emergency_stopped = false;
        }
        Some(r)
    }

    fn on_tick(&mut self, input: &TickInput, output: &TickOutput) -> std::io::Result<()> {
        // The pipeline latches the chest button's press as an emergency stop; so does this
        // mirror of it.
        let chest = input.robot.chest_button_pressed();
        if chest && !self.chest_pressed {
            self.emergency_stopped = true;
        }
        self.chest_pressed = chest;
        // Never wait for the sender thread: a busy slot skips this tick's telemetry.
        if let Ok(mut slot) = self.shared.slot.try_lock() {
            slot.telemetry.fill(input, output);
            slot.telemetry.emergency_stopped = self.emergency_stopped;
            slot.telemetry.params_since_tick = self.params_since_tick;
            slot.seq += 1;
            drop(slot);
            self.shared.slot_ready.notify_one();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn telemetry_message() -> RemoteMessage {
        let mut t = RemoteTelemetry::empty();
        t.output.tick = 42;
        t.measured_rad[3] = 0.25;
        t.emergency_stopped = true;
        RemoteMessage::Telemetry(Box::new(t))
    }

    #[test]
    fn every_message_round_trips_within_one_datagram() {
        let messages = [
            RemoteMessage::Hello,
            RemoteMessage::Request {
                seq: 7,
                request: OperatorRequest::EmergencyStop,
            },
            RemoteMessage::Params {
                seq: 8,
                params: Box::new(RuntimeParams::default()),
            },
            telemetry_message(),
            RemoteMessage::ParamsInForce {
                tick: 3,
                params: Box::new(RuntimeParams::default()),
            },
            RemoteMessage::Refused {
                seq: 8,
                reason: "no".into(),
            },
        ];
        let mut buf = Vec::new();
        for m in &messages {
            encode(m, &mut buf).unwrap();
            assert!(buf.len() <= MAX_DATAGRAM_BYTES, "{} bytes", buf.len());
            assert_eq!(&decode(&buf).unwrap(), m);
        }
    }

    #[test]
    fn damaged_datagrams_are_typed_errors() {
        let mut buf = Vec::new();
        encode(&telemetry_message(), &mut buf).unwrap();
        assert!(matches!(
            decode(&buf[..3]),
            Err(RemoteError::TooShort { len: 3 })
        ));
        let mut other = buf.clone();
        other[0] = b'X';
        assert!(matches!(decode(&other), Err(RemoteError::BadMagic { .. })));
        other.clone_from(&buf);
        other[4] = 9;
        assert!(matches!(
            decode(&other),
            Err(RemoteError::Version { found: 9 })
        ));
        let cut = &buf[..buf.len() - 10];
        assert!(matches!(decode(cut), Err(RemoteError::Payload { .. })));
        let mut long = buf.clone();
        long.push(0);
        let e = decode(&long).unwrap_err();
        assert!(e.to_string().contains("after the message"), "{e}");
    }

    #[test]
    fn addresses_parse_with_their_peer_or_say_why_not() {
        let a: RemoteAddress = "0.0.0.0:9764?from=192.168.1.30".parse().unwrap();
        assert_eq!(a.bind, "0.0.0.0:9764".parse::<SocketAddr>().unwrap());
        assert!(matches!(a.peer, PeerPolicy::Only(_)));
        let b: RemoteAddress = "127.0.0.1:0".parse().unwrap();
        assert_eq!(b.peer, PeerPolicy::FirstHeard);
        let e = "nao.local:9764".parse::<RemoteAddress>().unwrap_err();
        assert!(e.to_string().contains("IP:PORT"), "{e}");
        let e = "0.0.0.0:1?from=x".parse::<RemoteAddress>().unwrap_err();
        assert!(e.to_string().contains("from"), "{e}");
    }

    proptest::proptest! {
        /// No byte string makes the decoder panic; whatever decodes encodes again.
        #[test]
        fn decoding_arbitrary_bytes_never_panics(
            bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..600),
            with_header in proptest::bool::ANY,
        ) {
            let mut d = Vec::new();
            if with_header {
                d.extend_from_slice(&REMOTE_MAGIC);
                d.push(REMOTE_VERSION);
            }
            d.extend_from_slice(&bytes);
            if let Ok(m) = decode(&d) {
                let mut again = Vec::new();
                proptest::prop_assert!(encode(&m, &mut again).is_ok());
            }
        }

        /// Flipping any byte of a valid datagram gives a message or an error, never a panic.
        #[test]
        fn a_flipped_byte_never_panics(at in 0usize..2000, bits in 1u8..=255) {
            let mut buf = Vec::new();
            encode(&telemetry_message(), &mut buf).unwrap();
            let i = at % buf.len();
            buf[i] ^= bits;
            let _ = decode(&buf);
        }
    }
}
