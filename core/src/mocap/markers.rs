//! Marker sets (C3D/TRC) to the canonical human: pelvis and feet without a full skeleton.
//!
//! Input: a [`MarkerSet`] in metres in the laboratory frame of the capture (any axis up).
//! Output: a [`MarkerClip`] holding a [`HumanClip`] in the Mimic world frame (Z up, ground at
//! z = 0) and the transform `world_from_lab` used, so lab-frame data of the same trial (force
//! plates) can be brought into the clip's frame.
//!
//! Marker roles are found by name tables ([`find_role`]): Vicon Plug-in-Gait (`LHEE`, `LTOE`,
//! `LANK`, `LASI`, `LPSI`, `SACR`, ...), BMClab TRC (`L.Heel`, `L.MT1`, `L.MT2`, `L.MT5`,
//! `L.Ankle`, `L.Ankle.Medial`, `L.ASIS`, `L.PSIS`, ...) and a few common variants; a
//! `Subject:` prefix is ignored and names match case-insensitively.
//!
//! Per frame and side:
//! * [`FootPoints`]: heel = heel marker; toe = toe marker (Plug-in-Gait `TOE`, on the 2nd
//!   metatarsal head), else the midpoint of the 1st and 5th metatarsal markers, else MT2;
//! * `Foot` segment (when an ankle marker exists): origin at the ankle (midpoint of the
//!   lateral and medial malleolus markers, or the lateral one alone), X from heel to toe,
//!   Z perpendicular to X towards the ankle, Y = Z x X;
//! * `Toe` segment: origin at the toe point with the foot's rotation (flagged derived);
//! * `Pelvis` (both ASIS and the PSIS pair or a sacrum marker): Y from right to left ASIS,
//!   X forward from the PSIS midpoint towards the ASIS midpoint (made perpendicular to Y),
//!   Z = X x Y; origin at the midpoint of the two hip joint centres estimated with Bell et
//!   al. (1990): 19 % posterior, 30 % inferior of the inter-ASIS distance from the ASIS
//!   midpoint (the lateral 36 % cancels in the midpoint). The MVN pelvis origin is this
//!   midpoint of the hip joints.
//!
//! The vertical axis of the lab ([`detect_up_axis`]) is the lab axis along which the pelvis
//! markers sit farthest from the foot markers (median over frames); the sign points from
//! the feet to the pelvis. Ground: [`HumanClip::normalise`] from the foot points (the foot
//! markers are some 20-40 mm above the floor, so the ground is the lowest marker level).

use crate::mocap::skeleton::SideSegments;
use crate::mocap::skeleton::{
    ClipMeta, FootPoints, HumanClip, HumanFrame, LengthUnit, NormaliseOptions, Segment, Side,
};
use crate::spatial::{Iso3, Quat, Vec3};
use nalgebra as na;

/// Error of the marker conversion.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MarkersError {
    #[error("no frames in the marker set")]
    NoFrames,
    #[error("marker rate {rate_hz} Hz is not a positive number")]
    BadRate { rate_hz: f64 },
    #[error("no heel and toe markers recognised for either foot (labels: {labels})")]
    NoFootMarkers { labels: String },
    #[error("frame {frame} has {found} markers, {expected} names declared")]
    RaggedFrame {
        frame: usize,
        expected: usize,
        found: usize,
    },
}

/// Markers of one capture, in metres, in the lab frame of the file.
#[derive(Clone, Debug, PartialEq)]
pub struct MarkerSet {
    /// Path or name of the source.
    pub source: String,
    /// Source format (`c3d`, `trc`).
    pub format: String,
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Length unit of the source (positions here are already metres).
    pub unit: LengthUnit,
    /// Marker names, one per column.
    pub names: Vec<String>,
    /// `positions_m[frame][marker]`, lab frame, metres; `None` = not seen.
    pub positions_m: Vec<Vec<Option<Vec3>>>,
}

/// Anatomical role of a marker.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub enum MarkerRole {
    Heel,
    Toe,
    Mt1,
    Mt2,
    Mt5,
    AnkleLateral,
    AnkleMedial,
    Asis,
    Psis,
}

/// Naming conventions recognised.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum MarkerNaming {
    PlugInGait,
    Bmclab,
    Generic,
}

