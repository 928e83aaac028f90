//! C3D reader (biomechanics markers and analog force-plate channels), written from the
//! C3D User Guide (c3d.org); no third-party C3D crate.
//!
//! Supported: the 512-byte header block; the parameter section (groups and parameters of
//! type char, byte, int16 and float, any number of dimensions); 3D point data stored as
//! scaled 16-bit integers (`POINT:SCALE > 0`) or floats (`POINT:SCALE < 0`); analog data
//! (signed or `ANALOG:FORMAT = UNSIGNED` integers, or floats) converted with
//! `(raw - ANALOG:OFFSET) * ANALOG:SCALE * ANALOG:GEN_SCALE`; processor types Intel
//! (little-endian IEEE), DEC (little-endian words, VAX-F floats) and MIPS (big-endian IEEE);
//! `POINT:LABELS`, `LABELS2`, ... for more than 255 points; the `FORCE_PLATFORM` group
//! (`USED`, `TYPE`, `CORNERS`, `ORIGIN`, `CHANNEL`, `CAL_MATRIX`).
//!
//! Conventions: [`C3dFile`] keeps the data as in the file: point coordinates in
//! `POINT:UNITS` (see [`C3dFile::point_unit`]) in the laboratory frame, analog values in
//! `ANALOG:UNITS`. A point is `None` when its residual word is negative (the C3D
//! "invalid" mark) or when all three coordinates are exactly zero (how several writers
//! mark gaps). Frame `k` of the clip is at `k / POINT:RATE` seconds; analog sample `j` at
//! `j / ANALOG:RATE` seconds, the first sample of a frame coinciding with the frame.
//!
//! Errors name the file and the byte offset ([`C3dError`]).

use crate::mocap::markers::{self, MarkerSet, MarkersError};
use crate::mocap::skeleton::{HumanClip, LengthUnit};
use crate::spatial::Vec3;
use std::path::Path;

/// Size of a C3D block in bytes.
pub const BLOCK_BYTES: usize = 512;

/// What went wrong at a place in a C3D file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum C3dErrorKind {
    #[error("file too short: {needed} bytes needed, {len} present")]
    TooShort { needed: u64, len: u64 },
    #[error("header key byte is {found:#04x}, 0x50 expected")]
    BadHeaderKey { found: u8 },
    #[error("parameter section starts at block {block}, which is not after the header")]
    BadParameterStart { block: u8 },
    #[error("unknown processor type code {code} (84 Intel, 85 DEC, 86 MIPS expected)")]
    UnknownProcessor { code: u8 },
    #[error("bad parameter record: {reason}")]
    BadParameterRecord { reason: &'static str },
    #[error("parameter {group}:{name} has the unknown data type {code}")]
    BadParameterType {
        group: String,
        name: String,
        code: i8,
    },
    #[error("parameter {group}:{name} is missing")]
    MissingParameter {
        group: &'static str,
        name: &'static str,
    },
    #[error("parameter {group}:{name} is invalid: {reason}")]
    BadParameterValue {
        group: &'static str,
        name: &'static str,
        reason: String,
    },
    #[error("{what} is invalid: {reason}")]
    BadHeader { what: &'static str, reason: String },
    #[error("data section truncated: {needed} bytes needed, {len} present")]
    DataTruncated { needed: u64, len: u64 },
}

/// Error of the C3D reader.
#[derive(Debug, thiserror::Error)]
pub enum C3dError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} (byte {offset}): {kind}")]
    Format {
        path: String,
        /// Byte offset of the offending place.
        offset: u64,
        kind: C3dErrorKind,
    },
    #[error("{path}: {source}")]
    Markers {
        path: String,
        #[source]
        source: MarkersError,
    },
}

/// Processor type of the file (number representation).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Processor {
    /// Little-endian integers, IEEE floats.
    Intel,
    /// Little-endian integers, VAX-F floats.
    Dec,
    /// Big-endian integers and IEEE floats.
    Mips,
}

impl Processor {
    fn i16_at(self, b: [u8; 2]) -> i16 {
        match self {
            Processor::Mips => i16::from_be_bytes(b),
            _ => i16::from_le_bytes(b),
        }
    }

    fn f32_at(self, b: [u8; 4]) -> f32 {
        match self {
            Processor::Intel => f32::from_le_bytes(b),
            Processor::Mips => f32::from_be_bytes(b),
            // VAX-F: 16-bit words swapped relative to IEEE little-endian, exponent bias
            // 128 with the hidden bit at 0.5, hence the division by 4.
            Processor::Dec => f32::from_le_bytes([b[2], b[3], b[0], b[1]]) / 4.0,
        }
    }
}

/// Value of a parameter.
#[derive(Clone, Debug, PartialEq)]
pub enum ParamValue {
    /// Character data: strings along the first dimension, trailing blanks removed.
    Char(Vec<String>),
    Byte(Vec<i8>),
    Int(Vec<i16>),
    Float(Vec<f32>),
}

/// One parameter of the parameter section.
#[derive(Clone, Debug, PartialEq)]
pub struct Parameter {
    /// Group name (upper case as stored).
    pub group: String,
    pub name: String,
    /// Dimensions (first varies fastest); empty for a scalar.
    pub dims: Vec<usize>,
    pub value: ParamValue,
    pub description: String,
}

impl Parameter {
    /// Values as f64 (numeric parameters; char parameters give none).
    pub fn numbers(&self) -> Vec<f64> {
        match &self.value {
            ParamValue::Char(_) => Vec::new(),
            ParamValue::Byte(v) => v.iter().map(|&x| f64::from(x)).collect(),
            ParamValue::Int(v) => v.iter().map(|&x| f64::from(x)).collect(),
            ParamValue::Float(v) => v.iter().map(|&x| f64::from(x)).collect(),
        }
    }

    /// Strings of a char parameter.
    pub fn strings(&self) -> &[String] {
        match &self.value {
            ParamValue::Char(v) => v,
            _ => &[],
        }
    }
}

