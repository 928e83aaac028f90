//! Inference: emission log-densities, scaled forward-backward, scoring, posteriors, Viterbi,
//! and the allocation-free [`OnlineFilter`] for recognition.
//!
//! Scaling (see the module documentation of [`crate::hmm`]): for frame `t` with predicted state
//! distribution `p_t` (`pi` at `t = 0`, else `alpha_{t-1} A`), `s_t = max_{k: p_t(k) > 0}
//! ln b_t(k)`, `b~_t(k) = exp(ln b_t(k) - s_t)` (0 where `p_t(k) = 0`), `alpha_t = p_t .* b~_t /
//! c_t` with `c_t` making it sum to 1, and `ln P(x_t | x_<t) = ln c_t + s_t`. The backward pass
//! uses the same `b~_t` and `c_t`, so `gamma_t = alpha_t .* beta_t`. Because the largest
//! reachable term is exactly `p_t(k*) > 0`, `c_t` never underflows to zero for finite
//! emissions.

use nalgebra::{DMatrixView, DMatrixViewMut};

use super::model::{dims_eq, Hmm};
use super::train::SequenceSet;
use super::{HmmError, Result};

/// Per-sequence scratch buffers, grown on demand and reused across sequences and iterations.
#[derive(Debug, Default, Clone)]
pub(crate) struct Workspace {
    /// `(h N) x CHUNK` whitened frames of one row block and chunk (see `log_emissions`).
    pub(crate) z: Vec<f64>,
    /// `(D + 1) x CHUNK` frames of one chunk with a leading 1 (see `log_emissions`).
    pub(crate) xa: Vec<f64>,
    /// `N x T` log emission densities.
    pub(crate) logb: Vec<f64>,
    /// `N x T` scaled emissions `b~`.
    pub(crate) bt: Vec<f64>,
    /// `N x T` scaled forward vectors.
    pub(crate) alpha: Vec<f64>,
    /// `N x T` scaled backward vectors.
    pub(crate) beta: Vec<f64>,
    /// `T` scaling factors `c_t`.
    pub(crate) c: Vec<f64>,
    /// Raw transition statistics of one sequence, one per entry of the cache's `a_nz` (see
    /// [`backward`]).
    pub(crate) xi: Vec<f64>,
    /// `N x T` posteriors (frame `t` at `t N..`).
    pub(crate) gamma: Vec<f64>,
    /// `STATS_CHUNK x (P + dc)` frame features of one chunk, one contiguous column per feature
    /// (see `train::estep_sequence`).
    pub(crate) oo: Vec<f64>,
    /// `N` temporary.
    pub(crate) tmp: Vec<f64>,
}

/// Frames per chunk of the emission GEMMs: small enough for a chunk's products (`N dc` values
/// per frame) to stay in the L2 cache, large enough for efficient GEMMs.
const CHUNK: usize = 128;

/// Frames per chunk of the sufficient-statistics GEMM (`train::estep_sequence`), whose
/// features take `dc^2 / 2` values per frame (64 frames of 30 dimensions: 250 kB).
pub(crate) const STATS_CHUNK: usize = 64;

pub(crate) fn ensure(v: &mut Vec<f64>, n: usize) {
    if v.len() < n {
        v.resize(n, 0.0);
    }
}

/// State posteriors of one sequence: `gamma[(k, t)] = P(state k at t | whole sequence)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Posteriors {
    /// `N x T`.
    pub gamma: nalgebra::DMatrix<f64>,
    /// `ln P(sequence)`.
    pub log_likelihood: f64,
}

/// Most likely state sequence of one sequence.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ViterbiPath {
    /// State per frame.
    pub states: Vec<usize>,
    /// `ln P(sequence, states)`.
    pub log_prob: f64,
}

