//! BVH (Biovision hierarchy) reader, streamed line by line.
//!
//! * Any channel order, 3 or 6 channels per joint (position channels replace the joint's
//!   OFFSET, as exporters that write 6 channels on every joint expect), `End Site`s,
//!   CRLF or LF line endings, tabs or spaces. Rotations compose in the order the channels
//!   are listed (`Zrotation Xrotation Yrotation` gives `Rz * Rx * Ry`), angles in degrees.
//! * The MOTION section is read one line at a time and turned into a canonical
//!   [`HumanFrame`] at once, so large files never hold their raw channels in memory.
//! * BVH files are Y up; the clip is rotated to Z up with [`zup_from_yup`] (figure facing
//!   +Z becomes facing +X, its left +X becomes +Y). Units are detected from the rest-pose
//!   height (CMU and MVN exports are in centimetres).
//! * Joint names are mapped onto the 23 canonical segments by the tables in [`SkeletonTable`]
//!   (CMU/Daz, MVN BVH, Unity `UpperLeg_L` style, Mixamo), the table matching most joints
//!   wins. A missing toe is derived from the foot's End Site and flagged in `derived`.
//! * Foot contact points: the toe point is the toe End Site (or the foot End Site when
//!   there is no toe joint); the heel is placed below the ankle at the toe's depth and a
//!   quarter of the foot length behind the ankle, in the foot frame.
//!
//! Errors name the file and the line.

use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use thiserror::Error;

use super::skeleton::SideSegments;
use super::skeleton::{
    ClipMeta, FootPoints, HumanClip, HumanFrame, LengthUnit, NormaliseOptions, Segment, Side,
    SEGMENT_COUNT,
};
#[cfg(test)]
use crate::spatial::Vec3;
use crate::spatial::{zup_from_yup, Iso3, Quat};

/// Errors of the BVH reader.
#[derive(Debug, Error)]
pub enum BvhError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}:{line}: {message}")]
    Syntax {
        path: String,
        line: usize,
        message: String,
    },
    #[error("{path}:{line}: frame has {found} values, the hierarchy declares {expected} channels")]
    ChannelCount {
        path: String,
        line: usize,
        expected: usize,
        found: usize,
    },
    #[error("{path}: no known skeleton naming (need pelvis, thighs and feet); joints: {joints}")]
    UnknownSkeleton { path: String, joints: String },
    #[error("{path}: declares {declared} frames but has none")]
    NoFrames { path: String, declared: usize },
}

/// One channel of a joint.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Channel {
    Xposition,
    Yposition,
    Zposition,
    Xrotation,
    Yrotation,
    Zrotation,
}

impl Channel {
    fn parse(s: &str) -> Option<Channel> {
        Some(match s.to_ascii_lowercase().as_str() {
            "xposition" => Channel::Xposition,
            "yposition" => Channel::Yposition,
            "zposition" => Channel::Zposition,
            "xrotation" => Channel::Xrotation,
            "yrotation" => Channel::Yrotation,
            "zrotation" => Channel::Zrotation,
            _ => return None,
        })
    }
}

/// A joint of the hierarchy.
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    pub name: String,
    pub parent: Option<usize>,
    /// Offset from the parent joint, file units, file axes.
    pub offset: Vector3<f64>,
    pub channels: Vec<Channel>,
    /// Index of this joint's first value in a motion line.
    pub first_channel: usize,
    /// End Site offset when the joint ends a chain.
    pub end_site: Option<Vector3<f64>>,
}

/// The parsed hierarchy.
#[derive(Clone, Debug, PartialEq)]
pub struct Hierarchy {
    pub joints: Vec<Joint>,
    pub channel_count: usize,
}

/// Joint-name tables that map a source skeleton onto the canonical segments.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum SkeletonTable {
    /// CMU (Daz-friendly conversion): `hip, abdomen, chest, rThigh, rShin, rFoot…`.
    CmuDaz,
    /// Xsens MVN BVH export: `Hips, Chest…Chest4, RightHip, RightKnee, RightAnkle, RightToe`.
    MvnBvh,
    /// Unity / generic humanoid: `Hips, Spine, Chest, UpperLeg_L, LowerLeg_L, Foot_L, Toes_L`.
    UnityHumanoid,
    /// Mixamo: `Hips, Spine, Spine1, Spine2, LeftUpLeg, LeftLeg, LeftFoot, LeftToeBase`.
    Mixamo,
}

