//! The canonical human model: 23 Xsens MVN segments, world poses per frame.
//!
//! Conventions (see also `crate::spatial`):
//! * metres, Z up, X forward, right-handed; time in seconds from the first kept frame;
//! * `world_from_segment` has its origin at the segment's proximal joint (MVN convention:
//!   the Foot origin is the ankle, the Toe origin the ball of the foot);
//! * a segment a source does not provide is `None` (absent), one reconstructed from other
//!   data is flagged in [`HumanFrame::derived`];
//! * every frame also carries heel and toe ground-contact points per foot
//!   ([`FootPoints`]), used by stance estimation. Skeleton sources derive them from the
//!   Foot/Toe segments and end sites; marker sources (C3D/TRC) take them from markers.

use crate::spatial::{Iso3, Quat, Vec3};
use serde::{Deserialize, Serialize};

/// Number of canonical segments.
pub const SEGMENT_COUNT: usize = 23;

/// The legs as `(hip, knee, ankle)` segments (the upper leg, lower leg and foot origins),
/// left first.
pub const LEG_CHAINS: [(Segment, Segment, Segment); 2] = [
    (
        Segment::LeftUpperLeg,
        Segment::LeftLowerLeg,
        Segment::LeftFoot,
    ),
    (
        Segment::RightUpperLeg,
        Segment::RightLowerLeg,
        Segment::RightFoot,
    ),
];

/// The 23 Xsens MVN body segments, in MVN order (MVN segment id = index + 1).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
pub enum Segment {
    Pelvis,
    L5,
    L3,
    T12,
    T8,
    Neck,
    Head,
    RightShoulder,
    RightUpperArm,
    RightForeArm,
    RightHand,
    LeftShoulder,
    LeftUpperArm,
    LeftForeArm,
    LeftHand,
    RightUpperLeg,
    RightLowerLeg,
    RightFoot,
    RightToe,
    LeftUpperLeg,
    LeftLowerLeg,
    LeftFoot,
    LeftToe,
}

impl Segment {
    /// All segments in MVN order.
    pub const ALL: [Segment; SEGMENT_COUNT] = [
        Segment::Pelvis,
        Segment::L5,
        Segment::L3,
        Segment::T12,
        Segment::T8,
        Segment::Neck,
        Segment::Head,
        Segment::RightShoulder,
        Segment::RightUpperArm,
        Segment::RightForeArm,
        Segment::RightHand,
        Segment::LeftShoulder,
        Segment::LeftUpperArm,
        Segment::LeftForeArm,
        Segment::LeftHand,
        Segment::RightUpperLeg,
        Segment::RightLowerLeg,
        Segment::RightFoot,
        Segment::RightToe,
        Segment::LeftUpperLeg,
        Segment::LeftLowerLeg,
        Segment::LeftFoot,
        Segment::LeftToe,
    ];

    /// Index in [`Segment::ALL`] (0-based).
    pub fn index(self) -> usize {
        self as usize
    }

    /// MVN segment id (1-based, as in MVNX and the MXTP stream).
    pub fn mvn_id(self) -> u32 {
        self as u32 + 1
    }

    /// Segment from its 0-based index.
    pub fn from_index(i: usize) -> Option<Segment> {
        Segment::ALL.get(i).copied()
    }

