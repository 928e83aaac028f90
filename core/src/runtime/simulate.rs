//! `mimic simulate`: the runtime loop ([`run_loop`], the same [`Pipeline`] that drives the
//! workbench, `mimic run` and the robot, safety layer included) on the simulated NAO, with an
//! observer ([`SimFigures`]) that measures the run against the simulator's ground truth.
//!
//! The clip plays as a [`ClipSource`] (its frames at their own rate, as a live stream would
//! deliver them), after a lead-in of its first frame held (the human stands before walking)
//! and, past its end, holding its last frame while the robot settles. [`Prediction`] chooses
//! the mode: [`Prediction::Off`] is direct mode (the reference delayed by the preview length),
//! [`Prediction::Oracle`] predict mode with the clip's own future stance changes (an upper
//! bound for a predictor), [`Prediction::Model`] predict mode with the HMM predictor of the
//! primitive database given.
//!
//! Figures ([`SimulateReport`]): fall; ticks; the margin of the measured ZMP (FSR centre of
//! pressure of the feet in contact) to their support polygon; from the simulator's ground
//! truth the margin of the true centre of pressure (contact forces) to the support polygon
//! of the soles really in contact (carrying more than `contact_fraction` of the weight) and
//! the largest torso tilt; the number of human stance changes; for every human DS→SS change
//! the delay of the robot's own foot leaving the ground (its sole's contact force vanishing
//! after the planner's lift of that step) after the human's change, 0 when earlier, or a miss
//! when the robot never made that step (statistics in [`DelayStats`], each lift in
//! [`SimulateReport::lifts`]); the pipeline's compute time per tick (physics excluded).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

pub use super::params::Prediction;
use super::params::RuntimeParams;
use super::{
    run_loop, BothObservers, ClipSource, LoopOptions, NoObserver, Pipeline, RuntimeError,
    TickInput, TickObserver, TickOutput,
};
use crate::balance::planner::{HumanStanceFilter, LiftEvent};
use crate::balance::support::{SoleGeometry, SupportPolygon};
use crate::balance::{swing_foot, Foot, Stance};
use crate::kinematics::{KinematicsError, RobotModel};
use crate::mocap::skeleton::{HumanClip, Segment, Side};
use crate::primitives::PrimitiveDatabase;
use crate::retarget::mapping::MappingFile;
use crate::robot::{GroundTruth, RobotError};
use crate::sim::{nao_stand_pose, SimConfig, SimError, SimulatedNao};
use crate::spatial::Iso3;

/// Errors of a simulated run.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    /// The clip has no frame with both feet and the pelvis.
    #[error("clip {source_name:?} has no frame with pelvis and both feet")]
    EmptyClip {
        /// Clip source.
        source_name: String,
    },
    /// Simulator.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// Robot interface.
    #[error(transparent)]
    Robot(#[from] RobotError),
    /// The runtime loop or its pipeline.
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    /// `Prediction::Model` without a primitive database.
    #[error("prediction from a model was asked for but no primitive model was given")]
    NoPredictor,
    /// Kinematics.
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
    /// The NAO mapping.
    #[error("NAO mapping: {0}")]
    Mapping(#[from] crate::retarget::mapping::MappingError),
}

/// A sole carrying at most this is off the ground (N).
const AIRBORNE_FORCE_N: f64 = 0.5;
/// A true centre of pressure this close to the edge of the one sole carrying the robot means
/// that sole rotates about its edge (m).
pub const TIPPING_MARGIN_M: f64 = 0.001;
/// A planner lift belongs to the human lift nearest to the time it was made for (observed, or
/// predicted and not waited for), within this (s).
const HUMAN_MATCH_S: f64 = 0.25;
const EPS_TICK_S: f64 = 1e-6;

/// Single, double or no support from per-foot contact `[left, right]`.
fn stance_of(contact: [bool; 2]) -> Option<Stance> {
    match contact {
        [true, true] => Some(Stance::DS),
        [true, false] => Some(Stance::LS),
        [false, true] => Some(Stance::RS),
        [false, false] => None,
    }
}

/// Options of a simulated run.
#[derive(Debug, Clone)]
pub struct SimulateOptions {
    /// Simulator.
    pub sim: SimConfig,
    /// Runtime parameters (the simulator's robot layer applied by default): the balance
    /// stage's planner, feedback and controller, the stance estimator, safety.
    pub params: RuntimeParams,
    /// Prediction source (and so the mode).
    pub prediction: Prediction,
    /// Extra simulated time after the clip (s), to see the robot settle.
    pub settle_s: f64,
    /// The clip's first frame is held this long before it plays (s; default 0.5 s; 0: the
    /// recording as it is), as [`HumanClip::with_held_start`]: the human stands in the first
    /// pose before the recording begins, as in a live session where robot and human stand
    /// before they walk. CMU walks lift the first foot 70-100 ms into the recording, while
    /// the robot needs about 0.2 s to move its ZMP over a foot: without a lead-in no
    /// predictor can follow that first step in time. Times in the report (ticks, delays) are
    /// on the clock that includes it.
    pub lead_in_s: f64,
    /// With the oracle: its announced changes corrupted on purpose (a wrong predictor), the
    /// figures still measured against the human's true changes.
    pub corruption: super::corrupt::Corruption,
}

impl Default for SimulateOptions {
    fn default() -> Self {
        Self {
            sim: SimConfig::default(),
            params: RuntimeParams::for_backend(&crate::runtime::Backend::Sim).unwrap_or_default(),
            prediction: Prediction::Off,
            settle_s: 0.5,
            lead_in_s: 0.5,
            corruption: super::corrupt::Corruption::default(),
        }
    }
}

/// Minimum and median (m).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct MarginStats {
    /// Smallest margin (m, positive inside).
    pub min: f64,
    /// Median margin (m).
    pub median: f64,
}

