//! Spatial feature vectors for motion primitives, built from the canonical human.
//!
//! The same causal [`FeatureExtractor`] runs offline (training on recordings) and online
//! (recognition in the control loop), so a model never sees features computed differently
//! from the ones it was trained on. Speeds are backward differences over
//! [`FeatureParams::speed_window_s`].
//!
//! Feature sets ([`FeatureSet`]):
//! * `walking` (default, 9 values): left foot centre and right foot centre relative to the
//!   pelvis in the heading-aligned frame (x forward, y left, z up; metres), pelvis height
//!   (m), pelvis horizontal speed (m/s), stance code (DS 0, LS 1, RS 2; the discrete element).
//! * `walking-no-stance` (8 values): the same without the stance element.
//! * `whole-body`: robot joint angles after kinematic mapping plus stance; built by the
//!   retargeting layer through [`whole_body_features`].
//!
//! The heading is the yaw of the pelvis X axis (subject's forward).

use serde::{Deserialize, Serialize};

use crate::mocap::skeleton::{HumanFrame, Segment, Side};
use crate::mocap::stance::Stance;
use crate::spatial::{heading_rad, Quat, Vec3};

/// Which features to build.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum FeatureSet {
    /// Feet relative to the pelvis (heading frame), pelvis height and speed, stance.
    #[default]
    Walking,
    /// As `Walking` without the stance element.
    WalkingNoStance,
    /// Robot joint angles after kinematic mapping, plus stance.
    WholeBody,
}

impl FeatureSet {
    /// Parses the CLI name.
    pub fn parse(s: &str) -> Option<FeatureSet> {
        match s {
            "walking" => Some(FeatureSet::Walking),
            "walking-no-stance" => Some(FeatureSet::WalkingNoStance),
            "whole-body" => Some(FeatureSet::WholeBody),
            _ => None,
        }
    }

    /// Number of values of the human-model feature sets (`None` for whole-body, whose size
    /// depends on the robot).
    pub fn dim(self) -> Option<usize> {
        match self {
            FeatureSet::Walking => Some(WALKING_DIM),
            FeatureSet::WalkingNoStance => Some(WALKING_DIM - 1),
            FeatureSet::WholeBody => None,
        }
    }

    /// Index of the discrete stance element, if the set has one.
    pub fn stance_index(self, dim: usize) -> Option<usize> {
        match self {
            FeatureSet::Walking | FeatureSet::WholeBody => dim.checked_sub(1),
            FeatureSet::WalkingNoStance => None,
        }
    }

    /// Names of the values, for files and the HMM inspector.
    pub fn names(self) -> Vec<String> {
        let mut v: Vec<String> = [
            "lfoot_x_m",
            "lfoot_y_m",
            "lfoot_z_m",
            "rfoot_x_m",
            "rfoot_y_m",
            "rfoot_z_m",
            "pelvis_z_m",
            "pelvis_speed_m_s",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        match self {
            FeatureSet::Walking => v.push("stance".into()),
            FeatureSet::WalkingNoStance => {}
            FeatureSet::WholeBody => v = vec!["stance".into()],
        }
        v
    }
}

/// Number of values of the `walking` set.
pub const WALKING_DIM: usize = 9;

/// Parameters of feature extraction.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeatureParams {
    /// Window of the backward-difference pelvis speed, seconds.
    pub speed_window_s: f64,
}

impl Default for FeatureParams {
    fn default() -> Self {
        FeatureParams {
            speed_window_s: 0.1,
        }
    }
}

const RING: usize = 64;

/// Causal feature extractor (allocation-free per frame).
#[derive(Clone, Debug)]
pub struct FeatureExtractor {
    set: FeatureSet,
    params: FeatureParams,
    pelvis: [Vec3; RING],
    times: [f64; RING],
    head: usize,
    len: usize,
}

impl FeatureExtractor {
    /// New extractor for a human-model feature set.
    pub fn new(set: FeatureSet, params: FeatureParams) -> FeatureExtractor {
        FeatureExtractor {
            set,
            params,
            pelvis: [Vec3::zeros(); RING],
            times: [0.0; RING],
            head: 0,
            len: 0,
        }
    }

    /// The feature set.
    pub fn set(&self) -> FeatureSet {
        self.set
    }

    /// Forgets the speed history.
    pub fn reset(&mut self) {
        self.len = 0;
    }

