//! Criterion benchmark of one full control tick of the runtime pipeline on NAO V50, one
//! core: stance estimation → HMM recognition and prediction → CLIK mapping → balance stage
//! (stance-phase planner with preview control, CoM-ZMP feedback, PSEM whole body) → safety,
//! driven by CMU 07_01 on the 100 Hz robot clock (the clip loops), the robot state echoing
//! the last command. Direct mode without the balance stage for comparison. Goal:
//! the full tick at most 100 µs median.

#![allow(clippy::unwrap_used, clippy::expect_used)] // bench code: a failure should panic with its message

use std::path::PathBuf;

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use mimic_core::mocap::load::load_clip;
use mimic_core::primitives::PrimitiveDatabase;
use mimic_core::robot::RobotState;
use mimic_core::runtime::{Mode, Pipeline, RuntimeParams, TickInput, TickOutput};

fn asset(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/..")).join(rel)
}

fn bench(c: &mut Criterion) {
    let clip = load_clip(&asset("assets/mocap/cmu/subject07/07_01.bvh")).expect("clip");
    let db = PrimitiveDatabase::load(&[asset("assets/models/walking.json")]).expect("model");
    let duration_s = clip.duration_s();
    for (name, mode, balance) in [
        ("runtime_tick_direct", Mode::Direct, false),
        ("runtime_tick_predict_balance", Mode::Predict, true),
    ] {
        let params = RuntimeParams {
            kinematic_only: !balance,
            ..RuntimeParams::for_backend("sim").expect("sim layer")
        };
        let mut pipeline =
            Pipeline::nao_v50_with(params, mode, Some(db.clone())).expect("pipeline");
        let mut input = TickInput::empty();
        let mut output = TickOutput::empty();
        let mut state = RobotState::default();
        state.joints.position_rad = *pipeline.stand_pose_rad();
        state.imu.accelerometer_mps2 = [0.0, 0.0, 9.81];
        let mut tick: u64 = 0;
        let mut step = |pipeline: &mut Pipeline| {
            state.cycle = tick;
            state.time_s = tick as f64 * 0.01;
            input.set_robot(&state);
            input.tick = tick;
            let t = state.time_s % duration_s;
            let i = clip
                .frames
                .partition_point(|f| f.t_s <= t)
                .saturating_sub(1);
            input.mocap.clone_from(&clip.frames[i]);
            input.mocap.t_s = state.time_s;
            input.mocap_new = true;
            input.mocap_age_s = 0.0;
            pipeline.tick(&input, &mut output);
            state.joints.position_rad = output.command.position_rad;
            tick += 1;
            (output.balance.active, output.primitive.valid)
        };
        // Warm-up: retargeter settling, predictor window, balance stage built.
        let mut checks = (0, 0);
        for _ in 0..400 {
            let (active, valid) = step(&mut pipeline);
            checks.0 += usize::from(active);
            checks.1 += usize::from(valid);
        }
        assert_eq!(
            checks.0 > 300,
            balance,
            "balance stage active ticks {}",
            checks.0
        );
        assert_eq!(
            checks.1 > 300,
            mode == Mode::Predict,
            "ticks with a primitive {}",
            checks.1
        );
        c.bench_function(name, |b| b.iter(|| black_box(step(&mut pipeline))));
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
