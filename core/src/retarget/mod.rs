//! Retargeting: closed-loop inverse kinematics ([`clik`]) that turns task-space targets
//! (feet, centre of mass, torso orientation, hands, head) into joint positions within
//! the robot's position and velocity limits.

pub mod clik;
