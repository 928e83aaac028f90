//! Leave-one-subject-out evaluation (`mimic eval subjects`): how the prediction and the
//! balanced imitation do for people the primitives were not learned from.
//!
//! The clips are grouped by subject (a clip's subject is the name of the folder it lies in,
//! e.g. `subject07`). Each subject is held out once: the primitive database is learned from
//! every other subject's clips (less those marked evaluation-only) with the bundled models'
//! settings
//! ([`learn_database`]: the walking primitive, and the standing and squatting primitives
//! built from the same clips), and nothing is tuned on the held-out fold. The held-out clips
//! are then scored for stance-change timing at the prediction horizon (the source paper's
//! Table 1, [`evaluate_prediction`]) and run through the robot's loop on the simulated NAO
//! in direct mode, with the oracle and with the fold's HMM predictor ([`simulate_observed`]).
//! Per fold and pooled over the folds.

use crate::mocap::skeleton::HumanClip;
use crate::primitives::eval::{ClipEval, TimingStats};
use crate::primitives::features::FeatureSet;
use crate::primitives::{
    base_standing_frame, evaluate_prediction, learn_primitive, BuildKind, CycleSource, EvalOptions,
    LearnOptions, PredictionEval, PredictorOptions, PrimitiveDatabase, PrimitiveError,
};

use super::simulate::{
    simulate_observed, PooledFigures, Prediction, SimulateError, SimulateOptions, SimulateReport,
};
use crate::kinematics::RobotModel;

/// Errors of the evaluation.
#[derive(Debug, thiserror::Error)]
pub enum SubjectsError {
    /// Fewer than two subjects: nothing to hold out.
    #[error("leave-one-subject-out needs clips of at least two subjects, got {found}")]
    TooFewSubjects {
        /// Subjects found.
        found: usize,
    },
    /// A training clip has no double-support frame to build the standing primitives from.
    #[error("{clip}: no double-support frame to build the standing and squatting primitives from")]
    NoStandingFrame {
        /// Clip name.
        clip: String,
    },
    /// Learning or scoring a primitive.
    #[error("subject {subject}: {source}")]
    Primitive {
        /// The held-out subject of the fold.
        subject: String,
        /// What failed.
        #[source]
        source: PrimitiveError,
    },
    /// A simulated run.
    #[error("subject {subject}, {clip} ({mode}): {source}")]
    Simulate {
        /// The held-out subject of the fold.
        subject: String,
        /// The clip.
        clip: String,
        /// The mode.
        mode: &'static str,
        /// What failed.
        #[source]
        source: Box<SimulateError>,
    },
}

/// The clips of one subject.
#[derive(Debug, Clone)]
pub struct SubjectClips {
    /// Subject name.
    pub subject: String,
    /// `(name, clip)` pairs.
    pub clips: Vec<(String, HumanClip)>,
}

impl SubjectClips {
    /// Loads motion files grouped by subject, a file's subject being the folder it lies in
    /// (`assets/mocap/cmu/subject07/07_01.bvh` belongs to `subject07`); subjects and their
    /// clips in the order first met, each clip named by its path as given.
    pub fn by_folder<P: AsRef<std::path::Path>>(
        files: &[P],
    ) -> Result<Vec<SubjectClips>, crate::mocap::load::LoadError> {
        let mut subjects: Vec<SubjectClips> = Vec::new();
        for file in files {
            let file = file.as_ref();
            let subject = file
                .parent()
                .and_then(|p| p.file_name())
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let clip = crate::mocap::load::load_clip(file)?;
            let name = file.display().to_string();
            match subjects.iter_mut().find(|s| s.subject == subject) {
                Some(s) => s.clips.push((name, clip)),
                None => subjects.push(SubjectClips {
                    subject,
                    clips: vec![(name, clip)],
                }),
            }
        }
        Ok(subjects)
    }
}

/// Options of the evaluation.
#[derive(Debug, Clone)]
pub struct SubjectsOptions {
    /// Prediction scoring (horizon, window, rate).
    pub eval: EvalOptions,
    /// Simulated runs (parameters, lead-in); the prediction source is set per mode.
    pub simulate: SimulateOptions,
    /// The recording whose pelvis sway the built standing and squatting clips carry.
    pub sway: HumanClip,
    /// Skip the balance runs (prediction timing only).
    pub prediction_only: bool,
    /// Feature set the fold's primitives are learned with.
    pub features: FeatureSet,
    /// Clips (by name) scored when their subject is held out but never learned from (as the
    /// bundled walking primitive leaves out walks on uneven terrain).
    pub eval_only: Vec<String>,
}

