//! Online recognition and prediction (source paper eq. 7), allocation-free per frame.
//!
//! Per frame, for every primitive of the database:
//! * an [`OnlineFilter`] adds the frame: the **window log-likelihood** (the sum of
//!   `ln P(x_t | x_<t)` over the last `window_s`, updated incrementally from a ring buffer, not
//!   by re-running the forward pass) and the **online Viterbi** end state;
//! * the **generalised time index** (phase): when the Viterbi state moves forward to state
//!   `k`, the phase is the learned entry phase of `k`; in between it advances at
//!   `v` × real time, and never past the end of the current state (the learned entry phase of
//!   the next one), so a person who lingers in a state does not run ahead of the model;
//! * the **velocity factor** `v` = learned phase advanced / real time taken, over the state
//!   entries of (at most) the last learned cycle: the ratio of the learned state durations to
//!   the observed ones (1 at the learned cadence, 1.2 when 20 % faster). It is used once the
//!   entries span at least a quarter cycle, kept between `velocity_range`, and held when the
//!   path jumps backwards (that restarts its history).
//!
//! The primitive with the largest window log-likelihood is reported as recognised, with its
//! **recognition margin**: the window's mean log-likelihood per frame minus the 5th percentile
//! that the primitive's own training windows gave ([`RecognitionCalibration`] of the model);
//! below zero the motion is explained worse than 95 % of the primitive's training, and far
//! below it no primitive explains the motion (the pipeline then sets predictions aside). Its
//! phase and `v` give the prediction for the next `horizon_s`: the feature trajectory (GMR
//! mean of the temporal Gaussians at phase `phase + v tau`, from the table of
//! [`PrimitiveModel`]) every `trajectory_dt_s`, and the stance changes of the learned stance
//! timeline met on the way, wrapping around the cycle as often as needed (so walks of any
//! length are predicted), up to `stance_lookahead_s`. A change whose stance the person has
//! already reached is not predicted again until its next cycle.
//!
//! **Frame rates.** A model's transitions are per frame at its learning rate `r_m`; for input
//! at another rate `r` the predictor uses `A' = exp((A - I) r_m / r)` (the continuous-time
//! chain with the same mean state durations in seconds, evaluated over one input frame; this
//! also allows skipping states at low rates). Start probabilities are uniform (a person may be
//! met anywhere in the cycle).
//!
//! All buffers are sized in [`Predictor::new`]; [`Predictor::step`] does not allocate.

use serde::{Deserialize, Serialize};

use super::database::{PrimitiveDatabase, PrimitiveModel};
use super::features::FeatureExtractor;
use super::{PrimitiveError, Result};
use crate::hmm::{Hmm, OnlineFilter};
use crate::mocap::skeleton::HumanFrame;
use crate::mocap::stance::{Stance, StanceEstimator};
use nalgebra::{DMatrix, DVector};

/// Options of the [`Predictor`].
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PredictorOptions {
    /// Prediction horizon `L` of the trajectory, seconds.
    pub horizon_s: f64,
    /// How far ahead stance changes are listed, seconds (at least `horizon_s`). The default
    /// (1.5 × horizon) lets the evaluation match a change due at the horizon when it is
    /// predicted a little late.
    pub stance_lookahead_s: Option<f64>,
    /// Window of the recognition log-likelihood, seconds.
    pub window_s: f64,
    /// Step of the predicted feature trajectory, seconds.
    pub trajectory_dt_s: f64,
    /// Viterbi back-pointer history, seconds.
    pub history_s: f64,
    /// Bounds of the velocity factor.
    pub velocity_range: (f64, f64),
}

impl Default for PredictorOptions {
    fn default() -> Self {
        Self {
            horizon_s: 1.2,
            stance_lookahead_s: None,
            window_s: 0.5,
            trajectory_dt_s: 0.02,
            history_s: 1.0,
            velocity_range: (0.5, 2.0),
        }
    }
}

impl PredictorOptions {
    /// The stance look-ahead in effect.
    pub fn lookahead_s(&self) -> f64 {
        self.stance_lookahead_s
            .unwrap_or(1.5 * self.horizon_s)
            .max(self.horizon_s)
    }
}

/// A predicted stance change.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PredictedChange {
    /// Predicted time (same clock as the frames), seconds.
    pub t_s: f64,
    /// Time from the current frame, seconds.
    pub ahead_s: f64,
    /// Stance before.
    pub from: Stance,
    /// Stance after.
    pub to: Stance,
}