impl SkeletonTable {
    const ALL: [SkeletonTable; 4] = [
        SkeletonTable::CmuDaz,
        SkeletonTable::MvnBvh,
        SkeletonTable::UnityHumanoid,
        SkeletonTable::Mixamo,
    ];

    /// Short name reported in [`ClipMeta::skeleton`].
    pub fn name(self) -> &'static str {
        match self {
            SkeletonTable::CmuDaz => "cmu-daz",
            SkeletonTable::MvnBvh => "mvn-bvh",
            SkeletonTable::UnityHumanoid => "unity-humanoid",
            SkeletonTable::Mixamo => "mixamo",
        }
    }

    fn entries(self) -> &'static [(&'static str, Segment)] {
        use Segment::*;
        match self {
            SkeletonTable::CmuDaz => &[
                ("hip", Pelvis),
                ("abdomen", L3),
                ("chest", T8),
                ("neck", Neck),
                ("head", Head),
                ("rcollar", RightShoulder),
                ("rshldr", RightUpperArm),
                ("rforearm", RightForeArm),
                ("rhand", RightHand),
                ("lcollar", LeftShoulder),
                ("lshldr", LeftUpperArm),
                ("lforearm", LeftForeArm),
                ("lhand", LeftHand),
                ("rthigh", RightUpperLeg),
                ("rshin", RightLowerLeg),
                ("rfoot", RightFoot),
                ("lthigh", LeftUpperLeg),
                ("lshin", LeftLowerLeg),
                ("lfoot", LeftFoot),
            ],
            SkeletonTable::MvnBvh => &[
                ("hips", Pelvis),
                ("chest", L5),
                ("chest2", L3),
                ("chest3", T12),
                ("chest4", T8),
                ("neck", Neck),
                ("head", Head),
                ("rightcollar", RightShoulder),
                ("rightshoulder", RightUpperArm),
                ("rightelbow", RightForeArm),
                ("rightwrist", RightHand),
                ("leftcollar", LeftShoulder),
                ("leftshoulder", LeftUpperArm),
                ("leftelbow", LeftForeArm),
                ("leftwrist", LeftHand),
                ("righthip", RightUpperLeg),
                ("rightknee", RightLowerLeg),
                ("rightankle", RightFoot),
                ("righttoe", RightToe),
                ("lefthip", LeftUpperLeg),
                ("leftknee", LeftLowerLeg),
                ("leftankle", LeftFoot),
                ("lefttoe", LeftToe),
            ],
            SkeletonTable::UnityHumanoid => &[
                ("hips", Pelvis),
                ("spine", L3),
                ("chest", T8),
                ("neck", Neck),
                ("head", Head),
                ("shoulder_r", RightShoulder),
                ("upperarm_r", RightUpperArm),
                ("lowerarm_r", RightForeArm),
                ("hand_r", RightHand),
                ("shoulder_l", LeftShoulder),
                ("upperarm_l", LeftUpperArm),
                ("lowerarm_l", LeftForeArm),
                ("hand_l", LeftHand),
                ("upperleg_r", RightUpperLeg),
                ("lowerleg_r", RightLowerLeg),
                ("foot_r", RightFoot),
                ("toes_r", RightToe),
                ("upperleg_l", LeftUpperLeg),
                ("lowerleg_l", LeftLowerLeg),
                ("foot_l", LeftFoot),
                ("toes_l", LeftToe),
            ],
            SkeletonTable::Mixamo => &[
                ("hips", Pelvis),
                ("spine", L3),
                ("spine1", T12),
                ("spine2", T8),
                ("neck", Neck),
                ("head", Head),
                ("rightshoulder", RightShoulder),
                ("rightarm", RightUpperArm),
                ("rightforearm", RightForeArm),
                ("righthand", RightHand),
                ("leftshoulder", LeftShoulder),
                ("leftarm", LeftUpperArm),
                ("leftforearm", LeftForeArm),
                ("lefthand", LeftHand),
                ("rightupleg", RightUpperLeg),
                ("rightleg", RightLowerLeg),
                ("rightfoot", RightFoot),
                ("righttoebase", RightToe),
                ("leftupleg", LeftUpperLeg),
                ("leftleg", LeftLowerLeg),
                ("leftfoot", LeftFoot),
                ("lefttoebase", LeftToe),
            ],
        }
    }

    /// Canonical segment → joint index for this table over a hierarchy.
    fn map(self, h: &Hierarchy) -> [Option<usize>; SEGMENT_COUNT] {
        let mut out = [None; SEGMENT_COUNT];
        for (ji, j) in h.joints.iter().enumerate() {
            let key = normalise_joint_name(&j.name);
            if let Some((_, seg)) = self.entries().iter().find(|(n, _)| *n == key) {
                if out[seg.index()].is_none() {
                    out[seg.index()] = Some(ji);
                }
            }
        }
        out
    }

    /// Picks the table matching most joints; needs pelvis, both thighs and both feet.
    pub fn detect(h: &Hierarchy) -> Option<(SkeletonTable, [Option<usize>; SEGMENT_COUNT])> {
        let required = [
            Segment::Pelvis,
            Segment::LeftUpperLeg,
            Segment::RightUpperLeg,
            Segment::LeftFoot,
            Segment::RightFoot,
        ];
        SkeletonTable::ALL
            .iter()
            .map(|t| (*t, t.map(h)))
            .filter(|(_, m)| required.iter().all(|s| m[s.index()].is_some()))
            .max_by_key(|(_, m)| m.iter().filter(|x| x.is_some()).count())
    }
}