    /// MVN label, e.g. `RightUpperLeg`.
    pub fn name(self) -> &'static str {
        match self {
            Segment::Pelvis => "Pelvis",
            Segment::L5 => "L5",
            Segment::L3 => "L3",
            Segment::T12 => "T12",
            Segment::T8 => "T8",
            Segment::Neck => "Neck",
            Segment::Head => "Head",
            Segment::RightShoulder => "RightShoulder",
            Segment::RightUpperArm => "RightUpperArm",
            Segment::RightForeArm => "RightForeArm",
            Segment::RightHand => "RightHand",
            Segment::LeftShoulder => "LeftShoulder",
            Segment::LeftUpperArm => "LeftUpperArm",
            Segment::LeftForeArm => "LeftForeArm",
            Segment::LeftHand => "LeftHand",
            Segment::RightUpperLeg => "RightUpperLeg",
            Segment::RightLowerLeg => "RightLowerLeg",
            Segment::RightFoot => "RightFoot",
            Segment::RightToe => "RightToe",
            Segment::LeftUpperLeg => "LeftUpperLeg",
            Segment::LeftLowerLeg => "LeftLowerLeg",
            Segment::LeftFoot => "LeftFoot",
            Segment::LeftToe => "LeftToe",
        }
    }

    /// Segment from its MVN label (exact match).
    pub fn from_name(name: &str) -> Option<Segment> {
        Segment::ALL.iter().copied().find(|s| s.name() == name)
    }

    /// Parent segment in the MVN tree (`None` for the pelvis).
    pub fn parent(self) -> Option<Segment> {
        use Segment::*;
        Some(match self {
            Pelvis => return None,
            L5 => Pelvis,
            L3 => L5,
            T12 => L3,
            T8 => T12,
            Neck => T8,
            Head => Neck,
            RightShoulder | LeftShoulder => T8,
            RightUpperArm => RightShoulder,
            RightForeArm => RightUpperArm,
            RightHand => RightForeArm,
            LeftUpperArm => LeftShoulder,
            LeftForeArm => LeftUpperArm,
            LeftHand => LeftForeArm,
            RightUpperLeg | LeftUpperLeg => Pelvis,
            RightLowerLeg => RightUpperLeg,
            RightFoot => RightLowerLeg,
            RightToe => RightFoot,
            LeftLowerLeg => LeftUpperLeg,
            LeftFoot => LeftLowerLeg,
            LeftToe => LeftFoot,
        })
    }

    /// Canonical child whose origin ends this segment (used for segment lengths).
    pub fn distal_child(self) -> Option<Segment> {
        use Segment::*;
        Some(match self {
            Pelvis => L5,
            L5 => L3,
            L3 => T12,
            T12 => T8,
            T8 => Neck,
            Neck => Head,
            RightShoulder => RightUpperArm,
            RightUpperArm => RightForeArm,
            RightForeArm => RightHand,
            LeftShoulder => LeftUpperArm,
            LeftUpperArm => LeftForeArm,
            LeftForeArm => LeftHand,
            RightUpperLeg => RightLowerLeg,
            RightLowerLeg => RightFoot,
            RightFoot => RightToe,
            LeftUpperLeg => LeftLowerLeg,
            LeftLowerLeg => LeftFoot,
            LeftFoot => LeftToe,
            Head | RightHand | LeftHand | RightToe | LeftToe => return None,
        })
    }
}

pub use crate::gait::Side;

/// The human segments of a body side.
pub trait SideSegments {
    /// The foot segment of this side.
    fn foot(self) -> Segment;
    /// The toe segment of this side.
    fn toe(self) -> Segment;
}

impl SideSegments for Side {
    fn foot(self) -> Segment {
        match self {
            Side::Left => Segment::LeftFoot,
            Side::Right => Segment::RightFoot,
        }
    }

    fn toe(self) -> Segment {
        match self {
            Side::Left => Segment::LeftToe,
            Side::Right => Segment::RightToe,
        }
    }
}

/// Ground-contact points of one foot in the world frame.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FootPoints {
    /// Back of the foot (heel marker, a skeleton's heel point, or one placed on the sole
    /// behind the ankle: [`FootPoints::from_mvn_segments`]).
    pub heel_in_world: Vec3,
    /// Front of the foot (toe marker, toe end site or toe point).
    pub toe_in_world: Vec3,
}

/// The MVN body model's heel (`pHeelFoot`) as fractions of the horizontal ankle → ball
/// distance in the foot frame: in the bundled MVNX sample (`Meri-020.mvnx`) the heel lies
/// 0.0396 m behind the ankle and 0.0132 m below the ball, for a ball 0.1343 m ahead of it.
pub const MVN_HEEL_BEHIND: f64 = 0.295;
/// See [`MVN_HEEL_BEHIND`].
pub const MVN_HEEL_BELOW_BALL: f64 = 0.098;