/// Delay statistics (s).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct DelayStats {
    /// Mean delay.
    pub mean: f64,
    /// Standard deviation.
    pub sd: f64,
    /// Largest delay.
    pub max: f64,
    /// Lifts without delay.
    pub zero_count: usize,
    /// Human lifts the robot followed (the statistics' sample).
    pub count: usize,
    /// Human lifts the robot did not follow (not in the statistics).
    pub missed: usize,
}

/// One human lift (DS→SS change) and the robot's following of it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HumanLift {
    /// Clip time of the human's change (s).
    pub human_t_s: f64,
    /// The foot the human lifted.
    pub foot: Foot,
    /// When the planner lifted the robot's same foot for this step (s; none: not planned).
    pub robot_lift_t_s: Option<f64>,
    /// When the robot's same foot left the ground for this step (s; none: not followed).
    pub robot_left_ground_t_s: Option<f64>,
    /// `robot_left_ground_t_s − human_t_s`, 0 when earlier (s; none: not followed).
    pub delay_s: Option<f64>,
}

/// Tick timing (µs).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct TickTimeStats {
    /// Median.
    pub median: f64,
    /// 99th percentile.
    pub p99: f64,
}

/// What a simulated run gives (the `mimic simulate --json` object).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct SimulateReport {
    /// The robot fell.
    pub fell: bool,
    /// Times the robot fell (a run that stops at a fall has at most one).
    #[serde(default)]
    pub falls: usize,
    /// Control ticks run.
    pub ticks: usize,
    /// Ticks whose joint targets the balance stage produced.
    #[serde(default)]
    pub balance_ticks: usize,
    /// Ticks predict mode spent on the delayed reference because its predictions
    /// contradicted the human's lifts or no primitive explained the motion.
    #[serde(default)]
    pub fallback_ticks: usize,
    /// Of those, the ticks no primitive explained the motion (the recognition fall-back).
    #[serde(default)]
    pub unrecognised_ticks: usize,
    /// Margin of the measured ZMP (the FSR centre of pressure, what the controller sees) to
    /// the support polygon of the soles the FSRs find loaded. Bounded below by the FSRs'
    /// inset from the sole edges (17.5 mm on NAO) whenever one sole carries the weight.
    pub zmp_margin_m: MarginStats,
    /// Margin of the true centre of pressure (simulator contact forces) to the support
    /// polygon of every sole touching the ground (any contact force): never below 0 in
    /// physics (the pressure centre of forces on a sole lies on it), 0 when the support
    /// rotates about a sole edge, i.e. the robot tips.
    #[serde(default)]
    pub cop_margin_m: MarginStats,
    /// Time the robot stood on one sole with the true centre of pressure within
    /// [`TIPPING_MARGIN_M`] of that sole's edge (s): the sole rotating about its edge, i.e.
    /// the robot tipping (a flat sole under an interior pressure centre does not rotate).
    #[serde(default)]
    pub tipping_s: f64,
    /// Ticks whose command broke a joint's position limit or moved it faster than its
    /// velocity limit over the tick (0 when the run's limits were not given).
    #[serde(default)]
    pub joint_limit_breaches: usize,
    /// Largest tilt of the true torso's up axis from the vertical (rad).
    #[serde(default)]
    pub max_torso_tilt_rad: f64,
    /// Human stance changes.
    pub stance_changes: usize,
    /// Robot lift delays after the human's DS→SS changes.
    pub delay_s: DelayStats,
    /// Every human DS→SS change in clip order: when, which foot, the planner's lift of that
    /// step and when the robot's foot left the ground (the sample of `delay_s`).
    #[serde(default)]
    pub lifts: Vec<HumanLift>,
    /// Pipeline compute time per tick (physics excluded).
    pub tick_time_us: TickTimeStats,
}

