//! The full pipeline (stance estimation → planner → feedback → PSEM whole body → simulated NAO)
//! on a CMU walking clip: it runs, reports consistent figures and, without prediction, the
//! robot lifts its feet one preview length after the human.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    reason = "test helpers: a panic is a test failure"
)]

use std::path::Path;

use mimic_core::mocap::load::load_clip;
use mimic_core::primitives::{Predictor, PredictorOptions, PrimitiveDatabase, BUNDLED_MODELS};
use mimic_core::robot::GroundTruth;
use mimic_core::runtime::simulate::{simulate, simulate_observed, Prediction, SimulateOptions};
use mimic_core::runtime::{RuntimeParams, TickInput, TickObserver, TickOutput};

#[test]
fn cmu_walk_runs_through_the_pipeline() {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/mocap/cmu/subject07/07_01.bvh");
    let clip = load_clip(&path).unwrap();
    let options = SimulateOptions {
        prediction: Prediction::Off,
        ..SimulateOptions::default()
    };
    let report = simulate(&clip, &options).unwrap();
    println!("{}", serde_json::to_string(&report).unwrap());
    assert!(report.ticks > 0);
    assert!(report.stance_changes > 0, "{report:?}");
    assert!(report.tick_time_us.median > 0.0);
    assert!(report.tick_time_us.p99 >= report.tick_time_us.median);
    assert!(report.zmp_margin_m.min <= report.zmp_margin_m.median);
    // Every human lift is listed once, in clip order, and the statistics are theirs.
    let d = &report.delay_s;
    assert_eq!(report.lifts.len(), d.count + d.missed, "{report:?}");
    assert!(d.count >= 3, "{report:?}");
    assert!(report
        .lifts
        .windows(2)
        .all(|w| w[0].human_t_s < w[1].human_t_s));
    let delays: Vec<f64> = report.lifts.iter().filter_map(|l| l.delay_s).collect();
    assert_eq!(delays.len(), d.count);
    assert_eq!(delays.iter().filter(|x| **x <= 1e-9).count(), d.zero_count);
    let mean = delays.iter().sum::<f64>() / delays.len() as f64;
    assert!((mean - d.mean).abs() < 1e-12, "{mean} vs {}", d.mean);
    for l in &report.lifts {
        let (Some(left), Some(delay), Some(lift)) =
            (l.robot_left_ground_t_s, l.delay_s, l.robot_lift_t_s)
        else {
            assert!(
                l.delay_s.is_none() && l.robot_left_ground_t_s.is_none(),
                "{l:?}"
            );
            continue;
        };
        assert!(
            (delay - (left - l.human_t_s).max(0.0)).abs() < 1e-12,
            "{l:?}"
        );
        // The foot leaves the ground after the planner lifted it, and without prediction
        // the planner lifts a preview length (1.2 s, to within a tick) after the human.
        assert!(left >= lift - 1e-6, "{l:?}");
        assert!(lift - l.human_t_s >= 1.19, "{l:?}");
    }
}

/// Regression (start transient): the planner used to start at the first mapped CoM target, so
/// the robot's CoM was yanked 2 cm on the first tick and the robot rocked from foot edge to
/// foot edge (measured stance LS/RS, margin 17 mm) for 0.4 s. Started at the robot's own CoM,
/// a standing human keeps the robot on both feet with the ZMP well inside.
#[test]
fn standing_human_start_is_smooth() {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/mocap/cmu/subject07/07_01.bvh");
    let mut clip = load_clip(&path).unwrap();
    let first = clip.frames[0].clone();
    clip.frames.truncate(240);
    for f in clip.frames.iter_mut() {
        let t = f.t_s;
        *f = first.clone();
        f.t_s = t;
    }
    let report = simulate(&clip, &SimulateOptions::default()).unwrap();
    assert!(!report.fell, "{report:?}");
    // Rocking from edge to edge had 17 mm; standing still keeps 25 mm and more.
    assert!(report.zmp_margin_m.min > 0.025, "{report:?}");
}

/// The HMM predictor of the bundled primitives (`mimic simulate --prediction hmm`).
fn bundled_predictor(opts: PredictorOptions, rate_hz: f64) -> Predictor {
    Predictor::new(bundled_database(), rate_hz, opts).unwrap()
}

fn bundled_database() -> PrimitiveDatabase {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let files: Vec<_> = BUNDLED_MODELS.iter().map(|p| root.join(p)).collect();
    PrimitiveDatabase::load(&files).unwrap()
}

/// One line per tick: the pipeline's balance status beside the simulator's ground truth.
struct PrintTick;

