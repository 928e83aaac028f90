//! TRC marker files and the BMClab `.forces` force-plate files (both tab-separated text).
//!
//! TRC layout: line 1 `PathFileType 4 (X/Y/Z) <path>`; line 2 the header keys (`DataRate`,
//! `CameraRate`, `NumFrames`, `NumMarkers`, `Units`, ...) and line 3 their values; line 4
//! `Frame# Time <name> "" "" <name> ...`; line 5 `X1 Y1 Z1 ...`; then (after an optional
//! blank line) one row per frame: frame number, time in seconds, then x y z per marker.
//! A missing marker is a row of empty cells (or a row cut short). The marker names come from
//! line 4 (they may outnumber `NumMarkers`: BMClab `walk2.trc` declares 28 and names 55, the
//! extra virtual markers being empty). Units: `mm`, `cm`, `m` (`mm` when absent).
//!
//! `.forces` layout (BMClab): `[Force Data]`, `NumberOfForcePlates=N`, `SampleRate=R`,
//! `NumberOfSamples=S`, then a header row `#Sample FX1 FY1 FZ1 X1 Y1 Z1 MZ1 FX2 ...` and one
//! row per sample. Columns are found by name, so any plate order works. In the BMClab files
//! the forces are the ground reaction in the lab frame of the companion TRC (Y up): FY is
//! vertical and positive under load, up to ~1.2 body weight (~850 N), so the unit is newtons;
//! FX (fore-aft, +-150 N) and FZ (medio-lateral, +-70 N) are small. `X Y Z` is the centre of
//! pressure in the TRC lab frame (millimetres, Y = 0 on the plate surface); on an unloaded
//! plate it rests at the plate's centre (e.g. plate 6 at (300, 0, -203)), and the forces
//! there are exactly 0 (the files were thresholded before export).
//!
//! Conventions: the structs keep file units (TRC `Units`; `.forces` N and mm);
//! [`TrcFile::marker_set`] converts to metres. Errors name the file and the 1-based line.

use crate::mocap::markers::{self, MarkerSet, MarkersError};
use crate::mocap::skeleton::{HumanClip, LengthUnit};
use crate::spatial::Vec3;
use std::path::Path;

/// What went wrong on a line of a TRC or `.forces` file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrcErrorKind {
    #[error("missing {what}")]
    MissingHeader { what: &'static str },
    #[error("header `{key}` has the bad value {value:?}")]
    BadHeaderValue { key: String, value: String },
    #[error("unknown length unit {unit:?}")]
    UnknownUnit { unit: String },
    #[error("column {column} holds {token:?}, not a number")]
    BadNumber { column: usize, token: String },
    #[error("no marker names")]
    NoMarkers,
    #[error("no data rows")]
    NoData,
    #[error("row has {found} cells, at least {expected} expected")]
    ShortRow { expected: usize, found: usize },
    #[error("column `{column}` missing from the header")]
    MissingColumn { column: String },
    #[error("file is not UTF-8 text")]
    NotText,
}

/// Error of the TRC / `.forces` readers.
#[derive(Debug, thiserror::Error)]
pub enum TrcError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}:{line}: {kind}")]
    Parse {
        path: String,
        /// 1-based line.
        line: usize,
        kind: TrcErrorKind,
    },
    #[error("{path}: {source}")]
    Markers {
        path: String,
        #[source]
        source: MarkersError,
    },
}

/// A parsed TRC file (file units).
#[derive(Clone, Debug, PartialEq)]
pub struct TrcFile {
    pub source: String,
    /// `DataRate`, Hz.
    pub data_rate_hz: f64,
    /// `CameraRate`, Hz (the data rate when absent).
    pub camera_rate_hz: f64,
    /// `NumFrames` as declared.
    pub num_frames_declared: Option<usize>,
    /// `NumMarkers` as declared.
    pub num_markers_declared: Option<usize>,
    /// `Units` as written.
    pub units: String,
    pub unit: LengthUnit,
    pub marker_names: Vec<String>,
    /// `Frame#` column.
    pub frame_numbers: Vec<i64>,
    /// `Time` column, seconds.
    pub times_s: Vec<f64>,
    /// `positions[frame][marker]` in `units`, lab frame; `None` = empty cells.
    pub positions: Vec<Vec<Option<Vec3>>>,
}

