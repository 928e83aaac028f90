//! The per-tick calls (forward kinematics, CoM, CoM Jacobian, frame Jacobians, one CLIK
//! step) do not allocate: a counting global allocator checks it on this thread.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test/bench code: a failure should panic with its message

use std::cell::Cell;

use mimic_core::kinematics::clik::{
    ClikParams, ClikSolver, Task, PRIORITY_COM, PRIORITY_HANDS, PRIORITY_SWING_FOOT, PRIORITY_TORSO,
};
use mimic_core::kinematics::{Base, KinematicsScratch, RobotModel};
use mimic_core::spatial::Iso3;

use crate::COUNT;

fn allocations<F: FnMut()>(mut f: F) -> usize {
    let before = COUNT.with(Cell::get);
    f();
    COUNT.with(Cell::get) - before
}

#[test]
fn hot_paths_do_not_allocate() {
    let m = RobotModel::nao_v50().unwrap();
    let mut kin = KinematicsScratch::new(&m);
    let mut jf = m.new_frame_jacobian();
    let mut jc = m.new_com_jacobian();
    let q = m.neutral();
    let sole = m.frame_id("l_sole").unwrap();
    let hand = m.frame_id("r_gripper").unwrap();
    let base = Base::new(sole, Iso3::identity());
    let n = allocations(|| {
        for _ in 0..10 {
            m.forward_kinematics(&q, &base, &mut kin).unwrap();
            m.center_of_mass(&mut kin).unwrap();
            m.com_jacobian(&mut kin, &mut jc).unwrap();
            m.frame_jacobian(&kin, hand, &mut jf).unwrap();
        }
    });
    assert_eq!(n, 0, "kinematics allocated {n} times");

    m.forward_kinematics(&q, &base, &mut kin).unwrap();
    let mut solver = ClikSolver::new(&m, ClikParams::default()).unwrap();
    let com = m.center_of_mass(&mut kin).unwrap();
    let p = |f: &str| kin.world_from_frame(m.frame_id(f).unwrap()).unwrap();
    solver
        .add_task(
            &m,
            Task::frame_pose(
                "r_sole",
                m.frame_id("r_sole").unwrap(),
                p("r_sole"),
                PRIORITY_SWING_FOOT,
            ),
        )
        .unwrap();
    solver
        .add_task(&m, Task::center_of_mass("com", com, PRIORITY_COM))
        .unwrap();
    solver
        .add_task(
            &m,
            Task::frame_orientation(
                "torso",
                m.frame_id("torso").unwrap(),
                p("torso").rotation,
                PRIORITY_TORSO,
            ),
        )
        .unwrap();
    solver
        .add_task(
            &m,
            Task::frame_position(
                "hand",
                hand,
                p("r_gripper").translation.vector + nalgebra::Vector3::new(0.05, 0.0, 0.0),
                PRIORITY_HANDS,
            ),
        )
        .unwrap();
    let mut qs = q.clone();
    let n = allocations(|| {
        for _ in 0..10 {
            solver.step(&m, &mut qs, &base, 0.01).unwrap();
        }
    });
    assert_eq!(n, 0, "CLIK step allocated {n} times");
}
