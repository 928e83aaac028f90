//! Servo compliance compensation: the static torque every joint carries (the weight of the
//! links beyond it and, for the legs, the measured ground reaction at the FSRs), turned into
//! the position offset a proportional servo needs to hold the commanded angle under it.
//!
//! NAO's joints are position servos of limited stiffness: under load they settle short of
//! the command by `tau / kp`. In single support the support leg's hip roll carries the whole
//! upper body and sags by about a degree; the robot then leans towards its swing foot, the
//! swing foot comes down early and on its inner edge, and the landing rocks the robot
//! (measured on the simulated NAO, CMU 07_07 and the built single-leg clip). Walking
//! engines on NAO counter this with a hip-roll offset; this module computes the offset of
//! every joint from the model instead:
//!
//! * the load shares come from the *plan* (the planned stance, and in double support where
//!   the desired ZMP lies between the soles), not from the FSRs: compensating the measured
//!   load split made a landing foot bounce — an offset that follows the load pushes the
//!   load further (measured on CMU 07_04: both feet in the air 0.2 s after a touchdown);
//! * the static torque of a joint is what its servo exerts on the child side of the URDF
//!   tree (`a_j` the axis and `o_j` the origin of the joint in the world of the commanded
//!   kinematics, `M(S) = Σ_{l ∈ S} (c_l - o_j) × m_l g` the moment of the weights of a set of
//!   links): a joint whose child side carries no foot (arms, head) holds that side,
//!   `tau = -a·M(child side)`; a leg joint of foot `k` holds, with the foot's share `w_k` of
//!   the measured FSR load, everything above it: `tau = w_k a·M(upper body) +
//!   max(0, 2 w_k - 1) a·M(other leg) - (1 - w_k) a·M(child side)` — exact in single support
//!   (`w = 1`: the support leg carries the rest of the robot, no contact on that side;
//!   `w = 0`: a swinging leg hangs) and a load-weighted split in double support. In double
//!   support the roll joints (axis within 45 degrees of the world x axis) close a loop
//!   through the ground: their torques come from the legs' internal forces, which the
//!   vertical FSRs cannot see (a model with the FSR forces at the soles misjudged the hip
//!   rolls of a standing robot by their sign), so for them the upper-body term fades in
//!   with `max(0, 2 w_k - 1)` (0 at an even load, 1 in single support);
//! * links accelerate with the CoM (the planner's CoM acceleration `a`): gravity becomes
//!   `g - a` (D'Alembert);
//! * a mimic joint's torque adds to its master's motor, times the multiplier (NAO's two
//!   hip yaw-pitch joints share one motor);
//! * `offset = gain * tau / kp`, with `kp = effort_max / servo_error_at_max_effort_rad` (the
//!   servo model of [`crate::sim`]), clamped to `±max_offset_rad` and low-passed with
//!   `filter_time_s` (FSR readings jump at impacts).
//!
//! Units: N, N m, rad, s. Per-tick work does not allocate: the child-side link lists are
//! built once.

use crate::kinematics::RobotModel;
use crate::kinematics::{FrameId, JointKind, JointVec, KinematicsError, KinematicsScratch};
use crate::spatial::{Vec3, GRAVITY_M_S2};

/// A leg joint whose axis has at least this world-x component is a roll joint.
const ROLL_AXIS_MIN_X: f64 = 0.7;

/// Compliance compensation parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ComplianceParams {
    /// Add the offsets to the commands. Default off: on the simulated NAO it levels the
    /// torso of the built single-leg clip (mean roll 0.88 degrees to 0.14 while on one leg)
    /// and lets the raised foot reach its 20 mm clearance (15-16 mm uncompensated), but over
    /// the CMU walks it made more falls (without prediction 10 of 12 balanced instead of 12,
    /// with the oracle 6 instead of 7, with the HMM predictor 4 instead of 6): the walking
    /// gains were tuned on sagging servos.
    pub enabled: bool,
    /// Servo position error at which its torque reaches the joint's effort limit (rad):
    /// `kp = effort_max / this` (the simulator's servo model; tune it on a real robot).
    pub servo_error_at_max_effort_rad: f64,
    /// Fraction of the predicted deflection compensated (1 = all).
    pub gain: f64,
    /// Largest offset of one joint (rad).
    pub max_offset_rad: f64,
    /// Time constant of the offsets' first-order low-pass (s; 0 = none).
    pub filter_time_s: f64,
}

