//! Ground-truth foot contact from force plates, for validating stance estimation.
//!
//! Pipeline ([`load_gait_trial`]): read the markers (C3D points, or a TRC file) and build the
//! marker clip ([`crate::mocap::markers`]); read the plates (C3D `FORCE_PLATFORM` + analog
//! channels, or the BMClab `.forces` file next to the TRC); bring the plate outlines into
//! the clip's world frame with the clip's `world_from_lab`; then per marker frame and foot
//! decide contact ([`ground_truth`]).
//!
//! Plates ([`Plate`]):
//! * vertical ground-reaction force, newtons, positive under load. C3D: the plate-frame
//!   force (types 1-4; type 4 through `CAL_MATRIX`) is rotated to the lab with the plate
//!   axes from `CORNERS` (x from the corner 2-3 edge to the 1-4 edge, y from 3-4 to 1-2;
//!   in both C3D files the plate z then points down and the channels carry the reaction on
//!   the foot, Fz < 0 under load, so the lab vertical component is used as it is), and a
//!   baseline (mean over the `FORCE_PLATFORM:ZERO` frame range when given) is removed. `.forces`: the force is the
//!   reaction already, in the lab frame; its component along the lab's up axis is used
//!   (FY in the BMClab files). In both cases, if the largest excursion is negative the
//!   sign is flipped ([`Plate::sign_flipped`]) so loading is positive.
//! * outline: C3D `CORNERS` (in `POINT:UNITS`). `.forces` has no geometry: the outline is a
//!   rectangle centred on the plate's resting centre of pressure (the COP the file reports
//!   on an unloaded plate) with a given footprint, by default [`BMCLAB_PLATE_SIZE_M`].
//! * centre of pressure (used to tell feet apart on a shared plate): `.forces` `X Y Z`;
//!   C3D types 2/4 from the moments (`x = -My / Fz`, `y = Mx / Fz` about the plate centre,
//!   the few-millimetre shear correction through `ORIGIN` ignored).
//!
//! Ground truth per marker frame `k` (time `k / rate`), per foot ([`ground_truth`]): plate
//! force is sampled by linear interpolation at the frame time; a plate is loaded when the
//! force exceeds [`GroundTruthOptions::threshold_n`]. A foot's state is known only when both
//! its heel and toe points lie over plates (at least `edge_margin_m` inside an outline):
//! * none of its plates loaded: `Some(false)`;
//! * a loaded plate not under the other foot: `Some(true)`;
//! * a loaded plate shared with the other foot: `Some(true)` if the centre of pressure lies
//!   within `cop_radius_m` of this foot's heel-toe segment and not of the other's;
//!   otherwise unknown (`None`).
//!
//! Everything else is `None` (foot off the plates, or its markers missing). Scoring a
//! stance estimate should use only the frames and feet with `Some`.

use crate::mocap::c3d::{self, C3dError, C3dFile};
use crate::mocap::markers::{self, MarkerClip, MarkerClipOptions, MarkersError};
use crate::mocap::skeleton::{FootPoints, HumanClip, Side};
use crate::mocap::trc::{self, ForcesFile, TrcError};
use crate::spatial::{Iso3, Vec2, Vec3};
use nalgebra as na;
use std::path::Path;

/// Assumed footprint of a BMClab plate along lab X, Y, Z (Y is up there), metres: 600 mm
/// along X and 400 mm along Z. Derived from the resting COPs: the walkway plates 6, 5, 3, 4
/// rest at X = 300, 903, 1506, 2109 mm (603 mm apart, so at most ~600 mm long along X) and
/// at Z = -203, -403, -203, -203 mm (a staggered 400 mm wide lane); every loaded COP of both
/// trials lies inside these rectangles, and swapping the two sizes would put walk2 plate 4's
/// COP (X 1820 mm) outside its plate.
pub const BMCLAB_PLATE_SIZE_M: Vec3 = Vec3::new(0.600, 0.0, 0.400);

