//! Disturbance rejection on the simulated NAO: a lateral push on the torso that the CoM-ZMP
//! feedback (source paper eq. 10, closed through the simulated FSRs and IMU) rejects and the open-loop
//! controller (same whole-body controller, feedback off) does not; `push_scan` (ignored)
//! prints both for any forces, duration and gains (`FORCES=`, `DUR=`, `KP=`, `KC=`, `CLAMP=`).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    reason = "test helpers: a panic is a test failure"
)]

use mimic_core::balance::feedback::{ComZmpFeedback, FeedbackInput, FeedbackParams};
use mimic_core::balance::filter::FilterParams;
use mimic_core::balance::support::FsrLayout;
use mimic_core::balance::wholebody::{WholeBodyController, WholeBodyInput, WholeBodyParams};
use mimic_core::balance::Stance;
use mimic_core::kinematics::{JointVec, RobotModel};
use mimic_core::robot::{RobotCommand, RobotInterface, LOLA_JOINT_NAMES, STANDARD_GRAVITY_MPS2};
use mimic_core::sim::{nao_stand_pose, SimConfig, SimulatedNao};
use mimic_core::spatial::{Vec2, Vec3};

/// Result of one pushed run.
#[derive(Debug)]
struct PushRun {
    fell: bool,
    max_tilt_rad: f64,
    max_com_shift_m: f64,
}

/// One pushed run of 5 s, the push at 2 s; `standing` selects the feedback's standing gains.
fn run(
    push_n: f64,
    duration_s: f64,
    feedback_on: bool,
    standing: bool,
    feedback: FeedbackParams,
) -> PushRun {
    let model = RobotModel::nao_v50().unwrap();
    let stand = nao_stand_pose();
    let mut sim = SimulatedNao::new(&model, SimConfig::default(), &stand).unwrap();
    let index: Vec<usize> = LOLA_JOINT_NAMES
        .iter()
        .map(|n| model.joint_index(n).unwrap())
        .collect();
    let mut q = JointVec::zeros(&model);
    for (k, &i) in index.iter().enumerate() {
        q.set(i, stand[k]).unwrap();
    }
    let l_ankle = model.frame_id("l_ankle").unwrap();
    let left = sim.world().world_from_frame(l_ankle).unwrap();
    let mut wb = WholeBodyController::nao(&model, WholeBodyParams::default(), &q, &left).unwrap();
    let dt = 0.01;
    let mut params = feedback;
    params.enabled = feedback_on;
    let filter = FilterParams::default();
    let mut fb = ComZmpFeedback::new(&params, &filter, dt, 0.26, 9.81).unwrap();
    let layout = FsrLayout::default();
    let c_d = wb
        .step(
            &model,
            &WholeBodyInput {
                stance: Stance::DS,
                com_in_world: sim.center_of_mass_in_world(),
                swing_target: None,
                swing_target_planned: false,
                torso_orientation: None,
                specified_rad: None,
            },
            dt,
        )
        .unwrap()
        .com_in_world;
    let mut c_cmd = Vec2::new(c_d.x, c_d.y);
    let mut q_meas = JointVec::zeros(&model);
    let mut command = RobotCommand {
        stiffness: [1.0; 25],
        ..RobotCommand::default()
    };
    let mut out = PushRun {
        fell: false,
        max_tilt_rad: 0.0,
        max_com_shift_m: 0.0,
    };
    for tick in 0..500 {
        if tick == 200 {
            sim.push(Vec3::new(0.0, push_n, 0.0), duration_s);
        }
        let state = sim.wait_for_state().unwrap().clone();
        for (k, &i) in index.iter().enumerate() {
            q_meas.set(i, state.joints.position_rad[k]).unwrap();
        }
        let fsr = state.fsr.as_array().map(|kg| kg * STANDARD_GRAVITY_MPS2);
        let feet = *wb.world_from_foot();
        let zmp = layout
            .centre_of_pressure_in_world(&fsr, &feet[0], &feet[1])
            .ok();
        let pivot = zmp.unwrap_or(Vec2::new(c_d.x, c_d.y));
        let c_meas = wb
            .measured_com_in_world(
                &model,
                &q_meas,
                if std::env::var("NOTILT").is_ok() {
                    [0.0, 0.0]
                } else {
                    state.imu.torso_angles_rad
                },
                pivot,
            )
            .unwrap();
        let u = fb.update(&FeedbackInput {
            com_vel_desired_m_s: Vec2::zeros(),
            com_desired_in_world: Vec2::new(c_d.x, c_d.y),
            zmp_desired_in_world: Vec2::new(c_d.x, c_d.y),
            com_measured_in_world: Vec2::new(c_meas.x, c_meas.y),
            zmp_measured_in_world: zmp,
            standing,
        });
        c_cmd = fb.integrate_command(Some(c_cmd), &u, Vec2::new(c_d.x, c_d.y));
        out.max_com_shift_m = out
            .max_com_shift_m
            .max((c_cmd - Vec2::new(c_d.x, c_d.y)).norm());
        wb.step(
            &model,
            &WholeBodyInput {
                stance: Stance::DS,
                com_in_world: Vec3::new(c_cmd.x, c_cmd.y, c_d.z),
                swing_target: None,
                swing_target_planned: false,
                torso_orientation: None,
                specified_rad: None,
            },
            dt,
        )
        .unwrap();
        for (k, &i) in index.iter().enumerate() {
            command.position_rad[k] = wb.q().get(i).unwrap();
        }
        sim.send_command(&command).unwrap();
        if std::env::var("DEBUG").is_ok() && tick % 5 == 0 {
            println!(
                "t {:.2} cmd {:+.4} {:+.4} meas {:+.4} {:+.4} zmp {:?} ang {:+.3} {:+.3}",
                tick as f64 * dt,
                c_cmd.x - c_d.x,
                c_cmd.y - c_d.y,
                c_meas.x - c_d.x,
                c_meas.y - c_d.y,
                zmp.map(|z| (z.x - c_d.x, z.y - c_d.y)),
                state.imu.torso_angles_rad[0],
                state.imu.torso_angles_rad[1]
            );
        }
        let up = sim.world_from_torso().rotation * Vec3::z();
        out.max_tilt_rad = out.max_tilt_rad.max(up.z.clamp(-1.0, 1.0).acos());
        if sim.has_fallen() {
            out.fell = true;
            break;
        }
    }
    out
}