impl Default for ComplianceParams {
    fn default() -> Self {
        Self {
            enabled: false,
            servo_error_at_max_effort_rad: 0.035,
            gain: 1.0,
            max_offset_rad: 0.1,
            filter_time_s: 0.02,
        }
    }
}

/// Errors of the compensator.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ComplianceError {
    /// A parameter is out of range.
    #[error("compliance parameter {name} = {value} is out of range")]
    InvalidParameter {
        /// Field name.
        name: &'static str,
        /// Value.
        value: f64,
    },
    /// Kinematics failed (frames of the model).
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
}

/// One movable URDF joint the compensation acts on.
#[derive(Debug, Clone)]
struct CompJoint {
    /// Child frame (joint origin and axis).
    child: FrameId,
    /// Unit axis in the child frame.
    axis_in_child: Vec3,
    /// Motor index in [`JointVec`] and the mimic multiplier.
    index: usize,
    multiplier: f64,
    /// Ranges in `links` of the massive frames on the child side, of the upper body (parent
    /// side without the other leg) and of the other leg.
    child_side: std::ops::Range<usize>,
    upper_body: std::ops::Range<usize>,
    other_leg: std::ops::Range<usize>,
    /// The foot on the child side (a leg joint).
    foot: Option<usize>,
}

/// The per-tick compensator (see the module docs).
#[derive(Debug, Clone)]
pub struct ComplianceCompensator {
    params: ComplianceParams,
    joints: Vec<CompJoint>,
    /// Link sets of every joint, concatenated.
    links: Vec<FrameId>,
    /// `kp` of every motor (N m / rad), [`JointVec`] order.
    kp_nm_per_rad: Vec<f64>,
    /// Torque per motor this tick (N m).
    torque_nm: Vec<f64>,
    /// Filtered offsets per motor (rad).
    offset_rad: Vec<f64>,
    /// The frames with mass.
    massive: Vec<FrameId>,
    /// Centre of mass of every frame in the world this tick (m, [`RobotModel::frames`]
    /// order; frames without mass unused).
    com_in_world: Vec<Vec3>,
    started: bool,
}

