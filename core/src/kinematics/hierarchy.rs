//! The numeric core of [`super::clik`]: prioritised damped least squares over stacked task
//! rows, solved in task space.
//!
//! Conventions:
//! * Task rows are stored row-major, each padded with zeros to a multiple of 4 entries
//!   (`stride`), and keep the range of 4-entry lanes outside which they are zero (a task
//!   only moves the joints of its chains); products skip the rest.
//! * `W` is the diagonal metric of the solution (squared column scales; zero for locked
//!   and saturated joints). The Gram matrix `A = J W Jᵀ` (rows in priority order) is built
//!   once per solver step; saturating a joint removes its column by a rank-one downdate.
//! * `A = L Lᵀ` (Cholesky, rows in order; a row counts as dependent when its pivot falls
//!   below `(rank_tolerance · |row|)²`, which leaves a zero column in `L`) is the Gram form
//!   of the row-by-row Gram-Schmidt `J W^½ = L Q`: a level's rows projected on the null
//!   space of the levels above are its diagonal block `L'` of `L` (times `Q`), the motion
//!   of the levels above enters its residual as `L_{level, above} y_above`, and the joint
//!   step is `dq = W Jᵀ L⁻ᵀ y`, `y` being the levels' damped solutions in the `Q` basis.
//! * Per level: `λ² = λ_max² (1 - (σ_min/ε)²) · min(1, |r|/r_d)` below ε, 0 above (σ_min of
//!   `L'` by inverse iteration on `L'ᵀL'`), then `(L'ᵀL' + λ² I) y = L'ᵀ r`.
//!
//! Nothing here allocates after [`Hierarchy::set_rows`].

use super::clik::ClikParams;

/// Inverse-iteration steps of the σ_min estimate.
const INVERSE_ITERATIONS: usize = 4;

/// Buffers and the solve of the prioritised task rows.
#[derive(Debug, Clone)]
pub(crate) struct Hierarchy {
    dof: usize,
    /// Entries per joint-space row (`dof` rounded up to a multiple of 4).
    stride: usize,
    /// Rows allocated.
    rows: usize,
    /// Stacked task rows, `rows x stride`.
    j: Vec<f64>,
    /// Task errors (weighted, after the gain), one per row.
    e: Vec<f64>,
    j_norm: Vec<f64>,
    /// Per row: entries `[start, end)` (multiples of 4) outside which it is zero.
    j_span: Vec<(usize, usize)>,
    /// Rows filled by the last [`Hierarchy::finish_rows`].
    used: usize,
    /// `J W Jᵀ` (lower triangle), `rows x rows`.
    gram: Vec<f64>,
    /// Columns still in `gram`.
    gram_cols: Vec<bool>,
    /// Factor `L`, `rows x rows` (lower triangle; the rest is stale).
    chol: Vec<f64>,
    /// `1 / L_ii` of the valid rows.
    inv_diag: Vec<f64>,
    valid: Vec<bool>,
    /// σ_min per level of the last solve (NaN: not estimated).
    level_smin: Vec<f64>,
    r: Vec<f64>,
    y: Vec<f64>,
    u: Vec<f64>,
    col: Vec<f64>,
    /// Metric weights per joint (`stride`).
    w: Vec<f64>,
    acc: Vec<f64>,
    /// The solution (`stride`).
    dq: Vec<f64>,
    // Per-level dense work (at most rows x rows).
    block: Vec<f64>,
    g: Vec<f64>,
    inv: Vec<f64>,
    t: Vec<f64>,
    t2: Vec<f64>,
    rhs: Vec<f64>,
}

impl Hierarchy {
    /// Buffers for `dof` joints and no rows.
    pub(crate) fn new(dof: usize) -> Self {
        let stride = dof.div_ceil(4) * 4;
        Self {
            dof,
            stride,
            rows: 0,
            j: Vec::new(),
            e: Vec::new(),
            j_norm: Vec::new(),
            j_span: Vec::new(),
            used: 0,
            gram: Vec::new(),
            gram_cols: vec![false; dof],
            chol: Vec::new(),
            inv_diag: Vec::new(),
            valid: Vec::new(),
            level_smin: Vec::new(),
            r: Vec::new(),
            y: Vec::new(),
            u: Vec::new(),
            col: Vec::new(),
            w: vec![0.0; stride],
            acc: vec![0.0; stride],
            dq: vec![0.0; stride],
            block: Vec::new(),
            g: Vec::new(),
            inv: Vec::new(),
            t: Vec::new(),
            t2: Vec::new(),
            rhs: Vec::new(),
        }
    }

