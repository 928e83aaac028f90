//! The HMM parameter set ([`Hmm`]), transition topologies and initialisation.
//!
//! Conventions: `A[(i, j)] = P(j | i)`, rows sum to 1; one full-covariance Gaussian per state over
//! the *continuous* dimensions of the observation (all dimensions except the optional discrete
//! one, in their original order). Cholesky factors and whitening matrices are cached inside the
//! model and refreshed whenever covariances change, so scoring never refactorises.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::train::SequenceSet;
use super::{HmmError, Result};

/// Tolerance on `sum = 1` for probability vectors given to constructors.
pub const PROBABILITY_SUM_TOLERANCE: f64 = 1e-6;

/// Transition structure of an HMM. Probabilities are per frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Topology {
    /// Cyclic left-to-right: state `k` goes to itself (`self_prob`), to `k+1 mod N`
    /// (`1 - self_prob - skip_prob`) and to `k+2 mod N` (`skip_prob`). Start: uniform (a
    /// demonstration may begin anywhere in the cycle). For gait cycles.
    Periodic {
        /// Probability of staying in a state.
        self_prob: f64,
        /// Probability of skipping one state (0 for a strict chain).
        skip_prob: f64,
    },
    /// Left-to-right (Bakis): like [`Topology::Periodic`] without the wrap-around; the last
    /// state is absorbing. Start: state 0.
    LeftToRight {
        /// Probability of staying in a state.
        self_prob: f64,
        /// Probability of skipping one state.
        skip_prob: f64,
    },
    /// Fully connected: `self_prob` on the diagonal, the rest spread evenly. Start: uniform.
    Ergodic {
        /// Probability of staying in a state.
        self_prob: f64,
    },
}

impl Topology {
    /// Periodic chain whose expected cycle length is `frames_per_cycle` frames: self
    /// probability `1 - N / frames_per_cycle` (expected dwell `frames_per_cycle / N`), no skip.
    /// This is the initialisation of `hmm_oracle.py`.
    pub fn periodic_for_cycle(n_states: usize, frames_per_cycle: f64) -> Result<Topology> {
        if !(frames_per_cycle.is_finite() && frames_per_cycle > n_states as f64) {
            return Err(HmmError::InvalidParameter {
                field: "frames_per_cycle".into(),
                reason: format!(
                    "must exceed the number of states {n_states}, got {frames_per_cycle}"
                ),
            });
        }
        Ok(Topology::Periodic {
            self_prob: 1.0 - n_states as f64 / frames_per_cycle,
            skip_prob: 0.0,
        })
    }

    fn check(&self) -> Result<()> {
        let (s, k) = match *self {
            Topology::Periodic {
                self_prob,
                skip_prob,
            }
            | Topology::LeftToRight {
                self_prob,
                skip_prob,
            } => (self_prob, skip_prob),
            Topology::Ergodic { self_prob } => (self_prob, 0.0),
        };
        let ok = s.is_finite() && k.is_finite() && s >= 0.0 && k >= 0.0 && s + k <= 1.0;
        if ok {
            Ok(())
        } else {
            Err(HmmError::InvalidParameter {
                field: "topology".into(),
                reason: format!("need self_prob, skip_prob >= 0 and sum <= 1, got {s}, {k}"),
            })
        }
    }

    /// The `N x N` transition matrix of this topology.
    pub fn transitions(&self, n_states: usize) -> Result<DMatrix<f64>> {
        self.check()?;
        if n_states == 0 {
            return Err(HmmError::InvalidParameter {
                field: "n_states".into(),
                reason: "must be at least 1".into(),
            });
        }
        let n = n_states;
        let mut a = DMatrix::zeros(n, n);
        match *self {
            Topology::Periodic {
                self_prob,
                skip_prob,
            } => {
                for k in 0..n {
                    a[(k, k)] += self_prob;
                    a[(k, (k + 1) % n)] += 1.0 - self_prob - skip_prob;
                    a[(k, (k + 2) % n)] += skip_prob;
                }
            }
            Topology::LeftToRight {
                self_prob,
                skip_prob,
            } => {
                for k in 0..n {
                    if k + 1 >= n {
                        a[(k, k)] = 1.0;
                        continue;
                    }
                    a[(k, k)] += self_prob;
                    a[(k, k + 1)] += 1.0 - self_prob - skip_prob;
                    a[(k, (k + 2).min(n - 1))] += skip_prob;
                }
            }
            Topology::Ergodic { self_prob } => {
                if n == 1 {
                    a[(0, 0)] = 1.0;
                } else {
                    let off = (1.0 - self_prob) / (n - 1) as f64;
                    a.fill(off);
                    for k in 0..n {
                        a[(k, k)] = self_prob;
                    }
                }
            }
        }
        Ok(a)
    }

