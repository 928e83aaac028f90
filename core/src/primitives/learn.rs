//! Learning a primitive from clips, and building the clips of the non-walking primitives.
//!
//! [`learn_primitive`]:
//! 1. every clip is resampled to the learning rate (default: the first clip's) and labelled
//!    offline by [`estimate_clip`] (the stance of the ground truth); its frames go through the
//!    causal [`FeatureExtractor`] with those labels (a frame missing the pelvis or a foot ends
//!    a sequence);
//! 2. the **phase** of every frame is computed ([`CycleSource`]): for walking, the frames
//!    between two consecutive DS→LS changes are mapped linearly onto `[0, period_s)` (the
//!    period being the mean of those cycles; frames before the first or after the last change
//!    are extrapolated with the nearest cycle's length); for fixed cycles, `t mod period`;
//! 3. a periodic HMM is initialised by cutting the phase into `N` equal parts (means, biased
//!    covariances plus the ridge, stance frequencies plus the pseudo-count; start uniform;
//!    self-transition `1 - N / frames_per_cycle`) and trained by Baum-Welch for `n_iter`
//!    iterations;
//! 4. from the Viterbi paths of the training sequences: each state's entry phase (circular
//!    mean of the phases where paths enter it) and duration (to the next state's entry);
//!    from the labels: the stance timeline (circular median phase of each kind of stance
//!    change that occurs in at least half of the cycles);
//! 5. the temporal Gaussians (source paper eq. 1-3) over `[phase, features]` with the period;
//! 6. the recognition calibration ([`RecognitionCalibration`]): the training sequences run
//!    through the online filter with the predictor's default window, and the quantiles of
//!    the mean log-likelihood per frame over it.
//!
//! Clip builders (the data has no standing or squatting recordings, so these primitives are
//! made from real frames, see each function for exactly how): [`standing_clip`],
//! [`squat_clip`].

use serde::{Deserialize, Serialize};

use super::database::{
    PhaseEvent, PrimitiveMeta, PrimitiveModel, RecognitionCalibration, TrainingInfo,
    PRIMITIVE_FORMAT_VERSION,
};
use super::eval::RecognitionStats;
use super::features::{FeatureExtractor, FeatureParams, FeatureSet};
use super::predictor::PredictorOptions;
use super::{PrimitiveError, Result};
use crate::hmm::{
    CovarianceRegularisation, DiscreteEmission, FitOptions, Hmm, ModelFile, OnlineFilter,
    ScatterPrior, SequenceSet, TemporalGaussians, Topology, UpdateMask,
};
use crate::mocap::skeleton::{ClipMeta, HumanClip, HumanFrame, Segment, LEG_CHAINS};
use crate::mocap::stance::{estimate_clip, Stance, StanceEstimator, StanceParams};
use crate::spatial::{heading_rad, Quat, Vec3};
use nalgebra::{DMatrix, DVector};

/// How the phase of training frames is found.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum CycleSource {
    /// Cycles between consecutive DS→LS changes (walking).
    StanceEvents,
    /// A fixed period: phase = time since the sequence start, modulo `period_s`.
    Fixed {
        /// Period, seconds.
        period_s: f64,
    },
}

/// Options of [`learn_primitive`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearnOptions {
    /// Primitive name.
    pub name: String,
    /// Feature set (a human-model set: `walking` or `walking-no-stance`).
    pub feature_set: FeatureSet,
    /// Feature extraction parameters.
    pub feature_params: FeatureParams,
    /// Stance estimator parameters for the labels.
    pub stance_params: StanceParams,
    /// Number of HMM states `N`.
    pub n_states: usize,
    /// EM iterations `K`.
    pub n_iter: usize,
    /// Learning frame rate (None: the first clip's rate).
    pub rate_hz: Option<f64>,
    /// Phase source.
    pub cycle: CycleSource,
    /// Ridge added to the spatial covariances (m² and (m/s)²), in the initialisation and in
    /// every M-step: keeps states with few frames well conditioned and widens the Gaussians a
    /// little for people other than the demonstrator.
    pub ridge: f64,
    /// Pseudo-count of the categorical stance emission.
    pub discrete_smoothing: f64,
    /// Lower bound of the temporal variance of the temporal Gaussians, s².
    pub min_time_var_s2: f64,
    /// Run E-steps in parallel (rayon).
    pub parallel: bool,
    /// Estimate the state entry phases from the *online* Viterbi end states on the training
    /// frames with causal stance labels (what the predictor sees, so its lag is calibrated
    /// out) instead of the offline Viterbi paths.
    pub online_entry_phases: bool,
}

impl Default for LearnOptions {
    fn default() -> Self {
        Self {
            name: "walking".into(),
            feature_set: FeatureSet::WalkingNormalised,
            feature_params: FeatureParams::default(),
            stance_params: StanceParams::default(),
            n_states: 20,
            n_iter: 30,
            rate_hz: None,
            cycle: CycleSource::StanceEvents,
            ridge: 1e-3,
            discrete_smoothing: 1.0,
            min_time_var_s2: 1e-6,
            parallel: false,
            online_entry_phases: true,
        }
    }
}

/// What [`learn_primitive`] did.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LearnReport {
    /// `ln P(data)` before each M-step.
    pub loglik_history: Vec<f64>,
    /// `ln P(data)` after the last M-step.
    pub loglik_final: f64,
    /// Frames used.
    pub n_frames: usize,
    /// Sequences used.
    pub n_sequences: usize,
    /// Complete cycles.
    pub n_cycles: usize,
    /// Sequences dropped (no phase reference in them, or too short).
    pub dropped_sequences: usize,
    /// Mean cycle period, seconds.
    pub period_s: f64,
    /// Learning rate, Hz.
    pub rate_hz: f64,
    /// Wall time, seconds.
    pub learn_time_s: f64,
}

