//! The simulated NAO's articulation: the head and arms hang on impulse joints, each starting a
//! multibody of its own (the default), or the whole robot is one multibody. Both hold a moving
//! arm and head command alike, the impulse joints read their angles from the body poses, and
//! bad joint lists are typed errors.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    reason = "test helpers: a panic is a test failure"
)]

use mimic_core::robot::{joint_index, RobotCommand, RobotInterface};
use mimic_core::sim::{nao_stand_pose, SimConfig, SimError, SimulatedNao};

/// Runs 3 s of stand pose with the head turning and both arms raised (sine targets); returns
/// the worst tracking error of the head and arm joints over the last 2 s (rad), the whole-body
/// CoM at the end and whether the robot fell.
fn wave(config: SimConfig) -> (f64, nalgebra::Vector3<f64>, bool) {
    let mut sim = SimulatedNao::nao_v50(config).unwrap();
    let moving = [
        "HeadYaw",
        "HeadPitch",
        "LShoulderPitch",
        "LShoulderRoll",
        "LElbowRoll",
        "RShoulderPitch",
        "RShoulderRoll",
        "RElbowRoll",
    ]
    .map(|n| joint_index(n).unwrap());
    let stand = nao_stand_pose();
    let mut worst: f64 = 0.0;
    for tick in 0..300 {
        let t = f64::from(tick) * 0.01;
        let state = sim.wait_for_state().unwrap().clone();
        let mut command = RobotCommand {
            position_rad: stand,
            stiffness: [1.0; 25],
            ..RobotCommand::default()
        };
        let s = (2.0 * std::f64::consts::PI * 0.5 * t).sin();
        for (k, &i) in moving.iter().enumerate() {
            let amplitude = if k < 2 { 0.3 } else { 0.4 };
            command.position_rad[i] = stand[i] + amplitude * s * if k % 2 == 0 { 1.0 } else { 0.5 };
        }
        if tick >= 100 {
            // The state read now answers the previous tick's command.
            let previous = sim.command().position_rad;
            for &i in &moving {
                worst = worst.max((state.joints.position_rad[i] - previous[i]).abs());
            }
        }
        sim.send_command(&command).unwrap();
    }
    (worst, sim.center_of_mass_in_world(), sim.has_fallen())
}

#[test]
fn split_and_single_multibody_hold_a_moving_upper_body_alike() {
    let split = SimConfig::default();
    assert_eq!(
        split.impulse_joints,
        ["HeadYaw", "LShoulderPitch", "RShoulderPitch"]
    );
    let sim = SimulatedNao::nao_v50(split.clone()).unwrap();
    // Torso + legs (6 + 12 with the coupled hip), two arms (6 + shoulder roll, elbow yaw and roll, wrist yaw, hand), the head (6 + 1).
    assert_eq!(sim.world().multibody_dofs(), vec![18, 11, 11, 7]);
    let single = SimConfig {
        impulse_joints: Vec::new(),
        ..SimConfig::default()
    };
    let one = SimulatedNao::nao_v50(single.clone()).unwrap();
    assert_eq!(one.world().multibody_dofs(), vec![32]);

    let (err_split, com_split, fell_split) = wave(split);
    let (err_single, com_single, fell_single) = wave(single);
    println!(
        "worst upper-body tracking error: split {err_split:.4} rad, single {err_single:.4} rad; \
         CoM split {com_split:?} single {com_single:?}"
    );
    assert!(!fell_split && !fell_single);
    // The servos lag a moving target by a few hundredths of a radian in both models.
    assert!(err_split < 0.04, "split {err_split}");
    assert!(err_single < 0.04, "single {err_single}");
    assert!(
        (err_split - err_single).abs() < 0.02,
        "{err_split} vs {err_single}"
    );
    // The same motion moves the same masses: the CoM ends within 2 mm.
    assert!(
        (com_split - com_single).norm() < 0.002,
        "{com_split:?} vs {com_single:?}"
    );
}

#[test]
fn impulse_joint_angles_start_at_the_initial_pose() {
    let sim = SimulatedNao::nao_v50(SimConfig::default()).unwrap();
    let stand = nao_stand_pose();
    let q = sim.state().joints.position_rad;
    for name in ["HeadYaw", "LShoulderPitch", "RShoulderPitch"] {
        let i = joint_index(name).unwrap();
        assert!(
            (q[i] - stand[i]).abs() < 1e-6,
            "{name}: {} vs {}",
            q[i],
            stand[i]
        );
    }
}