/// The header block, as stored.
#[derive(Clone, Debug, PartialEq)]
pub struct C3dHeader {
    pub parameter_block: u8,
    pub point_count: u16,
    /// Analog values per 3D frame (channels x samples per frame).
    pub analog_values_per_frame: u16,
    pub first_frame: u16,
    pub last_frame: u16,
    pub scale: f32,
    pub data_start_block: u16,
    pub analog_samples_per_frame: u16,
    pub frame_rate_hz: f32,
}

/// A force platform as described by the `FORCE_PLATFORM` group.
#[derive(Clone, Debug, PartialEq)]
pub struct ForcePlatformParams {
    /// `FORCE_PLATFORM:TYPE` (1, 2, 3, 4 supported by [`C3dFile::platform_force`]).
    pub plate_type: i16,
    /// Corners in the lab frame, `POINT:UNITS`; corner 1 in the plate's +x +y quadrant,
    /// then -x +y, -x -y, +x -y.
    pub corners: [Vec3; 4],
    /// `FORCE_PLATFORM:ORIGIN`: plate surface centre to transducer origin, plate frame.
    pub origin: Vec3,
    /// Analog channel indices (0-based) of the plate's signals.
    pub channels: Vec<usize>,
    /// `CAL_MATRIX` (row-major, type 4 only).
    pub cal_matrix: Option<Vec<f64>>,
}

/// A parsed C3D file (raw data).
#[derive(Clone, Debug, PartialEq)]
pub struct C3dFile {
    pub source: String,
    pub processor: Processor,
    pub header: C3dHeader,
    pub parameters: Vec<Parameter>,
    /// `POINT:LABELS` (+ `LABELS2`...), one per stored point.
    pub point_labels: Vec<String>,
    /// `POINT:RATE` (header rate when absent), Hz.
    pub point_rate_hz: f64,
    /// `POINT:UNITS` as written (`mm` when absent).
    pub point_units: String,
    /// Points, frame-major: `points[frame][point]`, in `POINT:UNITS`, lab frame.
    pub points: Vec<Vec<Option<Vec3>>>,
    /// `ANALOG:LABELS`, one per channel.
    pub analog_labels: Vec<String>,
    /// `ANALOG:UNITS`, one per channel (empty strings when absent).
    pub analog_units: Vec<String>,
    /// Analog rate, Hz (`ANALOG:RATE`, or point rate x samples per frame).
    pub analog_rate_hz: f64,
    /// Analog samples, channel-major: `analog[channel][sample]`, scaled to real units.
    pub analog: Vec<Vec<f64>>,
    pub force_platforms: Vec<ForcePlatformParams>,
}

/// Reads a C3D file and converts its markers to a [`HumanClip`] (pelvis and feet, see
/// [`markers::clip_from_markers`]).
pub fn load_clip(path: impl AsRef<Path>) -> Result<HumanClip, C3dError> {
    let file = read_file(path.as_ref())?;
    let set = file.marker_set();
    markers::clip_from_markers(&set, &markers::MarkerClipOptions::default())
        .map(|m| m.clip)
        .map_err(|source| C3dError::Markers {
            path: file.source.clone(),
            source,
        })
}

/// Reads a C3D file (raw data).
pub fn read_file(path: impl AsRef<Path>) -> Result<C3dFile, C3dError> {
    let path = path.as_ref();
    let name = path.display().to_string();
    let data = std::fs::read(path).map_err(|source| C3dError::Io {
        path: name.clone(),
        source,
    })?;
    parse_bytes(&data, &name)
}

/// Parses a C3D file from memory; `source` names it in errors.
pub fn parse_bytes(data: &[u8], source: &str) -> Result<C3dFile, C3dError> {
    parse_inner(data, source).map_err(|(offset, kind)| C3dError::Format {
        path: source.to_string(),
        offset,
        kind,
    })
}

type Res<T> = Result<T, (u64, C3dErrorKind)>;

fn need(data: &[u8], start: usize, len: usize) -> Res<&[u8]> {
    let end = start.checked_add(len).ok_or((
        start as u64,
        C3dErrorKind::TooShort {
            needed: u64::MAX,
            len: data.len() as u64,
        },
    ))?;
    data.get(start..end).ok_or((
        start as u64,
        C3dErrorKind::TooShort {
            needed: end as u64,
            len: data.len() as u64,
        },
    ))
}

fn read_i16(data: &[u8], at: usize, p: Processor) -> Res<i16> {
    let b = need(data, at, 2)?;
    Ok(p.i16_at([b[0], b[1]]))
}

fn read_u16(data: &[u8], at: usize, p: Processor) -> Res<u16> {
    Ok(read_i16(data, at, p)? as u16)
}

fn read_f32(data: &[u8], at: usize, p: Processor) -> Res<f32> {
    let b = need(data, at, 4)?;
    Ok(p.f32_at([b[0], b[1], b[2], b[3]]))
}

fn trim_c3d(s: &[u8]) -> String {
    String::from_utf8_lossy(s)
        .trim_end_matches(['\0', ' '])
        .to_string()
}

