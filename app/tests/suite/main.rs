//! Workbench tests in one binary: UI, rendering, snapshots, live stream, frame time, the demo soak.

mod common;
mod demo_soak;
mod frame_time;
mod live;
mod render;
mod shaders;
mod ui;
