//! Human foot stance estimation (source paper §3.2): per frame double support (DS), left
//! support (LS) or right support (RS), and the stance-change events.
//!
//! A foot supports the body when
//! (a) it is not the higher foot by more than [`StanceParams::height_threshold_m`] (and not
//!     above [`StanceParams::max_support_height_m`] from the ground), and
//! (b) its slowest contact point (heel or toe) has moved slower than
//!     [`StanceParams::speed_threshold_m_s`] for at least [`StanceParams::min_still_s`].
//! A supporting foot keeps supporting (hysteresis) until rule (a) fails, it moves faster
//! than [`StanceParams::lift_speed_threshold_m_s`], or its lowest point rises more than
//! [`StanceParams::lift_height_m`] above where it stood (toe-off). Both feet supporting → DS; one → LS or RS; neither (flight, or a foot still settling)
//! keeps the previous stance.
//!
//! [`StanceEstimator`] is the causal, per-frame form used in the control loop: a foot's
//! support begins `min_still_s` after it stops. [`estimate_clip`] is the offline form used
//! for labelling recordings (HMM training, evaluation): the same decisions, with each
//! support onset dated back to the frame where the stillness began.
//!
//! Speeds are backward differences over [`StanceParams::speed_window_s`]; heights are
//! above the clip's ground (z = 0 after normalisation). Units: metres, seconds.

use serde::{Deserialize, Serialize};

use super::skeleton::{FootPoints, HumanClip, HumanFrame};

pub use crate::gait::Stance;

/// Parameters of the stance estimator. Defaults chosen on the CMU and force-plate data
/// (see the README's stance section for the figures).
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StanceParams {
    /// (a) A foot higher than the other by more than this does not support, metres.
    pub height_threshold_m: f64,
    /// A foot whose lowest point is higher than this above the ground does not support.
    pub max_support_height_m: f64,
    /// (b) A foot supports only while slower than this, m/s.
    pub speed_threshold_m_s: f64,
    /// (b) … for at least this long, seconds.
    pub min_still_s: f64,
    /// A supporting foot keeps supporting until it moves faster than this (hysteresis
    /// against flicker while the foot rolls over), m/s. Not below `speed_threshold_m_s`.
    pub lift_speed_threshold_m_s: f64,
    /// A supporting foot stops supporting once its lowest point rises this far above the
    /// lowest height it had while supporting (toe-off), metres.
    pub lift_height_m: f64,
    /// Window of the backward-difference speed, seconds.
    pub speed_window_s: f64,
}

impl Default for StanceParams {
    fn default() -> Self {
        StanceParams {
            height_threshold_m: 0.04,
            max_support_height_m: 0.10,
            speed_threshold_m_s: 0.60,
            min_still_s: 0.02,
            lift_speed_threshold_m_s: 1.0,
            lift_height_m: 0.01,
            speed_window_s: 0.025,
        }
    }
}

/// A change of stance at `t_s`.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StanceChange {
    pub t_s: f64,
    pub from: Stance,
    pub to: Stance,
}

/// Capacity of the estimator's history ring (frames): enough for the speed window at
/// 240 Hz with margin.
const HISTORY: usize = 64;

/// Causal per-frame stance estimator; allocation-free after construction.
#[derive(Clone, Debug)]
pub struct StanceEstimator {
    params: StanceParams,
    history: [[Option<FootPoints>; 2]; HISTORY],
    times: [f64; HISTORY],
    head: usize,
    len: usize,
    still_s: [f64; 2],
    supporting: [bool; 2],
    support_height_m: [f64; 2],
    stance: Stance,
    last_t_s: Option<f64>,
}

/// What the estimator decided for one frame.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct StanceSample {
    pub stance: Stance,
    /// Per-foot support after rules (a) and (b).
    pub support: [bool; 2],
    /// Per-foot time since the foot became still (0 when moving), seconds.
    pub still_s: [f64; 2],
}

impl StanceEstimator {
    /// New estimator starting in double support.
    pub fn new(params: StanceParams) -> StanceEstimator {
        StanceEstimator {
            params,
            history: [[None; 2]; HISTORY],
            times: [0.0; HISTORY],
            head: 0,
            len: 0,
            still_s: [0.0; 2],
            supporting: [false; 2],
            support_height_m: [0.0; 2],
            stance: Stance::DS,
            last_t_s: None,
        }
    }

    /// Replaces the parameters (live tuning); the state is kept.
    pub fn set_params(&mut self, params: StanceParams) {
        self.params = params;
    }

    /// Current parameters.
    pub fn params(&self) -> &StanceParams {
        &self.params
    }

    /// Current stance.
    pub fn stance(&self) -> Stance {
        self.stance
    }

    /// Forgets the history (e.g. after a mocap dropout).
    pub fn reset(&mut self) {
        self.len = 0;
        self.still_s = [0.0; 2];
        self.supporting = [false; 2];
        self.last_t_s = None;
    }