fn parse_parameters(data: &[u8], start: usize, p: Processor) -> Res<Vec<Parameter>> {
    let mut groups: Vec<(u8, String)> = Vec::new();
    let mut raw: Vec<(u8, Parameter)> = Vec::new();
    let mut pos = start + 4;
    // Every record moves forward by at least its header, so this bounds the loop.
    for _ in 0..200_000 {
        let Some(&nchars) = data.get(pos) else {
            // The section may end exactly at the end of the file.
            break;
        };
        let nchars = nchars as i8;
        if nchars == 0 {
            break;
        }
        let id = need(data, pos + 1, 1)?[0] as i8;
        let len = usize::from(nchars.unsigned_abs());
        let name = trim_c3d(need(data, pos + 2, len)?);
        let off_pos = pos + 2 + len;
        let next = read_i16(data, off_pos, p)?;
        if id < 0 {
            // Group: its description follows; only the name is kept.
            groups.push((id.unsigned_abs(), name));
        } else if id > 0 {
            let code = need(data, off_pos + 2, 1)?[0] as i8;
            let ndims = usize::from(need(data, off_pos + 3, 1)?[0]);
            let dims: Vec<usize> = need(data, off_pos + 4, ndims)?
                .iter()
                .map(|&d| usize::from(d))
                .collect();
            let too_big = (
                pos as u64,
                C3dErrorKind::BadParameterRecord {
                    reason: "dimensions overflow",
                },
            );
            let count = dims
                .iter()
                .try_fold(1usize, |a, &d| a.checked_mul(d))
                .ok_or(too_big.clone())?;
            let vstart = off_pos + 4 + ndims;
            let elem = usize::from(code.unsigned_abs());
            if !matches!(code, -1 | 1 | 2 | 4) {
                return Err((
                    pos as u64,
                    C3dErrorKind::BadParameterType {
                        group: format!("#{id}"),
                        name,
                        code,
                    },
                ));
            }
            let nbytes = elem.checked_mul(count).ok_or(too_big)?;
            let bytes = need(data, vstart, nbytes)?;
            let value = match code {
                -1 => {
                    let width = dims.first().copied().unwrap_or(1).max(1);
                    if dims.is_empty() {
                        ParamValue::Char(vec![trim_c3d(bytes)])
                    } else {
                        ParamValue::Char(bytes.chunks(width).map(trim_c3d).collect())
                    }
                }
                1 => ParamValue::Byte(bytes.iter().map(|&b| b as i8).collect()),
                2 => ParamValue::Int(
                    bytes
                        .chunks_exact(2)
                        .map(|c| p.i16_at([c[0], c[1]]))
                        .collect(),
                ),
                _ => ParamValue::Float(
                    bytes
                        .chunks_exact(4)
                        .map(|c| p.f32_at([c[0], c[1], c[2], c[3]]))
                        .collect(),
                ),
            };
            let dpos = vstart + nbytes;
            let description = match data.get(dpos) {
                Some(&dl) => data
                    .get(dpos + 1..dpos + 1 + usize::from(dl))
                    .map(trim_c3d)
                    .unwrap_or_default(),
                None => String::new(),
            };
            raw.push((
                id.unsigned_abs(),
                Parameter {
                    group: String::new(),
                    name,
                    dims,
                    value,
                    description,
                },
            ));
        } else {
            return Err((
                pos as u64,
                C3dErrorKind::BadParameterRecord {
                    reason: "group id 0",
                },
            ));
        }
        if next == 0 {
            break;
        }
        if next < 0 {
            return Err((
                off_pos as u64,
                C3dErrorKind::BadParameterRecord {
                    reason: "negative offset to the next record",
                },
            ));
        }
        pos = off_pos + next as u16 as usize;
    }
    Ok(raw
        .into_iter()
        .map(|(id, mut prm)| {
            prm.group = groups
                .iter()
                .find(|g| g.0 == id)
                .map(|g| g.1.clone())
                .unwrap_or_else(|| format!("#{id}"));
            prm
        })
        .collect())
}

/// Parameter lookup by group and name (case-insensitive).
fn find<'a>(params: &'a [Parameter], group: &str, name: &str) -> Option<&'a Parameter> {
    params
        .iter()
        .find(|p| p.group.eq_ignore_ascii_case(group) && p.name.eq_ignore_ascii_case(name))
}

fn labels(params: &[Parameter], group: &str, base: &str) -> Vec<String> {
    let mut out: Vec<String> = find(params, group, base)
        .map(|p| p.strings().to_vec())
        .unwrap_or_default();
    for k in 2..100 {
        match find(params, group, &format!("{base}{k}")) {
            Some(p) => out.extend(p.strings().iter().cloned()),
            None => break,
        }
    }
    out
}

fn first_number(params: &[Parameter], group: &str, name: &str) -> Option<f64> {
    find(params, group, name).and_then(|p| p.numbers().first().copied())
}

fn parse_inner(data: &[u8], source: &str) -> Res<C3dFile> {
    let (header, processor, pstart) = read_header(data)?;
    let p = processor;
    let parameters = parse_parameters(data, pstart, p)?;
    let prm = &parameters;
    let pl = PointLayout::of(prm, &header, pstart)?;
    let al = AnalogLayout::of(prm, &header, pl.rate_hz)?;
    let (points, analog) = read_frames(data, p, &pl, &al)?;
    let mut point_labels = labels(prm, "POINT", "LABELS");
    point_labels.resize(pl.count, String::new());
    for (i, l) in point_labels.iter_mut().enumerate() {
        if l.is_empty() {
            *l = format!("POINT{}", i + 1);
        }
    }
    let mut analog_labels = labels(prm, "ANALOG", "LABELS");
    analog_labels.resize(al.channels, String::new());
    let mut analog_units = labels(prm, "ANALOG", "UNITS");
    analog_units.resize(al.channels, String::new());
    let point_units = find(prm, "POINT", "UNITS")
        .and_then(|u| u.strings().first().cloned())
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "mm".to_string());

    let force_platforms = parse_platforms(prm, al.channels).map_err(|(n, r)| {
        (
            pstart as u64,
            C3dErrorKind::BadParameterValue {
                group: "FORCE_PLATFORM",
                name: n,
                reason: r,
            },
        )
    })?;

    Ok(C3dFile {
        source: source.to_string(),
        processor,
        header,
        parameters,
        point_labels,
        point_rate_hz: pl.rate_hz,
        point_units,
        points,
        analog_labels,
        analog_units,
        analog_rate_hz: al.rate_hz,
        analog,
        force_platforms,
    })
}

