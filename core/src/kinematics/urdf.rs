//! URDF reading: the only module that sees `urdf-rs`. It converts the parsed document into
//! the neutral description that [`RobotModel`](super::RobotModel) validates, and turns
//! `urdf-rs` errors into [`KinematicsError::Parse`] (no `urdf-rs` type leaves this file).
//!
//! CRLF line endings, comments and elements the model does not use (`<visual>`,
//! `<collision>`, `<gazebo>`, `<transmission>`) are accepted.

use std::path::Path;

use super::model::{RawInertial, RawJoint, RawJointType, RawLink, RawRobot};
use super::KinematicsError;

/// Parses URDF text; `source_name` names it in errors.
pub(crate) fn parse_str(text: &str, source_name: &str) -> Result<RawRobot, KinematicsError> {
    // urdf-rs and its XML back ends are not known to panic, but a model loader must not
    // take the process down on a malformed file: a panic is turned into a parse error.
    let parsed = std::panic::catch_unwind(|| urdf_rs::read_from_string(text));
    let robot = match parsed {
        Ok(Ok(r)) => r,
        Ok(Err(e)) => {
            return Err(KinematicsError::Parse {
                source_name: source_name.to_owned(),
                message: e.to_string(),
            })
        }
        Err(_) => {
            return Err(KinematicsError::Parse {
                source_name: source_name.to_owned(),
                message: "the URDF parser failed on this input".to_owned(),
            })
        }
    };
    Ok(convert(&robot))
}

/// Reads and parses a URDF file.
pub(crate) fn parse_file(path: &Path) -> Result<RawRobot, KinematicsError> {
    let text = std::fs::read_to_string(path).map_err(|e| KinematicsError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    parse_str(&text, &path.display().to_string())
}

fn convert(robot: &urdf_rs::Robot) -> RawRobot {
    let links = robot
        .links
        .iter()
        .map(|l| {
            let i = &l.inertial;
            RawLink {
                name: l.name.clone(),
                inertial: RawInertial {
                    xyz: i.origin.xyz.0,
                    rpy: i.origin.rpy.0,
                    mass: i.mass.value,
                    inertia: [
                        i.inertia.ixx,
                        i.inertia.ixy,
                        i.inertia.ixz,
                        i.inertia.iyy,
                        i.inertia.iyz,
                        i.inertia.izz,
                    ],
                },
            }
        })
        .collect();
    let joints = robot
        .joints
        .iter()
        .map(|j| RawJoint {
            name: j.name.clone(),
            joint_type: match j.joint_type {
                urdf_rs::JointType::Revolute => RawJointType::Revolute,
                urdf_rs::JointType::Continuous => RawJointType::Continuous,
                urdf_rs::JointType::Prismatic => RawJointType::Prismatic,
                urdf_rs::JointType::Fixed => RawJointType::Fixed,
                urdf_rs::JointType::Floating => RawJointType::Other("floating".to_owned()),
                urdf_rs::JointType::Planar => RawJointType::Other("planar".to_owned()),
                urdf_rs::JointType::Spherical => RawJointType::Other("spherical".to_owned()),
            },
            parent: j.parent.link.clone(),
            child: j.child.link.clone(),
            xyz: j.origin.xyz.0,
            rpy: j.origin.rpy.0,
            axis: j.axis.xyz.0,
            limit: [
                j.limit.lower,
                j.limit.upper,
                j.limit.effort,
                j.limit.velocity,
            ],
            mimic: j
                .mimic
                .as_ref()
                .map(|m| (m.joint.clone(), m.multiplier, m.offset)),
        })
        .collect();
    RawRobot {
        name: robot.name.clone(),
        links,
        joints,
    }
}
