//! GPU buffer types shared with the WGSL shaders in `shaders/`.
//!
//! Every struct is `repr(C)`, `Pod`, and padded to 16-byte multiples so that the Rust
//! layout equals the WGSL layout (checked against naga's layouter in the shader tests).
//! Positions are world metres (Z up) as `f32`; colours are linear RGB with alpha.

use bytemuck::{Pod, Zeroable};

/// Maximum number of soft ground shadows per view (WGSL `MAX_BLOBS`).
pub const MAX_BLOBS: usize = 16;

/// Per-view uniforms (WGSL `Globals` in `common.wgsl`).
#[repr(C)]
#[derive(Copy, Clone, Debug, Pod, Zeroable)]
pub struct Globals {
    /// Clip-from-world matrix, column major.
    pub view_proj: [[f32; 4]; 4],
    /// Eye position in the world (w unused).
    pub eye: [f32; 4],
    /// Unit vector towards the key light; w: ambient strength.
    pub light: [f32; 4],
    /// Grid centre x, y; half size of the ground square; minor cell size (m).
    pub ground: [f32; 4],
    /// Ground colour (linear rgb) and grid line strength.
    pub ground_color: [f32; 4],
    /// Background colour (linear rgb) and fog start distance (m).
    pub fog: [f32; 4],
    /// x: blobs in use.
    pub counts: [u32; 4],
    /// Soft ground shadows: centre x, y, radius (m), darkness.
    pub blobs: [[f32; 4]; MAX_BLOBS],
}

/// Vertex of the lit unit meshes (cylinder, sphere, cube).
#[repr(C)]
#[derive(Copy, Clone, Debug, Pod, Zeroable, PartialEq)]
pub struct MeshVertex {
    pub position: [f32; 3],
    pub normal: [f32; 3],
}

/// A bone: a cylinder from `start` to `end` with radius `start_radius[3]`.
#[repr(C)]
#[derive(Copy, Clone, Debug, Pod, Zeroable, PartialEq)]
pub struct BoneInstance {
    /// Start point (xyz) and radius (w), metres.
    pub start_radius: [f32; 4],
    /// End point (xyz; w unused).
    pub end: [f32; 4],
    pub color: [f32; 4],
}

/// A sphere: joint, head or marker.
#[repr(C)]
#[derive(Copy, Clone, Debug, Pod, Zeroable, PartialEq)]
pub struct SphereInstance {
    /// Centre (xyz) and radius (w), metres.
    pub centre_radius: [f32; 4],
    pub color: [f32; 4],
}

/// An oriented box: unit axes with half extents in w, and the centre.
#[repr(C)]
#[derive(Copy, Clone, Debug, Pod, Zeroable, PartialEq)]
pub struct BoxInstance {
    pub axis_x: [f32; 4],
    pub axis_y: [f32; 4],
    pub axis_z: [f32; 4],
    /// Centre (xyz; w unused).
    pub centre: [f32; 4],
    pub color: [f32; 4],
}

/// Vertex of the unlit, blended overlay triangles.
#[repr(C)]
#[derive(Copy, Clone, Debug, Pod, Zeroable, PartialEq)]
pub struct FlatVertex {
    pub position: [f32; 3],
    pub color: [f32; 4],
}

/// Vertex buffer layout of [`MeshVertex`] (locations 0 and 1).
pub const MESH_VERTEX_ATTRIBUTES: [wgpu::VertexAttribute; 2] =
    wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3];
/// Instance attributes of [`BoneInstance`] (locations 2–4).
pub const BONE_ATTRIBUTES: [wgpu::VertexAttribute; 3] =
    wgpu::vertex_attr_array![2 => Float32x4, 3 => Float32x4, 4 => Float32x4];
/// Instance attributes of [`SphereInstance`] (locations 2–3).
pub const SPHERE_ATTRIBUTES: [wgpu::VertexAttribute; 2] =
    wgpu::vertex_attr_array![2 => Float32x4, 3 => Float32x4];
/// Instance attributes of [`BoxInstance`] (locations 2–6).
pub const BOX_ATTRIBUTES: [wgpu::VertexAttribute; 5] = wgpu::vertex_attr_array![
    2 => Float32x4, 3 => Float32x4, 4 => Float32x4, 5 => Float32x4, 6 => Float32x4
];
/// Vertex attributes of [`FlatVertex`] (locations 0 and 1).
pub const FLAT_ATTRIBUTES: [wgpu::VertexAttribute; 2] =
    wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x4];

/// Linear-RGB colour from an sRGB `egui::Color32`-style byte quadruple.
pub fn linear_from_srgba(c: [u8; 4]) -> [f32; 4] {
    let f = |u: u8| {
        let x = f32::from(u) / 255.0;
        if x <= 0.04045 {
            x / 12.92
        } else {
            ((x + 0.055) / 1.055).powf(2.4)
        }
    };
    [f(c[0]), f(c[1]), f(c[2]), f32::from(c[3]) / 255.0]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_padded() {
        assert_eq!(std::mem::size_of::<Globals>(), 416);
        assert_eq!(std::mem::size_of::<Globals>() % 16, 0);
        assert_eq!(std::mem::size_of::<BoneInstance>(), 48);
        assert_eq!(std::mem::size_of::<SphereInstance>(), 32);
        assert_eq!(std::mem::size_of::<BoxInstance>(), 80);
        assert_eq!(std::mem::size_of::<MeshVertex>(), 24);
        assert_eq!(std::mem::size_of::<FlatVertex>(), 28);
    }

    #[test]
    fn srgb_conversion_round_numbers() {
        assert_eq!(linear_from_srgba([0, 0, 0, 255]), [0.0, 0.0, 0.0, 1.0]);
        let w = linear_from_srgba([255, 255, 255, 0]);
        assert!((w[0] - 1.0).abs() < 1e-6 && w[3] == 0.0);
        let mid = linear_from_srgba([188, 188, 188, 255]);
        assert!((mid[0] - 0.5).abs() < 0.01, "{mid:?}");
    }
}