/// The header block and the processor type of the parameter section; returns the header,
/// the processor and the parameter section's byte offset.
fn read_header(data: &[u8]) -> Res<(C3dHeader, Processor, usize)> {
    let head = need(data, 0, BLOCK_BYTES)?;
    let (pblock, key) = match head {
        [a, b, ..] => (*a, *b),
        _ => (0, 0),
    };
    if key != 0x50 {
        return Err((1, C3dErrorKind::BadHeaderKey { found: key }));
    }
    if pblock < 2 {
        return Err((0, C3dErrorKind::BadParameterStart { block: pblock }));
    }
    let pstart = (usize::from(pblock) - 1) * BLOCK_BYTES;
    let phead = need(data, pstart, 4)?;
    let processor = match phead[3] {
        84 => Processor::Intel,
        85 => Processor::Dec,
        86 => Processor::Mips,
        code => return Err((pstart as u64 + 3, C3dErrorKind::UnknownProcessor { code })),
    };
    let p = processor;
    let header = C3dHeader {
        parameter_block: pblock,
        point_count: read_u16(data, 2, p)?,
        analog_values_per_frame: read_u16(data, 4, p)?,
        first_frame: read_u16(data, 6, p)?,
        last_frame: read_u16(data, 8, p)?,
        scale: read_f32(data, 12, p)?,
        data_start_block: read_u16(data, 16, p)?,
        analog_samples_per_frame: read_u16(data, 18, p)?,
        frame_rate_hz: read_f32(data, 20, p)?,
    };
    Ok((header, processor, pstart))
}

/// A parameter with a bad value, located at the parameter section.
fn bad_parameter(
    pstart: usize,
    group: &'static str,
    name: &'static str,
    reason: String,
) -> (u64, C3dErrorKind) {
    (
        pstart as u64,
        C3dErrorKind::BadParameterValue {
            group,
            name,
            reason,
        },
    )
}

/// Where the 3D points lie in the data section, and how they are stored.
struct PointLayout {
    count: usize,
    /// Integer data: the scale factor (negative: floats).
    scale: f64,
    is_float: bool,
    /// Bytes per stored value.
    word: usize,
    rate_hz: f64,
    frames: usize,
    /// First block of the data section (1-based).
    data_start: u16,
}

impl PointLayout {
    fn of(prm: &[Parameter], header: &C3dHeader, pstart: usize) -> Res<Self> {
        let point_count = match first_number(prm, "POINT", "USED") {
            Some(n) => usize::from(n as i16 as u16),
            None => usize::from(header.point_count),
        };
        let scale = first_number(prm, "POINT", "SCALE").unwrap_or(f64::from(header.scale));
        if !scale.is_finite() || scale == 0.0 {
            return Err(bad_parameter(pstart, "POINT", "SCALE", format!("{scale}")));
        }
        let is_float = scale < 0.0;
        let word = if is_float { 4 } else { 2 };
        let point_rate_hz =
            first_number(prm, "POINT", "RATE").unwrap_or(f64::from(header.frame_rate_hz));
        if !(point_rate_hz.is_finite() && point_rate_hz > 0.0) {
            return Err(bad_parameter(
                pstart,
                "POINT",
                "RATE",
                format!("{point_rate_hz}"),
            ));
        }
        let mut frames = if header.last_frame >= header.first_frame {
            usize::from(header.last_frame - header.first_frame) + 1
        } else {
            0
        };
        if let Some(n) = first_number(prm, "POINT", "FRAMES") {
            let n = usize::from(n as i16 as u16);
            // The header frame numbers are 16-bit; POINT:FRAMES (read unsigned) tells the
            // real count when they overflow.
            if n > frames {
                frames = n;
            }
        }
        let data_start = match first_number(prm, "POINT", "DATA_START") {
            Some(b) if b >= 1.0 => b as i16 as u16,
            _ => header.data_start_block,
        };
        if data_start < 2 {
            return Err((
                16,
                C3dErrorKind::BadHeader {
                    what: "data start block",
                    reason: format!("{data_start}"),
                },
            ));
        }

        Ok(PointLayout {
            count: point_count,
            scale,
            is_float,
            word,
            rate_hz: point_rate_hz,
            frames,
            data_start,
        })
    }
}

/// The analog channels' layout in the data section and their calibration.
struct AnalogLayout {
    samples_per_frame: usize,
    /// Analog values per point frame (channels × samples).
    values: usize,
    channels: usize,
    rate_hz: f64,
    unsigned: bool,
    scale: Vec<f64>,
    offset: Vec<f64>,
    gen_scale: f64,
}

impl AnalogLayout {
    fn of(prm: &[Parameter], header: &C3dHeader, point_rate_hz: f64) -> Res<Self> {
        let samples_per_frame = usize::from(header.analog_samples_per_frame);
        let analog_values = usize::from(header.analog_values_per_frame);
        let channels = analog_values.checked_div(samples_per_frame).unwrap_or(0);
        if samples_per_frame > 0 && channels * samples_per_frame != analog_values {
            return Err((
                4,
                C3dErrorKind::BadHeader {
                    what: "analog values per frame",
                    reason: format!(
                    "{analog_values} is not a multiple of {samples_per_frame} samples per frame"
                ),
                },
            ));
        }
        let analog_rate_hz = match first_number(prm, "ANALOG", "RATE") {
            Some(r) if r.is_finite() && r > 0.0 => r,
            _ => point_rate_hz * samples_per_frame as f64,
        };
        let unsigned = find(prm, "ANALOG", "FORMAT")
            .and_then(|f| f.strings().first().cloned())
            .map(|s| s.trim().eq_ignore_ascii_case("UNSIGNED"))
            .unwrap_or(false);
        let per_channel = |name: &str, default: f64| -> Vec<f64> {
            let v = find(prm, "ANALOG", name)
                .map(Parameter::numbers)
                .unwrap_or_default();
            (0..channels)
                .map(|c| v.get(c).copied().unwrap_or(default))
                .collect()
        };
        let a_scale = per_channel("SCALE", 1.0);
        let mut a_offset = per_channel("OFFSET", 0.0);
        if unsigned {
            for o in &mut a_offset {
                *o = f64::from(*o as i16 as u16);
            }
        }
        let gen_scale = first_number(prm, "ANALOG", "GEN_SCALE").unwrap_or(1.0);

        Ok(AnalogLayout {
            samples_per_frame,
            values: analog_values,
            channels,
            rate_hz: analog_rate_hz,
            unsigned,
            scale: a_scale,
            offset: a_offset,
            gen_scale,
        })
    }
}