    /// Allocates for `rows` task rows (set-up time).
    pub(crate) fn set_rows(&mut self, rows: usize) {
        self.rows = rows;
        self.j.resize(rows * self.stride, 0.0);
        self.e.resize(rows, 0.0);
        self.j_norm.resize(rows, 0.0);
        self.j_span.resize(rows, (0, 0));
        self.gram.resize(rows * rows, 0.0);
        self.chol.resize(rows * rows, 0.0);
        self.inv_diag.resize(rows, 0.0);
        self.valid.resize(rows, false);
        self.level_smin.resize(rows, f64::INFINITY);
        self.r.resize(rows, 0.0);
        self.y.resize(rows, 0.0);
        self.u.resize(rows, 0.0);
        self.col.resize(rows, 0.0);
        self.block.resize(rows * rows, 0.0);
        self.g.resize(rows * rows, 0.0);
        self.inv.resize(rows * rows, 0.0);
        self.t.resize(rows, 0.0);
        self.t2.resize(rows, 0.0);
        self.rhs.resize(rows, 0.0);
        self.used = 0;
    }

    /// Row `i` (its `dof` entries; the padding stays zero) and its error, for filling.
    pub(crate) fn row_mut(&mut self, i: usize) -> Option<(&mut [f64], &mut f64)> {
        let s = self.stride;
        let row = self.j.get_mut(i * s..i * s + self.dof)?;
        let e = self.e.get_mut(i)?;
        Some((row, e))
    }

    /// Rows `0..count` are filled: records their norms and spans.
    pub(crate) fn finish_rows(&mut self, count: usize) {
        self.used = count.min(self.rows);
        for ((jr, nr), span) in self
            .j
            .chunks_exact(self.stride.max(1))
            .zip(self.j_norm.iter_mut())
            .zip(self.j_span.iter_mut())
            .take(self.used)
        {
            *nr = dot(jr, jr).sqrt();
            let (lanes, _) = jr.as_chunks::<4>();
            let nonzero = |c: &[f64; 4]| c.iter().any(|x| *x != 0.0);
            *span = match (
                lanes.iter().position(nonzero),
                lanes.iter().rposition(nonzero),
            ) {
                (Some(a), Some(b)) => (4 * a, 4 * (b + 1)),
                _ => (0, 0),
            };
        }
    }

    /// The step of joint `k` from the last [`Hierarchy::solve`].
    pub(crate) fn dq(&self, k: usize) -> Option<f64> {
        self.dq.get(k).copied()
    }

    /// Row `i` restricted to `[lo, hi)`.
    fn row_part(&self, i: usize, lo: usize, hi: usize) -> &[f64] {
        let s = self.stride;
        self.j.get(i * s + lo..i * s + hi).unwrap_or(&[])
    }

    /// `A = J W Jᵀ` over the free joints, `W = col_scale²`.
    pub(crate) fn build_gram(&mut self, free: &[bool], col_scale: &[f64]) {
        let (s, n) = (self.stride, self.rows);
        for (k, c) in self.gram_cols.iter_mut().enumerate() {
            *c = free.get(k).copied().unwrap_or(false);
        }
        set_weights(&mut self.w, free, col_scale);
        for i in 0..self.used {
            let &(a0, a1) = self.j_span.get(i).unwrap_or(&(0, 0));
            if let (Some(ji), Some(acc)) = (self.j.get(i * s..(i + 1) * s), self.acc.get_mut(..s)) {
                for ((o, &x), &w) in acc.iter_mut().zip(ji).zip(&self.w) {
                    *o = x * w;
                }
            }
            let Some(gi) = self.gram.get_mut(i * n..i * n + i + 1) else {
                continue;
            };
            for ((c, gv), &(b0, b1)) in gi.iter_mut().enumerate().zip(&self.j_span) {
                let (lo, hi) = (a0.max(b0), a1.min(b1));
                *gv = match (self.acc.get(lo..hi), self.j.get(c * s + lo..c * s + hi)) {
                    (Some(x), Some(y)) => dot(x, y),
                    _ => 0.0,
                };
            }
        }
    }

