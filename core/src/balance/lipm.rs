//! Linear inverted pendulum / cart-table model, per horizontal axis.
//!
//! The CoM moves at constant height `z_c` (m) above the support plane; per axis the ZMP is
//! `p = c - (z_c / g) c''` (cart-table, Kajita 2003). Discretised with the CoM jerk `u`
//! (m/s³) held constant over a sample of `dt_s`:
//!
//! ```text
//! x_{k+1} = A x_k + B u_k,   x = [c, c', c'']   (m, m/s, m/s²)
//! p_k     = C x_k
//! A = [[1, dt, dt²/2], [0, 1, dt], [0, 0, 1]],  B = [dt³/6, dt²/2, dt]',  C = [1, 0, -z_c/g]
//! ```
//!
//! The same model is used for x and y (they decouple).

use nalgebra::{Matrix3, RowVector3, Vector3};

/// CoM state along one horizontal axis.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CartState {
    /// CoM position (m).
    pub pos_m: f64,
    /// CoM velocity (m/s).
    pub vel_m_s: f64,
    /// CoM acceleration (m/s²).
    pub acc_m_s2: f64,
}

impl CartState {
    /// A CoM at rest at `pos_m`.
    pub fn at_rest(pos_m: f64) -> Self {
        Self {
            pos_m,
            vel_m_s: 0.0,
            acc_m_s2: 0.0,
        }
    }

    /// `[c, c', c'']`.
    pub fn to_vector(self) -> Vector3<f64> {
        Vector3::new(self.pos_m, self.vel_m_s, self.acc_m_s2)
    }

    /// From `[c, c', c'']`.
    pub fn from_vector(v: &Vector3<f64>) -> Self {
        Self {
            pos_m: v.x,
            vel_m_s: v.y,
            acc_m_s2: v.z,
        }
    }
}

/// The discrete cart-table model for one sample time and CoM height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartTable {
    /// Sample time (s).
    pub dt_s: f64,
    /// CoM height above the support plane (m).
    pub com_height_m: f64,
    /// Gravity (m/s²).
    pub gravity_m_s2: f64,
}

impl CartTable {
    /// Model with the given sample time, CoM height and gravity.
    pub fn new(dt_s: f64, com_height_m: f64, gravity_m_s2: f64) -> Self {
        Self {
            dt_s,
            com_height_m,
            gravity_m_s2,
        }
    }

    /// State transition `A`.
    pub fn a(&self) -> Matrix3<f64> {
        let dt = self.dt_s;
        Matrix3::new(1.0, dt, dt * dt / 2.0, 0.0, 1.0, dt, 0.0, 0.0, 1.0)
    }

    /// Jerk input `B`.
    pub fn b(&self) -> Vector3<f64> {
        let dt = self.dt_s;
        Vector3::new(dt * dt * dt / 6.0, dt * dt / 2.0, dt)
    }

    /// ZMP output row `C`.
    pub fn c(&self) -> RowVector3<f64> {
        RowVector3::new(1.0, 0.0, -self.com_height_m / self.gravity_m_s2)
    }

    /// `z_c / g` (s²).
    pub fn zc_over_g_s2(&self) -> f64 {
        self.com_height_m / self.gravity_m_s2
    }

    /// Natural frequency of the pendulum `ω = sqrt(g / z_c)` (rad/s).
    pub fn omega_rad_s(&self) -> f64 {
        (self.gravity_m_s2 / self.com_height_m).sqrt()
    }

    /// ZMP of a state: `c - (z_c/g) c''`.
    pub fn zmp_m(&self, s: &CartState) -> f64 {
        s.pos_m - self.zc_over_g_s2() * s.acc_m_s2
    }

    /// One sample with jerk `jerk_m_s3` held constant.
    pub fn step(&self, s: &CartState, jerk_m_s3: f64) -> CartState {
        let dt = self.dt_s;
        let half_dt2 = dt * dt / 2.0;
        CartState {
            pos_m: s.pos_m
                + dt * s.vel_m_s
                + half_dt2 * s.acc_m_s2
                + dt * dt * dt / 6.0 * jerk_m_s3,
            vel_m_s: s.vel_m_s + dt * s.acc_m_s2 + half_dt2 * jerk_m_s3,
            acc_m_s2: s.acc_m_s2 + dt * jerk_m_s3,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_equals_matrix_form() {
        let m = CartTable::new(0.01, 0.26, 9.81);
        let s = CartState {
            pos_m: 0.1,
            vel_m_s: -0.3,
            acc_m_s2: 2.0,
        };
        let u = 17.0;
        let v = m.a() * s.to_vector() + m.b() * u;
        let w = m.step(&s, u).to_vector();
        assert!((v - w).norm() < 1e-15);
        assert!((m.zmp_m(&s) - (m.c() * s.to_vector())[(0, 0)]).abs() < 1e-15);
    }

    #[test]
    fn constant_jerk_integrates_exactly() {
        // c(t) = j t³ / 6 from rest: the discrete model is exact for piecewise-constant jerk.
        let m = CartTable::new(0.005, 0.8, 9.81);
        let mut s = CartState::default();
        for _ in 0..200 {
            s = m.step(&s, 3.0);
        }
        let t = 1.0_f64;
        assert!((s.pos_m - 3.0 * t.powi(3) / 6.0).abs() < 1e-12);
        assert!((s.vel_m_s - 3.0 * t * t / 2.0).abs() < 1e-12);
        assert!((s.acc_m_s2 - 3.0 * t).abs() < 1e-12);
    }
}
