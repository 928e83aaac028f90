//! Builds the [`ViewScene`]s of the 3D area from the workbench state: the human
//! skeleton (bones between segment origins, joint spheres, head), the robot's generated
//! link shapes, contact patches of the supporting feet, the support polygon (convex hull
//! of the supporting feet; the robot's from the simulator), ZMP/CoM markers with fading
//! traces, blob shadows, and the HMM overlay (state mean pose ghost, GMR-predicted foot
//! paths, predicted swing-foot target).
//!
//! Colours come from [`crate::theme`]. Positions are world metres, Z up.

use glam::Vec3;
use mimic_core::mocap::skeleton::SideSegments;
use mimic_core::mocap::skeleton::{FootPoints, HumanFrame, Segment, Side};

use super::gpu::linear_from_srgba;
use super::scene::{FrameSpec, SceneStyle, ViewScene, ViewSpec};
use crate::robot_view::{link_shapes, LinkShape, RobotLinkPose, RobotView};
use crate::state::{Trace, Traces, ViewLayout, WorkbenchState};
use crate::theme;

/// Foot half width used for contact patches and the support polygon, metres.
pub const FOOT_HALF_WIDTH_M: f64 = 0.05;

fn v3(p: &mimic_core::spatial::Vec3) -> Vec3 {
    Vec3::new(p.x as f32, p.y as f32, p.z as f32)
}

fn segment_color(s: Segment) -> [u8; 4] {
    let n = s.name();
    if n.starts_with("Left") {
        theme::HUMAN_LEFT
    } else if n.starts_with("Right") {
        theme::HUMAN_RIGHT
    } else {
        theme::HUMAN_CENTRE
    }
}

/// Adds the human skeleton at `frame`, shifted by `offset` (overlay layouts).
pub fn add_human(
    scene: &mut ViewScene,
    frame: &HumanFrame,
    support: [bool; 2],
    selected: Option<Segment>,
    offset: Vec3,
) {
    let pos = |s: Segment| frame.position(s).map(|p| v3(&p) + offset);
    for s in Segment::ALL {
        let Some(p) = pos(s) else { continue };
        let mut color = segment_color(s);
        if selected == Some(s) {
            color = theme::SELECTED;
        }
        let color = linear_from_srgba(color);
        let spine = matches!(
            s,
            Segment::L5 | Segment::L3 | Segment::T12 | Segment::T8 | Segment::Neck
        );
        let radius = if spine { 0.04 } else { 0.03 };
        // Bone to the nearest present ancestor (sources may lack L5, T12, …).
        let mut up = s.parent();
        while let Some(a) = up {
            if let Some(parent) = pos(a) {
                scene.bone(parent, p, radius, color);
                break;
            }
            up = a.parent();
        }
        scene.sphere(p, radius * 1.25, linear_from_srgba(theme::HUMAN_JOINT));
    }
    // Ends the skeleton does not carry as segments: head, hands, toes, heels.
    let extend = |from: Segment, to: Segment, len_m: f32| -> Option<(Vec3, Vec3)> {
        let a = pos(from)?;
        let b = pos(to)?;
        let d = (b - a).try_normalize()?;
        Some((b, b + d * len_m))
    };
    if let Some((neck, dir_end)) = extend(Segment::Neck, Segment::Head, 0.11) {
        scene.sphere(dir_end, 0.1, linear_from_srgba(theme::HUMAN_CENTRE));
        scene.bone(neck, dir_end, 0.035, linear_from_srgba(theme::HUMAN_CENTRE));
    }
    for (fore, hand) in [
        (Segment::LeftForeArm, Segment::LeftHand),
        (Segment::RightForeArm, Segment::RightHand),
    ] {
        if let Some((a, b)) = extend(fore, hand, 0.09) {
            scene.bone(a, b, 0.028, linear_from_srgba(segment_color(hand)));
        }
    }
    for side in Side::BOTH {
        let Some(f) = frame.foot(side) else { continue };
        let c = linear_from_srgba(segment_color(side.foot()));
        let heel = v3(&f.heel_in_world) + offset;
        let toe = v3(&f.toe_in_world) + offset;
        if let Some(t) = pos(side.toe()) {
            if (toe - t).length() > 0.01 {
                scene.bone(t, toe, 0.025, c);
            }
        }
        if let Some(ankle) = pos(side.foot()) {
            if (heel - ankle).length() > 0.01 {
                scene.bone(ankle, heel, 0.025, c);
            }
        }
    }
    // Shadows and contact patches.
    if let Some(p) = pos(Segment::Pelvis) {
        scene.blob([p.x, p.y], 0.38, 0.35);
    }
    for side in Side::BOTH {
        let Some(f) = frame.foot(side) else { continue };
        let c = f.centre_in_world();
        let h = f.min_height_m().max(0.0) as f32;
        scene.blob(
            [c.x as f32 + offset.x, c.y as f32 + offset.y],
            0.14 + h * 0.3,
            (0.55 * (1.0 - h / 0.4)).max(0.1),
        );
        if support[side.index()] {
            let color = match side {
                Side::Left => theme::CONTACT_LEFT,
                Side::Right => theme::CONTACT_RIGHT,
            };
            let corners = foot_corners(f, offset);
            scene.ground_polygon(&corners, 0.001, linear_from_srgba(color));
        }
    }
    let mut hull = Vec::with_capacity(8);
    support_polygon(frame, support, offset, &mut hull);
    if hull.len() >= 3 {
        scene.ground_polygon(&hull, 0.0, linear_from_srgba(theme::SUPPORT_FILL));
        scene.ground_outline(&hull, 0.012, 0.002, linear_from_srgba(theme::SUPPORT_EDGE));
    }
}

