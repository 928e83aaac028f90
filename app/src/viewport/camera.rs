//! Orbit camera of a 3D view: it looks at `target_in_world` from `distance_m` away,
//! at azimuth `yaw_rad` (about world Z, 0 = looking from +X) and elevation `pitch_rad`
//! above the ground plane. World Z is up. Projection is right-handed perspective with
//! wgpu's [0, 1] depth range.

use glam::{Mat4, Vec3};

/// Elevation limits keep the camera above the ground and off the pole.
const PITCH_MIN_RAD: f32 = -0.05;
const PITCH_MAX_RAD: f32 = 1.45;
const DISTANCE_MIN_M: f32 = 0.3;
const DISTANCE_MAX_M: f32 = 30.0;

/// Orbit / pan / zoom camera with an optional follow target.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct OrbitCamera {
    pub target_in_world: Vec3,
    pub yaw_rad: f32,
    pub pitch_rad: f32,
    pub distance_m: f32,
    /// Vertical field of view.
    pub fov_y_rad: f32,
    /// Follow mode: the app moves `target_in_world` to the followed body every frame.
    pub follow: bool,
}

impl OrbitCamera {
    /// A camera framing a standing figure of `height_m` centred at `target_in_world`.
    pub fn framing(target_in_world: Vec3, height_m: f32) -> OrbitCamera {
        OrbitCamera {
            target_in_world,
            // Three-quarter view from the front-left of a figure facing +X.
            yaw_rad: 0.6,
            pitch_rad: 0.22,
            distance_m: (height_m * 2.2).clamp(DISTANCE_MIN_M, DISTANCE_MAX_M),
            fov_y_rad: 40f32.to_radians(),
            follow: true,
        }
    }

    /// Eye position.
    pub fn eye_in_world(&self) -> Vec3 {
        let (sy, cy) = self.yaw_rad.sin_cos();
        let (sp, cp) = self.pitch_rad.sin_cos();
        self.target_in_world + self.distance_m * Vec3::new(cp * cy, cp * sy, sp)
    }

    /// View matrix (camera from world).
    pub fn camera_from_world(&self) -> Mat4 {
        Mat4::look_at_rh(self.eye_in_world(), self.target_in_world, Vec3::Z)
    }

    /// Clip-from-world matrix for a viewport of the given aspect ratio (width / height).
    pub fn clip_from_world(&self, aspect: f32) -> Mat4 {
        let near = (self.distance_m * 0.02).max(0.01);
        let proj = Mat4::perspective_rh(self.fov_y_rad, aspect.max(1e-3), near, 200.0);
        proj * self.camera_from_world()
    }

    /// Orbits by a drag of (dx, dy) pixels.
    pub fn orbit(&mut self, dx_px: f32, dy_px: f32) {
        self.yaw_rad -= dx_px * 0.008;
        self.pitch_rad = (self.pitch_rad + dy_px * 0.008).clamp(PITCH_MIN_RAD, PITCH_MAX_RAD);
    }

    /// Pans the target in the view plane by a drag of (dx, dy) pixels in a view
    /// `height_px` high; turns follow mode off.
    pub fn pan(&mut self, dx_px: f32, dy_px: f32, height_px: f32) {
        let view = self.camera_from_world();
        let right = view.row(0).truncate();
        let up = view.row(1).truncate();
        let m_per_px = 2.0 * self.distance_m * (self.fov_y_rad * 0.5).tan() / height_px.max(1.0);
        self.target_in_world += (-dx_px * right + dy_px * up) * m_per_px;
        self.follow = false;
    }

    /// Zooms by `steps` (positive: closer).
    pub fn zoom(&mut self, steps: f32) {
        self.distance_m =
            (self.distance_m * (-steps * 0.1).exp()).clamp(DISTANCE_MIN_M, DISTANCE_MAX_M);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_projects_to_centre_and_up_is_up() {
        let cam = OrbitCamera::framing(Vec3::new(1.0, 2.0, 0.9), 1.8);
        let m = cam.clip_from_world(16.0 / 9.0);
        let c = m.project_point3(cam.target_in_world);
        assert!(c.x.abs() < 1e-4 && c.y.abs() < 1e-4, "{c}");
        assert!(c.z > 0.0 && c.z < 1.0);
        let above = m.project_point3(cam.target_in_world + Vec3::Z * 0.5);
        assert!(
            above.y > 0.1,
            "a point above the target is drawn higher: {above}"
        );
    }

    #[test]
    fn orbit_pan_zoom_respect_limits() {
        let mut cam = OrbitCamera::framing(Vec3::ZERO, 1.7);
        cam.orbit(0.0, 10_000.0);
        assert!(cam.pitch_rad <= PITCH_MAX_RAD);
        cam.zoom(1000.0);
        assert!((cam.distance_m - DISTANCE_MIN_M).abs() < 1e-6);
        let before = cam.target_in_world;
        cam.pan(100.0, 0.0, 500.0);
        assert!(!cam.follow);
        assert!((cam.target_in_world - before).length() > 1e-3);
    }
}
