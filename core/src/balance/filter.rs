//! Discrete low-pass filters for sensor signals (FSR centre of pressure), cut-off in Hz.
//!
//! Both kinds are discretised with the bilinear (Tustin) transform with frequency pre-warping
//! (`K = tan(π f_c dt)`), so the gain at the cut-off is exactly -3 dB and the DC gain is 1:
//! * `FirstOrder`: `H(s) = ω_c / (s + ω_c)`;
//! * `Butterworth2`: `H(s) = ω_c² / (s² + √2 ω_c s + ω_c²)`.
//!
//! The first sample initialises the filter state to steady state at that value (no start-up
//! transient). Filtering is allocation-free.

use crate::spatial::Vec2;

/// Filter kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FilterKind {
    /// Pass-through.
    None,
    /// First-order low-pass.
    FirstOrder,
    /// Second-order Butterworth low-pass.
    #[default]
    Butterworth2,
}

/// Low-pass filter parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FilterParams {
    /// Kind.
    pub kind: FilterKind,
    /// Cut-off frequency (Hz); must be below the Nyquist frequency `0.5 / dt_s`.
    pub cutoff_hz: f64,
}

impl Default for FilterParams {
    fn default() -> Self {
        Self {
            kind: FilterKind::Butterworth2,
            cutoff_hz: 10.0,
        }
    }
}

/// Filter construction errors.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FilterError {
    /// Cut-off not in (0, Nyquist).
    #[error("filter cut-off {cutoff_hz} Hz must lie in (0, {nyquist_hz}) Hz for dt {dt_s} s")]
    BadCutoff {
        /// Requested cut-off.
        cutoff_hz: f64,
        /// Nyquist frequency.
        nyquist_hz: f64,
        /// Sample time.
        dt_s: f64,
    },
    /// Sample time not positive and finite.
    #[error("filter sample time {dt_s} s must be positive")]
    BadSampleTime {
        /// Sample time.
        dt_s: f64,
    },
}

/// Scalar biquad low-pass `y_k = b0 x_k + b1 x_{k-1} + b2 x_{k-2} - a1 y_{k-1} - a2 y_{k-2}`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowPass {
    params: FilterParams,
    b: [f64; 3],
    a: [f64; 2],
    x1: f64,
    x2: f64,
    y1: f64,
    y2: f64,
    primed: bool,
}

impl LowPass {
    /// Designs the filter for sample time `dt_s`.
    ///
    /// # Errors
    /// [`FilterError`] for a bad sample time or cut-off.
    pub fn new(params: &FilterParams, dt_s: f64) -> Result<Self, FilterError> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(FilterError::BadSampleTime { dt_s });
        }
        let nyquist_hz = 0.5 / dt_s;
        let (b, a) = match params.kind {
            FilterKind::None => ([1.0, 0.0, 0.0], [0.0, 0.0]),
            kind => {
                let fc = params.cutoff_hz;
                if !(fc.is_finite() && fc > 0.0 && fc < nyquist_hz) {
                    return Err(FilterError::BadCutoff {
                        cutoff_hz: fc,
                        nyquist_hz,
                        dt_s,
                    });
                }
                let k = (std::f64::consts::PI * fc * dt_s).tan();
                if kind == FilterKind::FirstOrder {
                    let n = 1.0 / (1.0 + k);
                    ([k * n, k * n, 0.0], [(k - 1.0) * n, 0.0])
                } else {
                    let s2 = std::f64::consts::SQRT_2;
                    let n = 1.0 / (1.0 + s2 * k + k * k);
                    let b0 = k * k * n;
                    (
                        [b0, 2.0 * b0, b0],
                        [2.0 * (k * k - 1.0) * n, (1.0 - s2 * k + k * k) * n],
                    )
                }
            }
        };
        Ok(Self {
            params: *params,
            b,
            a,
            x1: 0.0,
            x2: 0.0,
            y1: 0.0,
            y2: 0.0,
            primed: false,
        })
    }

    /// Parameters it was designed with.
    pub fn params(&self) -> &FilterParams {
        &self.params
    }

    /// Sets the state to steady state at `value`.
    pub fn reset(&mut self, value: f64) {
        self.x1 = value;
        self.x2 = value;
        self.y1 = value;
        self.y2 = value;
        self.primed = true;
    }

    /// Forgets the state; the next sample re-initialises it.
    pub fn clear(&mut self) {
        self.primed = false;
    }

    /// Filters one sample.
    pub fn filter(&mut self, x: f64) -> f64 {
        if !self.primed {
            self.reset(x);
        }
        let y = self.b[0] * x + self.b[1] * self.x1 + self.b[2] * self.x2
            - self.a[0] * self.y1
            - self.a[1] * self.y2;
        self.x2 = self.x1;
        self.x1 = x;
        self.y2 = self.y1;
        self.y1 = y;
        y
    }

    /// Complex frequency response magnitude at `f_hz` (for tests and tooling).
    pub fn gain_at(&self, f_hz: f64, dt_s: f64) -> f64 {
        let w = 2.0 * std::f64::consts::PI * f_hz * dt_s;
        // z^-1 = e^{-jw}
        let (c1, s1) = (w.cos(), -w.sin());
        let (c2, s2) = ((2.0 * w).cos(), -(2.0 * w).sin());
        let num_re = self.b[0] + self.b[1] * c1 + self.b[2] * c2;
        let num_im = self.b[1] * s1 + self.b[2] * s2;
        let den_re = 1.0 + self.a[0] * c1 + self.a[1] * c2;
        let den_im = self.a[0] * s1 + self.a[1] * s2;
        (num_re.hypot(num_im)) / (den_re.hypot(den_im))
    }
}