/// Writes `N x T` log emission densities of sequence `x` (`D x T`) into `ws.logb`.
pub(crate) fn log_emissions(
    hmm: &Hmm,
    x: &DMatrixView<'_, f64>,
    seq: usize,
    ws: &mut Workspace,
) -> Result<()> {
    let n = hmm.n_states();
    let dc = hmm.continuous_dims().len();
    let t_len = x.ncols();
    dims_eq("observation dimension", hmm.dim(), x.nrows())?;
    let nh_max = hmm.cache.blocks.iter().map(|b| b.h).max().unwrap_or(dc) * n;
    ensure(&mut ws.z, nh_max * CHUNK.min(t_len));
    ensure(&mut ws.logb, n * t_len);
    let log_norm = &hmm.cache.log_norm;
    for (lb, ln) in ws.logb[..n * t_len]
        .chunks_exact_mut(n)
        .zip(std::iter::repeat(log_norm))
    {
        lb.copy_from_slice(ln);
    }
    // Block r holds rows r0..r0+h of every state's whitening (interleaved by state); its
    // product with the first `1 + width` rows of a chunk of augmented frames `[1; x]` is
    // `(h N) x len`, a column holding for each row i the N states' whitened values
    // contiguously, so the squared distances add up as N-vectors.
    let d = hmm.dim();
    let chunk = CHUNK.min(t_len);
    ensure(&mut ws.xa, (d + 1) * chunk);
    ensure(&mut ws.tmp, n);
    let q = &mut ws.tmp[..n];
    let mut c0 = 0;
    while c0 < t_len {
        let len = chunk.min(t_len - c0);
        for (t, dst) in ws.xa[..(d + 1) * len].chunks_exact_mut(d + 1).enumerate() {
            let (one, rest) = dst.split_at_mut(1);
            one.fill(1.0);
            for (v, &xv) in rest.iter_mut().zip(x.column(c0 + t).as_slice()) {
                *v = xv;
            }
        }
        let xa = DMatrixView::from_slice(&ws.xa[..(d + 1) * len], d + 1, len);
        let lbc = &mut ws.logb[c0 * n..(c0 + len) * n];
        for blk in &hmm.cache.blocks {
            let nh = n * blk.h;
            let zb = &mut ws.z[..nh * len];
            {
                let mut z = DMatrixViewMut::from_slice(zb, nh, len);
                z.gemm(1.0, &blk.w, &xa.rows(0, blk.width + 1), 0.0);
            }
            for (zc, lb) in zb.chunks_exact(nh).zip(lbc.chunks_exact_mut(n)) {
                q.fill(0.0);
                for zi in zc.chunks_exact(n) {
                    for (qk, &zk) in q.iter_mut().zip(zi) {
                        *qk += zk * zk;
                    }
                }
                for (out, &qk) in lb.iter_mut().zip(q.iter()) {
                    *out -= 0.5 * qk;
                }
            }
        }
        c0 += len;
    }
    if let Some(d) = hmm.discrete() {
        for t in 0..t_len {
            let v = x[(d.dim(), t)];
            let c = d
                .category_of(v)
                .ok_or_else(|| HmmError::InvalidObservation {
                    sequence: seq,
                    frame: t,
                    reason: format!(
                        "discrete element {} = {v} is not a category 0..{}",
                        d.dim(),
                        d.n_categories()
                    ),
                })?;
            for k in 0..n {
                ws.logb[t * n + k] += d.log_prob(k, c);
            }
        }
    }
    Ok(())
}