impl MarkerNaming {
    /// Short name for [`ClipMeta::skeleton`].
    pub fn name(self) -> &'static str {
        match self {
            MarkerNaming::PlugInGait => "markers-plug-in-gait",
            MarkerNaming::Bmclab => "markers-bmclab",
            MarkerNaming::Generic => "markers",
        }
    }
}

/// Candidate names of a role on a side, with the convention each belongs to.
pub fn role_names(role: MarkerRole, side: Side) -> Vec<(String, MarkerNaming)> {
    let (s, long) = match side {
        Side::Left => ("L", "Left"),
        Side::Right => ("R", "Right"),
    };
    let pig: &[&str] = match role {
        MarkerRole::Heel => &["HEE"],
        MarkerRole::Toe => &["TOE"],
        MarkerRole::Mt1 => &["MT1", "FM1"],
        MarkerRole::Mt2 => &["MT2", "FM2"],
        MarkerRole::Mt5 => &["MT5", "FM5"],
        MarkerRole::AnkleLateral => &["ANK", "LMAL"],
        MarkerRole::AnkleMedial => &["MED", "MMA", "MMAL"],
        MarkerRole::Asis => &["ASI", "ASIS"],
        MarkerRole::Psis => &["PSI", "PSIS"],
    };
    let bmc: &[&str] = match role {
        MarkerRole::Heel => &["Heel"],
        MarkerRole::Toe => &["Toe"],
        MarkerRole::Mt1 => &["MT1"],
        MarkerRole::Mt2 => &["MT2"],
        MarkerRole::Mt5 => &["MT5"],
        MarkerRole::AnkleLateral => &["Ankle", "Ankle.Lateral"],
        MarkerRole::AnkleMedial => &["Ankle.Medial"],
        MarkerRole::Asis => &["ASIS"],
        MarkerRole::Psis => &["PSIS"],
    };
    let generic: &[&str] = match role {
        MarkerRole::Heel => &["Heel", "CAL", "HEEL"],
        MarkerRole::Toe => &["Toe", "TOE"],
        MarkerRole::Mt1 => &["MT1"],
        MarkerRole::Mt2 => &["MT2"],
        MarkerRole::Mt5 => &["MT5"],
        MarkerRole::AnkleLateral => &["Ankle", "LatAnkle"],
        MarkerRole::AnkleMedial => &["MedAnkle"],
        MarkerRole::Asis => &["ASIS"],
        MarkerRole::Psis => &["PSIS"],
    };
    let mut out = Vec::new();
    for n in pig {
        out.push((format!("{s}{n}"), MarkerNaming::PlugInGait));
    }
    for n in bmc {
        out.push((format!("{s}.{n}"), MarkerNaming::Bmclab));
    }
    for n in generic {
        out.push((format!("{s}_{n}"), MarkerNaming::Generic));
        out.push((format!("{long}{n}"), MarkerNaming::Generic));
        out.push((format!("{long}_{n}"), MarkerNaming::Generic));
    }
    out
}

/// Names of a central sacrum marker (used when the PSIS pair is missing).
pub const SACRUM_NAMES: [&str; 4] = ["SACR", "Sacrum", "V_Mid_PSIS", "SACRUM"];

fn normalise_label(l: &str) -> &str {
    let l = l.trim();
    match l.rfind(':') {
        Some(i) => l.get(i + 1..).unwrap_or(l).trim(),
        None => l,
    }
}

/// Index of the marker playing `role` on `side`, with the convention matched.
pub fn find_role(names: &[String], role: MarkerRole, side: Side) -> Option<(usize, MarkerNaming)> {
    for (cand, naming) in role_names(role, side) {
        if let Some(i) = names
            .iter()
            .position(|n| normalise_label(n).eq_ignore_ascii_case(&cand))
        {
            return Some((i, naming));
        }
    }
    None
}

fn find_sacrum(names: &[String]) -> Option<usize> {
    SACRUM_NAMES.iter().find_map(|c| {
        names
            .iter()
            .position(|n| normalise_label(n).eq_ignore_ascii_case(c))
    })
}