/// Corners of a foot's ground rectangle (heel→toe with [`FOOT_HALF_WIDTH_M`]).
pub fn foot_corners(f: &FootPoints, offset: Vec3) -> [[f32; 2]; 4] {
    let heel = v3(&f.heel_in_world) + offset;
    let toe = v3(&f.toe_in_world) + offset;
    let d = Vec3::new(toe.x - heel.x, toe.y - heel.y, 0.0);
    let d = d.try_normalize().unwrap_or(Vec3::X);
    let s = Vec3::new(-d.y, d.x, 0.0) * FOOT_HALF_WIDTH_M as f32;
    let heel = heel - d * 0.03;
    let toe = toe + d * 0.02;
    [
        [heel.x - s.x, heel.y - s.y],
        [toe.x - s.x, toe.y - s.y],
        [toe.x + s.x, toe.y + s.y],
        [heel.x + s.x, heel.y + s.y],
    ]
}

/// Convex hull of the supporting feet's rectangles (counter-clockwise) into `out`.
pub fn support_polygon(
    frame: &HumanFrame,
    support: [bool; 2],
    offset: Vec3,
    out: &mut Vec<[f32; 2]>,
) {
    out.clear();
    let mut pts: Vec<[f32; 2]> = Vec::with_capacity(8);
    for side in Side::BOTH {
        if !support[side.index()] {
            continue;
        }
        if let Some(f) = frame.foot(side) {
            pts.extend_from_slice(&foot_corners(f, offset));
        }
    }
    convex_hull(&mut pts, out);
}