/// Scaled forward pass over `ws.logb`; fills `ws.alpha`, `ws.bt`, `ws.c`; returns `ln P`.
pub(crate) fn forward(hmm: &Hmm, t_len: usize, seq: usize, ws: &mut Workspace) -> Result<f64> {
    let n = hmm.n_states();
    ensure(&mut ws.alpha, n * t_len);
    ensure(&mut ws.bt, n * t_len);
    ensure(&mut ws.c, t_len);
    let mut ll = 0.0;
    for t in 0..t_len {
        let (done, rest) = ws.alpha.split_at_mut(t * n);
        let cur = &mut rest[..n];
        if t == 0 {
            cur.copy_from_slice(hmm.start().as_slice());
        } else {
            let prev = &done[(t - 1) * n..];
            // the same sums, in the same order, as the dense `cur = prev A`
            for (j, cj) in cur.iter_mut().enumerate() {
                let mut sum = 0.0;
                for &(i, aij) in hmm.cache.col_nz(j) {
                    sum += prev.get(i).copied().unwrap_or(0.0) * aij;
                }
                *cj = sum;
            }
        }
        let lb = &ws.logb[t * n..(t + 1) * n];
        // selects rather than branches: which states are reachable is data-dependent
        let mut s = f64::NEG_INFINITY;
        for (p, &l) in cur.iter().zip(lb) {
            s = s.max(if *p > 0.0 { l } else { f64::NEG_INFINITY });
        }
        if s == f64::NEG_INFINITY {
            return Err(HmmError::ZeroLikelihood {
                sequence: seq,
                frame: t,
            });
        }
        let bt = &mut ws.bt[t * n..(t + 1) * n];
        let mut sum = 0.0;
        for ((p, &l), b) in cur.iter_mut().zip(lb).zip(bt.iter_mut()) {
            // exp(x) is exactly 0 below -745.2: skip the call there
            let x = if *p > 0.0 { l - s } else { f64::NEG_INFINITY };
            *b = if x > -746.0 { x.exp() } else { 0.0 };
            *p *= *b;
            sum += *p;
        }
        if !(sum > 0.0 && sum.is_finite()) {
            return Err(HmmError::ZeroLikelihood {
                sequence: seq,
                frame: t,
            });
        }
        let inv = 1.0 / sum;
        cur.iter_mut().for_each(|p| *p *= inv);
        ws.c[t] = sum;
        ll += sum.ln() + s;
    }
    Ok(ll)
}

/// Scaled backward pass; fills `ws.beta` (`N x T`). With `xi`, also accumulates the raw
/// transition statistics `sum_t alpha_t(i) v_t(j)` (`v_t(j) = b~_{t+1}(j) beta_{t+1}(j) /
/// c_{t+1}`) of the non-zero transitions `(i, j)` of the cache's `a_nz` into `ws.xi` (zeroed
/// here); the M-step multiplies them by `A[(i, j)]`.
pub(crate) fn backward(hmm: &Hmm, t_len: usize, ws: &mut Workspace, xi: bool) {
    let n = hmm.n_states();
    let nz = &hmm.cache.a_nz;
    ensure(&mut ws.beta, n * t_len);
    ensure(&mut ws.tmp, n);
    if xi {
        ensure(&mut ws.xi, nz.len());
        ws.xi[..nz.len()].fill(0.0);
    }
    if t_len == 0 {
        return;
    }
    let tm1 = t_len - 1;
    ws.beta[tm1 * n..t_len * n].fill(1.0);
    for t in (0..tm1).rev() {
        let inv = 1.0 / ws.c[t + 1];
        let (now, next) = ws.beta.split_at_mut((t + 1) * n);
        let tmp = &mut ws.tmp[..n];
        for ((v, &b), &be) in tmp
            .iter_mut()
            .zip(&ws.bt[(t + 1) * n..(t + 2) * n])
            .zip(&next[..n])
        {
            *v = b * be * inv;
        }
        // beta_t = A v, the same sums in the same order as the dense product
        let beta_t = &mut now[t * n..];
        for (i, b) in beta_t.iter_mut().enumerate() {
            let mut sum = 0.0;
            for &(_, j, a) in hmm.cache.row_nz(i) {
                sum += a * tmp.get(j).copied().unwrap_or(0.0);
            }
            *b = sum;
        }
        if xi {
            let alpha_t = &ws.alpha[t * n..(t + 1) * n];
            for (x, &(i, j, _)) in ws.xi.iter_mut().zip(nz) {
                if let (Some(a), Some(v)) = (alpha_t.get(i), tmp.get(j)) {
                    *x += a * v;
                }
            }
        }
    }
}

/// Posteriors into `ws.gamma` (`N x T`), each frame normalised to sum 1.
pub(crate) fn posteriors_into(n: usize, t_len: usize, ws: &mut Workspace) {
    ensure(&mut ws.gamma, n * t_len);
    for ((g, a), b) in ws.gamma[..n * t_len]
        .chunks_exact_mut(n)
        .zip(ws.alpha.chunks_exact(n))
        .zip(ws.beta.chunks_exact(n))
    {
        let mut sum = 0.0;
        for ((gk, &ak), &bk) in g.iter_mut().zip(a).zip(b) {
            *gk = ak * bk;
            sum += *gk;
        }
        if sum > 0.0 {
            let inv = 1.0 / sum;
            g.iter_mut().for_each(|v| *v *= inv);
        }
    }
}

