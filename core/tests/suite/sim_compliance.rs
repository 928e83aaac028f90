//! Servo compliance compensation on the simulated NAO: standing on both feet and on one
//! foot, the joints settle short of their commands under load; adding the compensator's
//! offsets (static torques from the model's weights and the load share of each foot,
//! divided by the servo stiffness) brings the measured angles back onto the commanded ones.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    reason = "test helpers: a panic is a test failure"
)]

use mimic_core::balance::compliance::{ComplianceCompensator, ComplianceParams};
use mimic_core::kinematics::{Base, JointVec, KinematicsScratch, RobotModel};
use mimic_core::robot::{RobotCommand, RobotInterface, LOLA_JOINT_NAMES};
use mimic_core::sim::{nao_stand_pose, SimConfig, SimulatedNao};

fn model_q(model: &RobotModel, lola: &[f64; 25]) -> JointVec {
    let mut q = JointVec::zeros(model);
    for (name, v) in LOLA_JOINT_NAMES.iter().zip(lola) {
        q.set_by_name(model, name, *v).unwrap();
    }
    q
}

/// Holds `pose` for 2 s, compensated or not; returns the mean absolute error of the leg
/// pitch joints over the last 0.5 s (rad) and whether the robot stood. (In double support
/// the roll joints' torques come from the legs' internal forces: not compensated.)
fn hold(pose: [f64; 25], compensate: bool) -> (f64, bool) {
    let model = RobotModel::nao_v50().unwrap();
    let mut sim = SimulatedNao::nao_v50(SimConfig::default()).unwrap();
    let feet = [
        model.frame_id("l_ankle").unwrap(),
        model.frame_id("r_ankle").unwrap(),
    ];
    let params = ComplianceParams {
        enabled: true,
        ..ComplianceParams::default()
    };
    let mut comp = ComplianceCompensator::new(&model, params, feet).unwrap();
    let q_des = model_q(&model, &pose);
    let mut fk = KinematicsScratch::new(&model);
    // The torso is upright in the stand pose: the root placed at the origin, unrotated.
    model
        .forward_kinematics(&q_des, &Base::fixed_root(), &mut fk)
        .unwrap();
    let legs: Vec<usize> = LOLA_JOINT_NAMES
        .iter()
        .enumerate()
        .filter(|(_, n)| n.ends_with("HipPitch") || n.contains("Knee") || n.ends_with("AnklePitch"))
        .map(|(k, _)| k)
        .collect();
    let mut err_sum = 0.0;
    let mut n = 0usize;
    for tick in 0..200 {
        let state = sim.wait_for_state().unwrap().clone();
        if tick >= 150 {
            for &k in &legs {
                err_sum += (state.joints.position_rad[k] - pose[k]).abs();
                n += 1;
            }
        }
        // Standing symmetric: half the weight on each foot.
        comp.update(&model, &fk, [0.5, 0.5], nalgebra::Vector3::zeros(), 0.01)
            .unwrap();
        let mut command = RobotCommand {
            position_rad: pose,
            stiffness: [1.0; 25],
            ..RobotCommand::default()
        };
        if compensate {
            for (k, name) in LOLA_JOINT_NAMES.iter().enumerate() {
                let j = model.joints().iter().find(|j| j.name == *name).unwrap();
                let (i, _, _) = j.coupling.linear_map().unwrap();
                command.position_rad[k] += comp.offset_of(i);
            }
        }
        if tick == 199 && std::env::var("DEBUG").is_ok() {
            for &k in &legs {
                let j = model
                    .joints()
                    .iter()
                    .find(|j| j.name == LOLA_JOINT_NAMES[k])
                    .unwrap();
                let (i, _, _) = j.coupling.linear_map().unwrap();
                println!(
                    "{:>16} err {:+.4} offset {:+.4} torque {:+.3}",
                    LOLA_JOINT_NAMES[k],
                    state.joints.position_rad[k] - pose[k],
                    comp.offset_of(i),
                    comp.torque_nm()[i]
                );
            }
        }
        sim.send_command(&command).unwrap();
    }
    (err_sum / n as f64, !sim.has_fallen())
}

#[test]
fn compensation_removes_the_servo_sag_of_a_standing_robot() {
    let stand = nao_stand_pose();
    let (plain, ok_plain) = hold(stand, false);
    let (compensated, ok_comp) = hold(stand, true);
    println!(
        "stand: mean leg pitch joint error {plain:.5} rad plain, {compensated:.5} rad compensated"
    );
    assert!(ok_plain && ok_comp);
    assert!(plain > 1e-3, "the servos sag under the weight: {plain}");
    assert!(
        compensated < 0.5 * plain,
        "compensated {compensated} vs plain {plain}"
    );
}