impl DelayStats {
    /// Statistics of the delays of the followed lifts, `missed` not followed.
    pub fn of(delays: &[f64], missed: usize) -> Self {
        let n = delays.len() as f64;
        let mean = if n > 0.0 {
            delays.iter().sum::<f64>() / n
        } else {
            0.0
        };
        let sd = if n > 1.0 {
            (delays.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        } else {
            0.0
        };
        DelayStats {
            mean,
            sd,
            max: delays.iter().copied().fold(0.0, f64::max),
            zero_count: delays.iter().filter(|d| **d <= 1e-9).count(),
            count: delays.len(),
            missed,
        }
    }
}

fn median_of(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v.get(n / 2).copied().unwrap_or(0.0)
    } else {
        0.5 * (v.get(n / 2 - 1).copied().unwrap_or(0.0) + v.get(n / 2).copied().unwrap_or(0.0))
    }
}

/// Figures of several runs taken together (the balance table's pooled row).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct PooledFigures {
    /// Runs.
    pub runs: usize,
    /// Runs in which the robot fell.
    pub falls: usize,
    /// Human lifts the robot followed.
    pub followed: usize,
    /// Of those, without delay.
    pub without_delay: usize,
    /// Human lifts not followed.
    pub missed: usize,
    /// Mean delay of the followed lifts (s).
    pub mean_delay_s: f64,
    /// Smallest true centre-of-pressure margin over the runs (m).
    pub cop_margin_min_m: f64,
    /// Largest torso tilt over the runs (rad).
    pub max_torso_tilt_rad: f64,
    /// Time spent tipping over the runs (s): [`SimulateReport::tipping_s`].
    #[serde(default)]
    pub tipping_s: f64,
    /// Ticks that broke a joint limit over the runs.
    #[serde(default)]
    pub joint_limit_breaches: usize,
    /// Share of the ticks predict mode spent on the delayed reference (its predictions set
    /// aside as wrong, or because no primitive explained the motion).
    #[serde(default)]
    pub fallback_share: f64,
    /// Share of the ticks no primitive explained the motion (the recognition fall-back).
    #[serde(default)]
    pub unrecognised_share: f64,
}

impl PooledFigures {
    /// The runs `reports` pooled.
    pub fn of<'a>(reports: impl IntoIterator<Item = &'a SimulateReport>) -> Self {
        let mut p = PooledFigures {
            cop_margin_min_m: f64::INFINITY,
            ..PooledFigures::default()
        };
        let mut delay_sum = 0.0;
        let (mut ticks, mut fallback, mut unrecognised) = (0usize, 0usize, 0usize);
        for r in reports {
            p.runs += 1;
            ticks += r.ticks;
            fallback += r.fallback_ticks;
            unrecognised += r.unrecognised_ticks;
            p.falls += usize::from(r.fell);
            p.followed += r.delay_s.count;
            p.without_delay += r.delay_s.zero_count;
            p.missed += r.delay_s.missed;
            delay_sum += r.delay_s.mean * r.delay_s.count as f64;
            p.cop_margin_min_m = p.cop_margin_min_m.min(r.cop_margin_m.min);
            p.max_torso_tilt_rad = p.max_torso_tilt_rad.max(r.max_torso_tilt_rad);
            p.tipping_s += r.tipping_s;
            p.joint_limit_breaches += r.joint_limit_breaches;
        }
        p.fallback_share = fallback as f64 / ticks.max(1) as f64;
        p.unrecognised_share = unrecognised as f64 / ticks.max(1) as f64;
        p.mean_delay_s = if p.followed > 0 {
            delay_sum / p.followed as f64
        } else {
            0.0
        };
        if !p.cop_margin_min_m.is_finite() {
            p.cop_margin_min_m = 0.0;
        }
        p
    }

    /// Share of the followed lifts without delay.
    pub fn without_delay_share(&self) -> f64 {
        self.without_delay as f64 / self.followed.max(1) as f64
    }
}