impl FootPoints {
    /// The sole points of a foot known only by its MVN segments (a live MVN stream, an MVNX
    /// file without sole points): the Foot segment's origin is the ankle, the Toe's the ball
    /// of the foot, the foot frame aligned with the world in the neutral pose (Z up). The
    /// heel lies on the sole behind the ankle, placed by the foot's own ankle → ball length
    /// as MVN's body model places its `pHeelFoot` ([`MVN_HEEL_BEHIND`],
    /// [`MVN_HEEL_BELOW_BALL`]); the toe point is the ball itself, a centimetre above the
    /// sole (a toe tip placed ahead of it would be 6 cm off for sources whose Toe segment
    /// already ends at the tip, as BVH files without a toe joint do). The ankle itself is no
    /// sole point: it stands 8-9 cm above the ground, and a stance estimate on it lands
    /// late on every heel strike.
    pub fn from_mvn_segments(world_from_foot: &Iso3, world_from_toe: &Iso3) -> FootPoints {
        let ball_in_world = world_from_toe.translation.vector;
        let ball_in_foot =
            world_from_foot.inverse_transform_point(&nalgebra::Point3::from(ball_in_world));
        let ahead = Vec3::new(ball_in_foot.x, ball_in_foot.y, 0.0);
        let length_m = ahead.norm();
        let heel_in_foot = -MVN_HEEL_BEHIND * ahead
            + Vec3::new(0.0, 0.0, ball_in_foot.z - MVN_HEEL_BELOW_BALL * length_m);
        FootPoints {
            heel_in_world: (world_from_foot * nalgebra::Point3::from(heel_in_foot)).coords,
            toe_in_world: ball_in_world,
        }
    }

    /// Height of the lowest contact point above the ground.
    pub fn min_height_m(&self) -> f64 {
        self.heel_in_world.z.min(self.toe_in_world.z)
    }

    /// Midpoint of heel and toe (the foot centre used for support).
    pub fn centre_in_world(&self) -> Vec3 {
        0.5 * (self.heel_in_world + self.toe_in_world)
    }

    fn translated(&self, d: &Vec3) -> FootPoints {
        FootPoints {
            heel_in_world: self.heel_in_world + d,
            toe_in_world: self.toe_in_world + d,
        }
    }

    fn lerp(&self, other: &FootPoints, a: f64) -> FootPoints {
        FootPoints {
            heel_in_world: self.heel_in_world.lerp(&other.heel_in_world, a),
            toe_in_world: self.toe_in_world.lerp(&other.toe_in_world, a),
        }
    }
}

/// One timed frame of the canonical human.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HumanFrame {
    /// Time since the first kept frame, seconds.
    pub t_s: f64,
    /// `world_from_segment` per canonical segment; `None` when absent.
    pub segments: [Option<Iso3>; SEGMENT_COUNT],
    /// Bit i set: segment i was reconstructed (e.g. a toe from a foot end site).
    pub derived: u32,
    /// Heel/toe points per foot (index 0 left, 1 right).
    pub feet: [Option<FootPoints>; 2],
}

impl HumanFrame {
    /// An empty frame at time `t_s`.
    pub fn empty(t_s: f64) -> HumanFrame {
        HumanFrame {
            t_s,
            segments: [None; SEGMENT_COUNT],
            derived: 0,
            feet: [None; 2],
        }
    }

    /// Pose of a segment.
    pub fn pose(&self, s: Segment) -> Option<&Iso3> {
        self.segments.get(s.index()).and_then(|p| p.as_ref())
    }

    /// Origin of a segment in the world.
    pub fn position(&self, s: Segment) -> Option<Vec3> {
        self.pose(s).map(|p| p.translation.vector)
    }

    /// Foot points of one side.
    pub fn foot(&self, side: Side) -> Option<&FootPoints> {
        self.feet.get(side.index()).and_then(|f| f.as_ref())
    }

    /// Translates everything in the frame.
    pub fn translate(&mut self, d: &Vec3) {
        for p in self.segments.iter_mut().flatten() {
            p.translation.vector += d;
        }
        for f in self.feet.iter_mut().flatten() {
            *f = f.translated(d);
        }
    }

