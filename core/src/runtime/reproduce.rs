//! Reproduce mode (the source paper's reproduce switch): a learned primitive played on the robot's clock and
//! turned into a human frame per tick, which the pipeline then maps like a mocap frame.
//!
//! Per tick [`PrimitivePlayer::advance`]:
//! * the phase advances by `speed × dt` (robot clock), wrapping around the learned cycle;
//! * the features at that phase are the GMR mean of the primitive's temporal Gaussians, read
//!   from the model's per-cycle table ([`PrimitiveModel::mean_features_at_phase`], no GMR per
//!   tick); the stance is the stance element rounded (DS for sets without one);
//! * the frame is the *template* (the latest mocap frame when reproduction started: it gives
//!   the body's proportions and the upper body) with the pelvis and both feet moved to the
//!   features: feet at `k R (foot relative to pelvis)`, pelvis height `k z`, where `R` is the
//!   template's heading and `k` = template pelvis height / the primitive's mean pelvis height
//!   (the human's size over the training subject's). Horizontally the supporting feet stay where
//!   they are (per-foot anchors) and the pelvis follows from them (the mean of both in double
//!   support), so a walking primitive walks forward in the world; a swinging foot follows the
//!   pelvis. Upper body and hips move rigidly with the pelvis, feet and toes rigidly with the
//!   foot centre, and each leg is re-solved as a two-link chain (thigh and shin lengths of the
//!   template) with the knee bending forward.
//!
//! Only the walking feature sets (feet relative to the pelvis, pelvis height) can be
//! reproduced this way; for `walking-normalised` (in leg lengths, the height above the lower
//! foot) the same `k` turns leg lengths into the template's metres. Nothing allocates after [`PrimitivePlayer::new`].
//!
//! Units: metres, seconds; phase in seconds of the learned cycle (see [`crate::primitives`]).

use crate::mocap::skeleton::{HumanFrame, Segment, Side};
use crate::mocap::stance::Stance;
use crate::primitives::learn::UPPER_BODY;
use crate::primitives::{PhaseEvent, PredictedChange, PrimitiveModel};
use crate::spatial::{heading_rad, Quat, Vec3};

/// Maximum feature dimension the player buffers (the walking sets have 9).
pub const MAX_FEATURE_DIM: usize = 32;

/// Why a frame could not be made.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum PlayerError {
    /// The template frame lacks a segment the synthesis moves.
    #[error("template frame lacks the {segment:?} segment or a foot")]
    Template {
        /// The missing segment.
        segment: Segment,
    },
    /// The primitive's features are not feet-relative-to-pelvis.
    #[error("primitive features of dimension {dim} cannot be reproduced (walking sets only)")]
    Features {
        /// Its dimension.
        dim: usize,
    },
    /// [`PrimitivePlayer::advance`] before [`PrimitivePlayer::start`].
    #[error("the player has not started")]
    NotStarted,
}

/// `(hip, knee, ankle, toe)` segments per side (index 0 left).
const LEGS: [(Segment, Segment, Segment, Segment); 2] = [
    (
        Segment::LeftUpperLeg,
        Segment::LeftLowerLeg,
        Segment::LeftFoot,
        Segment::LeftToe,
    ),
    (
        Segment::RightUpperLeg,
        Segment::RightLowerLeg,
        Segment::RightFoot,
        Segment::RightToe,
    ),
];

/// Plays one primitive as human frames (see the module docs).
#[derive(Clone, Debug)]
pub struct PrimitivePlayer {
    features: [f64; MAX_FEATURE_DIM],
    template: HumanFrame,
    frame: HumanFrame,
    /// Template foot centres (index 0 left).
    template_feet: [Vec3; 2],
    /// Current foot centres in the world.
    anchors: [Vec3; 2],
    heading: Quat,
    scale: f64,
    phase_s: f64,
    last_time_s: f64,
    stance: Stance,
    started: bool,
}

