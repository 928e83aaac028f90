//! The control loop the workbench drives: the core runtime ([`run_loop`] with a
//! [`Pipeline`]) on its own thread, the simulated NAO by default, LoLA (a socket) or an
//! in-process mock LoLA server when asked.
//!
//! Channels (the UI never blocks the loop and the loop never blocks the UI):
//! * UI → loop: parameter snapshots ([`ParamsSender`], drained at the start of each tick),
//!   operator requests (stiffness on/off, emergency stop; polled before each tick), the
//!   input ([`InputChoice`]: the clip to imitate, or a live MVN stream's mailbox), and the
//!   playhead (an atomic: with a clip, the input frame is the clip's frame at the
//!   playhead, so the robot imitates what the human view shows, playing or scrubbed);
//! * loop → UI: one [`Telemetry`] per tick (the command, the measured joints, stance,
//!   safety status, the parameter snapshot the tick used, CoM and ZMP when the backend
//!   knows them) and [`LoopEvent`]s (safety events, the end of the run) over bounded
//!   channels written with `try_send`: when the UI falls behind, messages are dropped and
//!   counted, the loop goes on.
//!
//! The same observer also serves [`simulate_to`], a synchronous, deterministic run of the
//! simulated loop over a clip (headless snapshots and tests).
//!
//! The pipeline gets the primitive database, so the predict and reproduce modes (a
//! parameter snapshot's `mode`) can be switched on while it runs.
//!
//! Per tick the observer copies fixed-size data only (no allocation). Conventions: joints in
//! the LoLA order, radians; world Z up; seconds of the robot clock.

use std::cell::Cell;
use std::net::SocketAddr;
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, Sender, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;

use mimic_core::balance::filter::LowPassVec2;
use mimic_core::mocap::looping::LoopedPlayback;
use mimic_core::mocap::mvn_stream::{LatestSample, StreamSample};
use mimic_core::mocap::skeleton::HumanClip;
use mimic_core::mocap::stance::Stance;
use mimic_core::primitives::PrimitiveDatabase;
use mimic_core::robot::mock::MockLolaServer;
use mimic_core::robot::safety::{EventLog, SafetyEvent, SafetyStatus};
use mimic_core::robot::{
    Capabilities, JointArray, LinkStats, RobotCommand, RobotError, RobotInterface, RobotState,
    JOINT_COUNT,
};
use mimic_core::runtime::backend::OpenedRobot;
pub use mimic_core::runtime::Backend;
use mimic_core::runtime::{
    params_channel, run_loop, BackendError, InputSource, LoopOptions, Mode, MvnSource,
    ObserverList, OperatorRequest, ParamsError, ParamsSender, Pipeline, PrimitiveStatus, RunReport,
    RuntimeError, RuntimeParams, SourceStatus, TickInput, TickObserver, TickOutput,
};
use mimic_core::sim::SimulatedNao;
use mimic_core::spatial::{Iso3, Vec2};
use thiserror::Error;

/// Telemetry messages the channel holds before new ones are dropped (about 2.5 s at 100 Hz).
pub const TELEMETRY_CAPACITY: usize = 256;
/// A simulated sole carrying more than this normal force counts as in contact (N; about
/// 5 % of NAO's weight).
pub const CONTACT_FORCE_N: f64 = 2.5;
/// Events the channel holds before new ones are dropped.
pub const EVENT_CAPACITY: usize = 256;

/// Errors of starting or running the loop.
#[derive(Debug, Error)]
pub enum ControlError {
    /// The robot backend could not be opened.
    #[error(transparent)]
    Backend(#[from] BackendError),
    /// The parameters are invalid.
    #[error(transparent)]
    Params(#[from] ParamsError),
    /// The pipeline could not be built, or the loop failed.
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    /// The control thread could not be spawned.
    #[error("cannot start the control thread")]
    Thread(#[source] std::io::Error),
    /// No UDP socket for talking to a remote robot.
    #[error("cannot open a UDP socket for the remote robot")]
    RemoteSocket(#[source] std::io::Error),
}

/// What one tick did, as the UI sees it.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Telemetry {
    pub tick: u64,
    /// Robot state time (s).
    pub time_s: f64,
    /// Playhead time of the clip frame imitated (s), when a clip is loaded.
    pub clip_t_s: Option<f64>,
    /// The command sent (after safety).
    pub command_rad: JointArray,
    /// Largest commanded stiffness.
    pub stiffness_max: f64,
    /// Controller target before safety.
    pub target_rad: JointArray,
    /// Measured joint positions.
    pub measured_rad: JointArray,
    /// Human stance and per-foot support after the tick.
    pub stance: Stance,
    pub support: [bool; 2],
    pub input_fresh: bool,
    pub safety: SafetyStatus,
    /// Mode in force this tick, and what the primitives stage said (predict: the
    /// recognised primitive, its state and the predicted stance changes).
    pub mode: Mode,
    pub primitive: PrimitiveStatus,
    /// Predict mode has set its predictions aside (they contradicted the human's lifts, or
    /// no primitive explains the motion) and runs on the delayed reference; and whether the
    /// reason is that no primitive explains the motion.
    pub prediction_fallback: bool,
    pub prediction_unrecognised: bool,
    /// What the balance stage planned and measured (its own world frame).
    pub balance: mimic_core::runtime::pipeline::BalanceStatus,
    /// The parameter snapshot this tick ran with, and the tick it came into force.
    pub params: RuntimeParams,
    pub params_since_tick: u64,
    /// Whether an emergency stop is latched.
    pub emergency_stopped: bool,
    /// Whole-body CoM (world, m), when the backend knows it (simulator).
    pub com_in_world: Option<[f64; 3]>,
    /// Measured ZMP: the centre of pressure low-passed with the snapshot's
    /// `balance.zmp_filter` (world XY, m), when the backend measures it.
    pub zmp_in_world: Option<[f64; 2]>,
    /// True torso pose of the simulated robot.
    pub world_from_torso: Option<Iso3>,
    /// Sole centres (world, m) and whether each carries weight (simulator).
    pub soles_in_world: Option<[[f64; 3]; 2]>,
    pub sole_yaw_rad: [f64; 2],
    pub sole_contact: [bool; 2],
}

/// Non-periodic news from the loop.
#[derive(Clone, Debug, PartialEq)]
#[allow(
    clippy::large_enum_variant,
    reason = "sent by value through a preallocated bounded channel: boxing would allocate in the tick"
)]
pub enum LoopEvent {
    /// The safety layer intervened.
    Safety(SafetyEvent),
    /// A parameter snapshot came into force at `tick`.
    Params { tick: u64, params: RuntimeParams },
    /// A remote robot refused a parameter snapshot.
    Refused { reason: String },
    /// The loop ended (an error message when it failed).
    Finished {
        report: Option<RunReport>,
        error: Option<String>,
        /// Human lifts and the robot steps that followed them, ticks per mode and falls.
        steps: Option<StepCounts>,
    },
}

/// Connection state of the loop, for the robot panel.
#[derive(Clone, Debug, PartialEq)]
pub enum LinkState {
    /// Started, no tick yet.
    Connecting,
    /// Ticks arrive.
    Running,
    /// Ended normally.
    Stopped,
    /// Ended with an error.
    Failed(String),
}

pub(crate) struct Shared {
    pub(crate) stop: Arc<AtomicBool>,
    /// Whether the input is a live stream (no clip clock).
    live: AtomicBool,
    /// Whether a clip is loaded (the playhead means something).
    has_clip: AtomicBool,
    /// The clip's playhead, on the control thread's clock (s of clip time); the UI shows it.
    playhead_bits: AtomicU64,
    /// What the UI's transport asks of the clock: play, speed, loop.
    clock: ClockShare,
    pub(crate) ticks: AtomicU64,
    pub(crate) dropped: AtomicU64,
    /// A remote loop: when its robot was last heard (ms since `started`; 0: not yet).
    pub(crate) remote_heard_ms: AtomicU64,
    started: std::time::Instant,
}

impl Shared {
    fn new(live: bool, has_clip: bool, playhead_s: f64) -> Shared {
        Shared {
            stop: Arc::new(AtomicBool::new(false)),
            live: AtomicBool::new(live),
            has_clip: AtomicBool::new(has_clip),
            playhead_bits: AtomicU64::new(playhead_s.to_bits()),
            clock: ClockShare::new(false),
            ticks: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            remote_heard_ms: AtomicU64::new(0),
            started: std::time::Instant::now(),
        }
    }