/// The predictor's output for one frame (buffers reused from frame to frame).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Prediction {
    /// Frame time, seconds.
    pub t_s: f64,
    /// Index of the recognised primitive in the database.
    pub primitive: usize,
    /// Its current (online Viterbi) state.
    pub state: usize,
    /// Its phase (generalised time index), seconds.
    pub phase_s: f64,
    /// Its velocity factor.
    pub velocity_factor: f64,
    /// Current stance (online estimator, or as given).
    pub stance: Stance,
    /// Window log-likelihood of every primitive (`-inf` while a primitive cannot explain
    /// the data).
    pub log_likelihoods: Vec<f64>,
    /// How well the recognised primitive explains the motion.
    pub recognition: Recognition,
    /// Predicted stance changes, in time order.
    pub changes: Vec<PredictedChange>,
    /// Predicted features, `trajectory_steps x dim` row-major; row `j` is at
    /// `t_s + (j + 1) trajectory_dt_s`.
    pub trajectory: Vec<f64>,
    /// Step of the trajectory, seconds.
    pub trajectory_dt_s: f64,
    /// Rows of the trajectory.
    pub trajectory_steps: usize,
    /// Frames processed.
    pub frames: u64,
}

/// The default floor of the recognition margin (nats per frame): below it predict mode sets
/// the HMM's predictions aside as motion no primitive explains
/// (`prediction_check.min_recognition_margin_nats` of the runtime parameters). Leaving each
/// CMU subject out, the walks of the held-out people had 1st percentiles between −6 and +3
/// and the motions no primitive was learned on (walking on uneven terrain, walks played
/// backwards) medians below −19: the floor lies between the two.
pub const DEFAULT_RECOGNITION_FLOOR_NATS: f64 = -8.0;

/// How well the recognised primitive explains the latest window of motion.
#[derive(Copy, Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Recognition {
    /// The model file has no recognition calibration (learned before it existed).
    Uncalibrated,
    /// The window is not full yet (the first `window_s` after a start or reset).
    #[default]
    Filling,
    /// The window's mean log-likelihood per frame minus the 5th percentile of the
    /// primitive's training windows, nats (≥ 0: as well explained as 95 % of its training).
    Margin(f64),
}

impl Recognition {
    /// The margin, when there is one.
    pub fn margin_nats(self) -> Option<f64> {
        match self {
            Recognition::Margin(m) => Some(m),
            _ => None,
        }
    }
}

/// Maximum number of predicted stance changes per frame.
pub const MAX_CHANGES: usize = 64;

#[derive(Clone, Debug)]
struct Track {
    filter: OnlineFilter,
    n: usize,
    period_s: f64,
    entry_phase: Vec<f64>,
    duration: Vec<f64>,
    state: usize,
    have_state: bool,
    entry_t: f64,
    /// Ring of `(time, unwrapped entry phase)` of the latest state entries.
    ring: Vec<(f64, f64)>,
    head: usize,
    len: usize,
    v: f64,
    alive: bool,
}

impl Track {
    fn push(&mut self, t: f64, phase: f64) {
        let cap = self.ring.len();
        self.head = (self.head + 1) % cap;
        self.ring[self.head] = (t, phase);
        self.len = (self.len + 1).min(cap);
    }

    fn reset_history(&mut self) {
        self.len = 0;
    }

    fn update_state(&mut self, t: f64, range: (f64, f64)) {
        let k = self.filter.viterbi_state();
        if !self.have_state {
            self.have_state = true;
            self.state = k;
            self.entry_t = t;
            self.reset_history();
            return;
        }
        if k == self.state {
            return;
        }
        let n = self.n;
        let dk = (k + n - self.state) % n;
        let ek = self.entry_phase.get(k).copied().unwrap_or(0.0);
        if (1..=n / 2).contains(&dk) {
            let prev_phase = if self.len == 0 {
                // First entry seen: start the unwrapped phase at the entry phase of k.
                ek
            } else {
                let (_, last) = self.ring[self.head];
                let ep = self.entry_phase.get(self.state).copied().unwrap_or(0.0);
                last + (ek - ep).rem_euclid(self.period_s)
            };
            self.push(t, prev_phase);
            // Velocity over at most one learned cycle of entries.
            let (tn, pn) = self.ring[self.head];
            let cap = self.ring.len();
            let mut oldest = None;
            for back in 1..self.len {
                let (to, po) = self.ring[(self.head + cap - back) % cap];
                if pn - po > self.period_s + 1e-9 {
                    break;
                }
                oldest = Some((to, po));
            }
            if let Some((to, po)) = oldest {
                if pn - po >= 0.25 * self.period_s && tn > to {
                    self.v = ((pn - po) / (tn - to)).clamp(range.0, range.1);
                }
            }
        } else {
            self.reset_history();
        }
        self.state = k;
        self.entry_t = t;
    }

