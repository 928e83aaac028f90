//! Foot soles, the support polygon and the centre of pressure from the NAO force sensors.
//!
//! Conventions:
//! * the *foot frame* is the robot's ankle frame (NAO `l_ankle` / `r_ankle`): X forward, Y left,
//!   Z up; `world_from_foot` maps it to the world. The sole plane is at `sole_z_in_foot_m`
//!   (NAO: -0.04511 m, the `L/RLeg_effector_fixedjoint` and FSR height);
//! * the sole is a rectangle `length_m × width_m` whose centre is *not* at the ankle: for the left
//!   foot it sits at `left_centre_in_foot_m`, the right foot is the mirror image (y negated);
//! * all polygon quantities are world XY (ground-plane projection, metres); polygons are convex
//!   and counter-clockwise; the signed distance is positive inside.
//!
//! NAO defaults (shared/data/SOURCES.md): the FSRs of the left foot are at FL (0.07025, 0.0299),
//! FR (0.07025, -0.0231), RL (-0.03025, 0.0299), RR (-0.02965, -0.0191) in the ankle frame
//! (right foot mirrored). The sole centre is taken as the centre of the FSR bounding box,
//! (0.02, 0.0034) for the left foot, with the NAO sole size of about 0.16 × 0.088 m.

use super::Foot;
pub use crate::gait::{FsrLayout, SoleError, SoleGeometry};
use crate::spatial::{Iso3, Vec2};

/// Largest number of polygon vertices (and of input points to [`SupportPolygon::hull`]).
pub const MAX_POLYGON_POINTS: usize = 16;

/// Errors of polygon construction and the centre of pressure.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SupportError {
    /// Fewer than three non-collinear points, or a non-finite point.
    #[error("support polygon from {points} points is degenerate (collinear or non-finite)")]
    Degenerate {
        /// Number of input points.
        points: usize,
    },
    /// More input points than [`MAX_POLYGON_POINTS`].
    #[error("support polygon from {points} points exceeds the capacity {MAX_POLYGON_POINTS}")]
    TooManyPoints {
        /// Number of input points.
        points: usize,
    },
    /// The sole or sensor geometry: a parameter out of range, or no contact.
    #[error(transparent)]
    Sole(#[from] SoleError),
}

fn cross(o: Vec2, a: Vec2, b: Vec2) -> f64 {
    (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
}

/// A convex polygon in world XY, counter-clockwise, stored inline (no allocation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupportPolygon {
    vertices: [Vec2; MAX_POLYGON_POINTS],
    len: usize,
}

impl SupportPolygon {
    /// Convex hull (Andrew's monotone chain) of up to [`MAX_POLYGON_POINTS`] points.
    ///
    /// # Errors
    /// [`SupportError::TooManyPoints`], [`SupportError::Degenerate`].
    pub fn hull(points: &[Vec2]) -> Result<Self, SupportError> {
        let n = points.len();
        if n > MAX_POLYGON_POINTS {
            return Err(SupportError::TooManyPoints { points: n });
        }
        if n < 3 || points.iter().any(|p| !(p.x.is_finite() && p.y.is_finite())) {
            return Err(SupportError::Degenerate { points: n });
        }
        let mut sorted = [Vec2::zeros(); MAX_POLYGON_POINTS];
        sorted[..n].copy_from_slice(points);
        sorted[..n].sort_unstable_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
        let mut hull = [Vec2::zeros(); 2 * MAX_POLYGON_POINTS];
        let mut k = 0usize;
        for &p in &sorted[..n] {
            while k >= 2 && cross(hull[k - 2], hull[k - 1], p) <= 0.0 {
                k -= 1;
            }
            hull[k] = p;
            k += 1;
        }
        let lower = k + 1;
        for &p in sorted[..n.saturating_sub(1)].iter().rev() {
            while k >= lower && cross(hull[k - 2], hull[k - 1], p) <= 0.0 {
                k -= 1;
            }
            hull[k] = p;
            k += 1;
        }
        let len = k.saturating_sub(1);
        if len < 3 {
            return Err(SupportError::Degenerate { points: n });
        }
        let mut vertices = [Vec2::zeros(); MAX_POLYGON_POINTS];
        vertices[..len].copy_from_slice(&hull[..len]);
        Ok(Self { vertices, len })
    }

