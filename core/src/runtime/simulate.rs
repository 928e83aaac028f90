//! The full imitation pipeline closed on the simulated NAO: human clip → stance estimation →
//! stance-phase planner → CoM-ZMP feedback (simulated FSRs and IMU) → PSEM whole-body
//! controller → [`SimulatedNao`] (issue 5 items 5 and 6, `mimic simulate`).
//!
//! The controller and its human → robot motion mapping are
//! [`super::imitation::ImitationController`]; this file owns the simulated robot, the
//! prediction source and the figures.
//!
//! Prediction: [`Prediction::Off`] (switch 3: the robot lifts a preview length after the human)
//! or [`Prediction::Oracle`], the clip's own future stance changes (an upper bound for a
//! predictor) fed to the planner within its preview horizon.
//!
//! Figures ([`SimulateReport`]): fall; ticks; the margin of the measured ZMP (FSR centre of
//! pressure) to the measured support polygon, as the issue asks, and, from the simulator's
//! ground truth, the margin of the true centre of pressure (contact forces; the FSR estimate
//! can never leave the hull of the FSRs) to the support polygon of the soles really in
//! contact (carrying more than `contact_fraction` of the weight); the number of human stance
//! changes; for every human DS→SS change, the delay of the
//! robot's own foot leaving the ground (its sole's contact force vanishing after the
//! planner's lift of that step) after the human's change, 0 when earlier, or a miss when the
//! robot never made that step (statistics in [`DelayStats`], each lift in
//! [`SimulateReport::lifts`] with the planner's lift time); the controller time per tick
//! (stance estimation to command, physics excluded).
//!
//! [`simulate_observed`] also hands every tick ([`SimTick`]) to an observer (the rerun
//! logger of `mimic simulate --rrd`, in `session`).

use std::time::Instant;

use super::imitation::{ImitationController, ImitationError, ImitationParams, ImitationTelemetry};
use crate::balance::planner::{LiftEvent, StanceChange};
use crate::balance::support::SupportPolygon;
use crate::balance::{swing_foot, Foot, Stance};
use crate::kinematics::{KinematicsError, RobotModel};
use crate::mocap::skeleton::{HumanClip, HumanFrame, Segment, Side};
use crate::mocap::stance::estimate_clip;
use crate::primitives::Predictor;
use crate::robot::{RobotCommand, RobotError, RobotInterface, RobotState};
use crate::sim::{nao_stand_pose, SimConfig, SimError, SimulatedNao};
use crate::spatial::Iso3;

/// Errors of the pipeline.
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
    /// The controller.
    #[error(transparent)]
    Imitation(#[from] ImitationError),
    /// `Prediction::Model` without a predictor.
    #[error("prediction from a model was asked for but no predictor was given")]
    NoPredictor,
    /// Kinematics.
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
    /// The tick observer failed.
    #[error("tick observer failed at tick {tick}: {message}")]
    Observer {
        /// Tick index.
        tick: u64,
        /// Its message.
        message: String,
    },
}

/// A sole carrying at most this is off the ground (N).
const AIRBORNE_FORCE_N: f64 = 0.5;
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

/// One simulated tick, as [`simulate_observed`]'s observer sees it (after the command was
/// sent; `robot` is the state the controller read this tick).
pub struct SimTick<'a> {
    /// Tick index.
    pub tick: u64,
    /// Clip and controller time (s).
    pub t_s: f64,
    /// The human frame imitated.
    pub frame: &'a HumanFrame,
    /// The command sent.
    pub command: &'a RobotCommand,
    /// The robot state read this tick (joints, FSRs, IMU).
    pub robot: &'a RobotState,
    /// The controller's telemetry.
    pub telemetry: &'a ImitationTelemetry,
    /// The predicted stance changes handed to the planner (prediction on or oracle).
    pub predicted: &'a [StanceChange],
    /// The simulated robot (ground truth).
    pub sim: &'a SimulatedNao,
}

/// The per-tick observer of [`simulate_observed`].
pub type SimObserver<'o> = dyn FnMut(&SimTick<'_>) -> Result<(), String> + 'o;