impl Hmm {
    /// `ln P(x)` of one sequence (`D x T`, frames as columns).
    pub fn log_likelihood_sequence(&self, x: &DMatrixView<'_, f64>) -> Result<f64> {
        let mut ws = Workspace::default();
        self.score_with(x, 0, &mut ws)
    }

    pub(crate) fn score_with(
        &self,
        x: &DMatrixView<'_, f64>,
        seq: usize,
        ws: &mut Workspace,
    ) -> Result<f64> {
        if x.ncols() == 0 {
            return Ok(0.0);
        }
        log_emissions(self, x, seq, ws)?;
        forward(self, x.ncols(), seq, ws)
    }

    /// `sum_s ln P(sequence s)` (hmmlearn's `score`).
    pub fn log_likelihood(&self, data: &SequenceSet) -> Result<f64> {
        let mut ws = Workspace::default();
        let mut total = 0.0;
        for s in 0..data.n_sequences() {
            total += self.score_with(&data.sequence(s), s, &mut ws)?;
        }
        Ok(total)
    }

    /// State posteriors of every sequence.
    pub fn posteriors(&self, data: &SequenceSet) -> Result<Vec<Posteriors>> {
        let n = self.n_states();
        let mut ws = Workspace::default();
        let mut out = Vec::with_capacity(data.n_sequences());
        for s in 0..data.n_sequences() {
            let x = data.sequence(s);
            let t_len = x.ncols();
            let ll = self.score_with(&x, s, &mut ws)?;
            backward(self, t_len, &mut ws, false);
            posteriors_into(n, t_len, &mut ws);
            let gamma = nalgebra::DMatrix::from_column_slice(n, t_len, &ws.gamma[..n * t_len]);
            out.push(Posteriors {
                gamma,
                log_likelihood: ll,
            });
        }
        Ok(out)
    }

    /// Viterbi path of one sequence (`D x T`). Ties go to the lowest state index (as hmmlearn).
    pub fn viterbi(&self, x: &DMatrixView<'_, f64>) -> Result<ViterbiPath> {
        let mut ws = Workspace::default();
        self.viterbi_with(x, 0, &mut ws)
    }

    /// Viterbi paths of every sequence.
    pub fn viterbi_all(&self, data: &SequenceSet) -> Result<Vec<ViterbiPath>> {
        let mut ws = Workspace::default();
        (0..data.n_sequences())
            .map(|s| self.viterbi_with(&data.sequence(s), s, &mut ws))
            .collect()
    }

    fn viterbi_with(
        &self,
        x: &DMatrixView<'_, f64>,
        seq: usize,
        ws: &mut Workspace,
    ) -> Result<ViterbiPath> {
        let n = self.n_states();
        let t_len = x.ncols();
        if t_len == 0 {
            return Ok(ViterbiPath {
                states: Vec::new(),
                log_prob: 0.0,
            });
        }
        log_emissions(self, x, seq, ws)?;
        let log_a: Vec<f64> = self.cache.a_rm.iter().map(|v| v.ln()).collect();
        let mut delta: Vec<f64> = self
            .start()
            .iter()
            .zip(&ws.logb[..n])
            .map(|(p, l)| p.ln() + l)
            .collect();
        let mut next = vec![0.0; n];
        let mut bp = vec![0u32; n * t_len];
        for t in 1..t_len {
            for j in 0..n {
                let mut best = f64::NEG_INFINITY;
                let mut arg = 0usize;
                for (i, d) in delta.iter().enumerate() {
                    let v = d + log_a[i * n + j];
                    if v > best {
                        best = v;
                        arg = i;
                    }
                }
                next[j] = best + ws.logb[t * n + j];
                bp[t * n + j] = arg as u32;
            }
            std::mem::swap(&mut delta, &mut next);
        }
        let (mut state, log_prob) = argmax(&delta);
        if log_prob == f64::NEG_INFINITY {
            return Err(HmmError::ZeroLikelihood {
                sequence: seq,
                frame: t_len - 1,
            });
        }
        let mut states = vec![0usize; t_len];
        for t in (0..t_len).rev() {
            states[t] = state;
            if t > 0 {
                state = bp[t * n + state] as usize;
            }
        }
        Ok(ViterbiPath { states, log_prob })
    }
}