/// Marker columns used for one side.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FootMarkers {
    pub heel: Option<usize>,
    pub toe: Option<usize>,
    pub mt1: Option<usize>,
    pub mt2: Option<usize>,
    pub mt5: Option<usize>,
    pub ankle_lateral: Option<usize>,
    pub ankle_medial: Option<usize>,
    pub asis: Option<usize>,
    pub psis: Option<usize>,
}

/// The marker columns found for every role.
#[derive(Clone, Debug, PartialEq)]
pub struct MarkerMap {
    /// Index 0 left, 1 right.
    pub sides: [FootMarkers; 2],
    pub sacrum: Option<usize>,
    /// Convention of the heel markers (the first role found otherwise).
    pub naming: MarkerNaming,
}

impl MarkerMap {
    /// Finds every role in a list of names.
    pub fn from_names(names: &[String]) -> MarkerMap {
        let mut naming = None;
        let mut sides: [FootMarkers; 2] = Default::default();
        for side in Side::BOTH {
            let mut get = |r: MarkerRole| {
                let f = find_role(names, r, side);
                if let Some((_, n)) = f {
                    if naming.is_none() || r == MarkerRole::Heel {
                        naming = Some(n);
                    }
                }
                f.map(|x| x.0)
            };
            sides[side.index()] = FootMarkers {
                heel: get(MarkerRole::Heel),
                toe: get(MarkerRole::Toe),
                mt1: get(MarkerRole::Mt1),
                mt2: get(MarkerRole::Mt2),
                mt5: get(MarkerRole::Mt5),
                ankle_lateral: get(MarkerRole::AnkleLateral),
                ankle_medial: get(MarkerRole::AnkleMedial),
                asis: get(MarkerRole::Asis),
                psis: get(MarkerRole::Psis),
            };
        }
        MarkerMap {
            sides,
            sacrum: find_sacrum(names),
            naming: naming.unwrap_or(MarkerNaming::Generic),
        }
    }

    fn has_foot(&self, side: Side) -> bool {
        let m = &self.sides[side.index()];
        m.heel.is_some()
            && (m.toe.is_some() || m.mt2.is_some() || m.mt1.is_some() || m.mt5.is_some())
    }

    fn foot_columns(&self) -> Vec<usize> {
        let mut v = Vec::new();
        for m in &self.sides {
            v.extend([m.heel, m.toe, m.mt1, m.mt2, m.mt5].into_iter().flatten());
        }
        v
    }

    fn pelvis_columns(&self) -> Vec<usize> {
        let mut v: Vec<usize> = self
            .sides
            .iter()
            .flat_map(|m| [m.asis, m.psis])
            .flatten()
            .collect();
        v.extend(self.sacrum);
        v
    }
}

/// A lab axis, signed.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum LabAxis {
    PosX,
    NegX,
    PosY,
    NegY,
    PosZ,
    NegZ,
}

impl LabAxis {
    /// Unit vector of the axis in the lab frame.
    pub fn vector(self) -> Vec3 {
        match self {
            LabAxis::PosX => Vec3::x(),
            LabAxis::NegX => -Vec3::x(),
            LabAxis::PosY => Vec3::y(),
            LabAxis::NegY => -Vec3::y(),
            LabAxis::PosZ => Vec3::z(),
            LabAxis::NegZ => -Vec3::z(),
        }
    }

    /// Rotation taking the lab frame to a world frame whose +Z is this (up) axis: for up
    /// `+e_a` the world X, Y, Z are lab `e_(a+1)`, `e_(a+2)`, `e_a` (so +Y up gives
    /// [`crate::spatial::zup_from_yup`]); for `-e_a`, world Y is flipped to stay right-handed.
    pub fn world_from_lab(self) -> Quat {
        let (a, sign) = match self {
            LabAxis::PosX => (0, 1.0),
            LabAxis::NegX => (0, -1.0),
            LabAxis::PosY => (1, 1.0),
            LabAxis::NegY => (1, -1.0),
            LabAxis::PosZ => (2, 1.0),
            LabAxis::NegZ => (2, -1.0),
        };
        let e = |i: usize| -> Vec3 {
            let mut v = Vec3::zeros();
            v[i % 3] = 1.0;
            v
        };
        let z = e(a) * sign;
        let x = e(a + 1);
        let y = z.cross(&x);
        let m = na::Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
        Quat::from_rotation_matrix(&na::Rotation3::from_matrix_unchecked(m))
    }
}