    /// Start probabilities of this topology (uniform, or state 0 for left-to-right).
    pub fn start_probs(&self, n_states: usize) -> DVector<f64> {
        match self {
            Topology::LeftToRight { .. } => {
                let mut v = DVector::zeros(n_states);
                if n_states > 0 {
                    v[0] = 1.0;
                }
                v
            }
            _ => DVector::from_element(n_states, 1.0 / n_states.max(1) as f64),
        }
    }
}

/// How frames are assigned to states to initialise means and covariances.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Segmentation {
    /// Frame `t` of every sequence goes to state `floor((t mod F) * N / F)` (`F` =
    /// `frames_per_cycle`), as `hmm_oracle.py`'s `periodic_init`.
    Cyclic {
        /// Frames per cycle `F`.
        frames_per_cycle: usize,
    },
    /// Every sequence is cut into `N` equal parts: frame `t` of `T` goes to `floor(t * N / T)`.
    Linear,
}

/// A discrete (categorical) element of the observation vector, e.g. the stance DS=0/LS=1/RS=2.
///
/// Likelihood choice: the element is an integer category, so a Gaussian on it is a poor
/// model (a state that only ever sees one stance gets zero variance, and the density value then
/// depends on the ridge rather than on the data). Instead each state holds a categorical
/// distribution `P_k(c)`, estimated in the M-step from the responsibilities with an additive
/// pseudo-count `smoothing` per category (`P_k(c) = (n_kc + smoothing) / (n_k + C smoothing)`),
/// so no category ever gets probability exactly zero. The emission is the product of the
/// Gaussian density of the continuous part and `P_k(c)` (independence given the state).
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteEmission {
    dim: usize,
    probs: DMatrix<f64>,
    log_probs: DMatrix<f64>,
    smoothing: f64,
}

impl DiscreteEmission {
    /// `dim`: index of the element in the full observation vector; `probs`: `N x C`
    /// row-stochastic; `smoothing`: pseudo-count (> 0 keeps every category possible).
    pub fn new(dim: usize, probs: DMatrix<f64>, smoothing: f64) -> Result<Self> {
        if !(smoothing.is_finite() && smoothing >= 0.0) {
            return Err(HmmError::InvalidParameter {
                field: "discrete.smoothing".into(),
                reason: format!("must be finite and >= 0, got {smoothing}"),
            });
        }
        if probs.ncols() == 0 {
            return Err(HmmError::InvalidParameter {
                field: "discrete.probs".into(),
                reason: "needs at least one category".into(),
            });
        }
        for k in 0..probs.nrows() {
            let row: Vec<f64> = probs.row(k).iter().copied().collect();
            check_probability_vector(&row, &format!("discrete.probs[{k}]"))?;
        }
        let log_probs = probs.map(f64::ln);
        Ok(Self {
            dim,
            probs,
            log_probs,
            smoothing,
        })
    }

    /// Uniform categorical over `n_categories` for every one of `n_states` states.
    pub fn uniform(
        dim: usize,
        n_states: usize,
        n_categories: usize,
        smoothing: f64,
    ) -> Result<Self> {
        let p = 1.0 / n_categories.max(1) as f64;
        Self::new(
            dim,
            DMatrix::from_element(n_states, n_categories, p),
            smoothing,
        )
    }

