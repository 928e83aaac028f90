//! # Runtime: the real-time imitation loop
//!
//! * [`pipeline`]: [`Pipeline`], one tick = one robot state in, one safe command out
//!   (stance → mapping → safety), pure over its [`TickInput`] so sessions replay bit for bit;
//! * [`reproduce`]: [`reproduce::PrimitivePlayer`], a learned primitive played as human
//!   frames (reproduce mode);
//! * [`params`]: [`RuntimeParams`], the typed snapshot of every gain and threshold, loaded in
//!   layers (defaults → robot file → session file) and swapped in live through a channel
//!   drained at the start of each tick;
//! * [`timing`]: per-tick compute time histogram and deadline misses;
//! * this file: input sources ([`ClipSource`] for a file clip on the robot's clock,
//!   [`MvnSource`] for a live MVN stream) and [`run_loop`], driven by the robot's state
//!   messages (LoLA and the mock: one command per state; the simulator: its fixed control
//!   period, optionally paced to the wall clock).
//!
//! The loop, per state: copy the state into a preallocated [`TickInput`] → drain parameter
//! snapshots → poll the source (copies the latest frame into the input) → [`Pipeline::tick`]
//! → `send_command` → [`TickObserver::on_tick`] (the session recorder, the rerun logger) and
//! [`TickObserver::on_safety_event`] for each safety event of the tick → timing. Operator
//! requests ([`TickObserver::poll_request`]: stiffness on/off, emergency stop) are applied
//! before the tick; they are not part of the recorded inputs. Nothing
//! here allocates per tick (fixed-size arrays, reused buffers); see `pipeline` for the
//! one-time warm-up on the first mocap frame.
//!
//! Times: `time_s` of robot states (s); the run's clock is `state.time_s` minus the first
//! state's; mocap ages are measured on the local monotonic clock.

pub mod backend;
pub mod corrupt;
pub mod params;
pub mod pipeline;
pub mod remote;
pub mod reproduce;
#[cfg(feature = "sim")]
pub mod simulate;
#[cfg(feature = "sim")]
pub mod subjects;
pub mod timing;
pub mod trust;

pub use backend::{Backend, BackendError};
pub use params::{
    params_channel, ParamsError, ParamsReceiver, ParamsSender, PredictionSource, RuntimeParams,
};
pub use pipeline::{
    ChangeList, Mode, OperatorRequest, Pipeline, PrimitiveStatus, TickInput, TickOutput,
};
pub use timing::{TickTiming, TimingSummary};

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::mocap::looping::{LoopPlan, LoopedPlayback};
use crate::mocap::mvn_stream::{LatestSample, StreamSample};
use crate::mocap::skeleton::HumanClip;
use crate::mocap::stance::{estimate_clip, Stance, StanceParams};
use crate::primitives::PredictedChange;
use crate::robot::safety::{EventLog, SafetyError, SafetyEvent, SafetyEvents};
use crate::robot::{GroundTruth, LinkStats, RobotError, RobotInterface, RobotState};

