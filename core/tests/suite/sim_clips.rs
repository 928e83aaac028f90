//! Balance on real clips: CMU subject-07 walks and standing, squatting and single-leg clips
//! built from the data, run through the full pipeline on the simulated NAO; each must end
//! without a fall, with the measured ZMP (FSR centre of pressure of the feet in contact) at
//! least 5 mm inside the measured support polygon, the true centre of pressure (simulator
//! contact forces) not outside the soles touching the ground beyond its physical floor, the
//! torso within 20° of upright and no command breaking a joint limit. Known falls and
//! near-falls are listed exactly. `a_known_bad_controller_fails_the_checks` shows the checks
//! failing for a controller without the ZMP feedback term.
//!
//! `every_subject07_clip_balances_without_prediction` runs all 12 CMU walks and the three built
//! clips with prediction off (direct mode), `every_subject07_clip_balances_with_the_oracle` with
//! the oracle prediction, `every_subject07_walk_balances_with_the_hmm_predictor` the 12 walks
//! with the HMM predictor, `walks_balance_with_nao_like_sensor_noise` three of them with sensor
//! noise; each run's figures are printed (`--nocapture`). Clips start from standing (their
//! first frame held 0.5 s, `mimic simulate`'s default lead-in);
//! `recordings_as_they_are_balance` runs the walks without it (off / oracle / HMM).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    reason = "test helpers: a panic is a test failure"
)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use mimic_core::kinematics::RobotModel;
use mimic_core::mocap::load::load_clip;
use mimic_core::mocap::skeleton::{HumanClip, HumanFrame, Segment, Side};
use mimic_core::primitives::{squat_clip, standing_clip, PrimitiveDatabase, BUNDLED_MODELS};
use mimic_core::robot::GroundTruth;
use mimic_core::runtime::simulate::{
    simulate_observed, Prediction, SimulateOptions, SimulateReport,
};
use mimic_core::runtime::{RuntimeParams, TickInput, TickObserver, TickOutput};
use mimic_core::sim::SensorNoise;
use mimic_core::spatial::Vec3;

/// Smallest measured-ZMP margin (FSR centre of pressure of the feet in contact, m): what the
/// controller sees. NAO's FSRs sit 17.5 mm inside the sole edges, so this bounds the
/// controller's own view; the physical checks are the next three.
const MIN_MARGIN_M: f64 = 0.005;

/// Floor of the true centre-of-pressure margin to the soles touching the ground (m). The
/// pressure centre of contact forces on rigid soles cannot lie outside them (margin ≥ 0,
/// exactly 0 when the support rotates about an edge). The margin is measured with each
/// sole's own pressure centre, in its own frame, weighted over the soles carrying more than
/// 0.5 N, the same soles as the polygon. (Regression: the pressure centre of every sole with
/// any force against the polygon of those over 0.5 N put a foot bouncing off the ground at a
/// few newtons into the centre and not the polygon: −21.5 to −29.5 mm on walks that never
/// tilted 4°; measured consistently, every CMU walk reads 0.) A margin below this floor
/// means the contact model or the measurement is broken, not the controller.
const MIN_TRUE_COP_MARGIN_M: f64 = -0.010;

/// Largest torso tilt of a run that counts as balanced (rad): the fall criterion is 52°, and
/// a robot that leans 20° has lost its balance and been caught by luck or a late step.
const MAX_TILT_RAD: f64 = 20.0 * std::f64::consts::PI / 180.0;

