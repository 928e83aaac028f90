//! CoM-ZMP balance feedback (the source paper's eq. 10, after Choi et al. 2007):
//!
//! ```text
//! u = c'_d - K_p (p_d - p_r) + K_c (c_d - c_r)
//! ```
//!
//! per horizontal world axis, where `u` is the commanded CoM velocity (m/s) handed to the
//! whole-body (CoM Jacobian) controller, `c_d, c'_d, p_d` the desired CoM, CoM velocity and ZMP
//! (from the planner / preview controller), `c_r` the measured CoM and `p_r` the measured ZMP:
//! the centre of pressure of the 8 FSRs ([`super::support::FsrLayout`]) passed through a
//! low-pass filter ([`super::filter`]). Gains are in 1/s.
//!
//! Two gain pairs: the walking pair, and a standing pair used while the robot stands (double
//! support, no step planned, the desired CoM at rest; the caller says so in
//! [`FeedbackInput::standing`]): under an external force the ZMP term moves the CoM with the
//! force, so a standing robot resists pushes better without it (see
//! [`FeedbackParams::standing_k_p_per_s`]). The integrated CoM command
//! ([`ComZmpFeedback::integrate_command`]) stays within [`FeedbackParams::max_com_offset_m`] of
//! the desired CoM (anti-windup).
//!
//! ## Stability condition (derived here, checked at construction)
//! Model: the CoM follows the commanded velocity, `c' = u`; the measured ZMP obeys the
//! cart-table relation `p_r = c - c''/ω²`, `ω² = g/z_c`; the desired motion is itself
//! cart-table consistent, `p_d = c_d - c''_d/ω²`. With `e = c_d - c` and the ZMP error
//! `e_p = p_d - p = e - e''/ω²`, the law gives `e' = K_p F(e_p) - K_c e` with `F` the filter.
//! * no filter: `(K_p/ω²) e'' + e' + (K_c - K_p) e = 0`;
//! * first-order filter, `a = 2π f_c`: `(1 + a K_p/ω²) e'' + (K_c + a) e' + a (K_c - K_p) e = 0`;
//! * Butterworth, `ω_f = 2π f_c`: `s³ + (√2 ω_f + K_c + K_p ω_f²/ω²) s² + (ω_f² + √2 ω_f K_c) s
//!   + ω_f² (K_c - K_p) = 0` (the Routh product condition holds for every `K_p >= 0`).
//!
//! In all three cases the loop is asymptotically stable **iff `K_p >= 0` and `K_c > K_p`**
//! (checked for both pairs)
//! (the ZMP term moves the CoM towards the measured ZMP, which a larger CoM gain must dominate).
//! Because the controller runs at `dt_s`, the loop with the velocity command integrated by
//! forward Euler (`s -> (z - 1)/dt`) must also be Schur stable; this rejects e.g. a small `K_p`
//! without a filter (a fast pole near `-ω²/K_p`). Both are checked in
//! [`check_feedback_stability`].

use super::filter::{FilterError, FilterKind, FilterParams, LowPassVec2};
use crate::spatial::Vec2;

/// Gains of the CoM-ZMP feedback.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeedbackParams {
    /// Feedback on (false: `u = c'_d`, open loop).
    pub enabled: bool,
    /// ZMP gain `K_p` (1/s).
    pub k_p_per_s: f64,
    /// CoM gain `K_c` (1/s).
    pub k_c_per_s: f64,
    /// ZMP gain while the robot stands (double support, no step planned) (1/s). Under an
    /// external force the ZMP term moves the CoM *with* the force (steady state
    /// `c_r - c_d = (K_p / K_c)(p_r - p_d)`): a standing robot with the walking gains fell
    /// under a 12.2 N sustained push the open-loop robot also fell under, with `K_p = 0`,
    /// `K_c = 5` it leans into the push and stands. Walking needs the ZMP term (with
    /// `K_p = 0` 11 of 12 CMU walks fell), so the pair switches when a step is planned (the
    /// CoM command is integrated, so the switch is bumpless).
    pub standing_k_p_per_s: f64,
    /// CoM gain while the robot stands (1/s).
    pub standing_k_c_per_s: f64,
    /// Anti-windup: the integrated CoM command stays within this distance of the desired CoM
    /// (m). While a pushed robot tips about a sole edge its joints cannot bring the CoM
    /// back, `c_d - c_r` persists and the integrated command ran 7 cm away; when the robot
    /// came down it threw itself over the other edge (measured, `sim_push`).
    pub max_com_offset_m: f64,
}