/// Errors of the runtime.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// Parameters are invalid.
    #[error(transparent)]
    Params(#[from] ParamsError),
    /// The safety configuration is invalid.
    #[error("safety configuration: {0}")]
    Safety(SafetyError),
    /// The robot link failed fatally.
    #[error(transparent)]
    Robot(#[from] RobotError),
    /// Building a pipeline part failed.
    #[error("cannot set up {what}: {message}")]
    Setup {
        /// What was being built.
        what: &'static str,
        /// The underlying error.
        message: String,
    },
    /// An unknown mode name.
    #[error("unknown mode {mode:?} (expected predict, direct or reproduce)")]
    UnknownMode {
        /// The name given.
        mode: String,
    },
    /// A mode that this build cannot run.
    #[error("mode {mode} is not available: {reason}")]
    ModeUnavailable {
        /// The mode.
        mode: &'static str,
        /// Why.
        reason: &'static str,
    },
    /// Reproduce mode asks for a primitive the database does not have.
    #[error("reproduce_primitive = {index}, but the database has {count} primitive(s)")]
    NoSuchPrimitive {
        /// Index asked for.
        index: usize,
        /// Primitives in the database.
        count: usize,
    },
    /// The balance stage's control period is not the robot's cycle.
    #[error(
        "balance stage: balance.preview.dt_s = {dt_s} s, but the robot's cycle is \
         {robot_cycle_s} s (the robot layer of the backend sets it)"
    )]
    CycleMismatch {
        /// The balance stage's period.
        dt_s: f64,
        /// The robot's nominal cycle.
        robot_cycle_s: f64,
    },
    /// The robot's states stayed unusable (malformed, cut short or missing) for too many
    /// cycles in a row: the robot was brought to the safe stand and the run ended.
    #[error(
        "{cycles} robot cycles in a row without a usable state (last: {last}); the robot was \
         brought to the safe stand and the run stopped"
    )]
    StateStreamFailed {
        /// Bad cycles in a row.
        cycles: u64,
        /// The last error.
        #[source]
        last: RobotError,
    },
    /// The start checklist refused the robot (battery, joint temperature, chest button).
    #[error("the robot may not start: {0}")]
    Preflight(#[from] crate::robot::preflight::PreflightError),
    /// The robot link closed during the run (LoLA stopped, or the robot's socket was closed).
    #[error(
        "the robot link closed after {ticks} ticks ({run_time_s:.2} s) and did not come back \
         within {waited_s} s: the run did not end as asked"
    )]
    LinkLost {
        /// Ticks run before.
        ticks: u64,
        /// Run time before (s).
        run_time_s: f64,
        /// How long a reconnect was tried (s; 0 without `reconnect_s`).
        waited_s: f64,
    },
    /// The tick observer (session recorder) failed.
    #[error("tick observer failed at tick {tick}: {source}")]
    Observer {
        /// Tick index.
        tick: u64,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
}

/// Whether a source has more input.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum SourceStatus {
    /// Running.
    Live,
    /// A file source played to its end.
    Finished,
}

/// Something that provides mocap frames to the loop.
pub trait InputSource {
    /// Fill `input.mocap_new`, `input.mocap` and `input.mocap_age_s` for a tick at
    /// `run_time_s` (s since the first robot state). Must not allocate.
    fn poll(&mut self, run_time_s: f64, input: &mut TickInput) -> SourceStatus;
}

/// How far ahead a clip source announces its own stance changes (s): beyond any preview
/// horizon the balance stage uses (it takes those within its own).
pub const ORACLE_HORIZON_S: f64 = 2.0;

/// A clip played on the robot's clock: at run time `t` the latest frame with
/// `t_s - t_first <= t` is the input (age = time since that frame's time). It also knows its
/// own future: each tick it lists the clip's coming stance changes (offline stance labelling,
/// [`estimate_clip`]) in [`TickInput::oracle`], the oracle of predict mode. Looping
/// ([`ClipSource::looping`]) it plays on forever through the clip's [`LoopPlan`], each pass
/// carried on where the last ended.
#[derive(Debug)]
pub struct ClipSource {
    clip: HumanClip,
    /// `(frame index, pass)` of the frame in the input.
    current: Option<(usize, u64)>,
    /// Stance changes of the clip, times from its first frame (s).
    changes: Vec<(f64, Stance, Stance)>,
    /// What the oracle announces when it is corrupted on purpose ([`corrupt::Corruption`]);
    /// `None`: the true changes.
    announced: Option<Vec<(f64, Stance, Stance)>>,
    hold_end: bool,
    looping: Option<LoopedPlayback>,
}

impl ClipSource {
    /// Play `clip` from its first frame (stance changes labelled with the default stance
    /// parameters).
    pub fn new(clip: HumanClip) -> Self {
        Self::with_stance_params(clip, &StanceParams::default())
    }

    /// Play `clip`, its stance changes labelled with `params`.
    pub fn with_stance_params(clip: HumanClip, params: &StanceParams) -> Self {
        let t0 = clip.frames.first().map_or(0.0, |f| f.t_s);
        let changes = estimate_clip(&clip, params)
            .changes
            .iter()
            .map(|c| (c.t_s - t0, c.from, c.to))
            .collect();
        Self {
            clip,
            current: None,
            changes,
            announced: None,
            hold_end: false,
            looping: None,
        }
    }