/// The points (`None`: invalid, or all zero) and the calibrated analog samples of every
/// frame of the data section.
#[allow(clippy::type_complexity)]
fn read_frames(
    data: &[u8],
    p: Processor,
    pl: &PointLayout,
    al: &AnalogLayout,
) -> Res<(Vec<Vec<Option<Vec3>>>, Vec<Vec<f64>>)> {
    let start = (usize::from(pl.data_start) - 1) * BLOCK_BYTES;
    let frame_words = pl.count * 4 + al.values;
    let frame_bytes = frame_words * pl.word;
    let needed = start as u64 + (pl.frames as u64) * (frame_bytes as u64);
    if needed > data.len() as u64 {
        return Err((
            start as u64,
            C3dErrorKind::DataTruncated {
                needed,
                len: data.len() as u64,
            },
        ));
    }
    let mut points = Vec::with_capacity(pl.frames);
    let mut analog: Vec<Vec<f64>> = (0..al.channels)
        .map(|_| Vec::with_capacity(pl.frames * al.samples_per_frame))
        .collect();
    for k in 0..pl.frames {
        let base = start + k * frame_bytes;
        let mut row = Vec::with_capacity(pl.count);
        for i in 0..pl.count {
            let at = base + i * 4 * pl.word;
            let (xyz, invalid) = if pl.is_float {
                let x = read_f32(data, at, p)?;
                let y = read_f32(data, at + 4, p)?;
                let z = read_f32(data, at + 8, p)?;
                let r = read_f32(data, at + 12, p)?;
                (
                    Vec3::new(f64::from(x), f64::from(y), f64::from(z)),
                    r < 0.0 || !r.is_finite(),
                )
            } else {
                let x = read_i16(data, at, p)?;
                let y = read_i16(data, at + 2, p)?;
                let z = read_i16(data, at + 4, p)?;
                let r = read_i16(data, at + 6, p)?;
                (
                    Vec3::new(f64::from(x), f64::from(y), f64::from(z)) * pl.scale,
                    r < 0,
                )
            };
            let zero = xyz.x == 0.0 && xyz.y == 0.0 && xyz.z == 0.0;
            let finite = xyz.iter().all(|v| v.is_finite());
            row.push(if invalid || zero || !finite {
                None
            } else {
                Some(xyz)
            });
        }
        points.push(row);
        let abase = base + pl.count * 4 * pl.word;
        for s in 0..al.samples_per_frame {
            let cal = analog.iter_mut().zip(al.offset.iter().zip(&al.scale));
            for (c, (chan, (offset, scale))) in cal.enumerate() {
                let at = abase + (s * al.channels + c) * pl.word;
                let raw = if pl.is_float {
                    f64::from(read_f32(data, at, p)?)
                } else if al.unsigned {
                    f64::from(read_u16(data, at, p)?)
                } else {
                    f64::from(read_i16(data, at, p)?)
                };
                chan.push((raw - offset) * scale * al.gen_scale);
            }
        }
    }

    Ok((points, analog))
}

fn parse_platforms(
    prm: &[Parameter],
    channels: usize,
) -> Result<Vec<ForcePlatformParams>, (&'static str, String)> {
    let Some(used) = first_number(prm, "FORCE_PLATFORM", "USED") else {
        return Ok(Vec::new());
    };
    if !(0.0..=64.0).contains(&used) {
        return Err(("USED", format!("{used}")));
    }
    let used = used as usize;
    let types = find(prm, "FORCE_PLATFORM", "TYPE")
        .map(Parameter::numbers)
        .unwrap_or_default();
    let corners = find(prm, "FORCE_PLATFORM", "CORNERS")
        .map(Parameter::numbers)
        .unwrap_or_default();
    let origins = find(prm, "FORCE_PLATFORM", "ORIGIN")
        .map(Parameter::numbers)
        .unwrap_or_default();
    let chan_p = find(prm, "FORCE_PLATFORM", "CHANNEL");
    let chan = chan_p.map(Parameter::numbers).unwrap_or_default();
    let chan_rows = chan_p
        .and_then(|c| c.dims.first().copied())
        .unwrap_or(6)
        .max(1);
    let cal = find(prm, "FORCE_PLATFORM", "CAL_MATRIX");
    let mut out = Vec::with_capacity(used);
    for k in 0..used {
        let plate_type = types.get(k).copied().unwrap_or(2.0) as i16;
        let c = |i: usize| corners.get(k * 12 + i).copied();
        let mut cs = [Vec3::zeros(); 4];
        for (j, corner) in cs.iter_mut().enumerate() {
            match (c(3 * j), c(3 * j + 1), c(3 * j + 2)) {
                (Some(x), Some(y), Some(z)) => *corner = Vec3::new(x, y, z),
                _ => return Err(("CORNERS", format!("plate {} lacks corner {}", k + 1, j + 1))),
            }
        }
        let origin = Vec3::new(
            origins.get(k * 3).copied().unwrap_or(0.0),
            origins.get(k * 3 + 1).copied().unwrap_or(0.0),
            origins.get(k * 3 + 2).copied().unwrap_or(0.0),
        );
        let n_sig = match plate_type {
            3 => 8,
            _ => 6,
        };
        let mut chs = Vec::with_capacity(n_sig);
        for j in 0..n_sig {
            let Some(&v) = chan.get(k * chan_rows + j) else {
                return Err(("CHANNEL", format!("plate {} lacks signal {}", k + 1, j + 1)));
            };
            if !(v >= 1.0 && v.is_finite()) || v as usize > channels {
                return Err((
                    "CHANNEL",
                    format!(
                        "plate {} signal {} uses channel {v} of {channels}",
                        k + 1,
                        j + 1
                    ),
                ));
            }
            chs.push(v as usize - 1);
        }
        let cal_matrix = match (plate_type, cal) {
            (4, Some(m)) => {
                let v = m.numbers();
                let rows = m.dims.first().copied().unwrap_or(6);
                let cols = m.dims.get(1).copied().unwrap_or(6);
                let per = rows * cols;
                let Some(slice) = v.get(k * per..(k + 1) * per) else {
                    return Err(("CAL_MATRIX", format!("plate {} has no matrix", k + 1)));
                };
                if rows != 6 || cols != 6 {
                    return Err(("CAL_MATRIX", format!("{rows}x{cols}, 6x6 expected")));
                }
                // Stored column-major (first dimension fastest): transpose to row-major.
                let mut rm = vec![0.0; 36];
                for r in 0..6 {
                    for cidx in 0..6 {
                        rm[r * 6 + cidx] = slice[cidx * 6 + r];
                    }
                }
                Some(rm)
            }
            (4, None) => return Err(("CAL_MATRIX", "type 4 plate without it".into())),
            _ => None,
        };
        out.push(ForcePlatformParams {
            plate_type,
            corners: cs,
            origin,
            channels: chs,
            cal_matrix,
        });
    }
    Ok(out)
}

