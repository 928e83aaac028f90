//! Stance-change timing evaluation of the predictor (the source paper's Table 1, `mimic eval prediction`).
//!
//! Definition, per test clip:
//! * **Ground truth**: the offline stance estimator ([`estimate_clip`], with the database's
//!   stance parameters) on the full clip; every change from DS to LS or RS at time `T` is a
//!   DS→SS change to score.
//! * The predictor runs causally over the clip frame by frame (online stance estimator, as in
//!   the control loop). The **prediction issued at `T - horizon`** is the output of the last
//!   frame at or before `T - horizon`.
//! * **Matching**: the first change of that prediction that goes from DS to the *same* single
//!   support as the ground truth (DS→LS for DS→LS, DS→RS for DS→RS) and lies within
//!   `±horizon / 2` of `T` is matched; the timing error is its predicted time minus `T`.
//!   (Same-side matching: steps alternate every ~0.5 s, so a `±0.6 s` window also holds the
//!   other foot's lift-off; matching it would score the wrong step.) No match: **missed**.
//! * Changes too early in the clip to have a prediction issued after the recognition
//!   window, `T < horizon + window_s`, are counted as **skipped**, not scored.
//! * `by_lead_s`: the same scoring (same scored changes, same `±horizon / 2` window) with the
//!   prediction issued `lead` seconds before `T`, for each lead of [`EvalOptions::leads_s`].
//!
//! Statistics pool all scored changes of all clips: mean, sample standard deviation, max and
//! min of the timing errors (seconds).
//!
//! **Recognition**: the recognised primitive's recognition margin ([`Recognition`]) at every
//! frame whose window is full, per clip and pooled: its 1st and 5th percentiles, median, and
//! the share of those frames below [`EvalOptions::recognition_floor_nats`] (the frames on
//! which predict mode would set the predictions aside as motion no primitive explains).

use serde::{Deserialize, Serialize};

use super::database::PrimitiveDatabase;
use super::predictor::{Predictor, PredictorOptions, Recognition, DEFAULT_RECOGNITION_FLOOR_NATS};
use super::Result;
use crate::mocap::skeleton::HumanClip;
use crate::mocap::stance::{estimate_clip, Stance};

/// Options of [`evaluate_prediction`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalOptions {
    /// Horizon `L` (the lead of the scored prediction), seconds.
    pub horizon_s: f64,
    /// Extra leads for `by_lead_s`, seconds (each at most `horizon_s`).
    pub leads_s: Vec<f64>,
    /// Resample test clips to this rate first (None: their own rate).
    pub rate_hz: Option<f64>,
    /// The recognition margin below which a frame counts as not explained, nats per frame.
    pub recognition_floor_nats: f64,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            horizon_s: 1.2,
            leads_s: vec![0.2, 0.4, 0.6, 0.8, 1.0, 1.2],
            rate_hz: None,
            recognition_floor_nats: DEFAULT_RECOGNITION_FLOOR_NATS,
        }
    }
}

/// The recognition margins of a set of frames (nats per frame; NaN when no frame had a full
/// window of a calibrated primitive).
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecognitionStats {
    /// Frames with a margin.
    pub frames: usize,
    /// 1st percentile.
    pub p01_nats: f64,
    /// 5th percentile.
    pub p05_nats: f64,
    /// Median.
    pub median_nats: f64,
    /// Share of the frames below the floor.
    pub below_floor_share: f64,
}

impl RecognitionStats {
    /// Statistics of `margins` against `floor_nats`.
    pub fn of(margins: &[f64], floor_nats: f64) -> Self {
        let mut m: Vec<f64> = margins.iter().copied().filter(|v| v.is_finite()).collect();
        m.sort_by(f64::total_cmp);
        let q = |p: f64| {
            let last = m.len().saturating_sub(1);
            m.get(((p * last as f64).round() as usize).min(last))
                .copied()
                .unwrap_or(f64::NAN)
        };
        let below = m.iter().filter(|v| **v < floor_nats).count();
        Self {
            frames: m.len(),
            p01_nats: q(0.01),
            p05_nats: q(0.05),
            median_nats: q(0.5),
            below_floor_share: if m.is_empty() {
                f64::NAN
            } else {
                below as f64 / m.len() as f64
            },
        }
    }
}

/// Mean, sample standard deviation, max and min of timing errors (seconds; NaN — written as
/// `null` in JSON — when there are none; sd is 0 for a single error).
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TimingStats {
    /// Mean error.
    pub mean: f64,
    /// Sample standard deviation.
    pub sd: f64,
    /// Largest error.
    pub max: f64,
    /// Smallest error.
    pub min: f64,
}