/// Error of the ground-truth pipeline.
#[derive(Debug, thiserror::Error)]
pub enum ForcePlateError {
    #[error(transparent)]
    C3d(#[from] C3dError),
    #[error(transparent)]
    Trc(#[from] TrcError),
    #[error("{path}: {source}")]
    Markers {
        path: String,
        #[source]
        source: MarkersError,
    },
    #[error("{path}: no force plates")]
    NoPlates { path: String },
    #[error("{path}: plate {plate}: {reason}")]
    BadPlate {
        path: String,
        plate: usize,
        reason: String,
    },
    #[error("{path}: unsupported file type (expected .c3d or .trc)")]
    UnsupportedFile { path: String },
}

/// Where a plate outline comes from.
#[derive(Copy, Clone, Debug, PartialEq)]
pub enum OutlineSource {
    /// C3D `FORCE_PLATFORM:CORNERS`.
    C3dCorners,
    /// Rectangle of the given size (lab axes, metres) around the resting COP.
    RestingCop { size_m: Vec3 },
}

/// One force plate, in the lab frame, metres and newtons.
#[derive(Clone, Debug, PartialEq)]
pub struct Plate {
    /// 1-based plate number in the source.
    pub number: usize,
    /// Outline corners, in order around the plate, lab frame, metres.
    pub corners_in_lab: [Vec3; 4],
    pub outline: OutlineSource,
    /// Vertical ground-reaction force per sample, N, positive under load.
    pub vertical_force_n: Vec<f64>,
    /// Centre of pressure per sample (lab frame, metres), where the source gives it
    /// (`None` for samples with no load).
    pub cop_in_lab: Option<Vec<Option<Vec3>>>,
    /// Whether the sign of the vertical force was flipped to make loading positive.
    pub sign_flipped: bool,
    /// Baseline removed, N.
    pub baseline_n: f64,
}

/// The plates of a trial.
#[derive(Clone, Debug, PartialEq)]
pub struct PlateSet {
    pub source: String,
    /// Plate sampling rate, Hz.
    pub rate_hz: f64,
    /// Lab up axis (unit vector) used for the vertical force.
    pub up_in_lab: Vec3,
    pub plates: Vec<Plate>,
}

/// Parameters of [`ground_truth`].
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct GroundTruthOptions {
    /// A plate is loaded above this vertical force, N. 20 N is ~3 % of body weight, well
    /// above the unloaded level of the plates seen (measured more than 50 ms away from any
    /// contact: at most 3.9 N on Gait.c3d after the `ZERO` baseline, which removes a 16 N
    /// offset of its plate 2; exactly 0 N on HC030A05 and in the thresholded BMClab
    /// `.forces`) and the level commonly used for gait events.
    pub threshold_n: f64,
    /// Heel and toe points must be this far inside a plate outline, metres.
    pub edge_margin_m: f64,
    /// Centre-of-pressure distance to a foot's heel-toe segment that attributes a shared
    /// plate to that foot, metres.
    pub cop_radius_m: f64,
}

impl Default for GroundTruthOptions {
    fn default() -> Self {
        GroundTruthOptions {
            threshold_n: 20.0,
            edge_margin_m: 0.01,
            cop_radius_m: 0.06,
        }
    }
}

/// One loading interval of a plate (at the plate rate, threshold crossings interpolated).
#[derive(Clone, Debug, PartialEq)]
pub struct PlateContact {
    /// Index in [`PlateSet::plates`]. Times are on the clip's clock (clip frame 0 at 0 s;
    /// an interval may start before or end after the clip when markers are missing).
    pub plate: usize,
    /// Foot on this plate: the foot the per-frame ground truth attributes the plate to
    /// (majority over the interval), else the foot nearest the centre of pressure (within
    /// `cop_radius_m`); `None` when neither decides.
    pub side: Option<Side>,
    pub on_t_s: f64,
    pub off_t_s: f64,
    /// Whether the interval starts at the first sample / ends at the last (onset or
    /// offset not observed).
    pub starts_at_trial_start: bool,
    pub ends_at_trial_end: bool,
    pub peak_force_n: f64,
}

/// Ground-truth contact of a trial, at the marker (clip) rate.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruthContacts {
    /// Per clip frame, per foot (index 0 left, 1 right): `Some(contact)` where known.
    pub per_frame: Vec<[Option<bool>; 2]>,
    /// Frame rate of `per_frame`, Hz.
    pub rate_hz: f64,
    pub options: GroundTruthOptions,
    /// Loading intervals of every plate.
    pub contacts: Vec<PlateContact>,
    /// Per clip frame and foot: the plate (index in [`PlateSet::plates`]) that made the
    /// foot's ground truth `Some(true)`.
    pub contact_plate: Vec<[Option<usize>; 2]>,
}

/// Agreement of a per-frame contact estimate with the ground truth.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct ContactScore {
    /// Foot-frames with ground truth.
    pub scored: usize,
    /// Of those, how many agree.
    pub agree: usize,
}

impl ContactScore {
    /// Fraction of agreeing foot-frames (1 when nothing is scored).
    pub fn agreement(&self) -> f64 {
        if self.scored == 0 {
            1.0
        } else {
            self.agree as f64 / self.scored as f64
        }
    }
}

impl GroundTruthContacts {
    /// Foot-frames with ground truth, per foot.
    pub fn known_frames(&self) -> [usize; 2] {
        let mut n = [0; 2];
        for f in &self.per_frame {
            for (i, v) in f.iter().enumerate() {
                if v.is_some() {
                    n[i] += 1;
                }
            }
        }
        n
    }

    /// Compares an estimate (`[left, right]` contact per frame) on the known foot-frames.
    pub fn score(&self, estimate: &[[bool; 2]]) -> ContactScore {
        let mut s = ContactScore {
            scored: 0,
            agree: 0,
        };
        for (t, e) in self.per_frame.iter().zip(estimate) {
            for i in 0..2 {
                if let Some(truth) = t[i] {
                    s.scored += 1;
                    if truth == e[i] {
                        s.agree += 1;
                    }
                }
            }
        }
        s
    }

    /// Per frame and foot, whether ground truth exists (the scoring mask).
    pub fn mask(&self) -> Vec<[bool; 2]> {
        self.per_frame
            .iter()
            .map(|f| [f[0].is_some(), f[1].is_some()])
            .collect()
    }

