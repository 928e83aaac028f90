//! Renderer-independent description of what one frame of the 3D views contains: per
//! view a camera, a pixel rectangle and instance lists (bones, spheres, boxes, blended
//! ground overlays, blob shadows). Built on the CPU every frame into reused buffers
//! (`clear` keeps capacity), drawn by [`super::renderer::SceneRenderer`].

use glam::Vec3;

use super::camera::OrbitCamera;
use super::gpu::{BoneInstance, BoxInstance, FlatVertex, SphereInstance, MAX_BLOBS};

/// Height of ground overlays above z = 0, metres (avoids z-fighting with the grid).
pub const OVERLAY_LIFT_M: f32 = 0.003;

/// Instances of one view.
#[derive(Clone, Debug, Default)]
pub struct ViewScene {
    pub bones: Vec<BoneInstance>,
    pub spheres: Vec<SphereInstance>,
    pub boxes: Vec<BoxInstance>,
    /// Blended triangles (triangle list) on or above the ground.
    pub flat: Vec<FlatVertex>,
    /// Blob shadows: centre x, y, radius, darkness (only the first `MAX_BLOBS` are drawn).
    pub blobs: Vec<[f32; 4]>,
    /// Centre of the ground square, metres.
    pub ground_centre: [f32; 2],
}

impl ViewScene {
    /// Empties every list, keeping the allocations.
    pub fn clear(&mut self) {
        self.bones.clear();
        self.spheres.clear();
        self.boxes.clear();
        self.flat.clear();
        self.blobs.clear();
    }

    /// Adds a bone (cylinder) between two points.
    pub fn bone(&mut self, a: Vec3, b: Vec3, radius_m: f32, color: [f32; 4]) {
        self.bones.push(BoneInstance {
            start_radius: [a.x, a.y, a.z, radius_m],
            end: [b.x, b.y, b.z, 0.0],
            color,
        });
    }

    /// Adds a sphere.
    pub fn sphere(&mut self, centre: Vec3, radius_m: f32, color: [f32; 4]) {
        self.spheres.push(SphereInstance {
            centre_radius: [centre.x, centre.y, centre.z, radius_m],
            color,
        });
    }

    /// Adds an oriented box: `axes` are the box's unit axes in the world (right-handed),
    /// `half_extents_m` along them.
    pub fn oriented_box(
        &mut self,
        centre: Vec3,
        axes: [Vec3; 3],
        half_extents_m: Vec3,
        color: [f32; 4],
    ) {
        let [x, y, z] = axes;
        self.boxes.push(BoxInstance {
            axis_x: [x.x, x.y, x.z, half_extents_m.x],
            axis_y: [y.x, y.y, y.z, half_extents_m.y],
            axis_z: [z.x, z.y, z.z, half_extents_m.z],
            centre: [centre.x, centre.y, centre.z, 0.0],
            color,
        });
    }

    /// Adds a blob shadow on the ground.
    pub fn blob(&mut self, centre_xy: [f32; 2], radius_m: f32, darkness: f32) {
        if self.blobs.len() < MAX_BLOBS {
            self.blobs
                .push([centre_xy[0], centre_xy[1], radius_m, darkness]);
        }
    }

    /// Adds one blended triangle.
    pub fn triangle(&mut self, p: [Vec3; 3], color: [f32; 4]) {
        for v in p {
            self.flat.push(FlatVertex {
                position: [v.x, v.y, v.z],
                color,
            });
        }
    }

    /// Adds a convex polygon on the ground (fan from the first vertex), lifted by
    /// [`OVERLAY_LIFT_M`] plus `extra_lift_m`.
    pub fn ground_polygon(&mut self, points_xy: &[[f32; 2]], extra_lift_m: f32, color: [f32; 4]) {
        let z = OVERLAY_LIFT_M + extra_lift_m;
        let Some(first) = points_xy.first() else {
            return;
        };
        let p0 = Vec3::new(first[0], first[1], z);
        for w in points_xy.windows(2).skip(1) {
            let p1 = Vec3::new(w[0][0], w[0][1], z);
            let p2 = Vec3::new(w[1][0], w[1][1], z);
            self.triangle([p0, p1, p2], color);
        }
    }

    /// Adds a ribbon of `width_m` along the ground between two points; colour fades
    /// from `color_a` to `color_b`.
    pub fn ground_segment(
        &mut self,
        a_xy: [f32; 2],
        b_xy: [f32; 2],
        width_m: f32,
        extra_lift_m: f32,
        color_a: [f32; 4],
        color_b: [f32; 4],
    ) {
        let z = OVERLAY_LIFT_M + extra_lift_m;
        let a = Vec3::new(a_xy[0], a_xy[1], z);
        let b = Vec3::new(b_xy[0], b_xy[1], z);
        let d = b - a;
        if d.length_squared() < 1e-12 {
            return;
        }
        let side = Vec3::new(-d.y, d.x, 0.0).normalize() * (0.5 * width_m);
        let v = |p: Vec3, color: [f32; 4]| FlatVertex {
            position: [p.x, p.y, p.z],
            color,
        };
        self.flat.extend_from_slice(&[
            v(a - side, color_a),
            v(b - side, color_b),
            v(b + side, color_b),
            v(a - side, color_a),
            v(b + side, color_b),
            v(a + side, color_a),
        ]);
    }

    /// Closed outline of a polygon on the ground.
    pub fn ground_outline(
        &mut self,
        points_xy: &[[f32; 2]],
        width_m: f32,
        extra_lift_m: f32,
        color: [f32; 4],
    ) {
        let n = points_xy.len();
        for i in 0..n {
            if let (Some(a), Some(b)) = (points_xy.get(i), points_xy.get((i + 1) % n)) {
                self.ground_segment(*a, *b, width_m, extra_lift_m, color, color);
            }
        }
    }

    /// A flat disc marker on the ground.
    pub fn ground_disc(
        &mut self,
        centre_xy: [f32; 2],
        radius_m: f32,
        extra_lift_m: f32,
        color: [f32; 4],
    ) {
        const N: usize = 20;
        let z = OVERLAY_LIFT_M + extra_lift_m;
        let c = Vec3::new(centre_xy[0], centre_xy[1], z);
        for i in 0..N {
            let a0 = i as f32 / N as f32 * std::f32::consts::TAU;
            let a1 = (i + 1) as f32 / N as f32 * std::f32::consts::TAU;
            let p0 = c + radius_m * Vec3::new(a0.cos(), a0.sin(), 0.0);
            let p1 = c + radius_m * Vec3::new(a1.cos(), a1.sin(), 0.0);
            self.triangle([c, p0, p1], color);
        }
    }
}

/// One view: a pixel rectangle of the target, its camera and contents.
#[derive(Clone, Debug)]
pub struct ViewSpec {
    /// x, y, width, height in target pixels (y down).
    pub rect_px: [u32; 4],
    pub camera: OrbitCamera,
    pub scene: ViewScene,
}

/// Colours of the 3D views (linear RGB).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct SceneStyle {
    pub background: [f32; 4],
    pub ground: [f32; 4],
    /// Grid line strength, 0..1.
    pub grid_strength: f32,
    /// Minor grid cell, metres.
    pub grid_cell_m: f32,
}

/// Everything one frame draws.
#[derive(Clone, Debug)]
pub struct FrameSpec {
    /// Target size in pixels.
    pub size_px: [u32; 2],
    pub style: SceneStyle,
    pub views: Vec<ViewSpec>,
}