/// The modes of the balance table, by the names it reports them under: direct mode (`off`),
/// predict mode with the oracle, predict mode with the HMM predictor.
pub const BALANCE_MODES: [(&str, Prediction); 3] = [
    ("off", Prediction::Off),
    ("oracle", Prediction::Oracle),
    ("hmm", Prediction::Model),
];

/// One row of the balance table: a clip run in one mode.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BalanceRun {
    /// The clip's name.
    pub clip: String,
    /// The mode's name in [`BALANCE_MODES`].
    pub mode: String,
    /// The run's figures.
    pub report: SimulateReport,
}

/// The balance table (`mimic eval balance`): every clip in each of [`BALANCE_MODES`], a row
/// per clip and mode, and each mode's runs pooled (by mode name).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BalanceTable {
    /// The rows, clip by clip, each clip in the order of [`BALANCE_MODES`].
    pub runs: Vec<BalanceRun>,
    /// Each mode's runs taken together.
    pub pooled: std::collections::BTreeMap<String, PooledFigures>,
}

/// A run of the balance table failed.
#[derive(Debug, thiserror::Error)]
#[error("simulating {clip} ({mode})")]
pub struct BalanceRunError {
    /// The clip's name.
    pub clip: String,
    /// The mode's name.
    pub mode: &'static str,
    /// What failed.
    #[source]
    pub source: SimulateError,
}

/// Runs every clip of `clips` (`(name, clip)`) in each of [`BALANCE_MODES`] with `base`'s
/// options, the HMM runs predicting with `primitives`; `on_run` sees each row when it is done.
pub fn balance_table(
    model: &RobotModel,
    clips: &[(String, HumanClip)],
    base: &SimulateOptions,
    primitives: &PrimitiveDatabase,
    on_run: &mut dyn FnMut(&BalanceRun),
) -> Result<BalanceTable, BalanceRunError> {
    let mut runs = Vec::with_capacity(clips.len() * BALANCE_MODES.len());
    for (name, clip) in clips {
        for (mode, prediction) in BALANCE_MODES {
            let options = SimulateOptions {
                prediction,
                ..base.clone()
            };
            let db = (prediction == Prediction::Model).then(|| primitives.clone());
            let report = simulate_observed(model, clip, &options, db, None).map_err(|source| {
                BalanceRunError {
                    clip: name.clone(),
                    mode,
                    source,
                }
            })?;
            let run = BalanceRun {
                clip: name.clone(),
                mode: mode.to_owned(),
                report,
            };
            on_run(&run);
            runs.push(run);
        }
    }
    let pooled = BALANCE_MODES
        .iter()
        .map(|(mode, _)| {
            let of_mode = runs.iter().filter(|r| r.mode == *mode).map(|r| &r.report);
            ((*mode).to_owned(), PooledFigures::of(of_mode))
        })
        .collect();
    Ok(BalanceTable { runs, pooled })
}

/// The observer of a simulated run: collects the figures of [`SimulateReport`] from the
/// pipeline's outputs and the simulator's ground truth, and stops the run when the robot has
/// fallen.
pub struct SimFigures {
    human_changes: Vec<(f64, Stance, Stance)>,
    /// The human's stance changes come from the pipeline's causal stance estimate, tick by
    /// tick (a live stream: no clip to take them from), filtered as the planner accepts them.
    observed_changes: Option<HumanStanceFilter>,
    /// The planner's `min_human_phase_s`.
    min_human_phase_s: f64,
    sole: SoleGeometry,
    sole_from_ankle: Iso3,
    t0_s: Option<f64>,
    dt_s: f64,
    margins: Vec<f64>,
    cop_margins: Vec<f64>,
    planned_lifts: Vec<LiftEvent>,
    left_ground: [Vec<f64>; 2],
    airborne_prev: [bool; 2],
    max_tilt_rad: f64,
    limits: Option<crate::robot::safety::JointLimits>,
    last_command: Option<crate::robot::JointArray>,
    limit_breaches: usize,
    tipping_ticks: usize,
    fallback_ticks: usize,
    unrecognised_ticks: usize,
    balance_ticks: usize,
    ticks: usize,
    fell: bool,
    falls: usize,
    was_fallen: bool,
    stop: Option<Arc<AtomicBool>>,
}

