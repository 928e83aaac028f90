//! [`JointVec`]: a vector of independent joint positions (rad, or m for prismatic joints)
//! in the robot's actuator order (see [`RobotModel::joint_names`]).
//!
//! Lengths are checked against the model wherever a `JointVec` meets one; a mismatch is a
//! [`KinematicsError::LengthMismatch`], never a panic.

use nalgebra as na;

use super::model::RobotModel;
use super::KinematicsError;

/// Independent joint values in actuator order. Units: rad (m for prismatic joints).
#[derive(Debug, Clone, PartialEq)]
pub struct JointVec {
    values: na::DVector<f64>,
}

impl JointVec {
    /// All zeros for `model`.
    pub fn zeros(model: &RobotModel) -> Self {
        Self {
            values: na::DVector::zeros(model.dof()),
        }
    }

    /// Zeros of a given length (for models not at hand; checked when used).
    pub fn zeros_len(len: usize) -> Self {
        Self {
            values: na::DVector::zeros(len),
        }
    }

    /// Copies `values` (actuator order) after checking the length against `model`.
    pub fn from_slice(model: &RobotModel, values: &[f64]) -> Result<Self, KinematicsError> {
        check_len("joint values", model.dof(), values.len())?;
        Ok(Self {
            values: na::DVector::from_column_slice(values),
        })
    }

    /// Builds a vector from `(joint name, value)` pairs; joints not named are 0.
    /// Unknown names are errors.
    pub fn from_named<'a, I>(model: &RobotModel, named: I) -> Result<Self, KinematicsError>
    where
        I: IntoIterator<Item = (&'a str, f64)>,
    {
        let mut q = Self::zeros(model);
        for (name, value) in named {
            q.set_by_name(model, name, value)?;
        }
        Ok(q)
    }

    /// Number of joints.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// True when there are no joints.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Values in actuator order.
    pub fn as_slice(&self) -> &[f64] {
        self.values.as_slice()
    }

    /// Mutable values in actuator order.
    pub fn as_mut_slice(&mut self) -> &mut [f64] {
        self.values.as_mut_slice()
    }

    /// The values as an nalgebra column vector.
    pub fn as_dvector(&self) -> &na::DVector<f64> {
        &self.values
    }

    /// Mutable nalgebra view (its length cannot change through this reference).
    pub fn as_dvector_mut(&mut self) -> &mut na::DVector<f64> {
        &mut self.values
    }

    /// Value of joint `index` (actuator order).
    pub fn get(&self, index: usize) -> Option<f64> {
        self.values.as_slice().get(index).copied()
    }

    /// Sets joint `index`; out of range is an error.
    pub fn set(&mut self, index: usize, value: f64) -> Result<(), KinematicsError> {
        let len = self.values.len();
        match self.values.as_mut_slice().get_mut(index) {
            Some(v) => {
                *v = value;
                Ok(())
            }
            None => Err(KinematicsError::LengthMismatch {
                what: "joint index",
                expected: len,
                got: index,
            }),
        }
    }

    /// Value of the named independent joint.
    pub fn get_by_name(&self, model: &RobotModel, name: &str) -> Result<f64, KinematicsError> {
        let i = model.joint_index(name)?;
        self.get(i).ok_or(KinematicsError::LengthMismatch {
            what: "joint vector",
            expected: model.dof(),
            got: self.len(),
        })
    }

    /// Sets the named independent joint.
    pub fn set_by_name(
        &mut self,
        model: &RobotModel,
        name: &str,
        value: f64,
    ) -> Result<(), KinematicsError> {
        check_len("joint vector", model.dof(), self.len())?;
        let i = model.joint_index(name)?;
        self.set(i, value)
    }

    /// Copies `other` into `self` (same length required; no allocation).
    pub fn copy_from(&mut self, other: &JointVec) -> Result<(), KinematicsError> {
        check_len("joint vector", self.len(), other.len())?;
        self.values.copy_from(&other.values);
        Ok(())
    }

    /// Copies a slice into `self` (same length required; no allocation).
    pub fn copy_from_slice(&mut self, values: &[f64]) -> Result<(), KinematicsError> {
        check_len("joint values", self.len(), values.len())?;
        self.values.as_mut_slice().copy_from_slice(values);
        Ok(())
    }

    /// Largest absolute difference to `other` (infinite on a length mismatch).
    pub fn max_abs_diff(&self, other: &JointVec) -> f64 {
        if self.len() != other.len() {
            return f64::INFINITY;
        }
        self.as_slice()
            .iter()
            .zip(other.as_slice())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max)
    }

    /// True when every value is finite.
    pub fn is_finite(&self) -> bool {
        self.values.iter().all(|v| v.is_finite())
    }
}

pub(crate) fn check_len(
    what: &'static str,
    expected: usize,
    got: usize,
) -> Result<(), KinematicsError> {
    if expected == got {
        Ok(())
    } else {
        Err(KinematicsError::LengthMismatch {
            what,
            expected,
            got,
        })
    }
}