/// Lower-case, with a `prefix:` namespace (Mixamo `mixamorig:`) removed.
fn normalise_joint_name(name: &str) -> String {
    let base = name.rsplit(':').next().unwrap_or(name);
    base.to_ascii_lowercase()
}

/// Line source that tracks line numbers and splits on whitespace.
struct Lines<R: BufRead> {
    reader: R,
    line_no: usize,
    buf: String,
    path: String,
}

impl<R: BufRead> Lines<R> {
    /// Next non-empty line, trimmed (CR removed); `None` at end of file.
    fn next_line(&mut self) -> Result<Option<&str>, BvhError> {
        loop {
            self.buf.clear();
            let n = self
                .reader
                .read_line(&mut self.buf)
                .map_err(|source| BvhError::Io {
                    path: self.path.clone(),
                    source,
                })?;
            if n == 0 {
                return Ok(None);
            }
            self.line_no += 1;
            if !self.buf.trim().is_empty() {
                return Ok(Some(self.buf.trim()));
            }
        }
    }

    /// Next non-empty line as an owned string; `what` names the expectation at end of file.
    fn require_line(&mut self, what: &str) -> Result<String, BvhError> {
        match self.next_line()? {
            Some(l) => Ok(l.to_string()),
            None => Err(self.syntax(format!("unexpected end of file, expected {what}"))),
        }
    }

    fn syntax(&self, message: impl Into<String>) -> BvhError {
        BvhError::Syntax {
            path: self.path.clone(),
            line: self.line_no,
            message: message.into(),
        }
    }
}

fn parse_f64<R: BufRead>(lines: &Lines<R>, s: &str, what: &str) -> Result<f64, BvhError> {
    let v: f64 = s
        .parse()
        .map_err(|_| lines.syntax(format!("{what}: `{s}` is not a number")))?;
    if !v.is_finite() {
        return Err(lines.syntax(format!("{what}: `{s}` is not finite")));
    }
    Ok(v)
}

fn parse_offset<R: BufRead>(lines: &mut Lines<R>) -> Result<Vector3<f64>, BvhError> {
    let line = lines.require_line("OFFSET")?;
    let mut it = line.split_whitespace();
    if !it.next().is_some_and(|w| w.eq_ignore_ascii_case("OFFSET")) {
        return Err(lines.syntax(format!("expected OFFSET, found `{line}`")));
    }
    let mut v = [0.0; 3];
    for (k, slot) in v.iter_mut().enumerate() {
        let w = it
            .next()
            .ok_or_else(|| lines.syntax(format!("OFFSET needs 3 numbers, found {k}")))?;
        *slot = parse_f64(lines, w, "OFFSET")?;
    }
    Ok(Vector3::new(v[0], v[1], v[2]))
}

const MAX_JOINTS: usize = 4096;

