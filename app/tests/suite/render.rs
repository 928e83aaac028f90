//! 3D viewport tests through the `--snapshot` path (headless wgpu device, software
//! adapter allowed): fixed session times, side by side and overlay, with content
//! assertions on the pixels (skeleton colours in the human half, grid on the ground,
//! support polygon under the feet, traces when present, the retargeted robot pose, the
//! HMM ghost and GMR path, the simulated loop's ZMP/CoM traces and robot support polygon),
//! plus the binary itself. The PNGs are written under `target/tmp/render/` for review by
//! eye.

#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    reason = "test helpers outside #[test] fns: a failed setup fails the test"
)]

use crate::common::test_state;
use image::RgbaImage;
use mimic_workbench::snapshot::HeadlessRenderer;
use mimic_workbench::state::ViewLayout;
use mimic_workbench::theme;

const SIZE: [u32; 2] = [960, 540];

fn out_dir() -> std::path::PathBuf {
    let d = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("render");
    std::fs::create_dir_all(&d).expect("snapshot dir");
    d
}

fn count(
    img: &RgbaImage,
    x0: u32,
    x1: u32,
    y0: u32,
    y1: u32,
    f: impl Fn([u8; 3]) -> bool,
) -> usize {
    let mut n = 0;
    for y in y0..y1.min(img.height()) {
        for x in x0..x1.min(img.width()) {
            let p = img.get_pixel(x, y).0;
            if f([p[0], p[1], p[2]]) {
                n += 1;
            }
        }
    }
    n
}

fn is_blue(p: [u8; 3]) -> bool {
    let [r, g, b] = p.map(i32::from);
    b > 140 && b > r + 60 && b > g + 10
}
fn is_orange(p: [u8; 3]) -> bool {
    let [r, g, b] = p.map(i32::from);
    r > 150 && r > g + 30 && g > b + 30
}
fn is_background(p: [u8; 3]) -> bool {
    let bg = theme::BACKGROUND;
    p.iter()
        .zip(bg)
        .all(|(a, b)| (i32::from(*a) - i32::from(b)).abs() <= 3)
}

#[test]
fn side_by_side_at_fixed_times() {
    let mut r = HeadlessRenderer::new().expect("a wgpu adapter (Mesa llvmpipe/lavapipe)");
    let mut state = test_state();
    let half = SIZE[0] / 2;
    let mut previous: Option<RgbaImage> = None;
    for t in [0.5, 1.5, 2.5] {
        state.seek(t);
        let img = r.render_state(&state, SIZE).expect("render");
        img.save(out_dir().join(format!("side_by_side_t{t}.png")))
            .expect("png");
        // Left and right limbs of the human, in the human half.
        let blue = count(&img, 0, half, 0, SIZE[1], is_blue);
        let orange = count(&img, 0, half, 0, SIZE[1], is_orange);
        assert!(blue > 150, "t={t}: left-side (blue) bones visible: {blue}");
        assert!(
            orange > 150,
            "t={t}: right-side (orange) bones visible: {orange}"
        );
        // The ground (grid) fills the lower part: hardly any background pixel there.
        let low_bg = count(&img, 0, half, SIZE[1] * 3 / 4, SIZE[1], is_background);
        let low_all = (half * SIZE[1] / 4) as usize;
        assert!(
            low_bg * 10 < low_all,
            "t={t}: ground under the walker ({low_bg}/{low_all} background)"
        );
        // Above the horizon it is background or figure.
        let top_bg = count(&img, 0, half, 0, SIZE[1] / 10, is_background);
        assert!(
            top_bg > (half * SIZE[1] / 10) as usize / 2,
            "t={t}: sky is background"
        );
        if let Some(p) = previous.as_ref() {
            let differing = img.pixels().zip(p.pixels()).filter(|(a, b)| a != b).count();
            assert!(differing > 1000, "t={t}: the pose changed the picture");
        }
        previous = Some(img);
    }
}

#[test]
fn support_polygon_is_drawn_under_the_feet() {
    let mut r = HeadlessRenderer::new().expect("adapter");
    let mut state = test_state();
    // The HMM overlay has green-ish colours of its own: off here.
    state.show_hmm_overlay = false;
    // A time with double support (both feet down).
    let t_ds = state
        .loaded
        .as_ref()
        .and_then(|l| {
            l.observed
                .support
                .iter()
                .position(|s| s[0] && s[1])
                .and_then(|i| l.observed.t_s.get(i).copied())
        })
        .expect("a double-support frame");
    state.seek(t_ds);
    let img = r.render_state(&state, SIZE).expect("render");
    img.save(out_dir().join("support_polygon.png"))
        .expect("png");
    let green = count(&img, 0, SIZE[0] / 2, 0, SIZE[1], |p| {
        let [r, g, b] = p.map(i32::from);
        g > r + 25 && g > b + 10 && g > 70
    });
    assert!(green > 300, "support polygon (green) visible: {green}");
}

