//! Seamless loops of a recorded clip: the performer walks on instead of jumping back.
//!
//! A walk recorded in a studio starts and ends at different places, in different gait
//! phases. Played in a loop as it is, the human would teleport back to the start at each
//! loop point, and a robot imitating the feet would see both feet jump by metres in one
//! frame. [`LoopPlan::find`] picks a loop at a matching gait phase: two lifts of the same
//! swing foot (the same support foot planted, the other foot leaving the ground), the first
//! early in the clip and the last late in it. From the later one the clip goes on at the
//! earlier one, its frames moved by the rigid ground-plane motion (a yaw and a horizontal
//! translation) that puts the earlier support foot onto the later one: the root is carried
//! on, and each pass of the loop continues where the last one ended. Without two such lifts
//! (a standing or squatting clip) the whole clip loops, aligned on the midpoint and heading
//! of the feet.
//!
//! [`LoopedPlayback`] follows a playhead over the clip with that continuity: a wrap from the
//! loop's end to its start moves the next pass by the loop's step; any other jump of the
//! playhead (a scrub, a restart elsewhere) re-anchors the new frame on the feet of the frame
//! before, so the performer's position never jumps, only the gait phase.
//!
//! Times are seconds from the clip's first frame; transforms are `world_from_world` motions
//! in the ground plane (Z up).

use super::skeleton::{HumanClip, HumanFrame, Segment, Side};
use super::stance::Stance;
use crate::spatial::{heading_rad, Iso3, Quat, Vec3};

/// Shortest loop (s): below this a clip loops whole.
const MIN_LOOP_S: f64 = 0.8;
/// A playhead that moves by more than this between two polls (s of clip time) has jumped.
pub const MAX_PLAYHEAD_STEP_S: f64 = 0.1;

/// Where a clip loops and how its passes are carried on.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct LoopPlan {
    /// Clip time the loop returns to (s).
    pub in_s: f64,
    /// Clip time the loop leaves (s); after it the clip continues at `in_s`.
    pub out_s: f64,
    /// The motion that carries a pass onto the next (ground plane: yaw and translation).
    pub step: Iso3,
    /// Whether the loop joins two lifts of the same foot (a gait-phase match); `false`: the
    /// whole clip loops, aligned on the feet.
    pub phase_matched: bool,
}

/// Pose of the human foot on the ground: its centre and heel→toe yaw.
fn foot_pose(frame: &HumanFrame, side: Side) -> Option<(Vec3, f64)> {
    let f = frame.foot(side)?;
    let d = f.toe_in_world - f.heel_in_world;
    let yaw = if d.x.hypot(d.y) > 1e-6 {
        d.y.atan2(d.x)
    } else {
        0.0
    };
    Some((f.centre_in_world(), yaw))
}

/// The anchor of a whole-body alignment: the feet's midpoint (or the pelvis) and the
/// pelvis heading.
fn body_anchor(frame: &HumanFrame) -> Option<(Vec3, f64)> {
    let yaw = frame
        .pose(Segment::Pelvis)
        .map(|p| heading_rad(&p.rotation))
        .unwrap_or(0.0);
    let centre = match (frame.foot(Side::Left), frame.foot(Side::Right)) {
        (Some(l), Some(r)) => 0.5 * (l.centre_in_world() + r.centre_in_world()),
        _ => frame.position(Segment::Pelvis)?,
    };
    Some((centre, yaw))
}

/// The ground-plane motion taking anchor `a` onto anchor `b` (yaw about Z, horizontal
/// translation).
fn ground_motion(a: (Vec3, f64), b: (Vec3, f64)) -> Iso3 {
    let r = Quat::from_axis_angle(&Vec3::z_axis(), b.1 - a.1);
    let mut t = b.0 - r * a.0;
    t.z = 0.0;
    Iso3::from_parts(nalgebra::Translation3::from(t), r)
}

/// The frame of `clip` at clip time `t_s` (the last frame at or before it).
fn frame_at(clip: &HumanClip, t_s: f64) -> Option<&HumanFrame> {
    let t0 = clip.frames.first()?.t_s;
    let i = clip
        .frames
        .partition_point(|f| f.t_s - t0 <= t_s)
        .saturating_sub(1);
    clip.frames.get(i)
}