    /// Removes from `A` the columns of joints no longer free (rank-one downdates).
    fn drop_gram_columns(&mut self, free: &[bool], col_scale: &[f64]) {
        let (s, n, used) = (self.stride, self.rows, self.used);
        for k in 0..self.dof {
            let Some(in_gram) = self.gram_cols.get_mut(k) else {
                continue;
            };
            if !*in_gram || free.get(k).copied().unwrap_or(false) {
                continue;
            }
            *in_gram = false;
            let sc = col_scale.get(k).copied().unwrap_or(1.0);
            let w = sc * sc;
            for (i, c) in self.col.iter_mut().enumerate().take(used) {
                *c = self.j.get(i * s + k).copied().unwrap_or(0.0);
            }
            for (i, gi) in self.gram.chunks_exact_mut(n.max(1)).enumerate().take(used) {
                let ci = w * self.col.get(i).copied().unwrap_or(0.0);
                if ci == 0.0 {
                    continue;
                }
                if let (Some(g), Some(cv)) = (gi.get_mut(..=i), self.col.get(..=i)) {
                    axpy(g, -ci, cv);
                }
            }
        }
    }

    /// Factors `A = L Lᵀ` into `chol` (right-looking, so that the updates of one column
    /// are independent); a row whose pivot is below `(tol · |row|)²`, or past the rank
    /// `free_count`, is dependent: its column of `L` is zero.
    fn factor(&mut self, rows: usize, free_count: usize, tol: f64) {
        let n = self.rows;
        if n == 0 {
            return;
        }
        // The lower triangle is factored in place; what lies above it is never read.
        self.chol.copy_from_slice(&self.gram);
        let mut rank = 0usize;
        for c in 0..rows {
            let (above, below) = self.chol.split_at_mut((c + 1) * n);
            let Some(pivot) = above.get_mut(c * n + c) else {
                continue;
            };
            let d = *pivot;
            let thr = tol * self.j_norm.get(c).copied().unwrap_or(0.0).max(1e-300);
            let ok = rank < free_count && d > thr * thr && d > 1e-28;
            if let Some(v) = self.valid.get_mut(c) {
                *v = ok;
            }
            let below = below.chunks_exact_mut(n).take(rows - c - 1);
            if !ok {
                *pivot = 0.0;
                for li in below {
                    if let Some(x) = li.get_mut(c) {
                        *x = 0.0;
                    }
                }
                continue;
            }
            rank += 1;
            let lcc = d.sqrt();
            let inv = 1.0 / lcc;
            *pivot = lcc;
            if let Some(x) = self.inv_diag.get_mut(c) {
                *x = inv;
            }
            // Column c below the diagonal, then the trailing update
            // A_ij -= L_ic L_jc for c < j <= i.
            for (li, cv) in below.zip(self.col.iter_mut().skip(c + 1)) {
                let Some(x) = li.get_mut(c) else {
                    continue;
                };
                *x *= inv;
                *cv = *x;
            }
            let (_, below) = self.chol.split_at_mut((c + 1) * n);
            for (i, li) in (c + 1..rows).zip(below.chunks_exact_mut(n)) {
                let lic = li.get(c).copied().unwrap_or(0.0);
                if lic == 0.0 {
                    continue;
                }
                if let (Some(dst), Some(src)) = (li.get_mut(c + 1..=i), self.col.get(c + 1..=i)) {
                    axpy(dst, -lic, src);
                }
            }
        }
    }

