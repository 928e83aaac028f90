//! Training data ([`SequenceSet`]) and Baum-Welch (EM) over many sequences ([`Hmm::fit`]).
//!
//! M-step (maximum likelihood, the same formulas and order as hmmlearn's `GaussianHMM` with
//! `covariance_type="full"`): start and transition probabilities from the expected counts, where
//! entries that are exactly zero stay zero (rows with no expected visits keep their previous
//! values instead of becoming all zero); means `mu_k = sum_t g_tk x_t / n_k`; then, with the new
//! means, the scatter `C_k = sum_t g_tk x_t x_t^T - o_k mu_k^T - mu_k o_k^T + n_k mu_k mu_k^T`
//! (`o_k = sum_t g_tk x_t`, `n_k = sum_t g_tk`) and
//! `Sigma_k = (C_k + P) / n_k + ridge I` with the prior `P` of [`ScatterPrior`].
//! A state with no responsibility at all keeps its previous Gaussian.
//!
//! Speed (per sequence, all buffers reused): the emission log-densities are a few GEMMs per
//! chunk of frames (row blocks of the stacked inverse Cholesky factors times the frames,
//! `infer::log_emissions`); the scaled forward-backward runs on contiguous frame-major
//! buffers over the non-zero transitions only (a periodic chain has 2 per row), accumulating
//! the transition counts on the fly (no `xi` array); all Gaussian sufficient statistics are one
//! GEMM per chunk: the chunk's frames are turned into the features `[packed y y^T ; y]` with
//! `y = x - centre` (the data mean of the continuous dimensions), multiplied by the
//! posteriors. Centring makes the scatter formula (the same as hmmlearn's) lose fewer digits
//! to cancellation.

use nalgebra::{DMatrix, DMatrixView, DVector};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::infer::{
    backward, ensure, forward, log_emissions, posteriors_into, Workspace, STATS_CHUNK,
};
use super::model::{dims_eq, Hmm};
use super::{HmmError, Result};

/// Many observation sequences of the same dimension, frames stored contiguously.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceSet {
    dim: usize,
    values: Vec<f64>,
    starts: Vec<usize>,
}

impl SequenceSet {
    /// An empty set of `dim`-dimensional sequences.
    pub fn new(dim: usize) -> Self {
        Self {
            dim,
            values: Vec::new(),
            starts: vec![0],
        }
    }

    /// Appends a sequence given frame-major (`frames.len() = T * dim`, frame `t` at
    /// `frames[t*dim..]`). Rejects empty sequences and non-finite values.
    pub fn push_frame_major(&mut self, frames: &[f64]) -> Result<()> {
        if self.dim == 0 {
            return Err(HmmError::InvalidParameter {
                field: "dim".into(),
                reason: "sequences need at least one dimension".into(),
            });
        }
        if frames.is_empty() {
            return Err(HmmError::EmptyData(format!(
                "sequence {} has no frames",
                self.n_sequences()
            )));
        }
        if !frames.len().is_multiple_of(self.dim) {
            return Err(HmmError::DimensionMismatch {
                what: "frame-major sequence length (multiple of dim)".into(),
                expected: (frames.len() / self.dim + 1) * self.dim,
                found: frames.len(),
            });
        }
        if let Some(i) = frames.iter().position(|v| !v.is_finite()) {
            return Err(HmmError::InvalidObservation {
                sequence: self.n_sequences(),
                frame: i / self.dim,
                reason: format!("element {} is not finite", i % self.dim),
            });
        }
        self.values.extend_from_slice(frames);
        self.starts.push(self.values.len() / self.dim);
        Ok(())
    }

    /// Appends a sequence given as a `T x dim` matrix (rows = frames).
    pub fn push_rows(&mut self, rows: &DMatrix<f64>) -> Result<()> {
        dims_eq("sequence columns", self.dim, rows.ncols())?;
        let t = rows.transpose();
        self.push_frame_major(t.as_slice())
    }

    /// Appends a sequence given as frame vectors.
    pub fn push_frames(&mut self, frames: &[DVector<f64>]) -> Result<()> {
        let mut flat = Vec::with_capacity(frames.len() * self.dim);
        for f in frames {
            dims_eq("frame", self.dim, f.len())?;
            flat.extend_from_slice(f.as_slice());
        }
        self.push_frame_major(&flat)
    }

