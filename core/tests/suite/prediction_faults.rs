//! Wrong predictions never make the robot fall: the oracle's announced stance changes are
//! corrupted on purpose (`runtime::corrupt`) — every step early or late, scattered, on the
//! wrong foot, not announced, announced but never made, the phase lost mid-walk — and the
//! simulated NAO walks CMU clips in predict mode on them. A reduced sweep of the error size
//! and rate (`mimic eval balance --corrupt …` runs any other): 0 falls, no check of
//! `sim_clips` broken except the tilt, the uncorrupted oracle in the same harness following
//! the human, and the mean delay of the followed lifts never beyond direct mode's (the
//! preview length).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use std::path::PathBuf;

use mimic_core::kinematics::RobotModel;
use mimic_core::mocap::load::load_clip;
use mimic_core::mocap::skeleton::HumanClip;
use mimic_core::runtime::corrupt::Corruption;
use mimic_core::runtime::simulate::{
    simulate_observed, PooledFigures, Prediction, SimulateOptions, SimulateReport,
};

fn clip(name: &str) -> HumanClip {
    load_clip(&PathBuf::from(format!(
        "{}/../assets/mocap/cmu/subject07/{name}.bvh",
        env!("CARGO_MANIFEST_DIR")
    )))
    .unwrap()
}

/// The walks of the reduced sweep.
const WALKS: [&str; 3] = ["07_01", "07_04", "07_08"];

fn run(clip: &HumanClip, prediction: Prediction, corruption: Corruption) -> SimulateReport {
    let options = SimulateOptions {
        prediction,
        corruption,
        ..SimulateOptions::default()
    };
    let robot = RobotModel::nao_v50().unwrap();
    simulate_observed(&robot, clip, &options, None, None).unwrap()
}

/// Every kind of wrong prediction, at a moderate and a large error.
fn corruptions() -> Vec<(String, Corruption)> {
    let base = Corruption {
        seed: 5,
        ..Corruption::default()
    };
    let mut v = Vec::new();
    for shift_s in [-0.3, -0.1, 0.1, 0.3] {
        v.push((
            format!("shift {shift_s:+} s"),
            Corruption { shift_s, ..base },
        ));
    }
    for jitter_sd_s in [0.05, 0.15] {
        v.push((
            format!("jitter {jitter_sd_s} s"),
            Corruption {
                jitter_sd_s,
                ..base
            },
        ));
    }
    for share in [0.3, 1.0] {
        v.push((
            format!("wrong foot {share}"),
            Corruption {
                wrong_foot_share: share,
                ..base
            },
        ));
        v.push((
            format!("missing {share}"),
            Corruption {
                missing_share: share,
                ..base
            },
        ));
    }
    for spurious_per_s in [0.3, 1.0] {
        v.push((
            format!("spurious {spurious_per_s}/s"),
            Corruption {
                spurious_per_s,
                ..base
            },
        ));
    }
    v.push((
        "phase lost at 2 s".to_string(),
        Corruption {
            phase_loss_at_s: Some(2.0),
            ..base
        },
    ));
    v
}

#[test]
fn wrong_predictions_never_make_the_robot_fall() {
    let clips: Vec<(&str, HumanClip)> = WALKS.iter().map(|n| (*n, clip(n))).collect();
    let direct: Vec<SimulateReport> = clips
        .iter()
        .map(|(_, c)| run(c, Prediction::Off, Corruption::default()))
        .collect();
    let direct = PooledFigures::of(&direct);
    let clean: Vec<SimulateReport> = clips
        .iter()
        .map(|(_, c)| run(c, Prediction::Oracle, Corruption::default()))
        .collect();
    let clean = PooledFigures::of(&clean);
    println!("direct: {direct:?}\nclean oracle: {clean:?}");
    // The uncorrupted oracle in this harness: no fall, 80 % of the followed lifts in time.
    assert_eq!(clean.falls, 0);
    assert!(
        clean.without_delay_share() >= 0.8,
        "clean oracle: {:.0} % without delay",
        100.0 * clean.without_delay_share()
    );
    let mut failures = Vec::new();
    for (label, corruption) in corruptions() {
        let runs: Vec<SimulateReport> = clips
            .iter()
            .map(|(_, c)| run(c, Prediction::Oracle, corruption))
            .collect();
        let p = PooledFigures::of(&runs);
        println!(
            "{label:>18}: falls {}, {}/{} lifts without delay, {} missed, mean delay {:.3} s, \
             tilt max {:.1} deg, limit breaches {}",
            p.falls,
            p.without_delay,
            p.followed,
            p.missed,
            p.mean_delay_s,
            p.max_torso_tilt_rad.to_degrees(),
            p.joint_limit_breaches
        );
        if p.falls > 0 {
            failures.push(format!("{label}: {} falls", p.falls));
        }
        if p.joint_limit_breaches > 0 {
            failures.push(format!(
                "{label}: {} limit breaches",
                p.joint_limit_breaches
            ));
        }
        if p.mean_delay_s > direct.mean_delay_s + 0.05 {
            failures.push(format!(
                "{label}: mean delay {:.3} s beyond direct mode's {:.3} s",
                p.mean_delay_s, direct.mean_delay_s
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
