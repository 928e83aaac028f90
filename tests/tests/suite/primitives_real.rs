//! Motion primitives on the bundled real data: subject 07's walks (the source paper's Table 1
//! protocol, one person's model on their other walks) and the shipped models of six CMU
//! subjects.
//!
//! Subject 07's split: train 07_01, 07_02, 07_04, 07_06, 07_08, 07_10; test 07_03, 07_05, 07_07, 07_09,
//! 07_11 (both hold normal, slow (07_04 / 07_05) and fast (07_10 / 07_09, 07_11) walks).
//! 07_12 is left out of both: its root moves backwards once per stride and its ankles rise to
//! 0.75 m (README, "Known data issue"), so it is not a plausible walk.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use std::path::PathBuf;

use mimic_core::hmm::HmmError;
use mimic_core::mocap::load::load_clip;
use mimic_core::mocap::skeleton::HumanClip;
use mimic_core::mocap::stance::Stance;
use mimic_core::primitives::{
    evaluate_prediction, learn_primitive, reproduce_primitive, squat_clip, standing_clip,
    EvalOptions, LearnOptions, PredictionEval, Predictor, PredictorOptions, PrimitiveDatabase,
    PrimitiveError, PrimitiveModel,
};
use mimic_tests::{cmu_trials, repo_root, test_data};

const TRAIN: [usize; 6] = [1, 2, 4, 6, 8, 10];
const TEST: [usize; 5] = [3, 5, 7, 9, 11];

fn clips(ids: &[usize]) -> Vec<(String, HumanClip)> {
    let all = cmu_trials();
    ids.iter()
        .map(|&i| {
            let p = &all[i - 1];
            (p.display().to_string(), load_clip(p).unwrap())
        })
        .collect()
}

fn model_path(name: &str) -> PathBuf {
    repo_root().join(format!("assets/models/{name}.json"))
}

fn shipped_db() -> PrimitiveDatabase {
    PrimitiveDatabase::load(&[
        model_path("walking"),
        model_path("standing"),
        model_path("squatting"),
    ])
    .unwrap()
}

fn eval(db: &PrimitiveDatabase, rate: Option<f64>) -> PredictionEval {
    let opts = EvalOptions {
        rate_hz: rate,
        ..EvalOptions::default()
    };
    evaluate_prediction(db, &clips(&TEST), &opts, &PredictorOptions::default()).unwrap()
}

fn assert_table1(e: &PredictionEval, what: &str, mean_max: f64, sd_max: f64) {
    let s = &e.timing_error_s;
    eprintln!(
        "{what}: {} scored, {} skipped, {} missed; mean {:+.3} sd {:.3} max {:+.3} min {:+.3}",
        e.stance_changes, e.skipped, e.missed, s.mean, s.sd, s.max, s.min
    );
    assert!(
        e.stance_changes >= 10,
        "{what}: only {} changes scored",
        e.stance_changes
    );
    assert_eq!(e.missed, 0, "{what}: missed changes");
    assert!(s.mean.abs() <= mean_max, "{what}: mean {}", s.mean);
    assert!(s.sd <= sd_max, "{what}: sd {}", s.sd);
    assert!(
        s.max <= 0.2 && s.min >= -0.2,
        "{what}: range {} .. {}",
        s.min,
        s.max
    );
}

/// The walking primitive of subject 07's train split, learned here with the bundled settings
/// (the source paper's protocol for its Table 1: learned on some walks of a person, tested on
/// their other walks).
fn subject07_walking() -> PrimitiveModel {
    let (model, report) =
        learn_primitive(&clips(&TRAIN), &LearnOptions::default(), &mut |_, _| {}).unwrap();
    assert_eq!(report.n_cycles, 9);
    assert!(
        (report.period_s - 1.17).abs() < 0.05,
        "period {}",
        report.period_s
    );
    model
}

/// Table 1 of the source paper on the test split with a model learned on the train split
/// (the paper's protocol), alone and beside the shipped standing and squatting primitives
/// (other primitives must not disturb walking).
#[test]
fn table1_on_the_test_split_meets_the_goals() {
    let walking = subject07_walking();
    let db = PrimitiveDatabase::new(vec![walking.clone()]).unwrap();
    assert_table1(
        &eval(&db, None),
        "learned on the train split, 120 Hz",
        0.03,
        0.08,
    );
    let shipped = shipped_db();
    let mut with_others = vec![walking];
    with_others.extend(shipped.primitives().iter().skip(1).cloned());
    let db = PrimitiveDatabase::new(with_others).unwrap();
    assert_table1(
        &eval(&db, None),
        "with standing and squatting, 120 Hz",
        0.03,
        0.08,
    );
}

