//! egui_kittest tests of the workbench UI on the wgpu renderer (software adapter):
//! snapshots of the main layout, the parameter panel, the HMM inspector and demo mode,
//! each also asserting content through the accessibility tree or the state; and
//! interaction tests: a gain changed in the parameter panel reaches the running simulated
//! loop on its next tick (asserted on the snapshot the core loop reports per tick); the
//! emergency-stop key latches the loop's stiffness off; scrubbing the timeline moves the
//! skeleton and the retargeted robot; reset restores the defaults.

#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    reason = "test helpers outside #[test] fns: a failed setup fails the test"
)]

use std::time::Duration;

use crate::common::{harness, run_until, test_state};
use egui::accesskit::Role;
use egui_kittest::kittest::Queryable;
use egui_kittest::Harness;
use mimic_core::mocap::skeleton::Segment;
use mimic_core::runtime::RuntimeParams;
use mimic_workbench::app::WorkbenchApp;
use mimic_workbench::control::Backend;
use mimic_workbench::panels::hmm::{HEATMAP_LABEL, LEARN_LABEL, STATES_LABEL};
use mimic_workbench::panels::params::{K_P_LABEL, K_P_STANDING_LABEL, SAVE_LABEL};
use mimic_workbench::panels::timeline::SCRUB_LABEL;
use mimic_workbench::robot_view::PoseSource;
use mimic_workbench::state::robot_params;

const WAIT: Duration = Duration::from_secs(120);

fn pelvis(app: &mimic_workbench::WorkbenchApp) -> nalgebra::Vector3<f64> {
    app.state
        .human_frame
        .as_ref()
        .and_then(|f| f.position(Segment::Pelvis))
        .expect("pelvis present")
}

fn robot_link(app: &mimic_workbench::WorkbenchApp, name: &str) -> nalgebra::Vector3<f64> {
    app.state
        .robot
        .as_ref()
        .and_then(|r| r.links.iter().find(|l| l.name == name))
        .map(|l| l.world_from_link.translation.vector)
        .expect("robot link")
}

#[test]
fn main_layout_snapshot() {
    let mut state = test_state();
    state.seek(1.0);
    let mut h = harness(state, egui::vec2(1280.0, 720.0));
    h.run();
    // Panels are there, with real data.
    h.get_by_label("Source");
    h.get_by_label("Parameters");
    h.get_by_label("Robot");
    h.get_by_label("HMM inspector");
    h.get_by_label("Primitive likelihoods");
    h.get_by_label("Reset to defaults");
    h.get_by_role_and_label(Role::Slider, K_P_LABEL);
    h.get_by_label(SCRUB_LABEL);
    let s = &h.state().state;
    assert!(s.loaded.is_some());
    assert!(s.predicted.is_some(), "the predicted band is filled");
    assert_eq!(
        s.robot.as_ref().map(|r| r.pose_source),
        Some(PoseSource::Retargeted),
        "the NAO shows the retargeted pose, not the neutral one"
    );
    h.snapshot("main_layout");
}

#[test]
fn parameter_panel_snapshot_and_reset() {
    let mut state = test_state();
    let before_changes = state.loaded.as_ref().map(|l| l.observed.changes.len());
    state.params.edit.stance.height_threshold_m = 0.15;
    state.params.edit.stance.speed_threshold_m_s = 0.1;
    state.params.edit.balance.feedback.k_p_per_s = 0.6;
    state.params.edit.retarget.damping_max = 0.12;
    state.apply_params();
    assert!(state.params_error.is_none(), "{:?}", state.params_error);
    let tuned_changes = state.loaded.as_ref().map(|l| l.observed.changes.len());
    assert_ne!(
        before_changes, tuned_changes,
        "thresholds change the observed track"
    );
    let mut h = harness(state, egui::vec2(1280.0, 900.0));
    h.run();
    h.get_by_role_and_label(Role::Slider, "damping max (lambda)");
    h.get_by_role_and_label(Role::Slider, "ZMP filter cut-off");
    h.get_by_role_and_label(Role::Slider, "preview length");
    h.snapshot("parameter_panel_tuned");
    // The button sits below the fold of the scrolling side panel at this size.
    h.get_by_label("Reset to defaults").scroll_to_me();
    h.run();
    h.get_by_label("Reset to defaults").click();
    h.run();
    let s = &h.state().state;
    // The defaults of the simulated robot: the core defaults under its robot layer.
    let sim_defaults = robot_params(&Backend::Sim).unwrap();
    assert_eq!(s.params.edit, sim_defaults);
    assert_eq!(s.params.applied, sim_defaults);
    assert_eq!(
        s.loaded.as_ref().map(|l| l.observed.changes.len()),
        before_changes,
        "the observed track is recomputed with the defaults"
    );
}