fn parse_hierarchy<R: BufRead>(lines: &mut Lines<R>) -> Result<Hierarchy, BvhError> {
    let first = lines.require_line("HIERARCHY")?;
    if !first.eq_ignore_ascii_case("HIERARCHY") {
        return Err(lines.syntax(format!("expected HIERARCHY, found `{first}`")));
    }
    let mut joints: Vec<Joint> = Vec::new();
    let mut stack: Vec<Option<usize>> = Vec::new(); // None marks an End Site block
    let mut channel_count = 0usize;
    let mut pending: Option<(String, bool)> = None; // (name, is_end_site)
    loop {
        let line = lines.require_line("the rest of HIERARCHY")?;
        let mut words = line.split_whitespace();
        let head = words.next().unwrap_or("");
        let lower = head.to_ascii_lowercase();
        match lower.as_str() {
            "root" | "joint" => {
                if lower == "root" && !stack.is_empty() {
                    return Err(lines.syntax("ROOT inside another joint"));
                }
                if lower == "joint" && stack.is_empty() {
                    return Err(lines.syntax("JOINT outside ROOT"));
                }
                let name: Vec<&str> = words.collect();
                if name.is_empty() {
                    return Err(lines.syntax("joint without a name"));
                }
                pending = Some((name.join(" "), false));
            }
            "end" => pending = Some((String::new(), true)),
            "{" => {
                let Some((name, is_end)) = pending.take() else {
                    return Err(lines.syntax("`{` without a joint"));
                };
                let offset = parse_offset(lines)?;
                if is_end {
                    let Some(Some(parent)) = stack.last().copied() else {
                        return Err(lines.syntax("End Site outside a joint"));
                    };
                    if let Some(j) = joints.get_mut(parent) {
                        j.end_site = Some(offset);
                    }
                    stack.push(None);
                } else {
                    if joints.len() >= MAX_JOINTS {
                        return Err(lines.syntax("more than 4096 joints"));
                    }
                    let parent = match stack.last() {
                        Some(Some(p)) => Some(*p),
                        Some(None) => return Err(lines.syntax("joint inside an End Site")),
                        None => None,
                    };
                    if parent.is_none() && !joints.is_empty() {
                        return Err(lines.syntax("second ROOT (only one skeleton supported)"));
                    }
                    joints.push(Joint {
                        name,
                        parent,
                        offset,
                        channels: Vec::new(),
                        first_channel: channel_count,
                        end_site: None,
                    });
                    stack.push(Some(joints.len() - 1));
                }
            }
            "channels" => {
                let Some(Some(ji)) = stack.last().copied() else {
                    return Err(lines.syntax("CHANNELS outside a joint"));
                };
                let n_str = words
                    .next()
                    .ok_or_else(|| lines.syntax("CHANNELS without a count"))?;
                let n: usize = n_str
                    .parse()
                    .map_err(|_| lines.syntax(format!("bad channel count `{n_str}`")))?;
                let names: Vec<&str> = words.collect();
                if names.len() != n || n > 6 {
                    return Err(lines.syntax(format!(
                        "CHANNELS declares {n} but lists {} (at most 6)",
                        names.len()
                    )));
                }
                let mut chans = Vec::with_capacity(n);
                for w in names {
                    chans.push(
                        Channel::parse(w)
                            .ok_or_else(|| lines.syntax(format!("unknown channel `{w}`")))?,
                    );
                }
                if let Some(j) = joints.get_mut(ji) {
                    if !j.channels.is_empty() {
                        return Err(lines.syntax("second CHANNELS line for a joint"));
                    }
                    j.first_channel = channel_count;
                    j.channels = chans;
                }
                channel_count += n;
            }
            "}" => {
                if stack.pop().is_none() {
                    return Err(lines.syntax("unbalanced `}`"));
                }
            }
            "motion" => {
                if !stack.is_empty() {
                    return Err(lines.syntax("MOTION before the hierarchy is closed"));
                }
                if joints.is_empty() {
                    return Err(lines.syntax("no joints"));
                }
                return Ok(Hierarchy {
                    joints,
                    channel_count,
                });
            }
            _ => return Err(lines.syntax(format!("unexpected `{head}` in HIERARCHY"))),
        }
        if lower == "offset" {
            return Err(lines.syntax("OFFSET outside a joint block"));
        }
    }
}

fn axis_rotation(c: Channel, deg: f64) -> Option<UnitQuaternion<f64>> {
    let a = deg.to_radians();
    match c {
        Channel::Xrotation => Some(UnitQuaternion::from_axis_angle(&Vector3::x_axis(), a)),
        Channel::Yrotation => Some(UnitQuaternion::from_axis_angle(&Vector3::y_axis(), a)),
        Channel::Zrotation => Some(UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a)),
        _ => None,
    }
}

/// Per-frame forward kinematics of the hierarchy in file units and axes.
struct Fk {
    world: Vec<Iso3>,
}