/// The shipped walking primitive, learned from the level walks of six subjects (subject 07's
/// train split among them), on subject 07's test split: no misses, and mean, sd and range no worse than the
/// source paper's Table 1 (−0.045 s, 0.169 s, −0.433 .. +0.400 s). A model of many people is
/// less sharp for one of them than that person's own model (above); how it does for people it
/// was not learned from is `mimic eval subjects` (leave one subject out).
#[test]
fn the_shipped_model_of_six_subjects_meets_the_papers_table1() {
    let e = eval(&shipped_db(), None);
    let s = &e.timing_error_s;
    eprintln!(
        "shipped database, 120 Hz: {} scored, {} missed; mean {:+.3} sd {:.3} max {:+.3} min {:+.3}",
        e.stance_changes, e.missed, s.mean, s.sd, s.max, s.min
    );
    assert!(e.stance_changes >= 10);
    assert_eq!(e.missed, 0);
    assert!(s.mean.abs() <= 0.045, "mean {}", s.mean);
    assert!(s.sd <= 0.169, "sd {}", s.sd);
    assert!(
        s.max <= 0.400 && s.min >= -0.433,
        "range {} .. {}",
        s.min,
        s.max
    );
}

/// The test clips resampled to 30, 60 and 240 Hz (the train-split model): no misses, |mean|
/// within 0.04 s, sd within 0.10 s.
#[test]
fn prediction_is_stable_across_frame_rates() {
    let db = PrimitiveDatabase::new(vec![subject07_walking()]).unwrap();
    for rate in [30.0, 60.0, 240.0] {
        assert_table1(&eval(&db, Some(rate)), &format!("{rate} Hz"), 0.04, 0.10);
    }
}