/// How the vertical axis was chosen.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum UpAxisSource {
    /// From the pelvis-above-feet offset in the markers.
    Markers,
    /// Given by the caller.
    Given,
    /// Not decidable (no pelvis or other markers above the feet): lab +Z assumed.
    Assumed,
}

/// Options of [`clip_from_markers`].
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct MarkerClipOptions {
    /// Force the lab's up axis instead of detecting it.
    pub up_axis: Option<LabAxis>,
    /// Move the ground (lowest foot markers) to z = 0.
    pub normalise_ground: bool,
    /// Drop leading and trailing frames where neither foot is known (subject outside the
    /// capture volume; `Gait.c3d` has markers only in frames 133-326 of 0-486).
    pub trim_empty: bool,
}

impl Default for MarkerClipOptions {
    fn default() -> Self {
        MarkerClipOptions {
            up_axis: None,
            normalise_ground: true,
            trim_empty: true,
        }
    }
}

/// A clip made from markers, with the lab-to-world transform used.
#[derive(Clone, Debug, PartialEq)]
pub struct MarkerClip {
    pub clip: HumanClip,
    /// `world_from_lab`: lab metres to clip world metres (rotation to Z up, then the
    /// ground offset).
    pub world_from_lab: Iso3,
    /// Lab up axis used.
    pub up_axis: LabAxis,
    pub up_axis_source: UpAxisSource,
    /// Marker columns found.
    pub map: MarkerMap,
    /// Index in the marker set of the clip's frame 0 (frames dropped by `trim_empty`).
    pub first_frame: usize,
}

impl MarkerClip {
    /// Time of the clip's frame 0 on the source's clock (seconds from the first frame of
    /// the file), for aligning other data of the trial (force plates).
    pub fn start_time_s(&self) -> f64 {
        self.first_frame as f64 / self.clip.rate_hz
    }
}