impl Default for PrimitivePlayer {
    fn default() -> Self {
        Self::new()
    }
}

impl PrimitivePlayer {
    /// A stopped player.
    pub fn new() -> Self {
        Self {
            features: [0.0; MAX_FEATURE_DIM],
            template: HumanFrame::empty(0.0),
            frame: HumanFrame::empty(0.0),
            template_feet: [Vec3::zeros(); 2],
            anchors: [Vec3::zeros(); 2],
            heading: Quat::identity(),
            scale: 1.0,
            phase_s: 0.0,
            last_time_s: 0.0,
            stance: Stance::DS,
            started: false,
        }
    }

    /// Whether [`PrimitivePlayer::start`] succeeded since the last reset.
    pub fn is_started(&self) -> bool {
        self.started
    }

    /// Stop (the next start takes a new template).
    pub fn reset(&mut self) {
        self.started = false;
    }

    /// Phase of the last frame (s of the learned cycle).
    pub fn phase_s(&self) -> f64 {
        self.phase_s
    }

    /// Stance of the last frame.
    pub fn stance(&self) -> Stance {
        self.stance
    }

    /// The last frame made.
    pub fn frame(&self) -> &HumanFrame {
        &self.frame
    }

    /// Start `primitive` at phase 0 at robot time `time_s` on the body of `template`.
    pub fn start(
        &mut self,
        primitive: &PrimitiveModel,
        template: &HumanFrame,
        time_s: f64,
    ) -> Result<(), PlayerError> {
        let dim = primitive.dim();
        if !(7..=MAX_FEATURE_DIM).contains(&dim) || primitive.meta().feature_set.dim() != Some(dim)
        {
            return Err(PlayerError::Features { dim });
        }
        let pelvis = template
            .pose(Segment::Pelvis)
            .ok_or(PlayerError::Template {
                segment: Segment::Pelvis,
            })?;
        for (hip, knee, ankle, _) in LEGS {
            for s in [hip, knee, ankle] {
                if template.pose(s).is_none() {
                    return Err(PlayerError::Template { segment: s });
                }
            }
        }
        let (Some(lf), Some(rf)) = (template.foot(Side::Left), template.foot(Side::Right)) else {
            return Err(PlayerError::Template {
                segment: Segment::LeftFoot,
            });
        };
        // Mean pelvis height of the primitive over its cycle.
        let period = primitive.period_s();
        let buf = self
            .features
            .get_mut(..dim)
            .ok_or(PlayerError::Features { dim })?;
        let samples = 64;
        let mut sum_z = 0.0;
        for i in 0..samples {
            primitive.mean_features_at_phase(period * i as f64 / samples as f64, buf);
            sum_z += buf.get(6).copied().unwrap_or(0.0);
        }
        let mean_z = sum_z / samples as f64;
        let p0 = pelvis.translation.vector;
        self.scale = if mean_z > 1e-3 && p0.z > 1e-3 {
            p0.z / mean_z
        } else {
            1.0
        };
        self.heading = Quat::from_axis_angle(&Vec3::z_axis(), heading_rad(&pelvis.rotation));
        self.template.clone_from(template);
        self.frame.clone_from(template);
        self.template_feet = [lf.centre_in_world(), rf.centre_in_world()];
        self.anchors = self.template_feet;
        self.phase_s = 0.0;
        self.last_time_s = time_s;
        self.started = true;
        Ok(())
    }