/// Andrew's monotone chain; `out` gets the hull counter-clockwise without repeats.
pub fn convex_hull(pts: &mut [[f32; 2]], out: &mut Vec<[f32; 2]>) {
    out.clear();
    if pts.len() < 3 {
        out.extend_from_slice(pts);
        return;
    }
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    let cross = |o: [f32; 2], a: [f32; 2], b: [f32; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    for pass in 0..2 {
        let start = out.len();
        let iter: Box<dyn Iterator<Item = &[f32; 2]>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for &p in iter {
            while out.len() >= start + 2 {
                let n = out.len();
                if cross(out[n - 2], out[n - 1], p) <= 0.0 {
                    out.pop();
                } else {
                    break;
                }
            }
            out.push(p);
        }
        out.pop();
    }
}

/// Adds the robot's generated geometry (see [`crate::robot_view`]), shifted by `offset`:
/// white shells, capsules and balls, grey joints, an accent on the chest.
pub fn add_robot(
    scene: &mut ViewScene,
    robot: &RobotView,
    offset: Vec3,
    shapes: &mut Vec<(usize, LinkShape)>,
) {
    link_shapes(&robot.links, shapes);
    let colors = RobotColors {
        body: linear_from_srgba(theme::ROBOT_BODY),
        joint: linear_from_srgba(theme::ROBOT_JOINT),
        accent: linear_from_srgba(theme::ROBOT_ACCENT),
    };
    for (i, shape) in shapes.iter() {
        let Some(link) = robot.links.get(*i) else {
            continue;
        };
        add_link_shape(scene, link, shape, offset, &colors);
    }
    for (i, l) in robot.links.iter().enumerate() {
        if !l.movable || l.name.contains("Finger") || l.name.contains("Thumb") {
            continue;
        }
        // A joint ball slightly larger than the capsule it joins.
        let r = shapes
            .iter()
            .filter_map(|(k, s)| match s {
                LinkShape::Capsule { radius_m, .. } if *k == i => Some(*radius_m),
                _ => None,
            })
            .fold(0.0, f64::max);
        let p = v3(&l.world_from_link.translation.vector) + offset;
        let radius = if r > 0.0 { 1.08 * r as f32 } else { 0.018 };
        scene.sphere(p, radius, colors.joint);
    }
    let c = robot.centre_in_world();
    scene.blob([c[0] + offset.x, c[1] + offset.y], 0.16, 0.4);
}

struct RobotColors {
    body: [f32; 4],
    joint: [f32; 4],
    accent: [f32; 4],
}

fn link_axes(r: &nalgebra::UnitQuaternion<f64>) -> [Vec3; 3] {
    let m = r.to_rotation_matrix();
    let m = m.matrix();
    [
        Vec3::new(m[(0, 0)] as f32, m[(1, 0)] as f32, m[(2, 0)] as f32),
        Vec3::new(m[(0, 1)] as f32, m[(1, 1)] as f32, m[(2, 1)] as f32),
        Vec3::new(m[(0, 2)] as f32, m[(1, 2)] as f32, m[(2, 2)] as f32),
    ]
}

fn add_link_shape(
    scene: &mut ViewScene,
    link: &RobotLinkPose,
    shape: &LinkShape,
    offset: Vec3,
    colors: &RobotColors,
) {
    let iso = &link.world_from_link;
    let at =
        |p: &mimic_core::spatial::Vec3| v3(&(iso * nalgebra::Point3::from(*p)).coords) + offset;
    match shape {
        LinkShape::Shell {
            centre_in_link,
            half_extents_m,
            round_m,
        } => {
            let axes = link_axes(&iso.rotation);
            let c = at(centre_in_link);
            let h = v3(half_extents_m);
            let r = *round_m as f32;
            // The core box, inset by the rounding on x and y, and a cylinder on each of its
            // four vertical edges: a shell with rounded corners.
            let inner = Vec3::new((h.x - r).max(0.0), (h.y - r).max(0.0), h.z);
            scene.oriented_box(c, axes, Vec3::new(h.x, inner.y, h.z), colors.body);
            scene.oriented_box(c, axes, Vec3::new(inner.x, h.y, h.z), colors.body);
            for (sx, sy) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                let e = c + axes[0] * (sx * inner.x) + axes[1] * (sy * inner.y);
                scene.bone(e - axes[2] * h.z, e + axes[2] * h.z, r, colors.body);
            }
            // The torso's accent: a chest plate in front, high up (a tall shell).
            if h.z > 2.0 * h.x {
                let front = c + axes[0] * (h.x + 0.002) + axes[2] * (0.45 * h.z);
                scene.oriented_box(
                    front,
                    axes,
                    Vec3::new(0.003, 0.45 * h.y, 0.22 * h.z),
                    colors.accent,
                );
            }
        }
        LinkShape::Capsule {
            end_in_link,
            radius_m,
        } => {
            let a = v3(&iso.translation.vector) + offset;
            let b = at(end_in_link);
            let r = *radius_m as f32;
            scene.bone(a, b, r, colors.body);
            scene.sphere(a, r, colors.body);
            scene.sphere(b, r, colors.body);
        }
        LinkShape::Sphere {
            centre_in_link,
            radius_m,
        } => {
            let c = at(centre_in_link);
            let r = *radius_m as f32;
            scene.sphere(c, r, colors.body);
            if r > 0.04 {
                // A head: the accent band of the eyes, in front.
                let axes = link_axes(&iso.rotation);
                scene.oriented_box(
                    c + axes[0] * (0.86 * r),
                    axes,
                    Vec3::new(0.2 * r, 0.62 * r, 0.14 * r),
                    colors.accent,
                );
            }
        }
    }
}