    /// Solves the levels (`[start, end)` row ranges, in priority order) with joints
    /// `!free` held at `dq_sat`; the result is read with [`Hierarchy::dq`], the σ_min
    /// with [`Hierarchy::min_singular_value`]. Returns the largest λ.
    pub(crate) fn solve(
        &mut self,
        levels: &[(usize, usize)],
        free: &[bool],
        dq_sat: &[f64],
        col_scale: &[f64],
        p: &ClikParams,
    ) -> f64 {
        self.drop_gram_columns(free, col_scale);
        set_weights(&mut self.w, free, col_scale);
        let n = self.rows;
        let mut free_count = 0usize;
        for (k, d) in self.dq.iter_mut().enumerate() {
            let is_free = free.get(k).copied().unwrap_or(false);
            free_count += usize::from(is_free && k < self.dof);
            *d = if is_free {
                0.0
            } else {
                dq_sat.get(k).copied().unwrap_or(0.0)
            };
        }
        let rows = levels.last().map_or(0, |x| x.1).min(self.used);
        self.factor(rows, free_count, p.rank_tolerance);
        // Residuals after the saturated joints' motion.
        for i in 0..rows {
            let &(lo, hi) = self.j_span.get(i).unwrap_or(&(0, 0));
            let jd = dot(self.row_part(i, lo, hi), self.dq.get(lo..hi).unwrap_or(&[]));
            if let (Some(ri), Some(&ei)) = (self.r.get_mut(i), self.e.get(i)) {
                *ri = ei - jd;
            }
        }
        self.y.iter_mut().for_each(|x| *x = 0.0);
        self.level_smin.iter_mut().for_each(|x| *x = f64::INFINITY);
        let mut lam_all = 0.0f64;
        for (li, &(a, b)) in levels.iter().enumerate() {
            if b > rows || a >= b {
                continue;
            }
            let m = b - a;
            // Level residuals: what the levels above already do is removed.
            let mut r2 = 0.0;
            for (li, ri) in self
                .chol
                .chunks_exact(n)
                .skip(a)
                .zip(self.r.iter_mut().skip(a))
                .take(m)
            {
                if let (Some(lh), Some(ya)) = (li.get(..a), self.y.get(..a)) {
                    *ri -= dot(lh, ya);
                }
                r2 += *ri * *ri;
            }
            let Some(rc) = self.level_block(a, b) else {
                if let Some(x) = self.level_smin.get_mut(li) {
                    *x = f64::INFINITY;
                }
                continue;
            };
            let inv_diag = if rc == m {
                self.inv_diag.get(a..b)
            } else {
                None
            };
            let level = LevelWork {
                blk: self.block.get(..m * rc).unwrap_or(&[]),
                m,
                rc,
                inv_diag,
                g: &mut self.g,
                inv: &mut self.inv,
                t: &mut self.t,
                t2: &mut self.t2,
                rhs: &mut self.rhs,
            };
            let (smin, lam2) = level.solve(self.r.get(a..b).unwrap_or(&[]), r2, p);
            if let Some(x) = self.level_smin.get_mut(li) {
                *x = smin.unwrap_or(f64::NAN);
            }
            lam_all = lam_all.max(lam2.sqrt());
            if let (Some(ya), Some(valid)) = (self.y.get_mut(a..b), self.valid.get(a..b)) {
                for ((yc, _), &v) in ya.iter_mut().zip(valid).filter(|(_, v)| **v).zip(&self.rhs) {
                    *yc = v;
                }
            }
        }
        // u = L⁻ᵀ y over the valid rows (by rows of L, last first).
        self.u.copy_from_slice(&self.y);
        for i in (0..rows).rev() {
            let ok = self.valid.get(i).copied().unwrap_or(false);
            let (Some(li), Some((ui, uh))) = (
                self.chol.get(i * n..i * n + i),
                self.u.get_mut(..=i).and_then(|x| x.split_last_mut()),
            ) else {
                continue;
            };
            if !ok {
                *ui = 0.0;
                continue;
            }
            *ui *= self.inv_diag.get(i).copied().unwrap_or(0.0);
            axpy(uh, -*ui, li);
        }
        // dq += W Jᵀ u.
        self.acc.iter_mut().for_each(|x| *x = 0.0);
        let s = self.stride;
        for (i, (&ui, &(lo, hi))) in self.u.iter().zip(&self.j_span).enumerate().take(rows) {
            if ui == 0.0 {
                continue;
            }
            if let (Some(dst), Some(src)) =
                (self.acc.get_mut(lo..hi), self.j.get(i * s + lo..i * s + hi))
            {
                axpy(dst, ui, src);
            }
        }
        for ((d, &x), &w) in self.dq.iter_mut().zip(&self.acc).zip(&self.w) {
            *d += w * x;
        }
        lam_all
    }

    /// The level's block `L'` (valid columns only, `m x rc` row-major) into `block`;
    /// `None` if no row of the level is independent.
    fn level_block(&mut self, a: usize, b: usize) -> Option<usize> {
        let n = self.rows;
        let valid = self.valid.get(a..b)?;
        let m = b - a;
        let rc = valid.iter().filter(|x| **x).count();
        if rc == 0 {
            return None;
        }
        let blk = self.block.get_mut(..m * rc)?;
        for (i, (brow, li)) in blk
            .chunks_exact_mut(rc)
            .zip(self.chol.chunks_exact(n).skip(a))
            .enumerate()
        {
            let lv = li.get(a..=a + i).unwrap_or(&[]);
            brow.iter_mut().for_each(|x| *x = 0.0);
            for (x, (&l, _)) in brow
                .iter_mut()
                .zip(lv.iter().zip(valid).filter(|(_, v)| **v))
            {
                *x = l;
            }
        }
        Some(rc)
    }

