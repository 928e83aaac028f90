//! The full imitation pipeline closed on the simulated NAO: human clip → stance estimation →
//! stance-phase planner → CoM-ZMP feedback (simulated FSRs and IMU) → PSEM whole-body
//! controller → [`SimulatedNao`] (issue 5 items 5 and 6, `mimic simulate`).
//!
//! Motion mapping used here (a plain, documented one; the retargeting module may replace it):
//! * the human is scaled by `k = robot pelvis height / human pelvis height` (first frame);
//! * horizontal quantities are mapped *relative to the feet*: the CoM target is the robot's
//!   feet midpoint plus `k` times the human pelvis offset from the human feet midpoint, rotated
//!   by the human's initial heading; its height is the robot's initial CoM height plus `k`
//!   times the pelvis height change (squats);
//! * the swing-foot target is the robot support ankle plus `k` times the human swing foot
//!   offset from the human support foot (heights: `k` times the lift above the ground), with the
//!   human foot's relative yaw; the whole-body controller then limits it to NAO's steps;
//! * the upper body holds the stand pose (arm mapping is not part of this pipeline).
//!
//! Prediction: [`Prediction::Off`] (switch 3: the robot lifts a preview length after the human)
//! or [`Prediction::Oracle`], the clip's own future stance changes (an upper bound for a
//! predictor) fed to the planner within its preview horizon.
//!
//! Figures ([`SimulateReport`]): fall, ticks, the measured ZMP's (FSR centre of pressure) margin
//! to the robot's measured support polygon (feet carrying more than `contact_fraction` of the
//! weight), the number of human stance changes, the delays of the robot's own foot lifts (from
//! the FSRs) after the human's DS→SS changes (0 when earlier), and the controller time per tick
//! (stance estimation to command, physics excluded).

use std::time::Instant;

