//! Discrete algebraic Riccati equation (DARE) solver, stack-allocated and allocation-free.
//!
//! Solves, for the stabilising symmetric positive semi-definite `X`,
//!
//! ```text
//! A'XA - X - A'XB (R + B'XB)^-1 B'XA + Q = 0
//! ```
//!
//! (the convention of `scipy.linalg.solve_discrete_are(A, B, Q, R)`), with `Q = Q' >= 0`,
//! `R = R' > 0`, `(A, B)` stabilisable and `(A, Q^1/2)` detectable.
//!
//! Method: the structured doubling algorithm (SDA-1 of Chu, Fan and Lin 2005). With
//! `G = B R^-1 B'`, `A_0 = A`, `G_0 = G`, `H_0 = Q` and `W_k = I + G_k H_k`:
//!
//! ```text
//! A_{k+1} = A_k W_k^-1 A_k
//! G_{k+1} = G_k + A_k W_k^-1 G_k A_k'
//! H_{k+1} = H_k + A_k' H_k W_k^-1 A_k
//! ```
//!
//! `H_k -> X` quadratically (`A_k -> 0`). It needs no Schur decomposition, only small LU solves
//! (partial pivoting, written here so that the solver works for any `const N, M` without
//! allocation). Iteration stops when the relative change of `H_k` falls below
//! [`DareOptions::tolerance`]; the result is accepted only if the relative residual of the
//! equation is below [`DareOptions::max_residual`], otherwise a typed [`DareError`] is returned.

use nalgebra::SMatrix;

/// Iteration limits and acceptance thresholds of [`solve_dare`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DareOptions {
    /// Maximum number of doubling steps (each squares the convergence factor).
    pub max_iterations: usize,
    /// Stop when `||H_{k+1} - H_k||_F <= tolerance * ||H_{k+1}||_F`.
    pub tolerance: f64,
    /// Accept the solution only if [`dare_residual`] is at most this.
    pub max_residual: f64,
}

impl Default for DareOptions {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            tolerance: 1e-14,
            max_residual: 1e-9,
        }
    }
}

/// A converged DARE solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DareSolution<const N: usize> {
    /// The stabilising solution `X` (symmetric).
    pub x: SMatrix<f64, N, N>,
    /// Doubling steps taken.
    pub iterations: usize,
    /// Relative residual, see [`dare_residual`].
    pub residual: f64,
}

/// Why the DARE could not be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DareError {
    /// An input matrix holds NaN or infinity.
    #[error("DARE input matrix {matrix} holds a non-finite value")]
    NonFinite {
        /// `"A"`, `"B"`, `"Q"` or `"R"`.
        matrix: &'static str,
    },
    /// A matrix that must be inverted is singular (to working precision).
    #[error("DARE: matrix {matrix} is singular at doubling step {iteration}")]
    Singular {
        /// `"R"`, `"I + G H"` or `"R + B'XB"`.
        matrix: &'static str,
        /// Doubling step (0 = set-up).
        iteration: usize,
    },
    /// The doubling iteration did not settle (system not stabilisable/detectable, or the
    /// closed loop has eigenvalues on the unit circle).
    #[error(
        "DARE did not converge in {iterations} doubling steps (relative change {relative_change:e})"
    )]
    NotConverged {
        /// Steps taken.
        iterations: usize,
        /// Last relative change of the iterate.
        relative_change: f64,
    },
    /// The iteration settled, but the result does not satisfy the equation well enough.
    #[error("DARE residual {residual:e} exceeds {max_residual:e} after {iterations} steps")]
    Residual {
        /// Relative residual of the settled iterate.
        residual: f64,
        /// Accepted maximum.
        max_residual: f64,
        /// Steps taken.
        iterations: usize,
    },
}

/// LU factorisation with partial pivoting of a square stack matrix.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Lu<const N: usize> {
    lu: SMatrix<f64, N, N>,
    perm: [usize; N],
}

