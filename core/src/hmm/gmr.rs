//! Gaussian mixture regression (source paper eq. 4-6) and the temporal Gaussians of a trained HMM
//! (source paper eq. 1-3).
//!
//! # GMR
//! For a joint mixture over `[x_I, x_O]` with priors `pi_k`, means `mu_k` and covariances
//! `Sigma_k`, conditioning on the input `x_I` gives per component
//! `mu_k|x = mu_k^O + Sigma_k^OI (Sigma_k^II)^-1 (x - mu_k^I)` and
//! `Sigma_k|x = Sigma_k^OO - Sigma_k^OI (Sigma_k^II)^-1 Sigma_k^IO`, and the weights
//! `h_k(x) = pi_k N(x | mu_k^I, Sigma_k^II) / sum_l pi_l N(x | mu_l^I, Sigma_l^II)`
//! (the `gmr` package's formulas; it uses a pseudo-inverse, we use a Cholesky solve, which is
//! the same for the positive definite blocks accepted here). The mean is `sum_k h_k mu_k|x`.
//! Two covariance conventions ([`CovarianceConvention`]):
//! * `Total`: the covariance of the mixture, `sum_k h_k (Sigma_k|x + mu_k|x mu_k|x^T) - mean
//!   mean^T` (gmr's `condition(...).to_mvn().covariance`);
//! * `WeightsSquared`: `sum_k h_k^2 Sigma_k|x` (Calinon et al. 2007 and the source paper's eq. 6), which
//!   treats the components as independent estimates; it is smaller and ignores the spread of
//!   the component means.
//!
//! **HMM-forward weights** ([`WeightMode::HmmForward`], Calinon's HMM-GMR): for a *sequence* of
//! inputs the weights are the normalised forward variables `h_1 = norm(pi .* N_1)`,
//! `h_t = norm((h_{t-1} A) .* N_t)`, with `N_t(k) = N(x_t | mu_k^I, Sigma_k^II)` and the HMM's
//! start and transition probabilities in place of the mixture priors. They replace `h_k` in
//! the mean and in *both* covariance conventions. [`TemporalGaussians::reproduce`] uses them by
//! default, because with a periodic model they follow the cycle through the wrap-around of the
//! phase time, where plain GMM weights are ambiguous.
//!
//! # Temporal Gaussians (source paper eq. 1-3)
//! After the spatial HMM is trained, every state gets a joint Gaussian over `[t, x]` (time in
//! seconds first, then the continuous spatial dimensions) from the state posteriors over all
//! demonstrations: `n_k = sum g_tk`, `mu_k = sum g_tk z_t / n_k`,
//! `Sigma_k = sum g_tk (z_t - mu_k)(z_t - mu_k)^T / n_k` with `z_t = [t, x_t]`, giving the
//! temporal mean and variance `(mu_k^t, sigma_k^tt)` and the time-space covariance
//! `Sigma_k^tx`. Time is whatever the caller passes per frame; for periodic primitives use the
//! phase time of [`cycle_times_s`] (seconds since the cycle entered its first state).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::infer::argmax;
use super::model::{cholesky_lower, dims_eq, Hmm};
use super::train::{CovarianceRegularisation, SequenceSet};
use super::{HmmError, Result};

/// A Gaussian mixture model with full covariances.
#[derive(Debug, Clone, PartialEq)]
pub struct Gmm {
    priors: Vec<f64>,
    means: Vec<DVector<f64>>,
    covariances: Vec<DMatrix<f64>>,
}

