//! The one harness helper of the UI tests: a fixed-size eframe harness on the wgpu test
//! renderer (software adapters preferred), the workbench on a bundled CMU clip, the
//! frame timer hidden (its numbers vary) and playback paused. Snapshot thresholds come
//! from `app/kittest.toml`.

#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    reason = "test helpers outside #[test] fns: a failed setup fails the test"
)]
#![allow(dead_code, reason = "each test binary uses a different subset")]

use egui_kittest::Harness;
use mimic_workbench::{theme, WorkbenchApp, WorkbenchState};

/// Bundled walking clip used by the UI tests.
pub fn clip_path() -> std::path::PathBuf {
    mimic_workbench::state::repo_root().join("assets/mocap/cmu/subject07/07_01.bvh")
}

/// State on the bundled clip, with its offline analysis (retargeting, prediction) done.
pub fn test_state() -> WorkbenchState {
    let path = clip_path();
    let clip = mimic_core::mocap::load::load_clip(&path).expect("bundled clip loads");
    let mut s = WorkbenchState::with_clip(&path, clip).expect("clip has frames");
    s.wait_for_analysis();
    s
}

/// Steps the harness (with short sleeps: the control loop runs on its own thread) until
/// `done` holds; panics after `timeout`.
pub fn run_until(
    h: &mut Harness<'static, WorkbenchApp>,
    timeout: std::time::Duration,
    what: &str,
    done: impl Fn(&WorkbenchApp) -> bool,
) {
    let start = std::time::Instant::now();
    while !done(h.state()) {
        assert!(start.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(std::time::Duration::from_millis(10));
        h.run();
    }
}

/// The harness: workbench app, `size` points, wgpu renderer.
pub fn harness(state: WorkbenchState, size: egui::Vec2) -> Harness<'static, WorkbenchApp> {
    Harness::builder()
        .with_size(size)
        .with_pixels_per_point(1.0)
        .with_context_setup(theme::apply)
        .wgpu()
        .build_eframe(move |cc| {
            let mut app = WorkbenchApp::new(cc, state);
            app.show_frame_time = false;
            app
        })
}