/// Moves the slider `label` to the unstable `value`: the edited parameters take it, the
/// applied snapshot keeps the default (`gain` reads the field) and the panel reports an error.
fn unstable_gain_is_refused(
    label: &str,
    value: f64,
    gain: fn(&mimic_core::balance::feedback::FeedbackParams) -> f64,
) -> Harness<'static, WorkbenchApp> {
    let mut h = harness(test_state(), egui::vec2(1280.0, 900.0));
    h.run();
    h.get_by_role_and_label(Role::Slider, label)
        .set_value_accesskit(value);
    h.run();
    let s = &h.state().state;
    assert_eq!(gain(&s.params.edit.balance.feedback), value);
    assert_eq!(
        gain(&s.params.applied.balance.feedback),
        gain(&RuntimeParams::default().balance.feedback),
        "the applied snapshot keeps the stable gain"
    );
    assert!(s.params_error.is_some());
    h
}

#[test]
fn an_unstable_gain_is_refused_and_said_so() {
    // K_p above K_c (5 1/s) makes the CoM-ZMP feedback unstable.
    let h = unstable_gain_is_refused(K_P_LABEL, 8.0, |f| f.k_p_per_s);
    assert!(h.query_by_label_contains("not applied").is_some());
}

#[test]
fn an_unstable_standing_gain_is_refused_too() {
    // The standing pair (K_p 0, K_c 5 1/s) is checked like the walking one.
    unstable_gain_is_refused(K_P_STANDING_LABEL, 7.0, |f| f.standing_k_p_per_s);
}

#[test]
fn a_gain_changed_in_the_panel_reaches_the_running_loop_on_its_next_tick() {
    let mut state = test_state();
    state.seek(1.0);
    state.telemetry_log = Some(Vec::new());
    state
        .start_loop(Backend::Sim)
        .expect("simulated loop starts");
    let mut h = harness(state, egui::vec2(1280.0, 900.0));
    run_until(&mut h, WAIT, "the loop's first ticks", |a| {
        a.state.loop_view.received >= 10
    });
    let old = RuntimeParams::default().balance.feedback.k_p_per_s;
    h.get_by_role_and_label(Role::Slider, K_P_LABEL)
        .set_value_accesskit(0.75);
    h.run();
    let sent_at = h
        .state()
        .state
        .loop_view
        .last_send_tick
        .expect("the panel sent a snapshot");
    run_until(&mut h, WAIT, "a tick with the new gain", |a| {
        a.state.telemetry_log.as_ref().is_some_and(|log| {
            log.iter()
                .any(|t| t.params.balance.feedback.k_p_per_s == 0.75)
        })
    });
    let s = &mut h.state_mut().state;
    s.stop_loop();
    let log = s.telemetry_log.as_ref().expect("log");
    let first = log
        .iter()
        .position(|t| t.params.balance.feedback.k_p_per_s == 0.75)
        .expect("new gain used");
    let t = &log[first];
    assert_eq!(
        t.params_since_tick, t.tick,
        "the snapshot came into force at this tick"
    );
    assert!(
        t.tick == sent_at || t.tick == sent_at + 1,
        "sent while {sent_at} ticks were done; first used at tick {}",
        t.tick
    );
    assert!(log[..first]
        .iter()
        .all(|t| t.params.balance.feedback.k_p_per_s == old));
    assert!(log[first..]
        .iter()
        .all(|t| t.params.balance.feedback.k_p_per_s == 0.75));
    // The rest of the snapshot is the panel's applied buffer.
    assert_eq!(t.params, s.params.applied);
    assert!(
        s.loop_view
            .params_applied
            .iter()
            .any(|(tick, p)| *tick == t.tick && p.balance.feedback.k_p_per_s == 0.75),
        "the loop announced the change"
    );
}