    /// Applies a rotation about the world origin to everything in the frame.
    pub fn rotate(&mut self, r: &Quat) {
        let iso = Iso3::from_parts(nalgebra::Translation3::identity(), *r);
        for p in self.segments.iter_mut().flatten() {
            *p = iso * *p;
        }
        for f in self.feet.iter_mut().flatten() {
            f.heel_in_world = r * f.heel_in_world;
            f.toe_in_world = r * f.toe_in_world;
        }
    }

    /// Multiplies every position by `k` (unit conversion).
    pub fn scale(&mut self, k: f64) {
        for p in self.segments.iter_mut().flatten() {
            p.translation.vector *= k;
        }
        for f in self.feet.iter_mut().flatten() {
            f.heel_in_world *= k;
            f.toe_in_world *= k;
        }
    }

    /// Interpolates two frames (linear positions, slerp rotations); segments absent in
    /// either frame are absent in the result.
    pub fn interpolate(&self, other: &HumanFrame, a: f64, t_s: f64) -> HumanFrame {
        let mut out = HumanFrame::empty(t_s);
        for i in 0..SEGMENT_COUNT {
            if let (Some(p), Some(q)) = (self.segments[i], other.segments[i]) {
                out.segments[i] = Some(p.lerp_slerp(&q, a));
            }
        }
        for i in 0..2 {
            if let (Some(p), Some(q)) = (self.feet[i], other.feet[i]) {
                out.feet[i] = Some(p.lerp(&q, a));
            }
        }
        out.derived = self.derived | other.derived;
        out
    }

    /// Lowest foot contact point of the frame, if any foot is known.
    pub fn lowest_foot_height_m(&self) -> Option<f64> {
        self.feet
            .iter()
            .flatten()
            .map(FootPoints::min_height_m)
            .reduce(f64::min)
    }
}

/// Length unit found in (or declared by) a source file.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum LengthUnit {
    Metres,
    Centimetres,
    Millimetres,
    Inches,
}

impl LengthUnit {
    /// Metres per unit.
    pub fn to_metres(self) -> f64 {
        match self {
            LengthUnit::Metres => 1.0,
            LengthUnit::Centimetres => 0.01,
            LengthUnit::Millimetres => 0.001,
            LengthUnit::Inches => 0.0254,
        }
    }

    /// Short name (`m`, `cm`, `mm`, `in`).
    pub fn symbol(self) -> &'static str {
        match self {
            LengthUnit::Metres => "m",
            LengthUnit::Centimetres => "cm",
            LengthUnit::Millimetres => "mm",
            LengthUnit::Inches => "in",
        }
    }

    /// Guesses the unit from a human's standing height in file units: the one that
    /// makes the height closest to 1.0–2.1 m.
    pub fn detect_from_height(height: f64) -> LengthUnit {
        let candidates = [
            LengthUnit::Metres,
            LengthUnit::Centimetres,
            LengthUnit::Millimetres,
        ];
        let score = |u: LengthUnit| {
            let h = height.abs() * u.to_metres();
            if (0.3..=2.5).contains(&h) {
                (h.ln() - 1.5f64.ln()).abs()
            } else {
                f64::INFINITY
            }
        };
        candidates
            .into_iter()
            .min_by(|a, b| score(*a).total_cmp(&score(*b)))
            .unwrap_or(LengthUnit::Metres)
    }
}

/// What was done to a clip on loading.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClipMeta {
    /// Source format, e.g. `bvh`, `mvnx`, `c3d`, `trc`, `mvn-stream`.
    pub format: String,
    /// Source path or address.
    pub source: String,
    /// Length unit of the source.
    pub unit: LengthUnit,
    /// Whether a Y-up source was rotated to Z up.
    pub converted_from_y_up: bool,
    /// Height subtracted so the ground is at z = 0, metres (positive: clip was lifted).
    pub ground_offset_m: f64,
    /// Leading calibration (T-pose/identity) frames dropped.
    pub dropped_calibration_frames: usize,
    /// Skeleton naming convention recognised (e.g. `cmu-daz`, `mvn-bvh`, `mvnx`).
    pub skeleton: String,
}

impl ClipMeta {
    /// Metadata of a clip built in memory (a live frame, generated data): metres, Z up,
    /// ground at z = 0, nothing dropped.
    pub fn in_metres(format: &str, source: &str, skeleton: &str) -> ClipMeta {
        ClipMeta {
            format: format.to_owned(),
            source: source.to_owned(),
            unit: LengthUnit::Metres,
            converted_from_y_up: false,
            ground_offset_m: 0.0,
            dropped_calibration_frames: 0,
            skeleton: skeleton.to_owned(),
        }
    }
}