    /// Advance to robot time `time_s` at `speed` × the learned cadence and make the frame
    /// ([`PrimitivePlayer::frame`]).
    pub fn advance(
        &mut self,
        primitive: &PrimitiveModel,
        time_s: f64,
        speed: f64,
    ) -> Result<(), PlayerError> {
        if !self.started {
            return Err(PlayerError::NotStarted);
        }
        let dim = primitive.dim();
        let dt_s = (time_s - self.last_time_s).clamp(0.0, 0.1);
        self.last_time_s = time_s;
        self.phase_s = (self.phase_s + speed * dt_s).rem_euclid(primitive.period_s());
        let f = self
            .features
            .get_mut(..dim)
            .ok_or(PlayerError::Features { dim })?;
        primitive.mean_features_at_phase(self.phase_s, f);
        let at = |i: usize| f.get(i).copied().unwrap_or(0.0);
        let k = self.scale;
        let offsets = [
            self.heading * Vec3::new(at(0), at(1), at(2)) * k,
            self.heading * Vec3::new(at(3), at(4), at(5)) * k,
        ];
        let pelvis_z = k * at(6);
        self.stance = primitive
            .meta()
            .feature_set
            .stance_index(dim)
            .and_then(|i| f.get(i))
            .and_then(|v| Stance::from_code(v.round().clamp(0.0, 2.0) as u8))
            .unwrap_or(Stance::DS);
        let support = self.stance.support();
        // Pelvis from the supporting feet.
        let mut sum = Vec3::zeros();
        let mut n = 0.0;
        for side in 0..2 {
            if support[side] {
                sum += self.anchors[side] - offsets[side];
                n += 1.0;
            }
        }
        let mut pelvis = if n > 0.0 {
            sum / n
        } else {
            self.anchors[0] - offsets[0]
        };
        pelvis.z = pelvis_z;
        for side in 0..2 {
            let target = pelvis + offsets[side];
            if support[side] {
                self.anchors[side].z = target.z;
            } else {
                self.anchors[side] = target;
            }
        }
        let p0 = self
            .template
            .position(Segment::Pelvis)
            .ok_or(PlayerError::Template {
                segment: Segment::Pelvis,
            })?;
        let d_pelvis = pelvis - p0;
        self.frame.clone_from(&self.template);
        self.frame.t_s = time_s;
        for s in UPPER_BODY {
            if let Some(p) = self
                .frame
                .segments
                .get_mut(s.index())
                .and_then(|p| p.as_mut())
            {
                p.translation.vector += d_pelvis;
            }
        }
        let forward = self.heading * Vec3::x();
        for (side, (hip_s, knee_s, ankle_s, toe_s)) in LEGS.iter().enumerate() {
            let d_foot = self.anchors[side] - self.template_feet[side];
            for s in [*ankle_s, *toe_s] {
                if let Some(p) = self
                    .frame
                    .segments
                    .get_mut(s.index())
                    .and_then(|p| p.as_mut())
                {
                    p.translation.vector += d_foot;
                }
            }
            if let Some(fp) = self.frame.feet.get_mut(side).and_then(|f| f.as_mut()) {
                fp.heel_in_world += d_foot;
                fp.toe_in_world += d_foot;
            }
            let (Some(hip0), Some(knee0), Some(ankle0)) = (
                self.template.pose(*hip_s).copied(),
                self.template.pose(*knee_s).copied(),
                self.template.position(*ankle_s),
            ) else {
                return Err(PlayerError::Template { segment: *hip_s });
            };
            let hip = hip0.translation.vector + d_pelvis;
            let ankle = ankle0 + d_foot;
            let knee0p = knee0.translation.vector;
            let a = (knee0p - hip0.translation.vector).norm();
            let b = (ankle0 - knee0p).norm();
            let v = ankle - hip;
            let dist = v.norm().clamp((a - b).abs() + 1e-6, a + b - 1e-6);
            let u = v / v.norm().max(1e-9);
            let x = (a * a - b * b + dist * dist) / (2.0 * dist);
            let h = (a * a - x * x).max(0.0).sqrt();
            let perp = forward - u * u.dot(&forward);
            let perp = if perp.norm() > 1e-9 {
                perp / perp.norm()
            } else {
                forward
            };
            let knee = hip + u * x + perp * h;
            let rot_of = |from: Vec3, to: Vec3| {
                Quat::rotation_between(&from, &to).unwrap_or_else(Quat::identity)
            };
            let thigh_rot = rot_of(knee0p - hip0.translation.vector, knee - hip);
            let shin_rot = rot_of(ankle0 - knee0p, ankle - knee);
            if let Some(p) = self
                .frame
                .segments
                .get_mut(hip_s.index())
                .and_then(|p| p.as_mut())
            {
                p.translation.vector = hip;
                p.rotation = thigh_rot * hip0.rotation;
            }
            if let Some(p) = self
                .frame
                .segments
                .get_mut(knee_s.index())
                .and_then(|p| p.as_mut())
            {
                p.translation.vector = knee;
                p.rotation = shin_rot * knee0.rotation;
            }
        }
        Ok(())
    }
}