    /// The oracle announces the clip's changes corrupted by `corruption` (a wrong predictor
    /// on purpose); the human's changes ([`ClipSource::stance_changes`]) stay the true ones.
    pub fn with_corrupted_oracle(mut self, corruption: &corrupt::Corruption) -> Self {
        self.announced =
            (!corruption.is_none()).then(|| corruption.apply(&self.changes, self.duration_s()));
        self
    }

    /// After its last frame the performer holds the last pose: the frame stays fresh (age 0)
    /// instead of ageing into a dropout. For runs that go on past the clip's end to let the
    /// robot settle.
    pub fn holding_end(mut self) -> Self {
        self.hold_end = true;
        self
    }

    /// Loop the clip forever at a matching gait phase, the root carried on
    /// ([`LoopPlan::find`]); the source never finishes.
    pub fn looping(mut self) -> Self {
        let plan = LoopPlan::find(&self.clip, &self.changes);
        self.looping = Some(LoopedPlayback::with_changes(plan, self.changes.clone()));
        self
    }

    /// The loop, when looping.
    pub fn loop_plan(&self) -> Option<&LoopPlan> {
        self.looping.as_ref().map(LoopedPlayback::plan)
    }

    /// Duration of the clip (s).
    pub fn duration_s(&self) -> f64 {
        match (self.clip.frames.first(), self.clip.frames.last()) {
            (Some(a), Some(b)) => b.t_s - a.t_s,
            _ => 0.0,
        }
    }

    /// The clip's stance changes: `(time from its first frame s, from, to)`.
    pub fn stance_changes(&self) -> &[(f64, Stance, Stance)] {
        &self.changes
    }

    /// The clip played.
    pub fn clip(&self) -> &HumanClip {
        &self.clip
    }

    /// Play time of the clip's change at clip time `t_s` in pass `pass` (`None`: not played
    /// in that pass).
    fn play_time_s(&self, t_s: f64, pass: u64) -> Option<f64> {
        match self.looping.as_ref().map(LoopedPlayback::plan) {
            None => (pass == 0).then_some(t_s),
            Some(p) if pass == 0 => (t_s < p.out_s).then_some(t_s),
            Some(p) => (t_s >= p.in_s && t_s < p.out_s)
                .then(|| p.out_s + (pass - 1) as f64 * p.period_s() + (t_s - p.in_s)),
        }
    }

    /// Every stance change the source plays before play time `until_s`: `(play time s,
    /// from, to)` (a looping clip's passes unrolled).
    pub fn changes_until(&self, until_s: f64) -> Vec<(f64, Stance, Stance)> {
        let passes = match self.looping.as_ref().map(LoopedPlayback::plan) {
            Some(p) => p.clip_time(until_s).1 + 1,
            None => 1,
        };
        let mut out = Vec::new();
        for pass in 0..passes {
            for &(t_s, from, to) in &self.changes {
                if let Some(t) = self.play_time_s(t_s, pass).filter(|t| *t < until_s) {
                    out.push((t, from, to));
                }
            }
        }
        out
    }

    /// The clip's coming stance changes after play time `run_time_s`, within
    /// [`ORACLE_HORIZON_S`], on the play clock (a looping clip's later passes included).
    fn fill_oracle(&self, run_time_s: f64, oracle: &mut ChangeList) {
        oracle.clear();
        let passes = match self.looping.as_ref().map(LoopedPlayback::plan) {
            Some(p) => {
                let (_, pass) = p.clip_time(run_time_s);
                pass..pass + 3
            }
            None => 0..1,
        };
        let announced = self.announced.as_deref().unwrap_or(&self.changes);
        for pass in passes {
            for &(t_s, from, to) in announced {
                let Some(play_t_s) = self.play_time_s(t_s, pass) else {
                    continue;
                };
                let ahead_s = play_t_s - run_time_s;
                if ahead_s <= 0.0 {
                    continue;
                }
                if ahead_s > ORACLE_HORIZON_S
                    || !oracle.push(PredictedChange {
                        t_s: play_t_s,
                        ahead_s,
                        from,
                        to,
                    })
                {
                    return;
                }
            }
        }
    }
}