    /// Feeds one frame; frames must come in time order.
    pub fn update(&mut self, frame: &HumanFrame) -> StanceSample {
        let t = frame.t_s;
        let dt = match self.last_t_s {
            Some(prev) if t > prev => t - prev,
            Some(_) => 0.0,
            None => 0.0,
        };
        self.last_t_s = Some(t);
        self.head = (self.head + 1) % HISTORY;
        self.history[self.head] = frame.feet;
        self.times[self.head] = t;
        self.len = (self.len + 1).min(HISTORY);

        // Speed: backward difference over the window (the oldest sample within it).
        let mut back = 0usize;
        for k in 1..self.len {
            let idx = (self.head + HISTORY - k) % HISTORY;
            back = k;
            if t - self.times[idx] >= self.params.speed_window_s {
                break;
            }
        }
        let old_idx = (self.head + HISTORY - back) % HISTORY;
        let span = t - self.times[old_idx];

        let heights = [
            frame.feet[0].map(|f| f.min_height_m()),
            frame.feet[1].map(|f| f.min_height_m()),
        ];
        let mut support = [false; 2];
        for side in 0..2 {
            let (Some(now), Some(h)) = (frame.feet[side], heights[side]) else {
                self.still_s[side] = 0.0;
                continue;
            };
            let speed = match (self.history[old_idx][side], back > 0 && span > 0.0) {
                (Some(old), true) => {
                    let vh = (now.heel_in_world - old.heel_in_world).norm() / span;
                    let vt = (now.toe_in_world - old.toe_in_world).norm() / span;
                    vh.min(vt)
                }
                _ => 0.0,
            };
            let other = heights[1 - side];
            let higher = other.is_some_and(|o| h - o > self.params.height_threshold_m);
            let low = h <= self.params.max_support_height_m;
            let lift = self
                .params
                .lift_speed_threshold_m_s
                .max(self.params.speed_threshold_m_s);
            let threshold = if self.supporting[side] {
                lift
            } else {
                self.params.speed_threshold_m_s
            };
            let lifted = self.supporting[side]
                && h - self.support_height_m[side] > self.params.lift_height_m;
            if speed < threshold && !higher && low && !lifted {
                self.still_s[side] += dt;
            } else {
                self.still_s[side] = 0.0;
            }
            // The very first frame has no history: trust rule (a) alone.
            let still_enough = self.still_s[side] + 1e-9 >= self.params.min_still_s
                || (self.len == 1 && !higher && low);
            support[side] = still_enough && !higher && low && !lifted;
            if support[side] {
                self.support_height_m[side] = if self.supporting[side] {
                    self.support_height_m[side].min(h)
                } else {
                    h
                };
            }
        }
        self.supporting = support;
        if let Some(s) = Stance::from_support(support) {
            self.stance = s;
        }
        StanceSample {
            stance: self.stance,
            support,
            still_s: self.still_s,
        }
    }
}

/// Stance of a whole clip.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StanceTrack {
    /// Frame times, seconds.
    pub t_s: Vec<f64>,
    pub stance: Vec<Stance>,
    /// Per-frame, per-foot support (index 0 left).
    pub support: Vec<[bool; 2]>,
    pub changes: Vec<StanceChange>,
}

impl StanceTrack {
    /// Number of single-support phases (steps).
    pub fn step_count(&self) -> usize {
        self.changes
            .iter()
            .filter(|c| c.from == Stance::DS && c.to != Stance::DS)
            .count()
    }
}

