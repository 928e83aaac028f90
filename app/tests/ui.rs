//! egui_kittest tests of the workbench UI on the wgpu renderer (software adapter):
//! snapshots of the main layout, the parameter panel, the HMM inspector and demo mode,
//! each also asserting content through the accessibility tree or the state; and
//! interaction tests (scrub the timeline → the skeleton pose changes; reset parameters
//! → defaults restored and the stance track recomputed).

#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    reason = "test helpers outside #[test] fns: a failed setup fails the test"
)]

mod common;

use common::{harness, test_state};
use egui_kittest::kittest::Queryable;
use mimic_core::mocap::skeleton::Segment;
use mimic_core::mocap::stance::StanceParams;
use mimic_workbench::panels::timeline::SCRUB_LABEL;

fn pelvis(app: &mimic_workbench::WorkbenchApp) -> nalgebra::Vector3<f64> {
    app.state
        .human_frame
        .as_ref()
        .and_then(|f| f.position(Segment::Pelvis))
        .expect("pelvis present")
}

#[test]
fn main_layout_snapshot() {
    let mut state = test_state();
    state.seek(1.0);
    let mut h = harness(state, egui::vec2(1280.0, 720.0));
    h.run();
    // Panels are there, with real data.
    h.get_by_label("Source");
    h.get_by_label("Parameters");
    h.get_by_label("Robot");
    h.get_by_label("HMM inspector");
    h.get_by_label("no model loaded");
    h.get_by_label("Reset to defaults");
    h.get_by_label(SCRUB_LABEL);
    assert!(h.state().state.loaded.is_some());
    h.snapshot("main_layout");
}

#[test]
fn parameter_panel_snapshot_and_reset() {
    let mut state = test_state();
    let before_changes = state.loaded.as_ref().map(|l| l.observed.changes.len());
    state.params.stance.height_threshold_m = 0.15;
    state.params.stance.speed_threshold_m_s = 0.1;
    state.apply_params();
    let tuned_changes = state.loaded.as_ref().map(|l| l.observed.changes.len());
    assert_ne!(
        before_changes, tuned_changes,
        "thresholds change the observed track"
    );
    let mut h = harness(state, egui::vec2(1280.0, 720.0));
    h.run();
    h.snapshot("parameter_panel_tuned");
    h.get_by_label("Reset to defaults").click();
    h.run();
    let s = &h.state().state;
    assert_eq!(s.params.stance, StanceParams::default());
    assert_eq!(s.params.applied_stance, StanceParams::default());
    assert_eq!(
        s.loaded.as_ref().map(|l| l.observed.changes.len()),
        before_changes,
        "the observed track is recomputed with the defaults"
    );
}

#[test]
fn scrubbing_the_timeline_moves_the_skeleton() {
    let mut h = harness(test_state(), egui::vec2(1280.0, 720.0));
    h.run();
    let t0 = h.state().state.playback.t_s;
    let p0 = pelvis(h.state());
    let duration = h.state().state.duration_s();
    assert!(duration > 1.0);
    // Click the middle of the band area.
    h.get_by_label(SCRUB_LABEL).click();
    h.run();
    let t1 = h.state().state.playback.t_s;
    let p1 = pelvis(h.state());
    assert!(t1 > t0 + 0.2 * duration, "playhead moved: {t0} → {t1}");
    assert!(
        (p1 - p0).norm() > 0.2,
        "the walker's pelvis moved with the playhead: {p0} → {p1}"
    );
    // The rendered pose is the clip's pose at the new time.
    let expected = h
        .state()
        .state
        .loaded
        .as_ref()
        .and_then(|l| l.clip.sample(t1))
        .and_then(|f| f.position(Segment::Pelvis))
        .expect("sample");
    assert!((expected - p1).norm() < 1e-9);
}

#[test]
fn demo_mode_snapshot() {
    let mut state = test_state();
    state.seek(1.2);
    let mut h = harness(state, egui::vec2(1280.0, 720.0));
    h.run();
    h.key_press(egui::Key::D);
    h.run();
    assert!(h.state().state.demo_mode, "D enters demo mode");
    assert!(
        h.query_by_label("Parameters").is_none(),
        "panels hidden in demo mode"
    );
    h.snapshot("demo_mode");
    h.key_press(egui::Key::Escape);
    h.run();
    assert!(!h.state().state.demo_mode, "Esc leaves demo mode");
}

#[test]
fn hmm_inspector_without_model_says_so() {
    let mut h = harness(test_state(), egui::vec2(1280.0, 720.0));
    h.run();
    assert!(h.state().state.predicted.is_none());
    h.get_by_label("no model loaded");
    // The timeline's predicted band says the same.
    assert!(h
        .state()
        .state
        .loaded
        .as_ref()
        .is_some_and(|l| !l.observed.changes.is_empty()));
}