impl TimingStats {
    /// Statistics of `errors`.
    pub fn of(errors: &[f64]) -> Self {
        if errors.is_empty() {
            return Self {
                mean: f64::NAN,
                sd: f64::NAN,
                max: f64::NAN,
                min: f64::NAN,
            };
        }
        let n = errors.len() as f64;
        let mean = errors.iter().sum::<f64>() / n;
        let var = if errors.len() > 1 {
            errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0)
        } else {
            0.0
        };
        Self {
            mean,
            sd: var.sqrt(),
            max: errors.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            min: errors.iter().copied().fold(f64::INFINITY, f64::min),
        }
    }
}

/// Scores at one lead.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LeadStats {
    /// Lead of the prediction, seconds.
    pub lead_s: f64,
    /// Matched changes.
    pub matched: usize,
    /// Missed changes.
    pub missed: usize,
    /// Timing errors of the matched ones.
    pub timing_error_s: TimingStats,
}

/// One scored or skipped change.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScoredChange {
    /// Ground-truth time, seconds.
    pub t_s: f64,
    /// `LS` or `RS`.
    pub to: Stance,
    /// Timing error at the horizon (None: missed or skipped).
    pub error_s: Option<f64>,
    /// Skipped (too early in the clip).
    pub skipped: bool,
}

/// Per-clip results.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClipEval {
    /// Clip name.
    pub file: String,
    /// Frame rate evaluated at, Hz.
    pub rate_hz: f64,
    /// Ground-truth DS→SS changes.
    pub changes: Vec<ScoredChange>,
    /// Fraction of frames on which each primitive was recognised, by database order.
    pub recognised_fraction: Vec<f64>,
    /// The recognised primitive's recognition margins.
    pub recognition: RecognitionStats,
}

/// Result of [`evaluate_prediction`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PredictionEval {
    /// Scored DS→SS changes (matched + missed).
    pub stance_changes: usize,
    /// Missed changes.
    pub missed: usize,
    /// Skipped changes (`T < horizon + window`).
    pub skipped: usize,
    /// Timing errors at the horizon.
    pub timing_error_s: TimingStats,
    /// Scores by lead.
    pub by_lead_s: Vec<LeadStats>,
    /// Horizon, seconds.
    pub horizon_s: f64,
    /// Recognition window, seconds.
    pub window_s: f64,
    /// The recognised primitive's recognition margins over all clips.
    pub recognition: RecognitionStats,
    /// Per clip.
    pub clips: Vec<ClipEval>,
}

/// Predicted DS→SS changes of one frame: `(t_s, to)`.
type FramePrediction = Vec<(f64, Stance)>;

fn match_change(pred: &[(f64, Stance)], t: f64, to: Stance, half_window: f64) -> Option<f64> {
    pred.iter()
        .find(|(tp, s)| *s == to && (tp - t).abs() <= half_window)
        .map(|(tp, _)| tp - t)
}