impl Gmm {
    /// Checks sizes, finiteness, priors >= 0 (they are normalised to sum 1) and symmetry.
    pub fn new(
        priors: Vec<f64>,
        means: Vec<DVector<f64>>,
        covariances: Vec<DMatrix<f64>>,
    ) -> Result<Self> {
        let k = priors.len();
        if k == 0 {
            return Err(HmmError::InvalidParameter {
                field: "priors".into(),
                reason: "needs at least one component".into(),
            });
        }
        dims_eq("number of means", k, means.len())?;
        dims_eq("number of covariances", k, covariances.len())?;
        let d = means[0].len();
        for (i, (m, c)) in means.iter().zip(&covariances).enumerate() {
            dims_eq(&format!("means[{i}]"), d, m.len())?;
            dims_eq(&format!("covariances[{i}] rows"), d, c.nrows())?;
            dims_eq(&format!("covariances[{i}] columns"), d, c.ncols())?;
            if m.iter().chain(c.iter()).any(|v| !v.is_finite()) {
                return Err(HmmError::InvalidParameter {
                    field: format!("component {i}"),
                    reason: "NaN or infinity".into(),
                });
            }
        }
        let sum: f64 = priors.iter().sum();
        if priors.iter().any(|p| !(p.is_finite() && *p >= 0.0)) || sum <= 0.0 {
            return Err(HmmError::InvalidParameter {
                field: "priors".into(),
                reason: "must be finite, >= 0 and not all zero".into(),
            });
        }
        let priors = priors.iter().map(|p| p / sum).collect();
        Ok(Self {
            priors,
            means,
            covariances,
        })
    }
    /// Number of components.
    pub fn n_components(&self) -> usize {
        self.priors.len()
    }
    /// Dimension of the joint space.
    pub fn dim(&self) -> usize {
        self.means[0].len()
    }
    /// Priors (sum 1).
    pub fn priors(&self) -> &[f64] {
        &self.priors
    }
    /// Means.
    pub fn means(&self) -> &[DVector<f64>] {
        &self.means
    }
    /// Covariances.
    pub fn covariances(&self) -> &[DMatrix<f64>] {
        &self.covariances
    }
}

/// Covariance convention of a GMR prediction (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CovarianceConvention {
    /// Covariance of the conditional mixture (law of total covariance).
    #[default]
    Total,
    /// `sum_k h_k^2 Sigma_k|x`.
    WeightsSquared,
}

/// Source of the GMR weights in [`TemporalGaussians::reproduce`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum WeightMode {
    /// Normalised HMM forward variables over the query sequence.
    #[default]
    HmmForward,
    /// Plain mixture responsibilities of each query (priors = state occupancies).
    Gmm,
}

#[derive(Debug, Clone, PartialEq)]
struct Conditional {
    log_prior: f64,
    mean_in: DVector<f64>,
    /// `L^-1` of `Sigma^II`.
    l_inv_in: DMatrix<f64>,
    log_norm_in: f64,
    mean_out: DVector<f64>,
    /// `Sigma^OI (Sigma^II)^-1` (`Dout x Din`).
    gain: DMatrix<f64>,
    cov_out: DMatrix<f64>,
}

/// A [`Gmm`] prepared for conditioning on fixed input dimensions.
#[derive(Debug, Clone, PartialEq)]
pub struct Gmr {
    in_dims: Vec<usize>,
    out_dims: Vec<usize>,
    comps: Vec<Conditional>,
}

/// One GMR prediction.
#[derive(Debug, Clone, PartialEq)]
pub struct GmrPrediction {
    /// Weights `h_k` (sum 1).
    pub weights: Vec<f64>,
    /// Per-component conditional means `mu_k|x`.
    pub component_means: Vec<DVector<f64>>,
    /// `sum_k h_k mu_k|x`.
    pub mean: DVector<f64>,
    /// [`CovarianceConvention::Total`].
    pub cov_total: DMatrix<f64>,
    /// [`CovarianceConvention::WeightsSquared`].
    pub cov_h2: DMatrix<f64>,
}

impl GmrPrediction {
    /// The covariance in the given convention.
    pub fn covariance(&self, convention: CovarianceConvention) -> &DMatrix<f64> {
        match convention {
            CovarianceConvention::Total => &self.cov_total,
            CovarianceConvention::WeightsSquared => &self.cov_h2,
        }
    }
}

fn softmax_in_place(logw: &mut [f64]) -> Result<()> {
    let (_, m) = argmax(logw);
    if m == f64::NEG_INFINITY {
        return Err(HmmError::ZeroLikelihood {
            sequence: 0,
            frame: 0,
        });
    }
    let mut sum = 0.0;
    for w in logw.iter_mut() {
        *w = (*w - m).exp();
        sum += *w;
    }
    logw.iter_mut().for_each(|w| *w /= sum);
    Ok(())
}