    /// Contact onsets per foot seen in the ground truth: times (s) of the frames where a
    /// known `Some(false)` is followed by `Some(true)`, linearly placed at the plate
    /// threshold crossing when a plate contact of that foot starts within one frame.
    pub fn onsets_s(&self, side: Side) -> Vec<f64> {
        let i = side.index();
        let dt = 1.0 / self.rate_hz;
        let mut out = Vec::new();
        for (k, w) in self.per_frame.windows(2).enumerate() {
            if let [a, b] = w {
                if a[i] == Some(false) && b[i] == Some(true) {
                    let t_frame = (k + 1) as f64 * dt;
                    let precise = self
                        .contacts
                        .iter()
                        .filter(|c| c.side == Some(side) && !c.starts_at_trial_start)
                        .map(|c| c.on_t_s)
                        .find(|&t| (t - t_frame).abs() <= dt);
                    out.push(precise.unwrap_or(t_frame));
                }
            }
        }
        out
    }
}

/// A gait trial with its markers clip and ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct GaitTrial {
    pub clip: HumanClip,
    pub world_from_lab: Iso3,
    /// Time of the clip's frame 0 on the plates' clock, seconds.
    pub start_time_s: f64,
    pub plates: PlateSet,
    pub truth: GroundTruthContacts,
}

fn plate_axes(c: &[Vec3; 4]) -> Option<na::Rotation3<f64>> {
    let x = ((c[0] + c[3]) - (c[1] + c[2])).try_normalize(1e-9)?;
    let y0 = (c[0] + c[1]) - (c[2] + c[3]);
    let y = (y0 - x * y0.dot(&x)).try_normalize(1e-9)?;
    let z = x.cross(&y);
    Some(na::Rotation3::from_matrix_unchecked(
        na::Matrix3::from_columns(&[x, y, z]),
    ))
}

fn flip_to_positive(v: &mut [f64]) -> bool {
    let max = v.iter().copied().fold(0.0, f64::max);
    let min = v.iter().copied().fold(0.0, f64::min);
    if -min > max {
        for x in v.iter_mut() {
            *x = -*x;
        }
        true
    } else {
        false
    }
}

/// Plates of a C3D file, with the lab up axis `up_in_lab` (unit vector).
pub fn plates_from_c3d(file: &C3dFile, up_in_lab: Vec3) -> Result<PlateSet, ForcePlateError> {
    let k = file.point_unit().to_metres();
    let n = file.analog_sample_count();
    let spf = (file.analog_rate_hz / file.point_rate_hz).round().max(1.0) as usize;
    let zero = file
        .parameter("FORCE_PLATFORM", "ZERO")
        .map(|p| p.numbers())
        .unwrap_or_default();
    let zero_range = match zero.as_slice() {
        [a, b, ..] if *a >= 1.0 && *b >= *a => Some((
            (*a as usize - 1).saturating_mul(spf),
            (*b as usize).saturating_mul(spf).min(n),
        )),
        _ => None,
    };
    let mut plates = Vec::with_capacity(file.force_platforms.len());
    for (i, fp) in file.force_platforms.iter().enumerate() {
        let bad = |reason: &str| ForcePlateError::BadPlate {
            path: file.source.clone(),
            plate: i + 1,
            reason: reason.to_string(),
        };
        let rot = plate_axes(&fp.corners).ok_or_else(|| bad("degenerate CORNERS"))?;
        let centre = fp.corners.iter().sum::<Vec3>() / 4.0;
        let mut v = Vec::with_capacity(n);
        let mut cop = Vec::with_capacity(n);
        let with_moments = matches!(fp.plate_type, 2 | 4);
        for s in 0..n {
            let f = file
                .platform_force(i, s)
                .ok_or_else(|| bad(&format!("unsupported type {}", fp.plate_type)))?;
            // Both C3D files seen store the reaction on the foot in the plate frame (plate z
            // points down per the corner order, loading gives Fz < 0); the sign check
            // below catches files storing the action on the plate.
            v.push((rot * f).dot(&up_in_lab));
            let c = if with_moments {
                plate_moments(file, i, s).and_then(|m| {
                    if f.z.abs() > 1e-6 {
                        let p = Vec3::new(-m.y / f.z, m.x / f.z, 0.0);
                        Some((centre + rot * p) * k)
                    } else {
                        None
                    }
                })
            } else {
                None
            };
            cop.push(c);
        }
        let baseline = match zero_range {
            Some((a, b)) if b > a => v.get(a..b).map(|w| w.iter().sum::<f64>() / w.len() as f64),
            _ => None,
        }
        .unwrap_or(0.0);
        for x in &mut v {
            *x -= baseline;
        }
        let flipped = flip_to_positive(&mut v);
        let mut corners = fp.corners;
        for c in &mut corners {
            *c *= k;
        }
        plates.push(Plate {
            number: i + 1,
            corners_in_lab: corners,
            outline: OutlineSource::C3dCorners,
            vertical_force_n: v,
            cop_in_lab: with_moments.then_some(cop),
            sign_flipped: flipped,
            baseline_n: if flipped { -baseline } else { baseline },
        });
    }
    Ok(PlateSet {
        source: file.source.clone(),
        rate_hz: file.analog_rate_hz,
        up_in_lab,
        plates,
    })
}

/// Plate moments (x, y, z) in the plate frame for types 2 and 4.
fn plate_moments(file: &C3dFile, plate: usize, s: usize) -> Option<Vec3> {
    let fp = file.force_platforms.get(plate)?;
    let ch = |j: usize| -> Option<f64> {
        let c = *fp.channels.get(j)?;
        file.analog.get(c)?.get(s).copied()
    };
    match fp.plate_type {
        2 => Some(Vec3::new(ch(3)?, ch(4)?, ch(5)?)),
        4 => {
            let m = fp.cal_matrix.as_ref()?;
            let raw = [ch(0)?, ch(1)?, ch(2)?, ch(3)?, ch(4)?, ch(5)?];
            let row = |r: usize| -> f64 {
                raw.iter()
                    .enumerate()
                    .map(|(c, x)| m.get(r * 6 + c).copied().unwrap_or(0.0) * x)
                    .sum()
            };
            Some(Vec3::new(row(3), row(4), row(5)))
        }
        _ => None,
    }
}

