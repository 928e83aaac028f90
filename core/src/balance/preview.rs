//! ZMP preview control of the cart-table model (Kajita et al., ICRA 2003; Katayama et al. 1985).
//!
//! Conventions (identical to `shared/oracles/preview_oracle.py`, whose JSON the tests compare):
//! * model: [`super::lipm::CartTable`], jerk input, sample time `dt_s`, per axis;
//! * `N = round(preview_s / dt_s)` preview samples;
//! * a ZMP reference *window* for tick `k` is `w[0] = pref_k, w[1..=N] = pref_{k+1..k+N}`;
//!   a window shorter than `N + 1` is extended by holding its last value (as the oracle holds the
//!   reference beyond its end);
//! * per tick, [`PreviewController::step_axis`] computes `p_k = C x_k`, `e_k = p_k - pref_k`,
//!   the jerk `u_k`, reports `(x_k, p_k, e_k, u_k)` and advances to `x_{k+1} = A x_k + B u_k`.
//!
//! Forms ([`PreviewForm`]):
//! * `Katayama` (integral action, Kajita 2003 eqs. 9-10): augmented state `X = [e; Δx]`,
//!   `K = DARE(Ã, B̃, diag(Q_e, Q_x I₃), R)`, gains `G_i`, `G_x`, `G_d(1..N)` and the law
//!   `u_k = -G_i Σ_{i<=k} e_i - G_x x_k - Σ_j G_d(j) pref_{k+j}`;
//! * `Direct` (LQ tracking with preview, no integral): `P = DARE(A, B, Q_e C'C, R)`,
//!   `u_k = -K x_k + Σ_j f(j) pref_{k+j}`. Stored in the same law with `G_i = 0`, `G_x = K`
//!   and `G_d(j) = -f(j)`.
//!
//! Gains are computed once per parameter set ([`PreviewController::set_params`] recomputes only
//! when a parameter changed, in place and without allocation unless `N` changes); `step` never
//! allocates.

use super::dare::{solve_dare, DareError, DareOptions};
use super::lipm::{CartState, CartTable};
use crate::spatial::Vec2;
use nalgebra::{Matrix3, Matrix4, SMatrix, Vector3, Vector4};

/// Which preview-control formulation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PreviewForm {
    /// Kajita/Katayama, with integral action (the oracle's `--form katayama`).
    #[default]
    Katayama,
    /// LQ tracking with preview, no integral action (the oracle's `--form direct`).
    Direct,
}

/// Parameters of the preview controller. Changing any of them recomputes the gains.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PreviewParams {
    /// Preview horizon (s); `N = round(preview_s / dt_s)`.
    pub preview_s: f64,
    /// Control sample time (s).
    pub dt_s: f64,
    /// CoM height of the cart-table model (m). NAO: about 0.26.
    pub com_height_m: f64,
    /// Gravity (m/s²).
    pub gravity_m_s2: f64,
    /// Weight `Q_e` on the ZMP error (1/m²).
    pub q_e: f64,
    /// Weight `Q_x` on the state increments (Katayama form only).
    pub q_x: f64,
    /// Weight `R` on the jerk (increment) input.
    pub r: f64,
    /// Formulation.
    pub form: PreviewForm,
}

impl Default for PreviewParams {
    fn default() -> Self {
        Self {
            preview_s: 1.2,
            dt_s: 0.01,
            com_height_m: 0.26,
            gravity_m_s2: crate::spatial::GRAVITY_M_S2,
            q_e: 1.0,
            q_x: 0.0,
            r: 1e-6,
            form: PreviewForm::Katayama,
        }
    }
}

impl PreviewParams {
    /// Number of preview samples `N = round(preview_s / dt_s)`.
    pub fn n_preview(&self) -> usize {
        let n = (self.preview_s / self.dt_s).round();
        if n.is_finite() && n >= 0.0 {
            n as usize
        } else {
            0
        }
    }

    /// The cart-table model these parameters describe.
    pub fn model(&self) -> CartTable {
        CartTable::new(self.dt_s, self.com_height_m, self.gravity_m_s2)
    }