/// Runs the predictor over every clip and scores its stance-change predictions (see the
/// module documentation for the definition). `popts.horizon_s` is set to `opts.horizon_s`.
pub fn evaluate_prediction(
    db: &PrimitiveDatabase,
    clips: &[(String, HumanClip)],
    opts: &EvalOptions,
    popts: &PredictorOptions,
) -> Result<PredictionEval> {
    let popts = PredictorOptions {
        horizon_s: opts.horizon_s,
        ..*popts
    };
    let h = opts.horizon_s;
    let mut leads: Vec<f64> = opts
        .leads_s
        .iter()
        .copied()
        .filter(|l| *l <= h + 1e-9)
        .collect();
    if !leads.iter().any(|l| (l - h).abs() < 1e-9) {
        leads.push(h);
    }
    let mut per_lead: Vec<(Vec<f64>, usize)> = vec![(Vec::new(), 0); leads.len()];
    let mut errors = Vec::new();
    let (mut scored, mut missed, mut skipped) = (0usize, 0usize, 0usize);
    let mut out_clips = Vec::with_capacity(clips.len());
    let mut all_margins = Vec::new();
    for (name, clip0) in clips {
        let resampled;
        let clip = match opts.rate_hz {
            Some(r) if (r - clip0.rate_hz).abs() > 1e-9 => {
                resampled = clip0.resample(r);
                &resampled
            }
            _ => clip0,
        };
        let mut pred = Predictor::new(db.clone(), clip.rate_hz, popts)?;
        let mut frames: Vec<(f64, FramePrediction)> = Vec::with_capacity(clip.frames.len());
        let mut recognised = vec![0usize; db.len()];
        let mut margins = Vec::with_capacity(clip.frames.len());
        for f in &clip.frames {
            match pred.step(f) {
                Ok(p) => {
                    if let Some(c) = recognised.get_mut(p.primitive) {
                        *c += 1;
                    }
                    if let Recognition::Margin(m) = p.recognition {
                        margins.push(m);
                    }
                    frames.push((
                        f.t_s,
                        p.changes
                            .iter()
                            .filter(|c| c.from == Stance::DS && c.to != Stance::DS)
                            .map(|c| (c.t_s, c.to))
                            .collect(),
                    ));
                }
                Err(_) => frames.push((f.t_s, Vec::new())),
            }
        }
        let truth = estimate_clip(clip, &db.stance_params());
        let mut changes = Vec::new();
        for c in truth
            .changes
            .iter()
            .filter(|c| c.from == Stance::DS && c.to != Stance::DS)
        {
            let t = c.t_s;
            if t < h + popts.window_s {
                skipped += 1;
                changes.push(ScoredChange {
                    t_s: t,
                    to: c.to,
                    error_s: None,
                    skipped: true,
                });
                continue;
            }
            scored += 1;
            let at = |lead: f64| -> Option<&FramePrediction> {
                let i = frames.partition_point(|(tf, _)| *tf <= t - lead + 1e-9);
                i.checked_sub(1).and_then(|i| frames.get(i)).map(|(_, p)| p)
            };
            let err = at(h).and_then(|p| match_change(p, t, c.to, 0.5 * h));
            match err {
                Some(e) => errors.push(e),
                None => missed += 1,
            }
            for (li, lead) in leads.iter().enumerate() {
                match at(*lead).and_then(|p| match_change(p, t, c.to, 0.5 * h)) {
                    Some(e) => per_lead[li].0.push(e),
                    None => per_lead[li].1 += 1,
                }
            }
            changes.push(ScoredChange {
                t_s: t,
                to: c.to,
                error_s: err,
                skipped: false,
            });
        }
        let total = clip.frames.len().max(1) as f64;
        out_clips.push(ClipEval {
            file: name.clone(),
            rate_hz: clip.rate_hz,
            changes,
            recognised_fraction: recognised.iter().map(|c| *c as f64 / total).collect(),
            recognition: RecognitionStats::of(&margins, opts.recognition_floor_nats),
        });
        all_margins.extend(margins);
    }
    Ok(PredictionEval {
        stance_changes: scored,
        missed,
        skipped,
        timing_error_s: TimingStats::of(&errors),
        by_lead_s: leads
            .iter()
            .zip(&per_lead)
            .map(|(l, (e, m))| LeadStats {
                lead_s: *l,
                matched: e.len(),
                missed: *m,
                timing_error_s: TimingStats::of(e),
            })
            .collect(),
        horizon_s: h,
        window_s: popts.window_s,
        recognition: RecognitionStats::of(&all_margins, opts.recognition_floor_nats),
        clips: out_clips,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_and_matching() {
        let s = TimingStats::of(&[0.1, -0.1, 0.3]);
        assert!((s.mean - 0.1).abs() < 1e-12);
        assert!((s.sd - 0.2).abs() < 1e-12);
        assert_eq!((s.max, s.min), (0.3, -0.1));
        assert!(TimingStats::of(&[]).mean.is_nan());
        let pred = [(1.0, Stance::RS), (1.5, Stance::LS), (2.1, Stance::LS)];
        // First same-side change within the window.
        assert_eq!(match_change(&pred, 2.0, Stance::LS, 0.6), Some(-0.5));
        assert_eq!(match_change(&pred, 2.0, Stance::RS, 0.6), None);
        assert!((match_change(&pred, 1.1, Stance::RS, 0.6).unwrap() + 0.1).abs() < 1e-12);
    }

    #[test]
    fn recognition_stats_count_the_frames_below_the_floor() {
        let margins: Vec<f64> = (0..100).map(|i| f64::from(i) - 10.0).collect();
        let s = RecognitionStats::of(&margins, -4.0);
        assert_eq!(s.frames, 100);
        assert!((s.below_floor_share - 0.06).abs() < 1e-12);
        assert_eq!(s.median_nats, 40.0);
        assert_eq!(s.p01_nats, -9.0);
        let none = RecognitionStats::of(&[f64::NAN], -4.0);
        assert_eq!(none.frames, 0);
        assert!(none.below_floor_share.is_nan() && none.median_nats.is_nan());
    }
}