impl Default for FeedbackParams {
    fn default() -> Self {
        Self {
            enabled: true,
            k_p_per_s: 1.0,
            k_c_per_s: 2.5,
            standing_k_p_per_s: 0.0,
            standing_k_c_per_s: 5.0,
            max_com_offset_m: 0.04,
        }
    }
}

/// Why a feedback controller could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FeedbackError {
    /// Gains violate `K_p >= 0, K_c > K_p` (continuous-time loop unstable).
    #[error(
        "feedback gains K_p = {k_p_per_s} 1/s, K_c = {k_c_per_s} 1/s are unstable: need K_p >= 0 and K_c > K_p"
    )]
    Unstable {
        /// ZMP gain.
        k_p_per_s: f64,
        /// CoM gain.
        k_c_per_s: f64,
    },
    /// The sampled loop (forward Euler at `dt_s`) is unstable.
    #[error(
        "feedback gains K_p = {k_p_per_s}, K_c = {k_c_per_s} 1/s are unstable when sampled at {dt_s} s"
    )]
    UnstableSampled {
        /// ZMP gain.
        k_p_per_s: f64,
        /// CoM gain.
        k_c_per_s: f64,
        /// Sample time.
        dt_s: f64,
    },
    /// A model parameter is out of range.
    #[error("feedback parameter {name} = {value} is out of range")]
    InvalidParameter {
        /// Name.
        name: &'static str,
        /// Value.
        value: f64,
    },
    /// Filter design failed.
    #[error("feedback ZMP filter: {0}")]
    Filter(#[from] FilterError),
}

/// Characteristic polynomial of the continuous closed loop, ascending powers of `s`.
fn characteristic(k_p: f64, k_c: f64, omega2: f64, filter: &FilterParams) -> [f64; 4] {
    match filter.kind {
        FilterKind::None => [k_c - k_p, 1.0, k_p / omega2, 0.0],
        FilterKind::FirstOrder => {
            let a = 2.0 * std::f64::consts::PI * filter.cutoff_hz;
            [a * (k_c - k_p), k_c + a, 1.0 + a * k_p / omega2, 0.0]
        }
        FilterKind::Butterworth2 => {
            let wf = 2.0 * std::f64::consts::PI * filter.cutoff_hz;
            let s2 = std::f64::consts::SQRT_2;
            [
                wf * wf * (k_c - k_p),
                wf * wf + s2 * wf * k_c,
                s2 * wf + k_c + k_p * wf * wf / omega2,
                1.0,
            ]
        }
    }
}

/// Whether all roots of `Σ a_i z^i` (ascending, degree <= 3) lie strictly inside the unit
/// circle (Schur-Cohn reduction).
fn schur_stable(mut a: [f64; 4]) -> bool {
    let mut n = 3usize;
    while n > 0 && a[n] == 0.0 {
        n -= 1;
    }
    while n > 0 {
        let (a0, an) = (a[0], a[n]);
        if a0.abs() >= an.abs() || !a0.is_finite() || !an.is_finite() {
            return false;
        }
        let mut q = [0.0; 4];
        for (i, qi) in q.iter_mut().enumerate().take(n) {
            *qi = an * a[i + 1] - a0 * a[n - i - 1];
        }
        a = q;
        n -= 1;
    }
    true
}

