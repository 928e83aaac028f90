//! Physics-simulated NAO (rapier3d): the robot the balance controller is closed on when no real
//! robot is at hand.
//!
//! * [`world`]: builds the rapier world from a
//!   [`RobotModel`](crate::kinematics::RobotModel) (URDF inertials; torso and legs one
//!   multibody with revolute joints and implicit PD servos, the head and arms on impulse
//!   joints, each a multibody of its own; generated collision shapes, box soles, ground);
//! * [`nao`]: [`SimulatedNao`], the simulated robot behind the same
//!   [`RobotInterface`](crate::robot::RobotInterface) as the LoLA backend, stepping physics at
//!   [`SimConfig::physics_dt_s`] (1 kHz) inside each control tick of [`SimConfig::control_dt_s`]
//!   (100 Hz), plus ground-truth accessors for tests and a push disturbance (the balanced
//!   imitation pipeline closed on it is [`crate::runtime::simulate`]);
//! * [`sensors`]: FSRs (contact force split over the four sensor positions per sole), IMU,
//!   seeded Gaussian noise.
//!
//! Conventions: world Z up, X forward, ground plane z = 0; SI units, radians; joints in the LoLA
//! order of [`crate::robot::LOLA_JOINT_NAMES`]; FSRs in kg as LoLA reports them; the servo
//! model is `tau = kp (q_d - q) + kd (v_d - v)`, saturated at `stiffness * effort_max` (NAO's
//! stiffness is a torque-limit fraction), `kp = effort_max / servo_error_at_max_effort_rad`,
//! `kd = kp * servo_damping_time_s`. The simulation is deterministic: the same model, config,
//! commands and noise seed give the same states bit for bit.

pub mod nao;
pub mod sensors;
pub mod world;

pub use crate::robot::nao_stand_pose;
pub use nao::{Push, SimulatedNao};
pub use sensors::{NoiseRng, SensorNoise};
pub use world::RobotWorld;

use crate::gait::{FsrLayout, SoleGeometry};
use crate::kinematics::KinematicsError;

/// Longest physics step [`SimConfig::validate`] accepts (s).
pub const MAX_PHYSICS_DT_S: f64 = 0.02;

/// Errors of the simulator.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// A frame the simulator needs is not in the model.
    #[error("robot model has no frame {frame:?} needed by the simulator")]
    MissingFrame {
        /// Frame name.
        frame: String,
    },
    /// A LoLA joint is not in the model.
    #[error("robot model has no joint {joint:?} of the LoLA order")]
    MissingJoint {
        /// Joint name.
        joint: String,
    },
    /// Building the rapier multibody failed.
    #[error("cannot build simulated joint {joint:?}: {reason}")]
    Build {
        /// Joint name.
        joint: String,
        /// What went wrong.
        reason: &'static str,
    },
    /// A configuration value is out of range.
    #[error("invalid simulator configuration: {field} = {value} ({reason})")]
    InvalidConfig {
        /// Field name.
        field: &'static str,
        /// Value given.
        value: f64,
        /// What is wrong.
        reason: &'static str,
    },
    /// Kinematics failed (initial pose).
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
}

/// Simulator parameters (unknown fields are errors, missing ones take the defaults).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Physics step (s); default 0.001 (1 kHz).
    pub physics_dt_s: f64,
    /// Control period, time between two robot states (s); default 0.01 (100 Hz). Must be a
    /// whole multiple of `physics_dt_s`.
    pub control_dt_s: f64,
    /// rapier solver iterations per physics step (TGS substeps: each rebuilds the multibody
    /// mass matrices). Default 2 (5.7× faster than real time with the split articulation);
    /// 1 is 10× but the built single-leg clip's landing foot then rocks to 1.6 mm of the sole
    /// edge (7.5 mm with 2) and CMU 07_04 falls without prediction.
    pub solver_iterations: usize,
    /// Gravity (m/s²).
    pub gravity_m_s2: f64,
    /// Coulomb friction coefficient of every contact.
    pub friction: f64,
    /// Servo position error at which the torque reaches the effort limit (rad); sets `kp`.
    pub servo_error_at_max_effort_rad: f64,
    /// Servo damping time constant (s): `kd = kp * servo_damping_time_s`.
    pub servo_damping_time_s: f64,
    /// Feed the commanded position's finite-difference velocity to the servos.
    pub velocity_feedforward: bool,
    /// Reflected rotor inertia added to each joint (kg m²).
    pub armature_kg_m2: f64,
    /// Effort limit used when the URDF gives none (N m).
    pub default_effort_nm: f64,
    /// Mimic joints whose subtree is at least this heavy are simulated as coupled joints
    /// (NAO `RHipYawPitch`); lighter ones (fingers) are frozen into their parent (kg).
    pub min_coupled_subtree_mass_kg: f64,
    /// Joints simulated as impulse joints, each starting a multibody of its own (see
    /// [`world`]); an empty list gives one multibody for the whole robot.
    pub impulse_joints: Vec<String>,
    /// Mass floor of a body (kg).
    pub min_body_mass_kg: f64,
    /// Principal-inertia floor of a body (kg m²).
    pub min_inertia_kg_m2: f64,
    /// Radius of the generated link capsules (m).
    pub link_radius_m: f64,
    /// Sole rectangle (shared with the balance module).
    pub sole: SoleGeometry,
    /// Sole box thickness (m).
    pub sole_thickness_m: f64,
    /// FSR positions (shared with the balance module).
    pub fsr: FsrLayout,
    /// Left sole frame name.
    pub left_sole_frame: String,
    /// Right sole frame name.
    pub right_sole_frame: String,
    /// Torso (IMU body) frame name.
    pub torso_frame: String,
    /// Accelerometer frame name.
    pub imu_frame: String,
    /// Height of the soles above the ground at the start (m).
    pub initial_clearance_m: f64,
    /// Sensor noise.
    pub noise: SensorNoise,
    /// The robot has fallen when the torso origin is lower than this (m).
    pub fall_torso_height_m: f64,
    /// ... or the torso tilts more than this from upright (rad).
    pub fall_tilt_rad: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            physics_dt_s: 0.001,
            control_dt_s: 0.01,
            solver_iterations: 2,
            gravity_m_s2: crate::spatial::GRAVITY_M_S2,
            friction: 1.0,
            servo_error_at_max_effort_rad: 0.035,
            servo_damping_time_s: 0.02,
            velocity_feedforward: true,
            armature_kg_m2: 0.002,
            default_effort_nm: 1.0,
            min_coupled_subtree_mass_kg: 0.1,
            impulse_joints: ["HeadYaw", "LShoulderPitch", "RShoulderPitch"]
                .map(String::from)
                .to_vec(),
            min_body_mass_kg: 1e-3,
            min_inertia_kg_m2: 1e-6,
            link_radius_m: 0.02,
            sole: SoleGeometry::default(),
            sole_thickness_m: 0.01,
            fsr: FsrLayout::default(),
            left_sole_frame: "l_sole".to_string(),
            right_sole_frame: "r_sole".to_string(),
            torso_frame: "torso".to_string(),
            imu_frame: "ImuTorsoAccelerometer_frame".to_string(),
            initial_clearance_m: 0.0005,
            noise: SensorNoise::default(),
            fall_torso_height_m: 0.18,
            fall_tilt_rad: 0.9,
        }
    }
}

