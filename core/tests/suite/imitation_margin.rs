//! The measured-ZMP margin of the balanced imitation controller is that of the feet in contact.
//!
//! Regression: a lifting foot still carrying a few newtons (under
//! `contact_fraction` of the weight, so the measured stance is already single support) pulled
//! the all-sensor centre of pressure towards it, outside the polygon of the supporting sole:
//! the runtime loop reported a measured ZMP 1.4 mm outside the support polygon at the first
//! lift of CMU 07_05.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use mimic_core::balance::support::SupportPolygon;
use mimic_core::balance::Stance;
use mimic_core::imitation::{ImitationController, ImitationParams};
use mimic_core::kinematics::RobotModel;
use mimic_core::mocap::load::load_clip;
use mimic_core::robot::{FootFsr, RobotInterface, STANDARD_GRAVITY_MPS2};
use mimic_core::sim::{nao_stand_pose, SimConfig, SimulatedNao};

#[test]
fn measured_zmp_margin_is_that_of_the_feet_in_contact() {
    let model = RobotModel::nao_v50().unwrap();
    let stand = nao_stand_pose();
    let mut sim = SimulatedNao::new(&model, SimConfig::default(), &stand).unwrap();
    let l_ankle = model.frame_id("l_ankle").unwrap();
    let left = sim.world().world_from_frame(l_ankle).unwrap();
    let params = ImitationParams::default();
    let mut controller = ImitationController::new(&model, &params, &stand, &left).unwrap();
    let clip = load_clip(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/mocap/cmu/subject07/07_01.bvh"
    )))
    .unwrap();
    let frame = clip.sample(0.0).unwrap();
    let mut state = sim.wait_for_state().unwrap().clone();
    // The left foot carries the weight on its inner sensors; the right foot, lifting, still
    // reads 0.2 kg (under 5 % of NAO's 5.3 kg).
    state.fsr.left = FootFsr {
        front_left_kg: 0.0,
        front_right_kg: 2.6,
        rear_left_kg: 0.0,
        rear_right_kg: 2.6,
    };
    state.fsr.right = FootFsr {
        front_left_kg: 0.05,
        front_right_kg: 0.05,
        rear_left_kg: 0.05,
        rear_right_kg: 0.05,
    };
    controller.tick(&model, 0.0, &frame, &[], &state).unwrap();
    let tel = *controller.telemetry();
    assert_eq!(tel.measured_stance, Some(Stance::LS));
    let b = &params.balance;
    let feet = tel.world_from_foot;
    let mut left_only = state.fsr.as_array().map(|kg| kg * STANDARD_GRAVITY_MPS2);
    for f in left_only.iter_mut().skip(4) {
        *f = 0.0;
    }
    let cop_left = b
        .fsr
        .centre_of_pressure_in_world(&left_only, &feet[0], &feet[1])
        .unwrap();
    let sole = SupportPolygon::of_stance(Stance::LS, &b.sole, &feet[0], &feet[1]).unwrap();
    let expected = sole.signed_distance_m(cop_left);
    let margin = tel.zmp_margin_m.unwrap();
    assert!(expected > 0.0, "{expected}");
    assert!((margin - expected).abs() < 1e-9, "{margin} vs {expected}");
    // The all-sensor centre of pressure (what the feedback reads) lies closer to the edge.
    let all = sole.signed_distance_m(tel.zmp_measured_in_world.unwrap());
    assert!(all < expected - 1e-3, "{all} vs {expected}");
}