    /// Checks ranges.
    ///
    /// # Errors
    /// [`PreviewError::InvalidParameter`] naming the first bad field.
    pub fn validate(&self) -> Result<(), PreviewError> {
        let bad = |name: &'static str, value: f64| PreviewError::InvalidParameter { name, value };
        let positive = [
            ("dt_s", self.dt_s),
            ("preview_s", self.preview_s),
            ("com_height_m", self.com_height_m),
            ("gravity_m_s2", self.gravity_m_s2),
            ("q_e", self.q_e),
            ("r", self.r),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(bad(name, value));
            }
        }
        if !(self.q_x.is_finite() && self.q_x >= 0.0) {
            return Err(bad("q_x", self.q_x));
        }
        if self.n_preview() == 0 || self.n_preview() > 100_000 {
            return Err(bad("preview_s", self.preview_s));
        }
        Ok(())
    }
}

/// Errors of gain computation and stepping.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PreviewError {
    /// A parameter is out of range.
    #[error("preview parameter {name} = {value} is out of range")]
    InvalidParameter {
        /// Field name in [`PreviewParams`].
        name: &'static str,
        /// Offending value.
        value: f64,
    },
    /// The Riccati equation could not be solved.
    #[error("preview gains ({form:?} form): {source}")]
    Dare {
        /// Formulation being solved.
        form: PreviewForm,
        /// Underlying solver error.
        #[source]
        source: DareError,
    },
    /// `R + B'KB` is not positive.
    #[error("preview gains: R + B'KB = {value} is not positive")]
    DegenerateGain {
        /// Its value.
        value: f64,
    },
    /// A ZMP reference window was empty.
    #[error("ZMP reference window for axis {axis:?} is empty")]
    EmptyWindow {
        /// Axis.
        axis: Axis,
    },
    /// The controller produced a non-finite jerk (non-finite reference or state).
    #[error("preview step on axis {axis:?} produced a non-finite jerk")]
    NonFinite {
        /// Axis.
        axis: Axis,
    },
}

/// Horizontal axis of the world frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Axis {
    /// World X (forward).
    X,
    /// World Y (left).
    Y,
}

impl Axis {
    fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
        }
    }
}

/// Riccati solution the gains came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RiccatiSolution {
    /// `K` of the augmented 4-state system (Katayama form).
    Katayama(Matrix4<f64>),
    /// `P` of the 3-state plant (direct form).
    Direct(Matrix3<f64>),
}

/// Preview gains for one parameter set. The law is
/// `u_k = -gi Σ e_i - gx·x_k - Σ_{j=1..N} gd[j-1] pref_{k+j}`.
#[derive(Debug, Clone, PartialEq)]
pub struct PreviewGains {
    /// Parameters these gains were computed for.
    pub params: PreviewParams,
    /// Integral gain `G_i` (0 in the direct form).
    pub gi: f64,
    /// State gain `G_x` (Katayama) or `K` (direct).
    pub gx: [f64; 3],
    /// Preview gains `G_d(1..N)`; in the direct form `-f(1..N)`.
    pub gd: Vec<f64>,
    /// Riccati solution.
    pub riccati: RiccatiSolution,
    /// Doubling steps the DARE took.
    pub dare_iterations: usize,
    /// Relative DARE residual.
    pub dare_residual: f64,
}

impl PreviewGains {
    /// Computes the gains.
    ///
    /// # Errors
    /// [`PreviewError`] for bad parameters or a failed Riccati solve.
    pub fn compute(params: &PreviewParams) -> Result<Self, PreviewError> {
        let mut g = Self {
            params: *params,
            gi: 0.0,
            gx: [0.0; 3],
            gd: Vec::with_capacity(params.n_preview()),
            riccati: RiccatiSolution::Direct(Matrix3::zeros()),
            dare_iterations: 0,
            dare_residual: 0.0,
        };
        g.recompute(params)?;
        Ok(g)
    }