/// The state of `primitive` at `phase_s`: the one whose learned entry phase was passed last.
pub fn state_at_phase(primitive: &PrimitiveModel, phase_s: f64) -> usize {
    let period = primitive.period_s();
    let mut best = (0usize, f64::INFINITY);
    for (k, e) in primitive.meta().state_entry_phase_s.iter().enumerate() {
        let since = (phase_s - e).rem_euclid(period);
        if since < best.1 {
            best = (k, since);
        }
    }
    best.0
}

/// The stance changes of a primitive's timeline after `phase_s` (at phase speed `v`), as
/// changes at times after `t_s`, written into `out` up to its length or `lookahead_s`;
/// returns how many were written.
pub fn upcoming_changes(
    events: &[PhaseEvent],
    period_s: f64,
    phase_s: f64,
    v: f64,
    t_s: f64,
    lookahead_s: f64,
    out: &mut [PredictedChange],
) -> usize {
    let m = events.len();
    if m == 0 || !(period_s > 0.0 && v > 0.0) {
        return 0;
    }
    let first = events.partition_point(|e| e.phase_s <= phase_s);
    let mut n = 0;
    for k in 0..out.len() * m {
        let Some(e) = events.get((first + k) % m) else {
            break;
        };
        let cycle = ((first + k) / m) as f64;
        let ahead = (e.phase_s + cycle * period_s - phase_s) / v;
        let Some(slot) = out.get_mut(n) else { break };
        if ahead > lookahead_s {
            break;
        }
        *slot = PredictedChange {
            t_s: t_s + ahead,
            ahead_s: ahead,
            from: e.from,
            to: e.to,
        };
        n += 1;
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upcoming_changes_wrap_around_the_cycle() {
        let ev = |phase_s: f64, from, to| PhaseEvent {
            phase_s,
            phase_sd_s: 0.0,
            from,
            to,
            count: 1,
        };
        let events = [
            ev(0.0, Stance::DS, Stance::LS),
            ev(0.4, Stance::LS, Stance::DS),
            ev(0.5, Stance::DS, Stance::RS),
            ev(0.9, Stance::RS, Stance::DS),
        ];
        let empty = PredictedChange {
            t_s: 0.0,
            ahead_s: 0.0,
            from: Stance::DS,
            to: Stance::DS,
        };
        let mut out = [empty; 8];
        let n = upcoming_changes(&events, 1.0, 0.45, 2.0, 10.0, 0.5, &mut out);
        // At phase 0.45 with speed 2: 0.5 in 0.025 s, 0.9 in 0.225, 1.0 in 0.275, 1.4 in 0.475.
        assert_eq!(n, 4);
        assert_eq!(out[0].to, Stance::RS);
        assert!((out[0].ahead_s - 0.025).abs() < 1e-12);
        assert!((out[2].t_s - 10.275).abs() < 1e-12);
        assert_eq!(out[3].from, Stance::LS);
        assert_eq!(upcoming_changes(&[], 1.0, 0.0, 1.0, 0.0, 1.0, &mut out), 0);
        let mut small = [empty; 2];
        assert_eq!(
            upcoming_changes(&events, 1.0, 0.0, 1.0, 0.0, 9.0, &mut small),
            2
        );
    }
}