/// Adds ZMP/CoM markers at the newest point and fading ground traces.
pub fn add_traces(scene: &mut ViewScene, traces: &Traces, offset: Vec3) {
    for (trace, color, marker_z) in [
        (&traces.zmp_desired, theme::ZMP_DESIRED, None),
        (&traces.zmp_measured, theme::ZMP_MEASURED, None),
        (&traces.com, theme::COM, Some(())),
    ] {
        add_trace(
            scene,
            trace,
            linear_from_srgba(color),
            offset,
            marker_z.is_some(),
        );
    }
}

fn add_trace(scene: &mut ViewScene, trace: &Trace, color: [f32; 4], offset: Vec3, marker_3d: bool) {
    let n = trace.points.len();
    if n == 0 {
        return;
    }
    let fade = |i: usize| {
        let a = (i + 1) as f32 / n as f32;
        [
            color[0],
            color[1],
            color[2],
            color[3] * (0.15 + 0.85 * a * a),
        ]
    };
    for (i, (a, b)) in trace
        .points
        .iter()
        .zip(trace.points.iter().skip(1))
        .enumerate()
    {
        scene.ground_segment(
            [a[1] as f32 + offset.x, a[2] as f32 + offset.y],
            [b[1] as f32 + offset.x, b[2] as f32 + offset.y],
            0.025,
            0.004,
            fade(i),
            fade(i + 1),
        );
    }
    if let Some(last) = trace.points.back() {
        let xy = [last[1] as f32 + offset.x, last[2] as f32 + offset.y];
        scene.ground_disc(xy, 0.035, 0.005, color);
        if marker_3d {
            scene.sphere(
                Vec3::new(xy[0], xy[1], last[3] as f32 + offset.z),
                0.025,
                color,
            );
        }
    }
}

/// Index of a named feature of the primitives' feature set.
fn feature(names: &[String], name: &str) -> Option<usize> {
    names.iter().position(|n| n == name)
}

/// Feature `base` in metres: `base_m` of the `walking` sets, or `base_leg` of
/// `walking-normalised` times the human's leg length `leg_m`.
fn feature_m(
    names: &[String],
    x: &dyn Fn(usize) -> Option<f64>,
    base: &str,
    leg_m: f64,
) -> Option<f32> {
    let metres = |suffix: &str| {
        names
            .iter()
            .position(|n| n.strip_suffix(suffix) == Some(base))
    };
    let v = match metres("_m") {
        Some(i) => x(i)?,
        None => x(metres("_leg")?)? * leg_m,
    };
    Some(v as f32)
}