/// Circular median (the sample minimising the summed circular distance to the others, in
/// `[0, period)`) and the circular standard deviation of the samples within a quarter period
/// of it: robust to the odd spurious stance change.
pub(crate) fn circular_median(phases: &[f64], period_s: f64) -> Option<(f64, f64)> {
    let dist = |a: f64, b: f64| {
        let d = (a - b).rem_euclid(period_s);
        d.min(period_s - d)
    };
    let med = phases
        .iter()
        .map(|&p| (phases.iter().map(|&q| dist(p, q)).sum::<f64>(), p))
        .min_by(|a, b| a.0.total_cmp(&b.0))?
        .1;
    let inliers: Vec<f64> = phases
        .iter()
        .copied()
        .filter(|&q| dist(med, q) <= 0.25 * period_s)
        .collect();
    let sd = circular_mean(&inliers, period_s)
        .map(|(_, sd)| sd)
        .unwrap_or(0.0);
    Some((med.rem_euclid(period_s), sd))
}

/// Circular mean (in `[0, period)`) and circular standard deviation of phases.
pub(crate) fn circular_mean(phases: &[f64], period_s: f64) -> Option<(f64, f64)> {
    if phases.is_empty() {
        return None;
    }
    let (mut c, mut s) = (0.0, 0.0);
    for p in phases {
        let a = std::f64::consts::TAU * p / period_s;
        c += a.cos();
        s += a.sin();
    }
    let n = phases.len() as f64;
    let r = ((c / n).powi(2) + (s / n).powi(2)).sqrt().min(1.0);
    let mean = (s.atan2(c) / std::f64::consts::TAU * period_s).rem_euclid(period_s);
    let sd = if r > 0.0 {
        (-2.0 * r.ln()).max(0.0).sqrt() / std::f64::consts::TAU * period_s
    } else {
        period_s
    };
    Some((mean, sd))
}

struct Sequence {
    frames: Vec<f64>,
    times: Vec<f64>,
    stance: Vec<Stance>,
    /// Stance of the causal estimator (what the predictor sees online).
    online: Vec<Stance>,
}

/// Phases of the frames of one sequence from its phase-0 event times; `None` when the
/// sequence has no event. Returns the phases and the cycle lengths found in it.
fn phases_from_events(
    times: &[f64],
    events: &[f64],
    global_period: Option<f64>,
    period_s: f64,
) -> Option<Vec<f64>> {
    let first = *events.first()?;
    let last = *events.last()?;
    let cycles: Vec<f64> = events.windows(2).map(|w| w[1] - w[0]).collect();
    let first_len = cycles
        .first()
        .copied()
        .or(global_period)
        .unwrap_or(period_s);
    let last_len = cycles.last().copied().or(global_period).unwrap_or(period_s);
    let mut out = Vec::with_capacity(times.len());
    let mut seg = 0usize;
    for &t in times {
        let ph = if t < first {
            period_s * (t - first) / first_len
        } else if t >= last {
            period_s * (t - last) / last_len
        } else {
            while seg + 1 < events.len() && t >= events[seg + 1] {
                seg += 1;
            }
            let a = events[seg];
            let b = events.get(seg + 1).copied().unwrap_or(a + last_len);
            period_s * (t - a) / (b - a)
        };
        out.push(ph.rem_euclid(period_s));
    }
    Some(out)
}

/// The online Viterbi end state per frame of every kept sequence, with the causal stance in
/// the stance element and uniform start probabilities: what the predictor will see.
/// The HMM as the predictor runs it online: the same transitions and emissions, start
/// probabilities uniform (a person may be met anywhere in the cycle).
fn with_uniform_start(hmm: &Hmm) -> Result<Hmm> {
    let n = hmm.n_states();
    let start = DVector::from_element(n, 1.0 / n as f64);
    let online = match hmm.discrete() {
        Some(d) => Hmm::new_with_discrete(
            start,
            hmm.transitions().clone(),
            hmm.means().to_vec(),
            hmm.covariances().to_vec(),
            d.clone(),
        )?,
        None => Hmm::new(
            start,
            hmm.transitions().clone(),
            hmm.means().to_vec(),
            hmm.covariances().to_vec(),
        )?,
    };
    Ok(online)
}

/// The training sequences run through the online filter as the predictor runs them (uniform
/// start, the stance element from the online estimator): the online Viterbi state of every
/// frame, and the mean log-likelihood per frame over the last `window` frames at every frame
/// whose window is full.
struct OnlinePass {
    paths: Vec<Vec<usize>>,
    window_means_nats: Vec<f64>,
}

fn online_pass(
    hmm: &Hmm,
    data: &SequenceSet,
    kept: &[(usize, Vec<f64>)],
    seqs: &[Sequence],
    stance_dim: Option<usize>,
    window: usize,
) -> Result<OnlinePass> {
    let online = with_uniform_start(hmm)?;
    let mut filter = OnlineFilter::new(&online, window.max(1), 1)?;
    let window = filter.window_len();
    let mut x = vec![0.0; data.dim()];
    let mut paths = Vec::with_capacity(kept.len());
    let mut window_means_nats = Vec::with_capacity(data.n_frames());
    for (si, (seq_index, _)) in kept.iter().enumerate() {
        filter.reset();
        let Some(seq) = seqs.get(*seq_index) else {
            continue;
        };
        let mut path = Vec::with_capacity(data.len_of(si));
        for t in 0..data.len_of(si) {
            x.copy_from_slice(data.frame(si, t));
            if let (Some(sd), Some(st)) = (stance_dim, seq.online.get(t)) {
                x[sd] = f64::from(st.code());
            }
            if filter.step(&x).is_err() {
                filter.reset();
                let _ = filter.step(&x);
            } else if filter.window_frames() >= window {
                window_means_nats.push(filter.window_log_likelihood() / window as f64);
            }
            path.push(filter.viterbi_state());
        }
        paths.push(path);
    }
    Ok(OnlinePass {
        paths,
        window_means_nats,
    })
}