/// Plates of a BMClab `.forces` file: forces are lab-frame reactions (N), COPs in
/// millimetres; outlines are `size_m` rectangles (lab axes) around the resting COP.
pub fn plates_from_forces(
    file: &ForcesFile,
    up_in_lab: Vec3,
    size_m: Vec3,
) -> Result<PlateSet, ForcePlateError> {
    const MM: f64 = 0.001;
    let mut plates = Vec::with_capacity(file.plates.len());
    // The two horizontal lab axes: the ones least aligned with up.
    let mut axes: Vec<usize> = vec![0, 1, 2];
    axes.sort_by(|a, b| up_in_lab[*a].abs().total_cmp(&up_in_lab[*b].abs()));
    let (h1, h2) = match axes.as_slice() {
        [a, b, _] => (*a.min(b), *a.max(b)),
        _ => (0, 2),
    };
    for p in &file.plates {
        let mut v: Vec<f64> = p.force.iter().map(|f| f.dot(&up_in_lab)).collect();
        let flipped = flip_to_positive(&mut v);
        // Resting COP: the COP of the first unloaded sample.
        let rest = p
            .force
            .iter()
            .zip(&p.cop)
            .find(|(f, _)| f.norm() == 0.0)
            .map(|(_, c)| *c * MM)
            .or_else(|| {
                p.force
                    .iter()
                    .zip(&p.cop)
                    .min_by(|a, b| a.0.norm().total_cmp(&b.0.norm()))
                    .map(|(_, c)| *c * MM)
            })
            .ok_or_else(|| ForcePlateError::BadPlate {
                path: file.source.clone(),
                plate: p.number,
                reason: "no samples".into(),
            })?;
        let mut e1 = Vec3::zeros();
        e1[h1] = 0.5 * size_m[h1];
        let mut e2 = Vec3::zeros();
        e2[h2] = 0.5 * size_m[h2];
        let corners = [
            rest + e1 + e2,
            rest - e1 + e2,
            rest - e1 - e2,
            rest + e1 - e2,
        ];
        let cop = p
            .force
            .iter()
            .zip(&p.cop)
            .map(|(f, c)| (f.norm() > 0.0).then_some(*c * MM))
            .collect();
        plates.push(Plate {
            number: p.number,
            corners_in_lab: corners,
            outline: OutlineSource::RestingCop { size_m },
            vertical_force_n: v,
            cop_in_lab: Some(cop),
            sign_flipped: flipped,
            baseline_n: 0.0,
        });
    }
    Ok(PlateSet {
        source: file.source.clone(),
        rate_hz: file.rate_hz,
        up_in_lab,
        plates,
    })
}

/// Signed distance of `p` inside a convex polygon (positive inside), metres.
fn inside_distance(poly: &[Vec2; 4], p: &Vec2) -> f64 {
    // Orientation of the polygon.
    let area: f64 = (0..4)
        .map(|i| {
            let a = poly[i];
            let b = poly[(i + 1) % 4];
            a.x * b.y - b.x * a.y
        })
        .sum();
    let sign = if area >= 0.0 { 1.0 } else { -1.0 };
    (0..4)
        .map(|i| {
            let a = poly[i];
            let b = poly[(i + 1) % 4];
            let e = b - a;
            let len = e.norm().max(1e-12);
            sign * (e.x * (p.y - a.y) - e.y * (p.x - a.x)) / len
        })
        .fold(f64::INFINITY, f64::min)
}

