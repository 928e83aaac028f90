//! Spatial conventions and aliases, the one place they live.
//!
//! * Units: metres, seconds, radians, kilograms, newtons.
//! * World frame: Z up, X forward, right-handed. The human model uses the same frame.
//! * Transforms are named `a_from_b`: `world_from_foot * p_in_foot = p_in_world`.
//! * Points carry their frame in the name: `com_in_world`, `zmp_in_world`.

use nalgebra as na;

/// 3D vector in metres (or m/s, m/s², depending on the name).
pub type Vec3 = na::Vector3<f64>;
/// 2D vector in metres (ground-plane quantities: ZMP, support polygon).
pub type Vec2 = na::Vector2<f64>;
/// Unit quaternion: a rotation.
pub type Quat = na::UnitQuaternion<f64>;
/// Rigid transform `a_from_b`.
pub type Iso3 = na::Isometry3<f64>;

/// Standard gravity in m/s².
pub const GRAVITY_M_S2: f64 = 9.81;

/// Rotation taking a Y-up frame (BVH, most animation tools) to the Z-up world frame.
///
/// Y-up files are taken with X left/right, Y up and Z forward (the subject walks along
/// +Z or -Z; heading does not matter); the mapping `(x, y, z) -> (z, x, y)` keeps the
/// frame right-handed.
pub fn zup_from_yup() -> Quat {
    let m = na::Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
    Quat::from_rotation_matrix(&na::Rotation3::from_matrix_unchecked(m))
}

/// Applies [`zup_from_yup`] to a vector.
pub fn yup_to_zup(v: Vec3) -> Vec3 {
    Vec3::new(v.z, v.x, v.y)
}

/// Heading (yaw about world Z) of a rotation, from its X axis projected on the ground.
pub fn heading_rad(q: &Quat) -> f64 {
    let x = q * Vec3::x();
    x.y.atan2(x.x)
}

/// The heading halfway between two headings, along the shorter way round (rad): the plain
/// mean of +3.1 and -3.1 is 0, half a turn from both; this is ±π.
/// Headings less than half a turn apart (as [`heading_rad`] gives them) have exactly their
/// plain mean.
pub fn mid_heading_rad(a_rad: f64, b_rad: f64) -> f64 {
    let mean = 0.5 * (a_rad + b_rad);
    if (b_rad - a_rad).abs() <= std::f64::consts::PI {
        mean
    } else {
        wrap_angle_rad(mean + std::f64::consts::PI)
    }
}

/// Smallest signed angle difference `a - b`, wrapped to (-π, π].
pub fn wrap_angle_rad(a: f64) -> f64 {
    let mut x = a % std::f64::consts::TAU;
    if x > std::f64::consts::PI {
        x -= std::f64::consts::TAU;
    } else if x <= -std::f64::consts::PI {
        x += std::f64::consts::TAU;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zup_from_yup_matches_vector_map() {
        let v = Vec3::new(1.0, 2.0, 3.0);
        let a = zup_from_yup() * v;
        let b = yup_to_zup(v);
        assert!((a - b).norm() < 1e-12, "{a} vs {b}");
        // Up stays up.
        assert!((zup_from_yup() * Vec3::y() - Vec3::z()).norm() < 1e-12);
    }

    #[test]
    fn wrap_angle_stays_in_range() {
        for k in -20..20 {
            let a = f64::from(k) * 0.7;
            let w = wrap_angle_rad(a);
            assert!(w > -std::f64::consts::PI - 1e-12 && w <= std::f64::consts::PI + 1e-12);
            assert!(
                ((a - w) / std::f64::consts::TAU).fract().abs() < 1e-9
                    || ((a - w) / std::f64::consts::TAU).fract().abs() > 1.0 - 1e-9
            );
        }
    }

    #[test]
    fn the_mid_heading_goes_the_shorter_way_round() {
        let pi = std::f64::consts::PI;
        assert!((mid_heading_rad(0.1, 0.3) - 0.2).abs() < 1e-12);
        assert!((mid_heading_rad(-0.3, 0.1) + 0.1).abs() < 1e-12);
        // Either side of ±π: the mid heading is ±π, not 0.
        let m = mid_heading_rad(pi - 0.02, -pi + 0.04);
        assert!(wrap_angle_rad(m - (-pi + 0.01)).abs() < 1e-12, "{m}");
        let m = mid_heading_rad(-pi + 0.02, pi - 0.04);
        assert!(wrap_angle_rad(m - (pi - 0.01)).abs() < 1e-12, "{m}");
        // Headings as `heading_rad` gives them, in (-π, π]: half way along the shorter arc.
        for k in 0..200 {
            let a = wrap_angle_rad(f64::from(k) * 0.37 - 9.0);
            let b = wrap_angle_rad(a + 3.0 * (f64::from(k) * 0.11).sin());
            let m = mid_heading_rad(a, b);
            let d = wrap_angle_rad(b - a);
            assert!(wrap_angle_rad(m - a - 0.5 * d).abs() < 1e-9, "{a} {b}: {m}");
            assert!(wrap_angle_rad(m - mid_heading_rad(b, a)).abs() < 1e-9);
        }
    }
}