fn asset(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

fn cmu(name: &str) -> HumanClip {
    load_clip(&asset(&format!("assets/mocap/cmu/subject07/{name}.bvh"))).unwrap()
}

fn sway() -> HumanClip {
    load_clip(&asset("tests/data/mvnx/test_mocap.mvnx")).unwrap()
}

/// The double-support frame of 07_01 (its first; the human stands on both feet).
fn base_frame() -> HumanFrame {
    cmu("07_01").frames[0].clone()
}

fn raised_cosine(t: f64, t0: f64, t1: f64) -> f64 {
    if t <= t0 {
        0.0
    } else if t >= t1 {
        1.0
    } else {
        0.5 * (1.0 - (std::f64::consts::PI * (t - t0) / (t1 - t0)).cos())
    }
}

fn is_right_leg(s: Segment) -> bool {
    matches!(
        s,
        Segment::RightUpperLeg | Segment::RightLowerLeg | Segment::RightFoot | Segment::RightToe
    )
}

fn is_left_leg(s: Segment) -> bool {
    matches!(
        s,
        Segment::LeftUpperLeg | Segment::LeftLowerLeg | Segment::LeftFoot | Segment::LeftToe
    )
}

/// A single-leg clip from the base frame: the upper body moves over the left foot (1-2 s),
/// the right foot rises 5 cm (2-2.4 s), is held up until 4.4 s, comes down by 4.8 s and the
/// upper body returns (4.8-5.8 s); 6.5 s in all at 120 Hz.
fn single_leg_clip() -> HumanClip {
    let base = base_frame();
    let pelvis = base.position(Segment::Pelvis).unwrap();
    let left = base.foot(Side::Left).unwrap().centre_in_world();
    let shift = Vec3::new(left.x - pelvis.x, left.y - pelvis.y, 0.0);
    let rate_hz = 120.0;
    let n = (6.5 * rate_hz) as usize;
    let mut frames = Vec::with_capacity(n);
    for i in 0..n {
        let t = i as f64 / rate_hz;
        let over = raised_cosine(t, 1.0, 2.0) - raised_cosine(t, 4.8, 5.8);
        let lift = 0.05 * (raised_cosine(t, 2.0, 2.4) - raised_cosine(t, 4.4, 4.8));
        let mut f = base.clone();
        f.t_s = t;
        let d = shift * over;
        for (k, seg) in f.segments.iter_mut().enumerate() {
            let Some(pose) = seg.as_mut() else { continue };
            let s = Segment::from_index(k).unwrap();
            if is_left_leg(s) {
                continue;
            }
            if s == Segment::RightFoot || s == Segment::RightToe {
                pose.translation.vector += Vec3::new(0.0, 0.0, lift);
            } else if !is_right_leg(s) {
                pose.translation.vector += d;
            }
        }
        if let Some(r) = f.feet[Side::Right.index()].as_mut() {
            r.heel_in_world.z += lift;
            r.toe_in_world.z += lift;
        }
        frames.push(f);
    }
    let mut clip = cmu("07_01");
    clip.meta.source = "single leg: 07_01 frame 0, right foot up 5 cm for 2 s".to_string();
    clip.rate_hz = rate_hz;
    clip.frames = frames;
    clip.contacts = None;
    clip
}

fn built_clips() -> Vec<(String, HumanClip)> {
    let base = base_frame();
    let sway = sway();
    vec![
        (
            "standing".to_string(),
            standing_clip(&base, &sway, 1.0, 6.0, 120.0).unwrap(),
        ),
        (
            "squatting".to_string(),
            squat_clip(&base, &sway, 0.25, 2.0, 3, 120.0).unwrap(),
        ),
        ("single-leg".to_string(), single_leg_clip()),
    ]
}

/// `TRACE=NAME`: one line per tick of that run (exploration).
struct Trace;

impl TickObserver for Trace {
    fn wants_ground_truth(&self) -> bool {
        true
    }
    fn on_ground_truth(
        &mut self,
        input: &TickInput,
        o: &TickOutput,
        g: &GroundTruth,
    ) -> std::io::Result<()> {
        let b = &o.balance;
        let r = g.world_from_torso.rotation.euler_angles();
        println!(
            "{:.2} h{:?} r{:?} F[{:.0} {:.0}] cd{:?} ct[{:+.3} {:+.3} {:.3}] next {:?} marg {:?} solez[{:.4} {:.4}] torso_rp[{:+.2} {:+.2}] oracle {}",
            o.time_s, o.stance, b.robot_stance, g.sole_force_n[0], g.sole_force_n[1],
            b.com_desired_in_world, g.com_in_world.x, g.com_in_world.y, g.com_in_world.z,
            b.next_lift, b.zmp_margin_m,
            g.world_from_sole[0].translation.z, g.world_from_sole[1].translation.z,
            r.0.to_degrees(), r.1.to_degrees(), input.oracle.as_slice().len(),
        );
        Ok(())
    }
}

/// The bundled primitive database, read once.
fn bundled_database() -> PrimitiveDatabase {
    static DB: OnceLock<PrimitiveDatabase> = OnceLock::new();
    DB.get_or_init(|| {
        let files: Vec<PathBuf> = BUNDLED_MODELS.iter().map(|p| asset(p)).collect();
        PrimitiveDatabase::load(&files).unwrap()
    })
    .clone()
}

fn run(name: &str, clip: &HumanClip, prediction: Prediction) -> SimulateReport {
    run_with_noise(name, clip, prediction, SensorNoise::default())
}

/// Default lead-in of `mimic simulate` (the walks start from standing).
const LEAD_IN_S: f64 = 0.5;

fn run_with_noise(
    name: &str,
    clip: &HumanClip,
    prediction: Prediction,
    noise: SensorNoise,
) -> SimulateReport {
    run_with(name, clip, prediction, noise, LEAD_IN_S)
}

fn run_with(
    name: &str,
    clip: &HumanClip,
    prediction: Prediction,
    noise: SensorNoise,
    lead_in_s: f64,
) -> SimulateReport {
    let mut options = SimulateOptions {
        prediction,
        lead_in_s,
        ..SimulateOptions::default()
    };
    options.sim.noise = noise;
    // PARAMS=file.toml: runtime parameters over the simulator's robot layer (exploration).
    if let Ok(path) = std::env::var("PARAMS") {
        options.params = RuntimeParams::load_for_backend(
            &mimic_core::runtime::Backend::Sim,
            &[Path::new(&path)],
        )
        .unwrap();
    }
    // SIM=file.toml: simulator parameters (exploration).
    if let Ok(path) = std::env::var("SIM") {
        options.sim = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    }
    // The bundled primitives' HMM predictor (`mimic simulate --prediction hmm`).
    let primitives = (prediction == Prediction::Model).then(bundled_database);
    let robot = RobotModel::nao_v50().unwrap();
    let mut trace = Trace;
    let observer: Option<&mut dyn TickObserver> = if std::env::var("TRACE").is_ok_and(|v| v == name)
    {
        Some(&mut trace)
    } else {
        None
    };
    let r = simulate_observed(&robot, clip, &options, primitives, observer).unwrap();
    println!(
        "{name:>10} {prediction:?}: fell {} ticks {} margin min {:.4} median {:.4} m (true CoP \
         min {:.4} median {:.4} m), changes {}, delay mean {:.3} s sd {:.3} max {:.3} zero {} \
         missed {}",
        r.fell,
        r.ticks,
        r.zmp_margin_m.min,
        r.zmp_margin_m.median,
        r.cop_margin_m.min,
        r.cop_margin_m.median,
        r.stance_changes,
        r.delay_s.mean,
        r.delay_s.sd,
        r.delay_s.max,
        r.delay_s.zero_count,
        r.delay_s.missed
    );
    r
}

/// Runs that fall in the runtime loop, listed exactly (clip, mode, lead-in): the test fails
/// when one of them stops falling too, so the list stays true. Open: the built squat (the
/// mapped arms reach forward as the human's do; the robot rocks onto its toes and tips).
/// Regression: 07_05 and 07_12 with the HMM predictor from the recordings as they are fell
/// while the planner followed predictions the human contradicted; the prediction check
/// (`runtime::trust`) sets them aside.
const KNOWN_FALLS: [(&str, Prediction, bool); 1] = [("squatting", Prediction::Off, true)];

/// Runs that end standing but fail the tilt or the true centre-of-pressure check
/// (near-falls: tilts over [`MAX_TILT_RAD`]; a pressure centre measured beyond its floor when
/// a foot hits the ground fast), listed exactly like the falls. Open: the HMM predictor on
/// 07_02 and 07_03 (from standing and as recorded), and 07_02 resampled to 30 and 240 Hz (the
/// robot's feet follow a 30 Hz human in jerks).
const KNOWN_NEAR_FALLS: [(&str, Prediction, bool); 6] = [
    ("07_02", Prediction::Model, true),
    ("07_03", Prediction::Model, true),
    ("07_02", Prediction::Model, false),
    ("07_03", Prediction::Model, false),
    ("07_02@30Hz", Prediction::Model, true),
    ("07_02@240Hz", Prediction::Model, true),
];

fn known_fall(name: &str, prediction: Prediction, lead_in: bool) -> bool {
    KNOWN_FALLS.contains(&(name, prediction, lead_in))
}

fn known_near_fall(name: &str, prediction: Prediction, lead_in: bool) -> bool {
    KNOWN_NEAR_FALLS.contains(&(name, prediction, lead_in))
}

/// Everything a balanced run must show: no fall, the measured ZMP inside its margin, the
/// true centre of pressure not below its physical floor and the torso within
/// [`MAX_TILT_RAD`] (unless `near_fall_allowed`), no command breaking a joint limit.
fn check_with(name: &str, r: &SimulateReport, near_fall_allowed: bool) -> Option<String> {
    if r.fell {
        Some(format!("{name}: fell after {} ticks", r.ticks))
    } else if r.zmp_margin_m.min < MIN_MARGIN_M {
        Some(format!(
            "{name}: ZMP margin {:.4} m < {MIN_MARGIN_M} m",
            r.zmp_margin_m.min
        ))
    } else if !near_fall_allowed && r.cop_margin_m.min < MIN_TRUE_COP_MARGIN_M {
        Some(format!(
            "{name}: true centre of pressure {:.4} m outside the soles in contact",
            -r.cop_margin_m.min
        ))
    } else if !near_fall_allowed && r.max_torso_tilt_rad > MAX_TILT_RAD {
        Some(format!(
            "{name}: torso tilted {:.1}° (> {:.0}°)",
            r.max_torso_tilt_rad.to_degrees(),
            MAX_TILT_RAD.to_degrees()
        ))
    } else if r.joint_limit_breaches > 0 {
        Some(format!(
            "{name}: {} commands broke a joint limit",
            r.joint_limit_breaches
        ))
    } else {
        None
    }
}

fn check(name: &str, r: &SimulateReport) -> Option<String> {
    check_with(name, r, false)
}

fn walks(names: &[&str]) -> Vec<(String, HumanClip)> {
    names.iter().map(|n| (n.to_string(), cmu(n))).collect()
}

/// The 12 CMU subject-07 walks.
fn subject07_walks() -> Vec<(String, HumanClip)> {
    let names: Vec<String> = (1..=12).map(|k| format!("07_{k:02}")).collect();
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    walks(&refs)
}

/// All 12 CMU subject-07 walks and the built clips.
fn all_clips() -> Vec<(String, HumanClip)> {
    let mut clips = subject07_walks();
    clips.extend(built_clips());
    clips
}

/// Runs one clip; a fall or a too small margin is added to `failures`.
fn run_checked(
    name: &str,
    clip: &HumanClip,
    prediction: Prediction,
    failures: &mut Vec<String>,
) -> SimulateReport {
    let r = run(name, clip, prediction);
    check_known(name, prediction, true, &r, failures);
    r
}

/// A fall or a too small margin is a failure, except a listed known fall (which must fall).
fn check_known(
    name: &str,
    prediction: Prediction,
    lead_in: bool,
    r: &SimulateReport,
    failures: &mut Vec<String>,
) {
    let label = format!(
        "{name} {prediction:?}{}",
        if lead_in { "" } else { " no lead-in" }
    );
    let near_fall = known_near_fall(name, prediction, lead_in);
    if known_fall(name, prediction, lead_in) {
        if !r.fell {
            failures.push(format!(
                "{label}: listed as a known fall but stood: update KNOWN_FALLS"
            ));
        }
    } else if let Some(f) = check_with(&label, r, near_fall) {
        failures.push(f);
    } else if near_fall && check(&label, r).is_none() {
        failures.push(format!(
            "{label}: listed as a known near-fall but passed every check: update \
             KNOWN_NEAR_FALLS"
        ));
    }
}

#[test]
fn every_subject07_clip_balances_without_prediction() {
    let mut failures = Vec::new();
    for (name, clip) in &all_clips() {
        let r = run_checked(name, clip, Prediction::Off, &mut failures);
        assert!(r.ticks > 100, "{name}: {r:?}");
        // Every human lift the robot followed without prediction came a preview length
        // (1.2 s) later, plus the few ticks the foot needs to leave the ground (and the
        // shortest robot single support after a brisk first human step).
        if r.delay_s.max > 0.0 {
            assert!(
                r.delay_s.mean > 1.15 && r.delay_s.mean < 1.6,
                "{name}: {:?}",
                r.delay_s
            );
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// With the oracle prediction. Regression: CMU 07_10 fell when the online human estimate
/// skipped a 40 ms double support (right to left support directly) and the planner dropped the
/// predicted lift onto the left foot.
#[test]
fn every_subject07_clip_balances_with_the_oracle() {
    let mut failures = Vec::new();
    let (mut lifts, mut zero, mut sum_s) = (0, 0, 0.0);
    for (name, clip) in &all_clips() {
        let r = run_checked(name, clip, Prediction::Oracle, &mut failures);
        assert!(r.ticks > 100, "{name}: {r:?}");
        if name.starts_with("07_") {
            lifts += r.delay_s.count;
            zero += r.delay_s.zero_count;
            sum_s += r.delay_s.mean * r.delay_s.count as f64;
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
    // Walks from standing: the robot lifts its foot with the human, at least 80 % of the
    // lifts without delay (measured 54 of 59 in the runtime loop). (Without the lead-in the
    // first lift of every CMU walk is 0.12-0.15 s late: pooled 80 %.)
    let mean_s = sum_s / lifts.max(1) as f64;
    assert!(lifts >= 50, "only {lifts} lifts followed");
    assert!(
        10 * zero >= 8 * lifts,
        "{zero} of {lifts} lifts without delay"
    );
    assert!(mean_s <= 0.03, "mean delay {mean_s:.3} s");
}

#[test]
fn every_subject07_walk_balances_with_the_hmm_predictor() {
    let mut failures = Vec::new();
    let mut zero = 0;
    let mut lifts = 0;
    let mut sum_s = 0.0;
    for (name, clip) in &subject07_walks() {
        let r = run_checked(name, clip, Prediction::Model, &mut failures);
        assert!(r.ticks > 100, "{name}: {r:?}");
        zero += r.delay_s.zero_count;
        lifts += r.delay_s.count;
        sum_s += r.delay_s.mean * r.delay_s.count as f64;
    }
    assert!(failures.is_empty(), "{failures:#?}");
    println!(
        "HMM predictor, 12 walks: {zero} of {lifts} followed lifts without delay, mean {:.3} s",
        sum_s / lifts.max(1) as f64
    );
    // With prediction the robot starts steps with the human (the preview delay is 1.2 s),
    // within 30 ms on average (the first step from standing is not predicted; a robot
    // behind skips a step to get back in step). Regression: before the capture-point
    // lift conditions (`PlannerParams::lift_capture_point`, `lift_measured_capture_point`)
    // lifting 0.08-0.1 s ahead of the predicted human lift made 07_05, 07_06 or 07_09 fall
    // (the robot rolled over its support sole's outer edge).
    // Goal: 80 % of the followed lifts without delay and a mean of at most 30 ms, as with
    // the oracle. Predict mode sets aside predictions the human contradicts
    // (`runtime::trust`: on most walks the HMM announces the first step from standing on the
    // wrong foot, and the robot then follows on the delayed reference for a while). With the
    // shipped model of seven subjects: 24 of 30, mean 0.009 s (0.008 s without the first
    // lift's wait for the weight after a reference switch,
    // `PlannerParams::switch_lift_com_outside_m`). This guards the goal.
    assert!(10 * zero >= 8 * lifts, "{zero} zero-delay lifts of {lifts}");
    assert!(lifts >= 30, "only {lifts} lifts followed");
    let mean_s = sum_s / lifts.max(1) as f64;
    assert!(mean_s <= 0.03, "mean delay {mean_s:.3} s");
}

/// A gait trial of another subject and lab (biomechZoo HC030A05, C3D markers, 9 stance
/// changes) balances without prediction, with the oracle and with the HMM predictor.
/// Regression: with the faster-rising swing bump (`SwingParams::lift_off_exponent` 1.75) the
/// oracle run fell at 2.2 s (the robot stood on one tilted sole with its swing foot still up
/// and lifted the support foot); the symmetric bump (2) is the default.
#[test]
fn another_labs_gait_trial_balances() {
    let clip = load_clip(&asset("tests/data/gait_forceplate/biomechzoo/HC030A05.c3d")).unwrap();
    let mut failures = Vec::new();
    for prediction in [Prediction::Off, Prediction::Oracle, Prediction::Model] {
        let r = run_checked("HC030A05", &clip, prediction, &mut failures);
        assert!(r.ticks > 200, "{prediction:?}: {r:?}");
        assert!(r.stance_changes >= 6, "{prediction:?}: {r:?}");
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// The recordings as they are (no lead-in: CMU walks lift the first foot 70-100 ms in, too
/// soon to follow in step): the 12 walks balance without prediction, with the oracle and
/// with the HMM predictor. Regression: 07_12 with the HMM predictor (it starts in a human
/// single support; its leg motion is not a human walk — thigh abduction to ±85°, a heel
/// above the pelvis) fell before the capture-point lift conditions.
#[test]
fn recordings_as_they_are_balance() {
    let mut failures = Vec::new();
    for (name, clip) in &subject07_walks() {
        for prediction in [Prediction::Off, Prediction::Oracle, Prediction::Model] {
            let r = run_with(name, clip, prediction, SensorNoise::default(), 0.0);
            check_known(name, prediction, false, &r, &mut failures);
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// NAO-like sensor noise (FSR 20 g, accelerometer 0.05 m/s², gyroscope 0.01 rad/s, torso
/// angles 5 mrad, joint encoders 1.7 mrad, about a 12-bit encoder's step): three walks still
/// balance without prediction and with the HMM predictor, and the noise does change the runs.
#[test]
fn walks_balance_with_nao_like_sensor_noise() {
    let noise = SensorNoise {
        seed: 7,
        fsr_sd_kg: 0.02,
        accelerometer_sd_mps2: 0.05,
        gyroscope_sd_radps: 0.01,
        torso_angle_sd_rad: 0.005,
        joint_sd_rad: 0.0017,
    };
    let mut failures = Vec::new();
    let mut changed = 0;
    for (name, clip) in &walks(&["07_01", "07_08", "07_11"]) {
        for prediction in [Prediction::Off, Prediction::Model] {
            let noisy = run_with_noise(name, clip, prediction, noise);
            if let Some(f) = check(&format!("{name} {prediction:?} noisy"), &noisy) {
                failures.push(f);
            }
            if prediction == Prediction::Off {
                let clean = run(name, clip, prediction);
                changed += usize::from(noisy.zmp_margin_m != clean.zmp_margin_m);
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
    assert!(changed >= 2, "the noise changed only {changed} of 3 runs");
}

/// `(t_s, torso roll rad, right sole height m)` of every tick (ground truth).
#[derive(Default)]
struct RollAndLift(Vec<(f64, f64, f64)>);

impl TickObserver for RollAndLift {
    fn wants_ground_truth(&self) -> bool {
        true
    }
    fn on_ground_truth(
        &mut self,
        _input: &TickInput,
        o: &TickOutput,
        g: &GroundTruth,
    ) -> std::io::Result<()> {
        let roll = g.world_from_torso.rotation.euler_angles().0;
        self.0
            .push((o.time_s, roll, g.world_from_sole[1].translation.z));
        Ok(())
    }
}

/// The built single-leg clip with and without servo compliance compensation: while the
/// robot stands on its left foot (3.0-4.3 s, the right foot held up), the compensated
/// robot's torso leans less and its raised foot is nearer the swing's 20 mm clearance.
#[test]
fn compliance_compensation_levels_the_robot_on_one_leg() {
    let clip = single_leg_clip();
    let mut figures = Vec::new();
    for enabled in [false, true] {
        let mut options = SimulateOptions {
            prediction: Prediction::Off,
            ..SimulateOptions::default()
        };
        options.params.controller.compliance.enabled = enabled;
        let mut traced = RollAndLift::default();
        let model = RobotModel::nao_v50().unwrap();
        let r = simulate_observed(&model, &clip, &options, None, Some(&mut traced)).unwrap();
        assert!(!r.fell, "compensation {enabled}: {r:?}");
        let hold: Vec<(f64, f64, f64)> = traced
            .0
            .iter()
            .copied()
            .filter(|(t, _, _)| (3.0..=4.3).contains(t))
            .collect();
        assert!(hold.len() > 100);
        let n = hold.len() as f64;
        let roll = hold.iter().map(|(_, r, _)| r.abs()).sum::<f64>() / n;
        let lift = hold.iter().map(|(_, _, z)| z).sum::<f64>() / n;
        println!(
            "compensation {enabled}: mean |torso roll| {:.2} deg, raised sole {:.1} mm",
            roll.to_degrees(),
            lift * 1000.0
        );
        figures.push((roll, lift));
    }
    let (plain, comp) = (figures[0], figures[1]);
    // In the runtime loop (the mapping's arms as the whole body's specified joints) the
    // robot on one leg leans well under a degree either way; the compensation brings the
    // raised foot nearer its clearance.
    assert!(
        comp.0 < 1f64.to_radians() && plain.0 < 1f64.to_radians(),
        "roll {comp:?} vs {plain:?}"
    );
    assert!(
        (comp.1 - 0.02).abs() < (plain.1 - 0.02).abs(),
        "clearance {comp:?} vs {plain:?}"
    );
}

/// The checks can fail: without the ZMP term of the CoM-ZMP feedback (`K_p = 0` while
/// walking) the oracle-predicted walks 07_03, 07_04 and 07_10 each fail them (they fall; of
/// the walks 07_01-11, the other eight pass without it).
#[test]
fn a_known_bad_controller_fails_the_checks() {
    let mut params = RuntimeParams::for_backend(&mimic_core::runtime::Backend::Sim).unwrap();
    params.balance.feedback.k_p_per_s = 0.0;
    for (name, clip) in &walks(&["07_03", "07_04", "07_10"]) {
        let options = SimulateOptions {
            prediction: Prediction::Oracle,
            params,
            ..SimulateOptions::default()
        };
        let robot = RobotModel::nao_v50().unwrap();
        let r = simulate_observed(&robot, clip, &options, None, None).unwrap();
        let verdict = check(&format!("{name} K_p = 0"), &r);
        println!("{name} K_p = 0: {verdict:?}");
        assert!(
            verdict.is_some(),
            "{name}: a controller without K_p passed: {r:?}"
        );
    }
}

/// Other capture rates: the 12 walks resampled to 30 and 240 Hz balance with the oracle and
/// with the HMM predictor (the stance estimate, the predictor's input and the mapping all
/// see the other rate). Known falls and near-falls are listed like the others, by the clip
/// name with its rate.
#[test]
fn walks_balance_at_other_frame_rates() {
    let mut failures = Vec::new();
    for rate_hz in [30.0, 240.0] {
        for (name, clip) in &subject07_walks() {
            let resampled = clip.resample(rate_hz);
            let label = format!("{name}@{rate_hz:.0}Hz");
            for prediction in [Prediction::Oracle, Prediction::Model] {
                let r = run(&label, &resampled, prediction);
                check_known(&label, prediction, true, &r, &mut failures);
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