    /// Index of the element in the full observation vector.
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// `N x C` category probabilities.
    pub fn probs(&self) -> &DMatrix<f64> {
        &self.probs
    }
    /// Number of categories `C`.
    pub fn n_categories(&self) -> usize {
        self.probs.ncols()
    }
    /// Pseudo-count used by the M-step.
    pub fn smoothing(&self) -> f64 {
        self.smoothing
    }
    /// Most probable category of state `k` (ties: the smallest category).
    pub fn mode(&self, k: usize) -> Option<usize> {
        if k >= self.probs.nrows() {
            return None;
        }
        let mut best = 0;
        for c in 1..self.probs.ncols() {
            if self.probs[(k, c)] > self.probs[(k, best)] {
                best = c;
            }
        }
        Some(best)
    }
    pub(crate) fn log_prob(&self, k: usize, c: usize) -> f64 {
        self.log_probs[(k, c)]
    }
    pub(crate) fn set_probs(&mut self, probs: DMatrix<f64>) {
        self.log_probs = probs.map(f64::ln);
        self.probs = probs;
    }
    /// Category of value `v`, if it is an integer in `0..C` (within 1e-9).
    pub fn category_of(&self, v: f64) -> Option<usize> {
        let r = v.round();
        if (v - r).abs() <= 1e-9 && r >= 0.0 && (r as usize) < self.probs.ncols() {
            Some(r as usize)
        } else {
            None
        }
    }
}

/// Cached factorisations of the Gaussian emissions (rebuilt when covariances change).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct EmissionCache {
    /// `(N * dc) x D`; block `k` (rows `k*dc..`) is `L_k^{-1}` (with `Sigma_k = L_k L_k^T`)
    /// spread over the continuous columns; the discrete column, if any, is zero.
    pub(crate) w_stack: DMatrix<f64>,
    /// `N * dc`; block `k` is `L_k^{-1} mu_k`.
    pub(crate) w_mu: DVector<f64>,
    /// `-0.5 dc ln(2 pi) - sum ln diag(L_k)` per state.
    pub(crate) log_norm: Vec<f64>,
    /// Transition matrix in row-major order (`a_rm[i * N + j] = A[(i, j)]`).
    pub(crate) a_rm: Vec<f64>,
    /// The non-zero transitions `(i, j, A[(i, j)])` by increasing `i`, then `j`: the sparse
    /// matrix of the forward-backward recursions (skipping exact zeros changes no bit of their
    /// sums, and a periodic chain has 2 or 3 non-zeros per row instead of `N`).
    pub(crate) a_nz: Vec<(usize, usize, f64)>,
    /// Row `i` of `a_nz` is `a_nz[a_row[i]..a_row[i + 1]]` (`N + 1` entries).
    pub(crate) a_row: Vec<usize>,
    /// The non-zero transitions `(i, A[(i, j)])` of column `j` by increasing `i` are
    /// `a_csc[a_col[j]..a_col[j + 1]]`.
    pub(crate) a_csc: Vec<(usize, f64)>,
    /// Column starts into `a_csc` (`N + 1` entries).
    pub(crate) a_col: Vec<usize>,
    /// Row blocks of the `L_k^{-1}` for the batch emission GEMM. `L^{-1}` is lower triangular,
    /// so rows `r0..r0+h` only touch the first `width` observation columns: multiplying by
    /// `width`-row slices of the frames skips most zeros (a third of the flops for 3 blocks).
    pub(crate) blocks: Vec<WhiteningBlock>,
}

impl EmissionCache {
    /// The non-zero entries `(i, j, A[(i, j)])` of row `i`.
    pub(crate) fn row_nz(&self, i: usize) -> &[(usize, usize, f64)] {
        match (self.a_row.get(i), self.a_row.get(i + 1)) {
            (Some(&a), Some(&b)) => self.a_nz.get(a..b).unwrap_or(&[]),
            _ => &[],
        }
    }
    /// The non-zero entries `(i, A[(i, j)])` of column `j`.
    pub(crate) fn col_nz(&self, j: usize) -> &[(usize, f64)] {
        match (self.a_col.get(j), self.a_col.get(j + 1)) {
            (Some(&a), Some(&b)) => self.a_csc.get(a..b).unwrap_or(&[]),
            _ => &[],
        }
    }
}

/// Rows of `L^{-1}` per block of the batch emission GEMM (about this many: more blocks skip
/// more of the zeros above the diagonal, fewer make longer GEMMs).
const ROWS_PER_BLOCK: usize = 6;