    /// Observation dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// Number of sequences.
    pub fn n_sequences(&self) -> usize {
        self.starts.len() - 1
    }
    /// Total number of frames.
    pub fn n_frames(&self) -> usize {
        self.starts.last().copied().unwrap_or(0)
    }
    /// Length (frames) of sequence `s` (0 if out of range).
    pub fn len_of(&self, s: usize) -> usize {
        match (self.starts.get(s), self.starts.get(s + 1)) {
            (Some(a), Some(b)) => b - a,
            _ => 0,
        }
    }
    /// Lengths of all sequences.
    pub fn lengths(&self) -> Vec<usize> {
        self.starts.windows(2).map(|w| w[1] - w[0]).collect()
    }
    /// Sequence `s` as a `dim x T` view (frames as columns; empty if out of range).
    pub fn sequence(&self, s: usize) -> DMatrixView<'_, f64> {
        let (a, b) = match (self.starts.get(s), self.starts.get(s + 1)) {
            (Some(&a), Some(&b)) => (a, b),
            _ => (0, 0),
        };
        DMatrixView::from_slice(&self.values[a * self.dim..b * self.dim], self.dim, b - a)
    }
    /// Frame `t` of sequence `s` (empty if out of range).
    pub fn frame(&self, s: usize, t: usize) -> &[f64] {
        match self.starts.get(s) {
            Some(&a) if t < self.len_of(s) => {
                let i = (a + t) * self.dim;
                &self.values[i..i + self.dim]
            }
            _ => &[],
        }
    }
}

/// Prior added to the scatter matrix before dividing by the state occupancy.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", content = "value", rename_all = "snake_case")]
pub enum ScatterPrior {
    /// Nothing (maximum likelihood).
    None,
    /// A scalar added to *every* entry of the scatter (hmmlearn's `covars_prior`, default 1e-2
    /// there; note it also couples all dimensions, unlike a diagonal prior).
    EveryEntry(f64),
    /// `strength * I` added to the scatter: a MAP-style shrinkage whose effect is larger for
    /// states with little data (`strength / n_k` on the variances).
    Identity(f64),
}

/// Covariance regularisation of the M-step: `Sigma_k = (C_k + prior) / n_k + ridge * I`.
/// `ridge = 0` and `prior = None` (the default) is pure maximum likelihood, which can make a
/// covariance singular when a state explains fewer frames than dimensions; a ridge of about
/// 1e-6 times the data variance prevents that without visibly changing the fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CovarianceRegularisation {
    /// Added to the diagonal after the division (units: observation units squared).
    pub ridge: f64,
    /// Added to the scatter before the division.
    pub prior: ScatterPrior,
}

impl Default for CovarianceRegularisation {
    fn default() -> Self {
        Self {
            ridge: 0.0,
            prior: ScatterPrior::None,
        }
    }
}

impl CovarianceRegularisation {
    /// hmmlearn's defaults for full covariances (`covars_prior = 1e-2` on every entry).
    pub fn hmmlearn_default() -> Self {
        Self {
            ridge: 0.0,
            prior: ScatterPrior::EveryEntry(1e-2),
        }
    }
}

/// Which parameters the M-step updates (hmmlearn's `params = "stmc"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct UpdateMask {
    /// Start probabilities.
    pub start: bool,
    /// Transition matrix.
    pub transitions: bool,
    /// Means.
    pub means: bool,
    /// Covariances.
    pub covariances: bool,
    /// Categorical probabilities of the discrete element.
    pub discrete: bool,
}

impl Default for UpdateMask {
    fn default() -> Self {
        Self {
            start: true,
            transitions: true,
            means: true,
            covariances: true,
            discrete: true,
        }
    }
}

/// Options of [`Hmm::fit`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FitOptions {
    /// Maximum number of EM iterations (E-step + M-step).
    pub n_iter: usize,
    /// Stop early when the log-likelihood gain of an iteration is below this (nats, total over
    /// all frames); `None` runs all `n_iter` iterations.
    pub tolerance: Option<f64>,
    /// Covariance regularisation.
    pub regularisation: CovarianceRegularisation,
    /// What to update.
    pub update: UpdateMask,
    /// Run the per-sequence E-steps on the rayon pool (results then differ from the
    /// single-thread path in the last bits because sums are reduced in a different order).
    pub parallel: bool,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            n_iter: 50,
            tolerance: None,
            regularisation: CovarianceRegularisation::default(),
            update: UpdateMask::default(),
            parallel: false,
        }
    }
}

/// What [`Hmm::fit`] did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    /// `history[i]` = `ln P(data)` under the parameters after `i` M-steps (computed by the E-step
    /// of iteration `i + 1`, before its M-step), as hmmlearn's `monitor_.history`.
    pub loglik_history: Vec<f64>,
    /// `ln P(data)` after the last M-step (hmmlearn's `score()` after `fit`).
    pub loglik_final: f64,
    /// Iterations run.
    pub n_iter: usize,
    /// Whether the tolerance stopped EM early.
    pub converged: bool,
}

