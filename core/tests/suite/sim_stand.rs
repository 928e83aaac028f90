//! The simulated NAO stands: servos hold the stand pose for 10 s without a fall, the FSRs
//! carry the robot's weight, the IMU reads upright and still.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    reason = "test helpers: a panic is a test failure"
)]

use mimic_core::robot::{RobotInterface, STANDARD_GRAVITY_MPS2};
use mimic_core::sim::{nao_stand_pose, SimConfig, SimulatedNao};

#[test]
fn nao_stands_for_ten_seconds_on_its_fsrs() {
    let mut sim = SimulatedNao::nao_v50(SimConfig::default()).unwrap();
    let mass = sim.world().total_mass_kg;
    assert!((mass - 5.305).abs() < 0.01, "mass {mass}");
    let command = mimic_core::robot::RobotCommand {
        position_rad: nao_stand_pose(),
        stiffness: [1.0; 25],
        ..Default::default()
    };
    let torso_z0 = sim.world_from_torso().translation.vector.z;
    let mut fsr_sum_last_s = Vec::new();
    let mut max_joint_err: f64 = 0.0;
    for tick in 0..1000 {
        let state = sim.wait_for_state().unwrap().clone();
        sim.send_command(&command).unwrap();
        if tick >= 900 {
            fsr_sum_last_s.push(state.fsr.total_kg() * STANDARD_GRAVITY_MPS2);
            for (q, c) in state.joints.position_rad.iter().zip(command.position_rad) {
                max_joint_err = max_joint_err.max((q - c).abs());
            }
        }
    }
    assert!(!sim.has_fallen());
    assert!((sim.time_s() - 9.99).abs() < 1e-6, "t {}", sim.time_s());
    let torso = sim.world_from_torso();
    let dz = torso.translation.vector.z - torso_z0;
    assert!(dz.abs() < 0.02, "torso sank {dz}");
    let tilt = (torso.rotation * nalgebra::Vector3::z()).z.acos();
    assert!(tilt < 0.05, "tilt {tilt}");
    let mean = fsr_sum_last_s.iter().sum::<f64>() / fsr_sum_last_s.len() as f64;
    let weight = mass * 9.81;
    println!("FSR sum {mean:.3} N, weight {weight:.3} N, max joint error {max_joint_err:.4} rad, torso dz {dz:.4} m");
    assert!(
        (mean - weight).abs() < 0.03 * weight,
        "fsr {mean} vs {weight}"
    );
    assert!(max_joint_err < 0.1, "joint error {max_joint_err}");
    let s = sim.state();
    assert!(
        (s.imu.accelerometer_mps2[2] - 9.81).abs() < 0.2,
        "{:?}",
        s.imu
    );
    assert!(s.imu.gyroscope_radps.iter().all(|g| g.abs() < 0.05));
    // Both feet loaded.
    assert!(
        s.fsr.left.total_kg() > 1.0 && s.fsr.right.total_kg() > 1.0,
        "{:?}",
        s.fsr
    );
}