    pub(crate) fn millis_since_start(&self) -> u64 {
        (self.started.elapsed().as_millis() as u64).max(1)
    }
}

/// Where the loop the workbench shows runs: here, on a backend, or on another machine
/// (the robot) reached over its remote channel (`mimic run --remote`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LoopTarget {
    /// A loop on this machine's control thread.
    Local(Backend),
    /// The loop of a `mimic run --remote` at this address.
    Remote(SocketAddr),
}

impl LoopTarget {
    /// Short label for the panels.
    pub fn label(&self) -> String {
        match self {
            LoopTarget::Local(b) => b.label().to_owned(),
            LoopTarget::Remote(a) => format!("remote robot {a}"),
        }
    }

    /// The backend whose robot parameter layer the loop runs with (a remote robot is a NAO
    /// on LoLA).
    pub fn params_backend(&self) -> Backend {
        match self {
            LoopTarget::Local(b) => b.clone(),
            LoopTarget::Remote(_) => Backend::Lola(None),
        }
    }
}

impl From<Backend> for LoopTarget {
    fn from(b: Backend) -> Self {
        LoopTarget::Local(b)
    }
}

impl std::str::FromStr for LoopTarget {
    type Err = String;

    /// `remote:IP:PORT` or a backend (sim, lola, lola:PATH, mock).
    fn from_str(text: &str) -> Result<Self, String> {
        match text.strip_prefix("remote:") {
            Some(addr) => addr
                .parse::<SocketAddr>()
                .map(LoopTarget::Remote)
                .map_err(|_| {
                    format!("remote:{addr}: expected remote:IP:PORT of the robot's --remote")
                }),
            None => text
                .parse::<Backend>()
                .map(LoopTarget::Local)
                .map_err(|e| e.to_string()),
        }
    }
}

/// The transport of the clip clock, set by the UI and read by the control thread. The
/// control thread owns the clock: it advances the playhead by the robot's own time, tick
/// by tick (a playhead the UI advanced once per frame moved the human in steps of a frame's
/// length, 50-100 ms under a software renderer, each a jump to the player, and the robot fell).
struct ClockShare {
    playing: AtomicBool,
    speed_bits: AtomicU64,
    looping: AtomicBool,
    /// A seek: its target (s) and a sequence number the UI increments.
    seek_bits: AtomicU64,
    seek_seq: AtomicU64,
    /// The last seek the control thread made.
    seek_done: AtomicU64,
}

impl ClockShare {
    fn new(playing: bool) -> Self {
        ClockShare {
            playing: AtomicBool::new(playing),
            speed_bits: AtomicU64::new(1.0f64.to_bits()),
            looping: AtomicBool::new(true),
            seek_bits: AtomicU64::new(0.0f64.to_bits()),
            seek_seq: AtomicU64::new(0),
            seek_done: AtomicU64::new(0),
        }
    }

    fn seek(&self, t_s: f64) {
        self.seek_bits.store(t_s.to_bits(), Ordering::Relaxed);
        self.seek_seq.fetch_add(1, Ordering::Release);
    }
}

/// Sim-side extras the robot wrapper writes and the observer reads (same thread).
#[derive(Copy, Clone, Debug, Default)]
struct Extras {
    com: Option<[f64; 3]>,
    cop: Option<[f64; 2]>,
    torso: Option<Iso3>,
    soles: Option<[[f64; 3]; 2]>,
    sole_yaw_rad: [f64; 2],
    sole_contact: [bool; 2],
}

/// The robot of the loop: the simulator (with its ground truth) or any other backend.
enum LoopRobot {
    Sim(Box<SimulatedNao>),
    Other(Box<dyn RobotInterface>),
}

struct Instrumented {
    robot: LoopRobot,
    extras: Rc<Cell<Extras>>,
    /// The URDF torso frame (the simulator's body frames are not the URDF's).
    torso_frame: Option<mimic_core::kinematics::FrameId>,
}

fn torso_frame() -> Option<mimic_core::kinematics::FrameId> {
    mimic_core::kinematics::RobotModel::nao_v50()
        .ok()?
        .frame_id("torso")
        .ok()
}

