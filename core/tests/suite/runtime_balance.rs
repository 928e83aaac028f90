//! The balance stage in the runtime loop (on unless `kinematic_only`): CMU walking in predict mode on
//! the simulated NAO, the imitation controller (preview control, CoM-ZMP feedback, PSEM)
//! producing the leg targets while the mapping keeps the arms; the predicted lifts reach
//! the planner; the session replays bit for bit.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use std::path::{Path, PathBuf};

use mimic_core::robot::safety::SafetyMode;
use mimic_core::runtime::Mode;
use mimic_core::session::record::read_records;
use mimic_core::session::replay::replay;
use mimic_core::session::{run, RunConfig};

fn asset(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../")).join(rel)
}

fn run_clip(dir: &Path, name: &str, balance: bool, duration_s: f64) -> PathBuf {
    let params = dir.join(format!("{name}.toml"));
    std::fs::write(&params, format!("kinematic_only = {}\n", !balance)).unwrap();
    let session = dir.join(name);
    let config = RunConfig {
        source: asset("assets/mocap/cmu/subject07/07_05.bvh")
            .display()
            .to_string(),
        backend: mimic_core::runtime::Backend::Sim,
        mode: Mode::Predict,
        record: Some(session.clone()),
        duration_s: Some(duration_s),
        params_files: vec![params],
        models: vec![asset("assets/models/walking.json")],
        ..RunConfig::default()
    };
    run(&config, None, None).unwrap();
    session
}

#[test]
fn balance_stage_runs_in_the_loop_and_replays_bit_for_bit() {
    let dir = std::env::temp_dir().join(format!("mimic-balance-loop-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // The whole walk (4.3 s, as recorded: its first lift comes 0.36 s in). Regression: before
    // the planner's capture-point lift conditions the robot fell later in this
    // walk, so only its first 2 s were run.
    let duration_s = 4.3;
    let on_read = read_records(&run_clip(&dir, "on", true, duration_s)).unwrap();
    let off_read = read_records(&run_clip(&dir, "off", false, duration_s)).unwrap();
    let (on, off): (Vec<_>, Vec<_>) = (on_read.ticks().collect(), off_read.ticks().collect());
    assert!(on.len() > 180, "{} ticks", on.len());

    // The stage is active from the first frame on, and off when not asked for.
    let active = on.iter().filter(|(_, o)| o.balance.active).count();
    assert!(active + 5 >= on.len(), "{active} of {} ticks", on.len());
    assert!(off.iter().all(|(_, o)| !o.balance.active));
    assert!(on.iter().all(|(_, o)| o.balance.errors == 0));

    // It changes the leg targets (the planner's CoM), not only passes the mapping through.
    let leg = 7..18; // LHipYawPitch .. RAnkleRoll in the LoLA order
    let max_leg_diff = on
        .iter()
        .zip(&off)
        .flat_map(|((_, a), (_, b))| {
            leg.clone()
                .map(move |j| (a.target_rad[j] - b.target_rad[j]).abs())
        })
        .fold(0.0, f64::max);
    assert!(
        max_leg_diff > 1e-3,
        "leg targets differ by {max_leg_diff} rad at most"
    );

    // Predicted DS→SS changes reach the planner once walking is recognised.
    assert!(on.iter().any(|(_, o)| o.balance.predicted_lifts > 0));

    // Balanced: the robot stays up and, standing on both feet before the first step, its
    // measured ZMP is inside the support polygon.
    if let Some((i, o)) = on.iter().find(|(_, o)| o.safety.mode == SafetyMode::Fallen) {
        let around: Vec<String> = on
            .iter()
            .filter(|(_, p)| (p.time_s - o.time_s).abs() < 0.6)
            .step_by(5)
            .map(|(inp, p)| {
                format!(
                    "t {:.2} human {:?} robot {:?} margin {:?} zmp_d {:?} zmp_m {:?} com_d {:?} com_m {:?} stiff {:.2} tilt {:?}",
                    p.time_s, p.stance, p.balance.robot_stance, p.balance.zmp_margin_m,
                    p.balance.zmp_desired_in_world, p.balance.zmp_measured_in_world,
                    p.balance.com_desired_in_world, p.balance.com_measured_in_world,
                    p.safety.stiffness_scale, inp.robot.imu.torso_angles_rad
                )
            })
            .collect();
        panic!(
            "fell at {:.2} s (tick {}):\n{}",
            o.time_s,
            i.tick,
            around.join("\n")
        );
    }
    let early: Vec<f64> = on
        .iter()
        .take(100)
        .skip(20)
        .filter_map(|(_, o)| o.balance.zmp_margin_m)
        .collect();
    assert!(early.len() > 50);
    assert!(early.iter().all(|&m| m > 0.0), "{early:?}");

    // Deterministic: the recorded session replays bit for bit.
    let report = replay(&dir.join("on"), true).unwrap();
    assert_eq!(report.mismatched_ticks, 0, "{:?}", report.first_mismatch);
    assert_eq!(report.ticks as usize, on.len());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The committed recorded demo session (`scripts/record-demo` makes it) replays bit for bit,
/// and the clip-only demo session is refused by replay with an error that says what it is
/// and how to record one.
#[test]
fn the_recorded_demo_session_replays_bit_for_bit() {
    let report = replay(&asset("sessions/demo-recorded"), true).unwrap();
    assert!(report.ticks >= 290, "{report:?}");
    assert_eq!(report.mismatched_ticks, 0, "{:?}", report.first_mismatch);
    assert_eq!(report.skipped_tail_bytes, 0);
    let read = read_records(&asset("sessions/demo-recorded")).unwrap();
    let (_, last) = read.ticks().last().unwrap();
    assert_eq!(last.mode, Mode::Predict);
    assert!(last.balance.active, "the demo runs balanced");
    let e = replay(&asset("sessions/demo"), true).unwrap_err();
    let text = e.to_string();
    assert!(
        matches!(e, mimic_core::session::SessionError::NotRecorded { .. }),
        "{text}"
    );
    assert!(
        text.contains("clip-only session") && text.contains("--record"),
        "{text}"
    );
}