    /// Smallest σ_min over the levels of the last [`Hierarchy::solve`] (estimating those
    /// that it could skip because a bound showed them far from singular; infinite with
    /// no independent row).
    pub(crate) fn min_singular_value(&mut self, levels: &[(usize, usize)]) -> f64 {
        let rows = levels.last().map_or(0, |x| x.1).min(self.used);
        let mut smin_all = f64::INFINITY;
        for (li, &(a, b)) in levels.iter().enumerate() {
            let known = self.level_smin.get(li).copied().unwrap_or(f64::INFINITY);
            if !known.is_nan() {
                smin_all = smin_all.min(known);
                continue;
            }
            if b > rows || a >= b {
                continue;
            }
            let Some(rc) = self.level_block(a, b) else {
                continue;
            };
            let m = b - a;
            let inv_diag = if rc == m {
                self.inv_diag.get(a..b)
            } else {
                None
            };
            let level = LevelWork {
                blk: self.block.get(..m * rc).unwrap_or(&[]),
                m,
                rc,
                inv_diag,
                g: &mut self.g,
                inv: &mut self.inv,
                t: &mut self.t,
                t2: &mut self.t2,
                rhs: &mut self.rhs,
            };
            smin_all = smin_all.min(level.estimate());
        }
        smin_all
    }
}

/// One level's block and dense work (borrowed from [`Hierarchy`]): block `L'` (`m x rc`,
/// row-major). With no dependent row (`rc == m`) `L'` is square lower-triangular and
/// `inv_diag` holds `1 / L'_ii`.
struct LevelWork<'a> {
    blk: &'a [f64],
    m: usize,
    rc: usize,
    inv_diag: Option<&'a [f64]>,
    g: &'a mut [f64],
    inv: &'a mut [f64],
    t: &'a mut [f64],
    t2: &'a mut [f64],
    rhs: &'a mut [f64],
}

