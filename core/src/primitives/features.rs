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
//! * `walking-normalised` (9 values, the default of [`crate::primitives::LearnOptions`] and
//!   of the bundled models): the `walking` values made independent of body size, so a model
//!   learned on some people fits people of another size: foot centres relative to the pelvis
//!   and the pelvis height in leg lengths, the pelvis speed in leg lengths per second, stance.
//!   The leg length is the mean over both legs of hip–knee plus knee–ankle (segment origins),
//!   averaged causally over the frames seen since the last reset ([`DEFAULT_LEG_LENGTH_M`]
//!   until a frame has a leg's segments). (Measuring the pelvis height from the lower foot
//!   instead, against captures whose feet drift up over a walk, was tried: leave one subject
//!   out on the CMU walks, its stance-change timing sd was 0.147 s against 0.127 s.)
//! * `whole-body`: robot joint angles after kinematic mapping plus stance; built by the
//!   retargeting layer through [`whole_body_features`].
//!
//! The heading is the yaw of the pelvis X axis (subject's forward).

use serde::{Deserialize, Serialize};

use crate::mocap::skeleton::{HumanFrame, Segment, Side, LEG_CHAINS};
use crate::mocap::stance::Stance;
use crate::spatial::{heading_rad, Quat, Vec3};

/// Which features to build.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum FeatureSet {
    /// Feet relative to the pelvis (heading frame), pelvis height and speed, stance.
    #[default]
    Walking,
    /// As `Walking` without the stance element.
    WalkingNoStance,
    /// As `Walking` in leg lengths (independent of body size).
    WalkingNormalised,
    /// Robot joint angles after kinematic mapping, plus stance.
    WholeBody,
}

impl FeatureSet {
    /// Number of values of the human-model feature sets (`None` for whole-body, whose size
    /// depends on the robot).
    pub fn dim(self) -> Option<usize> {
        match self {
            FeatureSet::Walking | FeatureSet::WalkingNormalised => Some(WALKING_DIM),
            FeatureSet::WalkingNoStance => Some(WALKING_DIM - 1),
            FeatureSet::WholeBody => None,
        }
    }

    /// Index of the discrete stance element, if the set has one.
    pub fn stance_index(self, dim: usize) -> Option<usize> {
        match self {
            FeatureSet::Walking | FeatureSet::WalkingNormalised | FeatureSet::WholeBody => {
                dim.checked_sub(1)
            }
            FeatureSet::WalkingNoStance => None,
        }
    }

    /// Names of the values, for files and the HMM inspector.
    pub fn names(self) -> Vec<String> {
        if self == FeatureSet::WalkingNormalised {
            return [
                "lfoot_x_leg",
                "lfoot_y_leg",
                "lfoot_z_leg",
                "rfoot_x_leg",
                "rfoot_y_leg",
                "rfoot_z_leg",
                "pelvis_z_leg",
                "pelvis_speed_leg_per_s",
                "stance",
            ]
            .iter()
            .map(|s| s.to_string())
            .collect();
        }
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
            FeatureSet::Walking | FeatureSet::WalkingNormalised => v.push("stance".into()),
            FeatureSet::WalkingNoStance => {}
            FeatureSet::WholeBody => v = vec!["stance".into()],
        }
        v
    }
}

/// Number of values of the `walking` set.
pub const WALKING_DIM: usize = 9;

/// Leg length assumed by `walking-normalised` until a frame shows both legs (m; an adult's
/// hip–ankle length).
pub const DEFAULT_LEG_LENGTH_M: f64 = 0.85;