    /// Writes the features of `frame` (with its estimated `stance`) into `out`; returns
    /// `false` (and leaves `out` untouched) when the frame lacks the pelvis or a foot, or
    /// `out` has the wrong length.
    pub fn extract(&mut self, frame: &HumanFrame, stance: Stance, out: &mut [f64]) -> bool {
        let Some(dim) = self.set.dim() else {
            return false;
        };
        if out.len() != dim {
            return false;
        }
        let Some(pelvis) = frame.pose(Segment::Pelvis) else {
            return false;
        };
        let (Some(lf), Some(rf)) = (frame.foot(Side::Left), frame.foot(Side::Right)) else {
            return false;
        };
        let p = pelvis.translation.vector;
        let yaw = heading_rad(&pelvis.rotation);
        let heading_from_world = Quat::from_axis_angle(&Vec3::z_axis(), -yaw);
        let l = heading_from_world * (lf.centre_in_world() - p);
        let r = heading_from_world * (rf.centre_in_world() - p);

        // Pelvis speed over the window.
        self.head = (self.head + 1) % RING;
        self.pelvis[self.head] = p;
        self.times[self.head] = frame.t_s;
        self.len = (self.len + 1).min(RING);
        let mut back = 0;
        for k in 1..self.len {
            back = k;
            let idx = (self.head + RING - k) % RING;
            if frame.t_s - self.times[idx] >= self.params.speed_window_s {
                break;
            }
        }
        let old = (self.head + RING - back) % RING;
        let span = frame.t_s - self.times[old];
        let speed = if back > 0 && span > 0.0 {
            let d = p - self.pelvis[old];
            (d.x * d.x + d.y * d.y).sqrt() / span
        } else {
            0.0
        };
        let vals = [l.x, l.y, l.z, r.x, r.y, r.z, p.z, speed];
        for (o, v) in out.iter_mut().zip(vals.iter()) {
            *o = *v;
        }
        if self.set == FeatureSet::Walking {
            if let Some(last) = out.last_mut() {
                *last = f64::from(stance.code());
            }
        }
        true
    }
}

/// Whole-body features: robot joint angles (radians, actuator order) then the stance code.
pub fn whole_body_features(joints_rad: &[f64], stance: Stance, out: &mut Vec<f64>) {
    out.clear();
    out.extend_from_slice(joints_rad);
    out.push(f64::from(stance.code()));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mocap::skeleton::FootPoints;
    use crate::spatial::Iso3;

    fn frame(t: f64, x: f64, yaw: f64) -> HumanFrame {
        let mut f = HumanFrame::empty(t);
        let rot = Quat::from_axis_angle(&Vec3::z_axis(), yaw);
        f.segments[Segment::Pelvis.index()] = Some(Iso3::from_parts(
            nalgebra::Translation3::new(x, 0.0, 0.9),
            rot,
        ));
        // Left foot 0.1 m to the subject's left, 0.3 m ahead.
        let ahead = rot * Vec3::new(0.3, 0.1, 0.0);
        let right = rot * Vec3::new(-0.1, -0.1, 0.0);
        let at = |d: Vec3| FootPoints {
            heel_in_world: Vec3::new(x, 0.0, 0.0) + d - rot * Vec3::new(0.1, 0.0, 0.0),
            toe_in_world: Vec3::new(x, 0.0, 0.0) + d + rot * Vec3::new(0.1, 0.0, 0.0),
        };
        f.feet = [Some(at(ahead)), Some(at(right))];
        f
    }

    #[test]
    fn features_are_heading_invariant_and_speed_is_measured() {
        for yaw in [0.0, 1.0, -2.5] {
            let mut ex = FeatureExtractor::new(FeatureSet::Walking, FeatureParams::default());
            let mut out = [0.0; WALKING_DIM];
            for k in 0..30 {
                let t = k as f64 * 0.01;
                assert!(ex.extract(&frame(t, 1.2 * t, yaw), Stance::LS, &mut out));
            }
            assert!((out[0] - 0.3).abs() < 1e-9, "yaw {yaw}: {out:?}");
            assert!((out[1] - 0.1).abs() < 1e-9);
            assert!((out[2] + 0.9).abs() < 1e-9);
            assert!((out[3] + 0.1).abs() < 1e-9);
            assert!((out[6] - 0.9).abs() < 1e-9);
            assert!((out[7] - 1.2).abs() < 1e-9, "speed {}", out[7]);
            assert_eq!(out[8], 1.0);
        }
    }

    #[test]
    fn wrong_length_or_missing_segments_are_refused() {
        let mut ex = FeatureExtractor::new(FeatureSet::Walking, FeatureParams::default());
        let mut short = [0.0; 3];
        assert!(!ex.extract(&frame(0.0, 0.0, 0.0), Stance::DS, &mut short));
        let mut out = [0.0; WALKING_DIM];
        assert!(!ex.extract(&HumanFrame::empty(0.0), Stance::DS, &mut out));
        assert_eq!(FeatureSet::parse("walking"), Some(FeatureSet::Walking));
        assert_eq!(FeatureSet::Walking.names().len(), WALKING_DIM);
    }
}