/// Rows `r0..r0 + h` of every state's whitening `x -> L_k^{-1} (x - mu_k)`, interleaved by
/// state, for frames augmented by a leading 1: row `i N + k` of `w` (`(h N) x (1 + width)`) is
/// `[-(L_k^{-1} mu_k)[r0 + i], row r0 + i of L_k^{-1}]`, so that in a product column the `N`
/// values of one row `i` are contiguous and the squared distances of all states are summed as
/// vectors.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct WhiteningBlock {
    pub(crate) h: usize,
    /// Observation columns used (the rest of the block's rows of `L^{-1}` is zero).
    pub(crate) width: usize,
    pub(crate) w: DMatrix<f64>,
}

/// A Gaussian-emission HMM (see the module documentation for conventions).
#[derive(Debug, Clone, PartialEq)]
pub struct Hmm {
    dim: usize,
    cont_dims: Vec<usize>,
    start: DVector<f64>,
    trans: DMatrix<f64>,
    means: Vec<DVector<f64>>,
    covs: Vec<DMatrix<f64>>,
    discrete: Option<DiscreteEmission>,
    pub(crate) cache: EmissionCache,
}

pub(crate) fn check_probability_vector(p: &[f64], field: &str) -> Result<()> {
    let mut sum = 0.0;
    for (i, &v) in p.iter().enumerate() {
        if !(v.is_finite() && v >= 0.0) {
            return Err(HmmError::InvalidParameter {
                field: format!("{field}[{i}]"),
                reason: format!("probability must be finite and >= 0, got {v}"),
            });
        }
        sum += v;
    }
    if (sum - 1.0).abs() > PROBABILITY_SUM_TOLERANCE {
        return Err(HmmError::InvalidParameter {
            field: field.to_string(),
            reason: format!("probabilities sum to {sum}, not 1"),
        });
    }
    Ok(())
}

/// Lower Cholesky factor of a symmetric positive definite matrix, or `None`.
pub(crate) fn cholesky_lower(s: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let c = nalgebra::linalg::Cholesky::new(s.clone())?;
    let l = c.unpack();
    if l.diagonal().iter().all(|d| d.is_finite() && *d > 0.0) {
        Some(l)
    } else {
        None
    }
}

/// Inverse of a lower-triangular matrix with a positive diagonal (from [`cholesky_lower`]):
/// forward substitution on the columns of the identity, skipping the leading zeros of each
/// column (the same operations, in the same order, as a full triangular solve of `I`, in a
/// sixth of the flops).
fn lower_triangular_inverse(l: &DMatrix<f64>) -> DMatrix<f64> {
    let d = l.nrows();
    let mut x = DMatrix::<f64>::identity(d, d);
    for j in 0..d {
        let mut col = x.column_mut(j);
        for i in j..d {
            let xi = col[i] / l[(i, i)];
            col[i] = xi;
            for r in i + 1..d {
                col[r] -= l[(r, i)] * xi;
            }
        }
    }
    x
}

impl Hmm {
    /// A model over `D = means[k].len()` continuous dimensions.
    ///
    /// Checks sizes, that `start` and every row of `trans` are probability vectors (sum 1
    /// within [`PROBABILITY_SUM_TOLERANCE`]), that covariances are symmetric (relative 1e-9) and
    /// positive definite.
    pub fn new(
        start: DVector<f64>,
        trans: DMatrix<f64>,
        means: Vec<DVector<f64>>,
        covs: Vec<DMatrix<f64>>,
    ) -> Result<Self> {
        let dc = means.first().map(|m| m.len()).unwrap_or(0);
        Self::build(start, trans, means, covs, None, dc)
    }

    /// A model whose observation has `means[k].len() + 1` dimensions, the extra one (at index
    /// `discrete.dim()`) being categorical.
    pub fn new_with_discrete(
        start: DVector<f64>,
        trans: DMatrix<f64>,
        means: Vec<DVector<f64>>,
        covs: Vec<DMatrix<f64>>,
        discrete: DiscreteEmission,
    ) -> Result<Self> {
        let dc = means.first().map(|m| m.len()).unwrap_or(0);
        if discrete.dim() > dc {
            return Err(HmmError::InvalidParameter {
                field: "discrete.dim".into(),
                reason: format!(
                    "index {} outside the observation of {} dims",
                    discrete.dim(),
                    dc + 1
                ),
            });
        }
        Self::build(start, trans, means, covs, Some(discrete), dc + 1)
    }