    /// The support polygon of a stance: one sole in single support, the hull of both in double
    /// support.
    ///
    /// # Errors
    /// [`SupportError::Degenerate`] for non-finite transforms.
    pub fn of_stance(
        stance: super::Stance,
        sole: &SoleGeometry,
        world_from_left_foot: &Iso3,
        world_from_right_foot: &Iso3,
    ) -> Result<Self, SupportError> {
        let l = sole.corners_in_world(Foot::Left, world_from_left_foot);
        let r = sole.corners_in_world(Foot::Right, world_from_right_foot);
        match stance {
            super::Stance::LS => Self::hull(&l),
            super::Stance::RS => Self::hull(&r),
            super::Stance::DS => Self::hull(&[l[0], l[1], l[2], l[3], r[0], r[1], r[2], r[3]]),
        }
    }

    /// Vertices, counter-clockwise.
    pub fn vertices(&self) -> &[Vec2] {
        &self.vertices[..self.len]
    }

    /// Signed distance (m) from `p` to the polygon boundary: positive inside, negative outside.
    pub fn signed_distance_m(&self, p: Vec2) -> f64 {
        let v = self.vertices();
        let mut inside = true;
        let mut min_edge_line = f64::INFINITY;
        let mut min_seg = f64::INFINITY;
        for i in 0..v.len() {
            let a = v[i];
            let b = v[(i + 1) % v.len()];
            let e = b - a;
            let len = e.norm();
            if len <= 0.0 {
                continue;
            }
            let side = cross(a, b, p) / len;
            if side < 0.0 {
                inside = false;
            }
            min_edge_line = min_edge_line.min(side);
            let t = ((p - a).dot(&e) / (len * len)).clamp(0.0, 1.0);
            min_seg = min_seg.min((p - (a + e * t)).norm());
        }
        if inside {
            min_edge_line
        } else {
            -min_seg
        }
    }

    /// Whether `p` is inside or on the boundary.
    pub fn contains(&self, p: Vec2) -> bool {
        self.signed_distance_m(p) >= 0.0
    }

