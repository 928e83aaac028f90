//! Balance benchmarks: one preview-control tick (both axes, ring-buffer window), the gain
//! computation (DARE + preview gains) for NAO and Kajita's 2003 case, one planner tick and
//! one CoM-ZMP feedback tick.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use mimic_core::balance::feedback::{ComZmpFeedback, FeedbackInput, FeedbackParams};
use mimic_core::balance::filter::FilterParams;
use mimic_core::balance::planner::{PlannerInput, PlannerParams, StanceChange, StancePlanner};
use mimic_core::balance::preview::{PreviewController, PreviewGains, PreviewParams, ZmpRefRing};
use mimic_core::balance::support::SoleGeometry;
use mimic_core::balance::Stance;
use mimic_core::spatial::{Iso3, Vec2, Vec3};
use std::time::Duration;

fn preview_step(c: &mut Criterion) {
    let params = PreviewParams::default();
    let mut ctrl = PreviewController::new(&params).unwrap_or_else(|e| panic!("{e}"));
    let n = ctrl.n_preview();
    let mut ring = ZmpRefRing::new(n + 1, Vec2::zeros());
    let mut k = 0usize;
    let reference = |k: usize| {
        Vec2::new(
            0.04 * (k / 50) as f64,
            if (k / 50).is_multiple_of(2) {
                0.05
            } else {
                -0.05
            },
        )
    };
    for j in 0..=n {
        ring.set(j, reference(j));
    }
    c.bench_function("preview_step_xy_nao_N120", |b| {
        b.iter(|| {
            let s = ctrl
                .step_ring(black_box(&ring))
                .unwrap_or_else(|e| panic!("{e}"));
            ring.advance(reference(k + n + 1));
            k += 1;
            if k > 100_000 {
                k = 0;
            }
            black_box(s)
        })
    });
}

fn gains(c: &mut Criterion) {
    let nao = PreviewParams::default();
    c.bench_function("preview_gains_nao_dt0.01_N120", |b| {
        b.iter(|| black_box(PreviewGains::compute(black_box(&nao))))
    });
    let kajita = PreviewParams {
        dt_s: 0.005,
        com_height_m: 0.814,
        preview_s: 1.6,
        ..PreviewParams::default()
    };
    c.bench_function("preview_gains_kajita2003_dt0.005_N320", |b| {
        b.iter(|| black_box(PreviewGains::compute(black_box(&kajita))))
    });
    let mut g = PreviewGains::compute(&nao).unwrap_or_else(|e| panic!("{e}"));
    let mut alt = nao;
    c.bench_function("preview_gains_recompute_in_place_nao", |b| {
        b.iter(|| {
            alt.com_height_m = if alt.com_height_m > 0.25 { 0.24 } else { 0.26 };
            black_box(g.recompute(black_box(&alt)))
        })
    });
}

fn planner_tick(c: &mut Criterion) {
    let mut p = StancePlanner::new(
        &PreviewParams::default(),
        &PlannerParams::default(),
        &SoleGeometry::default(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let l = Iso3::translation(0.0, 0.05, 0.045);
    let r = Iso3::translation(0.0, -0.05, 0.045);
    // Walking: 0.4 s single support, 0.2 s double support, predicted one step ahead.
    let stance_at = |t: f64| {
        let phase = t % 1.2;
        if phase < 0.4 {
            Stance::LS
        } else if (0.6..1.0).contains(&phase) {
            Stance::RS
        } else {
            Stance::DS
        }
    };
    let mut k = 0u64;
    let mut preds = [StanceChange {
        t_s: 0.0,
        stance: Stance::DS,
    }; 4];
    c.bench_function("planner_tick_walking_predicted", |b| {
        b.iter(|| {
            let t = k as f64 * 0.01;
            let base = (t / 0.6).floor() * 0.6;
            for (i, pr) in preds.iter_mut().enumerate() {
                let ts = base + 0.6 + if i % 2 == 0 { 0.0 } else { 0.4 } + 0.6 * (i / 2) as f64;
                *pr = StanceChange {
                    t_s: ts,
                    stance: stance_at(ts + 1e-6),
                };
            }
            let out = p
                .update(&PlannerInput {
                    t_s: t,
                    human_stance: stance_at(t),
                    com_target_in_world: Vec3::new(0.01, 0.0, 0.26),
                    world_from_left_foot: l,
                    world_from_right_foot: r,
                    predicted_changes: &preds,
                    footholds: [None; 2],
                    landing_pending: false,
                    capture_point_measured_in_world: None,
                    support_loaded: None,
                })
                .unwrap_or_else(|e| panic!("planner tick {k}: {e}"));
            k += 1;
            black_box(out)
        })
    });
}

fn feedback_tick(c: &mut Criterion) {
    let mut fb = ComZmpFeedback::new(
        &FeedbackParams::default(),
        &FilterParams::default(),
        0.01,
        0.26,
        9.81,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let input = FeedbackInput {
        com_vel_desired_m_s: Vec2::new(0.01, 0.0),
        com_desired_in_world: Vec2::new(0.02, 0.0),
        zmp_desired_in_world: Vec2::new(0.02, 0.001),
        com_measured_in_world: Vec2::new(0.021, 0.0),
        zmp_measured_in_world: Some(Vec2::new(0.019, 0.002)),
        standing: false,
    };
    c.bench_function("feedback_tick", |b| {
        b.iter(|| black_box(fb.update(black_box(&input))))
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(30)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    targets = preview_step, gains, planner_tick, feedback_tick
}
criterion_main!(benches);