impl Gmr {
    /// Prepares `gmm` for conditioning on `in_dims` (the other dimensions are the outputs, in
    /// increasing order).
    pub fn new(gmm: &Gmm, in_dims: &[usize]) -> Result<Self> {
        let d = gmm.dim();
        if in_dims.is_empty() || in_dims.iter().any(|&i| i >= d) {
            return Err(HmmError::InvalidParameter {
                field: "in_dims".into(),
                reason: format!("need 1..{d} distinct indices below {d}, got {in_dims:?}"),
            });
        }
        let out_dims: Vec<usize> = (0..d).filter(|i| !in_dims.contains(i)).collect();
        if out_dims.is_empty() || out_dims.len() + in_dims.len() != d {
            return Err(HmmError::InvalidParameter {
                field: "in_dims".into(),
                reason: "indices must be distinct and leave at least one output".into(),
            });
        }
        let di = in_dims.len();
        let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
        let mut comps = Vec::with_capacity(gmm.n_components());
        for (k, ((p, m), s)) in gmm
            .priors
            .iter()
            .zip(&gmm.means)
            .zip(&gmm.covariances)
            .enumerate()
        {
            let s_ii = s.select_rows(in_dims).select_columns(in_dims);
            let s_oi = s.select_rows(&out_dims).select_columns(in_dims);
            let s_oo = s.select_rows(&out_dims).select_columns(&out_dims);
            let l = cholesky_lower(&s_ii).ok_or_else(|| HmmError::NotPositiveDefinite {
                state: k,
                context: "GMR input block".into(),
            })?;
            let l_inv = l
                .solve_lower_triangular(&DMatrix::identity(di, di))
                .ok_or_else(|| HmmError::NotPositiveDefinite {
                    state: k,
                    context: "GMR input block".into(),
                })?;
            let s_ii_inv = l_inv.transpose() * &l_inv;
            let gain = &s_oi * s_ii_inv;
            let cov_out = s_oo - &gain * s_oi.transpose();
            let log_det_half: f64 = l.diagonal().iter().map(|v| v.ln()).sum();
            comps.push(Conditional {
                log_prior: p.ln(),
                mean_in: m.select_rows(in_dims),
                l_inv_in: l_inv,
                log_norm_in: -(di as f64) * half_log_2pi - log_det_half,
                mean_out: m.select_rows(&out_dims),
                gain,
                cov_out,
            });
        }
        Ok(Self {
            in_dims: in_dims.to_vec(),
            out_dims,
            comps,
        })
    }

    /// Input dimensions.
    pub fn in_dims(&self) -> &[usize] {
        &self.in_dims
    }
    /// Output dimensions (increasing).
    pub fn out_dims(&self) -> &[usize] {
        &self.out_dims
    }
    /// Number of components.
    pub fn n_components(&self) -> usize {
        self.comps.len()
    }

    /// `ln N(x_in | mu_k^I, Sigma_k^II)` for every component into `out`.
    pub fn input_log_densities(&self, x_in: &[f64], out: &mut [f64]) -> Result<()> {
        dims_eq("GMR input", self.in_dims.len(), x_in.len())?;
        dims_eq("GMR output buffer", self.comps.len(), out.len())?;
        for (c, o) in self.comps.iter().zip(out.iter_mut()) {
            let di = x_in.len();
            let mut q = 0.0;
            for i in 0..di {
                let z: f64 = x_in
                    .iter()
                    .zip(c.mean_in.iter())
                    .take(i + 1)
                    .enumerate()
                    .map(|(j, (x, m))| c.l_inv_in[(i, j)] * (x - m))
                    .sum();
                q += z * z;
            }
            *o = c.log_norm_in - 0.5 * q;
        }
        Ok(())
    }