/// One plate of a `.forces` file (file units).
#[derive(Clone, Debug, PartialEq)]
pub struct ForcesPlate {
    /// Plate number as in the column names (1-based).
    pub number: usize,
    /// `FX FY FZ` per sample (newtons, lab frame).
    pub force: Vec<Vec3>,
    /// `X Y Z` per sample: centre of pressure (lab frame, millimetres).
    pub cop: Vec<Vec3>,
    /// `MZ` per sample (free moment, N mm as exported).
    pub moment_z: Vec<f64>,
}

/// A parsed `.forces` file.
#[derive(Clone, Debug, PartialEq)]
pub struct ForcesFile {
    pub source: String,
    /// `SampleRate`, Hz.
    pub rate_hz: f64,
    /// `NumberOfSamples` as declared.
    pub samples_declared: Option<usize>,
    /// `#Sample` column.
    pub sample_numbers: Vec<i64>,
    pub plates: Vec<ForcesPlate>,
}

/// Reads a TRC file and converts its markers to a [`HumanClip`] (pelvis and feet).
pub fn load_clip(path: impl AsRef<Path>) -> Result<HumanClip, TrcError> {
    let file = read_file(path)?;
    markers::clip_from_markers(&file.marker_set(), &markers::MarkerClipOptions::default())
        .map(|m| m.clip)
        .map_err(|source| TrcError::Markers {
            path: file.source.clone(),
            source,
        })
}

fn read_text(path: &Path) -> Result<(String, Vec<u8>), TrcError> {
    let name = path.display().to_string();
    let data = std::fs::read(path).map_err(|source| TrcError::Io {
        path: name.clone(),
        source,
    })?;
    Ok((name, data))
}

/// Reads a TRC file.
pub fn read_file(path: impl AsRef<Path>) -> Result<TrcFile, TrcError> {
    let (name, data) = read_text(path.as_ref())?;
    parse_trc(&data, &name)
}

/// Reads a `.forces` file.
pub fn read_forces(path: impl AsRef<Path>) -> Result<ForcesFile, TrcError> {
    let (name, data) = read_text(path.as_ref())?;
    parse_forces(&data, &name)
}

fn perr(path: &str, line: usize, kind: TrcErrorKind) -> TrcError {
    TrcError::Parse {
        path: path.to_string(),
        line,
        kind,
    }
}

fn parse_unit(u: &str) -> Option<LengthUnit> {
    match u.trim().to_ascii_lowercase().as_str() {
        "" | "mm" | "millimeters" | "millimetres" => Some(LengthUnit::Millimetres),
        "cm" | "centimeters" | "centimetres" => Some(LengthUnit::Centimetres),
        "m" | "meters" | "metres" => Some(LengthUnit::Metres),
        "in" | "inches" => Some(LengthUnit::Inches),
        _ => None,
    }
}

fn number(cell: &str, column: usize) -> Result<f64, TrcErrorKind> {
    let t = cell.trim();
    match t.parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x),
        _ => Err(TrcErrorKind::BadNumber {
            column,
            token: t.chars().take(40).collect(),
        }),
    }
}

/// The `n` marker positions of a data row's cells (after the frame and time columns); a
/// marker whose three cells are empty is missing.
fn marker_row(cells: &[&str], n: usize) -> Result<Vec<Option<Vec3>>, TrcErrorKind> {
    let mut row = Vec::with_capacity(n);
    for m in 0..n {
        let c = 2 + 3 * m;
        let xyz = [cells.get(c), cells.get(c + 1), cells.get(c + 2)];
        let empty = xyz
            .iter()
            .all(|x| x.map(|s| s.trim().is_empty()).unwrap_or(true));
        if empty {
            row.push(None);
            continue;
        }
        let mut v = [0.0; 3];
        for (j, cell) in xyz.iter().enumerate() {
            let cell = cell.copied().unwrap_or("");
            v[j] = number(cell, c + j + 1)?;
        }
        row.push(Some(Vec3::new(v[0], v[1], v[2])));
    }
    Ok(row)
}

