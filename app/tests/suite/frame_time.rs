//! Frame-time measurement at 1280×720 with everything visible (side by side, playing, all
//! panels open, HMM overlay, ZMP/CoM traces), on the default adapter (software ones
//! included; `WGPU_BACKEND=vulkan` picks lavapipe, `gl` llvmpipe). Frames run as eframe
//! would run them, without a window system ([`mimic_workbench::snapshot::HeadlessWindow`]):
//! the workbench UI, egui's tessellation, egui's wgpu paint of the window and the 3D scene,
//! submit. It prints
//! * the CPU time of `WorkbenchApp::workbench_ui` (median, p90) and its 3D part (compose
//!   the scene from the state / upload + encode / submit);
//! * the whole frame: process CPU time per frame over all threads (on a software adapter
//!   the rasteriser's threads are the "GPU"), from `/proc/self/stat`, and wall time per
//!   frame (the adapter drained at the end).
//!
//! It asserts that the frames ran and were timed, not how fast: the speed goal (UI CPU time
//! at most 8 ms) is the criterion benchmark `app/benches/frame.rs`, which `scripts/figures
//! bench` runs.

#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    reason = "test helpers outside #[test] fns: a failed setup fails the test"
)]

use crate::common::test_state;
use mimic_workbench::snapshot::HeadlessRenderer;
use mimic_workbench::WorkbenchApp;

/// CPU time of the whole process so far (all threads), seconds; `None` where
/// `/proc/self/stat` is not available.
fn process_cpu_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = s.get(s.rfind(')')? + 2..)?;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    // USER_HZ is 100 on Linux.
    Some((utime + stime) / 100.0)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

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
    let headless = HeadlessRenderer::new().expect("a wgpu adapter");
    let mut app = WorkbenchApp::from_state(state);
    app.show_frame_time = false;
    let mut window = headless.window([1280, 720]);
    // Warm up (pipelines, textures, fonts).
    for _ in 0..10 {
        window.frame(&mut app, 1.0 / 60.0);
    }
    headless.wait_idle().expect("drain");
    let frames = 120;
    let cpu0 = process_cpu_s();
    let wall0 = std::time::Instant::now();
    let (mut total, mut scene, mut compose, mut encode, mut submit) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut run_ui, mut tess, mut paint) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..frames {
        window.frame(&mut app, 1.0 / 60.0);
        let t = app.frame_timer;
        total.push(t.last_ms);
        scene.push(t.scene_last_ms);
        compose.push(t.compose_last_ms);
        encode.push(t.encode_last_ms);
        submit.push(t.submit_last_ms);
        let [a, b, c] = window.last_split_ms;
        run_ui.push(a);
        tess.push(b);
        paint.push(c);
    }
    headless.wait_idle().expect("drain");
    let wall_per_frame_ms = wall0.elapsed().as_secs_f64() * 1e3 / f64::from(frames);
    let cpu_per_frame_ms = process_cpu_s()
        .zip(cpu0)
        .map(|(b, a)| (b - a) * 1e3 / f64::from(frames));
    let mut sorted = total.clone();
    sorted.sort_by(f64::total_cmp);
    let p90 = sorted[sorted.len() * 9 / 10];
    let median_ui = median(&mut total);
    println!(
        "adapter {} / {:?}",
        headless.adapter_info.name, headless.adapter_info.backend
    );
    println!(
        "workbench_ui CPU time per frame at 1280x720: median {median_ui:.2} ms, p90 {p90:.2} ms \
         ({frames} frames); 3D part: median {:.2} ms (compose {:.2}, upload+encode {:.2}, \
         submit {:.2})",
        median(&mut scene),
        median(&mut compose),
        median(&mut encode),
        median(&mut submit),
    );
    println!(
        "whole frame (UI + tessellation + egui paint + 3D scene): process CPU {} ms/frame, \
         wall {wall_per_frame_ms:.2} ms/frame; medians: egui run_ui {:.2} ms (workbench_ui \
         inside), tessellate {:.2} ms, egui paint {:.2} ms",
        cpu_per_frame_ms.map_or("n/a".to_owned(), |c| format!("{c:.2}")),
        median(&mut run_ui),
        median(&mut tess),
        median(&mut paint),
    );
    assert!(app.state.playback.playing);
    assert!(app.state.playback.t_s > 1.0, "playback advanced");
    // The frame timer measured every frame (no time limit here: the speed goal is the
    // criterion benchmark `app/benches/frame.rs`).
    assert!(
        median_ui.is_finite() && median_ui > 0.0,
        "median {median_ui} ms"
    );
    assert!(
        scene.iter().all(|ms| ms.is_finite() && *ms >= 0.0),
        "3D part timed every frame"
    );
}