/// Sufficient statistics of one E-step, over the continuous dimensions *centred* on `centre`.
#[derive(Debug, Clone)]
pub(crate) struct Stats {
    pub(crate) loglik: f64,
    pub(crate) start: Vec<f64>,
    /// Raw `sum_t alpha_t v_t^T` (`N x N`); multiplied by `A` elementwise in the M-step.
    pub(crate) trans_raw: DMatrix<f64>,
    pub(crate) post: Vec<f64>,
    /// `(P + dc) x N`: rows `0..P` packed `sum_t g_tk y_t y_t^T` (upper triangle by rows),
    /// rows `P..` `sum_t g_tk y_t`, with `y_t = x_t - centre` over the continuous dimensions.
    pub(crate) feat: DMatrix<f64>,
    /// `N x C` expected category counts.
    pub(crate) cats: Option<DMatrix<f64>>,
}

impl Stats {
    fn zeros(hmm: &Hmm) -> Self {
        let n = hmm.n_states();
        let dc = hmm.continuous_dims().len();
        Self {
            loglik: 0.0,
            start: vec![0.0; n],
            trans_raw: DMatrix::zeros(n, n),
            post: vec![0.0; n],
            feat: DMatrix::zeros(dc * (dc + 1) / 2 + dc, n),
            cats: hmm.discrete().map(|d| DMatrix::zeros(n, d.n_categories())),
        }
    }

    fn add(mut self, o: &Stats) -> Self {
        self.loglik += o.loglik;
        self.start
            .iter_mut()
            .zip(&o.start)
            .for_each(|(a, b)| *a += b);
        self.trans_raw += &o.trans_raw;
        self.post.iter_mut().zip(&o.post).for_each(|(a, b)| *a += b);
        self.feat += &o.feat;
        if let (Some(a), Some(b)) = (self.cats.as_mut(), o.cats.as_ref()) {
            *a += b;
        }
        self
    }
}

/// nalgebra 0.35's `gemm` hands products to matrixmultiply when the output and the left
/// factor have more than this many rows and columns, and otherwise runs its own loops.
const GEMM_SMALL_DIM: usize = 5;

/// Mean of the continuous dimensions over all frames.
fn data_centre(hmm: &Hmm, data: &SequenceSet) -> Vec<f64> {
    let cont = hmm.continuous_dims();
    let mut c = vec![0.0; cont.len()];
    let mut count = 0usize;
    let all = cont.len() == data.dim;
    for f in data.values.chunks_exact(data.dim.max(1)) {
        if all {
            for (ci, &v) in c.iter_mut().zip(f) {
                *ci += v;
            }
        } else {
            for (ci, &d) in c.iter_mut().zip(cont) {
                *ci += f.get(d).copied().unwrap_or(0.0);
            }
        }
        count += 1;
    }
    if count > 0 {
        c.iter_mut().for_each(|v| *v /= count as f64);
    }
    c
}

