//! Retargeting: human motion → robot joint positions (source paper §3.1).
//!
//! * [`mapping`]: TOML mapping files (human segments → robot frames and chains), checked
//!   against a robot with typed errors;
//! * [`auto`]: a mapping inferred from the URDF tree alone (`--mapping auto`);
//! * [`normalise`]: motion descriptors rescaled to the robot's segment lengths (source paper eq. 8)
//!   with rotational offsets from a calibration pose;
//! * [`clik`]: closed-loop inverse kinematics that turns task-space targets (feet, centre
//!   of mass, torso orientation, hands, head) into joint positions within the robot's
//!   position and velocity limits;
//! * [`retargeter`]: the per-frame pipeline and the `mimic retarget` library function
//!   (joint trajectories CSV and a report).

pub mod auto;
pub mod mapping;
pub mod normalise;
pub mod retargeter;