    fn build(
        start: DVector<f64>,
        trans: DMatrix<f64>,
        means: Vec<DVector<f64>>,
        covs: Vec<DMatrix<f64>>,
        discrete: Option<DiscreteEmission>,
        dim: usize,
    ) -> Result<Self> {
        let n = start.len();
        if n == 0 {
            return Err(HmmError::InvalidParameter {
                field: "start".into(),
                reason: "needs at least one state".into(),
            });
        }
        let dc = means.first().map(|m| m.len()).unwrap_or(0);
        if dc == 0 {
            return Err(HmmError::InvalidParameter {
                field: "means".into(),
                reason: "needs at least one continuous dimension".into(),
            });
        }
        dims_eq("transition matrix rows", n, trans.nrows())?;
        dims_eq("transition matrix columns", n, trans.ncols())?;
        dims_eq("number of means", n, means.len())?;
        dims_eq("number of covariances", n, covs.len())?;
        check_probability_vector(start.as_slice(), "start")?;
        for i in 0..n {
            let row: Vec<f64> = trans.row(i).iter().copied().collect();
            check_probability_vector(&row, &format!("transitions[{i}]"))?;
        }
        for (k, (m, c)) in means.iter().zip(&covs).enumerate() {
            dims_eq(&format!("means[{k}]"), dc, m.len())?;
            dims_eq(&format!("covariances[{k}] rows"), dc, c.nrows())?;
            dims_eq(&format!("covariances[{k}] columns"), dc, c.ncols())?;
            if m.iter().chain(c.iter()).any(|v| !v.is_finite()) {
                return Err(HmmError::InvalidParameter {
                    field: format!("state {k}"),
                    reason: "mean or covariance holds NaN or infinity".into(),
                });
            }
            let scale = c.amax().max(f64::MIN_POSITIVE);
            if (c - c.transpose()).amax() > 1e-9 * scale {
                return Err(HmmError::InvalidParameter {
                    field: format!("covariances[{k}]"),
                    reason: "not symmetric".into(),
                });
            }
        }
        if let Some(d) = &discrete {
            dims_eq("discrete.probs rows", n, d.probs.nrows())?;
        }
        let cont_dims: Vec<usize> = match &discrete {
            Some(d) => (0..dim).filter(|&i| i != d.dim()).collect(),
            None => (0..dim).collect(),
        };
        let mut hmm = Hmm {
            dim,
            cont_dims,
            start,
            trans,
            means,
            covs,
            discrete,
            cache: EmissionCache {
                w_stack: DMatrix::zeros(0, 0),
                w_mu: DVector::zeros(0),
                log_norm: Vec::new(),
                a_rm: Vec::new(),
                a_nz: Vec::new(),
                a_row: Vec::new(),
                a_csc: Vec::new(),
                a_col: Vec::new(),
                blocks: Vec::new(),
            },
        };
        hmm.refresh_cache("construction")?;
        Ok(hmm)
    }