impl<'a> LevelWork<'a> {
    fn square(&self) -> Option<&'a [f64]> {
        if self.rc == self.m {
            self.inv_diag
        } else {
            None
        }
    }

    /// Square case: `rhs = L'⁻¹ r` (from `inv`).
    fn apply_inverse(&mut self, r: &[f64]) {
        let m = self.m;
        let inv = self.inv.get(..m * m).unwrap_or(&[]);
        for (x, ri) in self.rhs.iter_mut().zip(inv.chunks_exact(m.max(1))) {
            *x = dot(ri, r);
        }
    }

    /// Square case: `inv = L'⁻¹` by rows (row i combines rows < i).
    fn invert(&mut self, inv_diag: &[f64]) {
        let m = self.m;
        for i in 0..m {
            let (done, rest) = self.inv.split_at_mut(i * m);
            let Some(ri) = rest.get_mut(..m) else {
                break;
            };
            ri.iter_mut().for_each(|x| *x = 0.0);
            let li = self.blk.get(i * m..i * m + i).unwrap_or(&[]);
            for (&lik, rk) in li.iter().zip(done.chunks_exact(m)) {
                axpy(ri, lik, rk);
            }
            let d = inv_diag.get(i).copied().unwrap_or(0.0);
            ri.iter_mut().for_each(|x| *x *= -d);
            if let Some(x) = ri.get_mut(i) {
                *x = d;
            }
        }
    }

    /// σ_min(L') by inverse iteration on `L'ᵀL'`; the square case expects `inv = L'⁻¹`,
    /// the general one factors `G = L'ᵀL'` (plus a tiny ridge) into `inv` (and leaves
    /// `G` in `g`, `L'ᵀ r` is not touched).
    fn inverse_iteration(&mut self, square: bool) -> f64 {
        let (m, rc) = (self.m, self.rc);
        let (Some(inv), Some(t), Some(t2)) = (
            self.inv.get_mut(..rc * rc),
            self.t.get_mut(..rc),
            self.t2.get_mut(..rc),
        ) else {
            return 0.0;
        };
        let start = 1.0 / (rc as f64).sqrt();
        for (i, x) in t.iter_mut().enumerate() {
            *x = start * (1.0 + 0.1 * i as f64);
        }
        if !square {
            let Some(g) = self.g.get_mut(..rc * rc) else {
                return 0.0;
            };
            gram_of_block(self.blk, m, rc, g);
            inv.copy_from_slice(g);
            let scale = (0..rc)
                .map(|i| inv.get(i * rc + i).copied().unwrap_or(0.0))
                .fold(0.0, f64::max);
            for i in 0..rc {
                if let Some(x) = inv.get_mut(i * rc + i) {
                    *x += 1e-14 * scale.max(1e-300);
                }
            }
            if !cholesky_in_place(inv, rc, t2) {
                return 0.0;
            }
        }
        let mut lam_min = f64::INFINITY;
        for _ in 0..INVERSE_ITERATIONS {
            let nt = dot(t, t).sqrt();
            t.iter_mut().for_each(|x| *x /= nt);
            if square {
                // t ← L'⁻¹ L'⁻ᵀ t.
                t2.iter_mut().for_each(|x| *x = 0.0);
                for (&ti, ri) in t.iter().zip(inv.chunks_exact(m)) {
                    axpy(t2, ti, ri);
                }
                for (ti, ri) in t.iter_mut().zip(inv.chunks_exact(m)) {
                    *ti = dot(ri, t2);
                }
            } else {
                solve_with_factor(inv, rc, t2, t);
            }
            let nz = dot(t, t).sqrt();
            lam_min = if nz > 0.0 { 1.0 / nz } else { 0.0 };
        }
        lam_min.max(0.0).sqrt()
    }

    /// The σ_min estimate alone.
    fn estimate(mut self) -> f64 {
        match self.square() {
            Some(d) => {
                self.invert(d);
                self.inverse_iteration(true)
            }
            None => self.inverse_iteration(false),
        }
    }

    /// Damped least squares of the level with residual `r` (`|r|² = r2`); the solution
    /// `y'` (`rc`) is left in `rhs`. Returns (σ_min(L') if it was estimated, λ²). The
    /// estimate is skipped when `1 / |L'⁻¹|_F <= σ_min` shows no damping is needed.
    fn solve(mut self, r: &[f64], r2: f64, p: &ClikParams) -> (Option<f64>, f64) {
        let (m, rc) = (self.m, self.rc);
        let lam2_of = |smin: f64| {
            let eps = p.singular_threshold;
            if smin < eps {
                let residual_factor = (r2.sqrt() / p.damping_residual_scale).min(1.0);
                p.damping_max
                    * p.damping_max
                    * (1.0 - (smin / eps) * (smin / eps))
                    * residual_factor
            } else {
                0.0
            }
        };
        let smin = match self.square() {
            Some(d) => {
                self.invert(d);
                let inv = self.inv.get(..m * m).unwrap_or(&[]);
                let bound = 1.0 / dot(inv, inv).sqrt();
                if bound >= p.singular_threshold {
                    // No damping: y' = L'⁻¹ r.
                    self.apply_inverse(r);
                    return (None, 0.0);
                }
                let smin = self.inverse_iteration(true);
                if lam2_of(smin) == 0.0 {
                    self.apply_inverse(r);
                    return (Some(smin), 0.0);
                }
                let Some(g) = self.g.get_mut(..rc * rc) else {
                    return (Some(smin), 0.0);
                };
                gram_of_block(self.blk, m, rc, g);
                smin
            }
            None => self.inverse_iteration(false),
        };
        let lam2 = lam2_of(smin);
        let (Some(g), Some(rhs), Some(t2)) = (
            self.g.get_mut(..rc * rc),
            self.rhs.get_mut(..rc),
            self.t2.get_mut(..rc),
        ) else {
            return (Some(smin), lam2);
        };
        block_t_times(self.blk, m, rc, r, rhs);
        damped_solve(g, rc, lam2, rhs, t2);
        (Some(smin), lam2)
    }
}

/// `G = L'ᵀ L'` for the block `L'` (`m x rc`).
fn gram_of_block(blk: &[f64], m: usize, rc: usize, g: &mut [f64]) {
    g.iter_mut().for_each(|x| *x = 0.0);
    for brow in blk.chunks_exact(rc).take(m) {
        for (&bc, grow) in brow.iter().zip(g.chunks_exact_mut(rc)) {
            if bc != 0.0 {
                axpy(grow, bc, brow);
            }
        }
    }
}