    fn phase(&self, t: f64) -> f64 {
        let k = self.state;
        let e = self.entry_phase.get(k).copied().unwrap_or(0.0);
        let d = self.duration.get(k).copied().unwrap_or(0.0);
        let adv = (self.v * (t - self.entry_t).max(0.0)).min(d);
        (e + adv).rem_euclid(self.period_s)
    }
}

/// Matrix exponential by scaling and squaring with a Taylor series (for the small, well
/// scaled generator matrices of the rate adaptation).
fn expm(m: &DMatrix<f64>) -> DMatrix<f64> {
    let n = m.nrows();
    let norm = m
        .row_iter()
        .map(|r| r.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max);
    let mut s = 0u32;
    while norm / f64::from(2u32.pow(s)) > 0.25 && s < 30 {
        s += 1;
    }
    let a = m / f64::from(2u32.pow(s));
    let mut term = DMatrix::<f64>::identity(n, n);
    let mut sum = DMatrix::<f64>::identity(n, n);
    for k in 1..=18 {
        term = &term * &a / f64::from(k);
        sum += &term;
    }
    for _ in 0..s {
        sum = &sum * &sum;
    }
    sum
}

/// Transition matrix of `a` (per frame at `model_rate_hz`) for frames at `rate_hz`.
pub fn adapt_transitions(a: &DMatrix<f64>, model_rate_hz: f64, rate_hz: f64) -> DMatrix<f64> {
    if (model_rate_hz - rate_hz).abs() <= 1e-9 * model_rate_hz {
        return a.clone();
    }
    let n = a.nrows();
    let q = (a - DMatrix::<f64>::identity(n, n)) * (model_rate_hz / rate_hz);
    let mut b = expm(&q);
    for i in 0..n {
        let mut sum = 0.0;
        for j in 0..n {
            if b[(i, j)] < 1e-12 {
                b[(i, j)] = 0.0;
            }
            sum += b[(i, j)];
        }
        if sum > 0.0 {
            for j in 0..n {
                b[(i, j)] /= sum;
            }
        }
    }
    b
}

fn online_hmm(p: &PrimitiveModel, rate_hz: f64) -> Result<Hmm> {
    let h = p.hmm();
    let n = h.n_states();
    let a = adapt_transitions(h.transitions(), p.meta().rate_hz, rate_hz);
    let start = DVector::from_element(n, 1.0 / n as f64);
    let hmm = match h.discrete() {
        Some(d) => Hmm::new_with_discrete(
            start,
            a,
            h.means().to_vec(),
            h.covariances().to_vec(),
            d.clone(),
        )?,
        None => Hmm::new(start, a, h.means().to_vec(), h.covariances().to_vec())?,
    };
    Ok(hmm)
}

/// Online recogniser and predictor over a [`PrimitiveDatabase`].
#[derive(Clone, Debug)]
pub struct Predictor {
    db: PrimitiveDatabase,
    opts: PredictorOptions,
    rate_hz: f64,
    tracks: Vec<Track>,
    extractor: FeatureExtractor,
    stance_est: StanceEstimator,
    x: Vec<f64>,
    row: Vec<f64>,
    out: Prediction,
}