/// Offline stance of a clip: the causal decisions with support onsets dated back to the
/// start of the stillness that confirmed them.
pub fn estimate_clip(clip: &HumanClip, params: &StanceParams) -> StanceTrack {
    let mut est = StanceEstimator::new(*params);
    let n = clip.frames.len();
    let mut support: Vec<[bool; 2]> = Vec::with_capacity(n);
    for (i, f) in clip.frames.iter().enumerate() {
        let s = est.update(f);
        let sup = s.support;
        for side in 0..2 {
            if sup[side] {
                // Date back: mark the frames of this stillness as supporting.
                let start_t = f.t_s - s.still_s[side];
                let mut j = i;
                while j > 0 {
                    j -= 1;
                    let Some(prev) = clip.frames.get(j) else {
                        break;
                    };
                    if prev.t_s + 1e-9 < start_t {
                        break;
                    }
                    if let Some(p) = support.get_mut(j) {
                        if p[side] {
                            break;
                        }
                        p[side] = true;
                    }
                }
            }
        }
        support.push(sup);
    }
    let mut stance = Vec::with_capacity(n);
    let mut current = Stance::DS;
    let mut changes = Vec::new();
    let mut t_s = Vec::with_capacity(n);
    for (i, sup) in support.iter().enumerate() {
        let t = clip.frames.get(i).map(|f| f.t_s).unwrap_or(0.0);
        if let Some(s) = Stance::from_support(*sup) {
            if s != current && i > 0 {
                changes.push(StanceChange {
                    t_s: t,
                    from: current,
                    to: s,
                });
            }
            current = s;
        } else if i == 0 {
            current = Stance::DS;
        }
        stance.push(current);
        t_s.push(t);
    }
    StanceTrack {
        t_s,
        stance,
        support,
        changes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mocap::skeleton::ClipMeta;
    use crate::spatial::Vec3;

    /// Synthetic gait: each foot alternates 0.6 s stance and 0.4 s swing (lifted 8 cm,
    /// moving forward at 1.5 m/s), right half a cycle behind; so DS phases of 0.1 s.
    fn synthetic_walk(rate_hz: f64) -> HumanClip {
        let n = (3.0 * rate_hz) as usize;
        let mut frames = Vec::new();
        for k in 0..n {
            let t = k as f64 / rate_hz;
            let mut f = HumanFrame::empty(t);
            for side in 0..2 {
                let phase = (t + if side == 1 { 0.5 } else { 0.0 }) % 1.0;
                let cycles = ((t + if side == 1 { 0.5 } else { 0.0 }) / 1.0).floor();
                let (x, z) = if phase < 0.6 {
                    (cycles * 0.6, 0.0)
                } else {
                    let s = (phase - 0.6) / 0.4;
                    (
                        cycles * 0.6 + 0.6 * s,
                        0.08 * (std::f64::consts::PI * s).sin(),
                    )
                };
                let y = if side == 0 { 0.1 } else { -0.1 };
                f.feet[side] = Some(FootPoints {
                    heel_in_world: Vec3::new(x, y, z),
                    toe_in_world: Vec3::new(x + 0.2, y, z),
                });
            }
            frames.push(f);
        }
        HumanClip {
            meta: ClipMeta::in_metres("synthetic", "test", "feet"),
            rate_hz,
            frames,
            contacts: None,
        }
    }

    #[test]
    fn synthetic_walk_alternates_with_double_support_between() {
        for rate in [30.0, 120.0, 240.0] {
            let clip = synthetic_walk(rate);
            let track = estimate_clip(&clip, &StanceParams::default());
            assert!(track.step_count() >= 4, "rate {rate}: {:?}", track.changes);
            for w in track.changes.windows(2) {
                // Never LS directly to RS: DS in between.
                assert!(
                    !(w[0].to == Stance::LS && w[1].to == Stance::RS
                        || w[0].to == Stance::RS && w[1].to == Stance::LS),
                    "rate {rate}: {:?}",
                    track.changes
                );
            }
            // The left foot lifts at t = 0.6 + k: the DS→RS change must be within a frame
            // or two of that (swing starts rising slowly, so allow 50 ms).
            let lifts: Vec<f64> = track
                .changes
                .iter()
                .filter(|c| c.from == Stance::DS && c.to == Stance::RS)
                .map(|c| c.t_s)
                .collect();
            assert!(!lifts.is_empty());
            for t in lifts {
                let e = (t - 0.6).rem_euclid(1.0);
                let e = e.min(1.0 - e);
                assert!(e < 0.05, "rate {rate}: lift at {t}");
            }
        }
    }

    #[test]
    fn online_estimator_lags_by_min_still() {
        let clip = synthetic_walk(120.0);
        let params = StanceParams::default();
        let mut est = StanceEstimator::new(params);
        let offline = estimate_clip(&clip, &params);
        let mut online = Vec::new();
        for f in &clip.frames {
            online.push(est.update(f).stance);
        }
        // Landings (SS → DS) come later online than offline, by about min_still_s.
        let first_ds_online =
            (30..online.len()).find(|&i| online[i] == Stance::DS && online[i - 1] != Stance::DS);
        let first_ds_offline = (30..offline.stance.len())
            .find(|&i| offline.stance[i] == Stance::DS && offline.stance[i - 1] != Stance::DS);
        let (Some(a), Some(b)) = (first_ds_online, first_ds_offline) else {
            panic!("no landing found");
        };
        assert!(a >= b, "online {a} offline {b}");
        assert!(a - b <= 4, "online {a} offline {b}");
    }

    #[test]
    fn a_raised_still_foot_does_not_support() {
        let mut clip = synthetic_walk(120.0);
        for f in &mut clip.frames {
            if let Some(l) = f.feet[0].as_mut() {
                l.heel_in_world = Vec3::new(0.0, 0.1, 0.2);
                l.toe_in_world = Vec3::new(0.2, 0.1, 0.2);
            }
            if let Some(r) = f.feet[1].as_mut() {
                r.heel_in_world = Vec3::new(0.0, -0.1, 0.0);
                r.toe_in_world = Vec3::new(0.2, -0.1, 0.0);
            }
        }
        let track = estimate_clip(&clip, &StanceParams::default());
        assert!(track.stance.iter().skip(2).all(|s| *s == Stance::RS));
    }

    #[test]
    fn stance_params_reject_unknown_fields() {
        let ok: StanceParams = toml::from_str("speed_threshold_m_s = 0.5").unwrap();
        assert_eq!(ok.speed_threshold_m_s, 0.5);
        assert!(toml::from_str::<StanceParams>("speed_threshold = 0.5").is_err());
    }
}