#[test]
fn the_emergency_stop_key_latches_the_loop_stiffness_off() {
    let mut state = test_state();
    state.telemetry_log = Some(Vec::new());
    state
        .start_loop(Backend::Sim)
        .expect("simulated loop starts");
    let mut h = harness(state, egui::vec2(1280.0, 720.0));
    run_until(&mut h, WAIT, "the loop's first ticks", |a| {
        a.state.loop_view.received >= 5
    });
    h.key_press(egui::Key::E);
    h.run();
    assert!(h.state().state.loop_view.emergency_stop);
    run_until(&mut h, WAIT, "stiffness ramped to 0", |a| {
        a.state
            .loop_view
            .latest
            .is_some_and(|t| t.emergency_stopped && t.stiffness_max == 0.0)
    });
    // Stiffness-on is ignored while latched.
    h.state_mut()
        .state
        .operator_request(mimic_core::runtime::OperatorRequest::StiffnessOn);
    let n = h.state().state.loop_view.received;
    run_until(&mut h, WAIT, "more ticks", |a| {
        a.state.loop_view.received > n + 20
    });
    let latest = h.state().state.loop_view.latest.expect("ticks");
    assert_eq!(latest.stiffness_max, 0.0);
    assert!(h
        .state()
        .state
        .loop_view
        .events
        .iter()
        .any(|(_, e)| e.contains("ramp down")));
    h.state_mut().state.stop_loop();
}

/// The workbench as the robot's remote: a robot loop (the mock LoLA, its remote channel
/// admitting this machine) runs on its own; the workbench connects to it, shows its ticks,
/// sends a gain from the parameter panel (the robot reports it in force) and its emergency
/// stop key ramps the robot's stiffness down from the next LoLA cycle.
#[test]
fn the_workbench_watches_tunes_and_stops_a_remote_robot() {
    use mimic_core::robot::lola::{LolaBackend, LolaConfig};
    use mimic_core::robot::mock::{MockConfig, MockLolaServer};
    use mimic_core::robot::RobotInterface;
    use mimic_core::runtime::remote::{RemoteAddress, RemoteServer};
    use mimic_core::runtime::{params_channel, run_loop, ClipSource, LoopOptions, Mode, Pipeline};
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;

    let lola_params = robot_params(&Backend::Lola(None)).unwrap();
    let path = std::env::temp_dir().join(format!("mimic-ui-remote-{}.sock", std::process::id()));
    let mut pipeline = Pipeline::nao_v50(lola_params, Mode::Direct).unwrap();
    let mut mc = MockConfig::new(&path);
    mc.initial_position_rad = *pipeline.stand_pose_rad();
    let mock = Arc::new(MockLolaServer::start(mc).unwrap());
    let mut backend = LolaBackend::connect(LolaConfig::with_socket_path(&path)).unwrap();
    let (tx, rx) = params_channel();
    let address = RemoteAddress {
        bind: "127.0.0.1:0".parse().unwrap(),
        peer: mimic_core::net::PeerPolicy::Only("127.0.0.1".parse().unwrap()),
    };
    let (server, mut observer) =
        RemoteServer::bind(address, tx, backend.nominal_cycle_s()).unwrap();
    let robot_addr = server.local_addr();
    let stop = Arc::new(AtomicBool::new(false));
    let robot = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || {
            let clip = mimic_core::mocap::load::load_clip(&crate::common::clip_path()).unwrap();
            let mut source = ClipSource::new(clip);
            let options = LoopOptions {
                stop: Some(stop),
                ..LoopOptions::default()
            };
            let r = run_loop(
                &mut pipeline,
                &mut backend,
                &mut source,
                Some(&rx),
                &mut observer,
                &options,
            );
            (
                r,
                pipeline.is_emergency_stopped(),
                pipeline.params().balance.feedback.k_p_per_s,
            )
        })
    };
    let mut state = test_state();
    state.telemetry_log = Some(Vec::new());
    state
        .start_loop(mimic_workbench::control::LoopTarget::Remote(robot_addr))
        .expect("the remote loop starts");
    let mut h = harness(state, egui::vec2(1280.0, 900.0));
    run_until(&mut h, WAIT, "the robot's first ticks", |a| {
        a.state.loop_view.received >= 20
    });
    let latest = h.state().state.loop_view.latest.expect("a tick");
    assert!(latest.stiffness_max > 0.0 && !latest.emergency_stopped);
    assert_eq!(
        latest.params.balance.preview.dt_s, 0.012,
        "the robot's own snapshot"
    );
    h.get_by_role_and_label(Role::Slider, K_P_LABEL)
        .set_value_accesskit(0.75);
    h.run();
    run_until(&mut h, WAIT, "the robot reporting the new gain", |a| {
        a.state
            .loop_view
            .latest
            .is_some_and(|t| t.params.balance.feedback.k_p_per_s == 0.75)
    });
    let ticks_before_stop = mock.states_sent();
    h.key_press(egui::Key::E);
    h.run();
    run_until(&mut h, WAIT, "the robot's stiffness ramped down", |a| {
        a.state
            .loop_view
            .latest
            .is_some_and(|t| t.emergency_stopped && t.stiffness_max < 0.05)
    });
    h.state_mut().state.stop_loop();
    stop.store(true, Ordering::Relaxed);
    let (result, estopped, k_p) = robot.join().unwrap();
    result.unwrap();
    assert!(estopped);
    assert_eq!(k_p, 0.75);
    let stats = server.stop();
    assert_eq!(stats.emergency_stops, 1, "{stats:?}");
    assert_eq!(stats.snapshots, 1, "{stats:?}");
    // From the command answering the state after the key press on, stiffness only falls.
    let commands = Arc::into_inner(mock).unwrap().stop().commands;
    let stiffness: Vec<f64> = commands
        .iter()
        .filter(|c| c.after_state.is_some_and(|s| s > ticks_before_stop))
        .map(|c| c.command.stiffness.iter().copied().fold(0.0f64, f64::max))
        .collect();
    assert!(stiffness.len() > 20, "{} commands", stiffness.len());
    assert!(
        stiffness.windows(2).all(|w| w[1] <= w[0] + 1e-12),
        "{stiffness:?}"
    );
}