    /// Recomputes in place (no allocation unless `N` grows beyond the current capacity).
    /// On error `self` is left unchanged.
    ///
    /// # Errors
    /// As [`PreviewGains::compute`].
    pub fn recompute(&mut self, params: &PreviewParams) -> Result<(), PreviewError> {
        params.validate()?;
        let n = params.n_preview();
        let model = params.model();
        let (a, b, c) = (model.a(), model.b(), model.c());
        let r = SMatrix::<f64, 1, 1>::new(params.r);
        let opts = DareOptions::default();
        match params.form {
            PreviewForm::Katayama => {
                let ca = c * a;
                let cb = (c * b)[(0, 0)];
                let mut at = Matrix4::<f64>::zeros();
                at[(0, 0)] = 1.0;
                let mut bt = Vector4::<f64>::zeros();
                bt[0] = cb;
                let mut ft = SMatrix::<f64, 4, 3>::zeros();
                for j in 0..3 {
                    at[(0, j + 1)] = ca[j];
                    ft[(0, j)] = ca[j];
                    bt[j + 1] = b[j];
                    for i in 0..3 {
                        at[(i + 1, j + 1)] = a[(i, j)];
                        ft[(i + 1, j)] = a[(i, j)];
                    }
                }
                let qt = Matrix4::from_diagonal(&Vector4::new(
                    params.q_e, params.q_x, params.q_x, params.q_x,
                ));
                let sol =
                    solve_dare(&at, &bt, &qt, &r, &opts).map_err(|source| PreviewError::Dare {
                        form: params.form,
                        source,
                    })?;
                let k = sol.x;
                let btk = bt.transpose() * k;
                let w = params.r + (btk * bt)[(0, 0)];
                if !(w.is_finite() && w > 0.0) {
                    return Err(PreviewError::DegenerateGain { value: w });
                }
                let gi = btk[(0, 0)] / w;
                let gx_row = btk * ft / w;
                let ac = at - bt * (btk * at) / w;
                let act = ac.transpose();
                self.gd.clear();
                self.gd.resize(n, 0.0);
                let mut x = -(act * k.column(0));
                if let Some(first) = self.gd.first_mut() {
                    *first = -gi;
                }
                for g in self.gd.iter_mut().skip(1) {
                    *g = bt.dot(&x) / w;
                    x = act * x;
                }
                self.gi = gi;
                self.gx = [gx_row[0], gx_row[1], gx_row[2]];
                self.riccati = RiccatiSolution::Katayama(k);
                self.dare_iterations = sol.iterations;
                self.dare_residual = sol.residual;
            }
            PreviewForm::Direct => {
                let q = c.transpose() * c * params.q_e;
                let sol =
                    solve_dare(&a, &b, &q, &r, &opts).map_err(|source| PreviewError::Dare {
                        form: params.form,
                        source,
                    })?;
                let p = sol.x;
                let btp = b.transpose() * p;
                let w = params.r + (btp * b)[(0, 0)];
                if !(w.is_finite() && w > 0.0) {
                    return Err(PreviewError::DegenerateGain { value: w });
                }
                let k_row = btp * a / w;
                let ac = a - b * k_row;
                let act = ac.transpose();
                let mut v: Vector3<f64> = c.transpose() * params.q_e;
                self.gd.clear();
                self.gd.resize(n, 0.0);
                for g in self.gd.iter_mut() {
                    *g = -(b.dot(&v) / w);
                    v = act * v;
                }
                self.gi = 0.0;
                self.gx = [k_row[0], k_row[1], k_row[2]];
                self.riccati = RiccatiSolution::Direct(p);
                self.dare_iterations = sol.iterations;
                self.dare_residual = sol.residual;
            }
        }
        self.params = *params;
        Ok(())
    }

    /// Number of preview samples `N`.
    pub fn n_preview(&self) -> usize {
        self.gd.len()
    }

    /// Direct-form preview gains `f(j) = -gd[j-1]` (meaningful for [`PreviewForm::Direct`]).
    pub fn direct_f(&self) -> impl Iterator<Item = f64> + '_ {
        self.gd.iter().map(|g| -g)
    }

    /// `Σ_j gd[j-1] w(j)` over a window given as two slices (a ring buffer's halves), holding
    /// the last available value beyond the end. `w(0)` is the current reference (not used).
    fn preview_term(&self, first: &[f64], second: &[f64]) -> Option<f64> {
        let len = first.len() + second.len();
        let last = *second.last().or(first.last())?;
        let mut acc = 0.0;
        let mut j = 1usize;
        for (g, w) in self
            .gd
            .iter()
            .zip(first.iter().chain(second.iter()).skip(1))
        {
            acc += g * w;
            j += 1;
        }
        if j <= self.gd.len() && len > 0 {
            let tail: f64 = self.gd.iter().skip(j - 1).sum();
            acc += tail * last;
        }
        Some(acc)
    }
}

/// State of one axis: CoM and the running sum of ZMP errors (integral action).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AxisState {
    /// CoM `x_k` (position, velocity, acceleration).
    pub com: CartState,
    /// `Σ_{i<k} e_i` (m).
    pub error_sum_m: f64,
}