impl SimFigures {
    /// Figures for a clip whose stance changes are `human_changes` (times from the run's
    /// start), with the run's parameters and control period `dt_s`; `stop`, when
    /// given, is set when the robot falls (else the falls are counted and the run goes on).
    pub fn new(
        human_changes: Vec<(f64, Stance, Stance)>,
        params: &RuntimeParams,
        dt_s: f64,
        stop: Option<Arc<AtomicBool>>,
    ) -> Self {
        Self {
            human_changes,
            observed_changes: None,
            min_human_phase_s: params.balance.planner.min_human_phase_s,
            sole: params.balance.sole,
            // The sole frame lies `sole_z_in_foot_m` (negative) below the ankle, unrotated.
            sole_from_ankle: Iso3::translation(0.0, 0.0, -params.balance.sole.sole_z_in_foot_m),
            t0_s: None,
            dt_s,
            margins: Vec::with_capacity(4096),
            cop_margins: Vec::with_capacity(4096),
            planned_lifts: Vec::with_capacity(256),
            left_ground: [Vec::with_capacity(256), Vec::with_capacity(256)],
            airborne_prev: [false, false],
            max_tilt_rad: 0.0,
            limits: None,
            last_command: None,
            limit_breaches: 0,
            tipping_ticks: 0,
            fallback_ticks: 0,
            unrecognised_ticks: 0,
            balance_ticks: 0,
            ticks: 0,
            fell: false,
            falls: 0,
            was_fallen: false,
            stop,
        }
    }

    /// Reserves the per-tick samples of a run of `duration_s`, so that observing it does not
    /// allocate in the loop.
    pub fn reserving_for(mut self, duration_s: f64) -> Self {
        let ticks = (duration_s.max(0.0) / self.dt_s.max(1e-4)).ceil() as usize + 2;
        self.margins.reserve(ticks);
        self.cop_margins.reserve(ticks);
        // A walk changes stance about four times a second; room for ten.
        let changes = (duration_s.max(0.0) * 10.0).ceil() as usize + 16;
        self.planned_lifts.reserve(changes);
        for v in &mut self.left_ground {
            v.reserve(changes);
        }
        if self.observed_changes.is_some() {
            self.human_changes.reserve(changes);
        }
        self
    }

    /// Takes the human's stance changes from the pipeline's causal stance estimate as the
    /// run goes (a live stream has no clip to take them from; call before
    /// [`Self::reserving_for`]). They are the estimate's, so a delay counts from when the
    /// pipeline saw the change, not from the human's true lift.
    pub fn observing_human_stance(mut self) -> Self {
        self.observed_changes = Some(HumanStanceFilter::default());
        self
    }

    /// Counts the ticks whose command breaks `limits` (position, or velocity over the tick).
    pub fn with_limits(mut self, limits: crate::robot::safety::JointLimits) -> Self {
        self.limits = Some(limits);
        self
    }

    /// Whether `command` breaks the position limits, or the velocity limits over the tick
    /// since the last command.
    fn breaks_limits(&self, command: &crate::robot::JointArray) -> bool {
        let Some(l) = self.limits.as_ref() else {
            return false;
        };
        let velocity = self.last_command.is_some_and(|prev| {
            command.iter().zip(&prev).enumerate().any(|(j, (q, p))| {
                (q - p).abs() > l.max_velocity_radps[j] * self.dt_s * (1.0 + 1e-6) + 1e-9
            })
        });
        !l.contains(command) || velocity
    }

    fn run_time_s(&mut self, output: &TickOutput) -> f64 {
        output.time_s - *self.t0_s.get_or_insert(output.time_s)
    }

    /// The report, with the pipeline's compute time per tick (µs).
    pub fn report(mut self, tick_time_us: TickTimeStats) -> SimulateReport {
        let lifts = self.match_lifts();
        let delays: Vec<f64> = lifts.iter().filter_map(|l| l.delay_s).collect();
        let delay_s = DelayStats::of(&delays, lifts.len() - delays.len());
        let stats = |v: &mut Vec<f64>| {
            let min = v.iter().copied().fold(f64::INFINITY, f64::min);
            if min.is_finite() {
                MarginStats {
                    min,
                    median: median_of(v),
                }
            } else {
                MarginStats::default()
            }
        };
        SimulateReport {
            fell: self.fell,
            falls: self.falls,
            ticks: self.ticks,
            balance_ticks: self.balance_ticks,
            fallback_ticks: self.fallback_ticks,
            unrecognised_ticks: self.unrecognised_ticks,
            zmp_margin_m: stats(&mut self.margins),
            cop_margin_m: stats(&mut self.cop_margins),
            joint_limit_breaches: self.limit_breaches,
            tipping_s: self.tipping_ticks as f64 * self.dt_s,
            max_torso_tilt_rad: self.max_tilt_rad,
            stance_changes: self.human_changes.len(),
            delay_s,
            lifts,
            tick_time_us,
        }
    }