impl Fk {
    fn compute(&mut self, h: &Hierarchy, values: &[f64]) {
        self.world.clear();
        for j in &h.joints {
            let mut t = j.offset;
            let mut r = UnitQuaternion::identity();
            let mut has_pos = false;
            let mut pos = Vector3::zeros();
            for (k, c) in j.channels.iter().enumerate() {
                let v = values.get(j.first_channel + k).copied().unwrap_or(0.0);
                match c {
                    Channel::Xposition => {
                        has_pos = true;
                        pos.x = v;
                    }
                    Channel::Yposition => {
                        has_pos = true;
                        pos.y = v;
                    }
                    Channel::Zposition => {
                        has_pos = true;
                        pos.z = v;
                    }
                    _ => {
                        if let Some(q) = axis_rotation(*c, v) {
                            r *= q;
                        }
                    }
                }
            }
            if has_pos {
                t = pos;
            }
            let local = Iso3::from_parts(Translation3::from(t), r);
            let w = match j.parent.and_then(|p| self.world.get(p)) {
                Some(pw) => pw * local,
                None => local,
            };
            self.world.push(w);
        }
    }
}

/// Streaming BVH loader: header first, then frames one at a time.
pub struct BvhReader<R: BufRead> {
    lines: Lines<R>,
    pub hierarchy: Hierarchy,
    pub frame_count: usize,
    pub frame_time_s: f64,
    pub table: SkeletonTable,
    map: [Option<usize>; SEGMENT_COUNT],
    /// File units → metres.
    pub unit: LengthUnit,
    fk: Fk,
    values: Vec<f64>,
    index: usize,
}

impl BvhReader<BufReader<File>> {
    /// Opens a file.
    pub fn open(path: &Path) -> Result<Self, BvhError> {
        let p = path.display().to_string();
        let f = File::open(path).map_err(|source| BvhError::Io {
            path: p.clone(),
            source,
        })?;
        BvhReader::new(BufReader::with_capacity(1 << 16, f), &p)
    }
}

impl<R: BufRead> BvhReader<R> {
    /// Reads the hierarchy and the MOTION header from `reader`; `path` names it in errors.
    pub fn new(reader: R, path: &str) -> Result<Self, BvhError> {
        let mut lines = Lines {
            reader,
            line_no: 0,
            buf: String::new(),
            path: path.to_string(),
        };
        let hierarchy = parse_hierarchy(&mut lines)?;
        let frames_line = lines.require_line("`Frames:`")?;
        let frame_count = header_value(&frames_line, "frames:")
            .and_then(|v| v.parse::<usize>().ok())
            .ok_or_else(|| lines.syntax(format!("expected `Frames: N`, found `{frames_line}`")))?;
        let time_line = lines.require_line("`Frame Time:`")?;
        let frame_time_s = header_value(&time_line, "frame time:")
            .and_then(|v| v.parse::<f64>().ok())
            .filter(|v| v.is_finite() && *v > 0.0 && *v < 10.0)
            .ok_or_else(|| {
                lines.syntax(format!(
                    "expected `Frame Time: seconds` (positive), found `{time_line}`"
                ))
            })?;
        let Some((table, map)) = SkeletonTable::detect(&hierarchy) else {
            let names: Vec<&str> = hierarchy.joints.iter().map(|j| j.name.as_str()).collect();
            return Err(BvhError::UnknownSkeleton {
                path: path.to_string(),
                joints: names.join(", "),
            });
        };
        let unit = detect_unit(&hierarchy);
        let n = hierarchy.joints.len();
        let channels = hierarchy.channel_count;
        Ok(BvhReader {
            lines,
            hierarchy,
            frame_count,
            frame_time_s,
            table,
            map,
            unit,
            fk: Fk {
                world: Vec::with_capacity(n),
            },
            values: Vec::with_capacity(channels),
            index: 0,
        })
    }

    /// Next frame in the canonical model (metres, Z up, ground not yet normalised).
    pub fn next_frame(&mut self) -> Result<Option<HumanFrame>, BvhError> {
        let Some(line) = self.lines.next_line()? else {
            return Ok(None);
        };
        self.values.clear();
        let mut bad: Option<String> = None;
        for w in line.split_whitespace() {
            match w.parse::<f64>() {
                Ok(v) if v.is_finite() => self.values.push(v),
                _ => {
                    bad = Some(w.to_string());
                    break;
                }
            }
        }
        if let Some(w) = bad {
            return Err(self
                .lines
                .syntax(format!("motion value `{w}` is not a number")));
        }
        if self.values.len() != self.hierarchy.channel_count {
            return Err(BvhError::ChannelCount {
                path: self.lines.path.clone(),
                line: self.lines.line_no,
                expected: self.hierarchy.channel_count,
                found: self.values.len(),
            });
        }
        self.fk.compute(&self.hierarchy, &self.values);
        let t_s = self.index as f64 * self.frame_time_s;
        self.index += 1;
        Ok(Some(self.canonical_frame(t_s)))
    }