#[test]
fn overlay_shows_traces_when_present() {
    let mut r = HeadlessRenderer::new().expect("adapter");
    let mut state = test_state();
    state.layout = ViewLayout::Overlay;
    state.seek(1.0);
    let plain = r.render_state(&state, SIZE).expect("render");
    // A ZMP trace (test data: a straight line along the walking direction).
    for k in 0..100 {
        let a = f64::from(k) / 100.0;
        state.traces.zmp_desired.push(a, [a, 0.3, 0.0]);
    }
    let img = r.render_state(&state, SIZE).expect("render");
    img.save(out_dir().join("overlay_trace.png")).expect("png");
    let yellow = |p: [u8; 3]| {
        let [r, g, b] = p.map(i32::from);
        r > 170 && g > 140 && b < 110
    };
    let before = count(&plain, 0, SIZE[0], 0, SIZE[1], yellow);
    let after = count(&img, 0, SIZE[0], 0, SIZE[1], yellow);
    assert!(
        after > before + 100,
        "trace drawn: {before} → {after} yellow pixels"
    );
}

#[test]
fn snapshot_binary_writes_a_png_with_content() {
    let out = out_dir().join("cli_side_by_side.png");
    let _ = std::fs::remove_file(&out);
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_mimic-workbench"))
        .args(["--clip"])
        .arg(crate::common::clip_path())
        .args(["--snapshot"])
        .arg(&out)
        .args([
            "--time",
            "1.0",
            "--size",
            "640x360",
            "--view",
            "side-by-side",
        ])
        .status()
        .expect("run mimic-workbench");
    assert!(status.success());
    let img = image::open(&out).expect("png").to_rgba8();
    assert_eq!(img.dimensions(), (640, 360));
    let figure = count(&img, 0, 320, 0, 360, |p| is_blue(p) || is_orange(p));
    assert!(figure > 100, "skeleton in the human half: {figure}");
}

fn is_teal(p: [u8; 3]) -> bool {
    // The HMM ghost and GMR path: green and blue high, red lower.
    let [r, g, b] = p.map(i32::from);
    g > 90 && b > 80 && g > r + 25 && (g - b).abs() < 70
}

#[test]
fn the_robot_shows_the_retargeted_pose_and_the_hmm_overlay_draws() {
    let mut r = HeadlessRenderer::new().expect("adapter");
    let mut state = test_state();
    state.seek(1.2);
    let half = SIZE[0] / 2;
    let with = r.render_state(&state, SIZE).expect("render");
    with.save(out_dir().join("retargeted_with_overlay.png"))
        .expect("png");
    // The robot half differs from the neutral pose.
    let q = state.robot.as_ref().map(|r| r.q.clone()).expect("robot");
    if let Some(robot) = state.robot.as_mut() {
        robot.set_neutral();
    }
    let neutral = r.render_state(&state, SIZE).expect("render");
    let differing = (half..SIZE[0])
        .flat_map(|x| (0..SIZE[1]).map(move |y| (x, y)))
        .filter(|&(x, y)| with.get_pixel(x, y) != neutral.get_pixel(x, y))
        .count();
    assert!(
        differing > 2000,
        "retargeted vs neutral robot: {differing} px"
    );
    assert!(q.iter().any(|v| v.abs() > 0.05), "a non-neutral pose");
    // The ghost and the GMR path add teal pixels to the human half.
    state.refresh_robot_pose();
    state.show_hmm_overlay = false;
    let without = r.render_state(&state, SIZE).expect("render");
    let teal_with = count(&with, 0, half, 0, SIZE[1], is_teal);
    let teal_without = count(&without, 0, half, 0, SIZE[1], is_teal);
    assert!(
        teal_with > teal_without + 150,
        "ghost + GMR path visible: {teal_without} -> {teal_with} teal px"
    );
}