/// Index and value of the first maximum (`(0, -inf)` for an empty or all `-inf`/NaN slice).
pub(crate) fn argmax(v: &[f64]) -> (usize, f64) {
    let mut best = f64::NEG_INFINITY;
    let mut arg = 0;
    for (i, &x) in v.iter().enumerate() {
        if x > best {
            best = x;
            arg = i;
        }
    }
    (arg, best)
}

/// Incremental (per-frame) HMM filtering for online recognition.
///
/// Per [`OnlineFilter::step`] it costs `O(N^2 + N D^2)` and allocates nothing:
/// * the scaled forward vector `alpha_t = P(state at t | x_1..t)`;
/// * `ln P(x_t | x_1..t-1)`, accumulated into the total and into a **sliding window** of the last
///   `window` frames kept in a ring buffer, so the window log-likelihood
///   `ln P(x_{t-W+1..t} | x_{1..t-W})` is updated by one addition and one subtraction (re-summed
///   exactly once every `window` frames to bound rounding drift). It is the likelihood of the
///   window *given the history*, not of a forward pass restarted at the window start;
/// * online Viterbi: the log-delta vector (renormalised to max 0 each frame) and a ring of the last
///   `history` frames of back-pointers, so the current best state and the best path over the
///   last `history` frames can be read at any frame ([`OnlineFilter::viterbi_backtrack`]).
///
/// The filter copies what it needs from the model (packed inverse Cholesky factors), so it
/// does not borrow the [`Hmm`].
#[derive(Debug, Clone)]
pub struct OnlineFilter {
    n: usize,
    d: usize,
    dc: usize,
    cont_dims: Vec<usize>,
    l_inv_packed: Vec<f64>,
    packed_len: usize,
    mu: Vec<f64>,
    log_norm: Vec<f64>,
    discrete: Option<(usize, usize, Vec<f64>)>,
    start: Vec<f64>,
    a_rm: Vec<f64>,
    log_start: Vec<f64>,
    log_a_rm: Vec<f64>,
    alpha: Vec<f64>,
    pred: Vec<f64>,
    logb: Vec<f64>,
    diff: Vec<f64>,
    frames: u64,
    total_ll: f64,
    last_ll: f64,
    window: usize,
    ring: Vec<f64>,
    ring_head: usize,
    ring_len: usize,
    window_sum: f64,
    since_resum: usize,
    delta: Vec<f64>,
    delta_next: Vec<f64>,
    history: usize,
    bp: Vec<u32>,
    bp_head: usize,
    vit_offset: f64,
}

