//! Leave-one-subject-out evaluation (`runtime::subjects`): every subject is held out once and
//! never learned from in its own fold, the folds pool to the sum of their parts, and the
//! held-out clips run through the robot's loop in all three modes. The repository ships one
//! CMU subject, so the folds here hold out two halves of subject 07's walks as two
//! "subjects" (`scripts/figures subjects` runs the seven CMU subjects of the shared data).

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use std::path::PathBuf;

use mimic_core::mocap::load::load_clip;
use mimic_core::primitives::{bundled_sway_path, EvalOptions, LearnOptions};
use mimic_core::runtime::simulate::SimulateOptions;
use mimic_core::runtime::subjects::{
    leave_one_subject_out, SubjectClips, SubjectsError, SubjectsOptions, MODES,
};

fn clip(name: &str) -> (String, mimic_core::mocap::skeleton::HumanClip) {
    let path = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/mocap/cmu/subject07"
    ))
    .join(format!("{name}.bvh"));
    (name.to_owned(), load_clip(&path).unwrap())
}

fn options(prediction_only: bool) -> SubjectsOptions {
    SubjectsOptions {
        eval: EvalOptions::default(),
        simulate: SimulateOptions::default(),
        sway: load_clip(&bundled_sway_path()).unwrap(),
        prediction_only,
        features: LearnOptions::default().feature_set,
        eval_only: Vec::new(),
    }
}

#[test]
fn each_subject_is_held_out_once_and_the_folds_pool_to_their_sum() {
    let subjects = vec![
        SubjectClips {
            subject: "a".into(),
            clips: vec![clip("07_01"), clip("07_02"), clip("07_04")],
        },
        SubjectClips {
            subject: "b".into(),
            clips: vec![clip("07_03"), clip("07_05")],
        },
    ];
    let mut seen = Vec::new();
    let report = leave_one_subject_out(&subjects, &options(false), &mut |f| {
        seen.push(f.subject.clone())
    })
    .unwrap();
    assert_eq!(seen, ["a", "b"]);
    // Each fold learns from the other subject's clips only.
    assert_eq!(report.folds[0].training_clips, 2);
    assert_eq!(report.folds[1].training_clips, 3);
    for (fold, held_out) in report.folds.iter().zip(&subjects) {
        let scored: Vec<_> = fold
            .prediction
            .clips
            .iter()
            .map(|c| c.file.as_str())
            .collect();
        let expected: Vec<_> = held_out.clips.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(
            scored, expected,
            "fold {} scores its own clips",
            fold.subject
        );
        assert!(fold.prediction.stance_changes > 0, "fold {}", fold.subject);
        // Every held-out clip runs in every mode.
        assert_eq!(fold.runs.len(), held_out.clips.len() * MODES.len());
        for (label, pooled) in &fold.pooled {
            assert_eq!(pooled.runs, held_out.clips.len(), "{label}");
        }
    }
    // The pooled figures are the folds' sums.
    let p = report.prediction;
    let sum = |f: fn(&mimic_core::primitives::PredictionEval) -> usize| {
        report.folds.iter().map(|x| f(&x.prediction)).sum::<usize>()
    };
    assert_eq!(p.stance_changes, sum(|e| e.stance_changes));
    assert_eq!(p.missed, sum(|e| e.missed));
    assert_eq!(p.skipped, sum(|e| e.skipped));
    for (k, (label, pooled)) in report.pooled.iter().enumerate() {
        let runs: usize = report.folds.iter().map(|f| f.pooled[k].1.runs).sum();
        let falls: usize = report.folds.iter().map(|f| f.pooled[k].1.falls).sum();
        assert_eq!((pooled.runs, pooled.falls), (runs, falls), "{label}");
    }
    // The oracle, a correct prediction, keeps the robot up on these walks and follows them.
    let (_, oracle) = &report.pooled[1];
    assert_eq!(oracle.falls, 0);
    assert!(
        oracle.without_delay * 10 >= oracle.followed * 8,
        "{oracle:?}"
    );
}

#[test]
fn one_subject_cannot_be_held_out() {
    let subjects = vec![SubjectClips {
        subject: "a".into(),
        clips: vec![clip("07_01")],
    }];
    let err = leave_one_subject_out(&subjects, &options(true), &mut |_| {}).unwrap_err();
    assert!(
        matches!(err, SubjectsError::TooFewSubjects { found: 1 }),
        "{err}"
    );
}