impl C3dFile {
    /// A parameter by group and name (case-insensitive).
    pub fn parameter(&self, group: &str, name: &str) -> Option<&Parameter> {
        find(&self.parameters, group, name)
    }

    /// Length unit of the point data (`POINT:UNITS`).
    pub fn point_unit(&self) -> LengthUnit {
        match self.point_units.to_ascii_lowercase().as_str() {
            "m" => LengthUnit::Metres,
            "cm" => LengthUnit::Centimetres,
            "in" | "inch" | "inches" => LengthUnit::Inches,
            _ => LengthUnit::Millimetres,
        }
    }

    /// Number of 3D frames.
    pub fn frame_count(&self) -> usize {
        self.points.len()
    }

    /// Index of a point label (exact match after trimming, case-insensitive).
    pub fn point_index(&self, label: &str) -> Option<usize> {
        self.point_labels
            .iter()
            .position(|l| l.trim().eq_ignore_ascii_case(label))
    }

    /// Index of an analog channel label (case-insensitive).
    pub fn analog_index(&self, label: &str) -> Option<usize> {
        self.analog_labels
            .iter()
            .position(|l| l.trim().eq_ignore_ascii_case(label))
    }

    /// All points as a marker set in metres (lab frame, axes as in the file).
    pub fn marker_set(&self) -> MarkerSet {
        let k = self.point_unit().to_metres();
        MarkerSet {
            source: self.source.clone(),
            format: "c3d".into(),
            rate_hz: self.point_rate_hz,
            unit: self.point_unit(),
            names: self.point_labels.clone(),
            positions_m: self
                .points
                .iter()
                .map(|row| row.iter().map(|p| p.map(|v| v * k)).collect())
                .collect(),
        }
    }

    /// Force (x, y, z) in the plate frame at analog sample `i`, in the analog units of the
    /// force channels (newtons for the files seen), for plate types 1-4.
    pub fn platform_force(&self, plate: usize, i: usize) -> Option<Vec3> {
        let fp = self.force_platforms.get(plate)?;
        let ch = |j: usize| -> Option<f64> {
            let c = *fp.channels.get(j)?;
            self.analog.get(c)?.get(i).copied()
        };
        match fp.plate_type {
            1 | 2 => Some(Vec3::new(ch(0)?, ch(1)?, ch(2)?)),
            3 => Some(Vec3::new(
                ch(0)? + ch(1)?,
                ch(2)? + ch(3)?,
                ch(4)? + ch(5)? + ch(6)? + ch(7)?,
            )),
            4 => {
                let m = fp.cal_matrix.as_ref()?;
                let raw = [ch(0)?, ch(1)?, ch(2)?, ch(3)?, ch(4)?, ch(5)?];
                let row = |r: usize| -> f64 {
                    (0..6)
                        .map(|c| m.get(r * 6 + c).copied().unwrap_or(0.0) * raw[c])
                        .sum()
                };
                Some(Vec3::new(row(0), row(1), row(2)))
            }
            _ => None,
        }
    }

    /// Number of analog samples per channel.
    pub fn analog_sample_count(&self) -> usize {
        self.analog.first().map(Vec::len).unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    pub(crate) fn data_file(rel: &str) -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/data/gait_forceplate")
            .join(rel)
    }