impl Predictor {
    /// A predictor for frames at `rate_hz`.
    pub fn new(db: PrimitiveDatabase, rate_hz: f64, opts: PredictorOptions) -> Result<Self> {
        let bad = |field: &str, reason: String| PrimitiveError::InvalidParameter {
            field: field.into(),
            reason,
        };
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(bad("rate_hz", format!("must be > 0, got {rate_hz}")));
        }
        for (name, v) in [
            ("horizon_s", opts.horizon_s),
            ("window_s", opts.window_s),
            ("trajectory_dt_s", opts.trajectory_dt_s),
            ("history_s", opts.history_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(name, format!("must be finite and > 0, got {v}")));
            }
        }
        let (lo, hi) = opts.velocity_range;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
            return Err(bad(
                "velocity_range",
                format!("need 0 < min <= max, got ({lo}, {hi})"),
            ));
        }
        let window = ((opts.window_s * rate_hz).round() as usize).max(1);
        let history = ((opts.history_s * rate_hz).round() as usize).max(1);
        let mut tracks = Vec::with_capacity(db.len());
        for p in db.primitives() {
            let hmm = online_hmm(p, rate_hz)?;
            let n = hmm.n_states();
            tracks.push(Track {
                filter: OnlineFilter::new(&hmm, window, history)?,
                n,
                period_s: p.period_s(),
                entry_phase: p.meta().state_entry_phase_s.clone(),
                duration: p.meta().state_duration_s.clone(),
                state: 0,
                have_state: false,
                entry_t: 0.0,
                ring: vec![(0.0, 0.0); 2 * n + 4],
                head: 0,
                len: 0,
                v: 1.0,
                alive: true,
            });
        }
        let dim = db.primitives().first().map(|p| p.dim()).unwrap_or(0);
        let steps = ((opts.horizon_s / opts.trajectory_dt_s).round() as usize).max(1);
        let out = Prediction {
            t_s: 0.0,
            primitive: 0,
            state: 0,
            phase_s: 0.0,
            velocity_factor: 1.0,
            stance: Stance::DS,
            log_likelihoods: vec![f64::NEG_INFINITY; db.len()],
            recognition: Recognition::Filling,
            changes: Vec::with_capacity(MAX_CHANGES),
            trajectory: vec![0.0; steps * dim],
            trajectory_dt_s: opts.trajectory_dt_s,
            trajectory_steps: steps,
            frames: 0,
        };
        Ok(Self {
            extractor: FeatureExtractor::new(db.feature_set(), db.feature_params()),
            stance_est: StanceEstimator::new(db.stance_params()),
            x: vec![0.0; dim],
            row: vec![0.0; dim],
            db,
            opts,
            rate_hz,
            tracks,
            out,
        })
    }

    /// The database.
    pub fn database(&self) -> &PrimitiveDatabase {
        &self.db
    }
    /// Options.
    pub fn options(&self) -> &PredictorOptions {
        &self.opts
    }
    /// Input frame rate, Hz.
    pub fn rate_hz(&self) -> f64 {
        self.rate_hz
    }
    /// The latest prediction.
    pub fn prediction(&self) -> &Prediction {
        &self.out
    }

    /// Forgets everything (new subject or a dropout).
    pub fn reset(&mut self) {
        for t in &mut self.tracks {
            t.filter.reset();
            t.have_state = false;
            t.len = 0;
            t.v = 1.0;
            t.alive = true;
        }
        self.extractor.reset();
        self.stance_est.reset();
        self.out.frames = 0;
        self.out.changes.clear();
        self.out.recognition = Recognition::Filling;
    }

    /// Adds a motion frame: estimates its stance online, extracts the features and calls
    /// [`Predictor::step_features`]. Frames must come in time order at the rate given to
    /// [`Predictor::new`].
    pub fn step(&mut self, frame: &HumanFrame) -> Result<&Prediction> {
        let stance = self.stance_est.update(frame).stance;
        if !self.extractor.extract(frame, stance, &mut self.x) {
            return Err(PrimitiveError::FrameRejected {
                t_s: frame.t_s,
                reason: "the frame lacks the pelvis or a foot",
            });
        }
        self.advance(frame.t_s, stance)
    }

    /// Adds a feature vector (`x` in the database's feature set, its stance element being
    /// `stance`'s code) at time `t_s`.
    pub fn step_features(&mut self, t_s: f64, x: &[f64], stance: Stance) -> Result<&Prediction> {
        if x.len() != self.x.len() {
            return Err(PrimitiveError::FrameRejected {
                t_s,
                reason: "feature vector of the wrong length",
            });
        }
        self.x.copy_from_slice(x);
        self.advance(t_s, stance)
    }

    fn advance(&mut self, t_s: f64, stance: Stance) -> Result<&Prediction> {
        let mut best: Option<(usize, f64)> = None;
        for (i, tr) in self.tracks.iter_mut().enumerate() {
            let ok = tr.filter.step(&self.x).is_ok();
            if !ok {
                // The primitive cannot explain this frame: restart it.
                tr.filter.reset();
                tr.have_state = false;
                tr.len = 0;
                tr.alive = false;
            } else {
                tr.alive = true;
                tr.update_state(t_s, self.opts.velocity_range);
            }
            let ll = if ok {
                tr.filter.window_log_likelihood()
            } else {
                f64::NEG_INFINITY
            };
            if let Some(slot) = self.out.log_likelihoods.get_mut(i) {
                *slot = ll;
            }
            if ok && best.is_none_or(|(_, b)| ll > b) {
                best = Some((i, ll));
            }
        }
        let Some((bi, _)) = best else {
            return Err(PrimitiveError::FrameRejected {
                t_s,
                reason: "no primitive can explain the frame",
            });
        };
        self.out.t_s = t_s;
        self.out.primitive = bi;
        self.out.stance = stance;
        self.out.frames += 1;
        let (Some(tr), Some(p)) = (self.tracks.get(bi), self.db.primitives().get(bi)) else {
            return Ok(&self.out);
        };
        let window = tr.filter.window_len();
        self.out.recognition = match p.meta().recognition {
            None => Recognition::Uncalibrated,
            Some(r) if tr.filter.window_frames() >= window => {
                Recognition::Margin(tr.filter.window_log_likelihood() / window as f64 - r.p05_nats)
            }
            Some(_) => Recognition::Filling,
        };
        let phase = tr.phase(t_s);
        let v = tr.v;
        self.out.state = tr.state;
        self.out.phase_s = phase;
        self.out.velocity_factor = v;
        // Stance timeline.
        self.out.changes.clear();
        let events = &p.meta().stance_events;
        let period = p.period_s();
        let lookahead = self.opts.lookahead_s();
        if !events.is_empty() {
            let m = events.len();
            let first = events.partition_point(|e| e.phase_s <= phase);
            let mut seen_first = false;
            for k in 0..MAX_CHANGES * m {
                let idx = (first + k) % m;
                let cycle = ((first + k) / m) as f64;
                let Some(e) = events.get(idx) else { break };
                let ahead = (e.phase_s + cycle * period - phase) / v;
                if ahead > lookahead || self.out.changes.len() >= MAX_CHANGES {
                    break;
                }
                // A change whose target stance is already the current one has happened.
                let done = !seen_first && e.from != stance && e.to == stance;
                seen_first = true;
                if !done {
                    self.out.changes.push(PredictedChange {
                        t_s: t_s + ahead,
                        ahead_s: ahead,
                        from: e.from,
                        to: e.to,
                    });
                }
            }
        }
        // Feature trajectory.
        let d = self.row.len();
        for j in 0..self.out.trajectory_steps {
            let ph = phase + v * (j + 1) as f64 * self.opts.trajectory_dt_s;
            p.mean_features_at_phase(ph, &mut self.row);
            if let Some(dst) = self.out.trajectory.get_mut(j * d..(j + 1) * d) {
                dst.copy_from_slice(&self.row);
            }
        }
        Ok(&self.out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adapted_transitions_keep_mean_durations() {
        // An 8-state cycle, self 0.9 at 120 Hz: mean stay 10 frames = 83.3 ms.
        let n = 8;
        let mut a = DMatrix::zeros(n, n);
        for k in 0..n {
            a[(k, k)] = 0.9;
            a[(k, (k + 1) % n)] = 0.1;
        }
        for rate in [30.0, 60.0, 240.0] {
            let b = adapt_transitions(&a, 120.0, rate);
            for i in 0..n {
                let s: f64 = b.row(i).sum();
                assert!((s - 1.0).abs() < 1e-12);
                assert!(b.row(i).iter().all(|v| *v >= 0.0));
            }
            // Continuous-time rate q = 12 /s: P(stay one frame) = exp(-12 / rate) (plus the
            // chance of going round all 8 states within the frame, < 1e-7 here), and
            // P(next state) = q dt exp(-q dt).
            let x = 12.0 / rate;
            assert!(
                (b[(0, 0)] - (-x).exp()).abs() < 1e-6,
                "rate {rate}: {}",
                b[(0, 0)]
            );
            assert!(
                (b[(0, 1)] - x * (-x).exp()).abs() < 1e-6,
                "rate {rate}: {}",
                b[(0, 1)]
            );
        }
        assert_eq!(adapt_transitions(&a, 120.0, 120.0), a);
    }
}