/// `out = L'ᵀ r` for the block `L'` (`m x rc`).
fn block_t_times(blk: &[f64], m: usize, rc: usize, r: &[f64], out: &mut [f64]) {
    out.iter_mut().for_each(|x| *x = 0.0);
    for (brow, &ri) in blk.chunks_exact(rc).zip(r).take(m) {
        axpy(out, ri, brow);
    }
}

/// Solves `(G + λ² I) y = rhs` in place (`G` is overwritten by its factor; `inv_diag` is
/// work of length `n`); `y = 0` if the factorisation fails.
fn damped_solve(g: &mut [f64], n: usize, lam2: f64, rhs: &mut [f64], inv_diag: &mut [f64]) {
    for i in 0..n {
        if let Some(x) = g.get_mut(i * n + i) {
            *x += lam2 + 1e-300;
        }
    }
    if cholesky_in_place(g, n, inv_diag) {
        solve_with_factor(g, n, inv_diag, rhs);
    } else {
        rhs.iter_mut().for_each(|x| *x = 0.0);
    }
}

/// Metric weights: `col_scale²` for free joints, 0 otherwise (and in the padding).
fn set_weights(w: &mut [f64], free: &[bool], col_scale: &[f64]) {
    for (k, x) in w.iter_mut().enumerate() {
        let sc = col_scale.get(k).copied().unwrap_or(1.0);
        *x = if free.get(k).copied().unwrap_or(false) {
            sc * sc
        } else {
            0.0
        };
    }
}

/// `a · b` with four partial sums (vectorises on whole 4-lanes; a tail is added last).
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let (ac, at) = a.as_chunks::<4>();
    let (bc, bt) = b.as_chunks::<4>();
    let mut s = [0.0f64; 4];
    for (x, y) in ac.iter().zip(bc) {
        s[0] += x[0] * y[0];
        s[1] += x[1] * y[1];
        s[2] += x[2] * y[2];
        s[3] += x[3] * y[3];
    }
    let tail: f64 = at.iter().zip(bt).map(|(x, y)| x * y).sum();
    (s[0] + s[2]) + (s[1] + s[3]) + tail
}

/// `y += a x`.
#[inline]
fn axpy(y: &mut [f64], a: f64, x: &[f64]) {
    for (yi, &xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

/// In-place Cholesky `A = C Cᵀ` of a row-major `n x n` symmetric matrix (lower triangle
/// read and written), `inv_diag = 1 / C_ii`. False if not positive definite.
fn cholesky_in_place(a: &mut [f64], n: usize, inv_diag: &mut [f64]) -> bool {
    for j in 0..n {
        let (top, rest) = a.split_at_mut(j * n);
        let Some(rj) = rest.get_mut(..n) else {
            return false;
        };
        for ((k, rk), &dk) in top.chunks_exact(n).enumerate().zip(inv_diag.iter()) {
            let (Some((x, rjh)), Some(rkh)) = (
                rj.get_mut(..=k).and_then(|v| v.split_last_mut()),
                rk.get(..k),
            ) else {
                return false;
            };
            *x = (*x - dot(rjh, rkh)) * dk;
        }
        let Some((rjj, rjh)) = rj.get_mut(..=j).and_then(|x| x.split_last_mut()) else {
            return false;
        };
        let d = *rjj - dot(rjh, rjh);
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        *rjj = d.sqrt();
        if let Some(x) = inv_diag.get_mut(j) {
            *x = 1.0 / *rjj;
        }
    }
    true
}

/// Forward then backward substitution with `C` (row-major lower) and `1 / C_ii`.
fn solve_with_factor(c: &[f64], n: usize, inv_diag: &[f64], b: &mut [f64]) {
    for (i, (ci, &d)) in c.chunks_exact(n).zip(inv_diag).enumerate().take(n) {
        let Some((x, bh)) = b.get_mut(..=i).and_then(|v| v.split_last_mut()) else {
            return;
        };
        let s = ci.get(..i).map_or(0.0, |h| dot(h, bh));
        *x = (*x - s) * d;
    }
    // Cᵀ x = b by rows of C, last first.
    for i in (0..n).rev() {
        let d = inv_diag.get(i).copied().unwrap_or(0.0);
        let (Some(ci), Some((x, bh))) = (
            c.get(i * n..i * n + i),
            b.get_mut(..=i).and_then(|v| v.split_last_mut()),
        ) else {
            return;
        };
        *x *= d;
        axpy(bh, -*x, ci);
    }
}