impl InputSource for ClipSource {
    fn poll(&mut self, run_time_s: f64, input: &mut TickInput) -> SourceStatus {
        let t0 = self.clip.frames.first().map_or(0.0, |f| f.t_s);
        let (clip_t_s, pass) = match self.looping.as_ref() {
            Some(l) => l.plan().clip_time(run_time_s),
            None => (run_time_s, 0),
        };
        let next = self.clip.frames.partition_point(|f| f.t_s - t0 <= clip_t_s);
        let index = next.checked_sub(1);
        input.mocap_new = false;
        match index.and_then(|i| self.clip.frames.get(i).map(|f| (i, f))) {
            Some((i, f)) => {
                let frame_t_s = f.t_s - t0;
                if self.current != Some((i, pass)) {
                    self.current = Some((i, pass));
                    input.mocap_new = true;
                    match self.looping.as_mut() {
                        Some(l) => {
                            l.frame(&self.clip, clip_t_s, &mut input.mocap);
                        }
                        None => input.mocap.clone_from(f),
                    }
                    // On the play clock: a looping clip's times run on across passes.
                    input.mocap.t_s = t0 + run_time_s - (clip_t_s - frame_t_s);
                }
                let finished = self.looping.is_none() && next >= self.clip.frames.len();
                input.mocap_age_s = if finished && self.hold_end {
                    0.0
                } else {
                    (clip_t_s - frame_t_s).max(0.0)
                };
            }
            None => input.mocap_age_s = f64::INFINITY,
        }
        self.fill_oracle(run_time_s, &mut input.oracle);
        if self.looping.is_none() && next >= self.clip.frames.len() {
            SourceStatus::Finished
        } else {
            SourceStatus::Live
        }
    }
}

/// The latest sample of a live MVN stream ([`crate::mocap::mvn_stream::ReceiverThread`]'s
/// mailbox), copied without allocation.
#[derive(Debug)]
pub struct MvnSource {
    mailbox: Arc<LatestSample>,
    seen_seq: u64,
    sample: StreamSample,
    have: bool,
    first_t_s: Option<f64>,
}

impl MvnSource {
    /// Read from a receiver thread's mailbox.
    pub fn new(mailbox: Arc<LatestSample>) -> Self {
        Self {
            mailbox,
            seen_seq: 0,
            sample: StreamSample::empty(Instant::now()),
            have: false,
            first_t_s: None,
        }
    }
}

impl InputSource for MvnSource {
    fn poll(&mut self, _run_time_s: f64, input: &mut TickInput) -> SourceStatus {
        input.mocap_new = false;
        if let Some(seq) = self.mailbox.read_newer(self.seen_seq, &mut self.sample) {
            self.seen_seq = seq;
            self.have = true;
            input.mocap_new = true;
            input.mocap.clone_from(&self.sample.frame);
            // Frame times from the stream's time code, relative to the first frame.
            let t0 = *self.first_t_s.get_or_insert(self.sample.frame.t_s);
            input.mocap.t_s = self.sample.frame.t_s - t0;
        }
        input.mocap_age_s = if self.have {
            self.sample.received_at.elapsed().as_secs_f64()
        } else {
            f64::INFINITY
        };
        SourceStatus::Live
    }
}

/// Receives what the loop did each tick (the session recorder implements it).
pub trait TickObserver {
    /// A parameter snapshot comes into force at `tick` (always called once before tick 0).
    /// Default: ignored.
    fn on_params(&mut self, _tick: u64, _params: &RuntimeParams) -> std::io::Result<()> {
        Ok(())
    }
    /// One tick's input and output. Default: ignored.
    fn on_tick(&mut self, _input: &TickInput, _output: &TickOutput) -> std::io::Result<()> {
        Ok(())
    }
    /// Polled before each tick (after the parameter snapshot): an operator request to apply
    /// from this tick on (stiffness on/off, emergency stop). Called until it returns `None`.
    /// Must not block or allocate. Default: none.
    fn poll_request(&mut self) -> Option<OperatorRequest> {
        None
    }
    /// After each tick, the safety layer's event log (read new events with
    /// [`EventLog::since`]). Must not block or allocate. Default: ignored.
    fn on_safety_log(&mut self, _log: &EventLog) {}
    /// A safety intervention logged by the tick just reported (called after `on_tick`, once
    /// per event, oldest first).
    fn on_safety_event(&mut self, _event: &SafetyEvent) -> std::io::Result<()> {
        Ok(())
    }
    /// Whether [`TickObserver::on_ground_truth`] should be called (a simulator's truth costs
    /// a little to gather). Default: no.
    fn wants_ground_truth(&self) -> bool {
        false
    }
    /// After `on_tick`, a simulated robot's ground truth of the tick's command period (only
    /// when [`TickObserver::wants_ground_truth`] and the robot has one).
    fn on_ground_truth(
        &mut self,
        _input: &TickInput,
        _output: &TickOutput,
        _truth: &GroundTruth,
    ) -> std::io::Result<()> {
        Ok(())
    }
}

