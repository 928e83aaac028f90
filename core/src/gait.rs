//! The gait vocabulary every layer shares: a body side ([`Side`], also the robot's
//! [`crate::balance::Foot`]), the foot stance ([`Stance`]: double support, or the left or
//! the right foot supporting alone), and the robot's sole and foot-sensor geometry
//! ([`SoleGeometry`], [`FsrLayout`]; NAO defaults from the URDF's FSR frames: the left
//! foot's sensors at FL (0.07025, 0.0299), FR (0.07025, -0.0231), RL (-0.03025, 0.0299), RR
//! (-0.02965, -0.0191) in the ankle frame, the right foot mirrored; the sole centre at the
//! centre of their bounding box, (0.02, 0.0034), with NAO's sole of about 0.16 × 0.088 m). It sits at the bottom of the crate: the human model,
//! the balance stage, the simulator and the runtime all speak of sides and stances in these
//! types, and this module depends on none of them.
//!
//! `[left, right]` arrays everywhere in Mimic are indexed by [`Side::index`] (0 left, 1
//! right).

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::spatial::{Iso3, Vec2, Vec3};

/// Errors of the sole and sensor geometry.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SoleError {
    /// The feet carry (almost) no load, so there is no centre of pressure.
    #[error("no contact: total FSR force {total_force_n} N below {min_force_n} N")]
    NoContact {
        /// Sum of the sensor forces.
        total_force_n: f64,
        /// Threshold.
        min_force_n: f64,
    },
    /// A sole parameter is out of range.
    #[error("sole parameter {name} = {value} is out of range")]
    InvalidParameter {
        /// Field name.
        name: &'static str,
        /// Value.
        value: f64,
    },
}

/// A body side: the human's or the robot's left or right (foot, leg, arm).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Side {
    /// Left.
    Left,
    /// Right.
    Right,
}

impl Side {
    /// Both sides, left first (index 0 = left, 1 = right everywhere in Mimic).
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    /// 0 for left, 1 for right: the index in `[left, right]` arrays.
    pub fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }

    /// The other side.
    pub fn other(self) -> Side {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        }
    }
}

/// Foot stance of the human (or the robot).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
pub enum Stance {
    /// Double support.
    #[default]
    DS,
    /// Left foot supports alone.
    LS,
    /// Right foot supports alone.
    RS,
}

impl Stance {
    /// Integer code used as the discrete element of HMM feature vectors (DS 0, LS 1, RS 2).
    pub fn code(self) -> u8 {
        match self {
            Stance::DS => 0,
            Stance::LS => 1,
            Stance::RS => 2,
        }
    }

    /// Stance from its code.
    pub fn from_code(c: u8) -> Option<Stance> {
        match c {
            0 => Some(Stance::DS),
            1 => Some(Stance::LS),
            2 => Some(Stance::RS),
            _ => None,
        }
    }

    /// Stance from per-foot support (index 0 left, 1 right); `None` when neither supports.
    pub fn from_support(support: [bool; 2]) -> Option<Stance> {
        match support {
            [true, true] => Some(Stance::DS),
            [true, false] => Some(Stance::LS),
            [false, true] => Some(Stance::RS),
            [false, false] => None,
        }
    }

    /// Which feet support in this stance.
    pub fn support(self) -> [bool; 2] {
        match self {
            Stance::DS => [true, true],
            Stance::LS => [true, false],
            Stance::RS => [false, true],
        }
    }

    /// Short name (`DS`, `LS`, `RS`).
    pub fn name(self) -> &'static str {
        match self {
            Stance::DS => "DS",
            Stance::LS => "LS",
            Stance::RS => "RS",
        }
    }
}

/// Sole rectangle of a foot: `length_m × width_m`, its centre not at the ankle (for the
/// left foot at `left_centre_in_foot_m` in the ankle frame, the right one mirrored), the sole
/// plane at `sole_z_in_foot_m` (NAO: -0.04511 m). Foot frame: the ankle frame, X forward, Y
/// left, Z up.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SoleGeometry {
    /// Sole length along foot X (m).
    pub length_m: f64,
    /// Sole width along foot Y (m).
    pub width_m: f64,
    /// Centre of the left sole in the left foot frame (x, y) (m); the right one is mirrored.
    pub left_centre_in_foot_m: [f64; 2],
    /// Height of the sole plane in the foot frame (m).
    pub sole_z_in_foot_m: f64,
}