impl<const N: usize> Lu<N> {
    /// Factorises `m`; `None` if it is singular to working precision or not finite.
    pub(crate) fn factor(m: &SMatrix<f64, N, N>) -> Option<Self> {
        let scale = m.amax();
        if !scale.is_finite() || scale == 0.0 {
            return None;
        }
        let tiny = scale * f64::EPSILON * (N as f64);
        let mut lu = *m;
        let mut perm = [0usize; N];
        for (i, p) in perm.iter_mut().enumerate() {
            *p = i;
        }
        for k in 0..N {
            let mut piv = k;
            let mut best = lu[(k, k)].abs();
            for i in (k + 1)..N {
                let v = lu[(i, k)].abs();
                if v > best {
                    best = v;
                    piv = i;
                }
            }
            if best <= tiny || !best.is_finite() {
                return None;
            }
            if piv != k {
                lu.swap_rows(piv, k);
                perm.swap(piv, k);
            }
            let d = lu[(k, k)];
            for i in (k + 1)..N {
                let f = lu[(i, k)] / d;
                lu[(i, k)] = f;
                for j in (k + 1)..N {
                    let v = lu[(k, j)];
                    lu[(i, j)] -= f * v;
                }
            }
        }
        Some(Self { lu, perm })
    }

    /// Solves `M Z = rhs`.
    pub(crate) fn solve<const K: usize>(&self, rhs: &SMatrix<f64, N, K>) -> SMatrix<f64, N, K> {
        let mut z = SMatrix::<f64, N, K>::zeros();
        for c in 0..K {
            // Forward substitution with the permuted right-hand side (L has a unit diagonal).
            for i in 0..N {
                let mut s = rhs[(self.perm[i], c)];
                for j in 0..i {
                    s -= self.lu[(i, j)] * z[(j, c)];
                }
                z[(i, c)] = s;
            }
            for i in (0..N).rev() {
                let mut s = z[(i, c)];
                for j in (i + 1)..N {
                    s -= self.lu[(i, j)] * z[(j, c)];
                }
                z[(i, c)] = s / self.lu[(i, i)];
            }
        }
        z
    }
}

fn symmetrise<const N: usize>(m: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    (m + m.transpose()) * 0.5
}

fn check_finite<const R: usize, const C: usize>(
    m: &SMatrix<f64, R, C>,
    matrix: &'static str,
) -> Result<(), DareError> {
    if m.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(DareError::NonFinite { matrix })
    }
}

/// Relative residual of a candidate DARE solution:
/// `||A'XA - X - A'XB (R + B'XB)^-1 B'XA + Q||_F / max(||X||_F, ||Q||_F, 1e-300)`.
///
/// Returns infinity when `R + B'XB` is singular.
pub fn dare_residual<const N: usize, const M: usize>(
    a: &SMatrix<f64, N, N>,
    b: &SMatrix<f64, N, M>,
    q: &SMatrix<f64, N, N>,
    r: &SMatrix<f64, M, M>,
    x: &SMatrix<f64, N, N>,
) -> f64 {
    let xa = x * a;
    let xb = x * b;
    let s = r + b.transpose() * xb;
    let Some(lu) = Lu::factor(&s) else {
        return f64::INFINITY;
    };
    let k = lu.solve(&(b.transpose() * xa));
    let res = a.transpose() * xa - x - (a.transpose() * xb) * k + q;
    res.norm() / x.norm().max(q.norm()).max(1e-300)
}

