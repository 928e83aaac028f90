//! The 3D views: orbit camera, scene description, GPU types, and the wgpu renderer that
//! both the window and the headless snapshot use.

pub mod build;
pub mod camera;
pub mod gpu;
pub mod mesh;
pub mod renderer;
pub mod scene;