/// Two observers in turn (e.g. the session recorder and the rerun logger).
pub struct BothObservers<'a> {
    /// Called first.
    pub first: &'a mut dyn TickObserver,
    /// Called second.
    pub second: &'a mut dyn TickObserver,
}

impl TickObserver for BothObservers<'_> {
    fn on_params(&mut self, tick: u64, params: &RuntimeParams) -> std::io::Result<()> {
        self.first.on_params(tick, params)?;
        self.second.on_params(tick, params)
    }
    fn on_tick(&mut self, input: &TickInput, output: &TickOutput) -> std::io::Result<()> {
        self.first.on_tick(input, output)?;
        self.second.on_tick(input, output)
    }
    fn poll_request(&mut self) -> Option<OperatorRequest> {
        self.first
            .poll_request()
            .or_else(|| self.second.poll_request())
    }
    fn on_safety_log(&mut self, log: &EventLog) {
        self.first.on_safety_log(log);
        self.second.on_safety_log(log);
    }
    fn on_safety_event(&mut self, event: &SafetyEvent) -> std::io::Result<()> {
        self.first.on_safety_event(event)?;
        self.second.on_safety_event(event)
    }
    fn wants_ground_truth(&self) -> bool {
        self.first.wants_ground_truth() || self.second.wants_ground_truth()
    }
    fn on_ground_truth(
        &mut self,
        input: &TickInput,
        output: &TickOutput,
        truth: &GroundTruth,
    ) -> std::io::Result<()> {
        self.first.on_ground_truth(input, output, truth)?;
        self.second.on_ground_truth(input, output, truth)
    }
}

/// Any number of observers in turn (set up once; a tick does not allocate).
pub struct ObserverList<'a>(pub Vec<&'a mut dyn TickObserver>);

impl TickObserver for ObserverList<'_> {
    fn on_params(&mut self, tick: u64, params: &RuntimeParams) -> std::io::Result<()> {
        self.0
            .iter_mut()
            .try_for_each(|o| o.on_params(tick, params))
    }
    fn on_tick(&mut self, input: &TickInput, output: &TickOutput) -> std::io::Result<()> {
        self.0.iter_mut().try_for_each(|o| o.on_tick(input, output))
    }
    fn poll_request(&mut self) -> Option<OperatorRequest> {
        self.0.iter_mut().find_map(|o| o.poll_request())
    }
    fn on_safety_log(&mut self, log: &EventLog) {
        self.0.iter_mut().for_each(|o| o.on_safety_log(log));
    }
    fn on_safety_event(&mut self, event: &SafetyEvent) -> std::io::Result<()> {
        self.0.iter_mut().try_for_each(|o| o.on_safety_event(event))
    }
    fn wants_ground_truth(&self) -> bool {
        self.0.iter().any(|o| o.wants_ground_truth())
    }
    fn on_ground_truth(
        &mut self,
        input: &TickInput,
        output: &TickOutput,
        truth: &GroundTruth,
    ) -> std::io::Result<()> {
        self.0
            .iter_mut()
            .try_for_each(|o| o.on_ground_truth(input, output, truth))
    }
}

/// An observer that does nothing.
#[derive(Debug, Default)]
pub struct NoObserver;

impl TickObserver for NoObserver {}

/// Options of [`run_loop`].
#[derive(Clone, Debug, Default)]
pub struct LoopOptions {
    /// Stop after this much run time (s).
    pub duration_s: Option<f64>,
    /// Stop when a file source has played to its end.
    pub stop_at_source_end: bool,
    /// Sleep so that state time does not run ahead of the wall clock (for the simulator
    /// with a live source; LoLA paces itself).
    pub pace_to_wall_clock: bool,
    /// Set from another thread to stop.
    pub stop: Option<Arc<AtomicBool>>,
    /// When the robot link closes, try this long to connect again (s; the real robot, whose
    /// LoLA may restart); the run then goes on from the measured pose with a stiffness ramp.
    /// `None`: a closed link ends the run with [`RuntimeError::LinkLost`].
    pub reconnect_s: Option<f64>,
}

