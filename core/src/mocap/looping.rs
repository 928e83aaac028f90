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
use crate::spatial::{heading_rad, wrap_angle_rad, Iso3, Quat, Vec3};

/// A loop whose planted feet differ by less than this in heading (rad) is a straight walk:
/// its passes are carried on without turning.
const STRAIGHT_YAW_RAD: f64 = 0.175;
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

/// The anchor of a whole-body alignment: the feet's midpoint and their mean heel→toe
/// heading (the pelvis and its heading without both feet; the pelvis yaws with every step,
/// the feet on the ground do not).
fn body_anchor(frame: &HumanFrame) -> Option<(Vec3, f64)> {
    match (foot_pose(frame, Side::Left), foot_pose(frame, Side::Right)) {
        (Some((cl, yl)), Some((cr, yr))) => {
            let yaw = (yl.sin() + yr.sin()).atan2(yl.cos() + yr.cos());
            Some((0.5 * (cl + cr), yaw))
        }
        _ => {
            let pelvis = frame.pose(Segment::Pelvis)?;
            Some((pelvis.translation.vector, heading_rad(&pelvis.rotation)))
        }
    }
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
                // A straight walk's planted feet point a few degrees apart from step to step;
                // carried on with that yaw the loop would curve a little more at every pass
                // (07_01: 1.2 degrees a pass, half a turn in five minutes). Below
                // `STRAIGHT_YAW_RAD` the passes go on in the same direction.
                let yaw = wrap_angle_rad(pb.1 - pa.1);
                let pa = if yaw.abs() < STRAIGHT_YAW_RAD {
                    (pa.0, pb.1)
                } else {
                    pa
                };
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
///
/// A jump of the playhead (a scrub, a restart elsewhere) is phase-matched when the clip's
/// stance changes are known ([`LoopedPlayback::with_changes`]): the performer finishes the
/// current step, and at their next double support the playback continues at the first
/// double support at or after the playhead that leads into a lift of the same foot, the
/// performer re-anchored on their feet. The motion then changes as little as at a loop
/// point. The frames played run up to a gait cycle ahead of the playhead after such a jump
/// ([`LoopedPlayback::clip_time_s`] is the clip time played).
#[derive(Clone, Debug)]
pub struct LoopedPlayback {
    plan: LoopPlan,
    world_from_pass: Iso3,
    /// The playhead at the last call.
    last_playhead_s: Option<f64>,
    /// The clip time played at the last call.
    played_s: f64,
    /// The last advance of a continuing playhead (s).
    last_advance_s: f64,
    /// A jump asked for and not yet made (waiting for the performer's double support).
    pending: bool,
    /// The clip's stance changes `(time from its first frame s, from, to)`.
    changes: Vec<(f64, Stance, Stance)>,
}

impl LoopedPlayback {
    /// Playback of a clip looping by `plan` (jumps re-anchored at once).
    pub fn new(plan: LoopPlan) -> Self {
        Self::with_changes(plan, Vec::new())
    }

    /// Playback with the clip's stance changes, so that jumps are phase-matched.
    pub fn with_changes(plan: LoopPlan, changes: Vec<(f64, Stance, Stance)>) -> Self {
        Self {
            plan,
            world_from_pass: Iso3::identity(),
            last_playhead_s: None,
            played_s: 0.0,
            last_advance_s: 0.0,
            pending: false,
            changes,
        }
    }

    /// Playback of `clip` as a sender or a test loops it: its stance changes estimated with
    /// `params` give the loop ([`LoopPlan::find`]) and phase-match its jumps.
    pub fn of_clip(clip: &HumanClip, params: &super::stance::StanceParams) -> Self {
        let t0 = clip.frames.first().map_or(0.0, |f| f.t_s);
        let changes: Vec<(f64, Stance, Stance)> = super::stance::estimate_clip(clip, params)
            .changes
            .iter()
            .map(|c| (c.t_s - t0, c.from, c.to))
            .collect();
        Self::with_changes(LoopPlan::find(clip, &changes), changes)
    }

    /// The loop.
    pub fn plan(&self) -> &LoopPlan {
        &self.plan
    }

    /// The motion applied to the clip's frames now.
    pub fn world_from_pass(&self) -> &Iso3 {
        &self.world_from_pass
    }

    /// The clip time played at the last call (s).
    pub fn clip_time_s(&self) -> f64 {
        self.played_s
    }

    /// The performer's stance at clip time `t_s` (double support before the first change).
    fn stance_at(&self, t_s: f64) -> Stance {
        let i = self.changes.partition_point(|c| c.0 <= t_s);
        match i.checked_sub(1).and_then(|k| self.changes.get(k)) {
            Some(c) => c.2,
            None => self.changes.first().map_or(Stance::DS, |c| c.1),
        }
    }

    /// The support of the first lift after clip time `t_s`.
    fn next_lift_after(&self, t_s: f64) -> Option<Stance> {
        self.changes
            .iter()
            .find(|c| c.0 > t_s && c.1 == Stance::DS && c.2 != Stance::DS)
            .map(|c| c.2)
    }

    /// The first touchdown (start of a double support) at or after `from_s` (wrapping into
    /// the loop) that leads into a lift onto `support`.
    fn matching_touchdown(&self, from_s: f64, support: Stance) -> Option<f64> {
        let fits = |c: &&(f64, Stance, Stance)| {
            c.2 == Stance::DS
                && c.0 >= self.plan.in_s.min(from_s)
                && c.0 < self.plan.out_s
                && self.next_lift_after(c.0) == Some(support)
        };
        self.changes
            .iter()
            .filter(|c| c.0 >= from_s)
            .find(fits)
            .or_else(|| {
                self.changes
                    .iter()
                    .filter(|c| c.0 >= self.plan.in_s)
                    .find(fits)
            })
            .map(|c| c.0)
    }

    /// Re-anchors the pass so that the frame at `to_s` stands where the frame at `from_s`
    /// stands now.
    fn re_anchor(&mut self, clip: &HumanClip, from_s: f64, to_s: f64) {
        let before = frame_at(clip, from_s).and_then(body_anchor);
        let after = frame_at(clip, to_s).and_then(body_anchor);
        if let (Some(b), Some(a)) = (before, after) {
            let w = self.world_from_pass;
            let b_world = (w * nalgebra::Point3::from(b.0), b.1 + yaw_of(&w));
            self.world_from_pass = ground_motion(a, (b_world.0.coords, b_world.1));
        }
    }

    /// Writes the frame for playhead `t_s` (clip time) into `out` (the clip's frame at or
    /// before the time played, moved by the current pass's motion; its time stamp left as
    /// the clip's) and says how the playback moved since the last call. Does not allocate
    /// once `out` has the frame's shape. Without a frame there, `out` is left as it was.
    pub fn frame(&mut self, clip: &HumanClip, t_s: f64, out: &mut HumanFrame) -> PlaybackStep {
        let (in_s, out_s) = (self.plan.in_s, self.plan.out_s);
        let mut step = PlaybackStep::Continued;
        match self.last_playhead_s {
            // The clip beyond the loop's end is not played: it continues in the loop.
            None if t_s >= out_s && self.plan.period_s() > 0.0 => {
                self.played_s = in_s + (t_s - out_s) % self.plan.period_s();
            }
            None => self.played_s = t_s,
            Some(prev) => {
                let playhead_wrapped = t_s < prev
                    && prev >= out_s - MAX_PLAYHEAD_STEP_S
                    && t_s <= in_s + MAX_PLAYHEAD_STEP_S;
                let advance = if playhead_wrapped {
                    (out_s - prev).max(0.0) + (t_s - in_s).max(0.0)
                } else if (t_s - prev).abs() > MAX_PLAYHEAD_STEP_S {
                    self.pending = true;
                    self.last_advance_s
                } else {
                    t_s - prev
                };
                self.last_advance_s = advance;
                let mut played = self.played_s + advance;
                if played >= out_s && self.plan.period_s() > 0.0 {
                    played -= self.plan.period_s();
                    self.world_from_pass *= self.plan.step;
                    step = PlaybackStep::Wrapped;
                }
                self.played_s = played;
            }
        }
        if self.pending {
            let support = self.next_lift_after(self.played_s);
            let target = match support {
                Some(s) if !self.changes.is_empty() => {
                    if self.stance_at(self.played_s) == Stance::DS {
                        self.matching_touchdown(t_s, s)
                    } else {
                        None
                    }
                }
                // No stance to match: jump at once.
                _ => Some(t_s),
            };
            if let Some(to_s) = target {
                self.re_anchor(clip, self.played_s, to_s);
                self.played_s = to_s;
                self.pending = false;
                step = PlaybackStep::Jumped;
            }
        }
        self.last_playhead_s = Some(t_s);
        if let Some(f) = frame_at(clip, self.played_s) {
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
        playback.frame(&clip, 1.8, &mut frame);
        let before = body_anchor(&frame).unwrap();
        assert_eq!(playback.frame(&clip, 0.4, &mut frame), PlaybackStep::Jumped);
        let after = body_anchor(&frame).unwrap();
        let d = (after.0 - before.0).xy().norm();
        assert!(d < 1e-9, "the feet midpoint moved {d} m");
        let turned = wrap_angle_rad(after.1 - before.1);
        assert!(turned.abs() < 1e-9, "the feet turned {turned} rad");
    }

    #[test]
    fn a_phase_matched_jump_waits_for_double_support_and_lands_on_a_touchdown() {
        let (clip, changes) = walk();
        let plan = LoopPlan::find(&clip, &changes);
        let mut playback = LoopedPlayback::with_changes(plan, changes.clone());
        let mut frame = HumanFrame::empty(0.0);
        let dt = 1.0 / clip.rate_hz;
        // Walk to a single support, then ask for a jump back to 0.4 s.
        let mut t = 0.0;
        while playback.stance_at(playback.clip_time_s()) == Stance::DS || t < 1.0 {
            playback.frame(&clip, t, &mut frame);
            t += dt;
        }
        let mut jumped_at = None;
        let mut target = 0.4;
        let mut before = playback.clip_time_s();
        for k in 0..400 {
            let step = playback.frame(&clip, target, &mut frame);
            if step == PlaybackStep::Jumped {
                jumped_at = Some(k);
                break;
            }
            // Until then the performer goes on walking: never a jump in single support.
            before = playback.clip_time_s();
            target += dt;
        }
        let k = jumped_at.expect("the jump was made");
        assert!(k > 0, "a single support is finished first");
        let played = playback.clip_time_s();
        // Landed on a touchdown that starts a double support into a lift of the same foot.
        assert!(changes
            .iter()
            .any(|c| (c.0 - played).abs() < 1e-9 && c.2 == Stance::DS));
        assert_eq!(playback.stance_at(played), Stance::DS);
        // ... and into a lift of the foot the performer was about to lift.
        assert_eq!(
            playback.next_lift_after(played),
            playback.next_lift_after(before)
        );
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