impl SimConfig {
    /// Checks ranges; returns the number of physics steps per control tick.
    ///
    /// # Errors
    /// [`SimError::InvalidConfig`] naming the field.
    pub fn validate(&self) -> Result<usize, SimError> {
        let positive = [
            ("physics_dt_s", self.physics_dt_s),
            ("control_dt_s", self.control_dt_s),
            (
                "servo_error_at_max_effort_rad",
                self.servo_error_at_max_effort_rad,
            ),
            ("link_radius_m", self.link_radius_m),
            ("sole_thickness_m", self.sole_thickness_m),
            ("min_body_mass_kg", self.min_body_mass_kg),
            ("min_inertia_kg_m2", self.min_inertia_kg_m2),
            ("default_effort_nm", self.default_effort_nm),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(SimError::InvalidConfig {
                    field,
                    value,
                    reason: "must be positive and finite",
                });
            }
        }
        let non_negative = [
            ("gravity_m_s2", self.gravity_m_s2),
            ("friction", self.friction),
            ("servo_damping_time_s", self.servo_damping_time_s),
            ("armature_kg_m2", self.armature_kg_m2),
            ("initial_clearance_m", self.initial_clearance_m),
        ];
        for (field, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(SimError::InvalidConfig {
                    field,
                    value,
                    reason: "must be non-negative and finite",
                });
            }
        }
        // Rigid-body integration of a 5 kg robot with 1-3 cm links is meaningless beyond a
        // few milliseconds a step (a 2000 s step made rapier's contact solver produce NaN
        // and panic); 20 ms is twice the coarsest step the simulator has been run at.
        if self.physics_dt_s > MAX_PHYSICS_DT_S {
            return Err(SimError::InvalidConfig {
                field: "physics_dt_s",
                value: self.physics_dt_s,
                reason: "must be at most 0.02 s",
            });
        }
        if self.solver_iterations == 0 {
            return Err(SimError::InvalidConfig {
                field: "solver_iterations",
                value: 0.0,
                reason: "must be at least 1",
            });
        }
        let ratio = self.control_dt_s / self.physics_dt_s;
        let steps = ratio.round();
        if steps < 1.0 || (ratio - steps).abs() > 1e-6 {
            return Err(SimError::InvalidConfig {
                field: "control_dt_s",
                value: self.control_dt_s,
                reason: "must be a whole multiple of physics_dt_s",
            });
        }
        self.sole.validate().map_err(|_| SimError::InvalidConfig {
            field: "sole",
            value: self.sole.length_m,
            reason: "invalid sole geometry",
        })?;
        // `steps` is a small positive whole number here.
        Ok(steps as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Regression: a property test's 2000 s physics step (with a 0.4 nm sole) passed
    /// validation and rapier's contact solver panicked on NaN in the first step.
    #[test]
    fn a_physics_step_of_seconds_is_refused() {
        let config = SimConfig {
            physics_dt_s: 2000.0,
            control_dt_s: 4000.0,
            ..SimConfig::default()
        };
        let e = config.validate().unwrap_err();
        assert!(
            matches!(
                e,
                SimError::InvalidConfig {
                    field: "physics_dt_s",
                    ..
                }
            ),
            "{e}"
        );
        SimConfig::default().validate().unwrap();
    }
}
