//! Validation of the stance estimator against force plates.
//!
//! Ground truth comes from [`super::forceplate`]: a foot is in contact while its plate's
//! vertical force exceeds the threshold, and it is *known* only in the frames where the foot
//! is wholly over a plate (plate outlines from the C3D `FORCE_PLATFORM:CORNERS`). Scoring:
//! * **agreement**: over the known foot-frames only, the fraction where the estimator's
//!   per-foot support ([`StanceTrack::support`]) equals the plate contact;
//! * **onset error**: for every plate contact onset of a foot (force crossing the threshold,
//!   at the plate rate), the nearest support onset the estimator gives that foot within
//!   ±[`MATCH_WINDOW_S`]; error = estimate − truth, seconds. An onset with no estimate in the
//!   window counts as missed.
//!
//! The estimator runs on the markers of the same trial (heel and toe markers → foot points).

use std::path::Path;

use serde::Serialize;
use thiserror::Error;

use super::forceplate::{load_gait_trial, ForcePlateError, GroundTruthOptions};
use super::skeleton::Side;
use super::stance::{estimate_clip, StanceParams, StanceTrack};

/// Onsets further apart than this are not matched, seconds.
pub const MATCH_WINDOW_S: f64 = 0.15;

/// Errors of the evaluation.
#[derive(Debug, Error)]
pub enum StanceEvalError {
    #[error(transparent)]
    Trial(#[from] ForcePlateError),
}

/// Result for one trial.
#[derive(Clone, Debug, Serialize)]
pub struct TrialScore {
    pub file: String,
    pub known_foot_frames: usize,
    pub agreeing_foot_frames: usize,
    pub agreement: f64,
    /// Estimate − truth per matched onset, seconds.
    pub onset_errors_s: Vec<f64>,
    pub missed_onsets: usize,
}

/// Summary over several trials.
#[derive(Clone, Debug, Serialize)]
pub struct EvalSummary {
    pub trials: Vec<TrialScore>,
    /// Pooled agreement over all known foot-frames.
    pub agreement: f64,
    pub onset_error_mean_s: f64,
    /// Largest absolute onset error, seconds.
    pub onset_error_max_abs_s: f64,
    pub onsets: usize,
    pub missed_onsets: usize,
}

fn support_onsets_s(track: &StanceTrack, side: Side) -> Vec<f64> {
    let i = side.index();
    track
        .support
        .windows(2)
        .zip(track.t_s.iter().skip(1))
        .filter(|(w, _)| !w[0][i] && w[1][i])
        .map(|(_, t)| *t)
        .collect()
}

/// Scores one trial.
pub fn evaluate_trial(
    path: &Path,
    params: &StanceParams,
    truth_opts: &GroundTruthOptions,
) -> Result<TrialScore, StanceEvalError> {
    let trial = load_gait_trial(path, truth_opts)?;
    let track = estimate_clip(&trial.clip, params);
    let score = trial.truth.score(&track.support);
    let mut errors = Vec::new();
    let mut missed = 0;
    for side in Side::BOTH {
        let est = support_onsets_s(&track, side);
        for t in trial.truth.onsets_s(side) {
            let best = est
                .iter()
                .map(|e| e - t)
                .filter(|d| d.abs() <= MATCH_WINDOW_S)
                .min_by(|a, b| a.abs().total_cmp(&b.abs()));
            match best {
                Some(d) => errors.push(d),
                None => missed += 1,
            }
        }
    }
    Ok(TrialScore {
        file: path.display().to_string(),
        known_foot_frames: score.scored,
        agreeing_foot_frames: score.agree,
        agreement: score.agreement(),
        onset_errors_s: errors,
        missed_onsets: missed,
    })
}

/// Scores several trials and pools the figures.
pub fn evaluate(
    paths: &[&Path],
    params: &StanceParams,
    truth_opts: &GroundTruthOptions,
) -> Result<EvalSummary, StanceEvalError> {
    let mut trials = Vec::with_capacity(paths.len());
    for p in paths {
        trials.push(evaluate_trial(p, params, truth_opts)?);
    }
    let known: usize = trials.iter().map(|t| t.known_foot_frames).sum();
    let agree: usize = trials.iter().map(|t| t.agreeing_foot_frames).sum();
    let errs: Vec<f64> = trials
        .iter()
        .flat_map(|t| t.onset_errors_s.iter().copied())
        .collect();
    let mean = if errs.is_empty() {
        0.0
    } else {
        errs.iter().sum::<f64>() / errs.len() as f64
    };
    let max_abs = errs.iter().fold(0.0f64, |m, e| m.max(e.abs()));
    Ok(EvalSummary {
        agreement: if known == 0 {
            1.0
        } else {
            agree as f64 / known as f64
        },
        onset_error_mean_s: mean,
        onset_error_max_abs_s: max_abs,
        onsets: errs.len(),
        missed_onsets: trials.iter().map(|t| t.missed_onsets).sum(),
        trials,
    })
}