    /// Initialise by assigning frames to states ([`Segmentation`]): means and *biased* (1/n)
    /// covariances of the assigned frames plus `ridge * I`; transitions and start from
    /// `topology`. With `discrete = Some((dim, n_categories, smoothing))` the element `dim` is
    /// categorical and its per-state frequencies (with the pseudo-count) initialise it.
    pub fn from_segmentation(
        data: &SequenceSet,
        n_states: usize,
        topology: Topology,
        segmentation: Segmentation,
        ridge: f64,
        discrete: Option<(usize, usize, f64)>,
    ) -> Result<Self> {
        if data.n_frames() == 0 {
            return Err(HmmError::EmptyData("no frames to initialise from".into()));
        }
        let n = n_states;
        let trans = topology.transitions(n)?;
        let start = topology.start_probs(n);
        let dim = data.dim();
        let cont: Vec<usize> = (0..dim)
            .filter(|&i| discrete.map(|(d, _, _)| d != i).unwrap_or(true))
            .collect();
        let dc = cont.len();
        let mut count = vec![0usize; n];
        let mut sums = vec![DVector::<f64>::zeros(dc); n];
        let mut cats = discrete.map(|(_, c, _)| DMatrix::<f64>::zeros(n, c));
        let mut assign = Vec::with_capacity(data.n_frames());
        for s in 0..data.n_sequences() {
            let len = data.len_of(s);
            for t in 0..len {
                let k = match segmentation {
                    Segmentation::Cyclic { frames_per_cycle } => {
                        let f = frames_per_cycle.max(1);
                        ((t % f) * n) / f
                    }
                    Segmentation::Linear => (t * n) / len.max(1),
                };
                let x = data.frame(s, t);
                count[k] += 1;
                for (i, &d) in cont.iter().enumerate() {
                    sums[k][i] += x[d];
                }
                if let (Some(m), Some((d, nc, _))) = (cats.as_mut(), discrete) {
                    let v = x[d];
                    let r = v.round();
                    if (v - r).abs() > 1e-9 || r < 0.0 || r as usize >= nc {
                        return Err(HmmError::InvalidObservation {
                            sequence: s,
                            frame: t,
                            reason: format!("discrete element {d} = {v} is not a category 0..{nc}"),
                        });
                    }
                    m[(k, r as usize)] += 1.0;
                }
                assign.push(k);
            }
        }
        if let Some(k) = count.iter().position(|&c| c == 0) {
            return Err(HmmError::EmptyData(format!(
                "segmentation leaves state {k} without frames"
            )));
        }
        let means: Vec<DVector<f64>> = sums
            .iter()
            .zip(&count)
            .map(|(s, &c)| s / c as f64)
            .collect();
        let mut covs = vec![DMatrix::<f64>::zeros(dc, dc); n];
        let mut dx = DVector::<f64>::zeros(dc);
        let mut idx = 0;
        for s in 0..data.n_sequences() {
            for t in 0..data.len_of(s) {
                let k = assign[idx];
                idx += 1;
                let x = data.frame(s, t);
                for (i, &d) in cont.iter().enumerate() {
                    dx[i] = x[d] - means[k][i];
                }
                covs[k].ger(1.0, &dx, &dx, 1.0);
            }
        }
        for (c, &cnt) in covs.iter_mut().zip(&count) {
            *c /= cnt as f64;
            for i in 0..dc {
                c[(i, i)] += ridge;
            }
        }
        match (discrete, cats) {
            (Some((d, nc, smoothing)), Some(mut m)) => {
                for k in 0..n {
                    let tot = count[k] as f64 + nc as f64 * smoothing;
                    for c in 0..nc {
                        m[(k, c)] = (m[(k, c)] + smoothing) / tot;
                    }
                }
                let de = DiscreteEmission::new(d, m, smoothing)?;
                Self::new_with_discrete(start, trans, means, covs, de)
            }
            _ => Self::new(start, trans, means, covs),
        }
    }

    /// Recomputes the Cholesky/whitening cache; fails if a covariance is not positive definite.
    pub(crate) fn refresh_cache(&mut self, context: &str) -> Result<()> {
        let n = self.n_states();
        let dc = self.cont_dims.len();
        let mut w_stack = DMatrix::zeros(n * dc, self.dim);
        let mut w_mu = DVector::zeros(n * dc);
        let mut log_norm = Vec::with_capacity(n);
        let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
        for k in 0..n {
            let l = cholesky_lower(&self.covs[k]).ok_or_else(|| HmmError::NotPositiveDefinite {
                state: k,
                context: context.to_string(),
            })?;
            let l_inv = lower_triangular_inverse(&l);
            let wmu = &l_inv * &self.means[k];
            for (j, &d) in self.cont_dims.iter().enumerate() {
                w_stack
                    .view_mut((k * dc, d), (dc, 1))
                    .copy_from(&l_inv.column(j));
            }
            w_mu.rows_mut(k * dc, dc).copy_from(&wmu);
            let log_det_half: f64 = l.diagonal().iter().map(|d| d.ln()).sum();
            log_norm.push(-(dc as f64) * half_log_2pi - log_det_half);
        }
        let n_blocks = dc.div_ceil(ROWS_PER_BLOCK).clamp(1, 8);
        let mut blocks = Vec::with_capacity(n_blocks);
        for b in 0..n_blocks {
            let r0 = b * dc / n_blocks;
            let r1 = (b + 1) * dc / n_blocks;
            let h = r1 - r0;
            let width = self
                .cont_dims
                .get(r1 - 1)
                .map(|c| c + 1)
                .unwrap_or(self.dim);
            // column 0 multiplies the constant 1 of the augmented frames: -L^-1 mu
            let mut w = DMatrix::zeros(n * h, width + 1);
            for k in 0..n {
                for i in 0..h {
                    let r = i * n + k;
                    w[(r, 0)] = -w_mu[k * dc + r0 + i];
                    w.view_mut((r, 1), (1, width))
                        .copy_from(&w_stack.view((k * dc + r0 + i, 0), (1, width)));
                }
            }
            blocks.push(WhiteningBlock { h, width, w });
        }
        let mut a_rm = vec![0.0; n * n];
        let mut a_nz = Vec::new();
        let mut a_row = Vec::with_capacity(n + 1);
        for i in 0..n {
            a_row.push(a_nz.len());
            for j in 0..n {
                let v = self.trans[(i, j)];
                a_rm[i * n + j] = v;
                if v != 0.0 {
                    a_nz.push((i, j, v));
                }
            }
        }
        a_row.push(a_nz.len());
        let mut a_csc = Vec::with_capacity(a_nz.len());
        let mut a_col = Vec::with_capacity(n + 1);
        for j in 0..n {
            a_col.push(a_csc.len());
            for i in 0..n {
                let v = self.trans[(i, j)];
                if v != 0.0 {
                    a_csc.push((i, v));
                }
            }
        }
        a_col.push(a_csc.len());
        self.cache = EmissionCache {
            w_stack,
            w_mu,
            log_norm,
            a_rm,
            a_nz,
            a_row,
            a_csc,
            a_col,
            blocks,
        };
        Ok(())
    }