impl Default for SoleGeometry {
    fn default() -> Self {
        Self {
            length_m: 0.16,
            width_m: 0.088,
            left_centre_in_foot_m: [0.02, 0.0034],
            sole_z_in_foot_m: -0.04511,
        }
    }
}

impl SoleGeometry {
    /// Checks ranges.
    ///
    /// # Errors
    /// [`SoleError::InvalidParameter`].
    pub fn validate(&self) -> Result<(), SoleError> {
        for (name, value) in [("length_m", self.length_m), ("width_m", self.width_m)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(SoleError::InvalidParameter { name, value });
            }
        }
        for (name, value) in [
            ("left_centre_in_foot_m", self.left_centre_in_foot_m[0]),
            ("left_centre_in_foot_m", self.left_centre_in_foot_m[1]),
            ("sole_z_in_foot_m", self.sole_z_in_foot_m),
        ] {
            if !value.is_finite() {
                return Err(SoleError::InvalidParameter { name, value });
            }
        }
        Ok(())
    }

    /// Sole centre in the foot frame (on the sole plane).
    pub fn centre_in_foot(&self, foot: Side) -> Vec3 {
        let [x, y] = self.left_centre_in_foot_m;
        let y = match foot {
            Side::Left => y,
            Side::Right => -y,
        };
        Vec3::new(x, y, self.sole_z_in_foot_m)
    }

    /// Sole centre projected on the world ground plane.
    pub fn centre_in_world(&self, foot: Side, world_from_foot: &Iso3) -> Vec2 {
        let p = world_from_foot * Point3::from(self.centre_in_foot(foot));
        Vec2::new(p.x, p.y)
    }

    /// The four sole corners projected on the world ground plane.
    pub fn corners_in_world(&self, foot: Side, world_from_foot: &Iso3) -> [Vec2; 4] {
        let c = self.centre_in_foot(foot);
        let (hx, hy) = (self.length_m / 2.0, self.width_m / 2.0);
        [(hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy)].map(|(dx, dy)| {
            let p = world_from_foot * Point3::new(c.x + dx, c.y + dy, c.z);
            Vec2::new(p.x, p.y)
        })
    }
}

/// FSR positions of both feet (foot frame, metres); order FrontLeft, FrontRight, RearLeft,
/// RearRight, as in the NAO URDF `L/RFoot/FSR/*_sensor` frames.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FsrLayout {
    /// Left foot sensors in the left foot frame.
    pub left_in_foot_m: [[f64; 3]; 4],
    /// Right foot sensors in the right foot frame.
    pub right_in_foot_m: [[f64; 3]; 4],
    /// Below this total force there is no centre of pressure (N).
    pub min_total_force_n: f64,
}

impl Default for FsrLayout {
    fn default() -> Self {
        let z = -0.04511;
        Self {
            left_in_foot_m: [
                [0.07025, 0.0299, z],
                [0.07025, -0.0231, z],
                [-0.03025, 0.0299, z],
                [-0.02965, -0.0191, z],
            ],
            right_in_foot_m: [
                [0.07025, 0.0231, z],
                [0.07025, -0.0299, z],
                [-0.03025, 0.0191, z],
                [-0.02965, -0.0299, z],
            ],
            min_total_force_n: 1.0,
        }
    }
}

impl FsrLayout {
    /// Centre of pressure in world XY from the 8 sensor forces (N, normal to the sole; left
    /// FL, FR, RL, RR then right FL, FR, RL, RR). Negative readings count as zero.
    ///
    /// # Errors
    /// [`SoleError::NoContact`] when the total force is below `min_total_force_n` (or NaN).
    pub fn centre_of_pressure_in_world(
        &self,
        forces_n: &[f64; 8],
        world_from_left_foot: &Iso3,
        world_from_right_foot: &Iso3,
    ) -> Result<Vec2, SoleError> {
        let mut total = 0.0;
        let mut acc = Vec2::zeros();
        for (i, &f) in forces_n.iter().enumerate() {
            let f = if f.is_finite() { f.max(0.0) } else { 0.0 };
            let (pos, tf) = if i < 4 {
                (self.left_in_foot_m[i], world_from_left_foot)
            } else {
                (self.right_in_foot_m[i - 4], world_from_right_foot)
            };
            let p = tf * Point3::new(pos[0], pos[1], pos[2]);
            acc += Vec2::new(p.x, p.y) * f;
            total += f;
        }
        if total.is_nan() || total < self.min_total_force_n {
            return Err(SoleError::NoContact {
                total_force_n: total,
                min_force_n: self.min_total_force_n,
            });
        }
        Ok(acc / total)
    }
}