/// The modes every held-out clip runs in.
pub const MODES: [(&str, Prediction); 3] = [
    ("off", Prediction::Off),
    ("oracle", Prediction::Oracle),
    ("hmm", Prediction::Model),
];

/// One balance run of a held-out clip.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BalanceRun {
    /// Clip name.
    pub clip: String,
    /// Mode label (`off`, `oracle`, `hmm`).
    pub mode: &'static str,
    /// The run's figures.
    pub report: SimulateReport,
}

/// One held-out subject.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SubjectFold {
    /// The held-out subject.
    pub subject: String,
    /// Training clips (every other subject's).
    pub training_clips: usize,
    /// Stance-change timing on the held-out clips.
    pub prediction: PredictionEval,
    /// Balance runs of the held-out clips, per clip and mode.
    pub runs: Vec<BalanceRun>,
    /// The runs pooled per mode, in [`MODES`] order.
    pub pooled: Vec<(&'static str, PooledFigures)>,
}

/// Every fold, and the folds pooled.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SubjectsReport {
    /// Per held-out subject.
    pub folds: Vec<SubjectFold>,
    /// Stance-change timing pooled over every held-out clip: scored changes, missed, and the
    /// timing error statistics of the matched ones.
    pub prediction: PooledPrediction,
    /// Balance runs pooled over every fold, per mode.
    pub pooled: Vec<(&'static str, PooledFigures)>,
}

/// Stance-change timing pooled over folds.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct PooledPrediction {
    /// Scored DS→SS changes.
    pub stance_changes: usize,
    /// Of those, missed.
    pub missed: usize,
    /// Skipped (too early in a clip to be predicted at the horizon).
    pub skipped: usize,
    /// Timing error of the matched changes at the horizon (s).
    pub timing_error_s: TimingStats,
    /// Held-out frames with a recognition margin (a full window of a calibrated primitive).
    pub recognition_frames: usize,
    /// Share of those below the recognition floor (predictions set aside as motion no
    /// primitive explains).
    pub below_recognition_floor_share: f64,
}

impl PooledPrediction {
    fn of<'a>(clips: impl IntoIterator<Item = &'a ClipEval>) -> Self {
        let (mut scored, mut missed, mut skipped) = (0, 0, 0);
        let mut errors = Vec::new();
        let (mut frames, mut below) = (0usize, 0.0f64);
        let clips: Vec<&ClipEval> = clips.into_iter().collect();
        for r in clips.iter().map(|c| c.recognition) {
            if r.frames > 0 {
                frames += r.frames;
                below += r.below_floor_share * r.frames as f64;
            }
        }
        for change in clips.iter().flat_map(|c| &c.changes) {
            if change.skipped {
                skipped += 1;
                continue;
            }
            scored += 1;
            match change.error_s {
                Some(e) => errors.push(e),
                None => missed += 1,
            }
        }
        Self {
            stance_changes: scored,
            missed,
            skipped,
            timing_error_s: TimingStats::of(&errors),
            recognition_frames: frames,
            below_recognition_floor_share: if frames > 0 {
                below / frames as f64
            } else {
                f64::NAN
            },
        }
    }
}

/// Learns the three primitives of the bundled database from `clips` with the bundled models'
/// settings (`assets/models/README.md`): `walking` (20 states, 30 EM iterations, ridge 1e-3)
/// from the clips; `standing` (4 states) and `squatting` (10 states), 20 iterations, ridge
/// 4e-3, fixed 2 s cycles, from clips built on each clip's base standing frame with the pelvis
/// sway of `sway`.
///
/// # Errors
/// [`SubjectsError::NoStandingFrame`] for a clip without double support; learning errors
/// (named by `subject`, the fold's held-out subject).
pub fn learn_database(
    clips: &[(String, HumanClip)],
    sway: &HumanClip,
    features: FeatureSet,
    subject: &str,
) -> Result<PrimitiveDatabase, SubjectsError> {
    let primitive = |source| SubjectsError::Primitive {
        subject: subject.to_owned(),
        source,
    };
    let walking_opts = LearnOptions {
        name: "walking".into(),
        feature_set: features,
        ..LearnOptions::default()
    };
    let (walking, _) = learn_primitive(clips, &walking_opts, &mut |_, _| {}).map_err(primitive)?;
    let mut standing_clips = Vec::with_capacity(clips.len());
    let mut squat_clips = Vec::with_capacity(clips.len());
    let period_s = 2.0;
    for (name, clip) in clips {
        let base = base_standing_frame(clip, &walking_opts.stance_params)
            .ok_or_else(|| SubjectsError::NoStandingFrame { clip: name.clone() })?;
        for (kind, list) in [
            (BuildKind::Standing, &mut standing_clips),
            (BuildKind::Squatting, &mut squat_clips),
        ] {
            list.push((
                format!("{} built from {name}", kind.name()),
                kind.build(&base, sway, period_s, clip.rate_hz)
                    .map_err(primitive)?,
            ));
        }
    }
    let built = |name: &str, n_states| LearnOptions {
        name: name.into(),
        n_states,
        n_iter: 20,
        ridge: 4e-3,
        cycle: CycleSource::Fixed { period_s },
        feature_set: features,
        ..LearnOptions::default()
    };
    let (standing, _) = learn_primitive(&standing_clips, &built("standing", 4), &mut |_, _| {})
        .map_err(primitive)?;
    let (squatting, _) = learn_primitive(&squat_clips, &built("squatting", 10), &mut |_, _| {})
        .map_err(primitive)?;
    PrimitiveDatabase::new(vec![walking, standing, squatting]).map_err(primitive)
}