/// What one tick of one axis produced (the oracle's trajectory entries for sample `k`).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PreviewSample {
    /// CoM state `x_k` before the update.
    pub com: CartState,
    /// CoM state `x_{k+1}` after the update.
    pub next: CartState,
    /// Model ZMP `p_k = C x_k` (m).
    pub zmp_m: f64,
    /// `e_k = p_k - pref_k` (m).
    pub zmp_error_m: f64,
    /// Jerk `u_k` (m/s³).
    pub jerk_m_s3: f64,
}

/// Preallocated fixed-length ring of future ZMP references (world x, y), length `N + 1`:
/// index 0 is the current tick, index `N` the last previewed sample.
#[derive(Debug, Clone, PartialEq)]
pub struct ZmpRefRing {
    x: Vec<f64>,
    y: Vec<f64>,
    head: usize,
}

impl ZmpRefRing {
    /// A ring of `len >= 1` entries, all `fill`.
    pub fn new(len: usize, fill: Vec2) -> Self {
        let len = len.max(1);
        Self {
            x: vec![fill.x; len],
            y: vec![fill.y; len],
            head: 0,
        }
    }

    /// Number of entries (`N + 1`).
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// Never true (a ring holds at least one entry); provided for API completeness.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    fn slot(&self, k: usize) -> usize {
        (self.head + k) % self.x.len()
    }

    /// Entry `k` (0 = now); `None` beyond the end.
    pub fn get(&self, k: usize) -> Option<Vec2> {
        if k >= self.x.len() {
            return None;
        }
        let s = self.slot(k);
        Some(Vec2::new(self.x[s], self.y[s]))
    }

    /// Sets entry `k`; ignored beyond the end.
    pub fn set(&mut self, k: usize, v: Vec2) {
        if k < self.x.len() {
            let s = self.slot(k);
            self.x[s] = v.x;
            self.y[s] = v.y;
        }
    }

    /// Sets entries `from..` to `v`.
    pub fn fill_from(&mut self, from: usize, v: Vec2) {
        for k in from..self.x.len() {
            self.set(k, v);
        }
    }

    /// Drops entry 0 and appends `newest` as entry `N`.
    pub fn advance(&mut self, newest: Vec2) {
        let s = self.head;
        self.x[s] = newest.x;
        self.y[s] = newest.y;
        self.head = (self.head + 1) % self.x.len();
    }

    /// The window of one axis as two contiguous slices (in order).
    pub fn as_slices(&self, axis: Axis) -> (&[f64], &[f64]) {
        let buf = match axis {
            Axis::X => &self.x,
            Axis::Y => &self.y,
        };
        let (a, b) = buf.split_at(self.head);
        (b, a)
    }
}

/// Two-axis ZMP preview controller with fixed gains per parameter set.
#[derive(Debug, Clone, PartialEq)]
pub struct PreviewController {
    gains: PreviewGains,
    model: CartTable,
    axes: [AxisState; 2],
}

impl PreviewController {
    /// Computes the gains; both axes start at rest at 0.
    ///
    /// # Errors
    /// As [`PreviewGains::compute`].
    pub fn new(params: &PreviewParams) -> Result<Self, PreviewError> {
        let gains = PreviewGains::compute(params)?;
        Ok(Self {
            model: params.model(),
            gains,
            axes: [AxisState::default(); 2],
        })
    }

    /// Current parameters.
    pub fn params(&self) -> &PreviewParams {
        &self.gains.params
    }

    /// Current gains.
    pub fn gains(&self) -> &PreviewGains {
        &self.gains
    }

    /// The cart-table model in use.
    pub fn model(&self) -> &CartTable {
        &self.model
    }

    /// Preview samples `N`; reference windows should hold `N + 1` values.
    pub fn n_preview(&self) -> usize {
        self.gains.n_preview()
    }

    /// Changes parameters; recomputes the gains only if they differ from the current ones.
    /// The CoM state is kept, and the integral state re-derived (bumpless) so that the jerk
    /// of a steady CoM at its own ZMP stays zero. Returns whether gains were recomputed.
    ///
    /// # Errors
    /// As [`PreviewGains::recompute`]; the controller is unchanged on error.
    pub fn set_params(&mut self, params: &PreviewParams) -> Result<bool, PreviewError> {
        if *params == self.gains.params {
            return Ok(false);
        }
        self.gains.recompute(params)?;
        self.model = params.model();
        for axis in [Axis::X, Axis::Y] {
            let s = self.axes[axis.index()].com;
            let p = self.model.zmp_m(&s);
            self.reset_axis_window(axis, s, &[p], &[]);
        }
        Ok(true)
    }