impl RobotInterface for Instrumented {
    fn wait_for_state(&mut self) -> Result<&RobotState, RobotError> {
        match &mut self.robot {
            LoopRobot::Sim(sim) => {
                sim.wait_for_state()?;
                let com = sim.center_of_mass_in_world();
                let torso = match self.torso_frame {
                    Some(f) => sim.world().world_from_frame(f),
                    None => Some(sim.world_from_torso()),
                };
                let soles = sim.world_from_sole();
                let force = sim.sole_force_n();
                let mut e = Extras {
                    com: Some([com.x, com.y, com.z]),
                    cop: sim.cop_in_world().map(|c| [c.x, c.y]),
                    torso,
                    ..Extras::default()
                };
                let mut s = [[0.0; 3]; 2];
                for (k, ((slot, w), f)) in s.iter_mut().zip(&soles).zip(&force).enumerate() {
                    let p = w.translation.vector;
                    *slot = [p.x, p.y, p.z];
                    if let Some(y) = e.sole_yaw_rad.get_mut(k) {
                        *y = mimic_core::spatial::heading_rad(&w.rotation);
                    }
                    if let Some(c) = e.sole_contact.get_mut(k) {
                        *c = *f > CONTACT_FORCE_N;
                    }
                }
                e.soles = Some(s);
                self.extras.set(e);
                Ok(sim.state())
            }
            LoopRobot::Other(r) => r.wait_for_state(),
        }
    }

    fn send_command(&mut self, command: &RobotCommand) -> Result<(), RobotError> {
        match &mut self.robot {
            LoopRobot::Sim(s) => s.send_command(command),
            LoopRobot::Other(r) => r.send_command(command),
        }
    }

    fn capabilities(&self) -> Capabilities {
        match &self.robot {
            LoopRobot::Sim(s) => s.capabilities(),
            LoopRobot::Other(r) => r.capabilities(),
        }
    }

    fn nominal_cycle_s(&self) -> f64 {
        match &self.robot {
            LoopRobot::Sim(s) => s.nominal_cycle_s(),
            LoopRobot::Other(r) => r.nominal_cycle_s(),
        }
    }

    fn link_stats(&self) -> LinkStats {
        match &self.robot {
            LoopRobot::Sim(s) => s.link_stats(),
            LoopRobot::Other(r) => r.link_stats(),
        }
    }

    fn ground_truth(&self) -> Option<mimic_core::robot::GroundTruth> {
        match &self.robot {
            LoopRobot::Sim(s) => s.ground_truth(),
            LoopRobot::Other(r) => r.ground_truth(),
        }
    }

    fn respawn(&mut self) -> Result<Option<&RobotState>, RobotError> {
        match &mut self.robot {
            LoopRobot::Sim(s) => RobotInterface::respawn(s.as_mut()),
            LoopRobot::Other(r) => r.respawn(),
        }
    }
}

/// What the loop imitates (sent from the UI; built there, so the loop thread only moves it).
#[derive(Debug)]
pub enum InputChoice {
    /// The clip's frame at the playhead, played through its loop (the root carried on at
    /// each loop point, re-anchored at a jump).
    Clip(Arc<HumanClip>, LoopedPlayback),
    /// A live MVN stream (the receiver thread's mailbox, read without allocation).
    Live(Box<MvnSource>),
}

/// The input: a live stream's latest sample, or the clip's frame at the playhead (fresh
/// while a clip is loaded; the frame's time is the robot clock, so the stance estimator
/// sees the playback's real pace).
struct PlayheadSource {
    clip: Option<(Arc<HumanClip>, LoopedPlayback)>,
    live: Option<Box<MvnSource>>,
    /// Robot time minus stream time at the live stream's first frame: the stream's frames
    /// keep their own spacing on the robot clock (no jump back when switching inputs).
    live_offset_s: Option<f64>,
    inputs: Receiver<InputChoice>,
    shared: Arc<Shared>,
    last: Option<usize>,
    /// The clip clock: the playhead advanced by robot time, looping at the clip's loop.
    clock: crate::state::Playback,
    /// Robot time of the last poll (s).
    clock_run_s: Option<f64>,
    /// The last seek taken from the UI.
    seek_seen: u64,
}

impl PlayheadSource {
    fn new(
        clip: Option<(Arc<HumanClip>, LoopedPlayback)>,
        live: Option<Box<MvnSource>>,
        inputs: Receiver<InputChoice>,
        shared: Arc<Shared>,
    ) -> Self {
        let t_s = f64::from_bits(shared.playhead_bits.load(Ordering::Relaxed));
        let mut source = PlayheadSource {
            clip: None,
            live,
            live_offset_s: None,
            inputs,
            shared,
            last: None,
            clock: crate::state::Playback {
                t_s,
                ..crate::state::Playback::default()
            },
            clock_run_s: None,
            seek_seen: 0,
        };
        source.set_clip(clip);
        source
    }

    /// Takes a clip and its loop into the clock.
    fn set_clip(&mut self, clip: Option<(Arc<HumanClip>, LoopedPlayback)>) {
        if let Some((_, playback)) = clip.as_ref() {
            let plan = playback.plan();
            self.clock.loop_in_s = plan.in_s;
            self.clock.loop_out_s = Some(plan.out_s);
        }
        self.clip = clip;
    }

    /// Advances the clip clock to `run_time_s` (a seek from the UI first) and publishes it.
    fn advance_clock(&mut self, run_time_s: f64, duration_s: f64) -> f64 {
        let clock = &self.shared.clock;
        let seq = clock.seek_seq.load(Ordering::Acquire);
        if seq != self.seek_seen {
            self.clock.seek(
                f64::from_bits(clock.seek_bits.load(Ordering::Relaxed)),
                duration_s,
            );
            self.seek_seen = seq;
            clock.seek_done.store(seq, Ordering::Release);
        } else if let Some(last) = self.clock_run_s {
            self.clock.playing = clock.playing.load(Ordering::Relaxed);
            self.clock.speed = f64::from_bits(clock.speed_bits.load(Ordering::Relaxed));
            self.clock.looping = clock.looping.load(Ordering::Relaxed);
            self.clock.advance((run_time_s - last).max(0.0), duration_s);
        }
        self.clock_run_s = Some(run_time_s);
        self.shared
            .playhead_bits
            .store(self.clock.t_s.to_bits(), Ordering::Relaxed);
        self.clock.t_s
    }
}