    /// Mixture weights `h_k(x_in)` into `out` (length K).
    pub fn weights(&self, x_in: &[f64], out: &mut [f64]) -> Result<()> {
        self.input_log_densities(x_in, out)?;
        for (o, c) in out.iter_mut().zip(&self.comps) {
            *o += c.log_prior;
        }
        softmax_in_place(out)
    }

    /// Conditional mean of component `k` into `out` (length `Dout`).
    pub fn component_mean(&self, k: usize, x_in: &[f64], out: &mut [f64]) -> Result<()> {
        let c = self
            .comps
            .get(k)
            .ok_or_else(|| HmmError::InvalidParameter {
                field: "component".into(),
                reason: format!("{k} >= {}", self.comps.len()),
            })?;
        dims_eq("GMR input", self.in_dims.len(), x_in.len())?;
        dims_eq("GMR output", self.out_dims.len(), out.len())?;
        for (r, o) in out.iter_mut().enumerate() {
            let mut v = c.mean_out[r];
            for (j, x) in x_in.iter().enumerate() {
                v += c.gain[(r, j)] * (x - c.mean_in[j]);
            }
            *o = v;
        }
        Ok(())
    }

    /// Prediction at `x_in` with the mixture's own weights.
    pub fn predict(&self, x_in: &[f64]) -> Result<GmrPrediction> {
        let mut w = vec![0.0; self.comps.len()];
        self.weights(x_in, &mut w)?;
        self.predict_with_weights(x_in, &w)
    }

    /// Prediction at `x_in` with given weights (e.g. HMM-forward weights).
    pub fn predict_with_weights(&self, x_in: &[f64], weights: &[f64]) -> Result<GmrPrediction> {
        dims_eq("GMR weights", self.comps.len(), weights.len())?;
        let dout = self.out_dims.len();
        let mut comp_means = Vec::with_capacity(self.comps.len());
        let mut mean = DVector::zeros(dout);
        let mut buf = vec![0.0; dout];
        for (k, &h) in weights.iter().enumerate() {
            self.component_mean(k, x_in, &mut buf)?;
            let m = DVector::from_column_slice(&buf);
            mean.axpy(h, &m, 1.0);
            comp_means.push(m);
        }
        let mut cov_total = DMatrix::zeros(dout, dout);
        let mut cov_h2 = DMatrix::zeros(dout, dout);
        for ((c, m), &h) in self.comps.iter().zip(&comp_means).zip(weights) {
            cov_total += (&c.cov_out + m * m.transpose()) * h;
            cov_h2 += &c.cov_out * (h * h);
        }
        cov_total -= &mean * mean.transpose();
        Ok(GmrPrediction {
            weights: weights.to_vec(),
            component_means: comp_means,
            mean,
            cov_total,
            cov_h2,
        })
    }

