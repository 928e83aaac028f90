//! Criterion benchmark of one full control tick of the runtime pipeline on NAO V50, one
//! core: stance estimation → HMM recognition and prediction → prediction check → CLIK mapping
//! → balance stage (stance-phase planner with preview control, CoM-ZMP feedback from the
//! FSRs and IMU, footholds, timed swing, PSEM whole body) → safety.
//!
//! The ticks are those of a simulated walk (CMU 07_01 from standing, `mimic simulate`'s loop on
//! the simulated NAO): every recorded input, with the simulated foot loads, IMU and joint
//! readings of that walk, is replayed in order through a fresh pipeline built as that run
//! built its own, so each timed tick is one the robot ran, stance changes included. The
//! recording is replayed from its start whenever it runs out (the rebuild is not timed).
//! Predict mode with the bundled walking primitive, and direct mode (the reference delayed by
//! the preview length) for comparison. Goal: the full tick at most 100 µs median.
//!
//! Also the LoLA wire work of one cycle on one of that walk's states: decoding the 896-byte
//! state frame and encoding the command answer.
//!
//! Run: `cargo bench -p mimic-core --bench runtime`.

#![allow(clippy::unwrap_used, clippy::expect_used)] // bench code: a failure should panic with its message

mod common;

use std::time::{Duration, Instant};

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use mimic_core::robot::lola::{
    decode_command, decode_state, encode_command, encode_state_frame, BatteryLayout, ChargingFlag,
    LOLA_STATE_FRAME_BYTES,
};
use mimic_core::robot::RobotState;
use mimic_core::runtime::simulate::Prediction;
use mimic_core::runtime::TickOutput;

fn bench(c: &mut Criterion) {
    for (name, prediction) in [
        ("runtime_tick_predict_hmm_walk", Prediction::Model),
        ("runtime_tick_direct_walk", Prediction::Off),
    ] {
        let walk = common::record_walk(prediction);
        let ticks = walk.inputs.len();
        // What the timed ticks are: a walk the robot survived, balanced, with foot loads
        // that change as it steps.
        assert!(!walk.fell, "{name}: the recorded walk fell");
        assert!(
            walk.balance_ticks * 10 >= ticks * 9,
            "{name}: balance stage ran {} of {ticks} ticks",
            walk.balance_ticks
        );
        assert!(
            walk.lifts.1 >= 3,
            "{name}: the robot stepped after {} of {} human lifts",
            walk.lifts.1,
            walk.lifts.0
        );
        let load_changes = walk
            .inputs
            .windows(2)
            .filter(|w| {
                let loaded = |i: usize| {
                    // Over half a kilogram on a foot: a foot on the ground.
                    let f = &w[i].robot.fsr;
                    [f.left.total_kg() > 0.5, f.right.total_kg() > 0.5]
                };
                loaded(0) != loaded(1)
            })
            .count();
        assert!(
            load_changes >= 6,
            "{name}: {load_changes} foot load changes"
        );
        eprintln!(
            "{name}: {ticks} recorded ticks, {} with the balance stage, {load_changes} foot load changes, {} of {} human lifts followed",
            walk.balance_ticks, walk.lifts.1, walk.lifts.0
        );

        let mut pipeline = walk.pipeline();
        let mut output = TickOutput::empty();
        let mut next = 0usize;
        c.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let mut elapsed = Duration::ZERO;
                let mut left = iters;
                while left > 0 {
                    if next == ticks {
                        pipeline = walk.pipeline();
                        next = 0;
                    }
                    let run = left.min((ticks - next) as u64) as usize;
                    let start = Instant::now();
                    for input in &walk.inputs[next..next + run] {
                        pipeline.tick(input, &mut output);
                        black_box(&output);
                    }
                    elapsed += start.elapsed();
                    next += run;
                    left -= run as u64;
                }
                elapsed
            })
        });
    }
}

fn bench_lola(c: &mut Criterion) {
    let walk = common::record_walk(Prediction::Off);
    // A state and a command from the middle of the walk (feet loaded, joints moving).
    let middle = walk.inputs.len() / 2;
    let state = walk.inputs[middle].robot.clone();
    let command = walk.commands[middle];
    let mut scratch = Vec::new();
    let mut frame = [0u8; LOLA_STATE_FRAME_BYTES];
    encode_state_frame(&state, BatteryLayout::default(), &mut scratch, &mut frame).unwrap();
    let mut decoded = RobotState::default();
    decode_state(
        &frame,
        BatteryLayout::default(),
        ChargingFlag::default(),
        &mut decoded,
    )
    .unwrap();
    assert_eq!(
        decoded.fsr.as_array().map(|v| v as f32),
        state.fsr.as_array().map(|v| v as f32)
    );
    c.bench_function("lola_state_decode_896_bytes", |b| {
        b.iter(|| {
            decode_state(
                black_box(&frame),
                BatteryLayout::default(),
                ChargingFlag::default(),
                &mut decoded,
            )
            .unwrap()
        })
    });
    let mut buf = Vec::with_capacity(1024);
    let mut echo = command;
    c.bench_function("lola_command_encode", |b| {
        b.iter(|| encode_command(black_box(&command), &mut buf).unwrap())
    });
    decode_command(&buf, &mut echo).unwrap();
    assert_eq!(
        echo.stiffness.map(|v| v as f32),
        command.stiffness.map(|v| v as f32)
    );
}

criterion_group!(benches, bench, bench_lola);
criterion_main!(benches);