    /// A small synthetic C3D file (Intel or DEC floats or scaled ints) for unit tests.
    pub(crate) fn synth(processor: Processor, float: bool) -> Vec<u8> {
        let le16 = |v: i16| -> [u8; 2] {
            match processor {
                Processor::Mips => v.to_be_bytes(),
                _ => v.to_le_bytes(),
            }
        };
        let f32b = |v: f32| -> [u8; 4] {
            match processor {
                Processor::Intel => v.to_le_bytes(),
                Processor::Mips => v.to_be_bytes(),
                Processor::Dec => {
                    let b = (v * 4.0).to_le_bytes();
                    [b[2], b[3], b[0], b[1]]
                }
            }
        };
        let npts = 2usize;
        let nch = 2usize;
        let spf = 2usize;
        let frames = 3usize;
        let scale: f32 = if float { -0.1 } else { 0.1 };
        let mut d = vec![0u8; 512 * 3];
        d[0] = 2;
        d[1] = 0x50;
        d[2..4].copy_from_slice(&le16(npts as i16));
        d[4..6].copy_from_slice(&le16((nch * spf) as i16));
        d[6..8].copy_from_slice(&le16(1));
        d[8..10].copy_from_slice(&le16(frames as i16));
        d[12..16].copy_from_slice(&f32b(scale));
        d[16..18].copy_from_slice(&le16(4));
        d[18..20].copy_from_slice(&le16(spf as i16));
        d[20..24].copy_from_slice(&f32b(50.0));
        // Parameter section at block 2.
        let ps = 512;
        d[ps + 1] = 0x50;
        d[ps + 2] = 2;
        d[ps + 3] = match processor {
            Processor::Intel => 84,
            Processor::Dec => 85,
            Processor::Mips => 86,
        };
        let mut rec: Vec<u8> = Vec::new();
        let push_group = |rec: &mut Vec<u8>, id: i8, name: &str| {
            rec.push(name.len() as u8);
            rec.push((-id) as u8);
            rec.extend_from_slice(name.as_bytes());
            rec.extend_from_slice(&le16(3));
            rec.push(0);
        };
        push_group(&mut rec, 1, "POINT");
        push_group(&mut rec, 2, "ANALOG");
        let push_param =
            |rec: &mut Vec<u8>, gid: i8, name: &str, code: i8, dims: &[u8], vals: &[u8]| {
                rec.push(name.len() as u8);
                rec.push(gid as u8);
                rec.extend_from_slice(name.as_bytes());
                let next = 2 + 1 + 1 + dims.len() + vals.len() + 1;
                rec.extend_from_slice(&le16(next as i16));
                rec.push(code as u8);
                rec.push(dims.len() as u8);
                rec.extend_from_slice(dims);
                rec.extend_from_slice(vals);
                rec.push(0);
            };
        push_param(&mut rec, 1, "USED", 2, &[], &le16(npts as i16));
        push_param(&mut rec, 1, "SCALE", 4, &[], &f32b(scale));
        push_param(&mut rec, 1, "RATE", 4, &[], &f32b(50.0));
        push_param(&mut rec, 1, "UNITS", -1, &[2], b"mm");
        push_param(&mut rec, 1, "LABELS", -1, &[4, 2], b"LHEERHEE");
        push_param(&mut rec, 2, "USED", 2, &[], &le16(nch as i16));
        push_param(&mut rec, 2, "RATE", 4, &[], &f32b(100.0));
        let mut sc = Vec::new();
        sc.extend_from_slice(&f32b(2.0));
        sc.extend_from_slice(&f32b(0.5));
        push_param(&mut rec, 2, "SCALE", 4, &[2], &sc);
        let mut of = Vec::new();
        of.extend_from_slice(&le16(10));
        of.extend_from_slice(&le16(0));
        push_param(&mut rec, 2, "OFFSET", 2, &[2], &of);
        push_param(&mut rec, 2, "GEN_SCALE", 4, &[], &f32b(1.0));
        push_param(&mut rec, 2, "LABELS", -1, &[3, 2], b"FZ1EMG");
        rec.push(0);
        rec.push(0);
        d[ps + 4..ps + 4 + rec.len()].copy_from_slice(&rec);
        // Data at block 4.
        let mut data = Vec::new();
        for k in 0..frames {
            for i in 0..npts {
                let v = [100.0 * (i as f32 + 1.0) + k as f32, 20.0, 30.0 + k as f32];
                let invalid = k == 1 && i == 1;
                if float {
                    for c in v {
                        data.extend_from_slice(&f32b(c));
                    }
                    data.extend_from_slice(&f32b(if invalid { -1.0 } else { 0.0 }));
                } else {
                    for c in v {
                        data.extend_from_slice(&le16((c / 0.1).round() as i16));
                    }
                    data.extend_from_slice(&le16(if invalid { -1 } else { 0 }));
                }
            }
            for s in 0..spf {
                for c in 0..nch {
                    let raw = (10 * k + s + c) as i16 + 10;
                    if float {
                        data.extend_from_slice(&f32b(f32::from(raw)));
                    } else {
                        data.extend_from_slice(&le16(raw));
                    }
                }
            }
        }
        d.extend_from_slice(&data);
        d
    }

    #[test]
    fn dec_float_conversion() {
        // 100.0 in the DEC header of Gait.c3d.
        assert_eq!(Processor::Dec.f32_at([0xc8, 0x43, 0, 0]), 100.0);
        assert_eq!(Processor::Dec.f32_at([0, 0, 0, 0]), 0.0);
        assert_eq!(Processor::Intel.f32_at(1.5f32.to_le_bytes()), 1.5);
        assert_eq!(Processor::Mips.f32_at(1.5f32.to_be_bytes()), 1.5);
    }

    #[test]
    fn synthetic_files_in_every_representation() {
        for proc_ in [Processor::Intel, Processor::Dec, Processor::Mips] {
            for float in [false, true] {
                let d = synth(proc_, float);
                let f = parse_bytes(&d, "synth").unwrap();
                assert_eq!(f.processor, proc_);
                assert_eq!(f.point_labels, vec!["LHEE", "RHEE"]);
                assert_eq!(f.frame_count(), 3);
                assert_eq!(f.point_rate_hz, 50.0);
                assert_eq!(f.analog_rate_hz, 100.0);
                assert_eq!(f.analog_labels, vec!["FZ1", "EMG"]);
                let p = f.points[2][0].unwrap();
                assert!((p - Vec3::new(102.0, 20.0, 32.0)).norm() < 1e-3, "{p}");
                assert!(f.points[1][1].is_none());
                assert!(f.points[1][0].is_some());
                // (raw - offset) * scale: frame 1 sample 1 channel 0 raw = 10*1+1+0+10 = 21.
                assert!((f.analog[0][3] - (21.0 - 10.0) * 2.0).abs() < 1e-6);
                assert!((f.analog[1][3] - 22.0 * 0.5).abs() < 1e-6);
                assert_eq!(f.analog_sample_count(), 6);
            }
        }
    }

    #[test]
    fn truncation_and_bad_key_are_typed() {
        let d = synth(Processor::Intel, true);
        let cut = &d[..d.len() - 10];
        assert!(matches!(
            parse_bytes(cut, "cut"),
            Err(C3dError::Format {
                kind: C3dErrorKind::DataTruncated { .. },
                offset: 1536,
                ..
            })
        ));
        let mut bad = d.clone();
        bad[1] = 0;
        assert!(matches!(
            parse_bytes(&bad, "bad"),
            Err(C3dError::Format {
                kind: C3dErrorKind::BadHeaderKey { found: 0 },
                offset: 1,
                ..
            })
        ));
        let mut bad = d.clone();
        bad[512 + 3] = 99;
        assert!(matches!(
            parse_bytes(&bad, "bad"),
            Err(C3dError::Format {
                kind: C3dErrorKind::UnknownProcessor { code: 99 },
                offset: 515,
                ..
            })
        ));
        assert!(matches!(
            parse_bytes(&d[..100], "short"),
            Err(C3dError::Format {
                kind: C3dErrorKind::TooShort { .. },
                ..
            })
        ));
        assert!(matches!(
            read_file("/nonexistent.c3d"),
            Err(C3dError::Io { .. })
        ));
    }

