//! Xsens MVNX (versions 3 and 4) reader: streamed with quick-xml, no DOM.
//!
//! What is read:
//! * `<mvnx version>`, `<mvn version>`, `<subject frameRate segmentCount>`, `<comment>`;
//! * the body segments (`<subject><segments><segment label id>`), with their named points
//!   (`<point label><pos_b|pos_s>`, in the segment frame, metres);
//! * `<footContactDefinition><contactDefinition label index>` (v4);
//! * per `<frame>`: the attributes `type`, `index`, `time` (ms since the first frame), `ms`
//!   (wall clock, ms), `tc`; the children `<orientation>` (quaternion `w x y z` per segment),
//!   `<position>` (`x y z` per segment, metres) and `<footContacts>` (0/1 per contact
//!   definition). Every other child (velocities, sensors, joint angles, centre of mass) is
//!   skipped.
//!
//! Frames of `type="normal"` are the motion; `identity`, `tpose`, `tpose-isb`, `npose` (and
//! any other type) are calibration poses, kept apart in [`MvnxFile::calibration`].
//!
//! Conventions: MVNX positions are already metres in a Z-up, X-forward, right-handed world,
//! the world convention of Mimic, so no axis or unit conversion is applied. Segment origins
//! are at the proximal joint (Foot at the ankle, Toe at the ball of the foot).
//!
//! Foot points of the [`HumanClip`]: the heel is the MVN foot point `p{Side}HeelFoot` and the
//! toe the toe point `p{Side}Toe`, both mapped to the world with the segment poses (these are
//! sole points: in the calibration poses of both sample files they sit within 15 mm of the
//! ground). When a file lacks these points they are placed from the Foot (ankle) and Toe (ball)
//! segments as MVN's body model places them ([`FootPoints::from_mvn_segments`]);
//! [`MvnxFile::foot_points_source`] tells which.
//!
//! Errors name the file, the line and the byte offset ([`MvnxError`]).

use crate::mocap::skeleton::SideSegments;
use crate::mocap::skeleton::{
    ClipMeta, FootContact, FootPoints, HumanClip, HumanFrame, LengthUnit, NormaliseOptions,
    Segment, Side, SEGMENT_COUNT,
};
use crate::spatial::{Iso3, Quat, Vec3};
use quick_xml::events::{BytesStart, Event};
use quick_xml::Reader;
use std::io::BufRead;
use std::path::Path;

/// The standard MVN foot contact labels, in the order MVN writes them.
pub const FOOT_CONTACT_LABELS: [&str; 4] = [
    "LeftFoot_Heel",
    "LeftFoot_Toe",
    "RightFoot_Heel",
    "RightFoot_Toe",
];

/// What went wrong at a place in an MVNX file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MvnxErrorKind {
    #[error("XML error: {0}")]
    Xml(String),
    #[error("root element is <{root}>, not <mvnx>")]
    NotMvnx { root: String },
    #[error("<{element}> lacks the attribute `{attribute}`")]
    MissingAttribute {
        element: String,
        attribute: &'static str,
    },
    #[error("<{element}> attribute `{attribute}` has the bad value {value:?}")]
    BadAttribute {
        element: String,
        attribute: &'static str,
        value: String,
    },
    #[error("<{element}> holds {token:?}, not a number")]
    BadNumber { element: String, token: String },
    #[error("<{element}> holds {found} values, {expected} expected")]
    WrongValueCount {
        element: String,
        expected: usize,
        found: usize,
    },
    #[error("<{element}> holds a zero or non-finite quaternion for segment {segment}")]
    BadQuaternion { element: String, segment: usize },
    #[error("a <frame> comes before any body segment is declared")]
    FrameBeforeSegments,
    #[error("no frame rate (<subject frameRate>) in the file")]
    MissingFrameRate,
    #[error("no body segments declared")]
    NoSegments,
    #[error("no normal (motion) frames")]
    NoNormalFrames,
    #[error("file ends inside <{element}>")]
    Truncated { element: String },
}

/// Error of the MVNX reader.
#[derive(Debug, thiserror::Error)]
pub enum MvnxError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}:{line} (byte {offset}): {kind}")]
    Parse {
        path: String,
        /// 1-based line of the offending place.
        line: usize,
        /// Byte offset of the offending place.
        offset: u64,
        kind: MvnxErrorKind,
    },
}

/// Kind of an MVNX frame (`type` attribute).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum MvnxFrameKind {
    Normal,
    Identity,
    TPose,
    TPoseIsb,
    NPose,
    Other(String),
}

impl MvnxFrameKind {
    fn from_attr(s: &str) -> MvnxFrameKind {
        match s {
            "normal" => MvnxFrameKind::Normal,
            "identity" => MvnxFrameKind::Identity,
            "tpose" => MvnxFrameKind::TPose,
            "tpose-isb" => MvnxFrameKind::TPoseIsb,
            "npose" => MvnxFrameKind::NPose,
            other => MvnxFrameKind::Other(other.to_string()),
        }
    }
}

/// A named point of a segment, in the segment frame (metres).
#[derive(Clone, Debug, PartialEq)]
pub struct MvnxPoint {
    pub label: String,
    pub pos_in_segment: Vec3,
}