    /// HMM-forward weights over a sequence of inputs (see the module documentation): `start`
    /// (K) and `trans` (K x K) replace the priors. One weight vector per query.
    pub fn hmm_forward_weights(
        &self,
        start: &[f64],
        trans: &DMatrix<f64>,
        queries: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>> {
        let k = self.comps.len();
        dims_eq("HMM start", k, start.len())?;
        dims_eq("HMM transition rows", k, trans.nrows())?;
        dims_eq("HMM transition columns", k, trans.ncols())?;
        let mut out: Vec<Vec<f64>> = Vec::with_capacity(queries.len());
        let mut lb = vec![0.0; k];
        for (t, q) in queries.iter().enumerate() {
            self.input_log_densities(q, &mut lb)?;
            let prior: Vec<f64> = match out.last() {
                None => start.to_vec(),
                Some(prev) => (0..k)
                    .map(|j| (0..k).map(|i| prev[i] * trans[(i, j)]).sum())
                    .collect(),
            };
            let mut la: Vec<f64> = prior.iter().zip(&lb).map(|(p, l)| p.ln() + l).collect();
            softmax_in_place(&mut la).map_err(|_| HmmError::ZeroLikelihood {
                sequence: 0,
                frame: t,
            })?;
            out.push(la);
        }
        Ok(out)
    }
}

/// Phase time in seconds per frame from a state path of a periodic model: the time since the
/// latest entry into `first_state`. Frames before the first entry get `(t - t_entry) +
/// period`, with `period` the mean time between entries in this path, or `period_hint_s` when
/// the path holds fewer than two entries; with neither, they get their time since the start of
/// the sequence. A frame at `t = 0` in `first_state` is not counted as an entry (its cycle
/// may have begun earlier).
pub fn cycle_times_s(
    path: &[usize],
    dt_s: f64,
    first_state: usize,
    period_hint_s: Option<f64>,
) -> Vec<f64> {
    let entries: Vec<usize> = (1..path.len())
        .filter(|&t| path[t] == first_state && path[t - 1] != first_state)
        .collect();
    let period_s = if entries.len() >= 2 {
        let span = (entries[entries.len() - 1] - entries[0]) as f64 * dt_s;
        Some(span / (entries.len() - 1) as f64)
    } else {
        period_hint_s
    };
    let mut out = Vec::with_capacity(path.len());
    let mut last_entry: Option<usize> = None;
    let mut next = 0;
    for t in 0..path.len() {
        if next < entries.len() && entries[next] == t {
            last_entry = Some(t);
            next += 1;
        }
        let v = match (last_entry, entries.first(), period_s) {
            (Some(e), _, _) => (t - e) as f64 * dt_s,
            (None, Some(&e0), Some(p)) => p - (e0 - t) as f64 * dt_s,
            _ => t as f64 * dt_s,
        };
        out.push(v.max(0.0));
    }
    out
}

/// Per-state joint Gaussians over `[time_s, spatial]` of a trained HMM (source paper eq. 1-3), ready for
/// reproduction by GMR.
#[derive(Debug, Clone, PartialEq)]
pub struct TemporalGaussians {
    /// Joint mixture: dim 0 = time (s), dims 1.. = the HMM's continuous dimensions in order;
    /// priors = state occupancy fractions.
    joint: Gmm,
    /// Full spatial dimension `D` of the HMM observations.
    dim: usize,
    cont_dims: Vec<usize>,
    /// `(dim, N x C probs)` of the HMM's discrete element.
    discrete: Option<(usize, DMatrix<f64>)>,
    trans: DMatrix<f64>,
    /// Cycle period for periodic primitives (queries are wrapped into `[0, period)`).
    period_s: Option<f64>,
}

/// A reproduced trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reproduction {
    /// Query times (s) as given (before wrapping).
    pub times_s: Vec<f64>,
    /// Spatial mean per query (length `D`; the discrete element holds the mode category of the
    /// top state).
    pub means: Vec<Vec<f64>>,
    /// Spatial covariance per query (`D x D` row-major; rows/columns of the discrete element
    /// are zero).
    pub covariances: Vec<Vec<f64>>,
    /// State with the highest temporal responsibility per query.
    pub top_state: Vec<usize>,
    /// Mode category of the top state per query, when the model has a discrete element.
    pub discrete: Option<Vec<usize>>,
    /// Weights per query.
    pub weights: Vec<Vec<f64>>,
}

