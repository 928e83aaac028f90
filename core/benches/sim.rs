//! Simulated NAO benchmarks: one control tick of physics (10 physics steps of 1 ms; the
//! real-time factor is 10 ms divided by the median) during a walk, and standing (also with 1
//! and 4 solver substeps instead of 2, and with the whole robot as one multibody); and one
//! whole-body controller tick (PSEM + CLIK with the measured-CoM estimate).
//!
//! The walk: the commands the robot received in a simulated walk (CMU 07_01 from standing,
//! predict mode with the bundled walking primitive, `mimic simulate`'s loop) replayed on a
//! fresh simulated NAO, which repeats that walk's physics with its contact changes (feet
//! lifting, landing, rolling over an edge). A fresh robot (not timed) starts the replay again
//! when the commands run out.
//!
//! Run: `cargo bench -p mimic-core --bench sim`.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    reason = "test helpers: a panic is a test failure"
)]

mod common;

use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion};
use mimic_core::balance::wholebody::{WholeBodyController, WholeBodyInput, WholeBodyParams};
use mimic_core::balance::Stance;
use mimic_core::kinematics::{JointVec, RobotModel};
use mimic_core::robot::{RobotCommand, RobotInterface, LOLA_JOINT_NAMES};
use mimic_core::sim::{nao_stand_pose, SimConfig, SimulatedNao};
use mimic_core::spatial::{Vec2, Vec3};

/// Sole contact force above which a foot counts as on the ground (N).
const CONTACT_N: f64 = 0.5;

fn bench_physics_walk(c: &mut Criterion) {
    let walk = common::record_walk(mimic_core::runtime::simulate::Prediction::Model);
    assert!(!walk.fell, "the recorded walk fell");
    let commands = walk.commands;
    let fresh = || SimulatedNao::nao_v50(SimConfig::default()).unwrap();
    // The replay repeats the walk: count its contact changes and check it stays up.
    let mut sim = fresh();
    let mut contact_changes = 0usize;
    let mut contact = [true, true];
    for command in &commands {
        sim.wait_for_state().unwrap();
        sim.send_command(command).unwrap();
        let force = sim.sole_force_n();
        let now = [force[0] > CONTACT_N, force[1] > CONTACT_N];
        contact_changes += usize::from(now[0] != contact[0]) + usize::from(now[1] != contact[1]);
        contact = now;
    }
    assert!(!sim.has_fallen(), "the replayed walk fell");
    assert!(
        contact_changes >= 8,
        "the replayed walk changed sole contact {contact_changes} times"
    );
    eprintln!(
        "sim_physics_control_tick_10ms_walk: {} ticks of a walk, {contact_changes} sole contact changes",
        commands.len()
    );
    let mut sim = fresh();
    let mut next = 0usize;
    c.bench_function("sim_physics_control_tick_10ms_walk", |b| {
        b.iter_custom(|iters| {
            let mut elapsed = Duration::ZERO;
            let mut left = iters;
            while left > 0 {
                if next == commands.len() {
                    sim = fresh();
                    next = 0;
                }
                let run = left.min((commands.len() - next) as u64) as usize;
                let start = Instant::now();
                for command in &commands[next..next + run] {
                    sim.wait_for_state().unwrap();
                    sim.send_command(command).unwrap();
                }
                elapsed += start.elapsed();
                next += run;
                left -= run as u64;
            }
            elapsed
        })
    });
}

fn bench_physics_tick(c: &mut Criterion) {
    let command = RobotCommand {
        position_rad: nao_stand_pose(),
        stiffness: [1.0; 25],
        ..RobotCommand::default()
    };
    let cases = [
        ("", SimConfig::default()),
        // What the solver substeps cost (the default is 2): rapier rebuilds and factorises
        // the multibody mass matrices in each, which dominates the step (the
        // real-time factor).
        (
            "_solver_iterations_1",
            SimConfig {
                solver_iterations: 1,
                ..SimConfig::default()
            },
        ),
        (
            "_solver_iterations_4",
            SimConfig {
                solver_iterations: 4,
                ..SimConfig::default()
            },
        ),
        // The whole robot as one multibody (no impulse joints at the head and shoulders):
        // its mass matrix has 32 DoFs instead of 18 + 11 + 11 + 7.
        (
            "_single_multibody",
            SimConfig {
                impulse_joints: Vec::new(),
                ..SimConfig::default()
            },
        ),
    ];
    for (suffix, config) in cases {
        let mut sim = SimulatedNao::nao_v50(config).unwrap();
        c.bench_function(
            &format!("sim_physics_control_tick_10ms_standing{suffix}"),
            |b| {
                b.iter(|| {
                    sim.wait_for_state().unwrap();
                    sim.send_command(&command).unwrap();
                })
            },
        );
    }
}

fn bench_wholebody_tick(c: &mut Criterion) {
    let model = RobotModel::nao_v50().unwrap();
    let stand = nao_stand_pose();
    let mut q = JointVec::zeros(&model);
    for (name, v) in LOLA_JOINT_NAMES.iter().zip(stand) {
        q.set_by_name(&model, name, v).unwrap();
    }
    let left = mimic_core::spatial::Iso3::translation(0.0, 0.05, 0.04511);
    let mut wb = WholeBodyController::nao(&model, WholeBodyParams::default(), &q, &left).unwrap();
    let q_meas = q.clone();
    let mut k = 0u32;
    c.bench_function("wholebody_psem_clik_tick", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            let s = f64::from(k % 100) * 0.0002;
            let c_meas = wb
                .measured_com_in_world(&model, &q_meas, [0.0, 0.01], Vec2::new(0.01, 0.0))
                .unwrap();
            wb.step(
                &model,
                &WholeBodyInput {
                    stance: Stance::DS,
                    com_in_world: Vec3::new(0.0 + s, 0.01, c_meas.z),
                    swing_target: None,
                    swing_target_planned: false,
                    torso_orientation: None,
                    specified_rad: None,
                },
                0.01,
            )
            .unwrap()
        })
    });
}

criterion_group!(
    benches,
    bench_physics_walk,
    bench_physics_tick,
    bench_wholebody_tick
);
criterion_main!(benches);
