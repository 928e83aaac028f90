//! The workbench as the robot's remote: the client end of the robot's remote channel
//! ([`mimic_core::runtime::remote`]).
//!
//! A `mimic run … --remote IP:PORT?from=THIS_PC` on the robot sends one telemetry datagram
//! per tick to whoever says hello from the admitted address. This client says hello every
//! [`HELLO_INTERVAL_S`], turns what arrives into the same [`Telemetry`] and [`LoopEvent`]s
//! a local loop produces (so the panels, plots and the 3D view show the real robot as they
//! show the simulator), and sends the UI's operator requests (each numbered and sent
//! [`REQUEST_REPEATS`] times: UDP may drop one, the robot applies it once) and parameter
//! snapshots (sent again until the robot reports them in force or refuses them, for at most
//! 2 s). The socket is connected to the robot's address, so the kernel drops datagrams
//! from anyone else.
//!
//! The robot imitates its own source (its `--source`); the workbench's clip or stream is
//! not sent.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use mimic_core::runtime::remote::{decode, encode, RemoteMessage, RemoteTelemetry};
use mimic_core::runtime::{OperatorRequest, ParamsReceiver, RuntimeParams};

use crate::control::{LoopEvent, Shared, Telemetry};

/// How often the client says hello (s); the robot stops sending 2 s after the last one.
pub const HELLO_INTERVAL_S: f64 = 0.25;
/// Times each operator request is sent.
pub const REQUEST_REPEATS: usize = 3;
/// The client's read timeout (s): how soon it sees the UI's requests and a stop.
const READ_TIMEOUT_S: f64 = 0.01;
/// A snapshot the robot has not reported in force is sent again this often (s), for at
/// most [`SNAPSHOT_RETRY_FOR_S`] (a datagram can be lost).
const SNAPSHOT_RETRY_S: f64 = 0.25;
const SNAPSHOT_RETRY_FOR_S: f64 = 2.0;

/// The last snapshot sent, until the robot reports it in force or refuses it.
struct PendingSnapshot {
    seq: u32,
    params: RuntimeParams,
    first_sent: Instant,
    last_sent: Instant,
}

/// The client thread's channels.
pub(crate) struct Client {
    pub robot: SocketAddr,
    pub shared: Arc<Shared>,
    pub params: ParamsReceiver,
    pub requests: Receiver<OperatorRequest>,
    pub telemetry: SyncSender<Telemetry>,
    pub events: SyncSender<LoopEvent>,
    /// The snapshot the workbench started with (until the robot reports its own).
    pub start_params: RuntimeParams,
}

/// The UI's view of one remote tick.
pub fn telemetry_from_remote(
    r: &RemoteTelemetry,
    params: RuntimeParams,
    params_since_tick: u64,
) -> Telemetry {
    let o = &r.output;
    let b = &o.balance;
    Telemetry {
        tick: o.tick,
        time_s: o.time_s,
        clip_t_s: None,
        command_rad: o.command.position_rad,
        stiffness_max: o.command.stiffness.iter().copied().fold(0.0, f64::max),
        target_rad: o.target_rad,
        measured_rad: r.measured_rad,
        stance: o.stance,
        support: o.support,
        input_fresh: o.input_fresh,
        safety: o.safety,
        mode: o.mode,
        primitive: o.primitive,
        prediction_fallback: b.prediction_fallback,
        prediction_unrecognised: b.prediction_unrecognised,
        balance: *b,
        params,
        params_since_tick,
        emergency_stopped: r.emergency_stopped,
        // A real robot knows its CoM and ZMP only as the balance stage estimates them (in
        // its own world frame).
        com_in_world: b.active.then_some(b.com_measured_in_world),
        zmp_in_world: b.zmp_measured_in_world,
        world_from_torso: None,
        soles_in_world: None,
        sole_yaw_rad: [0.0; 2],
        sole_contact: [false; 2],
    }
}

