//! Simulated sensors: foot force-sensitive resistors, torso IMU, seeded Gaussian noise.
//!
//! Conventions:
//! * FSRs: the normal contact force of a sole (N, averaged over the physics steps of one
//!   control tick) and its centre of pressure in the ankle frame are split over the four sensor
//!   positions of [`FsrLayout`] (order FL, FR, RL, RR) by bilinear weights on the sensor
//!   rectangle, so the four forces sum to the sole force and their weighted centre is the
//!   centre of pressure (clamped to the sensor rectangle, as real FSRs cannot see a centre of
//!   pressure outside them). Values are reported in kilograms (N / 9.80665) as LoLA does;
//! * IMU: accelerometer = specific force `R^T (a - g)` in the torso frame (m/s², +9.81 on z when
//!   upright and still; `a` is the acceleration of the accelerometer point averaged over the
//!   tick), gyroscope = torso angular velocity in the torso frame (rad/s), torso angles =
//!   `[roll, pitch]` of the torso's Z-Y-X Euler angles (rad, zero upright);
//! * noise: independent zero-mean Gaussian samples from a SplitMix64 stream seeded by
//!   [`SensorNoise::seed`]: the same seed gives the same samples (bit for bit).

use crate::gait::FsrLayout;
use crate::spatial::{Quat, Vec3};

/// Standard deviations of the simulated sensor noise (zero: no noise).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorNoise {
    /// Seed of the noise stream.
    pub seed: u64,
    /// Per FSR (kg).
    pub fsr_sd_kg: f64,
    /// Per accelerometer axis (m/s²).
    pub accelerometer_sd_mps2: f64,
    /// Per gyroscope axis (rad/s).
    pub gyroscope_sd_radps: f64,
    /// Per torso angle (rad).
    pub torso_angle_sd_rad: f64,
    /// Per joint encoder (rad).
    pub joint_sd_rad: f64,
}

impl Default for SensorNoise {
    /// No noise.
    fn default() -> Self {
        Self {
            seed: 1,
            fsr_sd_kg: 0.0,
            accelerometer_sd_mps2: 0.0,
            gyroscope_sd_radps: 0.0,
            torso_angle_sd_rad: 0.0,
            joint_sd_rad: 0.0,
        }
    }
}

impl SensorNoise {
    /// Noise of the order of a real NAO's sensors (FSR 0.02 kg, accelerometer 0.05 m/s²,
    /// gyroscope 0.005 rad/s, angles 0.002 rad, encoders 0.001 rad).
    pub fn nao_like(seed: u64) -> Self {
        Self {
            seed,
            fsr_sd_kg: 0.02,
            accelerometer_sd_mps2: 0.05,
            gyroscope_sd_radps: 0.005,
            torso_angle_sd_rad: 0.002,
            joint_sd_rad: 0.001,
        }
    }
}

/// Seeded Gaussian noise source (SplitMix64 + Box-Muller).
#[derive(Debug, Clone)]
pub struct NoiseRng {
    state: u64,
    spare: Option<f64>,
}

impl NoiseRng {
    /// A stream from `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            state: seed,
            spare: None,
        }
    }

    fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in (0, 1).
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// Standard normal sample.
    pub fn gaussian(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let u1 = self.uniform();
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }

    /// `sd` times a standard normal sample (no draw when `sd` is 0).
    pub fn sample(&mut self, sd: f64) -> f64 {
        if sd > 0.0 {
            sd * self.gaussian()
        } else {
            0.0
        }
    }
}

/// Splits a sole's normal force `total_n` with centre of pressure `cop_in_foot` (ankle frame
/// x, y, m) over four sensors at `sensors_in_foot` (FL, FR, RL, RR); returns newtons.
pub fn distribute_to_fsr(
    total_n: f64,
    cop_in_foot: [f64; 2],
    sensors_in_foot: &[[f64; 3]; 4],
) -> [f64; 4] {
    if total_n <= 0.0 {
        return [0.0; 4];
    }
    let [fl, fr, rl, rr] = sensors_in_foot;
    let x_front = 0.5 * (fl[0] + fr[0]);
    let x_rear = 0.5 * (rl[0] + rr[0]);
    let y_left = 0.5 * (fl[1] + rl[1]);
    let y_right = 0.5 * (fr[1] + rr[1]);
    let wx = if (x_front - x_rear).abs() > 1e-9 {
        ((cop_in_foot[0] - x_rear) / (x_front - x_rear)).clamp(0.0, 1.0)
    } else {
        0.5
    };
    let wy = if (y_left - y_right).abs() > 1e-9 {
        ((cop_in_foot[1] - y_right) / (y_left - y_right)).clamp(0.0, 1.0)
    } else {
        0.5
    };
    [
        total_n * wx * wy,
        total_n * wx * (1.0 - wy),
        total_n * (1.0 - wx) * wy,
        total_n * (1.0 - wx) * (1.0 - wy),
    ]
}

