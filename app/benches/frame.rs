//! Criterion benchmark of one workbench frame at 1280×720 with everything visible (side by
//! side, playing, all panels open, HMM overlay, ZMP/CoM traces) on the default adapter
//! (lavapipe on a machine without a GPU), run as eframe would run it without a window
//! system ([`mimic_workbench::snapshot::HeadlessWindow`]).
//!
//! * `workbench_ui_cpu_720p`: the CPU time of `WorkbenchApp::workbench_ui` (the workbench's
//!   own work: panels, plots, composing and encoding the 3D scene, submitting it), as the
//!   frame timer measures it; the goal is at most 8 ms.
//! * `workbench_frame_wall_720p`: the whole frame's wall time (UI, egui tessellation and
//!   paint, the 3D pass), the adapter drained after each frame. On a software adapter the
//!   rasteriser shares the CPU cores with the UI, so this is mostly rasterising time.
//!
//! Run: `cargo bench -p mimic-workbench --bench frame`.

#![allow(clippy::unwrap_used, clippy::expect_used)] // bench code: a failure should panic with its message

use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion};
use mimic_workbench::snapshot::HeadlessRenderer;
use mimic_workbench::{WorkbenchApp, WorkbenchState};

fn app() -> WorkbenchApp {
    let path = mimic_workbench::state::repo_root().join("assets/mocap/cmu/subject07/07_01.bvh");
    let clip = mimic_core::mocap::load::load_clip(&path).expect("bundled clip loads");
    let mut state = WorkbenchState::with_clip(&path, clip).expect("clip has frames");
    state.wait_for_analysis();
    state.playback.playing = true;
    for k in 0..200 {
        let t = f64::from(k) * 0.01;
        state.traces.com.push(t, [t * 0.2, 0.01, 0.26]);
        state.traces.zmp_desired.push(t, [t * 0.2, 0.02, 0.0]);
        state.traces.zmp_measured.push(t, [t * 0.2, 0.0, 0.0]);
    }
    let mut app = WorkbenchApp::from_state(state);
    app.show_frame_time = false;
    app
}

fn bench(c: &mut Criterion) {
    let headless = HeadlessRenderer::new().expect("a wgpu adapter");
    eprintln!(
        "adapter {} / {:?}",
        headless.adapter_info.name, headless.adapter_info.backend
    );
    let mut app = app();
    let mut window = headless.window([1280, 720]);
    // Warm up (pipelines, textures, fonts).
    for _ in 0..10 {
        window.frame(&mut app, 1.0 / 60.0);
    }
    headless.wait_idle().expect("drain");
    let mut g = c.benchmark_group("workbench");
    g.sample_size(20);
    g.bench_function("workbench_ui_cpu_720p", |b| {
        b.iter_custom(|iters| {
            let mut ui = Duration::ZERO;
            for _ in 0..iters {
                window.frame(&mut app, 1.0 / 60.0);
                ui += Duration::from_secs_f64(app.frame_timer.last_ms * 1e-3);
            }
            headless.wait_idle().expect("drain");
            ui
        })
    });
    g.bench_function("workbench_frame_wall_720p", |b| {
        b.iter_custom(|iters| {
            let start = Instant::now();
            for _ in 0..iters {
                window.frame(&mut app, 1.0 / 60.0);
                headless.wait_idle().expect("drain");
            }
            start.elapsed()
        })
    });
    g.finish();
    assert!(app.state.playback.t_s > 1.0, "playback advanced");
}

criterion_group!(benches, bench);
criterion_main!(benches);