    /// Each human DS→SS change to the planner's lift of that step, timed by when the robot's
    /// foot really left the ground (its sole's contact force vanished) at or after the lift
    /// command; 0 when earlier than the human.
    fn match_lifts(&self) -> Vec<HumanLift> {
        let mut lifts = Vec::new();
        for &(tc, from, to) in &self.human_changes {
            if from != Stance::DS {
                continue;
            }
            let Some(sw) = swing_foot(to) else { continue };
            let k = sw.index();
            let lift = self
                .planned_lifts
                .iter()
                .filter(|l| l.support == sw.other() && (l.human_t_s - tc).abs() <= HUMAN_MATCH_S)
                .min_by(|a, b| {
                    (a.human_t_s - tc)
                        .abs()
                        .total_cmp(&(b.human_t_s - tc).abs())
                });
            let left = lift.and_then(|l| {
                self.left_ground
                    .get(k)
                    .and_then(|v| v.iter().copied().find(|&t| t >= l.robot_t_s - EPS_TICK_S))
            });
            lifts.push(HumanLift {
                human_t_s: tc,
                foot: sw,
                robot_lift_t_s: lift.map(|l| l.robot_t_s),
                robot_left_ground_t_s: left,
                delay_s: left.map(|t_leave| (t_leave - tc).max(0.0)),
            });
        }
        lifts
    }
}

impl TickObserver for SimFigures {
    fn on_tick(&mut self, _input: &TickInput, output: &TickOutput) -> std::io::Result<()> {
        self.run_time_s(output);
        self.ticks += 1;
        let command = output.command.position_rad;
        if self.breaks_limits(&command) {
            self.limit_breaches += 1;
        }
        self.last_command = Some(command);
        let b = &output.balance;
        if b.active {
            self.balance_ticks += 1;
        }
        self.fallback_ticks += usize::from(b.prediction_fallback);
        self.unrecognised_ticks += usize::from(b.prediction_unrecognised);
        if let Some(m) = b.zmp_margin_m {
            self.margins.push(m);
        }
        if let Some(mut lift) = b.lift {
            if self.observed_changes.is_some() {
                // The balance stage's clock starts with its first mocap frame, which a live
                // stream may send seconds into the run: its times, moved onto the run's (the
                // lift is this tick), meet the observed changes.
                let shift_s = output.time_s - self.t0_s.unwrap_or(output.time_s) - lift.robot_t_s;
                lift.human_t_s += shift_s;
                lift.robot_t_s += shift_s;
            }
            if self.planned_lifts.len() < self.planned_lifts.capacity() {
                self.planned_lifts.push(lift);
            }
        }
        let t = output.time_s - self.t0_s.unwrap_or(output.time_s);
        let min_phase_s = self.min_human_phase_s;
        if let Some(change) = self
            .observed_changes
            .as_mut()
            .and_then(|f| f.update(output.stance, t, min_phase_s))
        {
            if self.human_changes.len() < self.human_changes.capacity() {
                self.human_changes.push(change);
            }
        }
        Ok(())
    }

    fn wants_ground_truth(&self) -> bool {
        true
    }