/// Walking is recognised on the walking test clips, standing and squatting on clips built
/// from test-clip frames (not the frames the primitives were learned from).
#[test]
fn recognition_picks_the_right_primitive() {
    let db = shipped_db();
    let walk = db.index_of("walking").unwrap();
    let stand = db.index_of("standing").unwrap();
    let squat = db.index_of("squatting").unwrap();
    let frac = |clip: &HumanClip, idx: usize| -> f64 {
        let mut p = Predictor::new(db.clone(), clip.rate_hz, PredictorOptions::default()).unwrap();
        let mut hit = 0;
        let mut n = 0;
        for f in &clip.frames {
            let r = p.step(f).unwrap();
            if r.t_s >= 0.5 {
                n += 1;
                hit += usize::from(r.primitive == idx);
            }
        }
        hit as f64 / n as f64
    };
    let sway = load_clip(&test_data("mvnx/test_mocap.mvnx")).unwrap();
    let mut standing_ok = 0;
    for (name, clip) in clips(&TEST) {
        let f = frac(&clip, walk);
        assert!(f >= 0.98, "{name}: walking on {f} of frames");
        // A double-support frame of this test clip: the frame with the feet closest together.
        let base = clip
            .frames
            .iter()
            .filter_map(|fr| {
                let l = fr.feet[0]?.centre_in_world();
                let r = fr.feet[1]?.centre_in_world();
                let low = l.z < 0.06 && r.z < 0.06;
                low.then(|| ((l - r).xy().norm(), fr))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .unwrap()
            .1
            .clone();
        let standing = standing_clip(&base, &sway, 1.0, 4.0, clip.rate_hz).unwrap();
        assert_eq!(
            frac(&standing, walk),
            0.0,
            "{name}: walking recognised while standing"
        );
        let f = frac(&standing, stand);
        eprintln!("{name}: standing recognised on {f:.3} of the standing frames");
        standing_ok += usize::from(f >= 0.95);
        let squatting = squat_clip(&base, &sway, 0.25, 2.0, 2, clip.rate_hz).unwrap();
        assert_eq!(
            frac(&squatting, walk),
            0.0,
            "{name}: walking recognised while squatting"
        );
        // The top of a squat looks like standing for ~0.5 s, so some frames go to standing.
        let f = frac(&squatting, squat);
        assert!(f >= 0.75, "{name}: squatting on {f} of frames");
    }
    // Known weakness (open): the squatting primitive's top (the standing pose it starts from)
    // explains some still standing poses better than the standing primitive. With the
    // primitives of one subject that was 07_09's base frame (4 of 5 recognised as standing);
    // with those built from the base frames of six subjects, it is 07_03's and 07_07's (2 of
    // 5, both taken for squatting, never for walking). This guards the level reached.
    assert!(
        standing_ok >= 2,
        "standing recognised on only {standing_ok} of 5 clips"
    );
    // Walking of other people (force-plate gait trials, 100 and 150 Hz).
    for rel in [
        "gait_forceplate/bmclab/walk1.trc",
        "gait_forceplate/biomechzoo/HC030A05.c3d",
    ] {
        let clip = load_clip(&test_data(rel)).unwrap();
        let f = frac(&clip, walk);
        assert!(f >= 0.9, "{rel}: walking on {f} of frames");
    }
}

/// Reproduction of the walking primitive alternates the feet with double support between.
#[test]
fn reproduction_alternates_stance() {
    let m = PrimitiveModel::load(&model_path("walking")).unwrap();
    let r = reproduce_primitive(&m, 6.0, None).unwrap();
    let ch = r.stance_changes();
    let singles: Vec<Stance> = ch
        .iter()
        .filter(|(_, from, _)| *from == Stance::DS)
        .map(|(_, _, to)| *to)
        .collect();
    assert!(singles.len() >= 8, "{ch:?}");
    for w in singles.windows(2) {
        assert_ne!(w[0], w[1], "same foot twice: {ch:?}");
    }
    for (_, from, to) in &ch {
        assert!(
            *from == Stance::DS || *to == Stance::DS,
            "LS <-> RS directly: {ch:?}"
        );
    }
    // Lift-offs of the same foot one period apart.
    let lifts: Vec<f64> = ch
        .iter()
        .filter(|(_, f, t)| *f == Stance::DS && *t == Stance::LS)
        .map(|(t, _, _)| *t)
        .collect();
    for w in lifts.windows(2) {
        assert!((w[1] - w[0] - m.period_s()).abs() < 0.02, "{lifts:?}");
    }
}

/// Corrupt or foreign model files give typed errors naming the field.
#[test]
fn corrupt_model_files_give_typed_errors() {
    let good = std::fs::read_to_string(model_path("walking")).unwrap();
    let p = PathBuf::from("corrupt.json");
    let parse = |s: &str| PrimitiveModel::from_json_str(s, &p);
    assert!(parse(&good).is_ok());
    assert!(matches!(
        parse("{\"format_version\": 1,"),
        Err(PrimitiveError::Hmm(HmmError::Json { .. }))
    ));
    let v2 = good.replacen("\"format_version\":1", "\"format_version\":7", 1);
    assert!(matches!(
        parse(&v2),
        Err(PrimitiveError::Hmm(HmmError::UnsupportedVersion {
            found: 7,
            ..
        }))
    ));
    let mut v: serde_json::Value = serde_json::from_str(&good).unwrap();
    let edit = |f: &dyn Fn(&mut serde_json::Value)| {
        let mut w = v.clone();
        f(&mut w);
        parse(&serde_json::to_string(&w).unwrap())
    };
    let field_of = |r: Result<PrimitiveModel, PrimitiveError>| match r {
        Err(PrimitiveError::Metadata { field, .. }) => field,
        other => panic!("expected a metadata error, got {other:?}"),
    };
    assert_eq!(
        field_of(edit(&|w| w["metadata"] = serde_json::Value::Null)),
        "metadata.primitive"
    );
    assert_eq!(
        field_of(edit(
            &|w| w["metadata"]["primitive"]["format_version"] = 2.into()
        )),
        "metadata.primitive.format_version"
    );
    assert_eq!(
        field_of(edit(&|w| {
            w["metadata"]["primitive"]["state_entry_phase_s"]
                .as_array_mut()
                .unwrap()
                .pop();
        })),
        "metadata.primitive.state_entry_phase_s"
    );
    assert_eq!(
        field_of(edit(
            &|w| w["metadata"]["primitive"]["period_s"] = (-1.0).into()
        )),
        "metadata.primitive.period_s"
    );
    assert_eq!(
        field_of(edit(
            &|w| w["metadata"]["primitive"]["stance_events"][0]["phase_s"] = 99.0.into()
        )),
        "metadata.primitive.stance_events[0].phase_s"
    );
    assert_eq!(
        field_of(edit(&|w| w["metadata"]["primitive"]["bogus"] = 1.into())),
        "metadata.primitive"
    );
    assert!(matches!(
        edit(&|w| w["temporal"] = serde_json::Value::Null),
        Err(PrimitiveError::Metadata { .. })
    ));
    v["transitions"][0][0] = 2.0.into();
    assert!(matches!(
        parse(&serde_json::to_string(&v).unwrap()),
        Err(PrimitiveError::Hmm(HmmError::FileField { .. }))
    ));
    assert!(matches!(
        PrimitiveModel::load(&PathBuf::from("/nonexistent/model.json")),
        Err(PrimitiveError::Hmm(HmmError::Io { .. }))
    ));
}

/// Saving and loading a learned primitive gives the same model and predictions.
#[test]
fn learned_model_round_trips() {
    let (m, _) = learn_primitive(
        &clips(&[1, 2]),
        &LearnOptions {
            n_states: 12,
            n_iter: 5,
            ..LearnOptions::default()
        },
        &mut |_, _| {},
    )
    .unwrap();
    let text = m.to_json_string().unwrap();
    let back = PrimitiveModel::from_json_str(&text, &PathBuf::from("mem.json")).unwrap();
    // Floats round-trip to within an ulp (serde_json without `float_roundtrip`).
    let close = |a: &[f64], b: &[f64]| {
        a.len() == b.len()
            && a.iter()
                .zip(b)
                .all(|(x, y)| (x - y).abs() <= 1e-12 * (1.0 + x.abs()))
    };
    let (ma, mb) = (m.meta(), back.meta());
    assert_eq!(ma.name, mb.name);
    assert_eq!(ma.feature_names, mb.feature_names);
    assert!(close(&ma.state_entry_phase_s, &mb.state_entry_phase_s));
    assert!(close(&ma.state_duration_s, &mb.state_duration_s));
    assert_eq!(ma.stance_events.len(), mb.stance_events.len());
    assert!(close(
        m.hmm().transitions().as_slice(),
        back.hmm().transitions().as_slice()
    ));
    let mut a = vec![0.0; m.dim()];
    let mut b = vec![0.0; m.dim()];
    for k in 0..50 {
        let ph = k as f64 * 0.031;
        m.mean_features_at_phase(ph, &mut a);
        back.mean_features_at_phase(ph, &mut b);
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-9);
        }
    }
}

