//! # mimic-core
//!
//! Headless core of Mimic, real-time whole-body human motion imitation by the NAO humanoid.
//! No GUI or GPU dependency: it runs on the robot as well as on a desktop.
//!
//! Crate map (dependencies point one way, top to bottom):
//! * [`spatial`]: units, frames and transform naming conventions;
//! * [`gait`]: the shared gait vocabulary, one left/right [`gait::Side`] and the [`gait::Stance`];
//! * [`mocap`]: motion input (BVH, MVNX, C3D/TRC, live MVN stream), the canonical human, stance;
//! * [`hmm`]: generic hidden Markov models, temporal GMR, model files;
//! * [`kinematics`]: robot model from URDF, forward kinematics, Jacobians, centre of mass,
//!   closed-loop inverse kinematics (CLIK);
//! * [`primitives`]: motion primitives from human features, recognition and prediction;
//! * [`retarget`]: kinematic mapping of the human onto a robot;
//! * [`balance`]: LIPM, ZMP preview control, stance-phase planner, feedback, whole body;
//! * [`net`]: the allow-list every network input goes through (one admitted peer);
//! * [`robot`]: capability traits, LoLA (NAO V6), mock LoLA server, safety layer;
//! * [`sim`]: physics-simulated NAO behind the same traits;
//! * [`runtime`]: the per-tick imitation pipeline;
//! * [`session`]: recording, replay and the run loop over a session.
//!
//! Conventions: SI units and radians, world Z up / X forward, right-handed, transforms
//! named `a_from_b`, time in seconds (f64) from the start of a clip or session.

pub mod balance;
pub mod gait;
pub mod hmm;
pub mod imitation;
pub mod kinematics;
pub mod mocap;
pub mod net;
pub mod primitives;
pub mod retarget;
pub mod robot;
pub mod runtime;
pub mod session;
#[cfg(feature = "sim")]
pub mod sim;
pub mod spatial;
