//! Criterion benchmarks of the kinematics hot paths on NAO V50 (Pinocchio via Python, same
//! machine, from the oracle: FK 5.0 us, CoM 4.4 us, FK + CoM Jacobian 10.2 us as shipped,
//! 5.3 us in the fixed-oracle run of `tests/golden/kinematics/kin_nao_v50.json`).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test/bench code: a failure should panic with its message

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use mimic_core::kinematics::clik::{
    ClikParams, ClikSolver, Task, PRIORITY_COM, PRIORITY_HANDS, PRIORITY_HEAD, PRIORITY_SWING_FOOT,
    PRIORITY_TORSO,
};
use mimic_core::kinematics::{Base, JointVec, KinematicsScratch, RobotModel};
use mimic_core::spatial::{Iso3, Vec3};

fn stand(m: &RobotModel) -> JointVec {
    JointVec::from_named(
        m,
        [
            ("LShoulderPitch", 1.4),
            ("LShoulderRoll", 0.3),
            ("LElbowYaw", -1.4),
            ("LElbowRoll", -1.0),
            ("RShoulderPitch", 1.4),
            ("RShoulderRoll", -0.3),
            ("RElbowYaw", 1.4),
            ("RElbowRoll", 1.0),
            ("LHipPitch", -0.45),
            ("LKneePitch", 0.9),
            ("LAnklePitch", -0.45),
            ("RHipPitch", -0.45),
            ("RKneePitch", 0.9),
            ("RAnklePitch", -0.45),
        ],
    )
    .expect("joint names")
}

fn bench(c: &mut Criterion) {
    let m = RobotModel::nao_v50().expect("model");
    let q = stand(&m);
    let mut kin = KinematicsScratch::new(&m);
    let mut jc = m.new_com_jacobian();
    let mut jf = m.new_frame_jacobian();
    let torso = Base::fixed_root();
    c.bench_function("nao_fk_all_frames", |b| {
        b.iter(|| {
            m.forward_kinematics(black_box(&q), &torso, &mut kin)
                .expect("fk")
        })
    });
    c.bench_function("nao_fk_com_com_jacobian", |b| {
        b.iter(|| {
            m.forward_kinematics(black_box(&q), &torso, &mut kin)
                .expect("fk");
            m.com_jacobian(&mut kin, &mut jc).expect("jcom");
            black_box(m.center_of_mass(&mut kin).expect("com"))
        })
    });
    let hand = m.frame_id("r_gripper").expect("frame");
    c.bench_function("nao_frame_jacobian", |b| {
        b.iter(|| {
            m.frame_jacobian(&kin, black_box(hand), &mut jf)
                .expect("jac")
        })
    });

    // Full-body CLIK step: support l_sole as base, swing r_sole pose, CoM xy, torso
    // orientation, both hand positions, head orientation (22 rows, 25 joints).
    let base = Base::new(m.frame_id("l_sole").expect("frame"), Iso3::identity());
    m.forward_kinematics(&q, &base, &mut kin).expect("fk");
    let p = |kin: &KinematicsScratch, f: &str| {
        kin.world_from_frame(m.frame_id(f).expect("frame"))
            .expect("pose")
    };
    let mut solver = ClikSolver::new(&m, ClikParams::default()).expect("solver");
    let offset = Vec3::new(0.02, -0.01, 0.03);
    let rs = p(&kin, "r_sole");
    let rs = Iso3::from_parts(
        (rs.translation.vector + Vec3::new(0.02, 0.0, 0.01)).into(),
        rs.rotation,
    );
    solver
        .add_task(
            &m,
            Task::frame_pose(
                "r_sole",
                m.frame_id("r_sole").expect("f"),
                rs,
                PRIORITY_SWING_FOOT,
            ),
        )
        .expect("task");
    let com = m.center_of_mass(&mut kin).expect("com") + Vec3::new(0.01, 0.0, 0.0);
    solver
        .add_task(
            &m,
            Task::center_of_mass("com", com, PRIORITY_COM)
                .with_axis_weights([1.0, 1.0, 0.0, 0.0, 0.0, 0.0]),
        )
        .expect("task");
    solver
        .add_task(
            &m,
            Task::frame_orientation(
                "torso",
                m.frame_id("torso").expect("f"),
                p(&kin, "torso").rotation,
                PRIORITY_TORSO,
            ),
        )
        .expect("task");
    for (name, f) in [("l_hand", "l_gripper"), ("r_hand", "r_gripper")] {
        let t = p(&kin, f).translation.vector + offset;
        solver
            .add_task(
                &m,
                Task::frame_position(name, m.frame_id(f).expect("f"), t, PRIORITY_HANDS),
            )
            .expect("task");
    }
    solver
        .add_task(
            &m,
            Task::frame_orientation(
                "head",
                m.frame_id("Head").expect("f"),
                p(&kin, "Head").rotation,
                PRIORITY_HEAD,
            ),
        )
        .expect("task");
    let mut qs = q.clone();
    c.bench_function("nao_clik_full_body_step", |b| {
        b.iter(|| {
            qs.copy_from(&q).expect("len");
            black_box(solver.step(&m, &mut qs, &base, 0.01).expect("step"))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