#[test]
fn bad_impulse_joint_lists_are_typed_errors() {
    let unknown = SimConfig {
        impulse_joints: vec!["LShoulderPitch".into(), "NoSuchJoint".into()],
        ..SimConfig::default()
    };
    match SimulatedNao::nao_v50(unknown) {
        Err(SimError::MissingJoint { joint }) => assert_eq!(joint, "NoSuchJoint"),
        other => panic!("expected MissingJoint, got {other:?}"),
    }
    // A name given twice is the same joint (no panic, one impulse joint).
    let twice = SimConfig {
        impulse_joints: vec!["HeadYaw".into(), "HeadYaw".into()],
        ..SimConfig::default()
    };
    let sim = SimulatedNao::nao_v50(twice).unwrap();
    assert_eq!(sim.world().multibody_dofs().len(), 2);
    // The coupled hip joint has no motor of its own: it must stay in its master's multibody.
    let coupled = SimConfig {
        impulse_joints: vec!["RHipYawPitch".into()],
        ..SimConfig::default()
    };
    match SimulatedNao::nao_v50(coupled) {
        Err(SimError::Build { joint, .. }) => assert_eq!(joint, "RHipYawPitch"),
        other => panic!("expected Build error, got {other:?}"),
    }
}

mod config_props {
    use super::*;
    use proptest::prelude::*;

    fn any_value() -> impl Strategy<Value = f64> {
        prop_oneof![
            -1.0..1.0f64,
            Just(0.0),
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(1e-9),
            Just(1e6),
        ]
    }

    /// Physics steps of 0.1-2 ms with a control period a whole number of them build (the
    /// whole-multiple check must accept `dt * k` despite rounding).
    #[test]
    fn whole_multiples_of_the_physics_step_build() {
        let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
            cases: 32,
            ..ProptestConfig::default()
        });
        runner
            .run(&(1e-4..2e-3f64, 1usize..12), |(dt, k)| {
                let config = SimConfig {
                    physics_dt_s: dt,
                    control_dt_s: dt * k as f64,
                    ..SimConfig::default()
                };
                prop_assert!(SimulatedNao::nao_v50(config).is_ok());
                Ok(())
            })
            .unwrap();
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

        /// A simulator configuration from a TOML file (`mimic simulate --sim`) with any
        /// values builds a robot or returns a typed error, and a built one steps: no panic.
        #[test]
        fn any_sim_config_builds_or_is_refused(
            physics_dt in any_value(),
            control_dt in any_value(),
            steps in proptest::option::of(1usize..12),
            iterations in 0usize..4,
            friction in any_value(),
            servo in any_value(),
            radius in any_value(),
            thickness in any_value(),
            clearance in any_value(),
            joints in proptest::collection::vec(
                prop_oneof![
                    Just("HeadYaw".to_string()),
                    Just("LShoulderPitch".to_string()),
                    Just("RHipYawPitch".to_string()),
                    Just("LKneePitch".to_string()),
                    "[A-Za-z]{1,8}",
                ],
                0..4,
            ),
        ) {
            let physics_dt_s = physics_dt.abs() * 0.002;
            let config = SimConfig {
                physics_dt_s,
                // Mostly a whole multiple of the physics step, so many configurations build.
                control_dt_s: steps.map_or(control_dt.abs() * 0.05, |k| physics_dt_s * k as f64),
                solver_iterations: iterations,
                friction,
                servo_error_at_max_effort_rad: servo,
                link_radius_m: radius.abs() * 0.05,
                sole_thickness_m: thickness * 0.02,
                initial_clearance_m: clearance * 0.01,
                impulse_joints: joints,
                ..SimConfig::default()
            };
            // Through TOML as the CLI reads it (NaN and infinities survive the round trip).
            let text = toml::to_string(&config).unwrap();
            let parsed: SimConfig = toml::from_str(&text).unwrap();
            if let Ok(mut sim) = SimulatedNao::nao_v50(parsed) {
                let command = RobotCommand {
                    position_rad: nao_stand_pose(),
                    stiffness: [1.0; 25],
                    ..RobotCommand::default()
                };
                for _ in 0..3 {
                    sim.wait_for_state().unwrap();
                    sim.send_command(&command).unwrap();
                }
            }
        }
    }
}