#[test]
fn scrubbing_the_timeline_moves_the_skeleton_and_the_robot() {
    let mut h = harness(test_state(), egui::vec2(1280.0, 720.0));
    h.run();
    let t0 = h.state().state.playback.t_s;
    let p0 = pelvis(h.state());
    let foot0 = robot_link(h.state(), "r_ankle");
    let duration = h.state().state.duration_s();
    assert!(duration > 1.0);
    // Click the middle of the band area.
    h.get_by_label(SCRUB_LABEL).click();
    h.run();
    let t1 = h.state().state.playback.t_s;
    let p1 = pelvis(h.state());
    assert!(t1 > t0 + 0.2 * duration, "playhead moved: {t0} → {t1}");
    assert!(
        (p1 - p0).norm() > 0.2,
        "the walker's pelvis moved with the playhead: {p0} → {p1}"
    );
    // The rendered pose is the clip's pose at the new time.
    let expected = h
        .state()
        .state
        .loaded
        .as_ref()
        .and_then(|l| l.clip.sample(t1))
        .and_then(|f| f.position(Segment::Pelvis))
        .expect("sample");
    assert!((expected - p1).norm() < 1e-9);
    // The robot shows the retargeted pose of the new frame.
    let s = &h.state().state;
    let r = s.robot.as_ref().expect("robot");
    assert_eq!(r.pose_source, PoseSource::Retargeted);
    let q = s
        .analysis
        .retargeted
        .as_ref()
        .and_then(|c| c.at(t1))
        .expect("retargeted frame");
    assert_eq!(r.q.as_slice(), q);
    let foot1 = robot_link(h.state(), "r_ankle");
    assert!(
        (foot1 - foot0).norm() > 0.005,
        "the robot's leg moved: {foot0} → {foot1}"
    );
}

#[test]
fn demo_mode_snapshot() {
    let mut state = test_state();
    state.seek(1.2);
    let mut h = harness(state, egui::vec2(1280.0, 720.0));
    h.run();
    h.key_press(egui::Key::D);
    h.run();
    assert!(h.state().state.demo_mode, "D enters demo mode");
    assert!(
        h.query_by_label("Parameters").is_none(),
        "panels hidden in demo mode"
    );
    h.snapshot("demo_mode");
    h.key_press(egui::Key::Escape);
    h.run();
    assert!(!h.state().state.demo_mode, "Esc leaves demo mode");
}