    fn on_ground_truth(
        &mut self,
        _input: &TickInput,
        output: &TickOutput,
        truth: &GroundTruth,
    ) -> std::io::Result<()> {
        let t = self.run_time_s(output);
        let force = truth.sole_force_n;
        // Every sole that carries any force is part of the support (a foot under the
        // controller's contact threshold still pulls the pressure centre towards it).
        let in_contact = force.map(|f| f > AIRBORNE_FORCE_N);
        // The pressure centre of those same soles (a sole under the threshold, left out of
        // the polygon, is left out of the centre too: with the other sole bouncing off the
        // ground a few newtons of it would pull the centre centimetres outside).
        let cop = crate::robot::pressure_centre(force, truth.sole_cop_in_world, in_contact);
        if let (Some(cop), Some(stance)) = (cop, stance_of(in_contact)) {
            let [l, r] = truth.world_from_sole.map(|w| w * self.sole_from_ankle);
            if let Ok(poly) = SupportPolygon::of_stance(stance, &self.sole, &l, &r) {
                let margin = poly.signed_distance_m(cop);
                self.cop_margins.push(margin);
                if stance != Stance::DS && margin < TIPPING_MARGIN_M {
                    self.tipping_ticks += 1;
                }
            }
        }
        for (k, leave) in self.left_ground.iter_mut().enumerate() {
            let airborne = force.get(k).copied().unwrap_or(0.0) <= AIRBORNE_FORCE_N;
            if airborne && !self.airborne_prev.get(k).copied().unwrap_or(true) {
                leave.push(t + self.dt_s);
            }
        }
        self.airborne_prev = force.map(|f| f <= AIRBORNE_FORCE_N);
        self.max_tilt_rad = self.max_tilt_rad.max(truth.torso_tilt_rad);
        if truth.fallen {
            self.fell = true;
            if let Some(stop) = self.stop.as_ref() {
                stop.store(true, Ordering::Relaxed);
            }
        }
        self.falls += usize::from(truth.fallen && !self.was_fallen);
        self.was_fallen = truth.fallen;
        Ok(())
    }
}

/// Runs `clip` through the runtime loop on a fresh simulated NAO V5 (direct mode or the
/// oracle: no primitive database needed).
///
/// # Errors
/// [`SimulateError`] for an unusable clip or failing components.
pub fn simulate(
    clip: &HumanClip,
    options: &SimulateOptions,
) -> Result<SimulateReport, SimulateError> {
    let model = RobotModel::nao_v50()?;
    simulate_observed(&model, clip, options, None, None)
}

/// The pipeline [`simulate_observed`] runs for `options`: the NAO mapping on `model`, the
/// mode and prediction source of `options.prediction`, and `primitives` when that source is
/// the HMM (the control-tick benchmark replays a simulated walk through the same one).
///
/// # Errors
/// [`SimulateError::NoPredictor`] for `Prediction::Model` without a database; mapping and
/// pipeline errors.
pub fn simulation_pipeline(
    model: &RobotModel,
    options: &SimulateOptions,
    primitives: Option<PrimitiveDatabase>,
) -> Result<Pipeline, SimulateError> {
    if options.prediction == Prediction::Model && primitives.is_none() {
        return Err(SimulateError::NoPredictor);
    }
    let (mode, source) = options.prediction.mode();
    let mut params = options.params;
    params.prediction = source;
    params.mode = Some(mode);
    let primitives = if options.prediction == Prediction::Model {
        primitives
    } else {
        None
    };
    let mapping = MappingFile::nao()?.resolve(model)?;
    Ok(Pipeline::with_primitives(
        model.clone(),
        mapping,
        params,
        mode,
        primitives,
    )?)
}