/// Parses TRC text from memory; `source` names it in errors.
pub fn parse_trc(data: &[u8], source: &str) -> Result<TrcFile, TrcError> {
    let text = std::str::from_utf8(data).map_err(|_| perr(source, 1, TrcErrorKind::NotText))?;
    let mut lines = text.lines().map(|l| l.trim_end_matches('\r')).enumerate();
    let mut next_line = |what: &'static str| {
        lines
            .next()
            .map(|(i, l)| (i + 1, l))
            .ok_or_else(|| perr(source, 0, TrcErrorKind::MissingHeader { what }))
    };
    let (l1, first) = next_line("PathFileType line")?;
    if !first.starts_with("PathFileType") {
        return Err(perr(
            source,
            l1,
            TrcErrorKind::MissingHeader {
                what: "PathFileType line",
            },
        ));
    }
    let (_, keys) = next_line("header keys")?;
    let (lv, vals) = next_line("header values")?;
    let keys: Vec<&str> = keys.split('\t').map(str::trim).collect();
    let vals: Vec<&str> = vals.split('\t').map(str::trim).collect();
    let get = |k: &str| -> Option<&str> {
        keys.iter()
            .position(|x| x.eq_ignore_ascii_case(k))
            .and_then(|i| vals.get(i).copied())
            .filter(|v| !v.is_empty())
    };
    let num_header = |k: &str| -> Result<Option<f64>, TrcError> {
        match get(k) {
            None => Ok(None),
            Some(v) => match v.parse::<f64>() {
                Ok(x) if x.is_finite() && x >= 0.0 => Ok(Some(x)),
                _ => Err(perr(
                    source,
                    lv,
                    TrcErrorKind::BadHeaderValue {
                        key: k.to_string(),
                        value: v.to_string(),
                    },
                )),
            },
        }
    };
    let data_rate_hz = match num_header("DataRate")? {
        Some(r) if r > 0.0 => r,
        Some(r) => {
            return Err(perr(
                source,
                lv,
                TrcErrorKind::BadHeaderValue {
                    key: "DataRate".into(),
                    value: r.to_string(),
                },
            ))
        }
        None => {
            return Err(perr(
                source,
                lv,
                TrcErrorKind::MissingHeader { what: "DataRate" },
            ))
        }
    };
    let camera_rate_hz = num_header("CameraRate")?
        .filter(|r| *r > 0.0)
        .unwrap_or(data_rate_hz);
    let num_frames_declared = num_header("NumFrames")?.map(|x| x as usize);
    let num_markers_declared = num_header("NumMarkers")?.map(|x| x as usize);
    let units = get("Units").unwrap_or("mm").to_string();
    let unit = parse_unit(&units).ok_or_else(|| {
        perr(
            source,
            lv,
            TrcErrorKind::UnknownUnit {
                unit: units.clone(),
            },
        )
    })?;
    let (ln, names_line) = next_line("marker names line")?;
    let cells: Vec<&str> = names_line.split('\t').collect();
    let marker_names: Vec<String> = cells
        .iter()
        .skip(2)
        .map(|s| s.trim())
        .filter(|s| !s.is_empty())
        .map(str::to_string)
        .collect();
    if marker_names.is_empty() {
        return Err(perr(source, ln, TrcErrorKind::NoMarkers));
    }
    let _ = next_line("coordinate names line")?;
    let n = marker_names.len();
    let mut frame_numbers = Vec::new();
    let mut times_s = Vec::new();
    let mut positions = Vec::new();
    for (i, line) in lines {
        let lno = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split('\t').collect();
        let (Some(c0), Some(c1)) = (cells.first(), cells.get(1)) else {
            return Err(perr(
                source,
                lno,
                TrcErrorKind::ShortRow {
                    expected: 2,
                    found: cells.len(),
                },
            ));
        };
        let frame = number(c0, 1).map_err(|k| perr(source, lno, k))?;
        let t = number(c1, 2).map_err(|k| perr(source, lno, k))?;
        let row = marker_row(&cells, n).map_err(|k| perr(source, lno, k))?;
        frame_numbers.push(frame as i64);
        times_s.push(t);
        positions.push(row);
    }
    if positions.is_empty() {
        return Err(perr(source, ln, TrcErrorKind::NoData));
    }
    Ok(TrcFile {
        source: source.to_string(),
        data_rate_hz,
        camera_rate_hz,
        num_frames_declared,
        num_markers_declared,
        units,
        unit,
        marker_names,
        frame_numbers,
        times_s,
        positions,
    })
}