#[test]
fn hmm_inspector_snapshot_with_real_content() {
    let mut state = test_state();
    state.seek(1.5);
    let mut h = harness(state, egui::vec2(1280.0, 1000.0));
    h.run();
    let s = &h.state().state;
    let hmm = s
        .analysis
        .hmm
        .as_ref()
        .expect("predictor ran over the clip");
    let walking = hmm
        .names
        .iter()
        .position(|n| n == "walking")
        .expect("walking");
    let fp = hmm.at(1.5).expect("frame");
    assert!(fp.valid);
    assert_eq!(fp.primitive, walking, "a walk is recognised as walking");
    assert!(fp.log_likelihoods.len() >= 2, "several primitives compete");
    h.get_by_label("Primitive likelihoods");
    h.get_by_label(HEATMAP_LABEL);
    h.get_by_label(STATES_LABEL);
    h.get_by_label("walking");
    h.get_by_label_contains(&format!("{} of 20", fp.state));
    // Click the state strip: a state is selected for the ghost.
    h.get_by_label(STATES_LABEL).click();
    h.run();
    let selected = h.state().state.hmm_state;
    assert!(selected.is_some(), "clicking the strip selects a state");
    h.snapshot("hmm_inspector");
}

#[test]
fn save_to_session_writes_the_parameters_file_only_when_asked() {
    let dir = std::env::temp_dir().join(format!("mimic-wb-save-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("session.toml"),
        format!(
            "name = \"t\"\nrobot = \"nao-v50\"\nclip = \"{}\"\n",
            crate::common::clip_path().display()
        ),
    )
    .unwrap();
    let mut state =
        mimic_workbench::WorkbenchState::open(mimic_workbench::state::Source::Session(dir.clone()));
    assert!(state.load_error.is_none(), "{:?}", state.load_error);
    state.wait_for_analysis();
    let file = dir.join(mimic_workbench::state::SESSION_PARAMS_FILE);
    let mut h = harness(state, egui::vec2(1280.0, 900.0));
    h.run();
    h.get_by_role_and_label(Role::Slider, K_P_LABEL)
        .set_value_accesskit(0.5);
    h.run();
    assert!(!file.exists(), "edits never write the file by themselves");
    h.get_by_label(SAVE_LABEL).scroll_to_me();
    h.run();
    h.get_by_label(SAVE_LABEL).click();
    h.run();
    let text = std::fs::read_to_string(&file).expect("saved");
    // Only what changed over the robot layer is saved: the simulator's start ramp is not.
    assert!(text.contains("k_p_per_s"), "{text}");
    assert!(!text.contains("stiffness_ramp_up_s"), "{text}");
    let saved = robot_params(&Backend::Sim)
        .unwrap()
        .with_layer(&text, &file)
        .expect("the saved file is a valid layer");
    assert_eq!(saved, h.state().state.params.applied);
    assert_eq!(saved.balance.feedback.k_p_per_s, 0.5);
    let on_lola = RuntimeParams::default()
        .with_layer(&text, &file)
        .expect("valid over the plain defaults too");
    assert_eq!(
        on_lola.safety.stiffness_ramp_up_s,
        RuntimeParams::default().safety.stiffness_ramp_up_s,
        "a robot run of the session keeps the robot's own ramp"
    );
    // Reopening the session applies the saved layer.
    let reopened =
        mimic_workbench::WorkbenchState::open(mimic_workbench::state::Source::Session(dir.clone()));
    assert_eq!(reopened.params.applied.balance.feedback.k_p_per_s, 0.5);
    // A failed save (the temporary name is taken by a folder) leaves the old file as it was.
    std::fs::create_dir_all(dir.join(format!(
        "{}.tmp",
        mimic_workbench::state::SESSION_PARAMS_FILE
    )))
    .unwrap();
    h.get_by_role_and_label(Role::Slider, K_P_LABEL)
        .set_value_accesskit(0.7);
    h.run();
    h.get_by_label(SAVE_LABEL).scroll_to_me();
    h.run();
    h.get_by_label(SAVE_LABEL).click();
    h.run();
    assert!(matches!(h.state().state.save_status, Some(Err(_))));
    assert_eq!(std::fs::read_to_string(&file).unwrap(), text);
    h.get_by_label_contains("the old file is unchanged");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_window_with_quit_after_stops_its_loop_and_writes_what_the_loop_did() {
    let mut state = test_state();
    state
        .start_loop(Backend::Sim)
        .expect("simulated loop starts");
    let mut h = harness(state, egui::vec2(1280.0, 720.0));
    run_until(&mut h, WAIT, "the loop's first ticks", |a| {
        a.state.loop_view.received >= 20
    });
    let dir = std::env::temp_dir().join(format!("mimic-quit-after-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("report.json");
    h.state_mut().exit_after = Some(mimic_workbench::app::ExitAfter {
        opened: std::time::Instant::now(),
        after_s: 0.5,
        report: Some(file.clone()),
        closing: false,
    });
    // Stepped, not run: the waiting window asks for a frame every 0.1 s.
    let start = std::time::Instant::now();
    while !h.state().exit_after.as_ref().is_some_and(|e| e.closing) {
        assert!(
            start.elapsed() < WAIT,
            "timed out waiting for the window to close"
        );
        std::thread::sleep(Duration::from_millis(20));
        h.step();
    }
    assert!(h.state().state.control.is_none(), "the loop was stopped");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    assert!(v["wall_s"].as_f64().unwrap() >= 0.5, "{v}");
    assert!(v["frames"].as_u64().unwrap() > 0, "{v}");
    assert_eq!(v["robot"], "simulated NAO", "{v}");
    let ticks = v["loop_report"]["ticks"].as_u64().unwrap();
    assert!(ticks >= 20, "{v}");
    let per_mode: u64 = v["steps"]["ticks_per_mode"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_u64().unwrap())
        .sum();
    assert_eq!(per_mode, ticks, "every tick counted in its mode: {v}");
    assert_eq!(v["steps"]["fallen_ticks"], 0, "{v}");
    assert!(
        v["loop_report"]["timing"]["deadline_misses"].is_u64(),
        "{v}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// *Learn this walk* from the HMM inspector: the loaded clip (CMU 07_01, played from its
/// start: all of it) learned on a background thread, the primitive added to the database and
/// recognised by the inspector's new analysis, then saved as a model file that loads again.
#[test]
fn learning_this_walk_from_the_inspector_adds_it_to_the_database() {
    let state = test_state();
    let before = state.database.as_ref().map_or(0, |d| d.len());
    let mut h = harness(state, egui::vec2(1280.0, 1000.0));
    h.state_mut().state.learn.name = "subject 07".to_owned();
    h.run();
    h.get_by_label(LEARN_LABEL).scroll_to_me();
    h.run();
    h.get_by_label(LEARN_LABEL).click();
    // The panel shows a spinner while it learns: step (run() waits for a settled UI).
    h.step();
    assert!(
        h.state().state.learn.busy(),
        "the click started the learning"
    );
    let start = std::time::Instant::now();
    while h.state().state.learn.busy() || h.state().state.analysis_pending() {
        assert!(
            start.elapsed() < WAIT,
            "timed out waiting for the walk to be learned"
        );
        std::thread::sleep(Duration::from_millis(10));
        h.step();
    }
    h.run();
    let s = &h.state().state;
    assert!(s.learn.error.is_none(), "{:?}", s.learn.error);
    let db = s.database.as_ref().expect("database");
    assert_eq!(db.len(), before + 1);
    assert!(db.primitives().iter().any(|p| p.name() == "subject 07"));
    let names = &s.analysis.hmm.as_ref().expect("analysis ran again").names;
    assert!(names.iter().any(|n| n == "subject 07"), "{names:?}");
    h.get_by_label_contains("`subject 07`:");
    // Saved on request: a model file that loads as the same primitive.
    let dir = std::env::temp_dir().join(format!("mimic-learned-{}", std::process::id()));
    let path = h.state_mut().state.learn.save(&dir).unwrap();
    assert_eq!(path.file_name().unwrap(), "subject-07.json");
    let loaded = mimic_core::primitives::PrimitiveModel::load(&path).unwrap();
    assert_eq!(loaded.name(), "subject 07");
    assert_eq!(loaded.n_states(), 20);
    let _ = std::fs::remove_dir_all(&dir);
}
