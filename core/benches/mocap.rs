//! Motion-input benchmarks: BVH parse throughput on a CMU trial, stance estimation per frame.
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use mimic_core::mocap::bvh;
use mimic_core::mocap::stance::{StanceEstimator, StanceParams};

fn bench(c: &mut Criterion) {
    let text = include_str!("../../assets/mocap/cmu/subject07/07_05.bvh");
    let mut g = c.benchmark_group("bvh");
    g.throughput(Throughput::Bytes(text.len() as u64));
    g.bench_function("parse_cmu_07_05", |b| {
        b.iter(|| bvh::parse_str(std::hint::black_box(text), "07_05.bvh"))
    });
    g.finish();
    let clip = match bvh::parse_str(text, "07_05.bvh") {
        Ok(c) => c,
        Err(e) => panic!("{e}"),
    };
    let mut est = StanceEstimator::new(StanceParams::default());
    let mut i = 0usize;
    c.bench_function("stance_update_per_frame", |b| {
        b.iter(|| {
            i = (i + 1) % clip.frames.len();
            est.update(std::hint::black_box(&clip.frames[i]))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