impl Client {
    /// Runs until the UI stops it. Returns an error message when the socket fails.
    pub fn run(self, socket: &UdpSocket) -> Option<String> {
        if let Err(e) = socket.connect(self.robot) {
            return Some(format!("cannot reach the robot at {}: {e}", self.robot));
        }
        if let Err(e) = socket.set_read_timeout(Some(Duration::from_secs_f64(READ_TIMEOUT_S))) {
            return Some(format!("remote socket: {e}"));
        }
        let mut out = Vec::with_capacity(mimic_core::runtime::remote::MAX_DATAGRAM_BYTES);
        let mut buf = vec![0u8; mimic_core::runtime::remote::MAX_DATAGRAM_BYTES];
        let mut seq: u32 = 0;
        let mut last_hello: Option<Instant> = None;
        let mut params = self.start_params;
        let mut params_since_tick = 0;
        let mut announced: Option<(u64, RuntimeParams)> = None;
        let mut pending: Option<PendingSnapshot> = None;
        let mut send = |m: &RemoteMessage| encode(m, &mut out).is_ok() && socket.send(&out).is_ok();
        while !self.shared.stop.load(Ordering::Relaxed) {
            if last_hello.is_none_or(|t| t.elapsed().as_secs_f64() >= HELLO_INTERVAL_S) {
                // A robot not yet listening refuses the datagram: say hello again later.
                let _ = send(&RemoteMessage::Hello);
                last_hello = Some(Instant::now());
            }
            while let Ok(request) = self.requests.try_recv() {
                seq = seq.wrapping_add(1);
                for _ in 0..REQUEST_REPEATS {
                    let _ = send(&RemoteMessage::Request { seq, request });
                }
            }
            if let Some(p) = self.params.latest() {
                seq = seq.wrapping_add(1);
                let now = Instant::now();
                pending = Some(PendingSnapshot {
                    seq,
                    params: p,
                    first_sent: now,
                    last_sent: now,
                });
                let _ = send(&RemoteMessage::Params {
                    seq,
                    params: Box::new(p),
                });
            } else if let Some(p) = pending.as_mut() {
                if p.first_sent.elapsed().as_secs_f64() > SNAPSHOT_RETRY_FOR_S {
                    pending = None;
                } else if p.last_sent.elapsed().as_secs_f64() >= SNAPSHOT_RETRY_S {
                    p.last_sent = Instant::now();
                    let _ = send(&RemoteMessage::Params {
                        seq: p.seq,
                        params: Box::new(p.params),
                    });
                }
            }
            let n = match socket.recv(&mut buf) {
                Ok(n) => n,
                Err(_) => continue,
            };
            match buf.get(..n).map(decode) {
                Some(Ok(RemoteMessage::Telemetry(t))) => {
                    self.shared
                        .remote_heard_ms
                        .store(self.shared.millis_since_start(), Ordering::Relaxed);
                    let ui = telemetry_from_remote(&t, params, params_since_tick);
                    if let Err(TrySendError::Full(_)) = self.telemetry.try_send(ui) {
                        self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                    }
                    self.shared.ticks.fetch_add(1, Ordering::Relaxed);
                }
                Some(Ok(RemoteMessage::ParamsInForce { tick, params: p })) => {
                    if pending.as_ref().is_some_and(|s| s.params == *p) {
                        pending = None;
                    }
                    params = *p;
                    params_since_tick = tick;
                    if announced != Some((tick, *p)) {
                        announced = Some((tick, *p));
                        let _ = self.events.try_send(LoopEvent::Params { tick, params: *p });
                    }
                }
                Some(Ok(RemoteMessage::Refused {
                    seq: refused,
                    reason,
                })) => {
                    if pending.as_ref().is_some_and(|s| s.seq == refused) {
                        pending = None;
                    }
                    let _ = self.events.try_send(LoopEvent::Refused { reason });
                }
                // Workbench → robot messages, or garbage: not for us.
                Some(Ok(_) | Err(_)) | None => {
                    self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        None
    }
}