/// Forward-Euler image `s = (z - 1)/dt` of an ascending polynomial in `s`.
fn euler_map(c: [f64; 4], dt: f64) -> [f64; 4] {
    // (z - 1)^i / dt^i expanded with binomial coefficients.
    const BINOM: [[f64; 4]; 4] = [
        [1.0, 0.0, 0.0, 0.0],
        [-1.0, 1.0, 0.0, 0.0],
        [1.0, -2.0, 1.0, 0.0],
        [-1.0, 3.0, -3.0, 1.0],
    ];
    let mut out = [0.0; 4];
    for (i, &ci) in c.iter().enumerate() {
        let scale = ci / dt.powi(i as i32);
        for (j, o) in out.iter_mut().enumerate() {
            *o += scale * BINOM[i][j];
        }
    }
    out
}

/// Checks the stability conditions of the module docs for gains, filter, sample time and
/// CoM height.
///
/// # Errors
/// [`FeedbackError::Unstable`], [`FeedbackError::UnstableSampled`],
/// [`FeedbackError::InvalidParameter`].
pub fn check_feedback_stability(
    params: &FeedbackParams,
    filter: &FilterParams,
    dt_s: f64,
    com_height_m: f64,
    gravity_m_s2: f64,
) -> Result<(), FeedbackError> {
    for (name, value) in [
        ("dt_s", dt_s),
        ("com_height_m", com_height_m),
        ("gravity_m_s2", gravity_m_s2),
    ] {
        if !(value.is_finite() && value > 0.0) {
            return Err(FeedbackError::InvalidParameter { name, value });
        }
    }
    if params.max_com_offset_m.is_nan() || params.max_com_offset_m <= 0.0 {
        return Err(FeedbackError::InvalidParameter {
            name: "max_com_offset_m",
            value: params.max_com_offset_m,
        });
    }
    let omega2 = gravity_m_s2 / com_height_m;
    for (k_p, k_c) in [
        (params.k_p_per_s, params.k_c_per_s),
        (params.standing_k_p_per_s, params.standing_k_c_per_s),
    ] {
        if !(k_p.is_finite() && k_c.is_finite() && k_p >= 0.0 && k_c > k_p) {
            return Err(FeedbackError::Unstable {
                k_p_per_s: k_p,
                k_c_per_s: k_c,
            });
        }
        let poly = characteristic(k_p, k_c, omega2, filter);
        if !schur_stable(euler_map(poly, dt_s)) {
            return Err(FeedbackError::UnstableSampled {
                k_p_per_s: k_p,
                k_c_per_s: k_c,
                dt_s,
            });
        }
    }
    Ok(())
}

/// The bare law `u = c'_d - K_p (p_d - p_r) + K_c (c_d - c_r)` (no checks, no filter).
pub fn com_zmp_feedback_law(
    k_p_per_s: f64,
    k_c_per_s: f64,
    com_vel_desired_m_s: Vec2,
    zmp_desired_in_world: Vec2,
    zmp_measured_in_world: Vec2,
    com_desired_in_world: Vec2,
    com_measured_in_world: Vec2,
) -> Vec2 {
    com_vel_desired_m_s - (zmp_desired_in_world - zmp_measured_in_world) * k_p_per_s
        + (com_desired_in_world - com_measured_in_world) * k_c_per_s
}

/// One tick of inputs to [`ComZmpFeedback::update`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeedbackInput {
    /// Desired CoM velocity `c'_d` (m/s, world XY).
    pub com_vel_desired_m_s: Vec2,
    /// Desired CoM `c_d` (world XY).
    pub com_desired_in_world: Vec2,
    /// Desired ZMP `p_d` (world XY).
    pub zmp_desired_in_world: Vec2,
    /// Measured CoM `c_r` (world XY).
    pub com_measured_in_world: Vec2,
    /// Measured (raw) centre of pressure; `None` without foot contact (the ZMP term is then
    /// dropped and the filter restarts at the next measurement).
    pub zmp_measured_in_world: Option<Vec2>,
    /// The robot stands (double support, no step planned): the standing gains apply.
    pub standing: bool,
}