impl TrcFile {
    /// Index of a marker name (case-insensitive).
    pub fn marker_index(&self, name: &str) -> Option<usize> {
        self.marker_names
            .iter()
            .position(|m| m.eq_ignore_ascii_case(name))
    }

    /// The markers in metres (lab frame), at `DataRate`.
    pub fn marker_set(&self) -> MarkerSet {
        let k = self.unit.to_metres();
        MarkerSet {
            source: self.source.clone(),
            format: "trc".into(),
            rate_hz: self.data_rate_hz,
            unit: self.unit,
            names: self.marker_names.clone(),
            positions_m: self
                .positions
                .iter()
                .map(|row| row.iter().map(|p| p.map(|v| v * k)).collect())
                .collect(),
        }
    }
}

/// Parses `.forces` text from memory; `source` names it in errors.
pub fn parse_forces(data: &[u8], source: &str) -> Result<ForcesFile, TrcError> {
    let text = std::str::from_utf8(data).map_err(|_| perr(source, 1, TrcErrorKind::NotText))?;
    let ForcesHeader {
        rate_hz,
        samples_declared,
        plates_declared,
        header,
        seen_section,
        rows,
    } = scan_forces_header(text, source)?;
    if !seen_section {
        return Err(perr(
            source,
            1,
            TrcErrorKind::MissingHeader {
                what: "[Force Data]",
            },
        ));
    }
    let Some((hline, cols)) = header else {
        return Err(perr(
            source,
            text.lines().count(),
            TrcErrorKind::MissingHeader {
                what: "column header row (#Sample ...)",
            },
        ));
    };
    let Some(rate_hz) = rate_hz else {
        return Err(perr(
            source,
            hline,
            TrcErrorKind::MissingHeader { what: "SampleRate" },
        ));
    };
    let layout = plate_columns(&cols, plates_declared, hline, source)?;
    let needed = layout
        .iter()
        .flat_map(|(_, idx)| idx.iter().copied())
        .max()
        .map(|m| m + 1)
        .unwrap_or(1);
    let mut plates: Vec<ForcesPlate> = layout
        .iter()
        .map(|(k, _)| ForcesPlate {
            number: *k,
            force: Vec::with_capacity(rows.len()),
            cop: Vec::with_capacity(rows.len()),
            moment_z: Vec::with_capacity(rows.len()),
        })
        .collect();
    let mut sample_numbers = Vec::with_capacity(rows.len());
    for (lno, line) in rows {
        let cells: Vec<&str> = line.split('\t').collect();
        if cells.len() < needed {
            return Err(perr(
                source,
                lno,
                TrcErrorKind::ShortRow {
                    expected: needed,
                    found: cells.len(),
                },
            ));
        }
        let cell = |c: usize| -> Result<f64, TrcError> {
            number(cells.get(c).copied().unwrap_or(""), c + 1).map_err(|k| perr(source, lno, k))
        };
        sample_numbers.push(cell(0)? as i64);
        for (plate, (_, idx)) in plates.iter_mut().zip(&layout) {
            plate
                .force
                .push(Vec3::new(cell(idx[0])?, cell(idx[1])?, cell(idx[2])?));
            plate
                .cop
                .push(Vec3::new(cell(idx[3])?, cell(idx[4])?, cell(idx[5])?));
            plate.moment_z.push(cell(idx[6])?);
        }
    }
    if sample_numbers.is_empty() {
        return Err(perr(source, hline, TrcErrorKind::NoData));
    }
    Ok(ForcesFile {
        source: source.to_string(),
        rate_hz,
        samples_declared,
        sample_numbers,
        plates,
    })
}

/// The `.forces` header (before the column header row) and the data rows after it.
struct ForcesHeader<'a> {
    rate_hz: Option<f64>,
    samples_declared: Option<usize>,
    plates_declared: Option<usize>,
    /// The column header row: its line and its cells.
    header: Option<(usize, Vec<String>)>,
    seen_section: bool,
    rows: Vec<(usize, &'a str)>,
}