impl InputSource for PlayheadSource {
    fn poll(&mut self, run_time_s: f64, input: &mut TickInput) -> SourceStatus {
        while let Ok(c) = self.inputs.try_recv() {
            match c {
                InputChoice::Clip(c, playback) => {
                    self.set_clip(Some((c, playback)));
                    self.live = None;
                }
                InputChoice::Live(l) => self.live = Some(l),
            }
            self.last = None;
            self.live_offset_s = None;
            // The clock goes on from where it stood (not by the time spent on another input).
            self.clock_run_s = None;
            self.shared
                .live
                .store(self.live.is_some(), Ordering::Relaxed);
            self.shared
                .has_clip
                .store(self.clip.is_some(), Ordering::Relaxed);
        }
        if let Some(live) = self.live.as_mut() {
            let status = live.poll(run_time_s, input);
            if input.mocap_new {
                let offset = *self
                    .live_offset_s
                    .get_or_insert(run_time_s - input.mocap.t_s);
                input.mocap.t_s += offset;
            }
            return status;
        }
        input.mocap_new = false;
        let Some(duration_s) = self.clip.as_ref().map(|(c, _)| c.duration_s()) else {
            input.mocap_age_s = f64::INFINITY;
            return SourceStatus::Live;
        };
        let t = self.advance_clock(run_time_s, duration_s);
        let Some((clip, playback)) = self.clip.as_mut() else {
            return SourceStatus::Live;
        };
        let t0 = clip.frames.first().map_or(0.0, |f| f.t_s);
        let i = clip
            .frames
            .partition_point(|f| f.t_s - t0 <= t)
            .saturating_sub(1);
        if clip.frames.get(i).is_some() {
            if self.last != Some(i) {
                playback.frame(clip, t, &mut input.mocap);
                input.mocap.t_s = run_time_s;
                input.mocap_new = true;
                self.last = Some(i);
            }
            input.mocap_age_s = 0.0;
        } else {
            input.mocap_age_s = f64::INFINITY;
        }
        SourceStatus::Live
    }
}

/// Observer: telemetry and events out, operator requests in.
struct Reporter {
    telemetry: TelemetrySink,
    events: Option<SyncSender<LoopEvent>>,
    requests: Option<Receiver<OperatorRequest>>,
    shared: Option<Arc<Shared>>,
    extras: Rc<Cell<Extras>>,
    params: RuntimeParams,
    params_since_tick: u64,
    zmp_filter: Option<LowPassVec2>,
    safety_seq: u64,
    emergency_stopped: bool,
    playhead: Option<Arc<Shared>>,
}

enum TelemetrySink {
    Channel(SyncSender<Telemetry>),
    Vec(Vec<Telemetry>),
}

impl Reporter {
    fn design_filter(&mut self) {
        let b = &self.params.balance;
        self.zmp_filter = LowPassVec2::new(&b.zmp_filter, b.preview.dt_s).ok();
    }

    fn count_drop(&self) {
        if let Some(s) = self.shared.as_ref() {
            s.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn send_event(&self, e: LoopEvent) {
        if let Some(tx) = self.events.as_ref() {
            if let Err(TrySendError::Full(_)) = tx.try_send(e) {
                self.count_drop();
            }
        }
    }
}

impl TickObserver for Reporter {
    fn on_params(&mut self, tick: u64, params: &RuntimeParams) -> std::io::Result<()> {
        let changed_filter = self.params.balance.zmp_filter != params.balance.zmp_filter
            || self.params.balance.preview.dt_s != params.balance.preview.dt_s
            || self.zmp_filter.is_none();
        self.params = *params;
        self.params_since_tick = tick;
        if changed_filter {
            self.design_filter();
        }
        self.send_event(LoopEvent::Params {
            tick,
            params: *params,
        });
        Ok(())
    }

    fn on_tick(&mut self, input: &TickInput, output: &TickOutput) -> std::io::Result<()> {
        let e = self.extras.get();
        let zmp = match (e.cop, self.zmp_filter.as_mut()) {
            (Some(c), Some(f)) => {
                let v = f.filter(Vec2::new(c[0], c[1]));
                Some([v.x, v.y])
            }
            (Some(c), None) => Some(c),
            _ => None,
        };
        let clip_t_s = self
            .playhead
            .as_ref()
            .filter(|s| s.has_clip.load(Ordering::Relaxed) && !s.live.load(Ordering::Relaxed))
            .map(|s| f64::from_bits(s.playhead_bits.load(Ordering::Relaxed)));
        let t = Telemetry {
            tick: output.tick,
            time_s: output.time_s,
            clip_t_s,
            command_rad: output.command.position_rad,
            stiffness_max: output.command.stiffness.iter().copied().fold(0.0, f64::max),
            target_rad: output.target_rad,
            measured_rad: input.robot.joints.position_rad,
            stance: output.stance,
            support: output.support,
            input_fresh: output.input_fresh,
            safety: output.safety,
            mode: output.mode,
            primitive: output.primitive,
            prediction_fallback: output.balance.prediction_fallback,
            prediction_unrecognised: output.balance.prediction_unrecognised,
            balance: output.balance,
            params: self.params,
            params_since_tick: self.params_since_tick,
            emergency_stopped: self.emergency_stopped,
            com_in_world: e.com,
            zmp_in_world: zmp,
            world_from_torso: e.torso,
            soles_in_world: e.soles,
            sole_yaw_rad: e.sole_yaw_rad,
            sole_contact: e.sole_contact,
        };
        match &mut self.telemetry {
            TelemetrySink::Channel(tx) => {
                if let Err(TrySendError::Full(_)) = tx.try_send(t) {
                    self.count_drop();
                }
            }
            TelemetrySink::Vec(v) => v.push(t),
        }
        if let Some(s) = self.shared.as_ref() {
            s.ticks.fetch_add(1, Ordering::Relaxed);
        }
        Ok(())
    }

    fn poll_request(&mut self) -> Option<OperatorRequest> {
        let r = self.requests.as_ref()?.try_recv().ok()?;
        match r {
            OperatorRequest::EmergencyStop => self.emergency_stopped = true,
            OperatorRequest::ClearEmergencyStop => self.emergency_stopped = false,
            _ => {}
        }
        Some(r)
    }

    fn on_safety_log(&mut self, log: &EventLog) {
        if self.events.is_none() {
            self.safety_seq = log.next_seq();
            return;
        }
        let mut events = [None; 8];
        let mut n = 0;
        for e in log.since(self.safety_seq) {
            if let Some(slot) = events.get_mut(n) {
                *slot = Some(*e);
                n += 1;
            }
        }
        self.safety_seq = log.next_seq();
        for e in events.into_iter().flatten() {
            self.send_event(LoopEvent::Safety(e));
        }
    }
}

/// The running loop, seen from the UI thread.
pub struct ControlLoop {
    pub target: LoopTarget,
    params_tx: ParamsSender,
    requests_tx: Sender<OperatorRequest>,
    inputs_tx: Sender<InputChoice>,
    telemetry_rx: Receiver<Telemetry>,
    events_rx: Receiver<LoopEvent>,
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
    pub link: LinkState,
}

impl std::fmt::Debug for ControlLoop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ControlLoop")
            .field("target", &self.target)
            .field("link", &self.link)
            .field("ticks", &self.ticks())
            .finish()
    }
}

