//! In-app frame-time measurement: CPU time of `WorkbenchApp::workbench_ui` per frame at
//! 1280×720 with everything visible (side by side, playing, all panels), on the wgpu
//! test renderer (software adapter). It prints the figure; the assertion is a generous
//! ceiling for unoptimised test builds on a shared machine, so the test catches
//! regressions by an order of magnitude, not jitter. Run with `--nocapture` to see it.

#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    reason = "test helpers outside #[test] fns: a failed setup fails the test"
)]

mod common;

use common::{harness, test_state};

#[test]
fn frame_time_at_720p() {
    let mut state = test_state();
    state.playback.playing = true;
    for k in 0..200 {
        let t = f64::from(k) * 0.01;
        state.traces.com.push(t, [t * 0.2, 0.01, 0.26]);
        state.traces.zmp_desired.push(t, [t * 0.2, 0.02, 0.0]);
        state.traces.zmp_measured.push(t, [t * 0.2, 0.0, 0.0]);
    }
    let mut h = harness(state, egui::vec2(1280.0, 720.0));
    // Warm up (pipelines, textures, fonts).
    h.run_steps(5);
    let mut samples = Vec::new();
    let mut scene = Vec::new();
    for _ in 0..60 {
        h.step();
        samples.push(h.state().frame_timer.last_ms);
        scene.push(h.state().frame_timer.scene_last_ms);
    }
    scene.sort_by(f64::total_cmp);
    let scene_median = scene[scene.len() / 2];
    samples.sort_by(f64::total_cmp);
    let median = samples[samples.len() / 2];
    let p90 = samples[samples.len() * 9 / 10];
    println!(
        "workbench CPU time per frame at 1280x720: median {median:.2} ms, p90 {p90:.2} ms \
         ({} frames); of which 3D scene build+encode+submit: median {scene_median:.2} ms",
        samples.len()
    );
    assert!(h.state().state.playback.playing);
    assert!(median < 100.0, "median {median} ms");
}