    #[test]
    fn bmclab_gait_c3d() {
        let f = read_file(data_file("bmclab/Gait.c3d")).unwrap();
        assert_eq!(f.processor, Processor::Dec);
        assert_eq!(f.point_labels.len(), 33);
        assert_eq!(f.frame_count(), 487);
        assert_eq!(f.point_rate_hz, 100.0);
        assert_eq!(f.analog_labels.len(), 28);
        assert_eq!(f.analog_rate_hz, 1000.0);
        assert_eq!(f.analog_sample_count(), 4870);
        for l in ["RHEE", "RTOE", "LHEE", "LTOE"] {
            assert!(f.point_index(l).is_some(), "{l} in {:?}", f.point_labels);
        }
        assert_eq!(f.force_platforms.len(), 2);
        assert_eq!(f.force_platforms[0].plate_type, 4);
        assert!(f.force_platforms[0].cal_matrix.is_some());
        let clip = load_clip(data_file("bmclab/Gait.c3d")).unwrap();
        // Markers are seen in frames 133..=326 only.
        assert_eq!(clip.frames.len(), 194);
        assert_eq!(clip.meta.format, "c3d");
        assert_eq!(clip.meta.skeleton, "markers-plug-in-gait");
        assert!(!clip.meta.converted_from_y_up);
        assert!(clip
            .frames
            .iter()
            .all(|f| f.feet.iter().all(Option::is_some)));
    }

    #[test]
    fn biomechzoo_c3d() {
        let f = read_file(data_file("biomechzoo/HC030A05.c3d")).unwrap();
        assert_eq!(f.processor, Processor::Intel);
        assert_eq!(f.point_labels.len(), 290);
        assert_eq!(f.frame_count(), 197);
        assert_eq!(f.point_rate_hz, 100.0);
        assert_eq!(f.analog_labels.len(), 24);
        assert_eq!(f.analog_rate_hz, 1000.0);
        assert_eq!(f.force_platforms.len(), 2);
        // Labels beyond 255 come from POINT:LABELS2.
        assert!(f.point_labels.iter().all(|l| !l.starts_with("POINT")));
        for l in ["RHEE", "RTOE", "LHEE", "LTOE", "LASI", "RASI"] {
            assert!(f.point_index(l).is_some(), "{l}");
        }
        let clip = load_clip(data_file("biomechzoo/HC030A05.c3d")).unwrap();
        assert_eq!(clip.frames.len(), 197);
        // Pelvis from LASI/RASI + SACR, ~0.8-1.0 m up, feet on the ground.
        let f = &clip.frames[0];
        let z = f
            .position(crate::mocap::skeleton::Segment::Pelvis)
            .unwrap()
            .z;
        assert!((0.7..1.05).contains(&z), "{z}");
        assert!(clip.meta.ground_offset_m.abs() < 0.05);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn arbitrary_bytes_never_panic(data in proptest::collection::vec(any::<u8>(), 0..2048)) {
            let _ = parse_bytes(&data, "arb");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// Byte edits in the header and parameter blocks of the real files (where the
        /// structure lives), and truncation anywhere.
        #[test]
        fn mutated_real_files_never_panic(
            which in any::<bool>(),
            edits in proptest::collection::vec((0usize..6144, any::<u8>()), 1..6),
            cut in proptest::option::of(0usize..420_000),
        ) {
            let rel = if which { "bmclab/Gait.c3d" } else { "biomechzoo/HC030A05.c3d" };
            let mut d = std::fs::read(data_file(rel)).unwrap();
            for (i, b) in edits {
                if let Some(x) = d.get_mut(i) { *x = b; }
            }
            if let Some(c) = cut { d.truncate(c); }
            match parse_bytes(&d, rel) {
                Ok(f) => {
                    prop_assert!(f.points.iter().all(|r| r.len() == f.point_labels.len()));
                    // The whole ground-truth pipeline must cope too.
                    let opts = markers::MarkerClipOptions::default();
                    if let Ok(mc) = markers::clip_from_markers(&f.marker_set(), &opts) {
                        use crate::mocap::forceplate;
                        if let Ok(pl) = forceplate::plates_from_c3d(&f, mc.up_axis.vector()) {
                            let gt = forceplate::ground_truth(
                                &mc.clip,
                                &mc.world_from_lab,
                                mc.start_time_s(),
                                &pl,
                                &forceplate::GroundTruthOptions::default(),
                            );
                            prop_assert_eq!(gt.per_frame.len(), mc.clip.frames.len());
                        }
                    }
                }
                // The offset may lie past the end (where a truncated section should be).
                Err(C3dError::Format { .. }) => {}
                Err(e) => prop_assert!(false, "unexpected {e}"),
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn mutated_files_never_panic(
            edits in proptest::collection::vec((0usize..2200, any::<u8>()), 1..8),
            cut in 0usize..2200,
            float in any::<bool>(),
            dec in any::<bool>(),
        ) {
            let mut d = synth(if dec { Processor::Dec } else { Processor::Intel }, float);
            for (i, b) in edits {
                if let Some(x) = d.get_mut(i) { *x = b; }
            }
            if cut < d.len() && cut % 3 == 0 { d.truncate(cut); }
            match parse_bytes(&d, "mut") {
                Ok(f) => {
                    prop_assert!(f.points.iter().all(|r| r.len() == f.point_labels.len()));
                    prop_assert!(f.analog.iter().all(|c| c.len() == f.analog_sample_count()));
                }
                Err(C3dError::Format { .. }) => {}
                Err(e) => prop_assert!(false, "unexpected {e}"),
            }
        }
    }
}
