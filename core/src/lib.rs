//! # mimic-core
//!
//! Headless core of Mimic, real-time whole-body human motion imitation by the NAO humanoid.
//! No GUI or GPU dependency: it runs on the robot as well as on a desktop.
//!
//! Crate map (dependencies point one way, top to bottom):
//! * [`spatial`]: units, frames and transform naming conventions;
//! * [`mocap`]: motion input (BVH, MVNX, C3D/TRC, live MVN stream), the canonical human, stance.
//!
//! Conventions: SI units and radians, world Z up / X forward, right-handed, transforms
//! named `a_from_b`, time in seconds (f64) from the start of a clip or session.

pub mod balance;
pub mod hmm;
pub mod kinematics;
pub mod mocap;
pub mod primitives;
pub mod retarget;
pub mod robot;
pub mod runtime;
pub mod session;
pub mod sim;
pub mod spatial;