impl TickObserver for PrintTick {
    fn on_tick(&mut self, _input: &TickInput, o: &TickOutput) -> std::io::Result<()> {
        if let Some(l) = o.balance.lift {
            println!("LIFT {l:?}");
        }
        Ok(())
    }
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
        let (roll, pitch, _) = g.world_from_torso.rotation.euler_angles();
        let cop = g.cop_in_world.unwrap_or_default();
        println!(
            "{:.2} h{:?} r{:?} F[{:.0} {:.0}] zd{:?} zm{:?} cop[{:+.3} {:+.3}] cd{:?} cm{:?} ct[{:+.3} {:+.3} {:.3}] marg {:?} next {:?} tl[{:+.1} {:+.1}] oracle {} safety {:?}",
            o.time_s, o.stance, b.robot_stance, g.sole_force_n[0], g.sole_force_n[1],
            b.zmp_desired_in_world, b.zmp_measured_in_world, cop.x, cop.y,
            b.com_desired_in_world, b.com_measured_in_world,
            g.com_in_world.x, g.com_in_world.y, g.com_in_world.z,
            b.zmp_margin_m.map(|m| (m * 1000.0).round() / 1000.0), b.next_lift,
            roll.to_degrees(), pitch.to_degrees(), input.oracle.as_slice().len(), o.safety.mode,
        );
        Ok(())
    }
}

/// Exploration: a per-tick trace of one simulated run. CLIP=07_01 (or FILE=path), ORACLE=1
/// or MODEL=1 (default: direct mode), PARAMS=file.toml (runtime parameters over the
/// simulator's robot layer), SIMCFG=file.toml, LEADIN, SETTLE, STATIC=1 (the first frame
/// held throughout).
#[test]
#[ignore = "exploration: per-tick trace, run with --ignored --nocapture (CLIP=07_01)"]
fn trace_clip() {
    let name = std::env::var("CLIP").unwrap_or_else(|_| "07_01".to_string());
    let path = std::env::var("FILE")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|_| {
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join(format!("../assets/mocap/cmu/subject07/{name}.bvh"))
        });
    let mut clip = load_clip(&path).unwrap();
    if std::env::var("STATIC").is_ok() {
        let first = clip.frames[0].clone();
        for f in clip.frames.iter_mut() {
            let t = f.t_s;
            *f = first.clone();
            f.t_s = t;
        }
    }
    let mut options = SimulateOptions {
        prediction: if std::env::var("ORACLE").is_ok() {
            Prediction::Oracle
        } else if std::env::var("MODEL").is_ok() {
            Prediction::Model
        } else {
            Prediction::Off
        },
        ..SimulateOptions::default()
    };
    if let Ok(path) = std::env::var("PARAMS") {
        options.params = RuntimeParams::load_for_backend(
            &mimic_core::runtime::Backend::Sim,
            &[Path::new(&path)],
        )
        .unwrap();
    }
    if let Ok(path) = std::env::var("SIMCFG") {
        options.sim = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    }
    let env_f64 = |name: &str| std::env::var(name).ok().and_then(|v| v.parse::<f64>().ok());
    if let Some(v) = env_f64("LEADIN") {
        options.lead_in_s = v;
    }
    if let Some(v) = env_f64("SETTLE") {
        options.settle_s = v;
    }
    let primitives = (options.prediction == Prediction::Model).then(bundled_database);
    let robot = mimic_core::kinematics::RobotModel::nao_v50().unwrap();
    let report =
        simulate_observed(&robot, &clip, &options, primitives, Some(&mut PrintTick)).unwrap();
    println!("{}", serde_json::to_string(&report).unwrap());
}

/// Exploration: the HMM predictor over a clip (with the simulator's lead-in) at the control
/// rate; per true human lift, the predicted time of that lift as it was seen 1.0, 0.6, 0.3 and
/// 0.1 s before it (`-` when not predicted then).
#[test]
#[ignore = "exploration: run with --ignored --nocapture (CLIP=07_01, LEADIN=0.5)"]
fn trace_prediction() {
    use mimic_core::mocap::stance::{estimate_clip, Stance};
    let name = std::env::var("CLIP").unwrap_or_else(|_| "07_01".to_string());
    let lead: f64 = std::env::var("LEADIN")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.5);
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(format!("../assets/mocap/cmu/subject07/{name}.bvh"));
    let clip = load_clip(&path).unwrap().with_held_start(lead);
    let mut opts = PredictorOptions {
        horizon_s: 1.2,
        ..Default::default()
    };
    if let Some(w) = std::env::var("WINDOW").ok().and_then(|v| v.parse().ok()) {
        opts.window_s = w;
    }
    let mut p = bundled_predictor(opts, 100.0);
    let track = estimate_clip(&clip, &mimic_core::mocap::stance::StanceParams::default());
    // Per tick: time, predicted lifts (time, new stance), stance, primitive, phase.
    type Seen = (f64, Vec<(f64, Stance)>, Stance, usize, f64);
    let mut seen: Vec<Seen> = Vec::new();
    let n = (clip.duration_s() / 0.01) as usize;
    for k in 0..n {
        let t = k as f64 * 0.01;
        let f = clip.sample(t).unwrap();
        let pred = p.step(&f).unwrap();
        let ch = pred
            .changes
            .iter()
            .filter(|c| c.from == Stance::DS && c.to != Stance::DS)
            .map(|c| (c.t_s, c.to))
            .collect();
        seen.push((t, ch, pred.stance, pred.primitive, pred.phase_s));
    }
    for c in &track.changes {
        if c.from != Stance::DS {
            continue;
        }
        let mut line = format!("true {:?} at {:.2}:", c.to, c.t_s);
        for before in [1.0, 0.6, 0.3, 0.1, 0.0] {
            let tq = c.t_s - before;
            let s = seen.iter().rev().find(|s| s.0 <= tq + 1e-9);
            let got = s.and_then(|s| {
                s.1.iter()
                    .filter(|(_, to)| *to == c.to)
                    .map(|(t, _)| *t)
                    .min_by(|a, b| (a - c.t_s).abs().total_cmp(&(b - c.t_s).abs()))
            });
            line += &match (s, got) {
                (Some(s), Some(g)) => {
                    format!("  -{before:.1}s: {:+.2} (p{} ph{:.2})", g - c.t_s, s.3, s.4)
                }
                (Some(s), None) => format!("  -{before:.1}s:   -   (p{} {:?})", s.3, s.2),
                _ => format!("  -{before:.1}s: n/a"),
            };
        }
        println!("{line}");
    }
}