/// Per-frame foot contact flags given by the source (MVNX `footContacts`, force plates).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FootContact {
    /// Index 0 left, 1 right.
    pub contact: [bool; 2],
}

/// A clip of human motion in the canonical model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HumanClip {
    pub meta: ClipMeta,
    /// Frame rate, Hz (frames are uniformly spaced at `1 / rate_hz`).
    pub rate_hz: f64,
    pub frames: Vec<HumanFrame>,
    /// Contacts given by the source, one per frame, when it has them.
    pub contacts: Option<Vec<FootContact>>,
}

/// Options of [`HumanClip::normalise`].
#[derive(Copy, Clone, Debug)]
pub struct NormaliseOptions {
    /// Drop leading calibration poses (T-pose with arms out, identity frames).
    pub drop_calibration_frames: bool,
    /// Move the ground (from the feet) to z = 0.
    pub normalise_ground: bool,
}

impl Default for NormaliseOptions {
    fn default() -> Self {
        NormaliseOptions {
            drop_calibration_frames: true,
            normalise_ground: true,
        }
    }
}

impl HumanClip {
    /// Duration from the first to the last frame, seconds.
    pub fn duration_s(&self) -> f64 {
        match (self.frames.first(), self.frames.last()) {
            (Some(a), Some(b)) => b.t_s - a.t_s,
            _ => 0.0,
        }
    }

    /// Segments present in every frame.
    pub fn present_segments(&self) -> Vec<Segment> {
        Segment::ALL
            .iter()
            .copied()
            .filter(|s| !self.frames.is_empty() && self.frames.iter().all(|f| f.pose(*s).is_some()))
            .collect()
    }

    /// Whether frame `i` is a calibration T-pose: both arms straight out sideways at
    /// shoulder height and both legs straight down.
    pub fn is_tpose(frame: &HumanFrame) -> bool {
        let arm_out = |sh: Segment, el: Segment, hand: Segment| -> Option<bool> {
            let s = frame.position(sh)?;
            let e = frame.position(el)?;
            let h = frame.position(hand)?;
            let len = (e - s).norm() + (h - e).norm();
            if len <= 1e-6 {
                return Some(false);
            }
            let d = h - s;
            let horizontal = (d.x * d.x + d.y * d.y).sqrt();
            Some(d.z.abs() < 0.2 * len && horizontal > 0.85 * len)
        };
        let r = arm_out(
            Segment::RightUpperArm,
            Segment::RightForeArm,
            Segment::RightHand,
        );
        let l = arm_out(
            Segment::LeftUpperArm,
            Segment::LeftForeArm,
            Segment::LeftHand,
        );
        matches!((r, l), (Some(true), Some(true)))
    }

    /// Drops leading calibration frames, moves the ground to z = 0 and restarts time at 0.
    pub fn normalise(&mut self, opts: NormaliseOptions) {
        if opts.drop_calibration_frames {
            let n = self
                .frames
                .iter()
                .take(5)
                .take_while(|f| HumanClip::is_tpose(f))
                .count();
            // Converter frames that are not T-poses give themselves away by a jump of the
            // pelvis to the first real frame no human can make (> 0.25 m between frames,
            // i.e. > 7.5 m/s even at 30 Hz).
            let mut n = n;
            while n + 1 < self.frames.len().min(6) {
                let jump = match (
                    self.frames[n].position(Segment::Pelvis),
                    self.frames[n + 1].position(Segment::Pelvis),
                ) {
                    (Some(a), Some(b)) => (a - b).norm(),
                    _ => 0.0,
                };
                if jump > 0.25 {
                    n += 1;
                } else {
                    break;
                }
            }
            // Keep at least one frame.
            let n = n.min(self.frames.len().saturating_sub(1));
            if n > 0 {
                self.frames.drain(..n);
                if let Some(c) = self.contacts.as_mut() {
                    c.drain(..n.min(c.len()));
                }
                self.meta.dropped_calibration_frames += n;
            }
        }
        if let Some(t0) = self.frames.first().map(|f| f.t_s) {
            for f in &mut self.frames {
                f.t_s -= t0;
            }
        }
        if opts.normalise_ground {
            let mut lows: Vec<f64> = self
                .frames
                .iter()
                .filter_map(HumanFrame::lowest_foot_height_m)
                .filter(|h| h.is_finite())
                .collect();
            if !lows.is_empty() {
                lows.sort_by(f64::total_cmp);
                // The 10th percentile of the per-frame lowest foot point: the lower foot
                // supports in nearly every frame of walking or standing, and a low
                // percentile rather than the minimum ignores glitches (CMU feet dip 6 cm
                // below the floor in a few frames).
                let k = ((lows.len() as f64) * 0.10).floor() as usize;
                let ground = lows[k.min(lows.len() - 1)];
                let d = Vec3::new(0.0, 0.0, -ground);
                for f in &mut self.frames {
                    f.translate(&d);
                }
                self.meta.ground_offset_m = -ground;
            }
        }
    }