/// Holds out each subject once (see the module documentation); `on_fold` sees each fold
/// as it is done.
///
/// # Errors
/// [`SubjectsError`]: fewer than two subjects, learning, scoring or simulation errors.
pub fn leave_one_subject_out(
    subjects: &[SubjectClips],
    options: &SubjectsOptions,
    on_fold: &mut dyn FnMut(&SubjectFold),
) -> Result<SubjectsReport, SubjectsError> {
    if subjects.len() < 2 {
        return Err(SubjectsError::TooFewSubjects {
            found: subjects.len(),
        });
    }
    let robot = RobotModel::nao_v50().map_err(|e| SubjectsError::Simulate {
        subject: String::new(),
        clip: String::new(),
        mode: "",
        source: Box::new(e.into()),
    })?;
    let mut folds = Vec::with_capacity(subjects.len());
    for held_out in subjects {
        let training: Vec<(String, HumanClip)> = subjects
            .iter()
            .filter(|s| s.subject != held_out.subject)
            .flat_map(|s| s.clips.iter().cloned())
            .filter(|(name, _)| !options.eval_only.contains(name))
            .collect();
        let fold = evaluate_fold(held_out, &training, &robot, options)?;
        on_fold(&fold);
        folds.push(fold);
    }
    let prediction = PooledPrediction::of(folds.iter().flat_map(|f| &f.prediction.clips));
    let pooled = MODES
        .iter()
        .map(|(label, _)| {
            let runs = folds
                .iter()
                .flat_map(|f| &f.runs)
                .filter(|r| r.mode == *label)
                .map(|r| &r.report);
            (*label, PooledFigures::of(runs))
        })
        .collect();
    Ok(SubjectsReport {
        folds,
        prediction,
        pooled,
    })
}

fn evaluate_fold(
    held_out: &SubjectClips,
    training: &[(String, HumanClip)],
    robot: &RobotModel,
    options: &SubjectsOptions,
) -> Result<SubjectFold, SubjectsError> {
    let subject = held_out.subject.clone();
    let db = learn_database(training, &options.sway, options.features, &subject)?;
    let prediction = evaluate_prediction(
        &db,
        &held_out.clips,
        &options.eval,
        &PredictorOptions::default(),
    )
    .map_err(|source| SubjectsError::Primitive {
        subject: subject.clone(),
        source,
    })?;
    let mut runs = Vec::new();
    if !options.prediction_only {
        for (name, clip) in &held_out.clips {
            let clip = match options.eval.rate_hz {
                Some(rate) => clip.resample(rate),
                None => clip.clone(),
            };
            for (mode, prediction) in MODES {
                let sim = SimulateOptions {
                    prediction,
                    ..options.simulate.clone()
                };
                let primitives = (prediction == Prediction::Model).then(|| db.clone());
                let report =
                    simulate_observed(robot, &clip, &sim, primitives, None).map_err(|source| {
                        SubjectsError::Simulate {
                            subject: subject.clone(),
                            clip: name.clone(),
                            mode,
                            source: Box::new(source),
                        }
                    })?;
                runs.push(BalanceRun {
                    clip: name.clone(),
                    mode,
                    report,
                });
            }
        }
    }
    let pooled = MODES
        .iter()
        .map(|(label, _)| {
            let of_mode = runs.iter().filter(|r| r.mode == *label).map(|r| &r.report);
            (*label, PooledFigures::of(of_mode))
        })
        .collect();
    Ok(SubjectFold {
        subject,
        training_clips: training.len(),
        prediction,
        runs,
        pooled,
    })
}
