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

pub mod imitation;
pub mod params;
pub mod pipeline;
pub mod reproduce;
pub mod simulate;
pub mod timing;

pub use params::{params_channel, ParamsError, ParamsReceiver, ParamsSender, RuntimeParams};
pub use pipeline::{Mode, OperatorRequest, Pipeline, PrimitiveStatus, TickInput, TickOutput};
pub use timing::{TickTiming, TimingSummary};

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::mocap::mvn_stream::{LatestSample, StreamSample};
use crate::mocap::skeleton::HumanClip;
use crate::robot::safety::{EventLog, SafetyError, SafetyEvent};
use crate::robot::{LinkStats, RobotError, RobotInterface};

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
        "balance_in_loop: balance.preview.dt_s = {dt_s} s, but the robot's cycle is \
         {robot_cycle_s} s (the robot layer of the backend sets it)"
    )]
    CycleMismatch {
        /// The balance stage's period.
        dt_s: f64,
        /// The robot's nominal cycle.
        robot_cycle_s: f64,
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

/// A clip played on the robot's clock: at run time `t` the latest frame with
/// `t_s - t_first <= t` is the input (age = time since that frame's time).
#[derive(Debug)]
pub struct ClipSource {
    clip: HumanClip,
    next: usize,
    current: Option<usize>,
}

impl ClipSource {
    /// Play `clip` from its first frame.
    pub fn new(clip: HumanClip) -> Self {
        Self {
            clip,
            next: 0,
            current: None,
        }
    }

    /// Duration of the clip (s).
    pub fn duration_s(&self) -> f64 {
        match (self.clip.frames.first(), self.clip.frames.last()) {
            (Some(a), Some(b)) => b.t_s - a.t_s,
            _ => 0.0,
        }
    }
}

impl InputSource for ClipSource {
    fn poll(&mut self, run_time_s: f64, input: &mut TickInput) -> SourceStatus {
        let t0 = self.clip.frames.first().map_or(0.0, |f| f.t_s);
        let mut advanced = false;
        while let Some(f) = self.clip.frames.get(self.next) {
            if f.t_s - t0 <= run_time_s {
                self.current = Some(self.next);
                self.next += 1;
                advanced = true;
            } else {
                break;
            }
        }
        input.mocap_new = advanced;
        match self.current.and_then(|i| self.clip.frames.get(i)) {
            Some(f) => {
                if advanced {
                    input.mocap.clone_from(f);
                }
                input.mocap_age_s = (run_time_s - (f.t_s - t0)).max(0.0);
            }
            None => input.mocap_age_s = f64::INFINITY,
        }
        if self.next >= self.clip.frames.len() {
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
    fn on_params(&mut self, tick: u64, params: &RuntimeParams) -> std::io::Result<()>;
    /// One tick's input and output.
    fn on_tick(&mut self, input: &TickInput, output: &TickOutput) -> std::io::Result<()>;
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
}

/// An observer that does nothing.
#[derive(Debug, Default)]
pub struct NoObserver;

impl TickObserver for NoObserver {
    fn on_params(&mut self, _tick: u64, _params: &RuntimeParams) -> std::io::Result<()> {
        Ok(())
    }
    fn on_tick(&mut self, _input: &TickInput, _output: &TickOutput) -> std::io::Result<()> {
        Ok(())
    }
}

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
    /// Compute time per tick.
    pub timing: TimingSummary,
    /// Robot link counters at the end.
    pub link: LinkStats,
    /// Safety interventions counted.
    pub safety_interventions: u64,
    /// Parameter snapshots applied live.
    pub params_changes: u64,
    /// Whether the source ended.
    pub source_finished: bool,
}

/// With the balance stage in the loop, its period must be the robot's cycle (the preview
/// gains and the feedback's stability check assume it).
pub fn check_cycle(params: &RuntimeParams, robot_cycle_s: f64) -> Result<(), RuntimeError> {
    let dt_s = params.balance.preview.dt_s;
    if params.balance_in_loop && (dt_s - robot_cycle_s).abs() > 1e-6 * robot_cycle_s.abs() {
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
    let mut params_changes: u64 = 0;
    let mut run_time_s = 0.0;
    let mut source_finished = false;
    let mut event_seq = pipeline.safety().log().next_seq();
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
            Ok(s) => s,
            Err(
                RobotError::TruncatedState { .. }
                | RobotError::MalformedState { .. }
                | RobotError::Timeout { .. },
            ) => {
                skipped += 1;
                continue;
            }
            Err(RobotError::Disconnected { .. }) if tick > 0 => break,
            Err(e) => return Err(e.into()),
        };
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
                Some(r) => pipeline.operator_request(r),
                None => break,
            }
        }
        if source.poll(run_time_s, &mut input) == SourceStatus::Finished {
            source_finished = true;
        }
        pipeline.tick(&input, &mut output);
        robot.send_command(&output.command)?;
        fresh_ticks += u64::from(output.input_fresh);
        let compute_s = start.elapsed().as_secs_f64();
        timing.record(
            start.duration_since(wall0).as_secs_f64(),
            compute_s,
            pipeline.params().deadline_s,
        );
        observer
            .on_tick(&input, &output)
            .map_err(|source| RuntimeError::Observer { tick, source })?;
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
        timing: timing.summary(),
        link: robot.link_stats(),
        safety_interventions: pipeline.safety().events().total(),
        params_changes,
        source_finished,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_balance_period_must_be_the_robot_cycle() {
        let sim = RuntimeParams::for_backend("sim").unwrap();
        let lola = RuntimeParams::for_backend("lola").unwrap();
        // Without the balance stage any period goes.
        check_cycle(&sim, crate::robot::lola::LOLA_CYCLE_S).unwrap();
        let (mut sim_on, mut lola_on) = (sim, lola);
        sim_on.balance_in_loop = true;
        lola_on.balance_in_loop = true;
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