/// Robot cycles in a row without a usable state after which the loop stops the run
/// (0.3 s at LoLA's 12 ms): the robot is then answered with the safe stand.
pub const MAX_BAD_CYCLES: u64 = 25;

/// How often the safety layer intervened in one way over a run.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SafetyCount {
    /// [`crate::robot::safety::SafetyEventKind::name`].
    pub kind: String,
    /// Count.
    pub count: u64,
}

/// The kinds of intervention `events` counted, in declaration order.
pub fn safety_counts(events: &SafetyEvents) -> Vec<SafetyCount> {
    events
        .iter()
        .filter(|(_, n)| *n > 0)
        .map(|(k, n)| SafetyCount {
            kind: k.name().to_owned(),
            count: n,
        })
        .collect()
}

/// What a run did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    /// Ticks run (commands sent by the pipeline).
    pub ticks: u64,
    /// Run time covered (s of robot clock).
    pub run_time_s: f64,
    /// Cycles skipped because a state was faulty or late (the backend auto-replied).
    pub skipped_cycles: u64,
    /// Ticks whose controller input counted as live (fresh mocap, or a reproduction).
    pub fresh_ticks: u64,
    /// Ticks whose joint targets the balance stage produced.
    #[serde(default)]
    pub balance_ticks: u64,
    /// Compute time per tick.
    pub timing: TimingSummary,
    /// Robot link counters at the end.
    pub link: LinkStats,
    /// Safety interventions counted.
    pub safety_interventions: u64,
    /// The same by kind ([`crate::robot::safety::SafetyEventKind::name`]), the kinds that occurred, in declaration
    /// order (clamps count joint-ticks, the others occurrences or ticks with the condition).
    #[serde(default)]
    pub safety_by_kind: Vec<SafetyCount>,
    /// Parameter snapshots applied live.
    pub params_changes: u64,
    /// Whether the source ended.
    pub source_finished: bool,
}

/// After [`MAX_BAD_CYCLES`] bad states: answers further states (bad ones owe a reply too)
/// with the safe stand computed from the last good state, one cycle further each, until the
/// stand is reached or the link gives no more states.
fn safe_stand_on_bad_states(
    pipeline: &mut Pipeline,
    robot: &mut dyn RobotInterface,
    last_good: &RobotState,
    output: &mut TickOutput,
) {
    let cycle_s = robot.nominal_cycle_s();
    let p = pipeline.params();
    let to_stand_s = p.safety.dropout_hold_s + p.safety.dropout_blend_s;
    let cycles = (to_stand_s / cycle_s).ceil() as u64 + 1;
    let mut time_s = last_good.time_s;
    for _ in 0..cycles {
        match robot.wait_for_state() {
            Ok(_) | Err(RobotError::TruncatedState { .. } | RobotError::MalformedState { .. }) => {}
            Err(_) => return,
        }
        time_s += cycle_s;
        pipeline.safe_stand_tick(last_good, time_s, &mut output.command);
        if robot.send_command(&output.command).is_err() {
            return;
        }
    }
}

/// With the balance stage in the loop, its period must be the robot's cycle (the preview
/// gains and the feedback's stability check assume it).
pub fn check_cycle(params: &RuntimeParams, robot_cycle_s: f64) -> Result<(), RuntimeError> {
    let dt_s = params.balance.preview.dt_s;
    if !params.kinematic_only && (dt_s - robot_cycle_s).abs() > 1e-6 * robot_cycle_s.abs() {
        return Err(RuntimeError::CycleMismatch {
            dt_s,
            robot_cycle_s,
        });
    }
    Ok(())
}