/// A segment declared in `<segments>`.
#[derive(Clone, Debug, PartialEq)]
pub struct MvnxSegment {
    /// MVN label, e.g. `RightFoot`.
    pub label: String,
    /// MVN id (1-based).
    pub id: u32,
    /// Named points (`pRightHeelFoot`, `jRightAnkle`, ...).
    pub points: Vec<MvnxPoint>,
}

/// One frame as stored in the file.
#[derive(Clone, Debug, PartialEq)]
pub struct MvnxFrame {
    pub kind: MvnxFrameKind,
    /// `index` attribute (normal frames only).
    pub index: Option<i64>,
    /// `time` attribute: milliseconds since the first frame.
    pub time_ms: Option<f64>,
    /// `ms` attribute: wall-clock milliseconds.
    pub wall_clock_ms: Option<f64>,
    /// `tc` attribute: time code.
    pub time_code: Option<String>,
    /// `world_from_segment` translation per declared segment, metres.
    pub positions_m: Vec<Vec3>,
    /// `world_from_segment` rotation per declared segment.
    pub orientations: Vec<Quat>,
    /// `footContacts` values, one per contact definition.
    pub foot_contacts: Option<Vec<bool>>,
}

/// Where the clip's heel and toe points come from.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum FootPointsSource {
    /// MVN sole points `p{Side}HeelFoot` / `p{Side}Toe` mapped by the segment poses.
    SolePoints,
    /// Placed from the Foot (ankle) and Toe (ball of the foot) segments as MVN's body model
    /// places its sole points ([`crate::mocap::skeleton::FootPoints::from_mvn_segments`]).
    SegmentOrigins,
}

/// A parsed MVNX file (raw data).
#[derive(Clone, Debug, PartialEq)]
pub struct MvnxFile {
    /// Path (or name) the data came from.
    pub source: String,
    /// `<mvnx version>` (3 or 4 for the files seen).
    pub version: u32,
    /// `<mvn version>`.
    pub mvn_version: Option<String>,
    /// `<subject label>`.
    pub subject_label: Option<String>,
    /// `<subject configuration>` (v4), e.g. `FullBody`, `UpperBody`.
    pub configuration: Option<String>,
    /// The first non-empty `<comment>`.
    pub comment: Option<String>,
    /// `<subject frameRate>`, Hz.
    pub frame_rate_hz: f64,
    /// Body segments in file order (positions and orientations follow this order).
    pub segments: Vec<MvnxSegment>,
    /// Foot contact labels (from `<footContactDefinition>`; the MVN order when absent).
    pub foot_contact_labels: Vec<String>,
    /// Motion frames (`type="normal"`), in file order.
    pub frames: Vec<MvnxFrame>,
    /// Calibration frames (identity, tpose, tpose-isb, npose, ...), in file order.
    pub calibration: Vec<MvnxFrame>,
}

/// Reads an MVNX file and returns its canonical [`HumanClip`] (ground at z = 0, every
/// motion frame kept; see [`MvnxFile::to_clip`]).
pub fn load(path: impl AsRef<Path>) -> Result<HumanClip, MvnxError> {
    let file = read_file(path)?;
    Ok(file.to_clip())
}

/// Reads an MVNX file (raw data), streaming it from disk.
pub fn read_file(path: impl AsRef<Path>) -> Result<MvnxFile, MvnxError> {
    let path = path.as_ref();
    let name = path.display().to_string();
    let f = std::fs::File::open(path).map_err(|source| MvnxError::Io {
        path: name.clone(),
        source,
    })?;
    let reader = std::io::BufReader::with_capacity(1 << 16, f);
    parse_reader(reader, &name).map_err(|(offset, kind)| {
        let line = std::fs::read(path)
            .map(|b| line_of(&b, offset))
            .unwrap_or(0);
        match kind {
            RawError::Io(source) => MvnxError::Io { path: name, source },
            RawError::Kind(kind) => MvnxError::Parse {
                path: name,
                line,
                offset,
                kind,
            },
        }
    })
}

/// Parses MVNX from memory; `source` names it in errors.
pub fn parse_bytes(data: &[u8], source: &str) -> Result<MvnxFile, MvnxError> {
    parse_reader(data, source).map_err(|(offset, kind)| match kind {
        RawError::Io(e) => MvnxError::Io {
            path: source.to_string(),
            source: e,
        },
        RawError::Kind(kind) => MvnxError::Parse {
            path: source.to_string(),
            line: line_of(data, offset),
            offset,
            kind,
        },
    })
}

/// 1-based line of a byte offset.
fn line_of(data: &[u8], offset: u64) -> usize {
    let end = usize::try_from(offset)
        .unwrap_or(usize::MAX)
        .min(data.len());
    data.get(..end)
        .map(|b| b.iter().filter(|&&c| c == b'\n').count() + 1)
        .unwrap_or(1)
}

#[derive(Debug)]
enum RawError {
    Io(std::io::Error),
    Kind(MvnxErrorKind),
}

type RawResult<T> = Result<T, (u64, RawError)>;

/// Which text-bearing element is being collected.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum Collect {
    None,
    Orientation,
    Position,
    FootContacts,
    PointPos,
    Comment,
}

/// Parser state while streaming.
struct State {
    stack: Vec<String>,
    file: MvnxFile,
    rate_seen: bool,
    contact_defs: Vec<(usize, String)>,
    collect: Collect,
    text: String,
    frame: Option<MvnxFrame>,
    point_label: Option<String>,
    numbers: Vec<f64>,
}