    /// Number of states `N`.
    pub fn n_states(&self) -> usize {
        self.start.len()
    }
    /// Full observation dimension `D` (continuous dimensions plus the discrete one, if any).
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// Indices of the continuous dimensions in the observation vector (Gaussian part).
    pub fn continuous_dims(&self) -> &[usize] {
        &self.cont_dims
    }
    /// Start probabilities (`N`).
    pub fn start(&self) -> &DVector<f64> {
        &self.start
    }
    /// Transition matrix (`N x N`, `A[(i, j)] = P(j | i)`).
    pub fn transitions(&self) -> &DMatrix<f64> {
        &self.trans
    }
    /// Gaussian means over the continuous dimensions.
    pub fn means(&self) -> &[DVector<f64>] {
        &self.means
    }
    /// Gaussian covariances over the continuous dimensions.
    pub fn covariances(&self) -> &[DMatrix<f64>] {
        &self.covs
    }
    /// The discrete element, if any.
    pub fn discrete(&self) -> Option<&DiscreteEmission> {
        self.discrete.as_ref()
    }

    /// Log emission density of state `k` for the full observation `x` (length [`Hmm::dim`]).
    pub fn log_emission(&self, k: usize, x: &[f64]) -> Result<f64> {
        dims_eq("observation", self.dim, x.len())?;
        if k >= self.n_states() {
            return Err(HmmError::InvalidParameter {
                field: "state".into(),
                reason: format!("{k} >= {}", self.n_states()),
            });
        }
        let dc = self.cont_dims.len();
        let w = self.cache.w_stack.rows(k * dc, dc);
        let mut q = 0.0;
        for i in 0..dc {
            let mut z = -self.cache.w_mu[k * dc + i];
            for (j, xj) in x.iter().enumerate() {
                z += w[(i, j)] * xj;
            }
            q += z * z;
        }
        let mut lp = self.cache.log_norm[k] - 0.5 * q;
        if let Some(d) = &self.discrete {
            let c = d
                .category_of(x[d.dim()])
                .ok_or_else(|| HmmError::InvalidObservation {
                    sequence: 0,
                    frame: 0,
                    reason: format!(
                        "discrete element {} = {} is not a category",
                        d.dim(),
                        x[d.dim()]
                    ),
                })?;
            lp += d.log_prob(k, c);
        }
        Ok(lp)
    }