impl TemporalGaussians {
    /// Builds the temporal Gaussians from the posteriors of `hmm` on `data`; `times_s[s][t]` is
    /// the time of frame `t` of sequence `s` in seconds. `regularisation.ridge` is added to the
    /// spatial variances (the scatter prior is not used here) and `min_time_var_s2` bounds the
    /// time variance from below. `period_s`: cycle period for periodic primitives; frame times
    /// are then unwrapped per state around the state's circular mean time (so the states at the
    /// phase wrap-around get compact temporal Gaussians).
    pub fn from_hmm(
        hmm: &Hmm,
        data: &SequenceSet,
        times_s: &[Vec<f64>],
        regularisation: CovarianceRegularisation,
        min_time_var_s2: f64,
        period_s: Option<f64>,
    ) -> Result<Self> {
        dims_eq(
            "number of time sequences",
            data.n_sequences(),
            times_s.len(),
        )?;
        for (s, ts) in times_s.iter().enumerate() {
            dims_eq(&format!("times of sequence {s}"), data.len_of(s), ts.len())?;
            if ts.iter().any(|v| !v.is_finite()) {
                return Err(HmmError::InvalidParameter {
                    field: format!("times_s[{s}]"),
                    reason: "NaN or infinity".into(),
                });
            }
        }
        if let Some(p) = period_s {
            if !(p.is_finite() && p > 0.0) {
                return Err(HmmError::InvalidParameter {
                    field: "period_s".into(),
                    reason: format!("must be finite and > 0, got {p}"),
                });
            }
        }
        let post = hmm.posteriors(data)?;
        let n = hmm.n_states();
        let cont = hmm.continuous_dims().to_vec();
        let dz = cont.len() + 1;
        // Periodic: a state at the wrap-around of the phase sees times near 0 and near the
        // period; unwrap them around the state's circular mean time so its temporal Gaussian
        // is compact (its mean may then lie slightly outside [0, period)).
        let mut ref_s = vec![0.0; n];
        if let Some(p) = period_s {
            let mut cs = vec![(0.0f64, 0.0f64); n];
            for (pp, ts) in post.iter().zip(times_s) {
                for (t, &time) in ts.iter().enumerate() {
                    let a = 2.0 * std::f64::consts::PI * time / p;
                    for (k, c) in cs.iter_mut().enumerate() {
                        let g = pp.gamma[(k, t)];
                        c.0 += g * a.cos();
                        c.1 += g * a.sin();
                    }
                }
            }
            for (r, c) in ref_s.iter_mut().zip(&cs) {
                *r = (c.1.atan2(c.0) / (2.0 * std::f64::consts::PI) * p).rem_euclid(p);
            }
        }
        let unwrap = |k: usize, t: f64| -> f64 {
            match period_s {
                Some(p) => ref_s[k] + ((t - ref_s[k] + 0.5 * p).rem_euclid(p) - 0.5 * p),
                None => t,
            }
        };
        let mut nk = vec![0.0; n];
        let mut sums = vec![DVector::<f64>::zeros(dz); n];
        let mut z = DVector::<f64>::zeros(dz);
        let fill = |z: &mut DVector<f64>, x: &[f64]| {
            for (i, &c) in cont.iter().enumerate() {
                z[i + 1] = x[c];
            }
        };
        for (s, (p, ts)) in post.iter().zip(times_s).enumerate() {
            for (t, &time) in ts.iter().enumerate() {
                fill(&mut z, data.frame(s, t));
                for k in 0..n {
                    let g = p.gamma[(k, t)];
                    z[0] = unwrap(k, time);
                    nk[k] += g;
                    sums[k].axpy(g, &z, 1.0);
                }
            }
        }
        if let Some(k) = nk.iter().position(|&v| v <= 0.0) {
            return Err(HmmError::EmptyData(format!(
                "state {k} has no responsibility on the data"
            )));
        }
        let means: Vec<DVector<f64>> = sums.iter().zip(&nk).map(|(s, n)| s / *n).collect();
        let mut covs = vec![DMatrix::<f64>::zeros(dz, dz); n];
        for (s, (p, ts)) in post.iter().zip(times_s).enumerate() {
            for (t, &time) in ts.iter().enumerate() {
                fill(&mut z, data.frame(s, t));
                for k in 0..n {
                    let g = p.gamma[(k, t)];
                    if g > 0.0 {
                        z[0] = unwrap(k, time);
                        let d = &z - &means[k];
                        covs[k].ger(g, &d, &d, 1.0);
                    }
                }
            }
        }
        for (c, &w) in covs.iter_mut().zip(&nk) {
            *c /= w;
            c[(0, 0)] = c[(0, 0)].max(min_time_var_s2);
            for i in 1..dz {
                c[(i, i)] += regularisation.ridge;
            }
        }
        let total: f64 = nk.iter().sum();
        let priors = nk.iter().map(|v| v / total).collect();
        let joint = Gmm::new(priors, means, covs)?;
        Ok(Self {
            joint,
            dim: hmm.dim(),
            cont_dims: cont,
            discrete: hmm.discrete().map(|d| (d.dim(), d.probs().clone())),
            trans: hmm.transitions().clone(),
            period_s,
        })
    }