fn attr_string(e: &BytesStart<'_>, key: &[u8], offset: u64) -> RawResult<Option<String>> {
    for a in e.attributes() {
        let a = a.map_err(|err| (offset, RawError::Kind(MvnxErrorKind::Xml(err.to_string()))))?;
        if a.key.local_name().as_ref() == key {
            let v = a
                .unescape_value()
                .map_err(|err| (offset, RawError::Kind(MvnxErrorKind::Xml(err.to_string()))))?;
            return Ok(Some(v.into_owned()));
        }
    }
    Ok(None)
}

fn attr_f64(
    e: &BytesStart<'_>,
    element: &str,
    key: &'static str,
    offset: u64,
) -> RawResult<Option<f64>> {
    match attr_string(e, key.as_bytes(), offset)? {
        None => Ok(None),
        Some(v) => match v.trim().parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(Some(x)),
            _ => Err((
                offset,
                RawError::Kind(MvnxErrorKind::BadAttribute {
                    element: element.to_string(),
                    attribute: key,
                    value: v,
                }),
            )),
        },
    }
}

fn parse_numbers(text: &str, element: &str, out: &mut Vec<f64>, offset: u64) -> RawResult<()> {
    out.clear();
    for tok in text.split_ascii_whitespace() {
        match tok.parse::<f64>() {
            Ok(x) if x.is_finite() => out.push(x),
            _ => {
                return Err((
                    offset,
                    RawError::Kind(MvnxErrorKind::BadNumber {
                        element: element.to_string(),
                        token: tok.chars().take(40).collect(),
                    }),
                ))
            }
        }
    }
    Ok(())
}

fn kind_err(offset: u64, kind: MvnxErrorKind) -> (u64, RawError) {
    (offset, RawError::Kind(kind))
}

impl State {
    fn parent_is(&self, names: &[&str]) -> bool {
        // The stack holds the ancestors of the element being opened (it is pushed after).
        let n = names.len();
        if self.stack.len() < n {
            return false;
        }
        self.stack[self.stack.len() - n..]
            .iter()
            .zip(names)
            .all(|(a, b)| a == b)
    }

    fn start(&mut self, e: &BytesStart<'_>, offset: u64) -> RawResult<()> {
        let local = e.local_name();
        let name = String::from_utf8_lossy(local.as_ref()).into_owned();
        if self.stack.is_empty() {
            if name != "mvnx" {
                return Err(kind_err(offset, MvnxErrorKind::NotMvnx { root: name }));
            }
            if let Some(v) = attr_string(e, b"version", offset)? {
                self.file.version = v.trim().parse::<u32>().map_err(|_| {
                    kind_err(
                        offset,
                        MvnxErrorKind::BadAttribute {
                            element: "mvnx".into(),
                            attribute: "version",
                            value: v.clone(),
                        },
                    )
                })?;
            }
            self.stack.push(name);
            return Ok(());
        }
        match name.as_str() {
            "mvn" if self.parent_is(&["mvnx"]) => {
                self.file.mvn_version = attr_string(e, b"version", offset)?;
            }
            "comment" if self.file.comment.is_none() => {
                self.collect = Collect::Comment;
                self.text.clear();
            }
            "subject" if self.parent_is(&["mvnx"]) => {
                self.file.subject_label = attr_string(e, b"label", offset)?;
                self.file.configuration = attr_string(e, b"configuration", offset)?;
                if let Some(r) = attr_f64(e, "subject", "frameRate", offset)? {
                    if r <= 0.0 {
                        return Err(kind_err(
                            offset,
                            MvnxErrorKind::BadAttribute {
                                element: "subject".into(),
                                attribute: "frameRate",
                                value: r.to_string(),
                            },
                        ));
                    }
                    self.file.frame_rate_hz = r;
                    self.rate_seen = true;
                }
            }
            "segment" if self.parent_is(&["subject", "segments"]) => {
                let label = attr_string(e, b"label", offset)?.ok_or_else(|| {
                    kind_err(
                        offset,
                        MvnxErrorKind::MissingAttribute {
                            element: "segment".into(),
                            attribute: "label",
                        },
                    )
                })?;
                let id = match attr_string(e, b"id", offset)? {
                    Some(v) => v.trim().parse::<u32>().map_err(|_| {
                        kind_err(
                            offset,
                            MvnxErrorKind::BadAttribute {
                                element: "segment".into(),
                                attribute: "id",
                                value: v.clone(),
                            },
                        )
                    })?,
                    None => u32::try_from(self.file.segments.len() + 1).unwrap_or(u32::MAX),
                };
                self.file.segments.push(MvnxSegment {
                    label,
                    id,
                    points: Vec::new(),
                });
            }
            "point" if self.parent_is(&["segments", "segment", "points"]) => {
                self.point_label = attr_string(e, b"label", offset)?;
            }
            "pos_b" | "pos_s" if self.parent_is(&["segment", "points", "point"]) => {
                self.collect = Collect::PointPos;
                self.text.clear();
            }
            "contactDefinition" if self.parent_is(&["footContactDefinition"]) => {
                let label = attr_string(e, b"label", offset)?.unwrap_or_default();
                let index = match attr_f64(e, "contactDefinition", "index", offset)? {
                    Some(i) if i >= 0.0 && i.fract() == 0.0 && i < 64.0 => i as usize,
                    Some(i) => {
                        return Err(kind_err(
                            offset,
                            MvnxErrorKind::BadAttribute {
                                element: "contactDefinition".into(),
                                attribute: "index",
                                value: i.to_string(),
                            },
                        ))
                    }
                    None => self.contact_defs.len(),
                };
                self.contact_defs.push((index, label));
            }
            "frame" if self.parent_is(&["frames"]) => {
                if self.file.segments.is_empty() {
                    return Err(kind_err(offset, MvnxErrorKind::FrameBeforeSegments));
                }
                let kind = attr_string(e, b"type", offset)?
                    .map(|t| MvnxFrameKind::from_attr(&t))
                    .unwrap_or(MvnxFrameKind::Normal);
                let index = match attr_f64(e, "frame", "index", offset)? {
                    Some(i) if i.fract() == 0.0 && i.abs() < 9.0e15 => Some(i as i64),
                    Some(i) => {
                        return Err(kind_err(
                            offset,
                            MvnxErrorKind::BadAttribute {
                                element: "frame".into(),
                                attribute: "index",
                                value: i.to_string(),
                            },
                        ))
                    }
                    None => None,
                };
                self.frame = Some(MvnxFrame {
                    kind,
                    index,
                    time_ms: attr_f64(e, "frame", "time", offset)?,
                    wall_clock_ms: attr_f64(e, "frame", "ms", offset)?,
                    time_code: attr_string(e, b"tc", offset)?,
                    positions_m: Vec::new(),
                    orientations: Vec::new(),
                    foot_contacts: None,
                });
            }
            "orientation" if self.parent_is(&["frames", "frame"]) => {
                self.collect = Collect::Orientation;
                self.text.clear();
            }
            "position" if self.parent_is(&["frames", "frame"]) => {
                self.collect = Collect::Position;
                self.text.clear();
            }
            "footContacts" if self.parent_is(&["frames", "frame"]) => {
                self.collect = Collect::FootContacts;
                self.text.clear();
            }
            _ => {}
        }
        self.stack.push(name);
        Ok(())
    }