    /// Frame at time `t_s` by interpolation (clamped to the clip).
    pub fn sample(&self, t_s: f64) -> Option<HumanFrame> {
        let first = self.frames.first()?;
        let last = self.frames.last()?;
        if t_s <= first.t_s || self.frames.len() == 1 {
            let mut f = first.clone();
            f.t_s = t_s;
            return Some(f);
        }
        if t_s >= last.t_s {
            let mut f = last.clone();
            f.t_s = t_s;
            return Some(f);
        }
        let x = (t_s - first.t_s) * self.rate_hz;
        let i = (x.floor() as usize).min(self.frames.len() - 2);
        let a = (x - i as f64).clamp(0.0, 1.0);
        Some(self.frames[i].interpolate(&self.frames[i + 1], a, t_s))
    }

    /// The clip with its first frame held for `lead_in_s` before it (rounded to whole frame
    /// periods; the held frames and their contacts are copies of the first), and every later
    /// frame that much later: the performer stood still in the first pose before the
    /// recording began. Recordings cut a few frames before a movement (CMU walks lift the
    /// first foot 70-100 ms in) can so be replayed as a live session starts, with the human
    /// standing before they move. Non-finite or non-positive lead-ins return the clip as is.
    pub fn with_held_start(&self, lead_in_s: f64) -> HumanClip {
        let Some(first) = self.frames.first() else {
            return self.clone();
        };
        if !(lead_in_s.is_finite() && lead_in_s > 0.0 && self.rate_hz > 0.0) {
            return self.clone();
        }
        let held = (lead_in_s * self.rate_hz).round() as usize;
        let shift_s = held as f64 / self.rate_hz;
        let mut frames = Vec::with_capacity(held + self.frames.len());
        for k in 0..held {
            let mut f = first.clone();
            f.t_s = first.t_s + k as f64 / self.rate_hz;
            frames.push(f);
        }
        frames.extend(self.frames.iter().map(|f| {
            let mut f = f.clone();
            f.t_s += shift_s;
            f
        }));
        let contacts = self.contacts.as_ref().map(|c| {
            let mut out = Vec::with_capacity(held + c.len());
            if let Some(c0) = c.first() {
                out.extend(std::iter::repeat_n(*c0, held));
            }
            out.extend(c.iter().copied());
            out
        });
        HumanClip {
            meta: self.meta.clone(),
            rate_hz: self.rate_hz,
            frames,
            contacts,
        }
    }

    /// The frames from `t0_s` to `t1_s` (inclusive), their times re-based to start at 0,
    /// with their contacts: a stretch of a recording to learn from or to play on its own.
    /// An empty clip when no frame lies in the range.
    pub fn stretch(&self, t0_s: f64, t1_s: f64) -> HumanClip {
        let keep: Vec<usize> = (0..self.frames.len())
            .filter(|&i| {
                self.frames
                    .get(i)
                    .is_some_and(|f| f.t_s >= t0_s && f.t_s <= t1_s)
            })
            .collect();
        let start_s = keep
            .first()
            .and_then(|&i| self.frames.get(i))
            .map_or(0.0, |f| f.t_s);
        let frames = keep
            .iter()
            .filter_map(|&i| self.frames.get(i))
            .map(|f| {
                let mut f = f.clone();
                f.t_s -= start_s;
                f
            })
            .collect();
        let contacts = self
            .contacts
            .as_ref()
            .map(|c| keep.iter().filter_map(|&i| c.get(i).copied()).collect());
        HumanClip {
            meta: self.meta.clone(),
            rate_hz: self.rate_hz,
            frames,
            contacts,
        }
    }