/// The recognition calibration from the window means of the training data (`None` when no
/// window was full): the same quantiles as the evaluation reports ([`RecognitionStats`]).
fn recognition_calibration(
    window_means_nats: &[f64],
    window_s: f64,
) -> Option<RecognitionCalibration> {
    let stats = RecognitionStats::of(window_means_nats, f64::NEG_INFINITY);
    (stats.frames > 0).then_some(RecognitionCalibration {
        window_s,
        median_nats: stats.median_nats,
        p05_nats: stats.p05_nats,
        p01_nats: stats.p01_nats,
        windows: stats.frames,
    })
}

/// How much of a person's motion *learn this walk* takes: the last this many seconds (s).
pub const LEARN_THIS_WALK_S: f64 = 20.0;

/// Shortest stretch *learn this walk* accepts (s): about two gait cycles.
pub const LEARN_THIS_WALK_MIN_S: f64 = 2.0;

/// Learns a walking primitive of the person in front of the sensors (the workbench's *learn
/// this walk*): `clip`'s frames from `t0_s` to `t1_s` (at most [`LEARN_THIS_WALK_S`] are
/// used, the last ones), with the bundled walking model's options (features normalised by
/// leg length, gait cycles from the stance, 20 states), named `name`. The model joins a
/// database with the bundled ones (same features).
///
/// # Errors
/// [`PrimitiveError::InvalidParameter`] for a stretch shorter than
/// [`LEARN_THIS_WALK_MIN_S`] or an empty name; the learning's errors (e.g. no gait cycle in
/// the stretch: [`PrimitiveError::NoData`]).
pub fn learn_this_walk(
    clip: &HumanClip,
    t0_s: f64,
    t1_s: f64,
    name: &str,
) -> Result<(PrimitiveModel, LearnReport)> {
    let name = name.trim();
    if name.is_empty() {
        return Err(PrimitiveError::InvalidParameter {
            field: "name".into(),
            reason: "a learned primitive needs a name".into(),
        });
    }
    let t0_s = t0_s.max(t1_s - LEARN_THIS_WALK_S);
    let stretch = clip.stretch(t0_s, t1_s);
    if stretch.duration_s() < LEARN_THIS_WALK_MIN_S || stretch.frames.is_empty() {
        return Err(PrimitiveError::InvalidParameter {
            field: "stretch".into(),
            reason: format!(
                "{:.1} s of motion from {t0_s:.2} s to {t1_s:.2} s; at least {LEARN_THIS_WALK_MIN_S} s of walking are needed",
                stretch.duration_s()
            ),
        });
    }
    let opts = LearnOptions {
        name: name.to_owned(),
        ..LearnOptions::default()
    };
    let label = format!("{} {t0_s:.2}-{t1_s:.2} s", clip.meta.source);
    learn_primitive(&[(label, stretch)], &opts, &mut |_, _| {})
}