fn open_robot(
    backend: &Backend,
    stand_rad: &JointArray,
) -> Result<(LoopRobot, Option<MockLolaServer>), ControlError> {
    let opened = backend.open(stand_rad)?;
    let robot = match opened.robot {
        OpenedRobot::Sim(sim) => LoopRobot::Sim(sim),
        other => LoopRobot::Other(other.into_interface()),
    };
    Ok((robot, opened.mock))
}

impl ControlLoop {
    /// Starts the loop on its own thread, imitating `input` (none: the robot stands until
    /// one arrives) with the primitive database (needed by the predict and reproduce
    /// modes). The mode is `params.mode` (direct when unset). The backend is opened on
    /// that thread; a failure to open it arrives as [`LoopEvent::Finished`] with the error.
    pub fn start(
        backend: Backend,
        params: RuntimeParams,
        input: Option<InputChoice>,
        playhead_s: f64,
        database: Option<Arc<PrimitiveDatabase>>,
    ) -> Result<ControlLoop, ControlError> {
        params.validate()?;
        let (params_tx, params_rx) = params_channel();
        let (requests_tx, requests_rx) = mpsc::channel();
        let (inputs_tx, inputs_rx) = mpsc::channel();
        let live = matches!(input, Some(InputChoice::Live(_)));
        let (clip, live_source) = match input {
            Some(InputChoice::Clip(c, playback)) => (Some((c, playback)), None),
            Some(InputChoice::Live(l)) => (None, Some(l)),
            None => (None, None),
        };
        let (telemetry_tx, telemetry_rx) = mpsc::sync_channel(TELEMETRY_CAPACITY);
        let (events_tx, events_rx) = mpsc::sync_channel(EVENT_CAPACITY);
        let shared = Arc::new(Shared::new(live, clip.is_some(), playhead_s));
        let thread_shared = Arc::clone(&shared);
        let thread_backend = backend.clone();
        let thread = std::thread::Builder::new()
            .name("mimic-control".into())
            .spawn(move || {
                let finish = |report: Option<RunReport>,
                              error: Option<String>,
                              steps: Option<StepCounts>| {
                    // The end must arrive: block for it (the UI drains every frame).
                    let _ = events_tx.send(LoopEvent::Finished {
                        report,
                        error,
                        steps,
                    });
                };
                let db = database.map(|d| PrimitiveDatabase::clone(&d));
                let mut pipeline = match Pipeline::nao_v50_with(params, Mode::Direct, db) {
                    Ok(p) => p,
                    Err(e) => return finish(None, Some(e.to_string()), None),
                };
                let (robot, mock) = match open_robot(&thread_backend, pipeline.stand_pose_rad()) {
                    Ok(r) => r,
                    Err(e) => return finish(None, Some(e.to_string()), None),
                };
                let extras = Rc::new(Cell::new(Extras::default()));
                let mut robot = Instrumented {
                    robot,
                    extras: Rc::clone(&extras),
                    torso_frame: torso_frame(),
                };
                let mut source =
                    PlayheadSource::new(clip, live_source, inputs_rx, Arc::clone(&thread_shared));
                let mut reporter = Reporter {
                    telemetry: TelemetrySink::Channel(telemetry_tx),
                    events: Some(events_tx.clone()),
                    requests: Some(requests_rx),
                    shared: Some(Arc::clone(&thread_shared)),
                    extras,
                    params,
                    params_since_tick: 0,
                    zmp_filter: None,
                    safety_seq: 0,
                    emergency_stopped: false,
                    playhead: Some(Arc::clone(&thread_shared)),
                };
                let options = LoopOptions {
                    duration_s: None,
                    stop_at_source_end: false,
                    pace_to_wall_clock: thread_backend.is_sim(),
                    stop: Some(Arc::clone(&thread_shared.stop)),
                    reconnect_s: None,
                };
                let mut steps = StepFollowing::with_capacity(STEP_CAPACITY);
                let result = {
                    let mut observers = ObserverList(vec![&mut reporter, &mut steps]);
                    run_loop(
                        &mut pipeline,
                        &mut robot,
                        &mut source,
                        Some(&params_rx),
                        &mut observers,
                        &options,
                    )
                };
                drop(robot);
                if let Some(server) = mock {
                    let _ = server.stop();
                }
                let counts = Some(steps.counts());
                match result {
                    Ok(r) => finish(Some(r), None, counts),
                    Err(e) => finish(None, Some(e.to_string()), counts),
                }
            })
            .map_err(ControlError::Thread)?;
        Ok(ControlLoop {
            target: LoopTarget::Local(backend),
            params_tx,
            requests_tx,
            inputs_tx,
            telemetry_rx,
            events_rx,
            shared,
            thread: Some(thread),
            link: LinkState::Connecting,
        })
    }