/// Feet (left, right) and pelvis in the world from a walking feature vector (for
/// `walking-normalised`, scaled by the human's leg length `leg_m`), placed at the human's
/// pelvis `origin` (x, y) with heading `yaw`; `advance_m` moves the pelvis along the
/// heading.
fn pose_from_features(
    names: &[String],
    x: &dyn Fn(usize) -> Option<f64>,
    origin: Vec3,
    (yaw, leg_m): (f32, f64),
    advance_m: f32,
) -> Option<[Vec3; 3]> {
    let get = |n: &str| feature_m(names, x, n, leg_m);
    let pz = get("pelvis_z")?;
    let (s, c) = yaw.sin_cos();
    let pelvis = Vec3::new(origin.x + c * advance_m, origin.y + s * advance_m, pz);
    let foot = |px: &str, py: &str, pz: &str| -> Option<Vec3> {
        let (fx, fy, fz) = (get(px)?, get(py)?, get(pz)?);
        Some(pelvis + Vec3::new(c * fx - s * fy, s * fx + c * fy, fz))
    };
    Some([
        foot("lfoot_x", "lfoot_y", "lfoot_z")?,
        foot("rfoot_x", "rfoot_y", "rfoot_z")?,
        pelvis,
    ])
}

/// Adds the HMM overlay at the playhead: the mean pose of the selected (or current
/// Viterbi) state as a translucent ghost at the human's pelvis, the GMR-predicted foot
/// paths over the prediction horizon, and the predicted swing-foot target (where the
/// predicted next touchdown puts the swinging foot).
pub fn add_hmm_overlay(scene: &mut ViewScene, state: &WorkbenchState, offset: Vec3) {
    let Some(h) = state.analysis.hmm.as_ref() else {
        return;
    };
    let Some(frame) = state.human_frame.as_ref() else {
        return;
    };
    let Some(pelvis) = frame.pose(Segment::Pelvis) else {
        return;
    };
    let t = state.playback.t_s;
    let Some(i) = h.frame_at(t) else { return };
    let Some(fp) = h.frames.get(i) else { return };
    let yaw = mimic_core::spatial::heading_rad(&pelvis.rotation) as f32;
    let leg_m = mimic_core::primitives::features::leg_length_m(frame)
        .unwrap_or(mimic_core::primitives::features::DEFAULT_LEG_LENGTH_M);
    let origin = v3(&pelvis.translation.vector) + offset;
    let primitive = state.hmm_primitive.unwrap_or(fp.primitive);
    let Some(p) = h.db.primitives().get(primitive) else {
        return;
    };
    let names = &p.meta().feature_names;
    // Ghost of the state's mean pose.
    let k = state.hmm_state.unwrap_or(fp.state);
    if let Some(mean) = p.hmm().means().get(k) {
        let x = |j: usize| mean.get(j).copied();
        if let Some([l, r, pz]) = pose_from_features(names, &x, origin, (yaw, leg_m), 0.0) {
            let c = linear_from_srgba(theme::GHOST);
            scene.sphere(pz, 0.06, c);
            scene.bone(pz, l, 0.022, c);
            scene.bone(pz, r, 0.022, c);
            scene.sphere(l, 0.045, c);
            scene.sphere(r, 0.045, c);
        }
    }
    // GMR prediction of the recognised primitive: foot paths over the horizon.
    if fp.primitive != primitive || !fp.valid {
        return;
    }
    let Some(traj) = h.trajectory(i) else { return };
    let dim = h.dim;
    let dt = h.trajectory_dt_s as f32;
    // Speed in m/s (`walking`) or leg lengths per second (`walking-normalised`).
    let speed = feature(names, "pelvis_speed_m_s")
        .map(|i| (i, 1.0))
        .or_else(|| feature(names, "pelvis_speed_leg_per_s").map(|i| (i, leg_m as f32)));
    let mut advance = 0.0f32;
    let path = linear_from_srgba(theme::GMR_PATH);
    let mut feet_at: Vec<[Vec3; 2]> = Vec::with_capacity(h.steps);
    for j in 0..h.steps {
        let Some(row) = traj.get(j * dim..(j + 1) * dim) else {
            break;
        };
        let v = speed
            .and_then(|(s, k)| row.get(s).map(|v| v * k))
            .unwrap_or(0.0);
        advance += v.max(0.0) * dt;
        let x = |f: usize| row.get(f).map(|v| f64::from(*v));
        let Some([l, r, _]) = pose_from_features(names, &x, origin, (yaw, leg_m), advance) else {
            break;
        };
        feet_at.push([l, r]);
        if j % 3 == 2 {
            let a = 1.0 - j as f32 / h.steps as f32;
            let c = [path[0], path[1], path[2], path[3] * (0.25 + 0.75 * a)];
            scene.sphere(l, 0.014, c);
            scene.sphere(r, 0.014, c);
        }
    }
    // Swing-foot target: the next predicted touchdown (single → double support).
    if let Some(c) = fp
        .changes
        .iter()
        .find(|c| c.to == mimic_core::mocap::stance::Stance::DS && c.from != c.to)
    {
        let step = ((c.ahead_s as f32 / dt).round() as usize).saturating_sub(1);
        let swing = match c.from {
            mimic_core::mocap::stance::Stance::LS => 1,
            _ => 0,
        };
        if let Some(p) = feet_at
            .get(step.min(feet_at.len().saturating_sub(1)))
            .and_then(|f| f.get(swing))
        {
            let col = linear_from_srgba(theme::SWING_TARGET);
            scene.ground_disc([p.x, p.y], 0.06, 0.003, [col[0], col[1], col[2], 0.35]);
            let ring: Vec<[f32; 2]> = (0..16)
                .map(|q| {
                    let a = q as f32 / 16.0 * std::f32::consts::TAU;
                    [p.x + 0.07 * a.cos(), p.y + 0.07 * a.sin()]
                })
                .collect();
            scene.ground_outline(&ring, 0.012, 0.004, col);
        }
    }
}