    /// Area centroid.
    pub fn centroid(&self) -> Vec2 {
        let v = self.vertices();
        let (mut a2, mut c) = (0.0, Vec2::zeros());
        for i in 0..v.len() {
            let (p, q) = (v[i], v[(i + 1) % v.len()]);
            let w = p.x * q.y - q.x * p.y;
            a2 += w;
            c += (p + q) * w;
        }
        if a2.abs() > 0.0 {
            c / (3.0 * a2)
        } else {
            v.iter().sum::<Vec2>() / v.len() as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::balance::Stance;
    use crate::spatial::{Quat, Vec3};

    fn square() -> SupportPolygon {
        SupportPolygon::hull(&[
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(1.0, 1.0),
            Vec2::new(0.0, 1.0),
            Vec2::new(0.5, 0.5),
        ])
        .unwrap()
    }

    #[test]
    fn hull_drops_interior_points_and_is_ccw() {
        let s = square();
        assert_eq!(s.vertices().len(), 4);
        let v = s.vertices();
        for i in 0..v.len() {
            assert!(cross(v[i], v[(i + 1) % 4], v[(i + 2) % 4]) > 0.0);
        }
        assert!((s.centroid() - Vec2::new(0.5, 0.5)).norm() < 1e-12);
    }

    #[test]
    fn signed_distance_inside_outside_corner() {
        let s = square();
        assert!((s.signed_distance_m(Vec2::new(0.5, 0.5)) - 0.5).abs() < 1e-12);
        assert!((s.signed_distance_m(Vec2::new(0.9, 0.5)) - 0.1).abs() < 1e-12);
        assert!((s.signed_distance_m(Vec2::new(1.3, 0.5)) + 0.3).abs() < 1e-12);
        // Outside a corner the distance is to the vertex.
        let d = s.signed_distance_m(Vec2::new(2.0, 2.0));
        assert!((d + 2.0_f64.sqrt()).abs() < 1e-12, "{d}");
        assert!(s.contains(Vec2::new(1.0, 0.3)));
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let line = [
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 1.0),
            Vec2::new(2.0, 2.0),
        ];
        assert!(matches!(
            SupportPolygon::hull(&line),
            Err(SupportError::Degenerate { points: 3 })
        ));
        assert!(SupportPolygon::hull(&[Vec2::zeros(); 17]).is_err());
        let nan = [
            Vec2::new(f64::NAN, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(0.0, 1.0),
        ];
        assert!(SupportPolygon::hull(&nan).is_err());
    }

    fn feet() -> (Iso3, Iso3) {
        (
            Iso3::translation(0.0, 0.05, 0.045_11),
            Iso3::translation(0.0, -0.05, 0.045_11),
        )
    }

    #[test]
    fn nao_double_support_polygon() {
        let sole = SoleGeometry::default();
        let (l, r) = feet();
        let ds = SupportPolygon::of_stance(Stance::DS, &sole, &l, &r).unwrap();
        // Outer edges: left y = 0.05 + 0.0034 + 0.044, x from -0.06 to 0.10.
        let ymax = ds.vertices().iter().map(|v| v.y).fold(f64::MIN, f64::max);
        let xmin = ds.vertices().iter().map(|v| v.x).fold(f64::MAX, f64::min);
        assert!((ymax - 0.0974).abs() < 1e-12, "{ymax}");
        assert!((xmin + 0.06).abs() < 1e-12);
        // Midpoint between the feet, 0.06 m from the front edge.
        let mid = Vec2::new(0.0, 0.0);
        assert!(ds.signed_distance_m(mid) > 0.05);
        let ls = SupportPolygon::of_stance(Stance::LS, &sole, &l, &r).unwrap();
        assert!(ls.signed_distance_m(mid) < 0.0);
        let c = sole.centre_in_world(Foot::Left, &l);
        assert!((c - Vec2::new(0.02, 0.0534)).norm() < 1e-12);
        assert!((ls.signed_distance_m(c) - 0.044).abs() < 1e-12);
    }

    #[test]
    fn rotated_foot_polygon_follows_the_yaw() {
        let sole = SoleGeometry::default();
        let l = Iso3::from_parts(
            nalgebra::Translation3::new(0.3, 0.1, 0.0),
            Quat::from_axis_angle(&Vec3::z_axis(), std::f64::consts::FRAC_PI_2),
        );
        let c = sole.centre_in_world(Foot::Left, &l);
        assert!((c - Vec2::new(0.3 - 0.0034, 0.1 + 0.02)).norm() < 1e-12);
        let poly = SupportPolygon::hull(&sole.corners_in_world(Foot::Left, &l)).unwrap();
        assert!((poly.signed_distance_m(c) - 0.044).abs() < 1e-12);
    }

    #[test]
    fn centre_of_pressure_weights_sensors() {
        let fsr = FsrLayout::default();
        let (l, r) = feet();
        // All load on the left front-left sensor.
        let cop = fsr
            .centre_of_pressure_in_world(&[10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], &l, &r)
            .unwrap();
        assert!((cop - Vec2::new(0.07025, 0.0799)).norm() < 1e-12);
        // Equal load on all sensors: mean of the 8 positions.
        let cop = fsr.centre_of_pressure_in_world(&[5.0; 8], &l, &r).unwrap();
        let mean_x = (0.07025 * 2.0 - 0.03025 - 0.02965) / 4.0;
        assert!((cop - Vec2::new(mean_x, 0.0)).norm() < 1e-12, "{cop}");
        assert!(matches!(
            fsr.centre_of_pressure_in_world(&[0.1; 8], &l, &r),
            Err(SoleError::NoContact { .. })
        ));
    }
}