    /// Watches and steers the loop of a `mimic run --remote` at `robot` (see
    /// [`crate::remote`]): its telemetry arrives as a local loop's does, requests and
    /// snapshots go to it. `params` is the snapshot shown until the robot reports its own.
    pub fn start_remote(
        robot: SocketAddr,
        params: RuntimeParams,
    ) -> Result<ControlLoop, ControlError> {
        params.validate()?;
        let socket = std::net::UdpSocket::bind(if robot.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        })
        .map_err(ControlError::RemoteSocket)?;
        let (params_tx, params_rx) = params_channel();
        let (requests_tx, requests_rx) = mpsc::channel();
        let (inputs_tx, _inputs_rx) = mpsc::channel();
        let (telemetry_tx, telemetry_rx) = mpsc::sync_channel(TELEMETRY_CAPACITY);
        let (events_tx, events_rx) = mpsc::sync_channel(EVENT_CAPACITY);
        let shared = Arc::new(Shared::new(false, false, 0.0));
        let client = crate::remote::Client {
            robot,
            shared: Arc::clone(&shared),
            params: params_rx,
            requests: requests_rx,
            telemetry: telemetry_tx,
            events: events_tx.clone(),
            start_params: params,
        };
        let thread = std::thread::Builder::new()
            .name("mimic-remote".into())
            .spawn(move || {
                let error = client.run(&socket);
                let _ = events_tx.send(LoopEvent::Finished {
                    report: None,
                    error,
                    steps: None,
                });
            })
            .map_err(ControlError::Thread)?;
        Ok(ControlLoop {
            target: LoopTarget::Remote(robot),
            params_tx,
            requests_tx,
            inputs_tx,
            telemetry_rx,
            events_rx,
            shared,
            thread: Some(thread),
            link: LinkState::Connecting,
        })
    }

    /// For a remote loop: seconds since its robot was last heard (since the start when not
    /// yet); `None` for a local loop.
    pub fn remote_silence_s(&self) -> Option<f64> {
        let LoopTarget::Remote(_) = self.target else {
            return None;
        };
        let now = self.shared.millis_since_start();
        let heard = self.shared.remote_heard_ms.load(Ordering::Relaxed);
        Some(now.saturating_sub(heard) as f64 / 1000.0)
    }

    /// Sends a parameter snapshot (in force from the loop's next tick). Refuses invalid ones.
    pub fn send_params(&self, params: RuntimeParams) -> Result<(), String> {
        match self.params_tx.send(params) {
            Ok(true) => Ok(()),
            Ok(false) => Err("the control loop has ended".to_owned()),
            Err(e) => Err(e.to_string()),
        }
    }

    /// Sends an operator request (applied before the loop's next tick).
    pub fn request(&self, request: OperatorRequest) {
        let _ = self.requests_tx.send(request);
    }

    /// Sends the clip to imitate (replaces a live input).
    pub fn set_clip(&self, clip: Arc<HumanClip>, playback: LoopedPlayback) {
        let _ = self.inputs_tx.send(InputChoice::Clip(clip, playback));
    }

    /// Imitates a live stream from the next tick (until a clip is sent again).
    pub fn set_live(&self, source: MvnSource) {
        let _ = self.inputs_tx.send(InputChoice::Live(Box::new(source)));
    }

    /// Moves the playhead the input follows.
    pub fn seek(&self, t_s: f64) {
        self.shared.clock.seek(t_s);
    }

    /// The UI's transport: play or pause, the speed, looping. The control thread advances
    /// the clip's playhead by robot time with it.
    pub fn set_transport(&self, playing: bool, speed: f64, looping: bool) {
        let c = &self.shared.clock;
        c.playing.store(playing, Ordering::Relaxed);
        c.speed_bits.store(speed.to_bits(), Ordering::Relaxed);
        c.looping.store(looping, Ordering::Relaxed);
    }

    /// The clip's playhead on the control thread's clock (s), once the last seek is made.
    pub fn playhead(&self) -> Option<f64> {
        let c = &self.shared.clock;
        (c.seek_done.load(Ordering::Acquire) == c.seek_seq.load(Ordering::Acquire))
            .then(|| f64::from_bits(self.shared.playhead_bits.load(Ordering::Relaxed)))
    }

    /// Whether the loop plays a clip (its playhead means something; not a live stream).
    pub fn plays_clip(&self) -> bool {
        self.shared.has_clip.load(Ordering::Relaxed) && !self.shared.live.load(Ordering::Relaxed)
    }

    /// Ticks completed so far.
    pub fn ticks(&self) -> u64 {
        self.shared.ticks.load(Ordering::Relaxed)
    }

    /// Messages dropped because the UI fell behind.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    /// Whether the thread has ended.
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// Takes every telemetry message and event that arrived (never blocks).
    pub fn drain(&mut self, telemetry: &mut Vec<Telemetry>, events: &mut Vec<LoopEvent>) {
        telemetry.extend(self.telemetry_rx.try_iter());
        let before = events.len();
        events.extend(self.events_rx.try_iter());
        if !telemetry.is_empty() && self.link == LinkState::Connecting {
            self.link = LinkState::Running;
        }
        for e in events.iter().skip(before) {
            if let LoopEvent::Finished { error, .. } = e {
                self.link = match error {
                    Some(m) => LinkState::Failed(m.clone()),
                    None => LinkState::Stopped,
                };
            }
        }
    }

    /// Asks the loop to stop and waits for its thread.
    pub fn stop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        if matches!(self.link, LinkState::Connecting | LinkState::Running) {
            self.link = LinkState::Stopped;
        }
    }
}