impl ComplianceCompensator {
    /// A compensator for `model` whose feet are the frames `feet` (`[left, right]`).
    ///
    /// # Errors
    /// [`ComplianceError::InvalidParameter`] for out-of-range parameters.
    pub fn new(
        model: &RobotModel,
        params: ComplianceParams,
        feet: [FrameId; 2],
    ) -> Result<Self, ComplianceError> {
        let checks = [
            (
                "servo_error_at_max_effort_rad",
                params.servo_error_at_max_effort_rad,
                params.servo_error_at_max_effort_rad > 0.0,
            ),
            ("gain", params.gain, params.gain >= 0.0),
            (
                "max_offset_rad",
                params.max_offset_rad,
                params.max_offset_rad >= 0.0,
            ),
            (
                "filter_time_s",
                params.filter_time_s,
                params.filter_time_s >= 0.0,
            ),
        ];
        for (name, value, ok) in checks {
            if !(ok && value.is_finite()) {
                return Err(ComplianceError::InvalidParameter { name, value });
            }
        }
        let frames = model.frames();
        // `frame` is `top` or below it.
        let is_below = |frame: usize, top: usize| -> bool {
            let mut cur = Some(frame);
            while let Some(c) = cur {
                if c == top {
                    return true;
                }
                cur = frames.get(c).and_then(|f| f.parent).map(FrameId::index);
            }
            false
        };
        // The top frame of each leg: the highest frame above the foot that is not above the
        // other foot.
        let leg_top = |k: usize| -> usize {
            let (foot, other) = (feet[k].index(), feet[1 - k].index());
            let mut top = foot;
            let mut cur = frames.get(foot).and_then(|f| f.parent).map(FrameId::index);
            while let Some(c) = cur {
                if is_below(other, c) {
                    break;
                }
                top = c;
                cur = frames.get(c).and_then(|f| f.parent).map(FrameId::index);
            }
            top
        };
        let legs = [leg_top(0), leg_top(1)];
        let massive: Vec<usize> = (0..frames.len())
            .filter(|&f| frames.get(f).is_some_and(|x| x.inertial.mass_kg > 0.0))
            .collect();
        let dof = model.dof();
        let mut kp = vec![0.0; dof];
        let mut joints = Vec::new();
        let mut links = Vec::new();
        let push_set = |links: &mut Vec<FrameId>, keep: &dyn Fn(usize) -> bool| {
            let start = links.len();
            links.extend(massive.iter().copied().filter(|&f| keep(f)).map(FrameId));
            start..links.len()
        };
        for j in model.joints() {
            if !matches!(j.kind, JointKind::Revolute | JointKind::Continuous) {
                continue;
            }
            let Some((index, multiplier, _)) = j.coupling.linear_map() else {
                continue;
            };
            if index >= dof {
                continue;
            }
            let child = j.child.index();
            let foot = (0..2).find(|&k| is_below(feet[k].index(), child));
            let child_side = push_set(&mut links, &|f| is_below(f, child));
            let (upper_body, other_leg) = match foot {
                Some(k) => {
                    let other = legs[1 - k];
                    (
                        push_set(&mut links, &|f| !is_below(f, child) && !is_below(f, other)),
                        push_set(&mut links, &|f| is_below(f, other)),
                    )
                }
                None => (0..0, 0..0),
            };
            if matches!(
                j.coupling,
                crate::kinematics::JointCoupling::Independent { .. }
            ) {
                let effort = j.limits.effort_max;
                if let Some(k) = kp.get_mut(index) {
                    *k = if effort.is_finite() && effort > 0.0 {
                        effort / params.servo_error_at_max_effort_rad
                    } else {
                        0.0
                    };
                }
            }
            joints.push(CompJoint {
                child: j.child,
                axis_in_child: j.axis.into_inner(),
                index,
                multiplier,
                child_side,
                upper_body,
                other_leg,
                foot,
            });
        }
        Ok(Self {
            params,
            joints,
            links,
            kp_nm_per_rad: kp,
            torque_nm: vec![0.0; dof],
            offset_rad: vec![0.0; dof],
            massive: massive.iter().copied().map(FrameId).collect(),
            com_in_world: vec![Vec3::zeros(); frames.len()],
            started: false,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &ComplianceParams {
        &self.params
    }

    /// Replaces the parameters (live tuning); `kp` keeps the construction's servo model.
    pub fn set_params(&mut self, params: ComplianceParams) {
        self.params = params;
    }

    /// Static torque per motor of the last [`ComplianceCompensator::update`] (N m,
    /// [`JointVec`] order).
    pub fn torque_nm(&self) -> &[f64] {
        &self.torque_nm
    }

    /// Filtered offsets per motor (rad, [`JointVec`] order).
    pub fn offset_rad(&self) -> &[f64] {
        &self.offset_rad
    }

    /// Computes the torques and offsets for the commanded kinematics in `fk` (forward
    /// kinematics of the commanded joints, world-placed, torso about upright), the share of
    /// the weight each foot carries `load_share` (`[left, right]`, normalised here; both 0:
    /// the robot hangs) and the CoM
    /// acceleration `com_acc_m_s2` (world; every link is taken to accelerate with the CoM,
    /// so the links load their joints with `m (g - a)`: in a walk's single support the
    /// lateral CoM acceleration adds as much hip-roll torque as the weight's lever), advancing
    /// the filter by `dt_s`.
    ///
    /// # Errors
    /// Kinematics errors (a frame outside `fk`).
    pub fn update(
        &mut self,
        model: &RobotModel,
        fk: &KinematicsScratch,
        load_share: [f64; 2],
        com_acc_m_s2: Vec3,
        dt_s: f64,
    ) -> Result<(), ComplianceError> {
        let frames = model.frames();
        let acc = if com_acc_m_s2.iter().all(|v| v.is_finite()) {
            com_acc_m_s2
        } else {
            Vec3::zeros()
        };
        let g = Vec3::new(0.0, 0.0, -GRAVITY_M_S2) - acc;
        let f = load_share.map(|f| if f.is_finite() { f.max(0.0) } else { 0.0 });
        let total = f[0] + f[1];
        let share = if total > 1e-9 {
            [f[0] / total, f[1] / total]
        } else {
            [0.0, 0.0]
        };
        // Each massive frame's centre of mass once; the joints' link sets share them.
        for id in &self.massive {
            if let (Some(frame), Some(c)) = (
                frames.get(id.index()),
                self.com_in_world.get_mut(id.index()),
            ) {
                *c = (fk.world_from_frame(*id)?
                    * nalgebra::Point3::from(frame.inertial.com_in_link))
                .coords;
            }
        }
        let com_in_world = &self.com_in_world;
        let links = &self.links;
        let moment = |set: &std::ops::Range<usize>, origin: &Vec3| -> Vec3 {
            let mut m = Vec3::zeros();
            for id in links.get(set.clone()).unwrap_or(&[]) {
                if let (Some(frame), Some(c)) =
                    (frames.get(id.index()), com_in_world.get(id.index()))
                {
                    m += (c - origin).cross(&(g * frame.inertial.mass_kg));
                }
            }
            m
        };
        self.torque_nm.iter_mut().for_each(|t| *t = 0.0);
        for j in &self.joints {
            let w = fk.world_from_frame(j.child)?;
            let origin = w.translation.vector;
            let axis = w.rotation * j.axis_in_child;
            let hang = -axis.dot(&moment(&j.child_side, &origin));
            let tau = match j.foot {
                None => hang,
                Some(k) => {
                    let wk = share.get(k).copied().unwrap_or(0.0);
                    let single = (2.0 * wk - 1.0).max(0.0);
                    // Roll axes close a loop through the ground in double support.
                    let upper = if axis.x.abs() > ROLL_AXIS_MIN_X {
                        single
                    } else {
                        wk
                    };
                    upper * axis.dot(&moment(&j.upper_body, &origin))
                        + single * axis.dot(&moment(&j.other_leg, &origin))
                        + (1.0 - wk) * hang
                }
            };
            if let Some(t) = self.torque_nm.get_mut(j.index) {
                *t += j.multiplier * tau;
            }
        }
        let alpha = if !self.started || self.params.filter_time_s <= 0.0 {
            1.0
        } else {
            (dt_s / (self.params.filter_time_s + dt_s)).clamp(0.0, 1.0)
        };
        self.started = true;
        let limit = self.params.max_offset_rad;
        for ((o, t), kp) in self
            .offset_rad
            .iter_mut()
            .zip(&self.torque_nm)
            .zip(&self.kp_nm_per_rad)
        {
            let target = if *kp > 0.0 {
                (self.params.gain * t / kp).clamp(-limit, limit)
            } else {
                0.0
            };
            *o += alpha * (target - *o);
        }
        Ok(())
    }

    /// The offset of motor `index` (rad; 0 when disabled or out of range).
    pub fn offset_of(&self, index: usize) -> f64 {
        if self.params.enabled {
            self.offset_rad.get(index).copied().unwrap_or(0.0)
        } else {
            0.0
        }
    }

    /// Adds the offsets to `q` (model order) when enabled.
    ///
    /// # Errors
    /// [`KinematicsError`] for a wrong-length `q`.
    pub fn apply(&self, q: &mut JointVec) -> Result<(), ComplianceError> {
        if !self.params.enabled {
            return Ok(());
        }
        for (i, o) in self.offset_rad.iter().enumerate() {
            if let Some(v) = q.get(i) {
                q.set(i, v + o)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::Base;

    /// NAO in its stand pose, the kinematics of that pose (root at the origin, upright) and
    /// the ankle frames.
    fn nao() -> (RobotModel, JointVec, KinematicsScratch, [FrameId; 2]) {
        let model = RobotModel::nao_v50().unwrap();
        let pose = crate::robot::nao_stand_pose();
        let mut q = JointVec::zeros(&model);
        for (name, v) in crate::robot::LOLA_JOINT_NAMES.iter().zip(pose) {
            q.set_by_name(&model, name, v).unwrap();
        }
        let mut fk = KinematicsScratch::new(&model);
        model
            .forward_kinematics(&q, &Base::fixed_root(), &mut fk)
            .unwrap();
        let feet = [
            model.frame_id("l_ankle").unwrap(),
            model.frame_id("r_ankle").unwrap(),
        ];
        (model, q, fk, feet)
    }

    fn joint(model: &RobotModel, name: &str) -> (usize, crate::kinematics::Joint) {
        let j = model
            .joints()
            .iter()
            .find(|j| j.name == name)
            .unwrap()
            .clone();
        let (i, _, _) = j.coupling.linear_map().unwrap();
        (i, j)
    }

    /// Single support on the left foot: the torque of every left-leg joint equals the one
    /// found from the other side of the joint, the foot side with the ground reaction (the
    /// whole weight, under the whole-body CoM): static equilibrium both ways.
    #[test]
    fn support_leg_torques_balance_the_ground_reaction() {
        let (model, _, mut fk, feet) = nao();
        let com = model.center_of_mass(&mut fk).unwrap();
        let mass: f64 = model.frames().iter().map(|f| f.inertial.mass_kg).sum();
        let weight = mass * GRAVITY_M_S2;
        let mut c = ComplianceCompensator::new(&model, ComplianceParams::default(), feet).unwrap();
        c.update(&model, &fk, [1.0, 0.0], Vec3::zeros(), 0.01)
            .unwrap();
        let sole_z = fk.world_from_frame(feet[0]).unwrap().translation.z - 0.045;
        let cop = Vec3::new(com.x, com.y, sole_z);
        let g = Vec3::new(0.0, 0.0, -GRAVITY_M_S2);
        for name in [
            "LHipRoll",
            "LHipPitch",
            "LKneePitch",
            "LAnklePitch",
            "LAnkleRoll",
        ] {
            let (i, j) = joint(&model, name);
            let w = fk.world_from_frame(j.child).unwrap();
            let o = w.translation.vector;
            let a = w.rotation * j.axis.into_inner();
            // Foot side: its links' weights and the ground reaction at the CoP.
            let mut m = (cop - o).cross(&Vec3::new(0.0, 0.0, weight));
            for (f, frame) in model.frames().iter().enumerate() {
                let mut cur = Some(f);
                let mut below = false;
                while let Some(x) = cur {
                    if x == j.child.index() {
                        below = true;
                        break;
                    }
                    cur = model.frames()[x].parent.map(FrameId::index);
                }
                if below {
                    let p = fk.world_from_frame(FrameId(f)).unwrap()
                        * nalgebra::Point3::from(frame.inertial.com_in_link);
                    m += (p.coords - o).cross(&(g * frame.inertial.mass_kg));
                }
            }
            let from_foot_side = -a.dot(&m);
            let t = c.torque_nm()[i];
            println!("{name}: {t:+.4} N m (from the foot side {from_foot_side:+.4})");
            assert!(
                (t - from_foot_side).abs() < 1e-9,
                "{name}: {t} vs {from_foot_side}"
            );
        }
        // The swinging right leg holds only itself: its hip roll torque is small.
        let (r, _) = joint(&model, "RHipRoll");
        let (l, _) = joint(&model, "LHipRoll");
        assert!(c.torque_nm()[r].abs() < c.torque_nm()[l].abs() + 0.5);
        // Offsets are tau / kp (within the clamp).
        let (k, lj) = joint(&model, "LKneePitch");
        let kp = lj.limits.effort_max / 0.035;
        assert!((c.offset_rad()[k] - (c.torque_nm()[k] / kp).clamp(-0.1, 0.1)).abs() < 1e-12);
        assert!(c.torque_nm()[k].abs() > 0.1, "the knee carries the body");
    }

    /// Disabled: `apply` leaves `q` alone and `offset_of` is 0; bad parameters are named.
    #[test]
    fn disabled_is_identity_and_bad_parameters_are_refused() {
        let (model, q, fk, feet) = nao();
        let mut c = ComplianceCompensator::new(
            &model,
            ComplianceParams {
                enabled: false,
                ..ComplianceParams::default()
            },
            feet,
        )
        .unwrap();
        c.update(&model, &fk, [0.0, 0.0], Vec3::zeros(), 0.01)
            .unwrap();
        // In the air the limbs hang: their joints still carry torques.
        assert!(c.torque_nm().iter().any(|t| t.abs() > 0.01));
        let mut q2 = q.clone();
        c.apply(&mut q2).unwrap();
        assert_eq!(q2, q);
        assert!((0..model.dof()).all(|i| c.offset_of(i) == 0.0));
        let bad = ComplianceCompensator::new(
            &model,
            ComplianceParams {
                gain: -1.0,
                ..ComplianceParams::default()
            },
            feet,
        );
        assert!(matches!(
            bad,
            Err(ComplianceError::InvalidParameter { name: "gain", .. })
        ));
    }

    /// NAO is left/right symmetric: the support hip rolls' torques mirror.
    #[test]
    fn torques_mirror_with_the_support_side() {
        let (model, _, fk, feet) = nao();
        let mut left =
            ComplianceCompensator::new(&model, ComplianceParams::default(), feet).unwrap();
        let mut right = left.clone();
        left.update(&model, &fk, [1.0, 0.0], Vec3::zeros(), 0.01)
            .unwrap();
        right
            .update(&model, &fk, [0.0, 1.0], Vec3::zeros(), 0.01)
            .unwrap();
        let (l, _) = joint(&model, "LHipRoll");
        let (r, _) = joint(&model, "RHipRoll");
        let (tl, tr) = (left.torque_nm()[l], right.torque_nm()[r]);
        assert!(tl.abs() > 0.1);
        assert!((tl + tr).abs() < 0.05 * tl.abs(), "{tl} vs {tr}");
    }
}