/// Exploration: per-frame foot points of a clip (CLIP, STEP frames).
#[test]
#[ignore = "exploration"]
fn trace_feet() {
    use mimic_core::mocap::skeleton::Side;
    let name = std::env::var("CLIP").unwrap_or_else(|_| "07_12".to_string());
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(format!("../assets/mocap/cmu/subject07/{name}.bvh"));
    let clip = load_clip(&path).unwrap();
    let step: usize = std::env::var("STEP")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(6);
    for f in clip.frames.iter().step_by(step) {
        let l = f.foot(Side::Left).unwrap();
        let r = f.foot(Side::Right).unwrap();
        let p = f
            .position(mimic_core::mocap::skeleton::Segment::Pelvis)
            .unwrap();
        println!(
            "{:.3} pelvis[{:+.3} {:+.3} {:.3}] L heel[{:+.3} {:+.3} {:.3}] toe z {:.3}  R heel[{:+.3} {:+.3} {:.3}] toe z {:.3}",
            f.t_s, p.x, p.y, p.z, l.heel_in_world.x, l.heel_in_world.y, l.heel_in_world.z, l.toe_in_world.z,
            r.heel_in_world.x, r.heel_in_world.y, r.heel_in_world.z, r.toe_in_world.z
        );
    }
}

/// Regression: the true centre of pressure took every sole with any contact force while its
/// polygon took only the soles over 0.5 N. A robot bouncing on its left sole (1 N on its
/// inner edge) with the right sole grazing the ground 0.1 m away (0.4 N) was measured 18 mm
/// outside its support. The margin now weighs the same soles as the polygon: 0 here.
#[test]
fn the_true_pressure_centre_margin_weighs_the_same_soles_as_its_polygon() {
    use mimic_core::balance::Foot;
    use mimic_core::runtime::simulate::{SimFigures, TickTimeStats};
    use mimic_core::spatial::{Iso3, Vec2, Vec3};
    let params = RuntimeParams::for_backend(&mimic_core::runtime::Backend::Sim).unwrap();
    let sole = params.balance.sole;
    let mut figures = SimFigures::new(Vec::new(), &params, 0.01, None);
    // Ankles 0.1 m apart facing +x; each sole frame on the ground under its ankle.
    let ankle = |y: f64| Iso3::translation(0.0, y, -sole.sole_z_in_foot_m);
    let (left, right) = (ankle(0.05), ankle(-0.05));
    let on_ground = |a: &Iso3| Iso3::translation(a.translation.x, a.translation.y, 0.0);
    // The left sole presses on its inner (right) edge, the right one at its centre.
    let left_inner_edge =
        sole.centre_in_world(Foot::Left, &left) - Vec2::new(0.0, 0.5 * sole.width_m);
    let right_centre = sole.centre_in_world(Foot::Right, &right);
    let force_n = [1.0, 0.4];
    let all =
        (left_inner_edge * force_n[0] + right_centre * force_n[1]) / (force_n[0] + force_n[1]);
    let truth = GroundTruth {
        sole_force_n: force_n,
        cop_in_world: Some(all),
        sole_cop_in_world: [Some(left_inner_edge), Some(right_centre)],
        world_from_sole: [on_ground(&left), on_ground(&right)],
        world_from_torso: Iso3::translation(0.0, 0.0, 0.3),
        com_in_world: Vec3::new(0.0, 0.0, 0.26),
        torso_tilt_rad: 0.0,
        fallen: false,
    };
    let (input, output) = (TickInput::empty(), TickOutput::empty());
    figures.on_ground_truth(&input, &output, &truth).unwrap();
    let r = figures.report(TickTimeStats::default());
    assert!(
        r.cop_margin_m.min.abs() < 1e-9,
        "margin {} m",
        r.cop_margin_m.min
    );
}