/// E-step of one sequence, accumulated into `st`.
fn estep_sequence(
    hmm: &Hmm,
    centre: &[f64],
    x: &DMatrixView<'_, f64>,
    seq: usize,
    ws: &mut Workspace,
    st: &mut Stats,
) -> Result<()> {
    let n = hmm.n_states();
    let t_len = x.ncols();
    if t_len == 0 {
        return Ok(());
    }
    // emissions: whitened frames, blocked GEMMs (see `infer::log_emissions`)
    log_emissions(hmm, x, seq, ws)?;
    let ll = forward(hmm, t_len, seq, ws)?;
    backward(hmm, t_len, ws, true);
    posteriors_into(n, t_len, ws);
    st.loglik += ll;
    let gamma = &ws.gamma[..n * t_len];
    for (s, &g) in st.start.iter_mut().zip(gamma) {
        *s += g;
    }
    for g in gamma.chunks_exact(n) {
        for (p, &gk) in st.post.iter_mut().zip(g) {
            *p += gk;
        }
    }
    for (&(i, j, _), &v) in hmm.cache.a_nz.iter().zip(&ws.xi) {
        if let Some(r) = st.trans_raw.get_mut((i, j)) {
            *r += v;
        }
    }
    if let (Some(cats), Some(d)) = (st.cats.as_mut(), hmm.discrete()) {
        for (t, g) in gamma.chunks_exact(n).enumerate() {
            // validated by `log_emissions`
            if let Some(c) = d.category_of(x[(d.dim(), t)]) {
                for (k, &gk) in g.iter().enumerate() {
                    cats[(k, c)] += gk;
                }
            }
        }
    }
    // Gaussian sufficient statistics, chunk by chunk: the features `[packed y y^T, y]` of the
    // chunk's frames (y = x - centre; `len x (P + dc)`, one contiguous column per feature) times
    // their posteriors, one GEMM per chunk.
    let cont = hmm.continuous_dims();
    let dc = cont.len();
    let p = dc * (dc + 1) / 2;
    let nf = p + dc;
    let chunk = STATS_CHUNK.min(t_len);
    ensure(&mut ws.oo, nf * chunk);
    let mut c0 = 0;
    while c0 < t_len {
        let len = chunk.min(t_len - c0);
        let oo = &mut ws.oo[..nf * len];
        let (quad, lin) = oo.split_at_mut(p * len);
        for t in 0..len {
            let f = x.column(c0 + t);
            let f = f.as_slice();
            for ((y, &ci), &c) in lin.chunks_exact_mut(len).zip(cont).zip(centre) {
                if let (Some(v), Some(&xv)) = (y.get_mut(t), f.get(ci)) {
                    *v = xv - c;
                }
            }
        }
        let mut quad = quad;
        for (i, yi) in lin.chunks_exact(len).enumerate() {
            for yj in lin.chunks_exact(len).skip(i) {
                let (dst, rest) = quad.split_at_mut(len);
                for ((d, &a), &b) in dst.iter_mut().zip(yi).zip(yj) {
                    *d = a * b;
                }
                quad = rest;
            }
        }
        let g = &gamma[c0 * n..(c0 + len) * n];
        if nf > GEMM_SMALL_DIM && n > GEMM_SMALL_DIM && len > GEMM_SMALL_DIM {
            // `(P + dc) x len` features (a row-major view) times the `len x N` posteriors (a
            // row-major view of the frame-major buffer), the long dimension in the rows of
            // the product: matrixmultiply, which takes any strides
            let feat = DMatrixView::from_slice_with_strides(oo, nf, len, len, 1);
            let gv = DMatrixView::from_slice_with_strides(g, len, n, n, 1);
            st.feat.gemm(1.0, &feat, &gv, 1.0);
        } else {
            // nalgebra's small-matrix fallback of `gemm` mis-handles row strides other than 1
            for (k, mut col) in st.feat.column_iter_mut().enumerate() {
                for (f, dst) in oo.chunks_exact(len).zip(col.iter_mut()) {
                    let mut acc = 0.0;
                    for (&v, gt) in f.iter().zip(g.chunks_exact(n)) {
                        acc += v * gt.get(k).copied().unwrap_or(0.0);
                    }
                    *dst += acc;
                }
            }
        }
        c0 += len;
    }
    Ok(())
}

impl Hmm {
    /// One E-step over all sequences; also returns the centre of the statistics.
    pub(crate) fn estep(&self, data: &SequenceSet, parallel: bool) -> Result<(Stats, Vec<f64>)> {
        dims_eq("data dimension", self.dim(), data.dim())?;
        if data.n_frames() == 0 {
            return Err(HmmError::EmptyData("no frames to fit".into()));
        }
        let centre = data_centre(self, data);
        let st = if parallel {
            (0..data.n_sequences())
                .into_par_iter()
                .try_fold(
                    || (Stats::zeros(self), Workspace::default()),
                    |(mut st, mut ws), s| {
                        estep_sequence(self, &centre, &data.sequence(s), s, &mut ws, &mut st)?;
                        Ok::<_, HmmError>((st, ws))
                    },
                )
                .map(|r| r.map(|(st, _)| st))
                .try_reduce(|| Stats::zeros(self), |a, b| Ok(a.add(&b)))?
        } else {
            let mut st = Stats::zeros(self);
            let mut ws = Workspace::default();
            for s in 0..data.n_sequences() {
                estep_sequence(self, &centre, &data.sequence(s), s, &mut ws, &mut st)?;
            }
            st
        };
        Ok((st, centre))
    }