    /// State of an axis (`x_k` of the next tick and the error sum).
    pub fn state(&self, axis: Axis) -> AxisState {
        self.axes[axis.index()]
    }

    /// Sets an axis state verbatim (the oracle's simulations start from zero).
    pub fn set_state(&mut self, axis: Axis, state: AxisState) {
        self.axes[axis.index()] = state;
    }

    /// Bumpless (re)initialisation: sets the CoM of `axis` and chooses the integral state so
    /// that the next [`PreviewController::step_axis`] with `window` yields zero jerk.
    pub fn reset_axis(&mut self, axis: Axis, com: CartState, window: &[f64]) {
        self.reset_axis_window(axis, com, window, &[]);
    }

    fn reset_axis_window(&mut self, axis: Axis, com: CartState, first: &[f64], second: &[f64]) {
        let g = &self.gains;
        let mut error_sum_m = 0.0;
        if g.gi != 0.0 {
            let pref0 = first.first().or(second.first()).copied();
            if let (Some(pref0), Some(preview)) = (pref0, g.preview_term(first, second)) {
                let e = self.model.zmp_m(&com) - pref0;
                let gx = g.gx[0] * com.pos_m + g.gx[1] * com.vel_m_s + g.gx[2] * com.acc_m_s2;
                // 0 = -gi (S + e) - gx·x - preview
                error_sum_m = (-gx - preview) / g.gi - e;
            }
        }
        self.axes[axis.index()] = AxisState { com, error_sum_m };
    }

    /// Bumpless reset of both axes from a ring window (see [`PreviewController::reset_axis`]).
    pub fn reset_from_ring(&mut self, com_x: CartState, com_y: CartState, ring: &ZmpRefRing) {
        let (a, b) = ring.as_slices(Axis::X);
        self.reset_axis_window(Axis::X, com_x, a, b);
        let (a, b) = ring.as_slices(Axis::Y);
        self.reset_axis_window(Axis::Y, com_y, a, b);
    }

    fn step_slices(
        &mut self,
        axis: Axis,
        first: &[f64],
        second: &[f64],
    ) -> Result<PreviewSample, PreviewError> {
        let pref0 = first
            .first()
            .or(second.first())
            .copied()
            .ok_or(PreviewError::EmptyWindow { axis })?;
        let preview = self
            .gains
            .preview_term(first, second)
            .ok_or(PreviewError::EmptyWindow { axis })?;
        let g = &self.gains;
        let st = &mut self.axes[axis.index()];
        let x = st.com;
        let p = self.model.zmp_m(&x);
        let e = p - pref0;
        let gx = g.gx[0] * x.pos_m + g.gx[1] * x.vel_m_s + g.gx[2] * x.acc_m_s2;
        let u = match g.params.form {
            PreviewForm::Katayama => {
                let s = st.error_sum_m + e;
                -g.gi * s - gx - preview
            }
            PreviewForm::Direct => -gx - preview,
        };
        if !u.is_finite() {
            return Err(PreviewError::NonFinite { axis });
        }
        st.error_sum_m += e;
        let next = self.model.step(&x, u);
        st.com = next;
        Ok(PreviewSample {
            com: x,
            next,
            zmp_m: p,
            zmp_error_m: e,
            jerk_m_s3: u,
        })
    }

    /// One tick of one axis with the reference window `w[0] = pref_k, w[1..] = pref_{k+1..}`
    /// (held at its last value beyond its end).
    ///
    /// # Errors
    /// [`PreviewError::EmptyWindow`], [`PreviewError::NonFinite`] (state unchanged then).
    pub fn step_axis(&mut self, axis: Axis, window: &[f64]) -> Result<PreviewSample, PreviewError> {
        self.step_slices(axis, window, &[])
    }

    /// One tick of both axes.
    ///
    /// # Errors
    /// As [`PreviewController::step_axis`].
    pub fn step(
        &mut self,
        window_x: &[f64],
        window_y: &[f64],
    ) -> Result<[PreviewSample; 2], PreviewError> {
        Ok([
            self.step_slices(Axis::X, window_x, &[])?,
            self.step_slices(Axis::Y, window_y, &[])?,
        ])
    }