#[test]
#[ignore = "exploration: force scan, run with --ignored --nocapture"]
fn push_scan() {
    let env = |k: &str, d: f64| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    let fb = FeedbackParams {
        enabled: true,
        k_p_per_s: env("KP", 1.0),
        k_c_per_s: env("KC", 2.5),
        max_com_offset_m: env("CLAMP", 0.04),
        ..FeedbackParams::default()
    };
    let forces: Vec<f64> = std::env::var("FORCES")
        .unwrap_or_else(|_| "30,40,50".to_string())
        .split(',')
        .filter_map(|v| v.parse().ok())
        .collect();
    let duration = env("DUR", 0.1);
    for f in forces {
        let open = run(f, duration, false, false, fb);
        let closed = run(f, duration, true, false, fb);
        println!("push {f} N x {duration} s: open {open:?} closed {closed:?}");
    }
}

/// The disturbance scale of the simulated robot: with the open-loop controller a 20 N x 0.1 s
/// lateral push on the torso is survived and a 40 N x 0.1 s push throws the robot over.
#[test]
fn open_loop_push_threshold() {
    let fb = FeedbackParams::default();
    let small = run(20.0, 0.1, false, true, fb);
    assert!(!small.fell, "{small:?}");
    assert!(small.max_tilt_rad > 0.01, "{small:?}");
    let large = run(40.0, 0.1, false, true, fb);
    assert!(large.fell, "{large:?}");
}

/// A sustained lateral push (12.2 N on the torso for 2 s) that tips the
/// open-loop robot over its sole edge, while the CoM-ZMP feedback with the default standing
/// gains (`K_p = 0`, `K_c = 5` 1/s, stable by `K_c > K_p >= 0`) leans the robot into it and
/// it stands (tilt under 0.1 rad). With the walking gains (`K_p = 1`, `K_c = 2.5`) the robot
/// falls under the push too (printed): under an external force the ZMP term moves the CoM
/// *with* the push, hence the standing pair (see `FeedbackParams::standing_k_p_per_s`).
#[test]
fn feedback_rejects_a_sustained_push_that_tips_the_open_loop_robot() {
    let fb = FeedbackParams::default();
    let open = run(12.2, 2.0, false, true, fb);
    let closed = run(12.2, 2.0, true, true, fb);
    let walking = run(12.2, 2.0, true, false, fb);
    println!(
        "push 12.2 N x 2 s: open loop {open:?}; feedback, standing gains: {closed:?}; \
         walking gains: {walking:?}"
    );
    assert!(open.fell, "{open:?}");
    assert!(!closed.fell, "{closed:?}");
    assert!(closed.max_tilt_rad < 0.1, "{closed:?}");
    // The feedback leaned the CoM command into the push, within the anti-windup limit.
    assert!(closed.max_com_shift_m > 0.005, "{closed:?}");
    assert!(closed.max_com_shift_m <= fb.max_com_offset_m + 1e-9);
}
