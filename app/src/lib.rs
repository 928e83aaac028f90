//! # mimic-workbench
//!
//! The egui/wgpu desktop workbench of Mimic: watch a human clip and the NAO side by side
//! or overlaid while the core control loop imitates it (simulated NAO or LoLA, on its own
//! thread), scrub the timeline with its observed/predicted/ground-truth stance bands, tune
//! the runtime parameters live, inspect the primitive HMMs, and render headless snapshots
//! through the same renderer.
//!
//! Map:
//! * [`state`]: UI-independent state (clip, playhead, selection, parameter edit buffer,
//!   the control-loop link and its traces);
//! * [`control`]: the core runtime on its own thread, channels to and from the UI;
//! * [`analysis`]: offline retargeting and primitive prediction over the loaded clip;
//! * [`live`]: the live MVN stream input (receiver thread, packet statistics, rate);
//! * [`remote`]: the workbench as the robot's remote (telemetry in, requests and snapshots
//!   out, over the channel of `mimic run --remote`);
//! * [`learn`]: *learn this walk*, a primitive of the person in front of the sensors;
//! * [`panels`]: one file per panel behind [`panels::Panel`];
//! * [`viewport`]: camera, scene description, GPU types and the wgpu renderer
//!   (WGSL in `shaders/`);
//! * [`robot_view`]: robot link poses from the core kinematics and generated link shapes;
//! * [`snapshot`]: headless device, readback and PNG output;
//! * [`theme`]: colours and spacing; [`app`]: the eframe application; [`cli`]: arguments.
//!
//! Conventions: metres, seconds, radians; world Z up, X forward.

pub mod analysis;
pub mod app;
pub mod cli;
pub mod control;
pub mod export;
pub mod learn;
pub mod live;
pub mod panels;
pub mod remote;
pub mod robot_view;
pub mod snapshot;
pub mod state;
pub mod theme;
pub mod viewport;

pub use app::WorkbenchApp;
pub use state::WorkbenchState;