    /// One tick of both axes reading the window from a ring buffer.
    ///
    /// # Errors
    /// As [`PreviewController::step_axis`].
    pub fn step_ring(&mut self, ring: &ZmpRefRing) -> Result<[PreviewSample; 2], PreviewError> {
        let (a, b) = ring.as_slices(Axis::X);
        let sx = self.step_slices(Axis::X, a, b)?;
        let (a, b) = ring.as_slices(Axis::Y);
        let sy = self.step_slices(Axis::Y, a, b)?;
        Ok([sx, sy])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_gains_match_oracle_gi() {
        // README of the oracles: dt 0.01 / z_c 0.26 / 1.2 s preview gives Gi = 652.6094535679654.
        let g = PreviewGains::compute(&PreviewParams::default()).unwrap();
        assert_eq!(g.n_preview(), 120);
        assert!((g.gi - 652.609_453_567_975_7).abs() < 1e-8, "{}", g.gi);
        assert_eq!(g.gd[0], -g.gi);
    }

    #[test]
    fn window_shorter_than_horizon_is_held() {
        let mut a = PreviewController::new(&PreviewParams::default()).unwrap();
        let mut b = a.clone();
        let n = a.n_preview();
        let mut full = vec![0.0; n + 1];
        full[0] = 0.01;
        for v in full.iter_mut().skip(1) {
            *v = 0.03;
        }
        let sa = a.step_axis(Axis::X, &full).unwrap();
        let sb = b.step_axis(Axis::X, &[0.01, 0.03]).unwrap();
        assert!((sa.jerk_m_s3 - sb.jerk_m_s3).abs() < 1e-9 * sa.jerk_m_s3.abs().max(1.0));
        assert!(b.step_axis(Axis::X, &[]).is_err());
    }

    #[test]
    fn ring_equals_slice_window() {
        let params = PreviewParams::default();
        let mut a = PreviewController::new(&params).unwrap();
        let mut b = a.clone();
        let n = a.n_preview();
        let mut ring = ZmpRefRing::new(n + 1, Vec2::zeros());
        let reference = |k: usize| {
            Vec2::new(
                0.002 * (k as f64 * 0.05).sin(),
                0.05 * ((k / 40) % 2) as f64,
            )
        };
        for k in 0..=n {
            ring.set(k, reference(k));
        }
        for k in 0..300 {
            let wx: Vec<f64> = (0..=n).map(|j| reference(k + j).x).collect();
            let wy: Vec<f64> = (0..=n).map(|j| reference(k + j).y).collect();
            let sa = a.step(&wx, &wy).unwrap();
            let sb = b.step_ring(&ring).unwrap();
            for i in 0..2 {
                assert!((sa[i].jerk_m_s3 - sb[i].jerk_m_s3).abs() < 1e-9);
            }
            ring.advance(reference(k + n + 1));
        }
    }

    #[test]
    fn bumpless_reset_gives_zero_jerk_and_holds_still() {
        let mut c = PreviewController::new(&PreviewParams::default()).unwrap();
        c.reset_axis(Axis::Y, CartState::at_rest(0.04), &[0.04]);
        for _ in 0..50 {
            let s = c.step_axis(Axis::Y, &[0.04]).unwrap();
            assert!(s.jerk_m_s3.abs() < 1e-6, "{}", s.jerk_m_s3);
            assert!((s.com.pos_m - 0.04).abs() < 1e-9);
        }
    }

    #[test]
    fn set_params_recomputes_only_on_change() {
        let mut p = PreviewParams::default();
        let mut c = PreviewController::new(&p).unwrap();
        assert!(!c.set_params(&p).unwrap());
        p.com_height_m = 0.24;
        assert!(c.set_params(&p).unwrap());
        assert_eq!(c.model().com_height_m, 0.24);
        let mut bad = p;
        bad.dt_s = -1.0;
        assert!(matches!(
            c.set_params(&bad),
            Err(PreviewError::InvalidParameter { name: "dt_s", .. })
        ));
        assert_eq!(c.params(), &p);
    }

    #[test]
    fn params_reject_unknown_fields_and_default_missing_ones() {
        let p: PreviewParams = toml::from_str("preview_s = 1.0\nform = \"direct\"").unwrap();
        assert_eq!(p.preview_s, 1.0);
        assert_eq!(p.form, PreviewForm::Direct);
        assert_eq!(p.dt_s, 0.01);
        assert!(toml::from_str::<PreviewParams>("preview = 1.0").is_err());
    }
}