impl Drop for ControlLoop {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Runs the simulated loop synchronously over `clip` from its start for `duration_s` of
/// robot time (deterministic: the same clip and parameters give the same telemetry) and
/// returns the telemetry of every tick. The input is the clip played on the robot clock.
pub fn simulate_to(
    clip: &HumanClip,
    params: RuntimeParams,
    duration_s: f64,
    database: Option<&PrimitiveDatabase>,
) -> Result<Vec<Telemetry>, ControlError> {
    let mut pipeline = Pipeline::nao_v50_with(params, Mode::Direct, database.cloned())?;
    let (robot, _) = open_robot(&Backend::Sim, pipeline.stand_pose_rad())?;
    let extras = Rc::new(Cell::new(Extras::default()));
    let mut robot = Instrumented {
        robot,
        extras: Rc::clone(&extras),
        torso_frame: torso_frame(),
    };
    let mut source = mimic_core::runtime::ClipSource::new(clip.clone());
    let ticks = (duration_s.max(0.0) / 0.01).ceil() as usize + 2;
    let mut reporter = Reporter {
        telemetry: TelemetrySink::Vec(Vec::with_capacity(ticks)),
        events: None,
        requests: None,
        shared: None,
        extras,
        params,
        params_since_tick: 0,
        zmp_filter: None,
        safety_seq: 0,
        emergency_stopped: false,
        playhead: None,
    };
    let options = LoopOptions {
        duration_s: Some(duration_s.max(0.0)),
        stop_at_source_end: true,
        pace_to_wall_clock: false,
        stop: None,
        reconnect_s: None,
    };
    run_loop(
        &mut pipeline,
        &mut robot,
        &mut source,
        None,
        &mut reporter,
        &options,
    )?;
    let t0 = clip.frames.first().map_or(0.0, |f| f.t_s);
    let mut out = match reporter.telemetry {
        TelemetrySink::Vec(v) => v,
        TelemetrySink::Channel(_) => Vec::new(),
    };
    // The clip time of each tick: ClipSource plays the clip on the robot clock.
    if let Some(first) = out.first().map(|t| t.time_s) {
        for t in &mut out {
            t.clip_t_s = Some(t0 + t.time_s - first);
        }
    }
    Ok(out)
}

/// What a scripted drive of the control loop does at a moment of its run ([`run_scripted`]):
/// the operator's and the visitor's actions on the workbench.
#[derive(Clone, Debug)]
pub enum ScriptEvent {
    /// Move the playhead to this clip time (a scrub or a restart elsewhere).
    Seek(f64),
    /// Playback speed factor.
    Speed(f64),
    /// Pause (`false`) or play (`true`) the clip.
    Playing(bool),
    /// Switch the mode (a parameter snapshot with `mode` set, as the mode buttons send).
    Mode(Mode),
    /// Switch the input to a live stream fed with `clip`'s frames from this moment on (the
    /// stream's own clock), until [`ScriptEvent::ClipInput`].
    LiveInput(Arc<HumanClip>),
    /// Switch back to the loaded clip at the playhead.
    ClipInput,
    /// The operator's reset: on the simulator the robot is stood up again (respawn).
    Reset,
}

/// What a scripted drive saw ([`run_scripted`]).
#[derive(Clone, Debug)]
pub struct ScriptedReport {
    /// The loop's report.
    pub report: RunReport,
    /// The simulator's figures (falls, true centre-of-pressure margin, torso tilt; the
    /// lifts of this report are the human lifts the pipeline observed live).
    pub figures: mimic_core::runtime::simulate::SimulateReport,
    /// Human lifts (DS→SS changes of the pipeline's causal stance estimate) while the
    /// robot stood and the human walked, and how many of them a robot step of the same foot
    /// followed within `follow_window_s`.
    pub human_lifts: usize,
    pub followed_lifts: usize,
    /// Ticks per mode.
    pub ticks_per_mode: [u64; 3],
    /// Fall latches of the safety layer (ticks in its fallen mode).
    pub fallen_ticks: u64,
    /// Robot time of the first tick in the fallen mode (s).
    pub first_fall_s: Option<f64>,
    /// The telemetry of every tick, for a look at what led to an event.
    pub telemetry: Vec<Telemetry>,
}

/// Robot steps counted as following a human lift when the same foot leaves the ground at
/// most this long after it (s): direct mode's preview delay and a step's time to unload.
pub const FOLLOW_WINDOW_S: f64 = 1.6;

/// Drives the workbench's control loop synchronously on the simulated NAO for `duration_s`
/// of robot time, with the workbench's own playhead ([`crate::state::Playback`], looping at
/// the clip's [`LoopPlan`]) and input source, applying `script` (events at run times, in
/// order): the same pipeline, source and observer as the window, without the wall clock.
pub fn run_scripted(
    clip: Arc<HumanClip>,
    playback: LoopedPlayback,
    params: RuntimeParams,
    database: Option<Arc<PrimitiveDatabase>>,
    script: &[(f64, ScriptEvent)],
    duration_s: f64,
) -> Result<ScriptedReport, ControlError> {
    let db = database.map(|d| PrimitiveDatabase::clone(&d));
    let mut pipeline = Pipeline::nao_v50_with(params, Mode::Direct, db)?;
    let (robot, _) = open_robot(&Backend::Sim, pipeline.stand_pose_rad())?;
    let extras = Rc::new(Cell::new(Extras::default()));
    let mut robot = Instrumented {
        robot,
        extras: Rc::clone(&extras),
        torso_frame: torso_frame(),
    };
    let (params_tx, params_rx) = params_channel();
    let (requests_tx, requests_rx) = mpsc::channel();
    let (inputs_tx, inputs_rx) = mpsc::channel();
    let shared = Arc::new(Shared {
        clock: ClockShare::new(true),
        ..Shared::new(false, true, 0.0)
    });
    let template = playback.clone();
    let mut source = ScriptedSource {
        inner: PlayheadSource::new(
            Some((Arc::clone(&clip), playback)),
            None,
            inputs_rx,
            Arc::clone(&shared),
        ),
        clip,
        template,
        script: script.to_vec(),
        next: 0,
        params,
        params_tx,
        requests_tx,
        inputs_tx,
        live: None,
    };
    let mut reporter = Reporter {
        telemetry: TelemetrySink::Vec(Vec::new()),
        events: None,
        requests: Some(requests_rx),
        shared: None,
        extras,
        params,
        params_since_tick: 0,
        zmp_filter: None,
        safety_seq: 0,
        emergency_stopped: false,
        playhead: None,
    };
    let mut figures = mimic_core::runtime::simulate::SimFigures::new(
        Vec::new(),
        &params,
        robot.nominal_cycle_s(),
        None,
    )
    .with_limits(pipeline.safety().config().limits.clone())
    .reserving_for(duration_s);
    let mut steps = StepFollowing::default();
    let mut observers = ObserverList(vec![&mut reporter, &mut figures, &mut steps]);
    let options = LoopOptions {
        duration_s: Some(duration_s),
        stop_at_source_end: false,
        pace_to_wall_clock: false,
        stop: None,
        reconnect_s: None,
    };
    let report = run_loop(
        &mut pipeline,
        &mut robot,
        &mut source,
        Some(&params_rx),
        &mut observers,
        &options,
    )?;
    drop(observers);
    let (human_lifts, followed_lifts) = steps.followed();
    let telemetry = match reporter.telemetry {
        TelemetrySink::Vec(v) => v,
        TelemetrySink::Channel(_) => Vec::new(),
    };
    Ok(ScriptedReport {
        report,
        figures: figures.report(mimic_core::runtime::simulate::TickTimeStats::default()),
        human_lifts,
        followed_lifts,
        ticks_per_mode: steps.ticks_per_mode,
        fallen_ticks: steps.fallen_ticks,
        first_fall_s: steps.first_fall_s,
        telemetry,
    })
}

/// The playhead source of [`run_scripted`]: the window's own source and clip clock, with the
/// script's events applied when their run time comes, as the UI applies its transport.
struct ScriptedSource {
    inner: PlayheadSource,
    clip: Arc<HumanClip>,
    template: LoopedPlayback,
    script: Vec<(f64, ScriptEvent)>,
    next: usize,
    params: RuntimeParams,
    params_tx: ParamsSender,
    requests_tx: Sender<OperatorRequest>,
    inputs_tx: Sender<InputChoice>,
    /// The live stream being fed: its mailbox, clip and start time.
    live: Option<(Arc<LatestSample>, Arc<HumanClip>, f64, u64)>,
}

impl ScriptedSource {
    fn apply(&mut self, event: ScriptEvent, run_time_s: f64) {
        match event {
            // The transport as the UI drives it (`ControlLoop::seek`, `set_transport`).
            ScriptEvent::Seek(t) => self.inner.shared.clock.seek(t),
            ScriptEvent::Speed(v) => self
                .inner
                .shared
                .clock
                .speed_bits
                .store(v.to_bits(), Ordering::Relaxed),
            ScriptEvent::Playing(on) => {
                self.inner.shared.clock.playing.store(on, Ordering::Relaxed)
            }
            ScriptEvent::Mode(m) => {
                self.params.mode = Some(m);
                let _ = self.params_tx.send(self.params);
            }
            ScriptEvent::LiveInput(clip) => {
                let mailbox = Arc::new(LatestSample::new());
                let src = MvnSource::new(Arc::clone(&mailbox));
                let _ = self.inputs_tx.send(InputChoice::Live(Box::new(src)));
                self.live = Some((mailbox, clip, run_time_s, 0));
            }
            ScriptEvent::ClipInput => {
                self.live = None;
                let _ = self.inputs_tx.send(InputChoice::Clip(
                    Arc::clone(&self.clip),
                    self.template.clone(),
                ));
            }
            ScriptEvent::Reset => {
                let _ = self.requests_tx.send(OperatorRequest::ResetFall);
            }
        }
    }
}

impl InputSource for ScriptedSource {
    fn poll(&mut self, run_time_s: f64, input: &mut TickInput) -> SourceStatus {
        while let Some((t, e)) = self.script.get(self.next).cloned() {
            if t > run_time_s {
                break;
            }
            self.next += 1;
            self.apply(e, run_time_s);
        }
        if let Some((mailbox, clip, t0, seq)) = self.live.as_mut() {
            // The stream's sender: the clip's frame of the stream's own time, once per frame.
            let t = run_time_s - *t0;
            let k = (t * clip.rate_hz).floor() as u64;
            if k >= *seq {
                let n = clip.frames.len().max(1) as u64;
                if let Some(f) = clip.frames.get((k % n) as usize) {
                    let mut sample = StreamSample::empty(std::time::Instant::now());
                    sample.frame.clone_from(f);
                    sample.frame.t_s = t;
                    sample.sample_counter = u32::try_from(k).unwrap_or(u32::MAX);
                    mailbox.publish(&sample);
                }
                *seq = k + 1;
            }
        }
        self.inner.poll(run_time_s, input)
    }
}

/// Observer of [`run_scripted`]: the human's lifts (the pipeline's causal stance) and the
/// robot's own (a sole's contact force vanishing, ground truth), ticks per mode, falls.
#[derive(Default)]
struct StepFollowing {
    human: Vec<(f64, usize)>,
    robot: Vec<(f64, usize)>,
    last_stance: Option<Stance>,
    airborne: [bool; 2],
    ticks_per_mode: [u64; 3],
    fallen_ticks: u64,
    first_fall_s: Option<f64>,
    standing_robot: bool,
}

/// Lifts the window's loop keeps room for before its step lists grow (about an hour of
/// walking), so the control tick does not allocate.
const STEP_CAPACITY: usize = 8192;

/// What [`StepFollowing`] counted over a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct StepCounts {
    /// Human lifts while the robot stood and walked balanced (the last
    /// [`FOLLOW_WINDOW_S`] of the run left out).
    pub human_lifts: usize,
    /// Of which a robot step of the same foot followed within [`FOLLOW_WINDOW_S`].
    pub followed_lifts: usize,
    /// Ticks per mode (direct, predict, reproduce).
    pub ticks_per_mode: [u64; 3],
    /// Ticks the safety layer spent in its fallen mode.
    pub fallen_ticks: u64,
    /// Robot time of the first of them (s).
    pub first_fall_s: Option<f64>,
}