    fn end(&mut self, offset: u64) -> RawResult<()> {
        let name = self.stack.pop().unwrap_or_default();
        let collect = self.collect;
        let ends_collect = matches!(
            (collect, name.as_str()),
            (Collect::Orientation, "orientation")
                | (Collect::Position, "position")
                | (Collect::FootContacts, "footContacts")
                | (Collect::PointPos, "pos_b" | "pos_s")
                | (Collect::Comment, "comment")
        );
        if ends_collect {
            self.collect = Collect::None;
            let nseg = self.file.segments.len();
            match collect {
                Collect::Comment => {
                    let c = self.text.trim();
                    if !c.is_empty() {
                        self.file.comment = Some(c.to_string());
                    }
                }
                Collect::PointPos => {
                    parse_numbers(&self.text, &name, &mut self.numbers, offset)?;
                    let &[x, y, z] = self.numbers.as_slice() else {
                        return Err(kind_err(
                            offset,
                            MvnxErrorKind::WrongValueCount {
                                element: name,
                                expected: 3,
                                found: self.numbers.len(),
                            },
                        ));
                    };
                    if let (Some(seg), Some(label)) =
                        (self.file.segments.last_mut(), self.point_label.take())
                    {
                        seg.points.push(MvnxPoint {
                            label,
                            pos_in_segment: Vec3::new(x, y, z),
                        });
                    }
                }
                Collect::Orientation => {
                    parse_numbers(&self.text, "orientation", &mut self.numbers, offset)?;
                    if self.numbers.len() != 4 * nseg {
                        return Err(kind_err(
                            offset,
                            MvnxErrorKind::WrongValueCount {
                                element: "orientation".into(),
                                expected: 4 * nseg,
                                found: self.numbers.len(),
                            },
                        ));
                    }
                    if let Some(fr) = self.frame.as_mut() {
                        fr.orientations.clear();
                        for (i, q) in self.numbers.chunks_exact(4).enumerate() {
                            let raw = nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]);
                            let n = raw.norm();
                            if !(n.is_finite() && n > 1e-9) {
                                return Err(kind_err(
                                    offset,
                                    MvnxErrorKind::BadQuaternion {
                                        element: "orientation".into(),
                                        segment: i,
                                    },
                                ));
                            }
                            fr.orientations.push(Quat::from_quaternion(raw));
                        }
                    }
                }
                Collect::Position => {
                    parse_numbers(&self.text, "position", &mut self.numbers, offset)?;
                    if self.numbers.len() != 3 * nseg {
                        return Err(kind_err(
                            offset,
                            MvnxErrorKind::WrongValueCount {
                                element: "position".into(),
                                expected: 3 * nseg,
                                found: self.numbers.len(),
                            },
                        ));
                    }
                    if let Some(fr) = self.frame.as_mut() {
                        fr.positions_m.clear();
                        fr.positions_m.extend(
                            self.numbers
                                .chunks_exact(3)
                                .map(|p| Vec3::new(p[0], p[1], p[2])),
                        );
                    }
                }
                Collect::FootContacts => {
                    parse_numbers(&self.text, "footContacts", &mut self.numbers, offset)?;
                    if let Some(fr) = self.frame.as_mut() {
                        fr.foot_contacts = Some(self.numbers.iter().map(|&x| x > 0.5).collect());
                    }
                }
                Collect::None => {}
            }
            return Ok(());
        }
        if name == "frame" && self.stack.last().map(String::as_str) == Some("frames") {
            if let Some(fr) = self.frame.take() {
                let nseg = self.file.segments.len();
                if fr.positions_m.len() != nseg {
                    return Err(kind_err(
                        offset,
                        MvnxErrorKind::WrongValueCount {
                            element: "position".into(),
                            expected: 3 * nseg,
                            found: 3 * fr.positions_m.len(),
                        },
                    ));
                }
                if fr.orientations.len() != nseg {
                    return Err(kind_err(
                        offset,
                        MvnxErrorKind::WrongValueCount {
                            element: "orientation".into(),
                            expected: 4 * nseg,
                            found: 4 * fr.orientations.len(),
                        },
                    ));
                }
                if fr.kind == MvnxFrameKind::Normal {
                    self.file.frames.push(fr);
                } else {
                    self.file.calibration.push(fr);
                }
            }
        }
        if name == "point" {
            self.point_label = None;
        }
        Ok(())
    }
}