/// Reads the `key=value` lines, the `[Force Data]` section marker and the column header row,
/// and collects the data rows with their line numbers.
fn scan_forces_header<'a>(text: &'a str, source: &str) -> Result<ForcesHeader<'a>, TrcError> {
    let mut rate_hz = None;
    let mut samples_declared = None;
    let mut plates_declared = None;
    let mut header: Option<(usize, Vec<String>)> = None;
    let mut seen_section = false;
    let mut rows: Vec<(usize, &str)> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let lno = i + 1;
        let line = line.trim_end_matches('\r');
        let t = line.trim();
        if t.is_empty() {
            continue;
        }
        if header.is_none() {
            if t.eq_ignore_ascii_case("[Force Data]") {
                seen_section = true;
                continue;
            }
            if let Some((k, v)) = t.split_once('=') {
                let bad = || {
                    perr(
                        source,
                        lno,
                        TrcErrorKind::BadHeaderValue {
                            key: k.trim().to_string(),
                            value: v.trim().to_string(),
                        },
                    )
                };
                let x = v.trim().parse::<f64>().map_err(|_| bad())?;
                if !(x.is_finite() && x >= 0.0) {
                    return Err(bad());
                }
                match k.trim() {
                    "SampleRate" if x > 0.0 => rate_hz = Some(x),
                    "SampleRate" => return Err(bad()),
                    "NumberOfSamples" => samples_declared = Some(x as usize),
                    "NumberOfForcePlates" => plates_declared = Some(x as usize),
                    _ => {}
                }
                continue;
            }
            if t.starts_with('#') {
                header = Some((
                    lno,
                    line.split('\t').map(|s| s.trim().to_string()).collect(),
                ));
                continue;
            }
            return Err(perr(
                source,
                lno,
                TrcErrorKind::MissingHeader {
                    what: "column header row (#Sample ...)",
                },
            ));
        }
        rows.push((lno, line));
    }
    Ok(ForcesHeader {
        rate_hz,
        samples_declared,
        plates_declared,
        header,
        seen_section,
        rows,
    })
}