impl LoopPlan {
    /// The loop of `clip` given its stance changes `(time from the first frame s, from, to)`
    /// (see the module docs). A clip without frames loops over nothing (`in_s = out_s = 0`).
    pub fn find(clip: &HumanClip, changes: &[(f64, Stance, Stance)]) -> LoopPlan {
        let duration = clip.duration_s();
        let lifts = |support: Stance| -> Vec<f64> {
            changes
                .iter()
                .filter(|(_, from, to)| *from == Stance::DS && *to == support)
                .map(|(t, _, _)| *t)
                .collect()
        };
        let mut best: Option<(f64, f64, Side)> = None;
        for (support, side) in [(Stance::LS, Side::Left), (Stance::RS, Side::Right)] {
            let times = lifts(support);
            if let (Some(&a), Some(&b)) = (times.first(), times.last()) {
                if b - a >= MIN_LOOP_S && best.is_none_or(|(x, y, _)| b - a > y - x) {
                    best = Some((a, b, side));
                }
            }
        }
        if let Some((a, b, side)) = best {
            let poses = (
                frame_at(clip, a).and_then(|f| foot_pose(f, side)),
                frame_at(clip, b).and_then(|f| foot_pose(f, side)),
            );
            if let (Some(pa), Some(pb)) = poses {
                return LoopPlan {
                    in_s: a,
                    out_s: b,
                    step: ground_motion(pa, pb),
                    phase_matched: true,
                };
            }
        }
        let anchors = (
            clip.frames.first().and_then(body_anchor),
            clip.frames.last().and_then(body_anchor),
        );
        let step = match anchors {
            (Some(a), Some(b)) => ground_motion(a, b),
            _ => Iso3::identity(),
        };
        LoopPlan {
            in_s: 0.0,
            out_s: duration.max(0.0),
            step,
            phase_matched: false,
        }
    }

    /// Length of one pass (s).
    pub fn period_s(&self) -> f64 {
        self.out_s - self.in_s
    }

    /// Clip time of play time `t_s` (s from the start of playback): the clip up to
    /// `out_s`, then the loop `[in_s, out_s)` over and over; also the pass (0 before the
    /// first wrap).
    pub fn clip_time(&self, t_s: f64) -> (f64, u64) {
        let period = self.period_s();
        if t_s < self.out_s || period <= 0.0 {
            return (t_s.min(self.out_s.max(0.0)).max(0.0), 0);
        }
        let k = ((t_s - self.in_s) / period).floor();
        let tau = self.in_s + (t_s - self.in_s - k * period);
        (tau.clamp(self.in_s, self.out_s), k.max(0.0) as u64)
    }
}

/// What [`LoopedPlayback::frame`] did.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum PlaybackStep {
    /// The playhead moved on (or stayed).
    Continued,
    /// It wrapped from the loop's end to its start: the next pass is carried on.
    Wrapped,
    /// It jumped (scrub, restart): the frame was re-anchored on the previous one's feet.
    Jumped,
}

/// A playhead over a clip, played with the loop's continuity (see the module docs).
#[derive(Clone, Debug)]
pub struct LoopedPlayback {
    plan: LoopPlan,
    world_from_pass: Iso3,
    last_t_s: Option<f64>,
}

impl LoopedPlayback {
    /// Playback of a clip looping by `plan`.
    pub fn new(plan: LoopPlan) -> Self {
        Self {
            plan,
            world_from_pass: Iso3::identity(),
            last_t_s: None,
        }
    }

    /// The loop.
    pub fn plan(&self) -> &LoopPlan {
        &self.plan
    }

    /// The motion applied to the clip's frames now.
    pub fn world_from_pass(&self) -> &Iso3 {
        &self.world_from_pass
    }

    /// Writes the frame of clip time `t_s` into `out` (the clip's frame at or before it,
    /// moved by the current pass's motion; its time stamp left as the clip's) and says how
    /// the playhead moved since the last call. Does not allocate once `out` has the frame's
    /// shape. Without a frame at `t_s`, `out` is left as it was.
    pub fn frame(&mut self, clip: &HumanClip, t_s: f64, out: &mut HumanFrame) -> PlaybackStep {
        let step = match self.last_t_s {
            None => PlaybackStep::Continued,
            Some(prev) => {
                let wrapped = t_s < prev
                    && prev >= self.plan.out_s - MAX_PLAYHEAD_STEP_S
                    && t_s <= self.plan.in_s + MAX_PLAYHEAD_STEP_S;
                if wrapped {
                    self.world_from_pass *= self.plan.step;
                    PlaybackStep::Wrapped
                } else if (t_s - prev).abs() > MAX_PLAYHEAD_STEP_S {
                    let before = frame_at(clip, prev).and_then(body_anchor);
                    let after = frame_at(clip, t_s).and_then(body_anchor);
                    if let (Some(b), Some(a)) = (before, after) {
                        let w = self.world_from_pass;
                        let b_world = (w * nalgebra::Point3::from(b.0), b.1 + yaw_of(&w));
                        self.world_from_pass = ground_motion(a, (b_world.0.coords, b_world.1));
                    }
                    PlaybackStep::Jumped
                } else {
                    PlaybackStep::Continued
                }
            }
        };
        self.last_t_s = Some(t_s);
        if let Some(f) = frame_at(clip, t_s) {
            out.clone_from(f);
            apply(&self.world_from_pass, out);
        }
        step
    }
}

