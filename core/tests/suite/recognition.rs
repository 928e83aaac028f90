//! Recognition confidence: a primitive's window log-likelihood against what its own training
//! data gave. Walks of a person the primitives were not learned from are explained; the same
//! walk played backwards (a motion no primitive was learned on) is not, and predict mode then
//! sets the HMM's predictions aside and follows on the delayed reference without falling.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use std::path::PathBuf;

use mimic_core::kinematics::RobotModel;
use mimic_core::mocap::load::load_clip;
use mimic_core::mocap::skeleton::HumanClip;
use mimic_core::primitives::{
    bundled_sway_path, evaluate_prediction, EvalOptions, LearnOptions, PredictorOptions,
    PrimitiveDatabase,
};
use mimic_core::runtime::simulate::{simulate_observed, Prediction, SimulateOptions};
use mimic_core::runtime::subjects::learn_database;

fn clip(subject: &str, name: &str) -> (String, HumanClip) {
    let path = PathBuf::from(format!(
        "{}/../assets/mocap/cmu/subject{subject}/{name}.bvh",
        env!("CARGO_MANIFEST_DIR")
    ));
    (name.to_owned(), load_clip(&path).unwrap())
}

/// The clip played backwards: the same poses, the walk reversed in time (a person walking
/// backwards, which no primitive was learned on).
fn backwards(clip: &HumanClip) -> HumanClip {
    let mut out = clip.clone();
    let n = clip.frames.len();
    for (k, f) in out.frames.iter_mut().enumerate() {
        let t = f.t_s;
        *f = clip.frames[n - 1 - k].clone();
        f.t_s = t;
    }
    out.contacts = None;
    out
}

/// The primitives learned from subject 07 alone (the bundled models' settings), so the
/// other subjects are people they were not learned from.
fn subject07_database() -> PrimitiveDatabase {
    let train: Vec<_> = ["07_01", "07_02", "07_04", "07_06", "07_08", "07_10"]
        .iter()
        .map(|n| clip("07", n))
        .collect();
    let sway = load_clip(&bundled_sway_path()).unwrap();
    learn_database(&train, &sway, LearnOptions::default().feature_set, "07").unwrap()
}

#[test]
fn the_bundled_models_carry_their_recognition_calibration() {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/models"));
    for name in ["walking", "standing", "squatting"] {
        let db = PrimitiveDatabase::load(&[dir.join(format!("{name}.json"))]).unwrap();
        let p = &db.primitives()[0];
        let r = p.meta().recognition.expect("calibration");
        assert!(r.windows > 100, "{name}: {r:?}");
        assert!(
            r.p01_nats <= r.p05_nats && r.p05_nats <= r.median_nats,
            "{name}: {r:?}"
        );
        assert!((r.window_s - PredictorOptions::default().window_s).abs() < 1e-12);
    }
}

#[test]
fn other_people_walking_are_explained_and_a_walk_played_backwards_is_not() {
    let db = subject07_database();
    let others: Vec<_> = [("12", "12_01"), ("06", "06_01"), ("02", "02_01")]
        .iter()
        .map(|(s, n)| clip(s, n))
        .collect();
    let opts = EvalOptions::default();
    let forwards = evaluate_prediction(&db, &others, &opts, &PredictorOptions::default()).unwrap();
    let reversed: Vec<_> = others
        .iter()
        .map(|(n, c)| (format!("{n} backwards"), backwards(c)))
        .collect();
    let back = evaluate_prediction(&db, &reversed, &opts, &PredictorOptions::default()).unwrap();
    for c in &forwards.clips {
        eprintln!("{}: {:?}", c.file, c.recognition);
    }
    for c in &back.clips {
        eprintln!("{}: {:?}", c.file, c.recognition);
    }
    let f = forwards.recognition;
    let b = back.recognition;
    assert!(f.frames > 1000 && b.frames > 1000, "{f:?} {b:?}");
    assert!(
        f.below_floor_share <= 0.10,
        "walks of other people set aside {:.1} % of the time",
        100.0 * f.below_floor_share
    );
    assert!(
        b.below_floor_share >= 0.5,
        "walks played backwards set aside only {:.1} % of the time",
        100.0 * b.below_floor_share
    );
    assert!(b.median_nats < f.median_nats);
}

#[test]
fn predict_mode_sets_the_predictions_aside_while_no_primitive_explains_the_motion() {
    let db = subject07_database();
    let (_, walk) = clip("12", "12_01");
    let robot = RobotModel::nao_v50().unwrap();
    // The walk as recorded, without the held first frame or the settling after it: the
    // share is of walking time.
    let options = SimulateOptions {
        prediction: Prediction::Model,
        lead_in_s: 0.0,
        settle_s: 0.0,
        ..SimulateOptions::default()
    };
    let back =
        simulate_observed(&robot, &backwards(&walk), &options, Some(db.clone()), None).unwrap();
    let ahead = simulate_observed(&robot, &walk, &options, Some(db), None).unwrap();
    let share = |r: &mimic_core::runtime::simulate::SimulateReport| {
        r.unrecognised_ticks as f64 / r.ticks.max(1) as f64
    };
    eprintln!(
        "backwards: unrecognised {:.2}, fell {}; forwards: unrecognised {:.2}, fell {}",
        share(&back),
        back.fell,
        share(&ahead),
        ahead.fell
    );
    assert!(!back.fell && !ahead.fell);
    assert!(share(&back) >= 0.5, "backwards {:.2}", share(&back));
    // Forwards: the few frames below the floor (offline, in
    // `other_people_walking_are_explained...`), each held for `recognition_hold_s`.
    assert!(share(&ahead) <= 0.10, "forwards {:.2}", share(&ahead));
    assert!(back.unrecognised_ticks <= back.fallback_ticks);
}