impl OnlineFilter {
    /// A filter for `hmm` with a log-likelihood window of `window` frames (>= 1) and a Viterbi
    /// back-pointer history of `history` frames (>= 1).
    pub fn new(hmm: &Hmm, window: usize, history: usize) -> Result<Self> {
        if window == 0 || history == 0 {
            return Err(HmmError::InvalidParameter {
                field: "window/history".into(),
                reason: "must be at least 1 frame".into(),
            });
        }
        let n = hmm.n_states();
        let d = hmm.dim();
        let cont_dims = hmm.continuous_dims().to_vec();
        let dc = cont_dims.len();
        let packed_len = dc * (dc + 1) / 2;
        let mut l_inv_packed = vec![0.0; n * packed_len];
        let mut mu = vec![0.0; n * dc];
        for k in 0..n {
            let w = hmm.cache.w_stack.rows(k * dc, dc);
            let mut idx = k * packed_len;
            for i in 0..dc {
                for &cj in cont_dims.iter().take(i + 1) {
                    l_inv_packed[idx] = w[(i, cj)];
                    idx += 1;
                }
            }
            mu[k * dc..(k + 1) * dc].copy_from_slice(hmm.means()[k].as_slice());
        }
        let discrete = hmm.discrete().map(|de| {
            let c = de.n_categories();
            let mut lp = vec![0.0; n * c];
            for k in 0..n {
                for j in 0..c {
                    lp[k * c + j] = de.log_prob(k, j);
                }
            }
            (de.dim(), c, lp)
        });
        let start = hmm.start().as_slice().to_vec();
        let a_rm = hmm.cache.a_rm.clone();
        Ok(Self {
            n,
            d,
            dc,
            cont_dims,
            l_inv_packed,
            packed_len,
            mu,
            log_norm: hmm.cache.log_norm.clone(),
            discrete,
            log_start: start.iter().map(|p| p.ln()).collect(),
            log_a_rm: a_rm.iter().map(|p| p.ln()).collect(),
            start,
            a_rm,
            alpha: vec![0.0; n],
            pred: vec![0.0; n],
            logb: vec![0.0; n],
            diff: vec![0.0; dc],
            frames: 0,
            total_ll: 0.0,
            last_ll: 0.0,
            window,
            ring: vec![0.0; window],
            ring_head: 0,
            ring_len: 0,
            window_sum: 0.0,
            since_resum: 0,
            delta: vec![0.0; n],
            delta_next: vec![0.0; n],
            history,
            bp: vec![0; history * n],
            bp_head: 0,
            vit_offset: 0.0,
        })
    }

    /// Forgets all frames (the next step starts from the start probabilities).
    pub fn reset(&mut self) {
        self.frames = 0;
        self.total_ll = 0.0;
        self.last_ll = 0.0;
        self.ring_head = 0;
        self.ring_len = 0;
        self.window_sum = 0.0;
        self.since_resum = 0;
        self.bp_head = 0;
        self.vit_offset = 0.0;
    }

    /// Log emission densities of all states for `x` into `self.logb`.
    fn emissions(&mut self, x: &[f64]) -> Result<()> {
        let dc = self.dc;
        for k in 0..self.n {
            let mu = &self.mu[k * dc..(k + 1) * dc];
            for ((dst, &ci), m) in self.diff.iter_mut().zip(&self.cont_dims).zip(mu) {
                *dst = x[ci] - m;
            }
            let lp = &self.l_inv_packed[k * self.packed_len..(k + 1) * self.packed_len];
            let mut q = 0.0;
            let mut off = 0;
            for i in 0..dc {
                let row = &lp[off..off + i + 1];
                let z: f64 = row.iter().zip(&self.diff[..=i]).map(|(a, b)| a * b).sum();
                q += z * z;
                off += i + 1;
            }
            self.logb[k] = self.log_norm[k] - 0.5 * q;
        }
        if let Some((dim, c, lp)) = &self.discrete {
            let v = x[*dim];
            let r = v.round();
            if (v - r).abs() > 1e-9 || r < 0.0 || r as usize >= *c {
                return Err(HmmError::InvalidObservation {
                    sequence: 0,
                    frame: self.frames as usize,
                    reason: format!("discrete element {dim} = {v} is not a category 0..{c}"),
                });
            }
            let cat = r as usize;
            for k in 0..self.n {
                self.logb[k] += lp[k * c + cat];
            }
        }
        Ok(())
    }