fn yaw_of(w: &Iso3) -> f64 {
    heading_rad(&w.rotation)
}

/// Moves every segment and foot point of `frame` by the ground-plane motion `w`.
pub fn apply(w: &Iso3, frame: &mut HumanFrame) {
    if *w == Iso3::identity() {
        return;
    }
    for seg in frame.segments.iter_mut().flatten() {
        *seg = w * *seg;
    }
    for foot in frame.feet.iter_mut().flatten() {
        foot.heel_in_world = (w * nalgebra::Point3::from(foot.heel_in_world)).coords;
        foot.toe_in_world = (w * nalgebra::Point3::from(foot.toe_in_world)).coords;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mocap::load::load_clip;
    use crate::mocap::stance::{estimate_clip, StanceParams};

    fn walk() -> (HumanClip, Vec<(f64, Stance, Stance)>) {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../assets/mocap/cmu/subject07/07_01.bvh");
        let clip = load_clip(&path).unwrap();
        let t0 = clip.frames[0].t_s;
        let changes = estimate_clip(&clip, &StanceParams::default())
            .changes
            .iter()
            .map(|c| (c.t_s - t0, c.from, c.to))
            .collect();
        (clip, changes)
    }

    fn centre(f: &HumanFrame, side: Side) -> Vec3 {
        f.foot(side).unwrap().centre_in_world()
    }

    #[test]
    fn a_walk_loops_at_a_matching_gait_phase_with_the_root_carried_on() {
        let (clip, changes) = walk();
        let plan = LoopPlan::find(&clip, &changes);
        assert!(plan.phase_matched, "{plan:?}");
        assert!(plan.period_s() >= MIN_LOOP_S, "{plan:?}");
        assert!(plan.out_s <= clip.duration_s() && plan.in_s >= 0.0);
        // The walk goes forward: the step moves the next pass by about the loop's distance.
        assert!(plan.step.translation.vector.norm() > 0.5, "{plan:?}");
        // Played across the loop point, the feet move no more per frame than while walking.
        let mut playback = LoopedPlayback::new(plan);
        let mut frame = HumanFrame::empty(0.0);
        let mut last: Option<[Vec3; 2]> = None;
        let mut largest_within = 0.0f64;
        let mut largest_across = 0.0f64;
        let dt = 1.0 / clip.rate_hz;
        let mut t = 0.0;
        while t < plan.out_s + 2.0 * plan.period_s() {
            let (clip_t, _) = plan.clip_time(t);
            let step = playback.frame(&clip, clip_t, &mut frame);
            let feet = [centre(&frame, Side::Left), centre(&frame, Side::Right)];
            if let Some(prev) = last {
                let d = (feet[0] - prev[0]).norm().max((feet[1] - prev[1]).norm());
                if step == PlaybackStep::Wrapped {
                    largest_across = largest_across.max(d);
                } else {
                    assert_eq!(step, PlaybackStep::Continued);
                    largest_within = largest_within.max(d);
                }
            }
            last = Some(feet);
            t += dt;
        }
        assert!(largest_across > 0.0, "no loop point was crossed");
        assert!(
            largest_across <= largest_within + 0.02,
            "across the loop {largest_across} m, within {largest_within} m"
        );
    }

    #[test]
    fn a_jump_of_the_playhead_keeps_the_performer_in_place() {
        let (clip, changes) = walk();
        let plan = LoopPlan::find(&clip, &changes);
        let mut playback = LoopedPlayback::new(plan);
        let mut frame = HumanFrame::empty(0.0);
        playback.frame(&clip, 3.0, &mut frame);
        let before = body_anchor(&frame).unwrap();
        assert_eq!(playback.frame(&clip, 0.4, &mut frame), PlaybackStep::Jumped);
        let after = body_anchor(&frame).unwrap();
        let d = (after.0 - before.0).xy().norm();
        assert!(d < 1e-9, "the feet midpoint moved {d} m");
        assert!((after.1 - before.1).abs() < 1e-9);
    }

    #[test]
    fn a_clip_without_two_lifts_of_one_foot_loops_whole() {
        let (mut clip, _) = walk();
        clip.frames.truncate(30);
        let plan = LoopPlan::find(&clip, &[]);
        assert!(!plan.phase_matched);
        assert_eq!(plan.in_s, 0.0);
        assert!((plan.out_s - clip.duration_s()).abs() < 1e-12);
        assert_eq!(plan.clip_time(plan.out_s + 0.1).1, 1);
    }
}