/// Run the loop until the duration, the source's end, a stop request or a fatal robot
/// error (and, with the balance stage in the loop, not when its period is not the robot's
/// cycle: [`check_cycle`]). `params_rx` delivers live snapshots; `observer` sees every
/// tick.
pub fn run_loop(
    pipeline: &mut Pipeline,
    robot: &mut dyn RobotInterface,
    source: &mut dyn InputSource,
    params_rx: Option<&ParamsReceiver>,
    observer: &mut dyn TickObserver,
    options: &LoopOptions,
) -> Result<RunReport, RuntimeError> {
    check_cycle(pipeline.params(), robot.nominal_cycle_s())?;
    let mut input = TickInput::empty();
    let mut output = TickOutput::empty();
    let mut timing = TickTiming::new();
    let wall0 = Instant::now();
    let mut first_time_s: Option<f64> = None;
    let mut tick: u64 = 0;
    let mut skipped: u64 = 0;
    let mut fresh_ticks: u64 = 0;
    let mut balance_ticks: u64 = 0;
    let mut params_changes: u64 = 0;
    let mut run_time_s = 0.0;
    let mut source_finished = false;
    let mut event_seq = pipeline.safety().log().next_seq();
    let mut bad_in_row: u64 = 0;
    let mut preflight_due = true;
    let capabilities = robot.capabilities();
    observer
        .on_params(0, pipeline.params())
        .map_err(|source| RuntimeError::Observer { tick: 0, source })?;
    loop {
        if options
            .stop
            .as_ref()
            .is_some_and(|s| s.load(Ordering::Relaxed))
        {
            break;
        }
        let state = match robot.wait_for_state() {
            Ok(s) => {
                bad_in_row = 0;
                s
            }
            Err(
                e @ (RobotError::TruncatedState { .. }
                | RobotError::MalformedState { .. }
                | RobotError::Timeout { .. }),
            ) => {
                skipped += 1;
                bad_in_row += 1;
                if bad_in_row >= MAX_BAD_CYCLES {
                    safe_stand_on_bad_states(pipeline, robot, &input.robot, &mut output);
                    return Err(RuntimeError::StateStreamFailed {
                        cycles: bad_in_row,
                        last: e,
                    });
                }
                continue;
            }
            Err(RobotError::Disconnected { .. }) => {
                let waited_s = options.reconnect_s.unwrap_or(0.0);
                if options.reconnect_s.is_some() && robot.reconnect(waited_s)? {
                    pipeline.restart_after_reconnect();
                    preflight_due = true;
                    continue;
                }
                return Err(RuntimeError::LinkLost {
                    ticks: tick,
                    run_time_s,
                    waited_s,
                });
            }
            Err(e) => return Err(e.into()),
        };
        if preflight_due {
            // At the start, and again on a link connected again.
            crate::robot::preflight::check(&pipeline.params().preflight, capabilities, state)?;
            preflight_due = false;
        }
        let start = Instant::now();
        input.set_robot(state);
        input.tick = tick;
        let t0 = *first_time_s.get_or_insert(input.robot.time_s);
        run_time_s = input.robot.time_s - t0;
        if let Some(rx) = params_rx {
            if let Some(p) = rx.latest() {
                if pipeline.set_params(p).is_ok() {
                    params_changes += 1;
                    observer
                        .on_params(tick, pipeline.params())
                        .map_err(|source| RuntimeError::Observer { tick, source })?;
                }
            }
        }
        for _ in 0..8 {
            match observer.poll_request() {
                Some(OperatorRequest::ResetFall) => {
                    // A simulator stands the robot up again: the balance stage restarts
                    // from the stand pose on this tick's (fresh) state.
                    if let Some(fresh) = robot.respawn()? {
                        input.set_robot(fresh);
                        pipeline.restart_after_respawn();
                    }
                    pipeline.operator_request(OperatorRequest::ResetFall);
                }
                Some(r) => pipeline.operator_request(r),
                None => break,
            }
        }
        if source.poll(run_time_s, &mut input) == SourceStatus::Finished {
            source_finished = true;
        }
        pipeline.tick(&input, &mut output);
        match robot.send_command(&output.command) {
            // A link closed under the command: the next wait for a state reports it (and
            // reconnects, when asked).
            Ok(()) | Err(RobotError::Disconnected { .. }) => {}
            Err(e) => return Err(e.into()),
        }
        fresh_ticks += u64::from(output.input_fresh);
        balance_ticks += u64::from(output.balance.active);
        let compute_s = start.elapsed().as_secs_f64();
        timing.record(
            start.duration_since(wall0).as_secs_f64(),
            compute_s,
            pipeline.params().deadline_s,
        );
        observer
            .on_tick(&input, &output)
            .map_err(|source| RuntimeError::Observer { tick, source })?;
        if observer.wants_ground_truth() {
            if let Some(truth) = robot.ground_truth() {
                observer
                    .on_ground_truth(&input, &output, &truth)
                    .map_err(|source| RuntimeError::Observer { tick, source })?;
            }
        }
        observer.on_safety_log(pipeline.safety().log());
        for event in pipeline.safety().log().since(event_seq) {
            observer
                .on_safety_event(event)
                .map_err(|source| RuntimeError::Observer { tick, source })?;
        }
        event_seq = pipeline.safety().log().next_seq();
        tick += 1;
        if options.duration_s.is_some_and(|d| run_time_s >= d)
            || (options.stop_at_source_end && source_finished)
        {
            break;
        }
        if options.pace_to_wall_clock {
            let ahead = run_time_s - wall0.elapsed().as_secs_f64();
            if ahead > 0.0 {
                std::thread::sleep(Duration::from_secs_f64(ahead));
            }
        }
    }
    Ok(RunReport {
        ticks: tick,
        run_time_s,
        skipped_cycles: skipped,
        fresh_ticks,
        balance_ticks,
        timing: timing.summary(),
        link: robot.link_stats(),
        safety_interventions: pipeline.safety().events().total(),
        safety_by_kind: safety_counts(pipeline.safety().events()),
        params_changes,
        source_finished,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The report names what the safety layer did, kind by kind, and the kinds add up to the
    /// total (`scripts/soak` printed 34204 interventions with nothing to say which).
    #[test]
    fn the_safety_counts_name_their_kinds_and_add_up() {
        use crate::robot::safety::SafetyEventKind;
        let mut layer = crate::robot::safety::SafetyLayer::new(
            crate::runtime::pipeline::safety_config_for(
                &crate::kinematics::RobotModel::nao_v50().unwrap(),
                &RuntimeParams::default(),
            )
            .unwrap(),
        )
        .unwrap();
        layer.start();
        let mut state = crate::robot::RobotState::default();
        state.imu.accelerometer_mps2 = [0.0, 0.0, 9.81];
        let mut controller = crate::robot::safety::ControllerOutput {
            position_rad: layer.config().stand_pose_rad,
            stiffness: [1.0; crate::robot::JOINT_COUNT],
            input_fresh: true,
        };
        controller.position_rad[0] = 10.0; // beyond the head yaw's limits
        let mut out = crate::robot::RobotCommand::default();
        for k in 0..5 {
            state.time_s = f64::from(k) * 0.012;
            layer.apply(&state, &controller, &mut out);
        }
        let counts = safety_counts(layer.events());
        assert!(counts.iter().all(|c| c.count > 0), "{counts:?}");
        assert_eq!(
            counts.iter().map(|c| c.count).sum::<u64>(),
            layer.events().total()
        );
        let clamped = counts
            .iter()
            .find(|c| c.kind == SafetyEventKind::PositionClamped.name());
        assert!(clamped.is_some_and(|c| c.count >= 5), "{counts:?}");
    }

    #[test]
    fn the_balance_period_must_be_the_robot_cycle() {
        let sim_on = RuntimeParams::for_backend(&crate::runtime::Backend::Sim).unwrap();
        let lola_on = RuntimeParams::for_backend(&crate::runtime::Backend::Lola(None)).unwrap();
        // Kinematic-only copying has no balance stage: any period goes.
        let mut kinematic = sim_on;
        kinematic.kinematic_only = true;
        check_cycle(&kinematic, crate::robot::lola::LOLA_CYCLE_S).unwrap();
        check_cycle(&sim_on, crate::sim::SimConfig::default().control_dt_s).unwrap();
        check_cycle(&lola_on, crate::robot::lola::LOLA_CYCLE_S).unwrap();
        let e = check_cycle(&sim_on, crate::robot::lola::LOLA_CYCLE_S).unwrap_err();
        assert!(
            matches!(e, RuntimeError::CycleMismatch { dt_s, .. } if dt_s == 0.01),
            "{e}"
        );
        assert!(e.to_string().contains("0.012"), "{e}");
    }
}