    /// Adds frame `x` (length [`Hmm::dim`]); returns `ln P(x_t | x_1..t-1)`.
    ///
    /// Errors (the filter is then unchanged): wrong length, non-finite values, an invalid
    /// category, or zero likelihood under every reachable state.
    pub fn step(&mut self, x: &[f64]) -> Result<f64> {
        dims_eq("observation", self.d, x.len())?;
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(HmmError::InvalidObservation {
                sequence: 0,
                frame: self.frames as usize,
                reason: format!("element {i} is not finite"),
            });
        }
        self.emissions(x)?;
        let n = self.n;
        // forward
        if self.frames == 0 {
            self.pred.copy_from_slice(&self.start);
        } else {
            self.pred.fill(0.0);
            for (i, &ai) in self.alpha.iter().enumerate() {
                if ai == 0.0 {
                    continue;
                }
                for (pj, aij) in self.pred.iter_mut().zip(&self.a_rm[i * n..(i + 1) * n]) {
                    *pj += ai * aij;
                }
            }
        }
        let mut s = f64::NEG_INFINITY;
        for (p, &l) in self.pred.iter().zip(&self.logb) {
            if *p > 0.0 && l > s {
                s = l;
            }
        }
        let mut sum = 0.0;
        if s > f64::NEG_INFINITY {
            for (p, &l) in self.pred.iter_mut().zip(&self.logb) {
                *p *= if *p > 0.0 { (l - s).exp() } else { 0.0 };
                sum += *p;
            }
        }
        if !(sum > 0.0 && sum.is_finite()) {
            return Err(HmmError::ZeroLikelihood {
                sequence: 0,
                frame: self.frames as usize,
            });
        }
        let inv = 1.0 / sum;
        for (a, p) in self.alpha.iter_mut().zip(&self.pred) {
            *a = p * inv;
        }
        let inc = sum.ln() + s;
        // window ring
        if self.ring_len == self.window {
            self.window_sum -= self.ring[self.ring_head];
        } else {
            self.ring_len += 1;
        }
        self.ring[self.ring_head] = inc;
        self.window_sum += inc;
        self.ring_head = (self.ring_head + 1) % self.window;
        self.since_resum += 1;
        if self.since_resum >= self.window {
            self.window_sum = self.ring[..self.ring_len].iter().sum();
            self.since_resum = 0;
        }
        // online Viterbi
        let slot = self.bp_head;
        if self.frames == 0 {
            for ((d, ls), l) in self.delta.iter_mut().zip(&self.log_start).zip(&self.logb) {
                *d = ls + l;
            }
            for (j, b) in self.bp[slot * n..(slot + 1) * n].iter_mut().enumerate() {
                *b = j as u32;
            }
        } else {
            for j in 0..n {
                let mut best = f64::NEG_INFINITY;
                let mut arg = 0usize;
                for (i, d) in self.delta.iter().enumerate() {
                    let v = d + self.log_a_rm[i * n + j];
                    if v > best {
                        best = v;
                        arg = i;
                    }
                }
                self.delta_next[j] = best + self.logb[j];
                self.bp[slot * n + j] = arg as u32;
            }
            std::mem::swap(&mut self.delta, &mut self.delta_next);
        }
        let (_, m) = argmax(&self.delta);
        if m > f64::NEG_INFINITY {
            self.delta.iter_mut().for_each(|d| *d -= m);
            self.vit_offset += m;
        }
        self.bp_head = (self.bp_head + 1) % self.history;
        self.frames += 1;
        self.total_ll += inc;
        self.last_ll = inc;
        Ok(inc)
    }

    /// Number of states.
    pub fn n_states(&self) -> usize {
        self.n
    }
    /// Frames seen since construction or [`OnlineFilter::reset`].
    pub fn frames(&self) -> u64 {
        self.frames
    }
    /// Filtered state distribution `P(state at t | x_1..t)` (sums to 1 after the first step).
    pub fn state_distribution(&self) -> &[f64] {
        &self.alpha
    }
    /// Most probable state under the filtered distribution.
    pub fn filtered_state(&self) -> usize {
        argmax(&self.alpha).0
    }
    /// `ln P(x_1..t)`.
    pub fn total_log_likelihood(&self) -> f64 {
        self.total_ll
    }
    /// `ln P(x_t | x_1..t-1)` of the latest frame.
    pub fn last_log_likelihood(&self) -> f64 {
        self.last_ll
    }
    /// Sum of the per-frame log-likelihoods of the last `min(window, frames)` frames.
    pub fn window_log_likelihood(&self) -> f64 {
        self.window_sum
    }
    /// Number of frames currently in the window.
    pub fn window_frames(&self) -> usize {
        self.ring_len
    }
    /// Length of the window, frames (as given to [`OnlineFilter::new`]).
    pub fn window_len(&self) -> usize {
        self.window
    }
    /// End state of the best (Viterbi) path up to the current frame.
    pub fn viterbi_state(&self) -> usize {
        argmax(&self.delta).0
    }
    /// `ln P(x_1..t, best path)`.
    pub fn viterbi_log_prob(&self) -> f64 {
        self.vit_offset
    }
    /// Writes the best path over the last `m = min(out.len(), frames, history)` frames into
    /// `out[..m]` in time order (last entry = current frame); returns `m`. No allocation.
    pub fn viterbi_backtrack(&self, out: &mut [usize]) -> usize {
        let m = out
            .len()
            .min(self.history)
            .min(usize::try_from(self.frames).unwrap_or(usize::MAX));
        if m == 0 {
            return 0;
        }
        let n = self.n;
        let mut state = self.viterbi_state();
        let mut slot = (self.bp_head + self.history - 1) % self.history;
        for r in 0..m {
            out[m - 1 - r] = state;
            state = self.bp[slot * n + state] as usize;
            slot = (slot + self.history - 1) % self.history;
        }
        m
    }
    /// State distribution `steps` frames ahead of the filtered one (`alpha A^steps`), into
    /// `out` (length N); `scratch` must also have length N. No allocation.
    pub fn predict_state_distribution(
        &self,
        steps: usize,
        out: &mut [f64],
        scratch: &mut [f64],
    ) -> Result<()> {
        dims_eq("prediction output", self.n, out.len())?;
        dims_eq("prediction scratch", self.n, scratch.len())?;
        out.copy_from_slice(&self.alpha);
        let n = self.n;
        for _ in 0..steps {
            scratch.fill(0.0);
            for (i, &ai) in out.iter().enumerate() {
                if ai == 0.0 {
                    continue;
                }
                for (sj, aij) in scratch.iter_mut().zip(&self.a_rm[i * n..(i + 1) * n]) {
                    *sj += ai * aij;
                }
            }
            out.copy_from_slice(scratch);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hmm::model::DiscreteEmission;
    use nalgebra::{DMatrix, DVector};

    /// Batch (blocked GEMM) emissions equal the per-frame closed form, also with a discrete
    /// element in the middle of the observation.
    #[test]
    fn blocked_batch_emissions_match_per_frame() {
        let n = 3;
        let dc = 19;
        let mut seed = 1u64;
        let mut rnd = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let means: Vec<DVector<f64>> = (0..n).map(|_| DVector::from_fn(dc, |_, _| rnd())).collect();
        let covs: Vec<DMatrix<f64>> = (0..n)
            .map(|_| {
                let b = DMatrix::from_fn(dc, dc, |_, _| rnd());
                &b * b.transpose() + DMatrix::identity(dc, dc) * 0.1
            })
            .collect();
        let probs = DMatrix::from_row_slice(n, 3, &[0.2, 0.3, 0.5, 0.6, 0.3, 0.1, 0.1, 0.1, 0.8]);
        let de = DiscreteEmission::new(7, probs, 0.0).unwrap();
        let hmm = Hmm::new_with_discrete(
            DVector::from_element(n, 1.0 / 3.0),
            DMatrix::from_element(n, n, 1.0 / 3.0),
            means,
            covs,
            de,
        )
        .unwrap();
        assert!(hmm.cache.blocks.len() > 1);
        let t_len = 11;
        let d = dc + 1;
        let mut data = vec![0.0; d * t_len];
        for (i, v) in data.iter_mut().enumerate() {
            *v = if i % d == 7 {
                ((i / d) % 3) as f64
            } else {
                rnd()
            };
        }
        let x = DMatrixView::from_slice(&data, d, t_len);
        let mut ws = Workspace::default();
        log_emissions(&hmm, &x, 0, &mut ws).unwrap();
        for t in 0..t_len {
            for k in 0..n {
                let e = hmm.log_emission(k, &data[t * d..(t + 1) * d]).unwrap();
                assert!(
                    (ws.logb[t * n + k] - e).abs() < 1e-10 * (1.0 + e.abs()),
                    "{t} {k}"
                );
            }
        }
    }
}