fn segment_distance(a: &Vec2, b: &Vec2, p: &Vec2) -> f64 {
    let ab = b - a;
    let l2 = ab.norm_squared();
    let t = if l2 > 0.0 {
        ((p - a).dot(&ab) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * t - p).norm()
}

fn xy(v: &Vec3) -> Vec2 {
    Vec2::new(v.x, v.y)
}

fn sample_linear(v: &[f64], x: f64) -> Option<f64> {
    if v.is_empty() || !x.is_finite() || x < -0.5 || x > v.len() as f64 - 0.5 {
        return None;
    }
    let x = x.clamp(0.0, (v.len() - 1) as f64);
    let i = x.floor() as usize;
    let a = x - i as f64;
    let lo = *v.get(i)?;
    let hi = v.get(i + 1).copied().unwrap_or(lo);
    Some(lo + a * (hi - lo))
}

/// Ground-truth contact per clip frame and foot (see the module docs). `world_from_lab`
/// maps the plates' lab frame into the clip's world frame; `start_time_s` is the time of the
/// clip's frame 0 on the plates' clock ([`MarkerClip::start_time_s`]).
pub fn ground_truth(
    clip: &HumanClip,
    world_from_lab: &Iso3,
    start_time_s: f64,
    plates: &PlateSet,
    opts: &GroundTruthOptions,
) -> GroundTruthContacts {
    let outlines: Vec<[Vec2; 4]> = plates
        .plates
        .iter()
        .map(|p| {
            p.corners_in_lab
                .map(|c| xy(&(world_from_lab * na::Point3::from(c)).coords))
        })
        .collect();
    let mut per_frame = Vec::with_capacity(clip.frames.len());
    let mut contact_plate = Vec::with_capacity(clip.frames.len());
    let mut foot_segments: Vec<[Option<(Vec2, Vec2)>; 2]> = Vec::with_capacity(clip.frames.len());
    let mut loaded = vec![false; plates.plates.len()];
    let mut cops: Vec<Option<Vec2>> = vec![None; plates.plates.len()];
    for (k, frame) in clip.frames.iter().enumerate() {
        let t_s = start_time_s + k as f64 / clip.rate_hz;
        let x = t_s * plates.rate_hz;
        for (j, p) in plates.plates.iter().enumerate() {
            loaded[j] = sample_linear(&p.vertical_force_n, x)
                .map(|f| f > opts.threshold_n)
                .unwrap_or(false);
            cops[j] = p.cop_in_lab.as_ref().and_then(|c| {
                let i = x.round().max(0.0) as usize;
                c.get(i)
                    .copied()
                    .flatten()
                    .map(|v| xy(&(world_from_lab * na::Point3::from(v)).coords))
            });
        }
        let feet: [Option<&FootPoints>; 2] = [frame.foot(Side::Left), frame.foot(Side::Right)];
        let plates_under = |f: &FootPoints| -> (bool, Vec<usize>) {
            let pts = [xy(&f.heel_in_world), xy(&f.toe_in_world)];
            let mut all_in = true;
            let mut under = Vec::new();
            for p in &pts {
                let mut any = false;
                for (j, o) in outlines.iter().enumerate() {
                    if inside_distance(o, p) >= opts.edge_margin_m {
                        any = true;
                        if !under.contains(&j) {
                            under.push(j);
                        }
                    }
                }
                all_in &= any;
            }
            (all_in, under)
        };
        // Plates possibly under each foot (any point over the outline, no margin); an
        // unknown foot could be anywhere.
        let touching = |f: Option<&FootPoints>| -> Vec<usize> {
            match f {
                None => (0..outlines.len()).collect(),
                Some(f) => {
                    let pts = [xy(&f.heel_in_world), xy(&f.toe_in_world)];
                    (0..outlines.len())
                        .filter(|&j| {
                            pts.iter().any(|p| {
                                outlines
                                    .get(j)
                                    .map(|o| inside_distance(o, p) >= -opts.cop_radius_m)
                                    .unwrap_or(false)
                            })
                        })
                        .collect()
                }
            }
        };
        let mut out = [None, None];
        let mut by_plate = [None, None];
        foot_segments.push(feet.map(|f| f.map(|f| (xy(&f.heel_in_world), xy(&f.toe_in_world)))));
        for side in Side::BOTH {
            let i = side.index();
            let Some(f) = feet[i] else {
                continue;
            };
            let (all_in, under) = plates_under(f);
            if !all_in {
                continue;
            }
            let other = feet[1 - i];
            let other_touch = touching(other);
            let seg = (xy(&f.heel_in_world), xy(&f.toe_in_world));
            let mut contact = false;
            let mut unknown = false;
            let mut plate_used = None;
            for &j in &under {
                if !loaded.get(j).copied().unwrap_or(false) {
                    continue;
                }
                if !other_touch.contains(&j) {
                    contact = true;
                    plate_used = plate_used.or(Some(j));
                    continue;
                }
                let mine = cops.get(j).copied().flatten().map(|c| {
                    let d_self = segment_distance(&seg.0, &seg.1, &c);
                    let d_other = other
                        .map(|o| segment_distance(&xy(&o.heel_in_world), &xy(&o.toe_in_world), &c))
                        .unwrap_or(0.0);
                    (d_self <= opts.cop_radius_m, d_other <= opts.cop_radius_m)
                });
                match mine {
                    Some((true, false)) => {
                        contact = true;
                        plate_used = plate_used.or(Some(j));
                    }
                    _ => unknown = true,
                }
            }
            by_plate[i] = plate_used;
            out[i] = if contact {
                Some(true)
            } else if unknown {
                None
            } else {
                Some(false)
            };
        }
        per_frame.push(out);
        contact_plate.push(by_plate);
    }
    let contacts = plate_contacts(
        plates,
        world_from_lab,
        start_time_s,
        opts,
        &contact_plate,
        &foot_segments,
        clip.rate_hz,
    );
    GroundTruthContacts {
        per_frame,
        rate_hz: clip.rate_hz,
        options: *opts,
        contacts,
        contact_plate,
    }
}

fn plate_contacts(
    plates: &PlateSet,
    world_from_lab: &Iso3,
    start_time_s: f64,
    opts: &GroundTruthOptions,
    contact_plate: &[[Option<usize>; 2]],
    foot_segments: &[[Option<(Vec2, Vec2)>; 2]],
    clip_rate_hz: f64,
) -> Vec<PlateContact> {
    let mut out = Vec::new();
    let thr = opts.threshold_n;
    for (j, p) in plates.plates.iter().enumerate() {
        let v = &p.vertical_force_n;
        let n = v.len();
        let mut s = 0;
        while s < n {
            if v.get(s).copied().unwrap_or(0.0) <= thr {
                s += 1;
                continue;
            }
            let start = s;
            let mut peak = 0.0f64;
            while s < n && v.get(s).copied().unwrap_or(0.0) > thr {
                peak = peak.max(v.get(s).copied().unwrap_or(0.0));
                s += 1;
            }
            let end = s; // first sample at or below the threshold (or n)
            let cross = |a: usize, b: usize| -> f64 {
                let (va, vb) = (
                    v.get(a).copied().unwrap_or(0.0),
                    v.get(b).copied().unwrap_or(0.0),
                );
                let d = vb - va;
                let frac = if d.abs() > 1e-12 {
                    ((thr - va) / d).clamp(0.0, 1.0)
                } else {
                    0.5
                };
                (a as f64 + frac) / plates.rate_hz
            };
            let on_t_s = if start == 0 {
                0.0
            } else {
                cross(start - 1, start)
            } - start_time_s;
            let off_t_s = if end >= n {
                (n - 1) as f64 / plates.rate_hz
            } else {
                cross(end - 1, end)
            } - start_time_s;
            // Foot: the one the per-frame ground truth attributes this plate to over the
            // interval (majority); failing that, the foot nearest to the centre of pressure
            // (within `cop_radius_m`, median over the interval's frames).
            let k0 = (on_t_s * clip_rate_hz).ceil().max(0.0) as usize;
            let k1 = (off_t_s * clip_rate_hz).floor().max(0.0) as usize;
            let mut votes = [0usize; 2];
            for f in contact_plate.iter().take(k1 + 1).skip(k0) {
                for (i, v) in f.iter().enumerate() {
                    if *v == Some(j) {
                        votes[i] += 1;
                    }
                }
            }
            let mut side = match (votes[0], votes[1]) {
                (l, r) if l > r => Some(Side::Left),
                (l, r) if r > l => Some(Side::Right),
                _ => None,
            };
            if side.is_none() {
                let mut d: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
                for k in k0..=k1 {
                    let x = (start_time_s + k as f64 / clip_rate_hz) * plates.rate_hz;
                    let cop = p.cop_in_lab.as_ref().and_then(|c| {
                        c.get(x.round().max(0.0) as usize)
                            .copied()
                            .flatten()
                            .map(|v| xy(&(world_from_lab * na::Point3::from(v)).coords))
                    });
                    let (Some(cop), Some(segs)) = (cop, foot_segments.get(k)) else {
                        continue;
                    };
                    for (i, sg) in segs.iter().enumerate() {
                        if let Some((a, b)) = sg {
                            d[i].push(segment_distance(a, b, &cop));
                        }
                    }
                }
                let med = |v: &mut Vec<f64>| -> f64 {
                    v.sort_by(f64::total_cmp);
                    v.get(v.len() / 2).copied().unwrap_or(f64::INFINITY)
                };
                let (dl, dr) = (med(&mut d[0]), med(&mut d[1]));
                side = if dl <= opts.cop_radius_m && dl < dr {
                    Some(Side::Left)
                } else if dr <= opts.cop_radius_m && dr < dl {
                    Some(Side::Right)
                } else {
                    None
                };
            }
            out.push(PlateContact {
                plate: j,
                side,
                on_t_s,
                off_t_s,
                starts_at_trial_start: start == 0,
                ends_at_trial_end: end >= n,
                peak_force_n: peak,
            });
        }
    }
    out.sort_by(|a, b| a.on_t_s.total_cmp(&b.on_t_s));
    out
}

/// Loads a gait trial: a `.c3d` file, or a `.trc` file with its `.forces` file (same stem).
pub fn load_gait_trial(
    path: impl AsRef<Path>,
    opts: &GroundTruthOptions,
) -> Result<GaitTrial, ForcePlateError> {
    let path = path.as_ref();
    let name = path.display().to_string();
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let markers_err = |source| ForcePlateError::Markers {
        path: name.clone(),
        source,
    };
    let (mc, plates): (MarkerClip, PlateSet) = match ext.as_str() {
        "c3d" => {
            let file = c3d::read_file(path)?;
            let mc = markers::clip_from_markers(&file.marker_set(), &MarkerClipOptions::default())
                .map_err(markers_err)?;
            let plates = plates_from_c3d(&file, mc.up_axis.vector())?;
            (mc, plates)
        }
        "trc" => {
            let file = trc::read_file(path)?;
            let mc = markers::clip_from_markers(&file.marker_set(), &MarkerClipOptions::default())
                .map_err(markers_err)?;
            let forces = trc::read_forces(path.with_extension("forces"))?;
            let plates = plates_from_forces(&forces, mc.up_axis.vector(), BMCLAB_PLATE_SIZE_M)?;
            (mc, plates)
        }
        _ => return Err(ForcePlateError::UnsupportedFile { path: name }),
    };
    if plates.plates.is_empty() {
        return Err(ForcePlateError::NoPlates { path: name });
    }
    let truth = ground_truth(
        &mc.clip,
        &mc.world_from_lab,
        mc.start_time_s(),
        &plates,
        opts,
    );
    Ok(GaitTrial {
        start_time_s: mc.start_time_s(),
        clip: mc.clip,
        world_from_lab: mc.world_from_lab,
        plates,
        truth,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data_file(rel: &str) -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/data/gait_forceplate")
            .join(rel)
    }

    #[test]
    fn polygon_distance() {
        let sq = [
            Vec2::new(1.0, 1.0),
            Vec2::new(-1.0, 1.0),
            Vec2::new(-1.0, -1.0),
            Vec2::new(1.0, -1.0),
        ];
        assert!((inside_distance(&sq, &Vec2::new(0.0, 0.0)) - 1.0).abs() < 1e-12);
        assert!((inside_distance(&sq, &Vec2::new(0.5, 0.0)) - 0.5).abs() < 1e-12);
        assert!(inside_distance(&sq, &Vec2::new(1.5, 0.0)) < 0.0);
        let mut rev = sq;
        rev.reverse();
        assert!((inside_distance(&rev, &Vec2::new(0.5, 0.0)) - 0.5).abs() < 1e-12);
    }

    fn report(name: &str, t: &GaitTrial) {
        let known = t.truth.known_frames();
        let on: [usize; 2] = {
            let mut n = [0; 2];
            for f in &t.truth.per_frame {
                for i in 0..2 {
                    if f[i] == Some(true) {
                        n[i] += 1;
                    }
                }
            }
            n
        };
        eprintln!(
            "{name}: frames {} known L {} R {} contact L {} R {}",
            t.truth.per_frame.len(),
            known[0],
            known[1],
            on[0],
            on[1]
        );
        for c in &t.truth.contacts {
            eprintln!(
                "  plate {} {:?} {:.3}-{:.3} s peak {:.0} N start {} end {}",
                t.plates.plates[c.plate].number,
                c.side,
                c.on_t_s,
                c.off_t_s,
                c.peak_force_n,
                c.starts_at_trial_start,
                c.ends_at_trial_end
            );
        }
    }

    /// Median distance (m) of a plate's centre of pressure to the heel-toe segment of the
    /// foot the contact is attributed to, over the frames that foot is on the plate.
    fn cop_to_foot_m(t: &GaitTrial, c: &PlateContact) -> Option<f64> {
        let side = c.side?;
        let plate = &t.plates.plates[c.plate];
        let cops = plate.cop_in_lab.as_ref()?;
        let mut d = Vec::new();
        for (k, f) in t.clip.frames.iter().enumerate() {
            if t.truth.contact_plate[k][side.index()] != Some(c.plate) {
                continue;
            }
            let x =
                ((t.start_time_s + k as f64 / t.clip.rate_hz) * t.plates.rate_hz).round() as usize;
            let (Some(Some(cop)), Some(fp)) = (cops.get(x), f.foot(side)) else {
                continue;
            };
            let cop = xy(&(t.world_from_lab * na::Point3::from(*cop)).coords);
            d.push(segment_distance(
                &xy(&fp.heel_in_world),
                &xy(&fp.toe_in_world),
                &cop,
            ));
        }
        d.sort_by(f64::total_cmp);
        d.get(d.len() / 2).copied()
    }

    fn check_cops(t: &GaitTrial) {
        for c in &t.truth.contacts {
            if let Some(d) = cop_to_foot_m(t, c) {
                eprintln!("  plate {} COP to foot median {:.3} m", c.plate + 1, d);
                assert!(d < 0.04, "COP {d} m from the foot on plate {}", c.plate + 1);
            }
        }
    }

    fn trial(rel: &str) -> GaitTrial {
        let t = load_gait_trial(data_file(rel), &GroundTruthOptions::default()).unwrap();
        check_cops(&t);
        t
    }

    #[test]
    fn bmclab_walk1() {
        let t = trial("bmclab/walk1.trc");
        report("walk1", &t);
        assert_eq!(t.truth.per_frame.len(), 364);
        // Plates 6, 5, 3, 4 each take one foot contact, alternating feet.
        let sides: Vec<(usize, Option<Side>)> = t
            .truth
            .contacts
            .iter()
            .map(|c| (t.plates.plates[c.plate].number, c.side))
            .collect();
        assert_eq!(sides.len(), 4, "{sides:?}");
        let nums: Vec<usize> = sides.iter().map(|s| s.0).collect();
        assert_eq!(nums, vec![6, 5, 3, 4]);
        assert_eq!(sides[0].1, Some(Side::Left));
        // Single stance on a plate is known for both feet in many frames.
        let known = t.truth.known_frames();
        assert!(known[0] >= 150 && known[1] >= 150, "{known:?}");
        assert!(t.plates.plates.iter().all(|p| !p.sign_flipped));
        for w in sides.windows(2) {
            assert!(
                w[0].1.is_some() && w[1].1.is_some() && w[0].1 != w[1].1,
                "{sides:?}"
            );
        }
    }

    #[test]
    fn bmclab_walk2() {
        let t = trial("bmclab/walk2.trc");
        report("walk2", &t);
        assert_eq!(t.truth.per_frame.len(), 251);
        let sides: Vec<(usize, Option<Side>)> = t
            .truth
            .contacts
            .iter()
            .map(|c| (t.plates.plates[c.plate].number, c.side))
            .collect();
        // The last contact (plate 4, from 1.58 s to the end) lands at the plate's edge, so
        // the foot is not wholly over it: no attribution.
        assert_eq!(
            sides,
            vec![
                (6, Some(Side::Right)),
                (5, Some(Side::Left)),
                (3, Some(Side::Right)),
                (4, None)
            ]
        );
    }

    /// One 0.6 x 0.4 m plate at the origin (Z-up lab), two feet, hand-made force.
    #[test]
    fn synthetic_plate_logic() {
        use crate::mocap::skeleton::{ClipMeta, HumanFrame};
        let foot = |x: f64, y: f64| FootPoints {
            heel_in_world: Vec3::new(x - 0.1, y, 0.0),
            toe_in_world: Vec3::new(x + 0.1, y, 0.0),
        };
        // Frame 0: left on the plate, unloaded; right off the plate.
        // Frame 1: left on the plate, loaded, right far away -> left true.
        // Frame 2: both over the plate, COP under the left -> left true, right unknown.
        // Frame 3: both over the plate, COP between them -> both unknown.
        // Frame 4: left off the plate (toe out) -> unknown.
        let feet = [
            [Some(foot(0.0, 0.1)), Some(foot(1.0, -0.1))],
            [Some(foot(0.0, 0.1)), Some(foot(1.0, -0.1))],
            [Some(foot(0.0, 0.1)), Some(foot(0.0, -0.1))],
            [Some(foot(0.0, 0.1)), Some(foot(0.0, -0.1))],
            [Some(foot(0.25, 0.1)), None],
        ];
        let frames = feet
            .iter()
            .enumerate()
            .map(|(k, f)| {
                let mut h = HumanFrame::empty(k as f64 * 0.1);
                h.feet = *f;
                h
            })
            .collect();
        let clip = HumanClip {
            meta: ClipMeta::in_metres("test", "synthetic", "markers"),
            rate_hz: 10.0,
            frames,
            contacts: None,
        };
        let plates = PlateSet {
            source: "synthetic".into(),
            rate_hz: 10.0,
            up_in_lab: Vec3::z(),
            plates: vec![Plate {
                number: 1,
                corners_in_lab: [
                    Vec3::new(0.3, 0.2, 0.0),
                    Vec3::new(-0.3, 0.2, 0.0),
                    Vec3::new(-0.3, -0.2, 0.0),
                    Vec3::new(0.3, -0.2, 0.0),
                ],
                outline: OutlineSource::C3dCorners,
                vertical_force_n: vec![0.0, 700.0, 700.0, 700.0, 0.0],
                cop_in_lab: Some(vec![
                    None,
                    Some(Vec3::new(0.0, 0.1, 0.0)),
                    Some(Vec3::new(0.05, 0.1, 0.0)),
                    Some(Vec3::new(0.0, 0.0, 0.0)),
                    None,
                ]),
                sign_flipped: false,
                baseline_n: 0.0,
            }],
        };
        let t = ground_truth(
            &clip,
            &Iso3::identity(),
            0.0,
            &plates,
            &GroundTruthOptions::default(),
        );
        assert_eq!(
            t.per_frame,
            vec![
                [Some(false), None],
                [Some(true), None],
                [Some(true), None],
                [None, None],
                [None, None],
            ]
        );
        assert_eq!(t.contact_plate[1], [Some(0), None]);
        assert_eq!(t.known_frames(), [3, 0]);
        assert_eq!(t.contacts.len(), 1);
        assert_eq!(t.contacts[0].side, Some(Side::Left));
        // Threshold crossing at 20 N between samples 0 and 1.
        assert!((t.contacts[0].on_t_s - 0.1 * 20.0 / 700.0).abs() < 1e-9);
        let s = t.score(&[
            [false, false],
            [true, true],
            [false, true],
            [true, true],
            [true, true],
        ]);
        assert_eq!((s.scored, s.agree), (3, 2));
        assert_eq!(t.mask()[0], [true, false]);
    }

    #[test]
    fn bmclab_gait_c3d() {
        let t = trial("bmclab/Gait.c3d");
        report("Gait.c3d", &t);
        // Markers exist in frames 133..=326 only; the clip keeps those.
        assert_eq!(t.truth.per_frame.len(), 194);
        assert!((t.start_time_s - 1.33).abs() < 1e-9);
        let sides: Vec<Option<Side>> = t.truth.contacts.iter().map(|c| c.side).collect();
        assert_eq!(sides, vec![Some(Side::Right), Some(Side::Left)]);
        assert!(t.plates.plates.iter().all(|p| !p.sign_flipped));
        // Plate 2 has a ~16 N offset removed by the ZERO baseline (frames 1-10).
        let b = t.plates.plates[1].baseline_n;
        assert!((15.0..17.0).contains(&b.abs()), "{b}");
        let known = t.truth.known_frames();
        assert!(known[0] >= 60 && known[1] >= 60, "{known:?}");
        assert!(t.plates.plates.iter().all(|p| !p.sign_flipped));
    }

    #[test]
    fn biomechzoo_c3d() {
        let t = trial("biomechzoo/HC030A05.c3d");
        report("HC030A05", &t);
        assert_eq!(t.truth.per_frame.len(), 197);
        let sides: Vec<Option<Side>> = t.truth.contacts.iter().map(|c| c.side).collect();
        assert_eq!(sides, vec![Some(Side::Right), Some(Side::Left)]);
        // Peak vertical force ~500 N (SOURCES.md), contacts ~0.6 s long.
        for c in &t.truth.contacts {
            assert!(
                (450.0..550.0).contains(&c.peak_force_n),
                "{}",
                c.peak_force_n
            );
            assert!((0.5..0.7).contains(&(c.off_t_s - c.on_t_s)));
        }
        let known = t.truth.known_frames();
        assert!(known[0] >= 60 && known[1] >= 60, "{known:?}");
    }
}