use super::{nao_stand_pose, SimConfig, SimError, SimulatedNao};
use crate::balance::feedback::{ComZmpFeedback, FeedbackError, FeedbackInput};
use crate::balance::planner::{PlannerError, PlannerInput, StanceChange, StancePlanner};
use crate::balance::support::SupportPolygon;
use crate::balance::wholebody::{
    WholeBodyController, WholeBodyError, WholeBodyInput, WholeBodyParams,
};
use crate::balance::{support_foot, swing_foot, BalanceParams, Foot, Stance};
use crate::kinematics::{JointVec, KinematicsError, RobotModel};
use crate::mocap::skeleton::{HumanClip, HumanFrame, Segment, Side};
use crate::mocap::stance::{estimate_clip, StanceEstimator, StanceParams};
use crate::robot::{
    RobotCommand, RobotError, RobotInterface, LOLA_JOINT_NAMES, STANDARD_GRAVITY_MPS2,
};
use crate::spatial::{heading_rad, Iso3, Quat, Vec2, Vec3};
use nalgebra as na;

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
    /// Planner.
    #[error(transparent)]
    Planner(#[from] PlannerError),
    /// Feedback.
    #[error(transparent)]
    Feedback(#[from] FeedbackError),
    /// Whole body.
    #[error(transparent)]
    WholeBody(#[from] WholeBodyError),
    /// Kinematics.
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
}

/// Where the planner's predicted stance changes come from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Prediction {
    /// No prediction (switch 3).
    Off,
    /// The clip's own future stance changes within the preview horizon (perfect predictor).
    Oracle,
}

/// Pipeline options.
#[derive(Debug, Clone)]
pub struct SimulateOptions {
    /// Simulator.
    pub sim: SimConfig,
    /// Balance (preview, planner, feedback, filter, sole, FSR layout).
    pub balance: BalanceParams,
    /// Whole-body controller.
    pub wholebody: WholeBodyParams,
    /// Stance estimator.
    pub stance: StanceParams,
    /// Prediction source.
    pub prediction: Prediction,
    /// A foot is in contact when its FSRs carry more than this fraction of the weight.
    pub contact_fraction: f64,
    /// Extra simulated time after the clip (s), to see the robot settle.
    pub settle_s: f64,
}

impl Default for SimulateOptions {
    fn default() -> Self {
        Self {
            sim: SimConfig::default(),
            balance: BalanceParams::default(),
            wholebody: WholeBodyParams::default(),
            stance: StanceParams::default(),
            prediction: Prediction::Off,
            contact_fraction: 0.05,
            settle_s: 0.5,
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
    /// Human lifts the robot did not follow (not in the statistics).
    pub missed: usize,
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
    /// Measured ZMP margin to the measured support polygon.
    pub zmp_margin_m: MarginStats,
    /// Human stance changes.
    pub stance_changes: usize,
    /// Robot lift delays after the human's DS→SS changes.
    pub delay_s: DelayStats,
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

fn foot_centre(frame: &HumanFrame, side: Side) -> Option<Vec3> {
    frame.foot(side).map(|f| f.centre_in_world())
}

fn foot_yaw(frame: &HumanFrame, side: Side) -> Option<f64> {
    let f = frame.foot(side)?;
    let d = f.toe_in_world - f.heel_in_world;
    (d.x.hypot(d.y) > 1e-6).then(|| d.y.atan2(d.x))
}

/// Human → robot mapping of one clip (see the module docs).
#[derive(Debug, Clone, Copy)]
struct Mapping {
    scale: f64,
    heading_inv: Quat,
    pelvis_z0: f64,
    com_z0: f64,
}

impl Mapping {
    fn rotate(&self, d: Vec3) -> Vec3 {
        self.heading_inv * d
    }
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
    let dt = options.sim.control_dt_s;
    let stand = nao_stand_pose();
    let mut sim = SimulatedNao::new(model, options.sim.clone(), &stand)?;
    let mut index = [0usize; LOLA_JOINT_NAMES.len()];
    for (slot, name) in index.iter_mut().zip(LOLA_JOINT_NAMES) {
        *slot = model.joint_index(name)?;
    }
    let mut q0 = JointVec::zeros(model);
    for (k, &i) in index.iter().enumerate() {
        q0.set(i, stand.get(k).copied().unwrap_or(0.0))?;
    }
    let l_ankle = model.frame_id("l_ankle")?;
    let world_from_left = sim
        .world()
        .world_from_frame(l_ankle)
        .ok_or(SimError::MissingFrame {
            frame: "l_ankle".to_string(),
        })?;
    let mut wb = WholeBodyController::nao(model, options.wholebody, &q0, &world_from_left)?;
    let robot_com0 = sim.center_of_mass_in_world();
    let robot_pelvis_z = sim.world_from_torso().translation.vector.z;

    // First usable human frame.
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
    let pelvis0 = first.position(Segment::Pelvis).unwrap_or_else(Vec3::zeros);
    let heading = first
        .pose(Segment::Pelvis)
        .map(|p| heading_rad(&p.rotation))
        .unwrap_or(0.0);
    let map = Mapping {
        scale: if pelvis0.z > 0.1 {
            robot_pelvis_z / pelvis0.z
        } else {
            0.3
        },
        heading_inv: Quat::from_axis_angle(&Vec3::z_axis(), -heading),
        pelvis_z0: pelvis0.z,
        com_z0: robot_com0.z,
    };

    let b = &options.balance;
    let mut planner = StancePlanner::new(&b.preview, &b.planner, &b.sole)?;
    let mut feedback = ComZmpFeedback::new(
        &b.feedback,
        &b.zmp_filter,
        dt,
        b.preview.com_height_m,
        options.sim.gravity_m_s2,
    )?;
    let mut estimator = StanceEstimator::new(options.stance);
    let track = estimate_clip(clip, &options.stance);
    let mut oracle: Vec<StanceChange> = Vec::with_capacity(64);
    let human_changes: Vec<(f64, Stance, Stance)> = track
        .changes
        .iter()
        .map(|c| (c.t_s, c.from, c.to))
        .collect();

    let duration = clip.duration_s() + options.settle_s;
    let ticks_total = (duration / dt).floor() as usize;
    let weight_n = sim.world().total_mass_kg * options.sim.gravity_m_s2;
    let mut margins: Vec<f64> = Vec::with_capacity(ticks_total);
    let mut tick_us: Vec<f64> = Vec::with_capacity(ticks_total);
    let mut robot_lifts: Vec<(f64, Foot)> = Vec::with_capacity(64);
    let mut loaded_prev = [true, true];
    let mut command = RobotCommand {
        stiffness: [1.0; LOLA_JOINT_NAMES.len()],
        ..RobotCommand::default()
    };
    let mut q_meas = JointVec::zeros(model);
    let mut c_cmd: Option<Vec2> = None;
    let mut fell = false;
    let mut ticks = 0usize;
    let mut last_frame = first.clone();
    for tick in 0..ticks_total {
        let t = tick as f64 * dt;
        let state = sim.wait_for_state()?;
        let started = Instant::now();
        // --- measured robot ---
        for (k, &i) in index.iter().enumerate() {
            q_meas.set(i, state.joints.position_rad.get(k).copied().unwrap_or(0.0))?;
        }
        let fsr_n = state.fsr.as_array().map(|kg| kg * STANDARD_GRAVITY_MPS2);
        let foot_n = [
            state.fsr.left.total_kg() * STANDARD_GRAVITY_MPS2,
            state.fsr.right.total_kg() * STANDARD_GRAVITY_MPS2,
        ];
        let torso_angles = state.imu.torso_angles_rad;
        let feet = *wb.world_from_foot();
        let zmp = b
            .fsr
            .centre_of_pressure_in_world(&fsr_n, &feet[0], &feet[1])
            .ok();
        let loaded = foot_n.map(|f| f > options.contact_fraction * weight_n);
        for (k, foot) in [Foot::Left, Foot::Right].into_iter().enumerate() {
            if loaded_prev[k] && !loaded[k] {
                robot_lifts.push((t, foot));
            }
        }
        loaded_prev = loaded;
        let measured_stance = match loaded {
            [true, true] => Some(Stance::DS),
            [true, false] => Some(Stance::LS),
            [false, true] => Some(Stance::RS),
            [false, false] => None,
        };
        if let (Some(st), Some(p)) = (measured_stance, zmp) {
            if let Ok(poly) = SupportPolygon::of_stance(st, &b.sole, &feet[0], &feet[1]) {
                margins.push(poly.signed_distance_m(p));
            }
        }
        // --- human ---
        let frame = clip
            .sample(t.min(clip.duration_s()))
            .unwrap_or_else(|| last_frame.clone());
        let sample = estimator.update(&frame);
        let human_stance = sample.stance;
        oracle.clear();
        if options.prediction == Prediction::Oracle {
            let horizon = b.preview.preview_s;
            for &(tc, _, to) in &human_changes {
                if tc > t && tc <= t + horizon && oracle.len() < oracle.capacity() {
                    oracle.push(StanceChange {
                        t_s: tc,
                        stance: to,
                    });
                }
            }
        }
        // Human feet reference: the supporting feet's midpoint.
        let lf = foot_centre(&frame, Side::Left);
        let rf = foot_centre(&frame, Side::Right);
        let pelvis = frame.position(Segment::Pelvis);
        let (human_ref, robot_ref) = match (support_foot(human_stance), lf, rf) {
            (Some(Foot::Left), Some(l), _) => (l, feet[0].translation.vector),
            (Some(Foot::Right), _, Some(r)) => (r, feet[1].translation.vector),
            (_, Some(l), Some(r)) => (
                0.5 * (l + r),
                0.5 * (feet[0].translation.vector + feet[1].translation.vector),
            ),
            _ => (pelvis.unwrap_or_else(Vec3::zeros), robot_com0),
        };
        let com_target = match pelvis {
            Some(p) => {
                let d = map.rotate(p - human_ref) * map.scale;
                Vec3::new(
                    robot_ref.x + d.x,
                    robot_ref.y + d.y,
                    map.com_z0 + map.scale * (p.z - map.pelvis_z0),
                )
            }
            None => robot_com0,
        };
        let plan = planner.update(&PlannerInput {
            t_s: t,
            human_stance,
            com_target_in_world: com_target,
            world_from_left_foot: feet[0],
            world_from_right_foot: feet[1],
            predicted_changes: &oracle,
        })?;
        // --- feedback ---
        let c_d = Vec2::new(plan.com_in_world.x, plan.com_in_world.y);
        let pivot = zmp.unwrap_or(c_d);
        let c_meas = wb.measured_com_in_world(model, &q_meas, torso_angles, pivot)?;
        let fb = feedback.update(&FeedbackInput {
            com_vel_desired_m_s: Vec2::new(plan.com_vel_m_s.x, plan.com_vel_m_s.y),
            com_desired_in_world: c_d,
            zmp_desired_in_world: plan.zmp_in_world,
            com_measured_in_world: Vec2::new(c_meas.x, c_meas.y),
            zmp_measured_in_world: zmp,
        });
        let cmd = match c_cmd {
            Some(c) if b.feedback.enabled => c + fb.com_vel_command_m_s * dt,
            _ => c_d,
        };
        c_cmd = Some(cmd);
        // --- swing foot target ---
        let swing_target = match (
            support_foot(plan.robot_stance),
            swing_foot(plan.robot_stance),
        ) {
            (Some(sup), Some(_)) => {
                let (hs, hw) = match sup {
                    Foot::Left => (Side::Left, Side::Right),
                    Foot::Right => (Side::Right, Side::Left),
                };
                let ks = if sup == Foot::Left { 0 } else { 1 };
                match (foot_centre(&frame, hs), foot_centre(&frame, hw)) {
                    (Some(s), Some(w)) => {
                        let support_pose = feet.get(ks).copied().unwrap_or_else(Iso3::identity);
                        let d = map.rotate(w - s) * map.scale;
                        let lift = frame
                            .foot(hw)
                            .map(|f| f.min_height_m())
                            .unwrap_or(0.0)
                            .max(0.0);
                        let yaw_rel = match (foot_yaw(&frame, hw), foot_yaw(&frame, hs)) {
                            (Some(a), Some(c)) => crate::spatial::wrap_angle_rad(a - c),
                            _ => 0.0,
                        };
                        let support_yaw = heading_rad(&support_pose.rotation);
                        let p = support_pose.translation.vector
                            + Quat::from_axis_angle(&Vec3::z_axis(), support_yaw)
                                * Vec3::new(d.x, d.y, 0.0);
                        let ground = -b.sole.sole_z_in_foot_m;
                        Some(Iso3::from_parts(
                            na::Translation3::new(p.x, p.y, ground + map.scale * lift),
                            Quat::from_axis_angle(&Vec3::z_axis(), support_yaw + yaw_rel),
                        ))
                    }
                    _ => None,
                }
            }
            _ => None,
        };
        wb.step(
            model,
            &WholeBodyInput {
                stance: plan.robot_stance,
                com_in_world: Vec3::new(cmd.x, cmd.y, plan.com_in_world.z),
                swing_target,
                torso_orientation: None,
                specified_rad: None,
            },
            dt,
        )?;
        for (k, &i) in index.iter().enumerate() {
            if let (Some(c), Some(v)) = (command.position_rad.get_mut(k), wb.q().get(i)) {
                *c = v;
            }
        }
        tick_us.push(started.elapsed().as_secs_f64() * 1e6);
        sim.send_command(&command)?;
        ticks += 1;
        last_frame = frame;
        if sim.has_fallen() {
            fell = true;
            break;
        }
    }

    // Delays: each human DS→SS change to the robot's next lift of the same swing foot.
    let preview_s = b.preview.preview_s;
    let mut delays = Vec::new();
    let mut missed = 0usize;
    let mut used = vec![false; robot_lifts.len()];
    for &(tc, from, to) in &human_changes {
        if from != Stance::DS {
            continue;
        }
        let Some(sw) = swing_foot(to) else { continue };
        let window_start = tc - preview_s;
        let window_end = tc + 2.0 * preview_s;
        let found = robot_lifts
            .iter()
            .enumerate()
            .find(|(k, (t, f))| {
                *f == sw
                    && *t >= window_start
                    && *t <= window_end
                    && !used.get(*k).copied().unwrap_or(true)
            })
            .map(|(k, (t, _))| (k, *t));
        match found {
            Some((k, t)) => {
                if let Some(u) = used.get_mut(k) {
                    *u = true;
                }
                delays.push((t - tc).max(0.0));
            }
            None => missed += 1,
        }
    }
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
        missed,
    };
    let zmp_margin_m = MarginStats {
        min: margins.iter().copied().fold(f64::INFINITY, f64::min),
        median: median_of(&mut margins),
    };
    let zmp_margin_m = if zmp_margin_m.min.is_finite() {
        zmp_margin_m
    } else {
        MarginStats::default()
    };
    Ok(SimulateReport {
        fell,
        ticks,
        zmp_margin_m,
        stance_changes: human_changes.len(),
        delay_s,
        tick_time_us: TickTimeStats {
            median: median_of(&mut tick_us.clone()),
            p99: percentile_of(&mut tick_us, 0.99),
        },
    })
}