fn parse_reader<R: BufRead>(input: R, source: &str) -> RawResult<MvnxFile> {
    let mut reader = Reader::from_reader(input);
    reader.config_mut().trim_text(false);
    let mut st = State {
        stack: Vec::with_capacity(16),
        file: MvnxFile {
            source: source.to_string(),
            version: 0,
            mvn_version: None,
            subject_label: None,
            configuration: None,
            comment: None,
            frame_rate_hz: 0.0,
            segments: Vec::new(),
            foot_contact_labels: Vec::new(),
            frames: Vec::new(),
            calibration: Vec::new(),
        },
        rate_seen: false,
        contact_defs: Vec::new(),
        collect: Collect::None,
        text: String::new(),
        frame: None,
        point_label: None,
        numbers: Vec::new(),
    };
    let mut buf = Vec::with_capacity(1 << 14);
    let mut seen_root = false;
    loop {
        let offset = reader.buffer_position();
        let ev = reader.read_event_into(&mut buf).map_err(|e| {
            let at = reader.error_position();
            match e {
                quick_xml::Error::Io(io) => (
                    at,
                    RawError::Io(std::io::Error::new(io.kind(), io.to_string())),
                ),
                other => kind_err(at, MvnxErrorKind::Xml(other.to_string())),
            }
        })?;
        match ev {
            Event::Start(e) => {
                st.start(&e, offset)?;
                seen_root = true;
            }
            Event::Empty(e) => {
                st.start(&e, offset)?;
                seen_root = true;
                st.end(offset)?;
            }
            Event::End(_) => {
                st.end(offset)?;
                if st.stack.is_empty() && seen_root {
                    break;
                }
            }
            Event::Text(t) if st.collect != Collect::None => {
                let s = t
                    .unescape()
                    .map_err(|e| kind_err(offset, MvnxErrorKind::Xml(e.to_string())))?;
                st.text.push_str(&s);
            }
            Event::CData(t) if st.collect != Collect::None => {
                st.text.push_str(&String::from_utf8_lossy(&t));
            }
            Event::Eof => {
                let element = st.stack.last().cloned();
                match element {
                    Some(element) => {
                        return Err(kind_err(offset, MvnxErrorKind::Truncated { element }))
                    }
                    None if !seen_root => {
                        return Err(kind_err(
                            offset,
                            MvnxErrorKind::Truncated {
                                element: "mvnx".into(),
                            },
                        ))
                    }
                    None => break,
                }
            }
            _ => {}
        }
        buf.clear();
    }
    let end = reader.buffer_position();
    if st.file.segments.is_empty() {
        return Err(kind_err(end, MvnxErrorKind::NoSegments));
    }
    if !st.rate_seen {
        return Err(kind_err(end, MvnxErrorKind::MissingFrameRate));
    }
    if st.file.frames.is_empty() {
        return Err(kind_err(end, MvnxErrorKind::NoNormalFrames));
    }
    let mut defs = st.contact_defs;
    defs.sort_by_key(|d| d.0);
    st.file.foot_contact_labels = if defs.is_empty() {
        FOOT_CONTACT_LABELS.iter().map(|s| s.to_string()).collect()
    } else {
        defs.into_iter().map(|d| d.1).collect()
    };
    Ok(st.file)
}

impl MvnxFile {
    /// Index in [`MvnxFile::segments`] of a canonical segment, by MVN label.
    pub fn segment_slot(&self, s: Segment) -> Option<usize> {
        self.segments.iter().position(|g| g.label == s.name())
    }

    /// A named point of a segment, in that segment's frame.
    pub fn point_in_segment(&self, s: Segment, label: &str) -> Option<Vec3> {
        let slot = self.segment_slot(s)?;
        self.segments
            .get(slot)?
            .points
            .iter()
            .find(|p| p.label == label)
            .map(|p| p.pos_in_segment)
    }

