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

/// State on the bundled clip.
pub fn test_state() -> WorkbenchState {
    let path = clip_path();
    let clip = mimic_core::mocap::load::load_clip(&path).expect("bundled clip loads");
    WorkbenchState::with_clip(&path, clip).expect("clip has frames")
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