/// The same low-pass on both components of a ground-plane vector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowPassVec2 {
    x: LowPass,
    y: LowPass,
}

impl LowPassVec2 {
    /// Designs both channels.
    ///
    /// # Errors
    /// As [`LowPass::new`].
    pub fn new(params: &FilterParams, dt_s: f64) -> Result<Self, FilterError> {
        let f = LowPass::new(params, dt_s)?;
        Ok(Self { x: f, y: f })
    }

    /// Filters one sample.
    pub fn filter(&mut self, v: Vec2) -> Vec2 {
        Vec2::new(self.x.filter(v.x), self.y.filter(v.y))
    }

    /// Steady state at `v`.
    pub fn reset(&mut self, v: Vec2) {
        self.x.reset(v.x);
        self.y.reset(v.y);
    }

    /// Forgets the state.
    pub fn clear(&mut self) {
        self.x.clear();
        self.y.clear();
    }

    /// Parameters.
    pub fn params(&self) -> &FilterParams {
        self.x.params()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn measured_gain(f: &mut LowPass, f_hz: f64, dt: f64) -> f64 {
        // Steady-state amplitude of a sine after a long run.
        // Amplitude from the mean square over whole periods in the second half.
        let n = 20_000;
        let (mut ss, mut count) = (0.0, 0usize);
        for k in 0..n {
            let y = f.filter((2.0 * std::f64::consts::PI * f_hz * k as f64 * dt).sin());
            if k >= n / 2 {
                ss += y * y;
                count += 1;
            }
        }
        (2.0 * ss / count as f64).sqrt()
    }

    #[test]
    fn cutoff_is_minus_3db_and_dc_is_one() {
        let dt = 0.01;
        for kind in [FilterKind::FirstOrder, FilterKind::Butterworth2] {
            let p = FilterParams {
                kind,
                cutoff_hz: 5.0,
            };
            let f = LowPass::new(&p, dt).unwrap();
            assert!((f.gain_at(0.0, dt) - 1.0).abs() < 1e-12);
            assert!(
                (f.gain_at(5.0, dt) - 0.5_f64.sqrt()).abs() < 1e-12,
                "{kind:?}"
            );
            let mut g = LowPass::new(&p, dt).unwrap();
            g.reset(0.0);
            let m = measured_gain(&mut g, 5.0, dt);
            assert!((m - 0.5_f64.sqrt()).abs() < 2e-3, "{kind:?} {m}");
        }
        // Butterworth rolls off faster: at 4 f_c first order ≈ -12.3 dB, second ≈ -24 dB.
        let f1 = LowPass::new(
            &FilterParams {
                kind: FilterKind::FirstOrder,
                cutoff_hz: 5.0,
            },
            dt,
        )
        .unwrap();
        let f2 = LowPass::new(
            &FilterParams {
                kind: FilterKind::Butterworth2,
                cutoff_hz: 5.0,
            },
            dt,
        )
        .unwrap();
        assert!(f2.gain_at(20.0, dt) < 0.5 * f1.gain_at(20.0, dt));
    }

    #[test]
    fn first_sample_primes_without_transient() {
        let mut f = LowPassVec2::new(&FilterParams::default(), 0.01).unwrap();
        let v = Vec2::new(0.03, -0.02);
        for _ in 0..5 {
            assert!((f.filter(v) - v).norm() < 1e-15);
        }
    }

    #[test]
    fn bad_cutoff_is_rejected() {
        let p = FilterParams {
            kind: FilterKind::FirstOrder,
            cutoff_hz: 60.0,
        };
        assert!(matches!(
            LowPass::new(&p, 0.01),
            Err(FilterError::BadCutoff { .. })
        ));
        assert!(LowPass::new(&FilterParams::default(), 0.0).is_err());
        let none = FilterParams {
            kind: FilterKind::None,
            cutoff_hz: f64::NAN,
        };
        let mut f = LowPass::new(&none, 0.01).unwrap();
        assert_eq!(f.filter(3.0), 3.0);
        assert_eq!(f.filter(-1.0), -1.0);
    }
}