/// Learns a primitive from `(name, clip)` pairs (names go into the model's training info).
/// `on_iteration(i, loglik)` reports every EM iteration.
pub fn learn_primitive(
    clips: &[(String, HumanClip)],
    opts: &LearnOptions,
    on_iteration: &mut dyn FnMut(usize, f64),
) -> Result<(PrimitiveModel, LearnReport)> {
    let started = std::time::Instant::now();
    let (dim, rate_hz) = check_learn_options(clips, opts)?;
    let stance_dim = opts.feature_set.stance_index(dim);
    // 1. features and labels
    let (seqs, seq_events, seq_changes) = extract_sequences(clips, opts, rate_hz, dim);
    // 2. phases
    let (period_s, phases, n_cycles) = cycle_phases(opts, &seqs, &seq_events)?;
    let n = opts.n_states;
    let frames_per_cycle = period_s * rate_hz;
    if frames_per_cycle <= n as f64 {
        return Err(invalid(
            "n_states",
            format!("{n} states for a cycle of only {frames_per_cycle:.1} frames"),
        ));
    }
    let mut data = SequenceSet::new(dim);
    let mut kept: Vec<(usize, Vec<f64>)> = Vec::new();
    let mut dropped = 0usize;
    for (i, (s, ph)) in seqs.iter().zip(phases).enumerate() {
        match ph {
            Some(ph) if s.times.len() >= 2 => {
                data.push_frame_major(&s.frames)?;
                kept.push((i, ph));
            }
            _ => dropped += 1,
        }
    }
    if kept.is_empty() {
        return Err(PrimitiveError::NoData(
            "no sequence with a phase reference".into(),
        ));
    }
    // 3. initialisation by phase segmentation, then EM
    let (mut hmm, topology) =
        initial_hmm(&data, &kept, (period_s, frames_per_cycle), stance_dim, opts)?;
    let reg = CovarianceRegularisation {
        ridge: opts.ridge,
        prior: ScatterPrior::None,
    };
    let fit = FitOptions {
        n_iter: opts.n_iter,
        tolerance: None,
        regularisation: reg,
        update: UpdateMask::default(),
        parallel: opts.parallel,
    };
    let report = hmm.fit(&data, &fit, on_iteration)?;
    // 4. entry phases, durations, stance timeline
    let window_s = PredictorOptions::default().window_s;
    let window = ((window_s * rate_hz).round() as usize).max(1);
    let pass = online_pass(&hmm, &data, &kept, &seqs, stance_dim, window)?;
    let recognition = recognition_calibration(&pass.window_means_nats, window_s);
    let paths: Vec<Vec<usize>> = if opts.online_entry_phases {
        pass.paths
    } else {
        hmm.viterbi_all(&data)?
            .into_iter()
            .map(|p| p.states)
            .collect()
    };
    let (entry_phase, durations) = state_timing(&hmm, &paths, &kept, period_s, rate_hz);
    let stance_events = phase_stance_events(&kept, &seqs, &seq_changes, n_cycles, period_s);
    // 5. temporal Gaussians over [phase, x]
    let times: Vec<Vec<f64>> = kept.iter().map(|(_, ph)| ph.clone()).collect();
    let temporal = TemporalGaussians::from_hmm(
        &hmm,
        &data,
        &times,
        reg,
        opts.min_time_var_s2,
        Some(period_s),
    )?;
    let mean_speed_m_s = mean_speed(opts, &data);
    let n_frames = data.n_frames();
    let meta = PrimitiveMeta {
        format_version: PRIMITIVE_FORMAT_VERSION,
        name: opts.name.clone(),
        feature_set: opts.feature_set,
        feature_names: opts.feature_set.names(),
        feature_params: opts.feature_params,
        stance_params: opts.stance_params,
        rate_hz,
        period_s,
        state_entry_phase_s: entry_phase,
        state_duration_s: durations,
        stance_events,
        mean_speed_m_s,
        training: TrainingInfo {
            files: clips.iter().map(|(name, _)| name.clone()).collect(),
            n_states: n,
            n_iter: report.n_iter,
            loglik_history: report.loglik_history.clone(),
            loglik_final: report.loglik_final,
            n_frames,
            n_sequences: data.n_sequences(),
            n_cycles,
        },
        recognition,
    };
    let file = ModelFile {
        hmm,
        topology: Some(topology),
        temporal: Some(temporal),
        metadata: serde_json::Value::Null,
    };
    let model = PrimitiveModel::new(file, meta)?;
    let learn_report = LearnReport {
        loglik_history: report.loglik_history,
        loglik_final: report.loglik_final,
        n_frames,
        n_sequences: data.n_sequences(),
        n_cycles,
        dropped_sequences: dropped,
        period_s,
        rate_hz,
        learn_time_s: started.elapsed().as_secs_f64(),
    };
    Ok((model, learn_report))
}

/// The options' checks: a human-model feature set, two states or more, clips, a positive rate;
/// returns the feature dimension and the learning rate (Hz).
fn check_learn_options(clips: &[(String, HumanClip)], opts: &LearnOptions) -> Result<(usize, f64)> {
    let Some(dim) = opts.feature_set.dim() else {
        return Err(invalid(
            "feature_set",
            "learning from clips needs a human-model feature set (walking, walking-no-stance)"
                .into(),
        ));
    };
    if opts.n_states < 2 {
        return Err(invalid(
            "n_states",
            format!("need at least 2, got {}", opts.n_states),
        ));
    }
    let first = clips
        .first()
        .ok_or_else(|| PrimitiveError::NoData("no clips given".into()))?;
    let rate_hz = opts.rate_hz.unwrap_or(first.1.rate_hz);
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(invalid("rate_hz", format!("must be > 0, got {rate_hz}")));
    }
    Ok((dim, rate_hz))
}

fn invalid(field: &str, reason: String) -> PrimitiveError {
    PrimitiveError::InvalidParameter {
        field: field.into(),
        reason,
    }
}

/// The training sequences: the features of every clip at `rate_hz` with the stance labels,
/// a sequence per run of frames with features; and each sequence's DS→LS change times (its
/// phase-0 events) and stance changes.
#[allow(clippy::type_complexity)]
fn extract_sequences(
    clips: &[(String, HumanClip)],
    opts: &LearnOptions,
    rate_hz: f64,
    dim: usize,
) -> (
    Vec<Sequence>,
    Vec<Vec<f64>>,
    Vec<Vec<(f64, Stance, Stance)>>,
) {
    let mut seqs: Vec<Sequence> = Vec::new();
    let mut seq_events: Vec<Vec<f64>> = Vec::new();
    let mut seq_changes: Vec<Vec<(f64, Stance, Stance)>> = Vec::new();
    let mut buf = vec![0.0; dim];
    for (_, clip0) in clips {
        let resampled;
        let clip = if (clip0.rate_hz - rate_hz).abs() > 1e-9 {
            resampled = clip0.resample(rate_hz);
            &resampled
        } else {
            clip0
        };
        let track = estimate_clip(clip, &opts.stance_params);
        let mut ex = FeatureExtractor::new(opts.feature_set, opts.feature_params);
        let mut cur = Sequence {
            frames: Vec::new(),
            times: Vec::new(),
            stance: Vec::new(),
            online: Vec::new(),
        };
        let mut online_est = StanceEstimator::new(opts.stance_params);
        let flush = |cur: &mut Sequence, seqs: &mut Vec<Sequence>| {
            if !cur.times.is_empty() {
                seqs.push(std::mem::replace(
                    cur,
                    Sequence {
                        frames: Vec::new(),
                        times: Vec::new(),
                        stance: Vec::new(),
                        online: Vec::new(),
                    },
                ));
            }
        };
        for (i, f) in clip.frames.iter().enumerate() {
            let st = track.stance.get(i).copied().unwrap_or_default();
            let on = online_est.update(f).stance;
            if ex.extract(f, st, &mut buf) {
                cur.frames.extend_from_slice(&buf);
                cur.times.push(f.t_s);
                cur.stance.push(st);
                cur.online.push(on);
            } else {
                ex.reset();
                flush(&mut cur, &mut seqs);
            }
        }
        flush(&mut cur, &mut seqs);
        while seq_events.len() < seqs.len() {
            let s = &seqs[seq_events.len()];
            let (t0, t1) = (
                s.times.first().copied().unwrap_or(0.0),
                s.times.last().copied().unwrap_or(0.0),
            );
            let inside = |t: f64| t >= t0 && t <= t1;
            seq_events.push(
                track
                    .changes
                    .iter()
                    .filter(|c| c.from == Stance::DS && c.to == Stance::LS && inside(c.t_s))
                    .map(|c| c.t_s)
                    .collect(),
            );
            seq_changes.push(
                track
                    .changes
                    .iter()
                    .filter(|c| inside(c.t_s))
                    .map(|c| (c.t_s, c.from, c.to))
                    .collect(),
            );
        }
    }
    (seqs, seq_events, seq_changes)
}