/// [`simulate`] with a NAO model (LoLA joint names), the primitive database of
/// [`Prediction::Model`], and an extra observer that sees every tick (the rerun logger of
/// `mimic simulate --rrd`, diagnostics).
///
/// # Errors
/// As [`simulate`]; [`SimulateError::NoPredictor`] for `Prediction::Model` without a
/// database.
pub fn simulate_observed(
    model: &RobotModel,
    clip: &HumanClip,
    options: &SimulateOptions,
    primitives: Option<PrimitiveDatabase>,
    observer: Option<&mut dyn TickObserver>,
) -> Result<SimulateReport, SimulateError> {
    if options.prediction == Prediction::Model && primitives.is_none() {
        return Err(SimulateError::NoPredictor);
    }
    if !clip.frames.iter().any(|f| {
        f.position(Segment::Pelvis).is_some()
            && f.foot(Side::Left).is_some()
            && f.foot(Side::Right).is_some()
    }) {
        return Err(SimulateError::EmptyClip {
            source_name: clip.meta.source.clone(),
        });
    }
    let clip = if options.lead_in_s > 0.0 {
        clip.with_held_start(options.lead_in_s)
    } else {
        clip.clone()
    };
    let mut pipeline = simulation_pipeline(model, options, primitives)?;
    let params = *pipeline.params();
    let mut sim = SimulatedNao::new(model, options.sim.clone(), &nao_stand_pose())?;
    let duration_s = clip.duration_s() + options.settle_s;
    let mut source = ClipSource::with_stance_params(clip, &params.stance)
        .with_corrupted_oracle(&options.corruption)
        .holding_end();
    let stop = Arc::new(AtomicBool::new(false));
    let mut figures = SimFigures::new(
        source.stance_changes().to_vec(),
        &params,
        options.sim.control_dt_s,
        Some(Arc::clone(&stop)),
    )
    .with_limits(pipeline.safety().config().limits.clone())
    .reserving_for(duration_s);
    let loop_options = LoopOptions {
        duration_s: Some(duration_s),
        stop_at_source_end: false,
        pace_to_wall_clock: false,
        stop: Some(stop),
        reconnect_s: None,
    };
    let mut none = NoObserver;
    let mut both = BothObservers {
        first: &mut figures,
        second: observer.unwrap_or(&mut none),
    };
    let report = run_loop(
        &mut pipeline,
        &mut sim,
        &mut source,
        None,
        &mut both,
        &loop_options,
    )?;
    Ok(figures.report(TickTimeStats {
        median: report.timing.median_s * 1e6,
        p99: report.timing.p99_s * 1e6,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Ticks of a human who lifts the right foot at 1.0 s (left support until 2.0 s), the
    /// planner lifting the robot's at 1.05 s, on a balance clock that started at 0.4 s.
    fn one_step(figures: &mut SimFigures) {
        let input = TickInput::empty();
        let mut out = TickOutput::empty();
        for k in 0..300u32 {
            out.tick = u64::from(k);
            out.time_s = f64::from(k) * 0.01;
            out.stance = if (100..200).contains(&k) {
                Stance::LS
            } else {
                Stance::DS
            };
            // The balance stage's clock started 0.4 s into the run (its first mocap frame).
            out.balance.lift = (k == 105).then_some(LiftEvent {
                support: Foot::Left,
                human_t_s: 1.0 - 0.4,
                robot_t_s: 1.05 - 0.4,
                delay_s: 0.05,
                predicted: false,
            });
            figures.on_tick(&input, &out).unwrap();
        }
    }

    /// A live stream has no clip to take the human's stance changes from: the figures take
    /// them from the pipeline's causal stance, and the robot's lift of that step is matched.
    /// (`mimic run` from a live stream reported 0 human lifts.)
    #[test]
    fn a_live_run_counts_the_lifts_the_pipeline_saw() {
        let params = RuntimeParams::default();
        let mut live = SimFigures::new(Vec::new(), &params, 0.01, None)
            .observing_human_stance()
            .reserving_for(3.0);
        one_step(&mut live);
        let r = live.report(TickTimeStats::default());
        assert_eq!(r.stance_changes, 2, "DS -> LS and LS -> DS");
        assert_eq!(r.lifts.len(), 1);
        let lift = &r.lifts[0];
        assert_eq!(lift.foot, Foot::Right);
        assert!((lift.human_t_s - 1.0).abs() < 1e-9, "{lift:?}");
        let robot = lift.robot_lift_t_s.expect("the robot's lift matched");
        assert!((robot - 1.05).abs() < 1e-9, "{lift:?}");
        // A single support shorter than the planner's `min_human_phase_s` is a flicker of
        // the estimate, not a step (`mimic run` from a live stream counted them as lifts the
        // robot had missed).
        let mut flicker = SimFigures::new(Vec::new(), &params, 0.01, None)
            .observing_human_stance()
            .reserving_for(3.0);
        let input = TickInput::empty();
        let mut out = TickOutput::empty();
        let short_ticks = (params.balance.planner.min_human_phase_s / 0.01).floor() as u32 - 1;
        for k in 0..300u32 {
            out.time_s = f64::from(k) * 0.01;
            out.stance = if (100..100 + short_ticks).contains(&k) {
                Stance::RS
            } else {
                Stance::DS
            };
            flicker.on_tick(&input, &out).unwrap();
        }
        let r = flicker.report(TickTimeStats::default());
        assert_eq!(
            (r.stance_changes, r.lifts.len()),
            (0, 0),
            "{short_ticks} ticks"
        );
        // Without a clip and without observing: nothing to count.
        let mut blind = SimFigures::new(Vec::new(), &params, 0.01, None).reserving_for(3.0);
        one_step(&mut blind);
        let r = blind.report(TickTimeStats::default());
        assert_eq!((r.stance_changes, r.lifts.len()), (0, 0));
    }
}
