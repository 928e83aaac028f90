//! HMM benchmarks on the oracle data (14 sequences x 300 frames x 30 dims, N = 20 periodic
//! states; hmmlearn 0.3.3 takes 0.257 s per EM iteration on one thread here).
//!
//! Run: `cargo bench -p mimic-core --bench hmm`. The single-thread figures are the ones to
//! compare with hmmlearn (set `RAYON_NUM_THREADS=1` to pin the parallel variant to one thread).
#![allow(
    clippy::unwrap_used,
    reason = "benchmark setup: missing golden data must stop the bench"
)]

use std::hint::black_box;
use std::path::{Path, PathBuf};

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use mimic_core::hmm::{read_init_json, read_sequences_csv, FitOptions, Gmr, OnlineFilter};

fn golden(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/golden/oracle")
        .join(name)
}

fn bench_hmm(c: &mut Criterion) {
    let data = read_sequences_csv(&golden("walk_data.csv")).unwrap();
    let init = read_init_json(&golden("walk_init.json")).unwrap();
    let single = FitOptions::default();
    let parallel = FitOptions {
        parallel: true,
        ..FitOptions::default()
    };
    let mut g = c.benchmark_group("hmm");
    g.sample_size(30);
    g.bench_function("baum_welch_iteration_1thread", |b| {
        b.iter_batched(
            || init.clone(),
            |mut h| black_box(h.em_step(&data, &single).unwrap()),
            BatchSize::SmallInput,
        )
    });
    g.bench_function("baum_welch_iteration_rayon", |b| {
        b.iter_batched(
            || init.clone(),
            |mut h| black_box(h.em_step(&data, &parallel).unwrap()),
            BatchSize::SmallInput,
        )
    });
    g.bench_function("score_all_sequences", |b| {
        b.iter(|| black_box(init.log_likelihood(&data).unwrap()))
    });
    let seq = data.sequence(0);
    g.bench_function("viterbi_300_frames", |b| {
        b.iter(|| black_box(init.viterbi(&seq).unwrap()))
    });
    g.finish();

    // online filter step at N = 20, D = 30 (forward + window + online Viterbi)
    let mut f = OnlineFilter::new(&init, 60, 120).unwrap();
    let frames: Vec<&[f64]> = (0..data.len_of(0)).map(|t| data.frame(0, t)).collect();
    let mut i = 0usize;
    c.bench_function("hmm/online_filter_step_n20_d30", |b| {
        b.iter(|| {
            let x = frames[i % frames.len()];
            i += 1;
            black_box(f.step(black_box(x)).unwrap())
        })
    });

    // GMR query on the 20-component [t, 30 dims] joint of the temporal Gaussians
    let tg = {
        let mut times = Vec::new();
        for s in 0..data.n_sequences() {
            let v = init.viterbi(&data.sequence(s)).unwrap();
            times.push(mimic_core::hmm::cycle_times_s(
                &v.states,
                1.0 / 60.0,
                0,
                Some(1.0),
            ));
        }
        mimic_core::hmm::TemporalGaussians::from_hmm(
            &init,
            &data,
            &times,
            Default::default(),
            1e-6,
            Some(1.0),
        )
        .unwrap()
    };
    let gmr: Gmr = tg.gmr().unwrap();
    c.bench_function("hmm/gmr_predict_k20_d30", |b| {
        b.iter(|| black_box(gmr.predict(black_box(&[0.37])).unwrap()))
    });
}

criterion_group!(benches, bench_hmm);
criterion_main!(benches);
