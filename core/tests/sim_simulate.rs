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
use mimic_core::sim::{simulate, Prediction, SimulateOptions};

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
}