/// Hip–knee plus knee–ankle, averaged over the legs the frame has (m).
pub fn leg_length_m(frame: &HumanFrame) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0u32);
    for (hip, knee, ankle) in LEG_CHAINS {
        if let (Some(h), Some(k), Some(a)) = (
            frame.position(hip),
            frame.position(knee),
            frame.position(ankle),
        ) {
            sum += (k - h).norm() + (a - k).norm();
            n += 1;
        }
    }
    (n > 0 && sum > 0.0).then(|| sum / f64::from(n))
}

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
    /// Sum and count of the leg lengths seen since the last reset (`walking-normalised`).
    leg_sum_m: f64,
    leg_frames: u64,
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
            leg_sum_m: 0.0,
            leg_frames: 0,
        }
    }

    /// The leg length in use (m): the mean of the frames seen, or the default before any.
    pub fn leg_length_m(&self) -> f64 {
        if self.leg_frames == 0 {
            DEFAULT_LEG_LENGTH_M
        } else {
            self.leg_sum_m / self.leg_frames as f64
        }
    }

    /// The feature set.
    pub fn set(&self) -> FeatureSet {
        self.set
    }

    /// Forgets the speed history and the leg length.
    pub fn reset(&mut self) {
        self.len = 0;
        self.leg_sum_m = 0.0;
        self.leg_frames = 0;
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
        let vals = if self.set == FeatureSet::WalkingNormalised {
            if let Some(leg) = leg_length_m(frame) {
                self.leg_sum_m += leg;
                self.leg_frames += 1;
            }
            let k = 1.0 / self.leg_length_m();
            [
                k * l.x,
                k * l.y,
                k * l.z,
                k * r.x,
                k * r.y,
                k * r.z,
                k * p.z,
                k * speed,
            ]
        } else {
            [l.x, l.y, l.z, r.x, r.y, r.z, p.z, speed]
        };
        for (o, v) in out.iter_mut().zip(vals.iter()) {
            *o = *v;
        }
        if matches!(
            self.set,
            FeatureSet::Walking | FeatureSet::WalkingNormalised
        ) {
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
    fn normalised_features_do_not_depend_on_body_size() {
        // The same walk by a person 1.3 times as large.
        let scaled = |f: &HumanFrame, k: f64| {
            let mut g = f.clone();
            for s in g.segments.iter_mut().flatten() {
                s.translation.vector *= k;
            }
            for foot in g.feet.iter_mut().flatten() {
                foot.heel_in_world *= k;
                foot.toe_in_world *= k;
            }
            g
        };
        let with_legs = |t: f64| {
            let mut f = frame(t, 1.2 * t, 0.4);
            for (hip, knee, ankle, y) in [
                (
                    Segment::LeftUpperLeg,
                    Segment::LeftLowerLeg,
                    Segment::LeftFoot,
                    0.1,
                ),
                (
                    Segment::RightUpperLeg,
                    Segment::RightLowerLeg,
                    Segment::RightFoot,
                    -0.1,
                ),
            ] {
                let x = 1.2 * t;
                f.segments[hip.index()] = Some(Iso3::translation(x, y, 0.85));
                f.segments[knee.index()] = Some(Iso3::translation(x + 0.1, y, 0.45));
                f.segments[ankle.index()] = Some(Iso3::translation(x, y, 0.05));
            }
            f
        };
        let mut a = FeatureExtractor::new(FeatureSet::WalkingNormalised, FeatureParams::default());
        let mut b = a.clone();
        let (mut fa, mut fb) = ([0.0; WALKING_DIM], [0.0; WALKING_DIM]);
        for k in 0..30 {
            let f = with_legs(k as f64 * 0.01);
            assert!(a.extract(&f, Stance::RS, &mut fa));
            assert!(b.extract(&scaled(&f, 1.3), Stance::RS, &mut fb));
        }
        let leg = 2.0 * (0.1f64.powi(2) + 0.4f64.powi(2)).sqrt();
        assert!((a.leg_length_m() - leg).abs() < 1e-9);
        assert!((b.leg_length_m() - 1.3 * leg).abs() < 1e-9);
        for (x, y) in fa.iter().zip(&fb) {
            assert!((x - y).abs() < 1e-9, "{fa:?} vs {fb:?}");
        }
        // Pelvis 0.9 m high, in leg lengths; speed 1.2 m/s likewise.
        assert!((fa[6] - 0.9 / leg).abs() < 1e-9, "{fa:?}");
        assert!((fa[7] - 1.2 / leg).abs() < 1e-9, "{fa:?}");
        assert_eq!(fa[8], 2.0);
        a.reset();
        assert_eq!(a.leg_length_m(), DEFAULT_LEG_LENGTH_M);
    }

    #[test]
    fn wrong_length_or_missing_segments_are_refused() {
        let mut ex = FeatureExtractor::new(FeatureSet::Walking, FeatureParams::default());
        let mut short = [0.0; 3];
        assert!(!ex.extract(&frame(0.0, 0.0, 0.0), Stance::DS, &mut short));
        let mut out = [0.0; WALKING_DIM];
        assert!(!ex.extract(&HumanFrame::empty(0.0), Stance::DS, &mut out));
        use clap::ValueEnum as _;
        for (name, set) in [
            ("walking", FeatureSet::Walking),
            ("walking-no-stance", FeatureSet::WalkingNoStance),
            ("walking-normalised", FeatureSet::WalkingNormalised),
            ("whole-body", FeatureSet::WholeBody),
        ] {
            assert_eq!(FeatureSet::from_str(name, false), Ok(set));
            // The CLI name is the model file's name.
            assert_eq!(serde_json::to_value(set).unwrap(), name);
        }
        assert_eq!(FeatureSet::Walking.names().len(), WALKING_DIM);
    }
}