    /// Replaces all parameters (used by the M-step); refreshes the cache.
    pub(crate) fn set_parameters(
        &mut self,
        start: DVector<f64>,
        trans: DMatrix<f64>,
        means: Vec<DVector<f64>>,
        covs: Vec<DMatrix<f64>>,
        discrete_probs: Option<DMatrix<f64>>,
        context: &str,
    ) -> Result<()> {
        let old = (
            std::mem::replace(&mut self.start, start),
            std::mem::replace(&mut self.trans, trans),
            std::mem::replace(&mut self.means, means),
            std::mem::replace(&mut self.covs, covs),
        );
        if let Err(e) = self.refresh_cache(context) {
            // keep the last valid parameters (and their cache, which was not replaced)
            (self.start, self.trans, self.means, self.covs) = old;
            return Err(e);
        }
        if let (Some(d), Some(p)) = (self.discrete.as_mut(), discrete_probs) {
            d.set_probs(p);
        }
        Ok(())
    }
}

pub(crate) fn dims_eq(what: &str, expected: usize, found: usize) -> Result<()> {
    if expected == found {
        Ok(())
    } else {
        Err(HmmError::DimensionMismatch {
            what: what.to_string(),
            expected,
            found,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topologies_are_row_stochastic_and_keep_structure() {
        for topo in [
            Topology::Periodic {
                self_prob: 0.6,
                skip_prob: 0.1,
            },
            Topology::LeftToRight {
                self_prob: 0.7,
                skip_prob: 0.05,
            },
            Topology::Ergodic { self_prob: 0.5 },
        ] {
            for n in [1, 2, 3, 7] {
                let a = topo.transitions(n).unwrap();
                for i in 0..n {
                    let s: f64 = a.row(i).iter().sum();
                    assert!((s - 1.0).abs() < 1e-12, "{topo:?} n={n} row {i} sums {s}");
                }
                let p = topo.start_probs(n);
                assert!((p.sum() - 1.0).abs() < 1e-12);
            }
        }
        let a = Topology::Periodic {
            self_prob: 0.5,
            skip_prob: 0.0,
        }
        .transitions(4)
        .unwrap();
        assert_eq!(a[(3, 0)], 0.5);
        assert_eq!(a[(0, 2)], 0.0);
        let b = Topology::LeftToRight {
            self_prob: 0.5,
            skip_prob: 0.0,
        }
        .transitions(4)
        .unwrap();
        assert_eq!(b[(3, 3)], 1.0);
        assert_eq!(b[(3, 0)], 0.0);
        assert!(Topology::Ergodic { self_prob: 1.5 }.transitions(3).is_err());
    }

    #[test]
    fn log_emission_matches_closed_form() {
        let cov = DMatrix::from_row_slice(2, 2, &[2.0, 0.5, 0.5, 1.0]);
        let mean = DVector::from_vec(vec![0.3, -0.2]);
        let hmm = Hmm::new(
            DVector::from_vec(vec![1.0]),
            DMatrix::from_element(1, 1, 1.0),
            vec![mean.clone()],
            vec![cov.clone()],
        )
        .unwrap();
        let x = [1.0, 0.5];
        let d = DVector::from_row_slice(&x) - &mean;
        let inv = cov.clone().try_inverse().unwrap();
        let q = (d.transpose() * inv * &d)[(0, 0)];
        let expect = -0.5 * (q + 2.0 * (2.0 * std::f64::consts::PI).ln() + cov.determinant().ln());
        let got = hmm.log_emission(0, &x).unwrap();
        assert!((got - expect).abs() < 1e-13, "{got} vs {expect}");
    }

    #[test]
    fn constructor_rejects_bad_input() {
        let ok_cov = DMatrix::identity(1, 1);
        let r = Hmm::new(
            DVector::from_vec(vec![0.5, 0.6]),
            DMatrix::identity(2, 2),
            vec![DVector::zeros(1); 2],
            vec![ok_cov.clone(); 2],
        );
        assert!(matches!(r, Err(HmmError::InvalidParameter { .. })));
        let r = Hmm::new(
            DVector::from_vec(vec![1.0]),
            DMatrix::identity(1, 1),
            vec![DVector::zeros(1)],
            vec![DMatrix::from_element(1, 1, -1.0)],
        );
        assert!(matches!(
            r,
            Err(HmmError::NotPositiveDefinite { state: 0, .. })
        ));
        let r = Hmm::new(
            DVector::from_vec(vec![1.0]),
            DMatrix::identity(1, 1),
            vec![DVector::zeros(2)],
            vec![ok_cov],
        );
        assert!(matches!(r, Err(HmmError::DimensionMismatch { .. })));
    }
}