    /// One M-step from `st`.
    pub(crate) fn mstep(
        &mut self,
        st: &Stats,
        centre: &[f64],
        opts: &FitOptions,
        iteration: usize,
    ) -> Result<()> {
        let n = self.n_states();
        let upd = opts.update;
        let reg = opts.regularisation;
        let mut start = self.start().clone();
        if upd.start {
            let mut new: Vec<f64> = (0..n)
                .map(|k| {
                    if start[k] == 0.0 {
                        0.0
                    } else {
                        st.start[k].max(0.0)
                    }
                })
                .collect();
            let sum: f64 = new.iter().sum();
            if sum > 0.0 {
                new.iter_mut().for_each(|v| *v /= sum);
                start = DVector::from_vec(new);
            }
        }
        let mut trans = self.transitions().clone();
        if upd.transitions {
            for i in 0..n {
                let mut row = vec![0.0; n];
                let mut sum = 0.0;
                for (j, r) in row.iter_mut().enumerate() {
                    let a = trans[(i, j)];
                    if a != 0.0 {
                        *r = (st.trans_raw[(i, j)] * a).max(0.0);
                        sum += *r;
                    }
                }
                if sum > 0.0 {
                    for (j, r) in row.iter().enumerate() {
                        trans[(i, j)] = r / sum;
                    }
                }
            }
        }
        let dc = self.continuous_dims().len();
        let p = dc * (dc + 1) / 2;
        let mut means = self.means().to_vec();
        let mut covs = self.covariances().to_vec();
        for k in 0..n {
            let nk = st.post[k];
            if nk <= 0.0 {
                continue;
            }
            // centred mean mu' = mu - centre (the old mean when means are not updated)
            let mu_c: Vec<f64> = if upd.means {
                (0..dc).map(|i| st.feat[(p + i, k)] / nk).collect()
            } else {
                (0..dc).map(|i| means[k][i] - centre[i]).collect()
            };
            if upd.means {
                for i in 0..dc {
                    means[k][i] = mu_c[i] + centre[i];
                }
            }
            if upd.covariances {
                let mut c = DMatrix::zeros(dc, dc);
                let mut idx = 0;
                for i in 0..dc {
                    let oi = st.feat[(p + i, k)];
                    for j in i..dc {
                        let oj = st.feat[(p + j, k)];
                        let num = st.feat[(idx, k)] - oi * mu_c[j] - mu_c[i] * oj
                            + mu_c[i] * mu_c[j] * nk;
                        let prior = match reg.prior {
                            ScatterPrior::None => 0.0,
                            ScatterPrior::EveryEntry(v) => v,
                            ScatterPrior::Identity(v) => {
                                if i == j {
                                    v
                                } else {
                                    0.0
                                }
                            }
                        };
                        let mut v = (prior + num) / nk;
                        if i == j {
                            v += reg.ridge;
                        }
                        c[(i, j)] = v;
                        c[(j, i)] = v;
                        idx += 1;
                    }
                }
                covs[k] = c;
            }
        }
        let mut cat_probs = None;
        if let (true, Some(cats), Some(d)) = (upd.discrete, st.cats.as_ref(), self.discrete()) {
            let nc = d.n_categories();
            let a = d.smoothing();
            let mut p = d.probs().clone();
            for k in 0..n {
                let tot: f64 = cats.row(k).sum() + nc as f64 * a;
                if tot > 0.0 {
                    for c in 0..nc {
                        p[(k, c)] = (cats[(k, c)] + a) / tot;
                    }
                }
            }
            cat_probs = Some(p);
        }
        self.set_parameters(
            start,
            trans,
            means,
            covs,
            cat_probs,
            &format!("M-step of iteration {}", iteration + 1),
        )
    }

    /// Baum-Welch over all sequences of `data`, starting from the current parameters.
    ///
    /// `on_iteration(i, loglik)` is called after each E-step with the iteration index (0-based)
    /// and the log-likelihood before its M-step (for a progress bar). On error the model keeps
    /// the parameters of the last successful M-step.
    pub fn fit(
        &mut self,
        data: &SequenceSet,
        opts: &FitOptions,
        on_iteration: &mut dyn FnMut(usize, f64),
    ) -> Result<FitReport> {
        let mut history = Vec::with_capacity(opts.n_iter);
        let mut converged = false;
        for it in 0..opts.n_iter {
            let (st, centre) = self.estep(data, opts.parallel)?;
            history.push(st.loglik);
            on_iteration(it, st.loglik);
            self.mstep(&st, &centre, opts, it)?;
            if let (Some(tol), [.., a, b]) = (opts.tolerance, history.as_slice()) {
                if b - a < tol {
                    converged = true;
                    break;
                }
            }
        }
        let loglik_final = self.log_likelihood(data)?;
        Ok(FitReport {
            n_iter: history.len(),
            loglik_history: history,
            loglik_final,
            converged,
        })
    }

    /// One EM iteration (E-step + M-step); returns the log-likelihood before the M-step.
    pub fn em_step(&mut self, data: &SequenceSet, opts: &FitOptions) -> Result<f64> {
        let (st, centre) = self.estep(data, opts.parallel)?;
        self.mstep(&st, &centre, opts, 0)?;
        Ok(st.loglik)
    }
}