/// The cycle period, each sequence's phases (`None`: no phase reference) and the number of
/// cycles, from the stance events or a fixed period.
#[allow(clippy::type_complexity)]
fn cycle_phases(
    opts: &LearnOptions,
    seqs: &[Sequence],
    seq_events: &[Vec<f64>],
) -> Result<(f64, Vec<Option<Vec<f64>>>, usize)> {
    match opts.cycle {
        CycleSource::StanceEvents => {
            let cycles: Vec<f64> = seq_events
                .iter()
                .flat_map(|e| e.windows(2).map(|w| w[1] - w[0]).collect::<Vec<_>>())
                .collect();
            let n_cycles = cycles.len();
            if cycles.is_empty() {
                return Err(PrimitiveError::NoData(
                    "no complete gait cycle (two DS→LS changes in one sequence) in the clips"
                        .into(),
                ));
            }
            let p = cycles.iter().sum::<f64>() / cycles.len() as f64;
            let ph = seqs
                .iter()
                .zip(seq_events)
                .map(|(s, e)| phases_from_events(&s.times, e, Some(p), p))
                .collect();
            Ok((p, ph, n_cycles))
        }
        CycleSource::Fixed { period_s } => {
            if !(period_s.is_finite() && period_s > 0.0) {
                return Err(invalid(
                    "cycle.period_s",
                    format!("must be > 0, got {period_s}"),
                ));
            }
            let ph = seqs
                .iter()
                .map(|s| {
                    let t0 = s.times.first().copied().unwrap_or(0.0);
                    Some(
                        s.times
                            .iter()
                            .map(|t| (t - t0).rem_euclid(period_s))
                            .collect(),
                    )
                })
                .collect();
            let n_cycles = seqs
                .iter()
                .map(|s| {
                    let d = s.times.last().copied().unwrap_or(0.0)
                        - s.times.first().copied().unwrap_or(0.0);
                    (d / period_s).floor() as usize
                })
                .sum();
            Ok((period_s, ph, n_cycles))
        }
    }
}

/// The HMM before EM: states by phase segmentation of the cycle (the mean and covariance of
/// the frames in each state's share of the period, the stance categories counted), on the
/// periodic topology of a cycle of `frames_per_cycle` frames.
fn initial_hmm(
    data: &SequenceSet,
    kept: &[(usize, Vec<f64>)],
    (period_s, frames_per_cycle): (f64, f64),
    stance_dim: Option<usize>,
    opts: &LearnOptions,
) -> Result<(Hmm, Topology)> {
    let n = opts.n_states;
    let dim = data.dim();
    let cont: Vec<usize> = (0..dim).filter(|&d| Some(d) != stance_dim).collect();
    let dc = cont.len();
    let state_of = |ph: f64| (((ph / period_s) * n as f64).floor() as usize).min(n - 1);
    let mut count = vec![0.0f64; n];
    let mut sums = vec![DVector::<f64>::zeros(dc); n];
    let mut cats = DMatrix::<f64>::zeros(n, 3);
    for (si, (_, ph)) in kept.iter().enumerate() {
        for (t, &p) in ph.iter().enumerate() {
            let k = state_of(p);
            let x = data.frame(si, t);
            count[k] += 1.0;
            for (j, &c) in cont.iter().enumerate() {
                sums[k][j] += x[c];
            }
            if let Some(sd) = stance_dim {
                let c = (x[sd].round() as usize).min(2);
                cats[(k, c)] += 1.0;
            }
        }
    }
    if let Some(k) = count.iter().position(|&c| c < 1.0) {
        return Err(PrimitiveError::NoData(format!(
            "phase segmentation leaves state {k} without frames"
        )));
    }
    let means: Vec<DVector<f64>> = sums.iter().zip(&count).map(|(s, c)| s / *c).collect();
    let mut covs = vec![DMatrix::<f64>::zeros(dc, dc); n];
    let mut dx = DVector::<f64>::zeros(dc);
    for (si, (_, ph)) in kept.iter().enumerate() {
        for (t, &p) in ph.iter().enumerate() {
            let k = state_of(p);
            let x = data.frame(si, t);
            for (j, &c) in cont.iter().enumerate() {
                dx[j] = x[c] - means[k][j];
            }
            covs[k].ger(1.0, &dx, &dx, 1.0);
        }
    }
    for (c, &w) in covs.iter_mut().zip(&count) {
        *c /= w;
        for i in 0..dc {
            c[(i, i)] += opts.ridge;
        }
    }
    let topology = Topology::periodic_for_cycle(n, frames_per_cycle)?;
    let trans = topology.transitions(n)?;
    let start = topology.start_probs(n);
    let hmm = match stance_dim {
        Some(sd) => {
            let mut probs = cats.clone();
            for k in 0..n {
                let tot: f64 = probs.row(k).sum() + 3.0 * opts.discrete_smoothing;
                for c in 0..3 {
                    probs[(k, c)] = (probs[(k, c)] + opts.discrete_smoothing) / tot;
                }
            }
            let de = DiscreteEmission::new(sd, probs, opts.discrete_smoothing)?;
            Hmm::new_with_discrete(start, trans, means, covs, de)?
        }
        None => Hmm::new(start, trans, means, covs)?,
    };
    Ok((hmm, topology))
}