    fn canonical_frame(&self, t_s: f64) -> HumanFrame {
        let k = self.unit.to_metres();
        let zup = zup_from_yup();
        let to_world = |w: &Iso3| -> Iso3 {
            let p = zup * (w.translation.vector * k);
            let r: Quat = zup * w.rotation * zup.inverse();
            Iso3::from_parts(Translation3::from(p), r)
        };
        let mut f = HumanFrame::empty(t_s);
        for (si, ji) in self.map.iter().enumerate() {
            if let Some(w) = ji.and_then(|j| self.fk.world.get(j)) {
                f.segments[si] = Some(to_world(w));
            }
        }
        for side in Side::BOTH {
            let Some(foot_j) = self.map[side.foot().index()] else {
                continue;
            };
            let Some(foot_w) = self.fk.world.get(foot_j) else {
                continue;
            };
            // Toe tip: End Site of the toe joint, else of the foot joint.
            let toe_j = self.map[side.toe().index()];
            let toe_tip_file = match toe_j {
                Some(tj) => self.hierarchy.joints.get(tj).and_then(|j| {
                    let tw = self.fk.world.get(tj)?;
                    Some(tw * nalgebra::Point3::from(j.end_site.unwrap_or_else(Vector3::zeros)))
                }),
                None => self
                    .hierarchy
                    .joints
                    .get(foot_j)
                    .and_then(|j| j.end_site.map(|e| foot_w * nalgebra::Point3::from(e))),
            };
            let Some(toe_tip_file) = toe_tip_file else {
                continue;
            };
            if toe_j.is_none() {
                // Derived toe: at the foot End Site, oriented like the foot.
                let toe =
                    Iso3::from_parts(Translation3::from(toe_tip_file.coords), foot_w.rotation);
                f.segments[side.toe().index()] = Some(to_world(&toe));
                f.derived |= 1 << side.toe().index();
            }
            // Heel: in the foot frame, at the toe tip's depth, behind the ankle.
            let toe_local = foot_w.inverse_transform_point(&toe_tip_file);
            // BVH rest poses are Y up: the foot frame's own Y is the sole normal.
            let up = Vector3::y();
            let depth = toe_local.coords.dot(&up);
            let horizontal = toe_local.coords - depth * up;
            let heel_local = depth * up - 0.25 * horizontal;
            let heel_file = foot_w * nalgebra::Point3::from(heel_local);
            f.feet[side.index()] = Some(FootPoints {
                heel_in_world: zup * (heel_file.coords * k),
                toe_in_world: zup * (toe_tip_file.coords * k),
            });
        }
        f
    }
}

fn header_value<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    let lower = line.to_ascii_lowercase();
    if lower.starts_with(key) {
        line.get(key.len()..).map(str::trim)
    } else {
        None
    }
}

/// Unit from the rest-pose vertical extent of the hierarchy (head to feet ≈ 0.9 × height).
fn detect_unit(h: &Hierarchy) -> LengthUnit {
    let mut pos: Vec<Vector3<f64>> = Vec::with_capacity(h.joints.len());
    for j in &h.joints {
        let p = j
            .parent
            .and_then(|p| pos.get(p).copied())
            .unwrap_or_else(Vector3::zeros)
            + j.offset;
        pos.push(p);
    }
    let (lo, hi) = pos
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.y), hi.max(p.y))
        });
    let extent = if hi > lo { hi - lo } else { 1.0 };
    LengthUnit::detect_from_height(extent / 0.9)
}

/// Loads a BVH file as a normalised [`HumanClip`].
pub fn load(path: &Path) -> Result<HumanClip, BvhError> {
    let reader = BvhReader::open(path)?;
    read_clip(reader, &path.display().to_string())
}

/// Parses BVH text (for tests and in-memory data); `name` stands for the file in errors.
pub fn parse_str(text: &str, name: &str) -> Result<HumanClip, BvhError> {
    let reader = BvhReader::new(BufReader::new(text.as_bytes()), name)?;
    read_clip(reader, name)
}

