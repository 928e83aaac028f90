//! # mimic-workbench
//!
//! The egui/wgpu desktop workbench of Mimic: watch a human clip and the NAO side by side
//! or overlaid, scrub the timeline with its stance bands, tune stance thresholds live,
//! inspect the robot model, and render headless snapshots through the same renderer.
//!
//! Map:
//! * [`state`]: UI-independent state (clip, playhead, selection, parameter edit buffer);
//! * [`panels`]: one file per panel behind [`panels::Panel`];
//! * [`viewport`]: camera, scene description, GPU types and the wgpu renderer
//!   (WGSL in `shaders/`);
//! * [`robot_view`]: robot link poses from the core kinematics and generated link shapes;
//! * [`snapshot`]: headless device, readback and PNG output;
//! * [`theme`]: colours and spacing; [`app`]: the eframe application; [`cli`]: arguments.
//!
//! Conventions: metres, seconds, radians; world Z up, X forward.

pub mod app;
pub mod cli;
pub mod panels;
pub mod robot_view;
pub mod snapshot;
pub mod state;
pub mod theme;
pub mod viewport;

pub use app::WorkbenchApp;
pub use state::WorkbenchState;