/// Every state's entry phase and duration: the circular mean of the phases at which the paths
/// enter it (else at which they occupy it); the expected dwell times of the transition matrix
/// when the entries are not in cyclic order.
fn state_timing(
    hmm: &Hmm,
    paths: &[Vec<usize>],
    kept: &[(usize, Vec<f64>)],
    period_s: f64,
    rate_hz: f64,
) -> (Vec<f64>, Vec<f64>) {
    let n = hmm.n_states();
    let mut entries: Vec<Vec<f64>> = vec![Vec::new(); n];
    let mut occupied: Vec<Vec<f64>> = vec![Vec::new(); n];
    for (path, (_, ph)) in paths.iter().zip(kept) {
        for (t, &k) in path.iter().enumerate() {
            if let (Some(o), Some(&p)) = (occupied.get_mut(k), ph.get(t)) {
                o.push(p);
            }
            if t > 0 && path[t - 1] != k {
                if let (Some(e), Some(&p)) = (entries.get_mut(k), ph.get(t)) {
                    e.push(p);
                }
            }
        }
    }
    let mut entry_phase = vec![0.0; n];
    for k in 0..n {
        entry_phase[k] = match circular_mean(&entries[k], period_s) {
            Some((m, _)) => m,
            None => match circular_mean(&occupied[k], period_s) {
                Some((m, _)) => m,
                None => k as f64 * period_s / n as f64,
            },
        };
    }
    let mut durations: Vec<f64> = (0..n)
        .map(|k| (entry_phase[(k + 1) % n] - entry_phase[k]).rem_euclid(period_s))
        .collect();
    let total: f64 = durations.iter().sum();
    if (total - period_s).abs() > 0.01 * period_s {
        // Entry phases are not in cyclic order (a state skipped or revisited): use the
        // expected dwell times of the transition matrix instead, scaled to the period.
        let a = hmm.transitions();
        let dwell: Vec<f64> = (0..n)
            .map(|k| 1.0 / (1.0 - a[(k, k)]).max(1e-9) / rate_hz)
            .collect();
        let sum: f64 = dwell.iter().sum();
        let mut acc = entry_phase[0];
        for k in 0..n {
            durations[k] = dwell[k] * period_s / sum;
            entry_phase[k] = acc.rem_euclid(period_s);
            acc += durations[k];
        }
    }
    (entry_phase, durations)
}

/// The stance changes of the primitive: the circular median phase of every kind of change
/// seen in at least half the cycles.
fn phase_stance_events(
    kept: &[(usize, Vec<f64>)],
    seqs: &[Sequence],
    seq_changes: &[Vec<(f64, Stance, Stance)>],
    n_cycles: usize,
    period_s: f64,
) -> Vec<PhaseEvent> {
    let mut kinds: Vec<((Stance, Stance), Vec<f64>)> = Vec::new();
    for (seq_index, ph) in kept {
        let s = &seqs[*seq_index];
        for &(t, from, to) in &seq_changes[*seq_index] {
            let idx = s
                .times
                .partition_point(|&x| x < t - 1e-9)
                .min(ph.len().saturating_sub(1));
            let Some(&p) = ph.get(idx) else { continue };
            match kinds.iter_mut().find(|(k, _)| *k == (from, to)) {
                Some((_, v)) => v.push(p),
                None => kinds.push(((from, to), vec![p])),
            }
        }
    }
    let min_count = ((n_cycles as f64) * 0.5).ceil().max(1.0) as usize;
    let mut stance_events: Vec<PhaseEvent> = kinds
        .iter()
        .filter(|(_, v)| v.len() >= min_count)
        .filter_map(|((from, to), v)| {
            circular_median(v, period_s).map(|(m, sd)| PhaseEvent {
                phase_s: if m >= period_s { 0.0 } else { m },
                phase_sd_s: sd,
                from: *from,
                to: *to,
                count: v.len(),
            })
        })
        .collect();
    stance_events.sort_by(|a, b| a.phase_s.total_cmp(&b.phase_s));
    stance_events
}

/// The mean pelvis speed over the training frames (in the feature set's units; 0 without the
/// speed feature).
fn mean_speed(opts: &LearnOptions, data: &SequenceSet) -> f64 {
    let speed_index = opts
        .feature_set
        .names()
        .iter()
        .position(|s| s == "pelvis_speed_m_s");
    let mut speed_sum = 0.0;
    if let Some(si) = speed_index {
        for s in 0..data.n_sequences() {
            for t in 0..data.len_of(s) {
                speed_sum += data.frame(s, t).get(si).copied().unwrap_or(0.0);
            }
        }
    }
    speed_sum / data.n_frames().max(1) as f64
}