/// Adds the robot's measured support polygon (simulator), shifted by `offset`.
pub fn add_robot_support(scene: &mut ViewScene, traces: &Traces, offset: Vec3) {
    if traces.robot_support.len() < 3 {
        return;
    }
    let pts: Vec<[f32; 2]> = traces
        .robot_support
        .iter()
        .map(|p| [p[0] + offset.x, p[1] + offset.y])
        .collect();
    scene.ground_polygon(&pts, 0.0, linear_from_srgba(theme::ROBOT_SUPPORT_FILL));
    scene.ground_outline(&pts, 0.008, 0.002, linear_from_srgba(theme::SUPPORT_EDGE));
}

/// Fills the human view's scene (human, its contacts and support polygon; in overlay
/// layout also the robot and traces).
pub fn human_scene(
    state: &WorkbenchState,
    overlay: bool,
    scene: &mut ViewScene,
    shapes: &mut Vec<(usize, LinkShape)>,
) {
    scene.clear();
    let mut centre = [0.0, 0.0];
    if let Some(frame) = state.human_frame.as_ref() {
        let support = state
            .loaded
            .as_ref()
            .and_then(|l| l.observed_at(state.playback.t_s))
            .map_or([false; 2], |(_, s)| s);
        add_human(scene, frame, support, state.selected_segment, Vec3::ZERO);
        if state.show_hmm_overlay {
            add_hmm_overlay(scene, state, Vec3::ZERO);
        }
        if let Some(p) = frame.position(Segment::Pelvis) {
            centre = [p.x as f32, p.y as f32];
        }
    }
    if overlay {
        // The robot stands beside the human, to its right as the camera sees it; its
        // traces move with it.
        let mut off = Vec3::ZERO;
        if let Some(r) = state.robot.as_ref() {
            let c = r.centre_in_world();
            let yaw = state.cameras[0].yaw_rad;
            let right = Vec3::new(-yaw.sin(), yaw.cos(), 0.0) * OVERLAY_SIDE_M;
            off = Vec3::new(centre[0] - c[0] + right.x, centre[1] - c[1] + right.y, 0.0);
            add_robot(scene, r, off, shapes);
        }
        add_robot_support(scene, &state.traces, off);
        add_traces(scene, &state.traces, off);
    }
    scene.ground_centre = snap(centre);
}