/// Where the planner's predicted stance changes come from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Prediction {
    /// No prediction (switch 3).
    Off,
    /// The clip's own future stance changes within the preview horizon (perfect predictor).
    Oracle,
    /// The HMM primitive predictor given to [`simulate_with_predictor`] (switch 2).
    Model,
}

/// Pipeline options.
#[derive(Debug, Clone)]
pub struct SimulateOptions {
    /// Simulator.
    pub sim: SimConfig,
    /// The controller (balance, whole body, stance estimator, contact threshold).
    pub control: ImitationParams,
    /// Prediction source.
    pub prediction: Prediction,
    /// Extra simulated time after the clip (s), to see the robot settle.
    pub settle_s: f64,
    /// The clip's first frame is held this long before it plays (s; default 0.5 s; 0: the
    /// recording as it is), as [`HumanClip::with_held_start`]: the human stands in the first
    /// pose before the recording begins, as in a live session where robot and human stand
    /// before they walk. CMU walks lift the first foot 70-100 ms into the recording, while
    /// the robot needs about 0.2 s to move its ZMP over a foot: without a lead-in no
    /// predictor can follow that first step in time (with the oracle every CMU 07 walk's
    /// first lift is 0.12-0.15 s late, and 07_05 falls a gait cycle behind for the rest of
    /// the clip). Times in the report (ticks, delays) are on the clock that includes it.
    pub lead_in_s: f64,
    /// Called with each tick's telemetry and the simulated robot (its ground truth), after
    /// the command was sent (diagnostics, logging).
    pub trace: Option<fn(&super::imitation::ImitationTelemetry, &SimulatedNao)>,
}