/// Solves the DARE (see the module docs) by structured doubling.
///
/// # Errors
/// [`DareError`] for non-finite input, a singular `R` or iterate, no convergence within
/// [`DareOptions::max_iterations`], or a residual above [`DareOptions::max_residual`].
pub fn solve_dare<const N: usize, const M: usize>(
    a: &SMatrix<f64, N, N>,
    b: &SMatrix<f64, N, M>,
    q: &SMatrix<f64, N, N>,
    r: &SMatrix<f64, M, M>,
    options: &DareOptions,
) -> Result<DareSolution<N>, DareError> {
    check_finite(a, "A")?;
    check_finite(b, "B")?;
    check_finite(q, "Q")?;
    check_finite(r, "R")?;
    let r_lu = Lu::factor(r).ok_or(DareError::Singular {
        matrix: "R",
        iteration: 0,
    })?;
    let identity = SMatrix::<f64, N, N>::identity();
    let mut ak = *a;
    let mut gk = symmetrise(&(b * r_lu.solve(&b.transpose())));
    let mut hk = symmetrise(q);
    let mut relative_change = f64::INFINITY;
    for iteration in 1..=options.max_iterations {
        let w = identity + gk * hk;
        let w_lu = Lu::factor(&w).ok_or(DareError::Singular {
            matrix: "I + G H",
            iteration,
        })?;
        let z1 = w_lu.solve(&ak);
        let z2 = w_lu.solve(&(gk * ak.transpose()));
        let h_next = symmetrise(&(hk + ak.transpose() * hk * z1));
        let g_next = symmetrise(&(gk + ak * z2));
        let a_next = ak * z1;
        let h_norm = h_next.norm();
        relative_change = (h_next - hk).norm() / h_norm.max(1e-300);
        if !relative_change.is_finite() {
            break;
        }
        hk = h_next;
        gk = g_next;
        ak = a_next;
        if relative_change <= options.tolerance || ak.norm() <= f64::EPSILON * 1e-3 {
            let residual = dare_residual(a, b, q, r, &hk);
            if residual <= options.max_residual {
                return Ok(DareSolution {
                    x: hk,
                    iterations: iteration,
                    residual,
                });
            }
            return Err(DareError::Residual {
                residual,
                max_residual: options.max_residual,
                iterations: iteration,
            });
        }
    }
    Err(DareError::NotConverged {
        iterations: options.max_iterations,
        relative_change,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Small deterministic generator (xorshift64*), uniform in [-1, 1).
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            let v = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11;
            (v as f64) / ((1u64 << 53) as f64) * 2.0 - 1.0
        }
        fn matrix<const R: usize, const C: usize>(&mut self, scale: f64) -> SMatrix<f64, R, C> {
            SMatrix::<f64, R, C>::from_fn(|_, _| self.next() * scale)
        }
    }

    fn spectral_radius<const N: usize>(m: &SMatrix<f64, N, N>) -> f64 {
        // Power-iteration bound via Gelfand's formula: ||M^k||^(1/k) for k = 64.
        let mut p = *m;
        let mut log_scale = 0.0;
        for _ in 0..6 {
            p = p * p;
            let n = p.norm().max(1e-300);
            p /= n;
            log_scale = 2.0 * log_scale + n.ln();
        }
        (log_scale / 64.0).exp()
    }

    fn check_random<const N: usize, const M: usize>(seed: u64, cases: usize) {
        let mut rng = Rng(seed);
        for case in 0..cases {
            // Random A with spectral radius up to ~1.5 (often unstable), random B (controllable
            // almost surely), Q = C'C + eps I >= 0, R = D'D + I > 0.
            let a: SMatrix<f64, N, N> = rng.matrix(1.5 / (N as f64).sqrt());
            let b: SMatrix<f64, N, M> = rng.matrix(1.0);
            let c: SMatrix<f64, N, N> = rng.matrix(1.0);
            let d: SMatrix<f64, M, M> = rng.matrix(0.5);
            let q = c.transpose() * c + SMatrix::<f64, N, N>::identity() * 1e-3;
            let r = d.transpose() * d + SMatrix::<f64, M, M>::identity();
            let sol = solve_dare(&a, &b, &q, &r, &DareOptions::default())
                .unwrap_or_else(|e| panic!("N={N} M={M} case {case}: {e}"));
            let res = dare_residual(&a, &b, &q, &r, &sol.x);
            assert!(res < 1e-11, "N={N} M={M} case {case}: residual {res:e}");
            assert!((sol.x - sol.x.transpose()).norm() <= 1e-12 * sol.x.norm());
            // Stabilising: closed loop A - B K has spectral radius < 1.
            let s = r + b.transpose() * sol.x * b;
            let k = Lu::factor(&s).unwrap().solve(&(b.transpose() * sol.x * a));
            let rho = spectral_radius(&(a - b * k));
            assert!(
                rho < 1.0,
                "N={N} M={M} case {case}: closed-loop radius {rho}"
            );
            // Positive semi-definite: x' X x >= 0 for random x.
            for _ in 0..4 {
                let v: SMatrix<f64, N, 1> = rng.matrix(1.0);
                assert!((v.transpose() * sol.x * v)[(0, 0)] >= -1e-9 * sol.x.norm());
            }
        }
    }

    #[test]
    fn random_stabilisable_systems_have_small_residual() {
        check_random::<1, 1>(1, 20);
        check_random::<2, 1>(2, 20);
        check_random::<3, 1>(3, 20);
        check_random::<4, 1>(4, 20);
        check_random::<4, 2>(5, 20);
        check_random::<6, 2>(6, 20);
        check_random::<8, 3>(7, 10);
    }

    #[test]
    fn scalar_dare_matches_closed_form() {
        // a^2 x - x - a^2 x^2 b^2 / (r + b^2 x) + q = 0 -> quadratic in x.
        let (a, b, q, r) = (1.2_f64, 0.7_f64, 2.0_f64, 0.5_f64);
        let sol = solve_dare(
            &SMatrix::<f64, 1, 1>::new(a),
            &SMatrix::<f64, 1, 1>::new(b),
            &SMatrix::<f64, 1, 1>::new(q),
            &SMatrix::<f64, 1, 1>::new(r),
            &DareOptions::default(),
        )
        .unwrap();
        // b^2 x^2 + (r - a^2 r - q b^2) x - q r = 0
        let (qa, qb, qc) = (b * b, r - a * a * r - q * b * b, -q * r);
        let x = (-qb + (qb * qb - 4.0 * qa * qc).sqrt()) / (2.0 * qa);
        assert!(
            (sol.x[(0, 0)] - x).abs() < 1e-12 * x,
            "{} vs {x}",
            sol.x[(0, 0)]
        );
    }

    #[test]
    fn unstabilisable_system_is_a_typed_error() {
        // Unstable mode (2.0) that B cannot reach, and Q sees it: no stabilising solution.
        let a = SMatrix::<f64, 2, 2>::new(2.0, 0.0, 0.0, 0.5);
        let b = SMatrix::<f64, 2, 1>::new(0.0, 1.0);
        let q = SMatrix::<f64, 2, 2>::identity();
        let r = SMatrix::<f64, 1, 1>::new(1.0);
        let err = solve_dare(&a, &b, &q, &r, &DareOptions::default()).unwrap_err();
        assert!(
            matches!(
                err,
                DareError::NotConverged { .. } | DareError::Residual { .. }
            ),
            "{err:?}"
        );
    }

    #[test]
    fn singular_r_and_nan_are_typed_errors() {
        let a = SMatrix::<f64, 2, 2>::identity();
        let b = SMatrix::<f64, 2, 1>::new(0.0, 1.0);
        let q = SMatrix::<f64, 2, 2>::identity();
        let err = solve_dare(
            &a,
            &b,
            &q,
            &SMatrix::<f64, 1, 1>::new(0.0),
            &DareOptions::default(),
        )
        .unwrap_err();
        assert_eq!(
            err,
            DareError::Singular {
                matrix: "R",
                iteration: 0
            }
        );
        let mut bad = q;
        bad[(1, 0)] = f64::NAN;
        let err = solve_dare(
            &a,
            &b,
            &bad,
            &SMatrix::<f64, 1, 1>::new(1.0),
            &DareOptions::default(),
        )
        .unwrap_err();
        assert_eq!(err, DareError::NonFinite { matrix: "Q" });
    }

    #[test]
    fn lu_solves_permuted_system() {
        let m = SMatrix::<f64, 3, 3>::new(0.0, 2.0, 1.0, 1.0, 1.0, 0.0, 3.0, 0.0, 1.0);
        let rhs = SMatrix::<f64, 3, 1>::new(1.0, 2.0, 3.0);
        let z = Lu::factor(&m).unwrap().solve(&rhs);
        assert!((m * z - rhs).norm() < 1e-14);
        assert!(Lu::factor(&SMatrix::<f64, 2, 2>::new(1.0, 2.0, 2.0, 4.0)).is_none());
    }
}
