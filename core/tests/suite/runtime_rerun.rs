//! rerun logging of runs and replays: `session::run` with `rrd` set and `mimic replay --rrd`
//! write `.rrd` files that start with rerun's stream header (`RRF2` and the SDK version that
//! wrote it, 0.36.3) and end with its stream footer (`RRF2FOOT` 12 bytes before the end, so the
//! stream was closed cleanly). `scripts/check_rrd` reads such files back with the official
//! rerun tools (Python; not part of this suite).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use std::path::{Path, PathBuf};
use std::process::Command;

use mimic_core::runtime::Mode;
use mimic_core::session::{run, RunConfig};

fn asset(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../")).join(rel)
}

fn check_rrd(path: &Path) -> usize {
    let bytes = std::fs::read(path).unwrap();
    assert!(
        bytes.len() > 10_000,
        "{}: {} bytes",
        path.display(),
        bytes.len()
    );
    assert_eq!(&bytes[..4], b"RRF2", "file magic");
    assert_eq!(&bytes[4..7], &[0, 36, 3], "writer version");
    let n = bytes.len();
    assert_eq!(&bytes[n - 12..n - 4], b"RRF2FOOT", "stream footer");
    n
}

#[test]
fn run_and_replay_write_rrd_files() {
    let dir = std::env::temp_dir().join(format!("mimic-rerun-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let session = dir.join("session");
    let short = dir.join("short.rrd");
    let long = dir.join("run.rrd");
    let config = |rrd: &Path, duration_s: f64, record: Option<PathBuf>| RunConfig {
        source: asset("assets/mocap/cmu/subject07/07_05.bvh")
            .display()
            .to_string(),
        backend: mimic_core::runtime::Backend::Sim,
        mode: Mode::Predict,
        record,
        duration_s: Some(duration_s),
        models: vec![asset("assets/models/walking.json")],
        rrd: Some(rrd.to_path_buf()),
        ..RunConfig::default()
    };
    let a = run(&config(&short, 0.5, None), None, None).unwrap();
    let b = run(&config(&long, 2.5, Some(session.clone())), None, None).unwrap();
    assert!(b.report.ticks > 4 * a.report.ticks);
    let (n_short, n_long) = (check_rrd(&short), check_rrd(&long));
    assert!(
        n_long > 3 * n_short,
        "{n_long} bytes for {} ticks vs {n_short} for {}",
        b.report.ticks,
        a.report.ticks
    );

    // Export of the recorded session by the CLI.
    let exported = dir.join("replay.rrd");
    let out = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .arg("replay")
        .arg(&session)
        .arg("--check")
        .arg("--rrd")
        .arg(&exported)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["ticks"].as_u64(), Some(b.report.ticks));
    assert_eq!(report["mismatched_ticks"].as_u64(), Some(0));
    check_rrd(&exported);

    // A sink that cannot be opened is a typed error, not a panic.
    let bad = run(
        &config(&dir.join("no-such-dir").join("x.rrd"), 0.1, None),
        None,
        None,
    );
    assert!(bad.is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn simulate_writes_an_rrd_without_changing_the_run() {
    use mimic_core::kinematics::RobotModel;
    use mimic_core::runtime::simulate::{simulate_observed, Prediction, SimulateOptions};
    use mimic_core::session::rerun_log::RerunSink;
    let dir = std::env::temp_dir().join(format!("mimic-sim-rerun-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mut clip =
        mimic_core::mocap::load::load_clip(&asset("assets/mocap/cmu/subject07/07_01.bvh")).unwrap();
    // 1.5 s: standing and the first weight shift (the prediction-off run balances here).
    let keep = clip.frames.partition_point(|f| f.t_s <= 1.5);
    clip.frames.truncate(keep);
    let model = RobotModel::nao_v50().unwrap();
    let options = SimulateOptions {
        prediction: Prediction::Off,
        settle_s: 0.1,
        ..SimulateOptions::default()
    };
    let plain = simulate_observed(&model, &clip, &options, None, None).unwrap();
    let rrd = dir.join("simulate.rrd");
    let logged = mimic_core::session::simulate_to_rerun(
        &model,
        &clip,
        &options,
        None,
        &RerunSink::from_options(Some(&rrd), None),
    )
    .unwrap();
    assert_eq!(logged.ticks, plain.ticks);
    assert_eq!(logged.fell, plain.fell);
    assert_eq!(
        logged.zmp_margin_m, plain.zmp_margin_m,
        "the simulation is unchanged"
    );
    assert!(logged.ticks >= 150, "{} ticks", logged.ticks);
    check_rrd(&rrd);
    // A sink that cannot be opened is a typed error.
    let bad = mimic_core::session::simulate_to_rerun(
        &model,
        &clip,
        &options,
        None,
        &RerunSink::from_options(Some(&dir.join("no-such-dir").join("x.rrd")), None),
    );
    assert!(bad.is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}