/// Fills the robot view's scene.
pub fn robot_scene(
    state: &WorkbenchState,
    scene: &mut ViewScene,
    shapes: &mut Vec<(usize, LinkShape)>,
) {
    scene.clear();
    if let Some(r) = state.robot.as_ref() {
        add_robot(scene, r, Vec3::ZERO, shapes);
        scene.ground_centre = snap(r.centre_in_world());
    }
    add_robot_support(scene, &state.traces, Vec3::ZERO);
    add_traces(scene, &state.traces, Vec3::ZERO);
}

/// How far to the side of the human the overlay view puts the robot, metres.
pub const OVERLAY_SIDE_M: f32 = 0.7;

/// Gap between side-by-side views, pixels.
pub const VIEW_GAP_PX: u32 = 2;

/// Fills `frame` for a target of `size_px` from the state: two views (human | robot)
/// side by side, or one overlay view. Reuses the frame's allocations.
pub fn compose_frame(
    state: &WorkbenchState,
    size_px: [u32; 2],
    frame: &mut FrameSpec,
    shapes: &mut Vec<(usize, LinkShape)>,
) {
    frame.size_px = size_px;
    frame.style = scene_style();
    let [w, h] = size_px;
    let n = match state.layout {
        ViewLayout::SideBySide => 2,
        ViewLayout::Overlay => 1,
    };
    frame.views.truncate(n);
    while frame.views.len() < n {
        frame.views.push(ViewSpec {
            rect_px: [0, 0, 1, 1],
            camera: state.cameras[frame.views.len()],
            scene: ViewScene::default(),
        });
    }
    match state.layout {
        ViewLayout::SideBySide => {
            let left_w = w.saturating_sub(VIEW_GAP_PX) / 2;
            let right_x = left_w + VIEW_GAP_PX;
            let right_w = w.saturating_sub(right_x).max(1);
            if let [human, robot] = frame.views.as_mut_slice() {
                human.rect_px = [0, 0, left_w.max(1), h];
                human.camera = state.cameras[0];
                human_scene(state, false, &mut human.scene, shapes);
                robot.rect_px = [right_x.min(w.saturating_sub(1)), 0, right_w, h];
                robot.camera = state.cameras[1];
                robot_scene(state, &mut robot.scene, shapes);
            }
        }
        ViewLayout::Overlay => {
            if let Some(v) = frame.views.first_mut() {
                v.rect_px = [0, 0, w, h];
                v.camera = state.cameras[0];
                human_scene(state, true, &mut v.scene, shapes);
            }
        }
    }
}

/// The theme's colours for the 3D views.
pub fn scene_style() -> SceneStyle {
    SceneStyle {
        background: linear_from_srgba(theme::BACKGROUND),
        ground: linear_from_srgba(theme::GROUND),
        grid_strength: theme::GRID_STRENGTH,
        grid_cell_m: theme::GRID_CELL_M,
    }
}

/// An empty frame to fill with [`compose_frame`].
pub fn empty_frame() -> FrameSpec {
    FrameSpec {
        size_px: [1, 1],
        style: scene_style(),
        views: Vec::new(),
    }
}

/// Snaps the grid centre to whole metres so the grid does not swim.
fn snap(c: [f32; 2]) -> [f32; 2] {
    [c[0].round(), c[1].round()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_of_two_rectangles() {
        let mut pts = vec![
            [0.0, 0.0],
            [1.0, 0.0],
            [1.0, 1.0],
            [0.0, 1.0],
            [0.5, 0.5],
            [2.0, 0.5],
        ];
        let mut out = Vec::new();
        convex_hull(&mut pts, &mut out);
        assert_eq!(out.len(), 5, "{out:?}");
        assert!(!out.contains(&[0.5, 0.5]));
        // Counter-clockwise: positive area.
        let area: f32 = (0..out.len())
            .map(|i| {
                let a = out[i];
                let b = out[(i + 1) % out.len()];
                a[0] * b[1] - b[0] * a[1]
            })
            .sum();
        assert!(area > 0.0);
    }
}