/// Pelvis offsets of `sway` from its mean position, looped back and forth (so the loop has no
/// jump) and sampled at `t_s`.
fn sway_offset(sway: &[Vec3], rate_hz: f64, t_s: f64) -> Vec3 {
    let m = sway.len();
    if m < 2 {
        return Vec3::zeros();
    }
    let k = (t_s * rate_hz).round() as usize % (2 * (m - 1));
    let i = if k < m { k } else { 2 * (m - 1) - k };
    sway.get(i).copied().unwrap_or_else(Vec3::zeros)
}

/// The pelvis sway of a clip: pelvis positions minus their mean (metres), one per frame.
fn sway_of(clip: &HumanClip) -> Result<Vec<Vec3>> {
    let p: Vec<Vec3> = clip
        .frames
        .iter()
        .filter_map(|f| f.position(Segment::Pelvis))
        .collect();
    if p.len() < 2 {
        return Err(PrimitiveError::NoData(format!(
            "sway source {} has no pelvis track",
            clip.meta.source
        )));
    }
    let mean = p.iter().fold(Vec3::zeros(), |a, b| a + b) / p.len() as f64;
    Ok(p.iter().map(|x| x - mean).collect())
}

fn synthetic_meta(source: &str) -> ClipMeta {
    ClipMeta::in_metres("synthetic", source, "canonical")
}

/// Pelvis, spine, head and arms: the segments above the hips (also what the reproduction
/// player carries over from its template frame).
pub(crate) const UPPER_BODY: [Segment; 15] = [
    Segment::Pelvis,
    Segment::L5,
    Segment::L3,
    Segment::T12,
    Segment::T8,
    Segment::Neck,
    Segment::Head,
    Segment::RightShoulder,
    Segment::RightUpperArm,
    Segment::RightForeArm,
    Segment::RightHand,
    Segment::LeftShoulder,
    Segment::LeftUpperArm,
    Segment::LeftForeArm,
    Segment::LeftHand,
];

/// Moves the upper body and the hips of `base` by `d` with the feet fixed, re-solving each
/// leg as a two-link chain (thigh and shin lengths of `base`) with the knee bending forward
/// (along the pelvis heading).
fn move_pelvis(base: &HumanFrame, d: &Vec3, t_s: f64) -> Result<HumanFrame> {
    let mut f = base.clone();
    f.t_s = t_s;
    for s in UPPER_BODY {
        if let Some(p) = f.segments[s.index()].as_mut() {
            p.translation.vector += d;
        }
    }
    let pelvis = base
        .pose(Segment::Pelvis)
        .ok_or_else(|| PrimitiveError::NoData("base frame has no pelvis".into()))?;
    let yaw = heading_rad(&pelvis.rotation);
    let forward = Vec3::new(yaw.cos(), yaw.sin(), 0.0);
    for (hip_s, knee_s, ankle_s) in LEG_CHAINS {
        let (Some(hip0), Some(knee0), Some(ankle)) = (
            base.pose(hip_s).copied(),
            base.pose(knee_s).copied(),
            base.position(ankle_s),
        ) else {
            return Err(PrimitiveError::NoData(format!(
                "base frame lacks the {:?}/{:?}/{:?} chain",
                hip_s, knee_s, ankle_s
            )));
        };
        let a = (knee0.translation.vector - hip0.translation.vector).norm();
        let b = (ankle - knee0.translation.vector).norm();
        let hip = hip0.translation.vector + d;
        let v = ankle - hip;
        let dist = v.norm().clamp((a - b).abs() + 1e-6, a + b - 1e-6);
        let u = v / v.norm().max(1e-9);
        let x = (a * a - b * b + dist * dist) / (2.0 * dist);
        let h = (a * a - x * x).max(0.0).sqrt();
        let perp = forward - u * u.dot(&forward);
        let perp = if perp.norm() > 1e-9 {
            perp / perp.norm()
        } else {
            forward
        };
        let knee = hip + u * x + perp * h;
        let rot_of = |from: Vec3, to: Vec3| {
            Quat::rotation_between(&from, &to).unwrap_or_else(Quat::identity)
        };
        let thigh_rot = rot_of(
            knee0.translation.vector - hip0.translation.vector,
            knee - hip,
        );
        let shin_rot = rot_of(ankle - knee0.translation.vector, ankle - knee);
        if let Some(p) = f.segments[hip_s.index()].as_mut() {
            p.translation.vector = hip;
            p.rotation = thigh_rot * hip0.rotation;
        }
        if let Some(p) = f.segments[knee_s.index()].as_mut() {
            p.translation.vector = knee;
            p.rotation = shin_rot * knee0.rotation;
        }
    }
    Ok(f)
}

/// The motions the data has no recordings of, built from a real frame of each walk
/// (`mimic learn --build`): see [`standing_clip`] and [`squat_clip`].
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum BuildKind {
    /// The base frame held for three periods, moved by the real pelvis sway.
    Standing,
    /// The pelvis lowered by 0.25 m and raised again once a period, three times.
    Squatting,
}

impl BuildKind {
    /// The lower-case name (`standing`, `squatting`).
    pub fn name(self) -> &'static str {
        match self {
            BuildKind::Standing => "standing",
            BuildKind::Squatting => "squatting",
        }
    }

    /// The clip built on `base` (a real double-support frame) with the pelvis sway of `sway`,
    /// one cycle every `period_s`, at `rate_hz`.
    pub fn build(
        self,
        base: &HumanFrame,
        sway: &HumanClip,
        period_s: f64,
        rate_hz: f64,
    ) -> Result<HumanClip> {
        match self {
            BuildKind::Standing => standing_clip(base, sway, 1.0, 3.0 * period_s, rate_hz),
            BuildKind::Squatting => squat_clip(base, sway, 0.25, period_s, 3, rate_hz),
        }
    }
}

