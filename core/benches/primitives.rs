//! Per-frame cost of the online predictor (recognition + phase + velocity factor + stance
//! timeline + 1.2 s feature trajectory) on a CMU test clip, with the shipped walking model
//! (N = 20) alone and with the three-primitive database; learning the walking model, and
//! *learn this walk* on 20 s of one person's walk.
//!
//! Run: `cargo bench -p mimic-core --bench primitives`.
#![allow(
    clippy::unwrap_used,
    reason = "benchmark setup: missing data must stop the bench"
)]

use std::hint::black_box;
use std::path::{Path, PathBuf};

use criterion::{criterion_group, criterion_main, Criterion};
use mimic_core::mocap::load::load_clip;
use mimic_core::mocap::looping::LoopedPlayback;
use mimic_core::mocap::skeleton::HumanClip;
use mimic_core::mocap::stance::StanceParams;
use mimic_core::primitives::{
    learn_primitive, learn_this_walk, LearnOptions, Predictor, PredictorOptions, PrimitiveDatabase,
};

fn root(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

fn bench_predictor(c: &mut Criterion) {
    let clip = load_clip(&root("assets/mocap/cmu/subject07/07_03.bvh")).unwrap();
    let models = |names: &[&str]| -> PrimitiveDatabase {
        let paths: Vec<PathBuf> = names
            .iter()
            .map(|n| root(&format!("assets/models/{n}.json")))
            .collect();
        PrimitiveDatabase::load(&paths).unwrap()
    };
    for (label, db) in [
        ("walking_n20", models(&["walking"])),
        ("database_3", models(&["walking", "standing", "squatting"])),
    ] {
        let mut pred = Predictor::new(db, clip.rate_hz, PredictorOptions::default()).unwrap();
        let mut i = 0usize;
        c.bench_function(&format!("predictor_step_{label}"), |b| {
            b.iter(|| {
                let f = &clip.frames[i % clip.frames.len()];
                i += 1;
                if i.is_multiple_of(clip.frames.len()) {
                    pred.reset();
                }
                black_box(pred.step(black_box(f)).map(|p| p.changes.len()).ok())
            })
        });
    }
    let train: Vec<_> = [1, 2, 4, 6, 8, 10]
        .iter()
        .map(|i| {
            let p = root(&format!("assets/mocap/cmu/subject07/07_{i:02}.bvh"));
            (p.display().to_string(), load_clip(&p).unwrap())
        })
        .collect();
    let mut g = c.benchmark_group("learn");
    g.sample_size(10);
    g.bench_function("learn_walking_6_clips_n20_k30", |b| {
        b.iter(|| {
            black_box(
                learn_primitive(&train, &LearnOptions::default(), &mut |_, _| {})
                    .unwrap()
                    .1
                    .n_frames,
            )
        })
    });
    // Learn this walk: 20 s of one person walking (CMU 12_02, 5.6 s, played on in its
    // phase-matched loop as the workbench plays it), the workbench's action.
    let walk = looped_walk(&root("assets/mocap/cmu/subject12/12_02.bvh"), 20.0);
    g.bench_function("learn_this_walk_20_s", |b| {
        b.iter(|| {
            black_box(
                learn_this_walk(&walk, 0.0, walk.duration_s(), "this walk")
                    .unwrap()
                    .1
                    .n_cycles,
            )
        })
    });
    g.finish();
}

/// `duration_s` of a clip played on in its phase-matched loop (the performer carried on).
fn looped_walk(path: &Path, duration_s: f64) -> HumanClip {
    let clip = load_clip(path).unwrap();
    let mut playback = LoopedPlayback::of_clip(&clip, &StanceParams::default());
    let n = (duration_s * clip.rate_hz) as usize;
    let mut frame = clip.frames[0].clone();
    let mut frames = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 / clip.rate_hz;
        let _step = playback.frame(&clip, t, &mut frame);
        let mut f = frame.clone();
        f.t_s = t;
        frames.push(f);
    }
    HumanClip {
        frames,
        contacts: None,
        ..clip
    }
}

criterion_group!(benches, bench_predictor);
criterion_main!(benches);