impl Default for SimulateOptions {
    fn default() -> Self {
        Self {
            sim: SimConfig::default(),
            control: ImitationParams::default(),
            prediction: Prediction::Off,
            settle_s: 0.5,
            lead_in_s: 0.5,
            trace: None,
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
    /// Control ticks run.
    pub ticks: usize,
    /// Margin of the measured ZMP (the FSR centre of pressure, what the controller sees) to
    /// the support polygon of the soles the FSRs find loaded. Bounded below by the FSRs'
    /// inset from the sole edges (17.5 mm on NAO) whenever one sole carries the weight.
    pub zmp_margin_m: MarginStats,
    /// Margin of the true centre of pressure (simulator contact forces) to the support
    /// polygon of the soles really in contact: 0 whenever a sole rocks on an edge.
    #[serde(default)]
    pub cop_margin_m: MarginStats,
    /// Human stance changes.
    pub stance_changes: usize,
    /// Robot lift delays after the human's DS→SS changes.
    pub delay_s: DelayStats,
    /// Every human DS→SS change in clip order: when, which foot, the planner's lift of that
    /// step and when the robot's foot left the ground (the sample of `delay_s`).
    #[serde(default)]
    pub lifts: Vec<HumanLift>,
    /// Controller time per tick.
    pub tick_time_us: TickTimeStats,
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

fn percentile_of(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let k = ((v.len() - 1) as f64 * p).round() as usize;
    v.get(k).copied().unwrap_or(0.0)
}

/// Runs `clip` through the pipeline on a fresh simulated NAO V5.
///
/// # Errors
/// [`SimulateError`] for an unusable clip or failing components.
pub fn simulate(
    clip: &HumanClip,
    options: &SimulateOptions,
) -> Result<SimulateReport, SimulateError> {
    let model = RobotModel::nao_v50()?;
    simulate_with_model(&model, clip, options)
}

/// [`simulate`] with a given NAO model (LoLA joint names).
///
/// # Errors
/// As [`simulate`].
pub fn simulate_with_model(
    model: &RobotModel,
    clip: &HumanClip,
    options: &SimulateOptions,
) -> Result<SimulateReport, SimulateError> {
    simulate_with_predictor(model, clip, options, None)
}

/// [`simulate_with_model`] with the HMM predictor used when `options.prediction` is
/// [`Prediction::Model`] (it must run at the control rate, `1 / control_dt_s`; its DS→SS
/// predictions within the preview horizon drive the planner).
///
/// # Errors
/// As [`simulate`]; [`SimulateError::NoPredictor`] for `Prediction::Model` without one.
pub fn simulate_with_predictor(
    model: &RobotModel,
    clip: &HumanClip,
    options: &SimulateOptions,
    predictor: Option<&mut Predictor>,
) -> Result<SimulateReport, SimulateError> {
    simulate_observed(model, clip, options, predictor, None)
}

/// [`simulate_with_predictor`], handing every tick to `observer` (which may stop the run
/// with an error).
///
/// # Errors
/// As [`simulate_with_predictor`]; [`SimulateError::Observer`] when the observer fails.
pub fn simulate_observed(
    model: &RobotModel,
    clip: &HumanClip,
    options: &SimulateOptions,
    mut predictor: Option<&mut Predictor>,
    mut observer: Option<&mut SimObserver<'_>>,
) -> Result<SimulateReport, SimulateError> {
    if options.prediction == Prediction::Model && predictor.is_none() {
        return Err(SimulateError::NoPredictor);
    }
    let held;
    let clip = if options.lead_in_s > 0.0 {
        held = clip.with_held_start(options.lead_in_s);
        &held
    } else {
        clip
    };
    let dt = options.sim.control_dt_s;
    let stand = nao_stand_pose();
    let mut sim = SimulatedNao::new(model, options.sim.clone(), &stand)?;
    let l_ankle = model.frame_id("l_ankle")?;
    let world_from_left = sim
        .world()
        .world_from_frame(l_ankle)
        .ok_or(SimError::MissingFrame {
            frame: "l_ankle".to_string(),
        })?;
    let mut control = ImitationParams {
        dt_s: dt,
        ..options.control
    };
    // Switch 3 delays the robot's reference by the preview length; with a prediction the
    // robot runs in step with the human.
    control.balance.planner.delayed_reference = options.prediction == Prediction::Off;
    let mut controller = ImitationController::new(model, &control, &stand, &world_from_left)?;
    let first = clip
        .frames
        .iter()
        .find(|f| {
            f.position(Segment::Pelvis).is_some()
                && f.foot(Side::Left).is_some()
                && f.foot(Side::Right).is_some()
        })
        .ok_or_else(|| SimulateError::EmptyClip {
            source_name: clip.meta.source.clone(),
        })?;
    let track = estimate_clip(clip, &control.stance);
    let human_changes: Vec<(f64, Stance, Stance)> = track
        .changes
        .iter()
        .map(|c| (c.t_s, c.from, c.to))
        .collect();
    let mut oracle: Vec<StanceChange> = Vec::with_capacity(64);

    let duration = clip.duration_s() + options.settle_s;
    let ticks_total = (duration / dt).floor() as usize;
    let mut margins: Vec<f64> = Vec::with_capacity(ticks_total);
    let mut cop_margins: Vec<f64> = Vec::with_capacity(ticks_total);
    let mut tick_us: Vec<f64> = Vec::with_capacity(ticks_total);
    let mut planned_lifts: Vec<LiftEvent> = Vec::with_capacity(256);
    let mut left_ground: [Vec<f64>; 2] = [Vec::with_capacity(256), Vec::with_capacity(256)];
    let mut airborne_prev = [false, false];
    let weight_n = model.total_mass_kg() * crate::robot::STANDARD_GRAVITY_MPS2;
    // The sole frame lies `sole_z_in_foot_m` (negative) below the ankle, unrotated.
    let sole_from_ankle = Iso3::translation(0.0, 0.0, -control.balance.sole.sole_z_in_foot_m);
    let mut fell = false;
    let mut ticks = 0usize;
    let mut last_frame = first.clone();
    let preview_s = control.balance.preview.preview_s;
    for tick in 0..ticks_total {
        let t = tick as f64 * dt;
        let state = sim.wait_for_state()?;
        let started = Instant::now();
        let frame = clip
            .sample(t.min(clip.duration_s()))
            .unwrap_or_else(|| last_frame.clone());
        oracle.clear();
        if let (Prediction::Model, Some(p)) = (options.prediction, predictor.as_deref_mut()) {
            if let Ok(pred) = p.step(&frame) {
                // Lifts and touchdowns: the planner plans the lift after a predicted
                // touchdown, and the timed swing lands at it.
                for c in &pred.changes {
                    if c.from != c.to
                        && c.t_s > t
                        && c.t_s <= t + preview_s
                        && oracle.len() < oracle.capacity()
                    {
                        oracle.push(StanceChange {
                            t_s: c.t_s,
                            stance: c.to,
                        });
                    }
                }
            }
        }
        if options.prediction == Prediction::Oracle {
            for &(tc, _, to) in &human_changes {
                if tc > t && tc <= t + preview_s && oracle.len() < oracle.capacity() {
                    oracle.push(StanceChange {
                        t_s: tc,
                        stance: to,
                    });
                }
            }
        }
        let command = *controller.tick(model, t, &frame, &oracle, state)?;
        tick_us.push(started.elapsed().as_secs_f64() * 1e6);
        let tel = controller.telemetry();
        if let Some(m) = tel.zmp_margin_m {
            margins.push(m);
        }
        if let Some(lift) = tel.lift {
            if planned_lifts.len() < planned_lifts.capacity() {
                planned_lifts.push(lift);
            }
        }
        sim.send_command(&command)?;
        // Ground truth after the physics ran this command's period: the true centre of
        // pressure against the soles in contact, and when a lifted foot left the ground.
        let force = sim.sole_force_n();
        let in_contact = force.map(|f| f > control.contact_fraction * weight_n);
        if let (Some(cop), Some(stance)) = (sim.cop_in_world(), stance_of(in_contact)) {
            let [l, r] = sim.world_from_sole().map(|w| w * sole_from_ankle);
            if let Ok(poly) = SupportPolygon::of_stance(stance, &control.balance.sole, &l, &r) {
                cop_margins.push(poly.signed_distance_m(cop));
            }
        }
        for (k, leave) in left_ground.iter_mut().enumerate() {
            let airborne = force.get(k).copied().unwrap_or(0.0) <= AIRBORNE_FORCE_N;
            if airborne && !airborne_prev.get(k).copied().unwrap_or(true) {
                leave.push(t + dt);
            }
        }
        airborne_prev = force.map(|f| f <= AIRBORNE_FORCE_N);
        if let Some(trace) = options.trace {
            trace(controller.telemetry(), &sim);
        }
        if let Some(obs) = observer.as_deref_mut() {
            let view = SimTick {
                tick: tick as u64,
                t_s: t,
                frame: &frame,
                command: &command,
                robot: sim.state(),
                telemetry: controller.telemetry(),
                predicted: &oracle,
                sim: &sim,
            };
            obs(&view).map_err(|message| SimulateError::Observer {
                tick: tick as u64,
                message,
            })?;
        }
        ticks += 1;
        last_frame = frame;
        if sim.has_fallen() {
            fell = true;
            break;
        }
    }

    // Delays: each human DS→SS change to the planner's lift of that step, timed by when the
    // robot's foot really left the ground (its sole's contact force vanished) at or after
    // the lift command; 0 when earlier than the human.
    let mut lifts = Vec::new();
    for &(tc, from, to) in &human_changes {
        if from != Stance::DS {
            continue;
        }
        let Some(sw) = swing_foot(to) else { continue };
        let k = sw.index();
        let lift = planned_lifts
            .iter()
            .filter(|l| l.support == sw.other() && (l.human_t_s - tc).abs() <= HUMAN_MATCH_S)
            .min_by(|a, b| {
                (a.human_t_s - tc)
                    .abs()
                    .total_cmp(&(b.human_t_s - tc).abs())
            });
        let left = lift.and_then(|l| {
            left_ground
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
    let delays: Vec<f64> = lifts.iter().filter_map(|l| l.delay_s).collect();
    let missed = lifts.len() - delays.len();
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
    let delay_s = DelayStats {
        mean,
        sd,
        max: delays.iter().copied().fold(0.0, f64::max),
        zero_count: delays.iter().filter(|d| **d <= 1e-9).count(),
        count: delays.len(),
        missed,
    };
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
    let zmp_margin_m = stats(&mut margins);
    let cop_margin_m = stats(&mut cop_margins);
    Ok(SimulateReport {
        fell,
        ticks,
        zmp_margin_m,
        cop_margin_m,
        stance_changes: human_changes.len(),
        delay_s,
        lifts,
        tick_time_us: TickTimeStats {
            median: median_of(&mut tick_us.clone()),
            p99: percentile_of(&mut tick_us, 0.99),
        },
    })
}