    /// Sole points used for the clip's heel (foot frame) and toe (toe frame), per side;
    /// `None` when the file lacks them.
    fn sole_points(&self, side: Side) -> Option<(Vec3, Vec3)> {
        let (heel, toe) = match side {
            Side::Left => ("pLeftHeelFoot", "pLeftToe"),
            Side::Right => ("pRightHeelFoot", "pRightToe"),
        };
        Some((
            self.point_in_segment(side.foot(), heel)?,
            self.point_in_segment(side.toe(), toe)?,
        ))
    }

    /// Where the clip's foot points come from (see the module docs).
    pub fn foot_points_source(&self) -> FootPointsSource {
        if Side::BOTH.iter().all(|&s| self.sole_points(s).is_some()) {
            FootPointsSource::SolePoints
        } else {
            FootPointsSource::SegmentOrigins
        }
    }

    /// Index of a foot contact label in the `footContacts` values.
    fn contact_slot(&self, label: &str) -> Option<usize> {
        self.foot_contact_labels.iter().position(|l| l == label)
    }

    /// Converts one stored frame to a canonical frame at `t_s`.
    pub fn human_frame(&self, fr: &MvnxFrame, t_s: f64) -> HumanFrame {
        let mut out = HumanFrame::empty(t_s);
        for s in Segment::ALL {
            let Some(slot) = self.segment_slot(s) else {
                continue;
            };
            if let (Some(p), Some(q)) = (fr.positions_m.get(slot), fr.orientations.get(slot)) {
                out.segments[s.index()] = Some(Iso3::from_parts((*p).into(), *q));
            }
        }
        let use_sole = self.foot_points_source() == FootPointsSource::SolePoints;
        for side in Side::BOTH {
            let (Some(foot), Some(toe)) = (out.pose(side.foot()), out.pose(side.toe())) else {
                continue;
            };
            let pts = match (use_sole, self.sole_points(side)) {
                (true, Some((heel_in_foot, toe_in_toe))) => FootPoints {
                    heel_in_world: (foot * nalgebra::Point3::from(heel_in_foot)).coords,
                    toe_in_world: (toe * nalgebra::Point3::from(toe_in_toe)).coords,
                },
                _ => FootPoints::from_mvn_segments(foot, toe),
            };
            out.feet[side.index()] = Some(pts);
        }
        out
    }

    /// Contact per foot of a frame (heel or toe in contact), when the file has them.
    pub fn frame_contact(&self, fr: &MvnxFrame) -> Option<FootContact> {
        let vals = fr.foot_contacts.as_ref()?;
        let get = |label: &str| {
            self.contact_slot(label)
                .and_then(|i| vals.get(i).copied())
                .unwrap_or(false)
        };
        Some(FootContact {
            contact: [
                get("LeftFoot_Heel") || get("LeftFoot_Toe"),
                get("RightFoot_Heel") || get("RightFoot_Toe"),
            ],
        })
    }

    /// The motion frames as a canonical clip (not yet normalised): frame `k` at
    /// `k / frame_rate_hz`; contacts present only when every motion frame has them.
    pub fn to_clip_raw(&self) -> HumanClip {
        let dt_s = 1.0 / self.frame_rate_hz;
        let frames: Vec<HumanFrame> = self
            .frames
            .iter()
            .enumerate()
            .map(|(k, fr)| self.human_frame(fr, k as f64 * dt_s))
            .collect();
        let contacts: Option<Vec<FootContact>> =
            self.frames.iter().map(|f| self.frame_contact(f)).collect();
        let all_canonical = Segment::ALL.iter().all(|&s| self.segment_slot(s).is_some())
            && self.segments.len() >= SEGMENT_COUNT;
        HumanClip {
            meta: ClipMeta {
                format: "mvnx".into(),
                source: self.source.clone(),
                unit: LengthUnit::Metres,
                converted_from_y_up: false,
                ground_offset_m: 0.0,
                dropped_calibration_frames: 0,
                skeleton: if all_canonical {
                    "mvnx".into()
                } else {
                    "mvnx-partial".into()
                },
            },
            rate_hz: self.frame_rate_hz,
            frames,
            contacts,
        }
    }

    /// The motion frames as a canonical clip with the ground moved to z = 0
    /// ([`HumanClip::normalise`]). MVNX marks its calibration frames by type and they are
    /// already kept out of the motion frames, so the heuristic calibration-frame dropping
    /// of `normalise` (T-pose shape, pelvis jumps) is switched off: every motion frame stays.
    pub fn to_clip(&self) -> HumanClip {
        let mut clip = self.to_clip_raw();
        clip.normalise(NormaliseOptions {
            drop_calibration_frames: false,
            ..NormaliseOptions::default()
        });
        clip
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn data_path(name: &str) -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/data/mvnx")
            .join(name)
    }

    fn data_file(name: &str) -> std::path::PathBuf {
        data_path(name)
    }

    const TINY: &str = r#"<?xml version="1.0"?>
<mvnx version="4"><subject frameRate="100" segmentCount="2"><segments>
<segment label="Pelvis" id="1"><points><point label="pHipOrigin"><pos_b>0 0 0</pos_b></point></points></segment>
<segment label="L5" id="2"/>
</segments>
<frames>
<frame time="0" type="identity"><orientation>1 0 0 0 1 0 0 0</orientation><position>0 0 1 0 0 1.1</position></frame>
<frame time="0" index="0" type="normal"><orientation>1 0 0 0 1 0 0 0</orientation><position>0 0 1 0 0 1.1</position><footContacts>1 0 0 1</footContacts></frame>
<frame time="10" index="1" type="normal"><orientation>0.7071 0 0 0.7071 1 0 0 0</orientation><position>0.1 0 1 0.1 0 1.1</position><footContacts>0 0 0 0</footContacts></frame>
</frames></subject></mvnx>"#;