/// *Learn this walk*: one trial of a person (CMU 12_02, 5.6 s) learned as the workbench
/// learns the walk in front of the sensors, then the person's other trials (12_01, 12_03)
/// predicted with that model alone: no stance change missed, and timing as the source
/// paper's Table 1 protocol gives for one person's model on their other walks.
#[test]
fn learning_this_walk_predicts_the_persons_other_walks() {
    use mimic_core::primitives::{learn_this_walk, LEARN_THIS_WALK_MIN_S};
    let dir = repo_root().join("assets/mocap/cmu/subject12");
    let walk = load_clip(&dir.join("12_02.bvh")).unwrap();
    let (model, report) = learn_this_walk(&walk, 0.0, walk.duration_s(), "subject 12").unwrap();
    assert_eq!(model.name(), "subject 12");
    assert!(report.n_cycles >= 2, "{report:?}");
    eprintln!(
        "learned `{}` from {} frames, {} cycles of {:.3} s in {:.2} s",
        model.name(),
        report.n_frames,
        report.n_cycles,
        report.period_s,
        report.learn_time_s
    );
    // It joins the bundled database (same features) and replaces itself when learned again.
    let db = shipped_db().with_primitive(model.clone()).unwrap();
    assert_eq!(db.len(), 4);
    assert_eq!(db.with_primitive(model.clone()).unwrap().len(), 4);
    let own = PrimitiveDatabase::new(vec![model]).unwrap();
    let others: Vec<(String, HumanClip)> = ["12_01.bvh", "12_03.bvh"]
        .iter()
        .map(|f| (f.to_string(), load_clip(&dir.join(f)).unwrap()))
        .collect();
    let e = evaluate_prediction(
        &own,
        &others,
        &EvalOptions::default(),
        &PredictorOptions::default(),
    )
    .unwrap();
    let s = &e.timing_error_s;
    eprintln!(
        "12_01 + 12_03 with the learned model: {} changes, {} missed, mean {:+.3} s, sd {:.3} s",
        e.stance_changes, e.missed, s.mean, s.sd
    );
    assert!(e.stance_changes >= 8, "{} stance changes", e.stance_changes);
    assert_eq!(e.missed, 0, "missed stance changes");
    assert!(s.mean.abs() <= 0.05 && s.sd <= 0.12, "timing {s:?}");
    // Too short a stretch or no name: typed errors, nothing learned.
    let short = learn_this_walk(&walk, 1.0, 1.0 + 0.5 * LEARN_THIS_WALK_MIN_S, "x");
    assert!(
        matches!(short, Err(PrimitiveError::InvalidParameter { ref field, .. }) if field == "stretch"),
        "{short:?}"
    );
    let unnamed = learn_this_walk(&walk, 0.0, walk.duration_s(), "  ");
    assert!(
        matches!(unnamed, Err(PrimitiveError::InvalidParameter { ref field, .. }) if field == "name"),
        "{unnamed:?}"
    );
}