impl StepFollowing {
    fn with_capacity(lifts: usize) -> Self {
        StepFollowing {
            human: Vec::with_capacity(lifts),
            robot: Vec::with_capacity(lifts),
            ..StepFollowing::default()
        }
    }

    fn counts(&self) -> StepCounts {
        let (human_lifts, followed_lifts) = self.followed();
        StepCounts {
            human_lifts,
            followed_lifts,
            ticks_per_mode: self.ticks_per_mode,
            fallen_ticks: self.fallen_ticks,
            first_fall_s: self.first_fall_s,
        }
    }

    /// `(human lifts, followed by a robot step of the same foot)`.
    fn followed(&self) -> (usize, usize) {
        let end = self.robot.last().map_or(0.0, |r| r.0);
        let lifts: Vec<&(f64, usize)> = self
            .human
            .iter()
            .filter(|(t, _)| *t + FOLLOW_WINDOW_S <= end)
            .collect();
        let followed = lifts
            .iter()
            .filter(|(t, foot)| {
                self.robot
                    .iter()
                    .any(|(r, f)| f == foot && *r >= *t - 0.3 && *r <= *t + FOLLOW_WINDOW_S)
            })
            .count();
        (lifts.len(), followed)
    }
}

impl TickObserver for StepFollowing {
    fn on_tick(&mut self, _input: &TickInput, output: &TickOutput) -> std::io::Result<()> {
        let k = match output.mode {
            Mode::Direct => 0,
            Mode::Predict => 1,
            Mode::Reproduce => 2,
        };
        if let Some(n) = self.ticks_per_mode.get_mut(k) {
            *n += 1;
        }
        let fallen = output.safety.mode == mimic_core::robot::safety::SafetyMode::Fallen;
        self.fallen_ticks += u64::from(fallen);
        if fallen && self.first_fall_s.is_none() {
            self.first_fall_s = Some(output.time_s);
        }
        self.standing_robot = !fallen && output.balance.active;
        if let Some(prev) = self.last_stance {
            if prev == Stance::DS && output.stance != Stance::DS && self.standing_robot {
                // The foot the human lifts: the one not supporting.
                let foot = usize::from(output.stance == Stance::LS);
                self.human.push((output.time_s, foot));
            }
        }
        self.last_stance = Some(output.stance);
        Ok(())
    }

    fn wants_ground_truth(&self) -> bool {
        true
    }

    fn on_ground_truth(
        &mut self,
        _input: &TickInput,
        output: &TickOutput,
        truth: &mimic_core::robot::GroundTruth,
    ) -> std::io::Result<()> {
        for (k, f) in truth.sole_force_n.iter().enumerate() {
            let up = *f <= 0.5;
            if let Some(was) = self.airborne.get_mut(k) {
                if up && !*was {
                    self.robot.push((output.time_s, k));
                }
                *was = up;
            }
        }
        Ok(())
    }
}

/// Joint count of the LoLA order (re-exported for the panels).
pub const JOINTS: usize = JOINT_COUNT;
