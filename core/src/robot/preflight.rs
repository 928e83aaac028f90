//! The real robot's start checklist: before the first command, the first state must say the
//! robot may move.
//!
//! [`check`] refuses a start when the battery is nearly empty or too hot, when a joint
//! reports itself very hot or critically hot (LoLA's thermal status 2 or 3: the motor board
//! has already cut its stiffness) or measures a temperature above the start limit (a motor
//! that hot reaches its thermal cut-off soon after the robot starts walking), or when the
//! chest button is held (the operator's "no"). Each check
//! runs only where the backend reports that sensor ([`Capabilities`]): the simulator has no
//! battery or thermal model. The safety layer then ramps the stiffness up from the measured
//! pose.

use super::{Capabilities, RobotState, JOINT_COUNT, LOLA_JOINT_NAMES};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Limits of the start checklist (live-tunable as part of the runtime parameters).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PreflightParams {
    /// Run the checklist at start.
    pub enabled: bool,
    /// Smallest battery charge to start with, fraction `[0, 1]`.
    pub min_battery_fraction: f64,
    /// Highest joint thermal status to start with (LoLA: 0 normal, 1 hot, 2 very hot,
    /// 3 critical).
    pub max_joint_status: i32,
    /// Highest joint motor temperature to start with (°C); a reading that is not finite
    /// (no sensor) is not checked.
    pub max_joint_temperature_c: f64,
    /// Highest battery temperature to start with (°C); not checked when not finite.
    pub max_battery_temperature_c: f64,
}

impl Default for PreflightParams {
    fn default() -> Self {
        Self {
            enabled: true,
            min_battery_fraction: 0.1,
            max_joint_status: 1,
            max_joint_temperature_c: 75.0,
            max_battery_temperature_c: 60.0,
        }
    }
}

/// Why the robot may not start.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum PreflightError {
    #[error("battery at {percent:.0} %, below the {min_percent:.0} % needed to start: charge it")]
    BatteryLow { percent: f64, min_percent: f64 },
    #[error(
        "joint {joint} reports thermal status {status} (2 very hot, 3 critical; at most {max} \
         to start): let it cool down"
    )]
    JointHot {
        joint: &'static str,
        status: i32,
        max: i32,
    },
    #[error(
        "joint {joint} is at {temperature_c:.0} °C, above the {max_c:.0} °C allowed to start: \
         let it cool down"
    )]
    JointTemperature {
        joint: &'static str,
        temperature_c: f64,
        max_c: f64,
    },
    #[error(
        "the battery is at {temperature_c:.0} °C, above the {max_c:.0} °C allowed to start: let \
         it cool down"
    )]
    BatteryTemperature { temperature_c: f64, max_c: f64 },
    #[error("the chest button is held: release it to start")]
    ChestButtonHeld,
}

/// Checks the first state of a run (see the module notes).
pub fn check(
    params: &PreflightParams,
    capabilities: Capabilities,
    state: &RobotState,
) -> Result<(), PreflightError> {
    if !params.enabled {
        return Ok(());
    }
    if capabilities.battery {
        let charge = state.battery.charge_fraction;
        if charge.is_finite() && charge < params.min_battery_fraction {
            return Err(PreflightError::BatteryLow {
                percent: 100.0 * charge,
                min_percent: 100.0 * params.min_battery_fraction,
            });
        }
        let t = state.battery.temperature;
        if t.is_finite() && t > params.max_battery_temperature_c {
            return Err(PreflightError::BatteryTemperature {
                temperature_c: t,
                max_c: params.max_battery_temperature_c,
            });
        }
    }
    if capabilities.joints {
        for (j, &status) in state.joints.status.iter().enumerate().take(JOINT_COUNT) {
            if status > params.max_joint_status {
                return Err(PreflightError::JointHot {
                    joint: LOLA_JOINT_NAMES.get(j).copied().unwrap_or("?"),
                    status,
                    max: params.max_joint_status,
                });
            }
        }
        for (j, &t) in state
            .joints
            .temperature_c
            .iter()
            .enumerate()
            .take(JOINT_COUNT)
        {
            if t.is_finite() && t > params.max_joint_temperature_c {
                return Err(PreflightError::JointTemperature {
                    joint: LOLA_JOINT_NAMES.get(j).copied().unwrap_or("?"),
                    temperature_c: t,
                    max_c: params.max_joint_temperature_c,
                });
            }
        }
    }
    if capabilities.touch && state.chest_button_pressed() {
        return Err(PreflightError::ChestButtonHeld);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok_state() -> RobotState {
        let mut s = RobotState::default();
        s.battery.charge_fraction = 0.8;
        s
    }

    #[test]
    fn each_no_go_is_named_and_a_good_robot_starts() {
        let p = PreflightParams::default();
        let all = Capabilities::ALL;
        assert_eq!(check(&p, all, &ok_state()), Ok(()));
        let mut s = ok_state();
        s.battery.charge_fraction = 0.05;
        assert!(matches!(
            check(&p, all, &s),
            Err(PreflightError::BatteryLow { .. })
        ));
        let mut s = ok_state();
        s.joints.status[3] = 2;
        let e = check(&p, all, &s).unwrap_err();
        assert_eq!(
            e,
            PreflightError::JointHot {
                joint: LOLA_JOINT_NAMES[3],
                status: 2,
                max: 1
            }
        );
        let mut s = ok_state();
        s.joints.temperature_c[7] = 81.0;
        assert_eq!(
            check(&p, all, &s),
            Err(PreflightError::JointTemperature {
                joint: LOLA_JOINT_NAMES[7],
                temperature_c: 81.0,
                max_c: 75.0
            })
        );
        // A missing temperature reading (NaN) is not a reason to refuse.
        let mut s = ok_state();
        s.joints.temperature_c[7] = f64::NAN;
        assert_eq!(check(&p, all, &s), Ok(()));
        let mut s = ok_state();
        s.battery.temperature = 65.0;
        assert_eq!(
            check(&p, all, &s),
            Err(PreflightError::BatteryTemperature {
                temperature_c: 65.0,
                max_c: 60.0
            })
        );
        let mut s = ok_state();
        s.touch[0] = 1.0;
        assert_eq!(check(&p, all, &s), Err(PreflightError::ChestButtonHeld));
        // A backend without a battery (the simulator) is not refused for its zeros.
        let no_battery = Capabilities {
            battery: false,
            ..Capabilities::ALL
        };
        assert_eq!(check(&p, no_battery, &RobotState::default()), Ok(()));
    }
}