    /// The clip resampled to `rate_hz` (linear/slerp interpolation; contacts by nearest frame).
    pub fn resample(&self, rate_hz: f64) -> HumanClip {
        let mut out = HumanClip {
            meta: self.meta.clone(),
            rate_hz,
            frames: Vec::new(),
            contacts: None,
        };
        if !(rate_hz.is_finite() && rate_hz > 0.0) || self.frames.is_empty() {
            return out;
        }
        let n = (self.duration_s() * rate_hz).floor() as usize + 1;
        out.frames.reserve(n);
        let mut contacts = self.contacts.as_ref().map(|_| Vec::with_capacity(n));
        for k in 0..n {
            let t = k as f64 / rate_hz;
            if let Some(f) = self.sample(t) {
                out.frames.push(f);
            }
            if let (Some(dst), Some(src)) = (contacts.as_mut(), self.contacts.as_ref()) {
                let j = ((t * self.rate_hz).round() as usize).min(src.len().saturating_sub(1));
                if let Some(c) = src.get(j) {
                    dst.push(*c);
                }
            }
        }
        out.contacts = contacts;
        out
    }

    /// Median length of every segment over the clip (origin to its distal child's
    /// origin), metres; `None` where either end is absent.
    pub fn segment_lengths_m(&self) -> [Option<f64>; SEGMENT_COUNT] {
        let mut out = [None; SEGMENT_COUNT];
        for s in Segment::ALL {
            let Some(c) = s.distal_child() else {
                continue;
            };
            let mut v: Vec<f64> = self
                .frames
                .iter()
                .filter_map(|f| Some((f.position(c)? - f.position(s)?).norm()))
                .collect();
            if v.is_empty() {
                continue;
            }
            v.sort_by(f64::total_cmp);
            out[s.index()] = Some(v[v.len() / 2]);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// MVN's heel comes back from the segments alone: the bundled MVNX sample's foot (ball
    /// 0.1343 m ahead of the ankle and 0.0787 m below it) gives its `pRightHeelFoot`, in any
    /// orientation of the foot and bend of the toes; the toe point is the ball.
    #[test]
    fn mvn_sole_points_come_from_the_foot_and_toe_segments() {
        let check = |world_from_foot: Iso3, toe_bend_rad: f64| {
            let toe_in_foot = Iso3::from_parts(
                nalgebra::Translation3::new(0.134277, 0.0, -0.078689),
                Quat::from_axis_angle(&Vec3::y_axis(), toe_bend_rad),
            );
            let world_from_toe = world_from_foot * toe_in_foot;
            let p = FootPoints::from_mvn_segments(&world_from_foot, &world_from_toe);
            let heel = world_from_foot.inverse_transform_point(&p.heel_in_world.into());
            assert!(
                (heel.coords - Vec3::new(-0.039596, 0.0, -0.091847)).norm() < 5e-4,
                "{heel}"
            );
            assert_eq!(p.toe_in_world, world_from_toe.translation.vector);
        };
        check(Iso3::identity(), 0.0);
        let turned = Iso3::from_parts(
            nalgebra::Translation3::new(0.3, -0.1, 0.09),
            Quat::from_euler_angles(0.1, -0.3, 2.5),
        );
        check(turned, 0.0);
        check(turned, -0.4);
        // Flat on the ground, the heel lies on the sole, nine centimetres under the ankle.
        let flat = Iso3::translation(0.0, 0.0, 0.0918);
        let ball = flat * Iso3::translation(0.134277, 0.0, -0.078689);
        let p = FootPoints::from_mvn_segments(&flat, &ball);
        assert!(p.heel_in_world.z.abs() < 1e-3, "{p:?}");
    }

    #[test]
    fn segment_tree_is_consistent() {
        for s in Segment::ALL {
            assert_eq!(Segment::from_index(s.index()), Some(s));
            assert_eq!(Segment::from_name(s.name()), Some(s));
            if let Some(c) = s.distal_child() {
                assert_eq!(c.parent(), Some(s), "{s:?}");
            }
        }
        assert_eq!(Segment::LeftToe.mvn_id(), 23);
    }

    fn moving_clip(with_contacts: bool) -> HumanClip {
        let frames = (0..5)
            .map(|k| {
                let t = k as f64 * 0.01;
                let mut f = HumanFrame::empty(t);
                f.segments[Segment::Pelvis.index()] = Some(Iso3::translation(t, 0.0, 0.9));
                f
            })
            .collect();
        HumanClip {
            meta: ClipMeta::in_metres("test", "moving pelvis", ""),
            rate_hz: 100.0,
            frames,
            contacts: with_contacts.then(|| {
                (0..5)
                    .map(|k| FootContact {
                        contact: [true, k < 2],
                    })
                    .collect()
            }),
        }
    }

    #[test]
    fn a_stretch_keeps_its_frames_and_contacts_from_time_zero() {
        let clip = moving_clip(true);
        let s = clip.stretch(0.015, 0.03);
        // Frames at 0.02 and 0.03 s: re-based to 0 and 0.01 s, their pelvis and contacts kept.
        assert_eq!(s.frames.len(), 2);
        assert!(s.frames[0].t_s.abs() < 1e-12 && (s.frames[1].t_s - 0.01).abs() < 1e-12);
        let x = s.frames[1].position(Segment::Pelvis).map(|p| p.x);
        assert!(x.is_some_and(|x| (x - 0.03).abs() < 1e-12), "{x:?}");
        let c = s.contacts.as_deref().unwrap_or_default();
        assert_eq!(c, &clip.contacts.as_deref().unwrap_or_default()[2..4]);
        assert_eq!(s.rate_hz, clip.rate_hz);
        // Nothing in range: an empty clip; the whole range: the clip itself.
        assert!(clip.stretch(1.0, 2.0).frames.is_empty());
        assert_eq!(clip.stretch(-1.0, 1.0), clip);
    }

    #[test]
    fn held_start_repeats_the_first_frame_and_shifts_the_rest() {
        let clip = moving_clip(true);
        let held = clip.with_held_start(0.032);
        // 0.032 s at 100 Hz: 3 held frames, the clip 0.03 s later.
        assert_eq!(held.frames.len(), 8);
        assert!((held.duration_s() - clip.duration_s() - 0.03).abs() < 1e-12);
        let pelvis_x = |f: &HumanFrame| f.position(Segment::Pelvis).map(|p| p.x);
        for (k, f) in held.frames.iter().enumerate() {
            assert!(
                (f.t_s - k as f64 * 0.01).abs() < 1e-12,
                "frame {k} at {}",
                f.t_s
            );
        }
        for f in &held.frames[..4] {
            assert_eq!(pelvis_x(f), Some(0.0));
        }
        for (a, b) in held.frames[3..].iter().zip(&clip.frames) {
            assert_eq!(pelvis_x(a), pelvis_x(b));
        }
        let contacts = held.contacts.as_deref().unwrap_or_default();
        assert_eq!(contacts.len(), 8);
        assert!(contacts[..5].iter().all(|c| c.contact == [true, true]));
        assert!(contacts[5..].iter().all(|c| c.contact == [true, false]));
        // Nothing to hold: the clip as is.
        assert_eq!(clip.with_held_start(0.0), clip);
        assert_eq!(clip.with_held_start(f64::NAN), clip);
        assert_eq!(moving_clip(false).with_held_start(0.05).contacts, None);
    }

    #[test]
    fn unit_detection() {
        assert_eq!(
            LengthUnit::detect_from_height(170.0),
            LengthUnit::Centimetres
        );
        assert_eq!(LengthUnit::detect_from_height(1.7), LengthUnit::Metres);
        assert_eq!(
            LengthUnit::detect_from_height(1700.0),
            LengthUnit::Millimetres
        );
    }
}