/// Detects the lab's vertical axis: the axis with the largest median offset of the pelvis
/// markers (or, without them, every non-foot marker) over the foot markers, signed from the
/// feet up. `None` when no frame has both.
pub fn detect_up_axis(set: &MarkerSet, map: &MarkerMap) -> Option<LabAxis> {
    let feet = map.foot_columns();
    let mut upper = map.pelvis_columns();
    if upper.is_empty() {
        upper = (0..set.names.len()).filter(|i| !feet.contains(i)).collect();
    }
    let mean_of = |row: &[Option<Vec3>], cols: &[usize]| -> Option<Vec3> {
        let pts: Vec<Vec3> = cols
            .iter()
            .filter_map(|&c| row.get(c).copied().flatten())
            .collect();
        if pts.is_empty() {
            None
        } else {
            Some(pts.iter().sum::<Vec3>() / pts.len() as f64)
        }
    };
    let mut d: [Vec<f64>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    for row in &set.positions_m {
        if let (Some(u), Some(f)) = (mean_of(row, &upper), mean_of(row, &feet)) {
            let diff = u - f;
            for (a, v) in d.iter_mut().enumerate() {
                v.push(diff[a]);
            }
        }
    }
    let med = |v: &mut Vec<f64>| -> Option<f64> {
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied()
    };
    let m: Vec<f64> = d.iter_mut().filter_map(med).collect();
    if m.len() != 3 {
        return None;
    }
    let (a, val) = m
        .iter()
        .enumerate()
        .max_by(|x, y| x.1.abs().total_cmp(&y.1.abs()))
        .map(|(a, v)| (a, *v))?;
    Some(match (a, val >= 0.0) {
        (0, true) => LabAxis::PosX,
        (0, false) => LabAxis::NegX,
        (1, true) => LabAxis::PosY,
        (1, false) => LabAxis::NegY,
        (_, true) => LabAxis::PosZ,
        (_, false) => LabAxis::NegZ,
    })
}

fn frame_from_lab(row: &[Option<Vec3>], map: &MarkerMap, r: &Quat, t_s: f64) -> HumanFrame {
    let get = |c: Option<usize>| -> Option<Vec3> {
        c.and_then(|c| row.get(c).copied().flatten()).map(|p| r * p)
    };
    let mid = |a: Option<Vec3>, b: Option<Vec3>| -> Option<Vec3> { Some(0.5 * (a? + b?)) };
    let mut out = HumanFrame::empty(t_s);
    for side in Side::BOTH {
        let m = &map.sides[side.index()];
        let heel = get(m.heel);
        let toe = get(m.toe)
            .or_else(|| mid(get(m.mt1), get(m.mt5)))
            .or_else(|| get(m.mt2))
            .or_else(|| get(m.mt1))
            .or_else(|| get(m.mt5));
        let (Some(heel), Some(toe)) = (heel, toe) else {
            continue;
        };
        out.feet[side.index()] = Some(FootPoints {
            heel_in_world: heel,
            toe_in_world: toe,
        });
        let ankle = mid(get(m.ankle_lateral), get(m.ankle_medial))
            .or_else(|| get(m.ankle_lateral))
            .or_else(|| get(m.ankle_medial));
        if let Some(ankle) = ankle {
            if let Some(rot) = frame_rotation(toe - heel, ankle - heel) {
                out.segments[side.foot().index()] = Some(Iso3::from_parts(ankle.into(), rot));
                out.segments[side.toe().index()] = Some(Iso3::from_parts(toe.into(), rot));
                out.derived |= 1 << side.toe().index();
            }
        }
    }
    let l = &map.sides[Side::Left.index()];
    let rr = &map.sides[Side::Right.index()];
    let (lasi, rasi) = (get(l.asis), get(rr.asis));
    let back = mid(get(l.psis), get(rr.psis)).or_else(|| get(map.sacrum));
    if let (Some(lasi), Some(rasi), Some(back)) = (lasi, rasi, back) {
        let front = 0.5 * (lasi + rasi);
        let y = lasi - rasi;
        let width = y.norm();
        let fwd = front - back;
        if let Some(rot) = frame_rotation_xy(fwd, y) {
            let origin = front + rot * Vec3::new(-0.19 * width, 0.0, -0.30 * width);
            out.segments[Segment::Pelvis.index()] = Some(Iso3::from_parts(origin.into(), rot));
        }
    }
    out
}

/// Rotation with X along `x` and Z towards `up_hint` (made perpendicular to X).
fn frame_rotation(x: Vec3, up_hint: Vec3) -> Option<Quat> {
    let xn = x.try_normalize(1e-9)?;
    let z = (up_hint - xn * up_hint.dot(&xn)).try_normalize(1e-9)?;
    let y = z.cross(&xn);
    let m = na::Matrix3::from_columns(&[xn, y, z]);
    Some(Quat::from_rotation_matrix(
        &na::Rotation3::from_matrix_unchecked(m),
    ))
}

/// Rotation with Y along `y` and X towards `fwd_hint` (made perpendicular to Y).
fn frame_rotation_xy(fwd_hint: Vec3, y: Vec3) -> Option<Quat> {
    let yn = y.try_normalize(1e-9)?;
    let x = (fwd_hint - yn * fwd_hint.dot(&yn)).try_normalize(1e-9)?;
    let z = x.cross(&yn);
    let m = na::Matrix3::from_columns(&[x, yn, z]);
    Some(Quat::from_rotation_matrix(
        &na::Rotation3::from_matrix_unchecked(m),
    ))
}

/// Converts a marker set to a canonical clip (see the module docs).
pub fn clip_from_markers(
    set: &MarkerSet,
    opts: &MarkerClipOptions,
) -> Result<MarkerClip, MarkersError> {
    if set.positions_m.is_empty() {
        return Err(MarkersError::NoFrames);
    }
    if !(set.rate_hz.is_finite() && set.rate_hz > 0.0) {
        return Err(MarkersError::BadRate {
            rate_hz: set.rate_hz,
        });
    }
    for (k, row) in set.positions_m.iter().enumerate() {
        if row.len() != set.names.len() {
            return Err(MarkersError::RaggedFrame {
                frame: k,
                expected: set.names.len(),
                found: row.len(),
            });
        }
    }
    let map = MarkerMap::from_names(&set.names);
    if !Side::BOTH.iter().any(|&s| map.has_foot(s)) {
        return Err(MarkersError::NoFootMarkers {
            labels: set
                .names
                .iter()
                .take(40)
                .cloned()
                .collect::<Vec<_>>()
                .join(", "),
        });
    }
    let (up_axis, up_axis_source) = match opts.up_axis {
        Some(a) => (a, UpAxisSource::Given),
        None => match detect_up_axis(set, &map) {
            Some(a) => (a, UpAxisSource::Markers),
            None => (LabAxis::PosZ, UpAxisSource::Assumed),
        },
    };
    let rot = up_axis.world_from_lab();
    let dt_s = 1.0 / set.rate_hz;
    let mut frames: Vec<HumanFrame> = set
        .positions_m
        .iter()
        .enumerate()
        .map(|(k, row)| frame_from_lab(row, &map, &rot, k as f64 * dt_s))
        .collect();
    let mut first_frame = 0;
    if opts.trim_empty {
        let known = |f: &HumanFrame| f.feet.iter().any(Option::is_some);
        match frames.iter().position(known) {
            Some(a) => {
                let b = frames.iter().rposition(known).unwrap_or(a);
                frames.truncate(b + 1);
                frames.drain(..a);
                first_frame = a;
            }
            None => {
                return Err(MarkersError::NoFootMarkers {
                    labels: "(foot markers never seen)".into(),
                })
            }
        }
    }
    let mut clip = HumanClip {
        meta: ClipMeta {
            format: set.format.clone(),
            source: set.source.clone(),
            unit: set.unit,
            converted_from_y_up: up_axis != LabAxis::PosZ,
            ground_offset_m: 0.0,
            dropped_calibration_frames: 0,
            skeleton: map.naming.name().to_string(),
        },
        rate_hz: set.rate_hz,
        frames,
        contacts: None,
    };
    clip.normalise(NormaliseOptions {
        drop_calibration_frames: false,
        normalise_ground: opts.normalise_ground,
    });
    let world_from_lab = Iso3::from_parts(
        na::Translation3::new(0.0, 0.0, clip.meta.ground_offset_m),
        rot,
    );
    Ok(MarkerClip {
        clip,
        world_from_lab,
        up_axis,
        up_axis_source,
        map,
        first_frame,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn name_tables() {
        let n = names(&["Subj:LHEE", "RTOE", "R.Heel", "L.MT5", "l.mt1", "LASI"]);
        assert_eq!(
            find_role(&n, MarkerRole::Heel, Side::Left),
            Some((0, MarkerNaming::PlugInGait))
        );
        assert_eq!(
            find_role(&n, MarkerRole::Heel, Side::Right),
            Some((2, MarkerNaming::Bmclab))
        );
        assert_eq!(
            find_role(&n, MarkerRole::Mt1, Side::Left).map(|x| x.0),
            Some(4)
        );
        assert_eq!(
            find_role(&n, MarkerRole::Toe, Side::Right).map(|x| x.0),
            Some(1)
        );
        assert_eq!(find_role(&n, MarkerRole::Asis, Side::Right), None);
    }

    #[test]
    fn lab_axis_rotations_are_proper_and_map_up_to_z() {
        for a in [
            LabAxis::PosX,
            LabAxis::NegX,
            LabAxis::PosY,
            LabAxis::NegY,
            LabAxis::PosZ,
            LabAxis::NegZ,
        ] {
            let r = a.world_from_lab();
            assert!((r * a.vector() - Vec3::z()).norm() < 1e-12, "{a:?}");
            assert!((r.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-12);
        }
        let r = LabAxis::PosY.world_from_lab();
        let v = Vec3::new(1.0, 2.0, 3.0);
        assert!((r * v - crate::spatial::yup_to_zup(v)).norm() < 1e-12);
    }

    /// A synthetic Y-up walker: pelvis at 0.95 m, feet at 0.03 m, walking along lab -Z
    /// (so its left is lab -X).
    fn synthetic_set() -> MarkerSet {
        let n = names(&[
            "LHEE", "LTOE", "LANK", "RHEE", "RTOE", "RANK", "LASI", "RASI", "LPSI", "RPSI",
        ]);
        let mut rows = Vec::new();
        for k in 0..50 {
            let z = -0.02 * k as f64;
            let lift = if k % 20 < 10 { 0.0 } else { 0.1 };
            let p = |x: f64, y: f64, dz: f64| Some(Vec3::new(x, y, z + dz));
            rows.push(vec![
                p(-0.1, 0.03 + lift, 0.0),
                p(-0.1, 0.03 + lift, -0.2),
                p(-0.12, 0.09 + lift, -0.05),
                p(0.1, 0.03, 0.0),
                p(0.1, 0.03, -0.2),
                None,
                p(-0.12, 0.95, -0.1),
                p(0.12, 0.95, -0.1),
                p(-0.05, 0.95, 0.05),
                p(0.05, 0.95, 0.05),
            ]);
        }
        MarkerSet {
            source: "synthetic".into(),
            format: "test".into(),
            rate_hz: 100.0,
            unit: LengthUnit::Millimetres,
            names: n,
            positions_m: rows,
        }
    }

    #[test]
    fn synthetic_walker_becomes_z_up_clip() {
        let set = synthetic_set();
        let mc = clip_from_markers(&set, &MarkerClipOptions::default()).unwrap();
        assert_eq!(mc.up_axis, LabAxis::PosY);
        assert_eq!(mc.up_axis_source, UpAxisSource::Markers);
        assert_eq!(mc.clip.frames.len(), 50);
        assert_eq!(mc.clip.meta.skeleton, "markers-plug-in-gait");
        assert!(mc.clip.meta.converted_from_y_up);
        // Ground: the foot markers at 0.03 m in the lab are at 0 in the clip.
        assert!((mc.clip.meta.ground_offset_m + 0.03).abs() < 1e-9);
        let f0 = &mc.clip.frames[0];
        let lf = f0.foot(Side::Left).unwrap();
        assert!(lf.heel_in_world.z.abs() < 1e-9);
        // Foot segments: left has an ankle marker, right has not.
        let foot = f0.pose(Segment::LeftFoot).unwrap();
        assert!(f0.pose(Segment::RightFoot).is_none());
        assert!(f0.foot(Side::Right).is_some());
        let x_axis = foot.rotation * Vec3::x();
        let heel_to_toe = (lf.toe_in_world - lf.heel_in_world).normalize();
        assert!((x_axis - heel_to_toe).norm() < 1e-9);
        assert!((foot.rotation * Vec3::z()).z > 0.9);
        assert!(f0.derived & (1 << Segment::LeftToe.index()) != 0);
        // Pelvis: up, and the Bell origin below the ASIS plane.
        let pelvis = f0.pose(Segment::Pelvis).unwrap();
        assert!((pelvis.rotation * Vec3::z()).z > 0.95);
        let asis_z = 0.95 - 0.03;
        let width = 0.24;
        assert!((pelvis.translation.vector.z - (asis_z - 0.30 * width)).abs() < 1e-6);
        // Pelvis Y points to the left ASIS.
        let left = (pelvis.rotation * Vec3::y()).normalize();
        let l_asis = mc.world_from_lab * na::Point3::new(-0.12, 0.95, -0.1);
        let r_asis = mc.world_from_lab * na::Point3::new(0.12, 0.95, -0.1);
        assert!((left - (l_asis - r_asis).normalize()).norm() < 1e-9);
        // world_from_lab maps the lab heel onto the clip heel.
        let h = mc.world_from_lab * na::Point3::new(-0.1, 0.03, 0.0);
        assert!((h.coords - lf.heel_in_world).norm() < 1e-9);
    }

    #[test]
    fn errors_are_typed() {
        let mut set = synthetic_set();
        set.names = names(&["A", "B", "C", "D", "E", "F", "G", "H", "I", "J"]);
        assert!(matches!(
            clip_from_markers(&set, &MarkerClipOptions::default()),
            Err(MarkersError::NoFootMarkers { .. })
        ));
        let mut set = synthetic_set();
        set.positions_m[3].pop();
        assert!(matches!(
            clip_from_markers(&set, &MarkerClipOptions::default()),
            Err(MarkersError::RaggedFrame { frame: 3, .. })
        ));
        let mut set = synthetic_set();
        set.rate_hz = 0.0;
        assert!(matches!(
            clip_from_markers(&set, &MarkerClipOptions::default()),
            Err(MarkersError::BadRate { .. })
        ));
        let mut set = synthetic_set();
        set.positions_m.clear();
        assert_eq!(
            clip_from_markers(&set, &MarkerClipOptions::default()),
            Err(MarkersError::NoFrames)
        );
    }
}