/// The plates of the column header: every k with an `FX{k}` column (up to the declared
/// number), with the columns of its FX, FY, FZ, X, Y, Z and MZ.
#[allow(clippy::type_complexity)]
fn plate_columns(
    cols: &[String],
    plates_declared: Option<usize>,
    hline: usize,
    source: &str,
) -> Result<Vec<(usize, [usize; 7])>, TrcError> {
    let col = |name: &str| cols.iter().position(|c| c.eq_ignore_ascii_case(name));
    let mut numbers: Vec<usize> = cols
        .iter()
        .filter_map(|c| c.strip_prefix("FX").and_then(|k| k.parse::<usize>().ok()))
        .collect();
    numbers.sort_unstable();
    numbers.dedup();
    if let Some(n) = plates_declared {
        numbers.retain(|&k| k <= n.max(1) || n == 0);
    }
    let mut layout = Vec::with_capacity(numbers.len());
    for &k in &numbers {
        let mut idx = [0usize; 7];
        for (j, base) in ["FX", "FY", "FZ", "X", "Y", "Z", "MZ"].iter().enumerate() {
            let name = format!("{base}{k}");
            idx[j] = col(&name)
                .ok_or_else(|| perr(source, hline, TrcErrorKind::MissingColumn { column: name }))?;
        }
        layout.push((k, idx));
    }
    Ok(layout)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn data_file(rel: &str) -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/data/gait_forceplate")
            .join(rel)
    }

    const TRC: &str = "PathFileType\t4\t(X/Y/Z)\tx.trc\r\n\
DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\r\n\
100.00\t100.00\t3\t2\tmm\r\n\
Frame#\tTime\tR.Heel\t\t\tR.MT1\t\t\t\r\n\
\t\tX1\tY1\tZ1\tX2\tY2\tZ2\t\r\n\
\r\n\
1\t0.000\t1\t2\t3\t4\t5\t6\t\r\n\
2\t0.010\t\t\t\t4\t5\t6\r\n\
3\t0.020\t1.5\t2\t3\r\n";

    const FORCES: &str = "\r\n[Force Data]\r\nNumberOfForcePlates=2\r\nSampleRate=300.000000\r\n\
NumberOfSamples=2\r\n#Sample\tFX1\tFY1\tFZ1\tX1\tY1\tZ1\tMZ1\tFX2\tFY2\tFZ2\tX2\tY2\tZ2\tMZ2\r\n\
1\t0\t10\t0\t100\t0\t200\t0\t0\t0\t0\t700\t0\t-200\t0\r\n\
2\t1\t500\t2\t110\t0\t210\t3\t0\t0\t0\t700\t0\t-200\t0\r\n";

    #[test]
    fn tiny_trc() {
        let f = parse_trc(TRC.as_bytes(), "t").unwrap();
        assert_eq!(f.data_rate_hz, 100.0);
        assert_eq!(f.unit, LengthUnit::Millimetres);
        assert_eq!(f.marker_names, vec!["R.Heel", "R.MT1"]);
        assert_eq!(f.positions.len(), 3);
        assert_eq!(f.positions[0][1], Some(Vec3::new(4.0, 5.0, 6.0)));
        assert_eq!(f.positions[1][0], None);
        assert_eq!(f.positions[2][1], None);
        assert_eq!(f.times_s[2], 0.02);
        let s = f.marker_set();
        assert!((s.positions_m[0][0].unwrap() - Vec3::new(0.001, 0.002, 0.003)).norm() < 1e-12);
    }

    #[test]
    fn trc_errors_name_the_line() {
        let bad = TRC.replace("1.5\t2\t3", "1.5\tx\t3");
        match parse_trc(bad.as_bytes(), "t") {
            Err(TrcError::Parse {
                line: 9,
                kind: TrcErrorKind::BadNumber { column: 4, .. },
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
        let bad = TRC.replace("\tmm\r", "\tfurlong\r");
        assert!(matches!(
            parse_trc(bad.as_bytes(), "t"),
            Err(TrcError::Parse {
                line: 3,
                kind: TrcErrorKind::UnknownUnit { .. },
                ..
            })
        ));
        assert!(matches!(
            parse_trc(b"hello", "t"),
            Err(TrcError::Parse { line: 1, .. })
        ));
        assert!(matches!(
            read_file("/nonexistent.trc"),
            Err(TrcError::Io { .. })
        ));
    }

    #[test]
    fn tiny_forces() {
        let f = parse_forces(FORCES.as_bytes(), "f").unwrap();
        assert_eq!(f.rate_hz, 300.0);
        assert_eq!(f.plates.len(), 2);
        assert_eq!(f.plates[0].force[1], Vec3::new(1.0, 500.0, 2.0));
        assert_eq!(f.plates[1].cop[0], Vec3::new(700.0, 0.0, -200.0));
        assert_eq!(f.plates[0].moment_z[1], 3.0);
        let bad = FORCES.replace("\t110\t", "\tabc\t");
        assert!(matches!(
            parse_forces(bad.as_bytes(), "f"),
            Err(TrcError::Parse {
                line: 8,
                kind: TrcErrorKind::BadNumber { column: 5, .. },
                ..
            })
        ));
        let bad = FORCES.replace("\tMZ2", "");
        assert!(matches!(
            parse_forces(bad.as_bytes(), "f"),
            Err(TrcError::Parse {
                line: 6,
                kind: TrcErrorKind::MissingColumn { .. },
                ..
            })
        ));
    }

    #[test]
    fn bmclab_walk_trials() {
        for (name, frames, samples) in [("walk1", 364, 1092), ("walk2", 251, 753)] {
            let t = read_file(data_file(&format!("bmclab/{name}.trc"))).unwrap();
            assert_eq!(t.data_rate_hz, 150.0);
            assert_eq!(t.positions.len(), frames);
            assert_eq!(t.num_frames_declared, Some(frames));
            assert_eq!(t.num_markers_declared, Some(28));
            assert_eq!(t.unit, LengthUnit::Millimetres);
            for m in [
                "R.Heel", "L.Heel", "R.MT1", "R.MT5", "L.MT2", "R.ASIS", "L.PSIS",
            ] {
                let i = t.marker_index(m).unwrap();
                assert!(t.positions.iter().all(|r| r[i].is_some()), "{name} {m}");
            }
            assert!((t.times_s[1] - 1.0 / 150.0).abs() < 1e-3);
            let f = read_forces(data_file(&format!("bmclab/{name}.forces"))).unwrap();
            assert_eq!(f.rate_hz, 450.0);
            assert_eq!(f.plates.len(), 7);
            assert_eq!(f.sample_numbers.len(), samples);
            assert_eq!(f.samples_declared, Some(samples));
            // Vertical is FY, positive under load, newtons of a ~70 kg walker.
            let peak_fy = f
                .plates
                .iter()
                .flat_map(|p| p.force.iter().map(|v| v.y))
                .fold(f64::MIN, f64::max);
            assert!((700.0..1000.0).contains(&peak_fy), "{peak_fy}");
            let peak_fz = f
                .plates
                .iter()
                .flat_map(|p| p.force.iter().map(|v| v.z.abs()))
                .fold(0.0, f64::max);
            assert!(peak_fz < 100.0, "{peak_fz}");
            // Unloaded plate 6 rests its COP at its centre.
            assert_eq!(f.plates[5].cop[0], Vec3::new(300.0, 0.0, -203.0));
        }
        let names = read_file(data_file("bmclab/walk2.trc"))
            .unwrap()
            .marker_names;
        assert_eq!(names.len(), 55);
    }

    #[test]
    fn trc_load_clip_is_z_up() {
        let clip = load_clip(data_file("bmclab/walk1.trc")).unwrap();
        assert_eq!(clip.frames.len(), 364);
        assert_eq!(clip.rate_hz, 150.0);
        assert_eq!(clip.meta.format, "trc");
        assert_eq!(clip.meta.skeleton, "markers-bmclab");
        assert!(clip.meta.converted_from_y_up);
        let f = &clip.frames[0];
        let pelvis = f.position(Segment::Pelvis).unwrap();
        assert!((0.7..1.1).contains(&pelvis.z), "{pelvis}");
        for side in Side::BOTH {
            assert!(f.foot(side).is_some());
            assert!(f.pose(side.foot()).is_some());
        }
    }

    use crate::mocap::skeleton::SideSegments;
    use crate::mocap::skeleton::{Segment, Side};

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(32))]
        /// Edits in the first 4 kB (headers and first rows) of the real files, and
        /// truncation anywhere.
        #[test]
        fn mutated_real_files_give_typed_results(
            edits in proptest::collection::vec((0usize..4096, any::<u8>()), 1..6),
            cut in proptest::option::of(0usize..350_000),
        ) {
            for rel in ["bmclab/walk2.trc", "bmclab/walk2.forces"] {
                let mut d = std::fs::read(data_file(rel)).unwrap();
                for (i, b) in &edits {
                    if let Some(x) = d.get_mut(*i) { *x = *b; }
                }
                if let Some(c) = cut { d.truncate(c); }
                let r = if rel.ends_with("trc") {
                    parse_trc(&d, rel).map(|f| f.positions.len())
                } else {
                    parse_forces(&d, rel).map(|f| f.sample_numbers.len())
                };
                match r {
                    Ok(n) => prop_assert!(n > 0),
                    Err(TrcError::Parse { line, .. }) => prop_assert!(line <= d.len() + 1),
                    Err(e) => prop_assert!(false, "{e}"),
                }
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn arbitrary_text_never_panics(s in "\\PC{0,300}") {
            let _ = parse_trc(s.as_bytes(), "arb");
            let _ = parse_forces(s.as_bytes(), "arb");
        }

        #[test]
        fn mutated_files_give_typed_results(pos in 0usize..400, len in 0usize..12, byte in any::<u8>(), mode in 0u8..3) {
            for base in [TRC, FORCES] {
                let mut d = base.as_bytes().to_vec();
                let p = pos.min(d.len());
                let end = (p + len).min(d.len());
                match mode {
                    0 => { d.drain(p..end); }
                    1 => { for b in &mut d[p..end] { *b = byte; } }
                    _ => { d.insert(p, byte); }
                }
                match parse_trc(&d, "m") {
                    Ok(f) => prop_assert!(f.positions.iter().all(|r| r.len() == f.marker_names.len())),
                    Err(TrcError::Parse { .. }) => {}
                    Err(e) => prop_assert!(false, "{e}"),
                }
                match parse_forces(&d, "m") {
                    Ok(f) => prop_assert!(f.plates.iter().all(|p| p.force.len() == f.sample_numbers.len())),
                    Err(TrcError::Parse { .. }) => {}
                    Err(e) => prop_assert!(false, "{e}"),
                }
            }
        }
    }
}