/// Sensor positions of one foot from the layout (`left = true` for the left foot).
pub fn fsr_positions(layout: &FsrLayout, left: bool) -> [[f64; 3]; 4] {
    if left {
        layout.left_in_foot_m
    } else {
        layout.right_in_foot_m
    }
}

/// Torso `[roll, pitch]` (rad) of `world_from_torso` (Z-Y-X Euler angles).
pub fn torso_angles_rad(world_from_torso: &Quat) -> [f64; 2] {
    let (roll, pitch, _yaw) = world_from_torso.euler_angles();
    [roll, pitch]
}

/// Accelerometer reading (torso frame, m/s²) from the world acceleration of the sensor point.
pub fn specific_force_in_torso(
    world_from_torso: &Quat,
    accel_in_world: &Vec3,
    gravity_m_s2: f64,
) -> Vec3 {
    let g = Vec3::new(0.0, 0.0, -gravity_m_s2);
    world_from_torso.inverse() * (accel_in_world - g)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fsr_split_keeps_sum_and_centre() {
        let layout = FsrLayout::default();
        let s = fsr_positions(&layout, true);
        let cop = [0.03, 0.01];
        let f = distribute_to_fsr(50.0, cop, &s);
        let sum: f64 = f.iter().sum();
        assert!((sum - 50.0).abs() < 1e-12);
        // Weighted centre on the idealised rectangle.
        let xf = 0.5 * (s[0][0] + s[1][0]);
        let xr = 0.5 * (s[2][0] + s[3][0]);
        let yl = 0.5 * (s[0][1] + s[2][1]);
        let yr = 0.5 * (s[1][1] + s[3][1]);
        let x = ((f[0] + f[1]) * xf + (f[2] + f[3]) * xr) / sum;
        let y = ((f[0] + f[2]) * yl + (f[1] + f[3]) * yr) / sum;
        assert!((x - cop[0]).abs() < 1e-12 && (y - cop[1]).abs() < 1e-12);
        // Outside the rectangle: clamped onto the front-left sensor.
        let f = distribute_to_fsr(10.0, [0.2, 0.2], &s);
        assert!((f[0] - 10.0).abs() < 1e-12 && f[1].abs() < 1e-12);
        assert_eq!(distribute_to_fsr(-1.0, cop, &s), [0.0; 4]);
    }

    #[test]
    fn noise_is_seeded_and_roughly_normal() {
        let mut a = NoiseRng::new(7);
        let mut b = NoiseRng::new(7);
        let mut c = NoiseRng::new(8);
        let xa: Vec<f64> = (0..2000).map(|_| a.gaussian()).collect();
        let xb: Vec<f64> = (0..2000).map(|_| b.gaussian()).collect();
        let xc: Vec<f64> = (0..2000).map(|_| c.gaussian()).collect();
        assert_eq!(xa, xb);
        assert_ne!(xa, xc);
        let mean = xa.iter().sum::<f64>() / 2000.0;
        let var = xa.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 2000.0;
        assert!(mean.abs() < 0.1, "{mean}");
        assert!((var - 1.0).abs() < 0.1, "{var}");
        assert_eq!(a.sample(0.0), 0.0);
    }

    #[test]
    fn imu_upright_and_tilted() {
        let q = Quat::identity();
        let f = specific_force_in_torso(&q, &Vec3::zeros(), 9.81);
        assert!((f - Vec3::new(0.0, 0.0, 9.81)).norm() < 1e-12);
        let tilt = Quat::from_euler_angles(0.1, -0.2, 0.3);
        let a = torso_angles_rad(&tilt);
        assert!((a[0] - 0.1).abs() < 1e-12 && (a[1] + 0.2).abs() < 1e-12);
        // Pitched forward (positive pitch about y): gravity shows on -x of the torso.
        let pitch = Quat::from_euler_angles(0.0, 0.3, 0.0);
        let f = specific_force_in_torso(&pitch, &Vec3::zeros(), 9.81);
        assert!(f.x < -1.0, "{f}");
    }
}