    /// The joint `[t, x]` mixture.
    pub fn joint(&self) -> &Gmm {
        &self.joint
    }
    /// Temporal mean of state `k` (s).
    pub fn time_mean_s(&self, k: usize) -> Option<f64> {
        self.joint.means.get(k).map(|m| m[0])
    }
    /// Temporal variance of state `k` (s^2).
    pub fn time_var_s2(&self, k: usize) -> Option<f64> {
        self.joint.covariances.get(k).map(|c| c[(0, 0)])
    }
    /// Time-space covariance of state `k` (over the continuous dimensions).
    pub fn time_space_cov(&self, k: usize) -> Option<DVector<f64>> {
        self.joint.covariances.get(k).map(|c| {
            c.view((1, 0), (c.nrows() - 1, 1))
                .into_owned()
                .column(0)
                .into_owned()
        })
    }
    /// Cycle period (s) for periodic primitives.
    pub fn period_s(&self) -> Option<f64> {
        self.period_s
    }
    /// GMR conditioned on time.
    pub fn gmr(&self) -> Result<Gmr> {
        Gmr::new(&self.joint, &[0])
    }

    /// Reproduces the spatial trajectory at `times_s` (wrapped into `[0, period)` for
    /// periodic primitives). Stance (the discrete element) comes from the state with the
    /// highest weight.
    pub fn reproduce(
        &self,
        times_s: &[f64],
        weights: WeightMode,
        convention: CovarianceConvention,
    ) -> Result<Reproduction> {
        let gmr = self.gmr()?;
        let queries: Vec<Vec<f64>> = times_s
            .iter()
            .map(|&t| vec![self.period_s.map(|p| t.rem_euclid(p)).unwrap_or(t)])
            .collect();
        let ws: Vec<Vec<f64>> = match weights {
            // The learned start probabilities say where the demonstrations happened to begin,
            // not which state holds the query time, so the recursion starts from the mixture
            // priors: the first weights are then the plain GMM weights of the first query.
            WeightMode::HmmForward => {
                gmr.hmm_forward_weights(&self.joint.priors, &self.trans, &queries)?
            }
            WeightMode::Gmm => {
                let mut v = Vec::with_capacity(queries.len());
                for q in &queries {
                    let mut w = vec![0.0; gmr.n_components()];
                    gmr.weights(q, &mut w)?;
                    v.push(w);
                }
                v
            }
        };
        let d = self.dim;
        let mut out = Reproduction {
            times_s: times_s.to_vec(),
            means: Vec::with_capacity(queries.len()),
            covariances: Vec::with_capacity(queries.len()),
            top_state: Vec::with_capacity(queries.len()),
            discrete: self
                .discrete
                .as_ref()
                .map(|_| Vec::with_capacity(queries.len())),
            weights: Vec::new(),
        };
        for (q, w) in queries.iter().zip(&ws) {
            let p = gmr.predict_with_weights(q, w)?;
            let cov = p.covariance(convention);
            let top = argmax(w).0;
            let mut mean = vec![0.0; d];
            let mut c = vec![0.0; d * d];
            for (i, &ci) in self.cont_dims.iter().enumerate() {
                mean[ci] = p.mean[i];
                for (j, &cj) in self.cont_dims.iter().enumerate() {
                    c[ci * d + cj] = cov[(i, j)];
                }
            }
            if let (Some((dim, probs)), Some(list)) = (&self.discrete, out.discrete.as_mut()) {
                let (mode, _) = argmax(&probs.row(top).iter().copied().collect::<Vec<_>>());
                mean[*dim] = mode as f64;
                list.push(mode);
            }
            out.means.push(mean);
            out.covariances.push(c);
            out.top_state.push(top);
        }
        out.weights = ws;
        Ok(out)
    }