/// One tick of output.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FeedbackOutput {
    /// Commanded CoM velocity `u` (m/s, world XY).
    pub com_vel_command_m_s: Vec2,
    /// Filtered measured ZMP `p_r`, if any.
    pub zmp_filtered_in_world: Option<Vec2>,
    /// `p_d - p_r` (zero without a measurement).
    pub zmp_error_m: Vec2,
    /// `c_d - c_r`.
    pub com_error_m: Vec2,
}

/// CoM-ZMP feedback controller with a checked gain pair and its ZMP filter.
#[derive(Debug, Clone, PartialEq)]
pub struct ComZmpFeedback {
    params: FeedbackParams,
    filter: LowPassVec2,
    dt_s: f64,
    gravity_m_s2: f64,
    com_height_m: f64,
}

impl ComZmpFeedback {
    /// Builds the controller after [`check_feedback_stability`].
    ///
    /// # Errors
    /// [`FeedbackError`] for unstable gains or bad filter/model parameters.
    pub fn new(
        params: &FeedbackParams,
        filter: &FilterParams,
        dt_s: f64,
        com_height_m: f64,
        gravity_m_s2: f64,
    ) -> Result<Self, FeedbackError> {
        check_feedback_stability(params, filter, dt_s, com_height_m, gravity_m_s2)?;
        Ok(Self {
            params: *params,
            filter: LowPassVec2::new(filter, dt_s)?,
            dt_s,
            gravity_m_s2,
            com_height_m,
        })
    }

    /// Gains.
    pub fn params(&self) -> &FeedbackParams {
        &self.params
    }

    /// Live tuning: new gains and ZMP filter (the sampled-loop condition re-checked; a new
    /// filter restarts from the next measurement).
    ///
    /// # Errors
    /// As [`check_feedback_stability`]; unchanged on error.
    pub fn set_tuning(
        &mut self,
        params: &FeedbackParams,
        filter: &FilterParams,
    ) -> Result<(), FeedbackError> {
        check_feedback_stability(
            params,
            filter,
            self.dt_s,
            self.com_height_m,
            self.gravity_m_s2,
        )?;
        if filter != self.filter.params() {
            self.filter = LowPassVec2::new(filter, self.dt_s)?;
        }
        self.params = *params;
        Ok(())
    }

    /// Changes the model CoM height (re-checks the sampled-loop condition).
    ///
    /// # Errors
    /// As [`check_feedback_stability`]; unchanged on error.
    pub fn set_com_height_m(&mut self, com_height_m: f64) -> Result<(), FeedbackError> {
        check_feedback_stability(
            &self.params,
            self.filter.params(),
            self.dt_s,
            com_height_m,
            self.gravity_m_s2,
        )?;
        self.com_height_m = com_height_m;
        Ok(())
    }

    /// Model CoM height in use (m).
    pub fn com_height_m(&self) -> f64 {
        self.com_height_m
    }

    /// Restarts the ZMP filter.
    pub fn reset(&mut self) {
        self.filter.clear();
    }

    /// The CoM command of this tick: the previous command advanced by `u dt_s` and kept
    /// within [`FeedbackParams::max_com_offset_m`] of `com_desired_in_world`; the desired CoM
    /// itself when the feedback is off or there is no previous command.
    pub fn integrate_command(
        &self,
        previous: Option<Vec2>,
        output: &FeedbackOutput,
        com_desired_in_world: Vec2,
    ) -> Vec2 {
        match previous {
            Some(c) if self.params.enabled => {
                let next = c + output.com_vel_command_m_s * self.dt_s;
                let offset = next - com_desired_in_world;
                let limit = self.params.max_com_offset_m;
                let n = offset.norm();
                if n > limit && n.is_finite() {
                    com_desired_in_world + offset * (limit / n)
                } else if n.is_finite() {
                    next
                } else {
                    com_desired_in_world
                }
            }
            _ => com_desired_in_world,
        }
    }