    #[test]
    fn tiny_document_parses() {
        let f = parse_bytes(TINY.as_bytes(), "tiny").unwrap();
        assert_eq!(f.version, 4);
        assert_eq!(f.frame_rate_hz, 100.0);
        assert_eq!(f.segments.len(), 2);
        assert_eq!(f.frames.len(), 2);
        assert_eq!(f.calibration.len(), 1);
        assert_eq!(f.calibration[0].kind, MvnxFrameKind::Identity);
        let c = f.frame_contact(&f.frames[0]).unwrap();
        assert_eq!(c.contact, [true, true]);
        let c = f.frame_contact(&f.frames[1]).unwrap();
        assert_eq!(c.contact, [false, false]);
        let q = f.frames[1].orientations[0];
        assert!((q.angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-3);
        let clip = f.to_clip_raw();
        assert_eq!(clip.meta.skeleton, "mvnx-partial");
        assert!((clip.frames[1].t_s - 0.01).abs() < 1e-12);
    }

    #[test]
    fn wrong_counts_and_bad_numbers_are_typed() {
        let bad = TINY.replace("<position>0.1 0 1 0.1 0 1.1", "<position>0.1 0 1 0.1 0");
        match parse_bytes(bad.as_bytes(), "bad") {
            Err(MvnxError::Parse {
                kind:
                    MvnxErrorKind::WrongValueCount {
                        expected: 6,
                        found: 5,
                        ..
                    },
                line,
                ..
            }) => assert_eq!(line, 9),
            other => panic!("{other:?}"),
        }
        let bad = TINY.replace("0.7071 0 0 0.7071", "0.7071 0 x 0.7071");
        assert!(matches!(
            parse_bytes(bad.as_bytes(), "bad"),
            Err(MvnxError::Parse {
                kind: MvnxErrorKind::BadNumber { .. },
                ..
            })
        ));
        let bad = TINY.replace("0.7071 0 0 0.7071", "0 0 0 0");
        assert!(matches!(
            parse_bytes(bad.as_bytes(), "bad"),
            Err(MvnxError::Parse {
                kind: MvnxErrorKind::BadQuaternion { segment: 0, .. },
                ..
            })
        ));
        let bad = TINY.replace("frameRate=\"100\"", "");
        assert!(matches!(
            parse_bytes(bad.as_bytes(), "bad"),
            Err(MvnxError::Parse {
                kind: MvnxErrorKind::MissingFrameRate,
                ..
            })
        ));
        let cut = &TINY[..TINY.len() / 2];
        assert!(matches!(
            parse_bytes(cut.as_bytes(), "cut"),
            Err(MvnxError::Parse { .. })
        ));
        assert!(matches!(
            parse_bytes(b"<bvh/>", "x"),
            Err(MvnxError::Parse {
                kind: MvnxErrorKind::NotMvnx { .. },
                ..
            })
        ));
    }

    #[test]
    fn missing_file_is_io_error() {
        assert!(matches!(
            read_file("/nonexistent/x.mvnx"),
            Err(MvnxError::Io { .. })
        ));
    }

    #[test]
    fn v4_sample_test_mocap() {
        let f = read_file(data_file("test_mocap.mvnx")).unwrap();
        assert_eq!(f.version, 4);
        assert_eq!(f.mvn_version.as_deref(), Some("2019.0.0"));
        assert_eq!(f.frame_rate_hz, 60.0);
        assert_eq!(f.configuration.as_deref(), Some("UpperBody"));
        assert_eq!(f.segments.len(), 23);
        for (i, s) in f.segments.iter().enumerate() {
            let canon = Segment::from_index(i).unwrap();
            assert_eq!(s.label, canon.name());
            assert_eq!(s.id, canon.mvn_id());
        }
        assert_eq!(f.frames.len(), 112);
        let kinds: Vec<_> = f.calibration.iter().map(|c| c.kind.clone()).collect();
        assert_eq!(
            kinds,
            vec![
                MvnxFrameKind::Identity,
                MvnxFrameKind::TPose,
                MvnxFrameKind::TPoseIsb
            ]
        );
        assert_eq!(f.foot_contact_labels, FOOT_CONTACT_LABELS.to_vec());
        assert!(f
            .frames
            .iter()
            .all(|fr| fr.foot_contacts.as_ref().map(Vec::len) == Some(4)));
        assert_eq!(f.frames[0].index, Some(0));
        assert_eq!(f.frames[1].time_ms, Some(17.0));
        assert_eq!(f.frames[111].index, Some(111));
        assert_eq!(f.foot_points_source(), FootPointsSource::SolePoints);
        // Pelvis of the first frame as written in the file.
        let p = f.frames[0].positions_m[0];
        assert!((p - Vec3::new(0.0, 0.0, -0.000657)).norm() < 1e-9, "{p}");
        let q = f.frames[0].orientations[0];
        assert!((q.w - 0.988107).abs() < 1e-6 && (q.i - 0.008481).abs() < 1e-6);

        let clip = load(data_file("test_mocap.mvnx")).unwrap();
        assert_eq!(clip.frames.len(), 112);
        assert_eq!(clip.rate_hz, 60.0);
        assert_eq!(clip.meta.format, "mvnx");
        assert_eq!(clip.present_segments().len(), 23);
        assert!((clip.duration_s() - 111.0 / 60.0).abs() < 1e-9);
        let c = clip.contacts.as_ref().unwrap();
        assert_eq!(c.len(), 112);
        // Upper-body recording: the pelvis is at the origin and the feet ~0.85 m below;
        // the ground normalisation lifts the clip to put the feet on z = 0.
        assert!(
            clip.meta.ground_offset_m > 0.8,
            "{}",
            clip.meta.ground_offset_m
        );
        let low = clip.frames[0].lowest_foot_height_m().unwrap();
        assert!(low.abs() < 0.02, "{low}");
        let pelvis_z = clip.frames[0].position(Segment::Pelvis).unwrap().z;
        assert!((0.8..1.1).contains(&pelvis_z), "{pelvis_z}");
    }

    #[test]
    fn v3_sample_meri() {
        let f = read_file(data_file("Meri-020.mvnx")).unwrap();
        assert_eq!(f.version, 3);
        assert_eq!(f.mvn_version.as_deref(), Some("4.2.4"));
        assert_eq!(f.frame_rate_hz, 240.0);
        assert_eq!(f.comment.as_deref(), Some("Bowing arm"));
        assert_eq!(f.segments.len(), 23);
        assert_eq!(f.frames.len(), 4);
        let kinds: Vec<_> = f.calibration.iter().map(|c| c.kind.clone()).collect();
        assert_eq!(kinds, vec![MvnxFrameKind::NPose, MvnxFrameKind::TPose]);
        assert!(f.frames.iter().all(|fr| fr.foot_contacts.is_none()));
        assert_eq!(f.frames[3].time_ms, Some(12.0));
        assert_eq!(f.frames[0].wall_clock_ms, Some(1478188786272.0));
        // In the calibration poses the MVN sole points lie on the ground.
        for cal in &f.calibration {
            let hf = f.human_frame(cal, 0.0);
            for side in Side::BOTH {
                let fp = hf.foot(side).unwrap();
                assert!(fp.heel_in_world.z.abs() < 0.02, "{:?}", fp);
                assert!(fp.toe_in_world.z.abs() < 0.02, "{:?}", fp);
                let len = (fp.toe_in_world - fp.heel_in_world).norm();
                assert!((0.18..0.30).contains(&len), "foot length {len}");
            }
        }
        let clip = f.to_clip();
        assert_eq!(clip.frames.len(), 4);
        assert!(clip.contacts.is_none());
        assert_eq!(clip.rate_hz, 240.0);
        assert_eq!(clip.present_segments().len(), 23);
        // Standing subject: ground offset small, head ~1.5-1.9 m up.
        assert!(clip.meta.ground_offset_m.abs() < 0.05);
        let head = clip.frames[0].position(Segment::Head).unwrap().z;
        assert!((1.3..2.0).contains(&head), "{head}");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
        /// Edits and truncation of the real v3 file.
        #[test]
        fn mutated_real_file_gives_typed_results(
            edits in proptest::collection::vec((0usize..63_402, any::<u8>()), 1..6),
            cut in proptest::option::of(0usize..63_402),
        ) {
            let mut d = std::fs::read(data_file("Meri-020.mvnx")).unwrap();
            for (i, b) in edits {
                if let Some(x) = d.get_mut(i) { *x = b; }
            }
            if let Some(c) = cut { d.truncate(c); }
            match parse_bytes(&d, "Meri-020.mvnx") {
                Ok(f) => prop_assert_eq!(f.to_clip().frames.len(), f.frames.len()),
                Err(MvnxError::Parse { line, offset, .. }) => {
                    prop_assert!(line >= 1 && offset <= d.len() as u64);
                }
                Err(MvnxError::Io { .. }) => prop_assert!(false, "io error from memory"),
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn arbitrary_bytes_never_panic(data in proptest::collection::vec(any::<u8>(), 0..600)) {
            let _ = parse_bytes(&data, "arb");
        }

        #[test]
        fn mutated_documents_give_typed_results(
            pos in 0usize..TINY.len(),
            len in 0usize..20,
            byte in any::<u8>(),
            mode in 0u8..3,
        ) {
            let mut doc = TINY.as_bytes().to_vec();
            let end = (pos + len).min(doc.len());
            match mode {
                0 => { doc.drain(pos..end); }
                1 => { for b in &mut doc[pos..end] { *b = byte; } }
                _ => { doc.insert(pos, byte); }
            }
            match parse_bytes(&doc, "mut") {
                Ok(f) => {
                    prop_assert!(!f.frames.is_empty());
                    prop_assert!(f.frames.iter().all(|fr| fr.positions_m.len() == f.segments.len()));
                    let clip = f.to_clip();
                    prop_assert_eq!(clip.frames.len(), f.frames.len());
                }
                Err(MvnxError::Parse { line, .. }) => prop_assert!(line >= 1),
                Err(MvnxError::Io { .. }) => {}
            }
        }
    }
}
