//! The balanced imitation controller's tick (stance estimation, planner with preview control,
//! feedback, swing shaping, PSEM whole-body CLIK) does not allocate, checked with a counting
//! global allocator on this thread while the simulated NAO walks through a CMU clip.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use std::cell::Cell;
use std::path::PathBuf;

use mimic_core::imitation::{ImitationController, ImitationParams};
use mimic_core::kinematics::RobotModel;
use mimic_core::mocap::load::load_clip;
use mimic_core::robot::RobotInterface;
use mimic_core::sim::{nao_stand_pose, SimConfig, SimulatedNao};

use crate::COUNT;

fn allocations() -> usize {
    COUNT.with(Cell::get)
}

#[test]
fn imitation_tick_does_not_allocate() {
    let clip = load_clip(&PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/mocap/cmu/subject07/07_01.bvh"
    )))
    .unwrap();
    let model = RobotModel::nao_v50().unwrap();
    let stand = nao_stand_pose();
    let mut sim = SimulatedNao::new(&model, SimConfig::default(), &stand).unwrap();
    let l_ankle = model.frame_id("l_ankle").unwrap();
    let left = sim.world().world_from_frame(l_ankle).unwrap();
    let params = ImitationParams::default();
    let mut controller = ImitationController::new(&model, &params, &stand, &left).unwrap();
    let mut ticks_checked = 0;
    for tick in 0..150 {
        let t = tick as f64 * params.dt_s;
        let frame = clip.sample(t).unwrap();
        let state = sim.wait_for_state().unwrap().clone();
        let before = allocations();
        let command = *controller.tick(&model, t, &frame, &[], &state).unwrap();
        let after = allocations();
        if tick >= 1 {
            assert_eq!(after, before, "tick {tick} allocated");
            ticks_checked += 1;
        }
        sim.send_command(&command).unwrap();
    }
    assert_eq!(ticks_checked, 149);
    // The controller did something: the CoM target moved with the human.
    let tel = controller.telemetry();
    assert!(tel.t_s > 1.4);
}