/// The training clips of a built primitive: one clip of `kind` from each of `clips` (on its
/// [`base_standing_frame`]), named `"{kind} built from {name} (sway {sway_name})"`.
pub fn build_training_clips(
    clips: &[(String, HumanClip)],
    kind: BuildKind,
    sway: &HumanClip,
    sway_name: &str,
    period_s: f64,
    stance: &StanceParams,
) -> Result<Vec<(String, HumanClip)>> {
    clips
        .iter()
        .map(|(name, clip)| {
            let base = base_standing_frame(clip, stance).ok_or_else(|| {
                PrimitiveError::NoData(format!("{name}: no double-support frame"))
            })?;
            let built = kind.build(&base, sway, period_s, clip.rate_hz)?;
            Ok((
                format!("{} built from {name} (sway {sway_name})", kind.name()),
                built,
            ))
        })
        .collect()
}

/// The double-support frame of `clip` whose feet are closest together: the base pose of the
/// built standing and squatting clips.
pub fn base_standing_frame(
    clip: &HumanClip,
    params: &crate::mocap::stance::StanceParams,
) -> Option<crate::mocap::skeleton::HumanFrame> {
    let track = crate::mocap::stance::estimate_clip(clip, params);
    clip.frames
        .iter()
        .zip(&track.stance)
        .filter(|(_, s)| **s == crate::mocap::stance::Stance::DS)
        .filter_map(|(f, _)| {
            let l = f.feet[0]?.centre_in_world();
            let r = f.feet[1]?.centre_in_world();
            Some((((l.x - r.x).powi(2) + (l.y - r.y).powi(2)).sqrt(), f))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, f)| f.clone())
}

/// A standing clip: the frame `base` (a real double-support frame) held for `duration_s` at
/// `rate_hz`, its upper body (pelvis and above, and the hips) moved by the real pelvis sway of
/// `sway` (the pelvis positions of that clip minus their mean, played back and forth), the feet
/// fixed and the legs re-solved as two-link chains.
pub fn standing_clip(
    base: &HumanFrame,
    sway: &HumanClip,
    sway_scale: f64,
    duration_s: f64,
    rate_hz: f64,
) -> Result<HumanClip> {
    let sw = sway_of(sway)?;
    let n = (duration_s * rate_hz).floor() as usize + 1;
    let mut frames = Vec::with_capacity(n);
    for i in 0..n {
        let t = i as f64 / rate_hz;
        let d = sway_offset(&sw, sway.rate_hz, t) * sway_scale;
        frames.push(move_pelvis(base, &d, t)?);
    }
    Ok(HumanClip {
        meta: synthetic_meta(&format!(
            "standing: held frame at {:.3} s with x{sway_scale} the pelvis sway of {}",
            base.t_s, sway.meta.source
        )),
        rate_hz,
        frames,
        contacts: None,
    })
}

/// A squatting clip: from the frame `base` (a real double-support frame), the pelvis goes
/// down by `depth_m` and back up in `period_s` (raised cosine), `n_cycles` times, plus the real
/// pelvis sway of `sway` as in [`standing_clip`]; the feet stay fixed and the knees bend forward
/// (two-link legs with the real thigh and shin lengths).
pub fn squat_clip(
    base: &HumanFrame,
    sway: &HumanClip,
    depth_m: f64,
    period_s: f64,
    n_cycles: usize,
    rate_hz: f64,
) -> Result<HumanClip> {
    if !(period_s.is_finite() && period_s > 0.0 && depth_m.is_finite()) {
        return Err(PrimitiveError::InvalidParameter {
            field: "period_s/depth_m".into(),
            reason: format!("need a period > 0 and a finite depth, got {period_s}, {depth_m}"),
        });
    }
    let sw = sway_of(sway)?;
    let n = (period_s * n_cycles as f64 * rate_hz).floor() as usize + 1;
    let mut frames = Vec::with_capacity(n);
    for i in 0..n {
        let t = i as f64 / rate_hz;
        let down = 0.5 * depth_m * (1.0 - (std::f64::consts::TAU * t / period_s).cos());
        let d = sway_offset(&sw, sway.rate_hz, t) - Vec3::new(0.0, 0.0, down);
        frames.push(move_pelvis(base, &d, t)?);
    }
    Ok(HumanClip {
        meta: synthetic_meta(&format!(
            "squatting: frame at {:.3} s, pelvis down {depth_m} m every {period_s} s, sway of {}",
            base.t_s, sway.meta.source
        )),
        rate_hz,
        frames,
        contacts: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circular_mean_wraps() {
        let (m, sd) = circular_mean(&[0.95, 0.05, 0.0, 1.0 - 1e-9], 1.0).unwrap();
        assert!(!(0.01..=0.99).contains(&m), "{m}");
        assert!(sd < 0.05);
        let (m, _) = circular_mean(&[0.2, 0.3], 1.0).unwrap();
        assert!((m - 0.25).abs() < 1e-9);
    }

    #[test]
    fn phases_are_linear_between_events() {
        let times: Vec<f64> = (0..30).map(|i| i as f64 * 0.1).collect();
        let ph = phases_from_events(&times, &[0.5, 1.5, 2.0], None, 1.0).unwrap();
        assert!((ph[10] - 0.5).abs() < 1e-9); // t = 1.0: half of the first cycle
        assert!((ph[17] - 0.4).abs() < 1e-9); // t = 1.7: 0.2 into a 0.5 s cycle
        assert!((ph[0] - 0.5).abs() < 1e-9); // t = 0: 0.5 s before, first cycle 1 s
        assert!((ph[25] - 0.0).abs() < 1e-9 || (ph[25] - 1.0).abs() < 1e-9); // extrapolated
    }
}