#[test]
fn the_simulated_loop_draws_zmp_com_traces_and_the_robot_support_polygon() {
    let mut r = HeadlessRenderer::new().expect("adapter");
    let mut state = test_state();
    state.seek(1.0);
    let clip = state.loaded.as_ref().map(|l| l.clip.clone()).expect("clip");
    let run = mimic_workbench::control::simulate_to(
        &clip,
        state.params.applied,
        1.0,
        state.database.as_deref(),
    )
    .expect("simulated loop runs");
    // About 100 ticks of 10 ms, each with the simulator's CoM and ZMP.
    assert!(run.len() >= 95, "{} ticks", run.len());
    assert!(run.iter().all(|t| t.com_in_world.is_some()));
    assert!(run.iter().filter(|t| t.zmp_in_world.is_some()).count() > 50);
    // From above: the ground traces run between and under the robot's feet, which the
    // robot's own body hides from the default three-quarter view.
    state.cameras[1].pitch_rad = 1.25;
    state.cameras[1].distance_m = 1.4;
    let before = r.render_state(&state, SIZE).expect("render");
    state.show_simulated_run(&run);
    assert_eq!(
        state.robot.as_ref().map(|r| r.pose_source),
        Some(mimic_workbench::robot_view::PoseSource::LoopCommand)
    );
    assert!(state.traces.robot_support.len() >= 3, "soles in contact");
    // The robot is drawn where the simulator has it: its torso at the true torso pose.
    let last = run
        .last()
        .and_then(|t| t.world_from_torso)
        .expect("torso pose");
    let drawn = state
        .robot
        .as_ref()
        .and_then(|r| r.links.iter().find(|l| l.name == "torso"))
        .map(|l| l.world_from_link)
        .expect("torso link");
    assert!((drawn.translation.vector - last.translation.vector).norm() < 1e-9);
    let img = r.render_state(&state, SIZE).expect("render");
    img.save(out_dir().join("simulated_traces.png"))
        .expect("png");
    let half = SIZE[0] / 2;
    let purple = |p: [u8; 3]| {
        let [r, g, b] = p.map(i32::from);
        b > 170 && r > 120 && g < r - 30 && g < 170
    };
    let red = |p: [u8; 3]| {
        let [r, g, b] = p.map(i32::from);
        r > 180 && g < 130 && b < 130
    };
    let com_before = count(&before, half, SIZE[0], 0, SIZE[1], purple);
    let com_after = count(&img, half, SIZE[0], 0, SIZE[1], purple);
    let zmp_before = count(&before, half, SIZE[0], 0, SIZE[1], red);
    let zmp_after = count(&img, half, SIZE[0], 0, SIZE[1], red);
    assert!(
        com_after > com_before + 40,
        "CoM marker/trace: {com_before} -> {com_after}"
    );
    assert!(
        zmp_after > zmp_before + 40,
        "ZMP marker/trace: {zmp_before} -> {zmp_after}"
    );
}

#[test]
fn any_shipped_humanoid_is_drawn_retargeted_from_its_own_geometry() {
    let mut r = HeadlessRenderer::new().expect("adapter");
    let mut state = test_state();
    let nao_links = state.robot.as_ref().expect("nao").links.len();
    for (file, name) in [
        ("assets/robots/unitree_g1.urdf", "g1_29dof"),
        ("assets/robots/icub_v2_5.urdf", "iCub"),
        ("assets/robots/berkeley_humanoid.urdf", "onshape"),
    ] {
        state.set_viewed_robot(Some(&mimic_workbench::state::repo_root().join(file)));
        assert_eq!(state.viewed_robot_error, None, "{file}");
        assert!(!state.viewing_loop_robot());
        state.wait_for_analysis();
        assert_eq!(state.analysis.retarget_error, None, "{file}");
        state.seek(1.2);
        let view = state.robot.as_ref().expect("view");
        assert_eq!(view.model_name, name);
        assert_ne!(view.links.len(), nao_links, "{file}: its own links");
        assert_eq!(
            view.pose_source,
            mimic_workbench::robot_view::PoseSource::Retargeted,
            "{file}"
        );
        // It stands: the lower sole on the ground, the torso above it.
        let z = |i: usize| view.links[i].world_from_link.translation.vector.z;
        let sole = z(view.sole_links[0]).min(z(view.sole_links[1]));
        assert!(sole.abs() < 1e-6, "{file}: sole at {sole}");
        assert!(
            z(view.torso_link) > 0.3,
            "{file}: torso at {}",
            z(view.torso_link)
        );
        // Sensor frames (iCub's 180 skin patches) are not drawn.
        let mut shapes = Vec::new();
        mimic_workbench::robot_view::link_shapes(&view.links, &mut shapes);
        assert!(shapes.len() < 60, "{file}: {} shapes", shapes.len());
        assert!(shapes.len() > 10, "{file}: {} shapes", shapes.len());
        // The robot half shows it, moving with the clip.
        let img = r.render_state(&state, SIZE).expect("render");
        let stem = std::path::Path::new(file)
            .file_stem()
            .unwrap()
            .to_string_lossy()
            .to_string();
        img.save(out_dir().join(format!("robot_{stem}.png")))
            .expect("png");
        let half = SIZE[0] / 2;
        let bright = count(&img, half, SIZE[0], 0, SIZE[1], |p| {
            p.iter().all(|c| *c > 170)
        });
        assert!(bright > 3000, "{file}: {bright} light px of robot");
        let q = view.q.clone();
        state.seek(2.0);
        let q2 = &state.robot.as_ref().expect("view").q;
        assert!(
            q.iter().zip(q2).any(|(a, b)| (a - b).abs() > 0.05),
            "{file}: it moves"
        );
    }
    // A file that is not a URDF leaves the robot as it is and says why.
    let before = state.robot.as_ref().map(|v| v.model_name.clone());
    state.set_viewed_robot(Some(std::path::Path::new("/nonexistent/robot.urdf")));
    assert!(state
        .viewed_robot_error
        .as_deref()
        .is_some_and(|e| e.contains("robot.urdf")));
    assert_eq!(state.robot.as_ref().map(|v| v.model_name.clone()), before);
    // Back to the NAO.
    state.set_viewed_robot(None);
    assert!(state.viewing_loop_robot());
    assert_eq!(state.robot.as_ref().expect("nao").links.len(), nao_links);
}