/// Parses BVH from any reader.
pub fn parse_reader<R: Read>(r: R, name: &str) -> Result<HumanClip, BvhError> {
    let reader = BvhReader::new(BufReader::new(r), name)?;
    read_clip(reader, name)
}

fn read_clip<R: BufRead>(mut reader: BvhReader<R>, path: &str) -> Result<HumanClip, BvhError> {
    let mut frames = Vec::with_capacity(reader.frame_count.min(1 << 20));
    while let Some(f) = reader.next_frame()? {
        frames.push(f);
    }
    if frames.is_empty() {
        return Err(BvhError::NoFrames {
            path: path.to_string(),
            declared: reader.frame_count,
        });
    }
    let mut clip = HumanClip {
        meta: ClipMeta {
            format: "bvh".into(),
            source: path.to_string(),
            unit: reader.unit,
            converted_from_y_up: true,
            ground_offset_m: 0.0,
            dropped_calibration_frames: 0,
            skeleton: reader.table.name().into(),
        },
        rate_hz: 1.0 / reader.frame_time_s,
        frames,
        contacts: None,
    };
    clip.normalise(NormaliseOptions::default());
    Ok(clip)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINI: &str = "HIERARCHY\r\nROOT Hips\r\n{\r\n OFFSET 0 0 0\r\n CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation\r\n JOINT LeftHip\r\n {\r\n  OFFSET 10 0 0\r\n  CHANNELS 3 Yrotation Xrotation Zrotation\r\n  JOINT LeftKnee\r\n  {\r\n   OFFSET 0 -45 0\r\n   CHANNELS 3 Yrotation Xrotation Zrotation\r\n   JOINT LeftAnkle\r\n   {\r\n    OFFSET 0 -45 0\r\n    CHANNELS 3 Yrotation Xrotation Zrotation\r\n    End Site\r\n    {\r\n     OFFSET 0 -8 15\r\n    }\r\n   }\r\n  }\r\n }\r\n JOINT RightHip\r\n {\r\n  OFFSET -10 0 0\r\n  CHANNELS 3 Yrotation Xrotation Zrotation\r\n  JOINT RightKnee\r\n  {\r\n   OFFSET 0 -45 0\r\n   CHANNELS 3 Yrotation Xrotation Zrotation\r\n   JOINT RightAnkle\r\n   {\r\n    OFFSET 0 -45 0\r\n    CHANNELS 3 Yrotation Xrotation Zrotation\r\n    End Site\r\n    {\r\n     OFFSET 0 -8 15\r\n    }\r\n   }\r\n  }\r\n }\r\n JOINT Chest\r\n {\r\n  OFFSET 0 60 0\r\n  CHANNELS 3 Yrotation Xrotation Zrotation\r\n  End Site\r\n  {\r\n   OFFSET 0 20 0\r\n  }\r\n }\r\n}\r\nMOTION\r\nFrames: 2\r\nFrame Time: 0.01\r\n0 98 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0\r\n5 98 0 90 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0\r\n";

    #[test]
    fn parses_crlf_mvn_style_and_converts_axes() {
        let clip = parse_str(MINI, "mini.bvh").unwrap();
        assert_eq!(clip.frames.len(), 2);
        assert_eq!(clip.meta.skeleton, "mvn-bvh");
        assert_eq!(clip.meta.unit, LengthUnit::Centimetres);
        assert!((clip.rate_hz - 100.0).abs() < 1e-9);
        let f0 = &clip.frames[0];
        // Left hip at BVH +X → world +Y, 10 cm.
        let lh = f0.position(Segment::LeftUpperLeg).unwrap();
        let pel = f0.position(Segment::Pelvis).unwrap();
        assert!(
            (lh - pel - Vec3::new(0.0, 0.1, 0.0)).norm() < 1e-9,
            "{lh} {pel}"
        );
        // Ground at the toe tips: pelvis 98 - 90 - 8 = 0 cm.
        let toe = f0.foot(Side::Left).unwrap().toe_in_world;
        assert!(toe.z.abs() < 1e-9, "toe {toe}");
        assert!((pel.z - 0.98).abs() < 1e-9);
        // Toe derived? MVN style without toe joints here → derived.
        assert!(f0.derived & (1 << Segment::LeftToe.index()) != 0);
        // Toe forward along +X (BVH +Z).
        assert!(toe.x > 0.14);
        // Frame 1: root yaw 90° about BVH Y = world Z: left hip now points to -X.
        let f1 = &clip.frames[1];
        let d = f1.position(Segment::LeftUpperLeg).unwrap() - f1.position(Segment::Pelvis).unwrap();
        assert!((d - Vec3::new(-0.1, 0.0, 0.0)).norm() < 1e-9, "{d}");
    }

    #[test]
    fn unity_and_mixamo_names_are_recognised() {
        let unity = MINI
            .replace("LeftHip", "UpperLeg_L")
            .replace("LeftKnee", "LowerLeg_L")
            .replace("LeftAnkle", "Foot_L")
            .replace("RightHip", "UpperLeg_R")
            .replace("RightKnee", "LowerLeg_R")
            .replace("RightAnkle", "Foot_R");
        let clip = parse_str(&unity, "unity.bvh").unwrap();
        assert_eq!(clip.meta.skeleton, "unity-humanoid");
        assert!(clip.frames[0].position(Segment::LeftLowerLeg).is_some());
        assert!(clip.frames[0].position(Segment::T8).is_some());
        let mixamo = MINI
            .replace("ROOT Hips", "ROOT mixamorig:Hips")
            .replace("LeftHip", "mixamorig:LeftUpLeg")
            .replace("LeftKnee", "mixamorig:LeftLeg")
            .replace("LeftAnkle", "mixamorig:LeftFoot")
            .replace("RightHip", "mixamorig:RightUpLeg")
            .replace("RightKnee", "mixamorig:RightLeg")
            .replace("RightAnkle", "mixamorig:RightFoot")
            .replace("JOINT Chest", "JOINT mixamorig:Spine2");
        let clip = parse_str(&mixamo, "mixamo.bvh").unwrap();
        assert_eq!(clip.meta.skeleton, "mixamo");
        let f = &clip.frames[0];
        let d = f.position(Segment::RightUpperLeg).unwrap() - f.position(Segment::Pelvis).unwrap();
        assert!((d.y + 0.1).abs() < 1e-9, "right hip to the right (-Y): {d}");
        // Unknown naming is a typed error listing the joints.
        let unknown = MINI
            .replace("LeftAnkle", "Paw_L")
            .replace("RightAnkle", "Paw_R");
        match parse_str(&unknown, "odd.bvh") {
            Err(BvhError::UnknownSkeleton { path, joints }) => {
                assert_eq!(path, "odd.bvh");
                assert!(joints.contains("Paw_L"));
            }
            other => panic!("expected UnknownSkeleton, got {other:?}"),
        }
    }

    #[test]
    fn errors_name_the_line() {
        let bad = MINI.replace("0 -45 0\r\n   CHANNELS", "0 x 0\r\n   CHANNELS");
        match parse_str(&bad, "bad.bvh") {
            Err(BvhError::Syntax { path, line, .. }) => {
                assert_eq!(path, "bad.bvh");
                assert_eq!(line, 12);
            }
            other => panic!("expected syntax error, got {other:?}"),
        }
        let short = MINI.replace("5 98 0 90 0 0 0", "5 98 0 90");
        assert!(matches!(
            parse_str(&short, "s.bvh"),
            Err(BvhError::ChannelCount {
                expected: 27,
                found: 24,
                ..
            })
        ));
    }
}

#[cfg(test)]
mod proptests {
    use super::*;
    use proptest::prelude::*;

    fn real_head() -> String {
        include_str!("../../../assets/mocap/cmu/subject07/07_01.bvh")
            .lines()
            .take(290)
            .collect::<Vec<_>>()
            .join("\n")
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, .. ProptestConfig::default() })]

        #[test]
        fn arbitrary_text_never_panics(s in "\\PC{0,400}") {
            let _ = parse_str(&s, "arb.bvh");
        }

        #[test]
        fn mutated_real_file_gives_clip_or_typed_error(
            pos in 0usize..20_000,
            byte in any::<u8>(),
            cut in 0usize..30_000,
        ) {
            let mut b = real_head().into_bytes();
            if !b.is_empty() {
                let i = pos % b.len();
                b[i] = byte;
                let c = cut.min(b.len());
                b.truncate(c.max(1));
            }
            match parse_reader(&b[..], "mutated.bvh") {
                Ok(clip) => prop_assert!(!clip.frames.is_empty()),
                Err(e) => {
                    // Every error names the file.
                    prop_assert!(e.to_string().contains("mutated.bvh"), "{e}");
                }
            }
        }
    }
}