    /// Serialisable form.
    pub(crate) fn to_parts(&self) -> TemporalParts {
        TemporalParts {
            priors: self.joint.priors.clone(),
            means: self
                .joint
                .means
                .iter()
                .map(|m| m.as_slice().to_vec())
                .collect(),
            covariances: self
                .joint
                .covariances
                .iter()
                .map(|c| {
                    (0..c.nrows())
                        .map(|i| c.row(i).iter().copied().collect())
                        .collect()
                })
                .collect(),
            period_s: self.period_s,
        }
    }

    /// Rebuilds from serialised parts and the HMM they belong to.
    pub(crate) fn from_parts(hmm: &Hmm, parts: &TemporalParts) -> Result<Self> {
        let dz = hmm.continuous_dims().len() + 1;
        let n = hmm.n_states();
        dims_eq("temporal.priors", n, parts.priors.len())?;
        dims_eq("temporal.means", n, parts.means.len())?;
        dims_eq("temporal.covariances", n, parts.covariances.len())?;
        let mut means = Vec::with_capacity(n);
        let mut covs = Vec::with_capacity(n);
        for k in 0..n {
            dims_eq(&format!("temporal.means[{k}]"), dz, parts.means[k].len())?;
            means.push(DVector::from_column_slice(&parts.means[k]));
            dims_eq(
                &format!("temporal.covariances[{k}]"),
                dz,
                parts.covariances[k].len(),
            )?;
            let mut c = DMatrix::zeros(dz, dz);
            for (i, row) in parts.covariances[k].iter().enumerate() {
                dims_eq(&format!("temporal.covariances[{k}][{i}]"), dz, row.len())?;
                for (j, v) in row.iter().enumerate() {
                    c[(i, j)] = *v;
                }
            }
            if cholesky_lower(&c).is_none() {
                return Err(HmmError::NotPositiveDefinite {
                    state: k,
                    context: "temporal covariance".into(),
                });
            }
            covs.push(c);
        }
        Ok(Self {
            joint: Gmm::new(parts.priors.clone(), means, covs)?,
            dim: hmm.dim(),
            cont_dims: hmm.continuous_dims().to_vec(),
            discrete: hmm.discrete().map(|d| (d.dim(), d.probs().clone())),
            trans: hmm.transitions().clone(),
            period_s: parts.period_s,
        })
    }
}

/// Serialised temporal Gaussians (inside a model file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct TemporalParts {
    pub(crate) priors: Vec<f64>,
    pub(crate) means: Vec<Vec<f64>>,
    pub(crate) covariances: Vec<Vec<Vec<f64>>>,
    #[serde(default)]
    pub(crate) period_s: Option<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cycle_times_reset_on_entry() {
        let path = [2, 2, 0, 0, 1, 2, 0, 1, 1, 2, 2, 0];
        let t = cycle_times_s(&path, 0.1, 0, None);
        // entries at 2, 6, 11 -> period = (11 - 2) / 2 * 0.1 = 0.45
        assert!((t[2] - 0.0).abs() < 1e-12);
        assert!((t[5] - 0.3).abs() < 1e-12);
        assert!((t[6]).abs() < 1e-12);
        assert!((t[10] - 0.4).abs() < 1e-12);
        assert!((t[0] - (0.45 - 0.2)).abs() < 1e-12);
    }

    #[test]
    fn gmr_of_a_single_bivariate_gaussian_is_linear_regression() {
        let cov = DMatrix::from_row_slice(2, 2, &[2.0, 0.6, 0.6, 1.0]);
        let gmm = Gmm::new(
            vec![1.0],
            vec![DVector::from_vec(vec![1.0, -1.0])],
            vec![cov],
        )
        .unwrap();
        let g = Gmr::new(&gmm, &[0]).unwrap();
        let p = g.predict(&[3.0]).unwrap();
        assert!((p.mean[0] - (-1.0 + 0.3 * 2.0)).abs() < 1e-14);
        assert!((p.cov_total[(0, 0)] - (1.0 - 0.36 / 2.0)).abs() < 1e-14);
        assert!((p.cov_h2[(0, 0)] - p.cov_total[(0, 0)]).abs() < 1e-14);
    }
}