    /// One control tick (allocation-free).
    pub fn update(&mut self, input: &FeedbackInput) -> FeedbackOutput {
        let com_error_m = input.com_desired_in_world - input.com_measured_in_world;
        let filtered = match input.zmp_measured_in_world {
            Some(p) if p.x.is_finite() && p.y.is_finite() => Some(self.filter.filter(p)),
            _ => {
                self.filter.clear();
                None
            }
        };
        let zmp_error_m = filtered
            .map(|p| input.zmp_desired_in_world - p)
            .unwrap_or_else(Vec2::zeros);
        let (k_p, k_c) = if input.standing {
            (
                self.params.standing_k_p_per_s,
                self.params.standing_k_c_per_s,
            )
        } else {
            (self.params.k_p_per_s, self.params.k_c_per_s)
        };
        let com_vel_command_m_s = if self.params.enabled {
            input.com_vel_desired_m_s - zmp_error_m * k_p + com_error_m * k_c
        } else {
            input.com_vel_desired_m_s
        };
        FeedbackOutput {
            com_vel_command_m_s,
            zmp_filtered_in_world: filtered,
            zmp_error_m,
            com_error_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.01;
    const ZC: f64 = 0.26;
    const G: f64 = 9.81;

    fn gains(k_p: f64, k_c: f64) -> FeedbackParams {
        FeedbackParams {
            enabled: true,
            k_p_per_s: k_p,
            k_c_per_s: k_c,
            ..FeedbackParams::default()
        }
    }

    /// The standing pair applies when the input says the robot stands; an unstable standing
    /// pair is refused like a walking one.
    #[test]
    fn standing_gains_apply_while_standing() {
        let p = FeedbackParams {
            k_p_per_s: 1.0,
            k_c_per_s: 2.5,
            standing_k_p_per_s: 0.0,
            standing_k_c_per_s: 5.0,
            ..FeedbackParams::default()
        };
        let mut fb = ComZmpFeedback::new(&p, &FilterParams::default(), DT, ZC, G).unwrap();
        let input = |standing| FeedbackInput {
            com_vel_desired_m_s: Vec2::zeros(),
            com_desired_in_world: Vec2::zeros(),
            zmp_desired_in_world: Vec2::zeros(),
            com_measured_in_world: Vec2::new(0.0, 0.01),
            zmp_measured_in_world: None,
            standing,
        };
        let walking = fb.update(&input(false)).com_vel_command_m_s;
        let standing = fb.update(&input(true)).com_vel_command_m_s;
        assert!((walking.y + 2.5 * 0.01).abs() < 1e-12, "{walking:?}");
        assert!((standing.y + 5.0 * 0.01).abs() < 1e-12, "{standing:?}");
        let bad = FeedbackParams {
            standing_k_p_per_s: 3.0,
            standing_k_c_per_s: 2.0,
            ..p
        };
        assert!(matches!(
            check_feedback_stability(&bad, &FilterParams::default(), DT, ZC, G),
            Err(FeedbackError::Unstable { k_p_per_s, .. }) if k_p_per_s == 3.0
        ));
    }

    /// Anti-windup: the integrated command never leaves the disc of `max_com_offset_m`
    /// around the desired CoM, however long the CoM error persists; off, it is the desired
    /// CoM.
    #[test]
    fn integrated_command_is_limited() {
        let p = gains(0.0, 5.0);
        let mut fb = ComZmpFeedback::new(&p, &FilterParams::default(), DT, ZC, G).unwrap();
        let c_d = Vec2::new(0.01, 0.0);
        let mut c = Some(c_d);
        for _ in 0..500 {
            // The robot is tipped 6 cm to +y and stays there.
            let out = fb.update(&FeedbackInput {
                com_vel_desired_m_s: Vec2::zeros(),
                com_desired_in_world: c_d,
                zmp_desired_in_world: c_d,
                com_measured_in_world: c_d + Vec2::new(0.0, 0.06),
                zmp_measured_in_world: None,
                standing: false,
            });
            let next = fb.integrate_command(c, &out, c_d);
            assert!((next - c_d).norm() <= p.max_com_offset_m + 1e-12);
            c = Some(next);
        }
        let c = c.unwrap();
        assert!((c.y - (c_d.y - p.max_com_offset_m)).abs() < 1e-9, "{c:?}");
        let off = ComZmpFeedback::new(
            &FeedbackParams {
                enabled: false,
                ..p
            },
            &FilterParams::default(),
            DT,
            ZC,
            G,
        )
        .unwrap();
        let out = FeedbackOutput {
            com_vel_command_m_s: Vec2::new(1.0, 1.0),
            zmp_filtered_in_world: None,
            zmp_error_m: Vec2::zeros(),
            com_error_m: Vec2::zeros(),
        };
        assert_eq!(off.integrate_command(Some(c), &out, c_d), c_d);
        // A zero or negative limit is refused.
        assert!(ComZmpFeedback::new(
            &FeedbackParams {
                max_com_offset_m: 0.0,
                ..p
            },
            &FilterParams::default(),
            DT,
            ZC,
            G
        )
        .is_err());
    }

    #[test]
    fn default_gains_are_accepted() {
        ComZmpFeedback::new(
            &FeedbackParams::default(),
            &FilterParams::default(),
            DT,
            ZC,
            G,
        )
        .unwrap();
        for kind in [
            FilterKind::None,
            FilterKind::FirstOrder,
            FilterKind::Butterworth2,
        ] {
            let f = FilterParams {
                kind,
                cutoff_hz: 10.0,
            };
            check_feedback_stability(&gains(1.0, 5.0), &f, DT, ZC, G).unwrap();
        }
    }

    #[test]
    fn bad_gains_are_rejected() {
        let f = FilterParams::default();
        for (k_p, k_c) in [(3.0, 1.0), (2.0, 2.0), (-0.5, 3.0), (f64::NAN, 1.0)] {
            let err = ComZmpFeedback::new(&gains(k_p, k_c), &f, DT, ZC, G).unwrap_err();
            assert!(
                matches!(err, FeedbackError::Unstable { .. }),
                "{k_p} {k_c}: {err:?}"
            );
        }
        // Continuous-stable but too fast for 100 Hz: K_c dt > 2.
        let err = ComZmpFeedback::new(&gains(0.0, 250.0), &f, DT, ZC, G).unwrap_err();
        assert!(
            matches!(err, FeedbackError::UnstableSampled { .. }),
            "{err:?}"
        );
        // Small K_p without a filter: fast pole near -ω²/K_p.
        let none = FilterParams {
            kind: FilterKind::None,
            cutoff_hz: 10.0,
        };
        let err = ComZmpFeedback::new(&gains(0.1, 3.0), &none, DT, ZC, G).unwrap_err();
        assert!(
            matches!(err, FeedbackError::UnstableSampled { .. }),
            "{err:?}"
        );
    }

    #[test]
    fn schur_cohn_on_known_polynomials() {
        // (z - 0.5)(z + 0.9) = z² + 0.4 z - 0.45: stable.
        assert!(schur_stable([-0.45, 0.4, 1.0, 0.0]));
        // (z - 1.1)(z - 0.2): unstable.
        assert!(!schur_stable([0.22, -1.3, 1.0, 0.0]));
        // (z - 0.3)(z² + 0.81): roots 0.3, ±0.9j stable.
        assert!(schur_stable([-0.243, 0.81, -0.3, 1.0]));
        // (z + 1.05)(z² + 0.25): unstable.
        assert!(!schur_stable([0.2625, 0.25, 1.05, 1.0]));
    }

    /// LIPM plant for the disturbance test: the CoM velocity follows the command through a
    /// first-order actuator lag `τ` plus an additive disturbance velocity `w(t)` (a push that
    /// moves the CoM); the FSR ZMP is the cart-table ZMP `c - c''/ω²`. Integrated at 0.5 ms,
    /// controlled at 10 ms. Returns (final |CoM error|, RMS CoM error, max |CoM error| in the
    /// last second).
    fn simulate(law: &mut dyn FnMut(f64, f64) -> f64) -> (f64, f64, f64) {
        let (h, tau, omega2) = (0.0005, 0.02, G / ZC);
        let (mut c, mut v, mut u) = (0.0_f64, 0.0_f64, 0.0_f64);
        let n = (4.0 / h) as usize;
        let per_tick = (DT / h).round() as usize;
        let (mut sse, mut last_max) = (0.0, 0.0_f64);
        for i in 0..n {
            let t = i as f64 * h;
            let w = if (1.0..1.2).contains(&t) { 0.1 } else { 0.0 };
            let vdot = (u + w - v) / tau;
            let p = c - vdot / omega2;
            if i % per_tick == 0 {
                u = law(c, p);
            }
            v += h * vdot;
            c += h * v;
            sse += c * c * h;
            if t >= 3.0 {
                last_max = last_max.max(c.abs());
            }
            if c.abs() > 1.0 {
                break;
            }
        }
        (c.abs(), (sse / 4.0).sqrt(), last_max)
    }

    #[test]
    fn feedback_rejects_lipm_disturbance_better_than_open_loop() {
        let f = FilterParams::default();
        let run = |params: FeedbackParams| {
            let mut fb = ComZmpFeedback::new(&params, &f, DT, ZC, G).unwrap();
            simulate(&mut |c, p| {
                let out = fb.update(&FeedbackInput {
                    com_vel_desired_m_s: Vec2::zeros(),
                    com_desired_in_world: Vec2::zeros(),
                    zmp_desired_in_world: Vec2::zeros(),
                    com_measured_in_world: Vec2::new(c, 0.0),
                    zmp_measured_in_world: Some(Vec2::new(p, 0.0)),
                    standing: false,
                });
                out.com_vel_command_m_s.x
            })
        };
        let open = run(FeedbackParams {
            enabled: false,
            ..FeedbackParams::default()
        });
        // The simulator-tuned default K_c (2.5) decays slower; the law is checked with the
        // seed's K_p = 1, K_c = 5.
        let closed = run(FeedbackParams {
            k_p_per_s: 1.0,
            k_c_per_s: 5.0,
            ..FeedbackParams::default()
        });
        // The push moves the CoM 0.02 m; open loop keeps that error, feedback removes it.
        assert!((open.0 - 0.02).abs() < 1e-3, "open {open:?}");
        assert!(closed.0 < 1e-4, "closed {closed:?}");
        assert!(
            closed.1 < 0.5 * open.1,
            "rms closed {} open {}",
            closed.1,
            open.1
        );
        assert!(closed.2 < 0.01 * open.2);
        // Gains the check rejects (K_p > K_c) do diverge in the same plant.
        let (mut filt, _) = (LowPassVec2::new(&f, DT).unwrap(), ());
        let bad = simulate(&mut |c, p| {
            let pf = filt.filter(Vec2::new(p, 0.0));
            com_zmp_feedback_law(
                3.0,
                1.0,
                Vec2::zeros(),
                Vec2::zeros(),
                pf,
                Vec2::zeros(),
                Vec2::new(c, 0.0),
            )
            .x
        });
        assert!(bad.0 > 0.5, "bad gains stayed bounded: {bad:?}");
    }

    #[test]
    fn params_deny_unknown_fields() {
        let p: FeedbackParams = toml::from_str("k_p_per_s = 0.5").unwrap();
        assert_eq!(p.k_c_per_s, 2.5);
        assert!(toml::from_str::<FeedbackParams>("kp = 0.5").is_err());
    }
}
