//! The live MVN source of the workbench, on loopback: a CMU clip streamed with the core's
//! MXTP sender (shifted 5 m along X so its frames cannot be mistaken for the loaded clip's)
//! becomes the human pose, the source panel shows its packet statistics and rate, the
//! simulated control loop takes it as its input (fresh ticks, no clip clock) and goes back
//! to the clip when the stream is closed. Also: the mode buttons switch the running loop
//! to the predict mode (asserted on the mode the core reports per tick), and the backend's
//! robot layer is under the parameters the loop runs with.

#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    reason = "test helpers outside #[test] fns: a failed setup fails the test"
)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crate::common::{clip_path, harness, test_state};
use egui_kittest::kittest::Queryable;
use mimic_core::mocap::load::load_clip;
use mimic_core::mocap::mvn_stream::{MvnSender, SenderConfig};
use mimic_core::mocap::skeleton::Segment;
use mimic_core::runtime::{Mode, RuntimeParams};
use mimic_workbench::control::Backend;
use mimic_workbench::panels::source::{DROPPED_LABEL, SENDER_LABEL, STOP_LISTEN_LABEL};
use mimic_workbench::state::robot_params;

const WAIT: Duration = Duration::from_secs(120);
const SHIFT_X_M: f64 = 5.0;

/// Streams the bundled clip (shifted) to `addr` at its own rate, looping, until `stop`.
fn stream_until(addr: std::net::SocketAddr, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<u64> {
    let mut clip = load_clip(&clip_path()).unwrap();
    for f in &mut clip.frames {
        for p in f.segments.iter_mut().flatten() {
            p.translation.vector.x += SHIFT_X_M;
        }
    }
    std::thread::spawn(move || {
        let mut tx = MvnSender::connect_addr(addr, SenderConfig::default()).unwrap();
        let period = Duration::from_secs_f64(1.0 / clip.rate_hz);
        let mut sent = 0u64;
        'outer: loop {
            for f in &clip.frames {
                if stop.load(Ordering::Relaxed) {
                    break 'outer;
                }
                tx.send_frame(f, (sent as f64 * period.as_secs_f64() * 1e3) as u32)
                    .unwrap();
                sent += 1;
                std::thread::sleep(period);
            }
        }
        sent
    })
}

/// Like `crate::common::run_until`, stepping frame by frame: a playing clip, a live stream and the
/// running loop keep requesting repaints, so the harness may not settle within `run`'s steps.
fn step_until(
    h: &mut egui_kittest::Harness<'static, mimic_workbench::WorkbenchApp>,
    what: &str,
    done: impl Fn(&mimic_workbench::WorkbenchApp) -> bool,
) {
    let start = std::time::Instant::now();
    while !done(h.state()) {
        assert!(start.elapsed() < WAIT, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
        h.step();
    }
}

fn pelvis_x(app: &mimic_workbench::WorkbenchApp) -> f64 {
    app.state
        .human_frame
        .as_ref()
        .and_then(|f| f.position(Segment::Pelvis))
        .map_or(f64::NAN, |p| p.x)
}

#[test]
fn a_live_stream_is_the_human_pose_and_the_loop_input_with_its_statistics_shown() {
    let mut state = test_state();
    state.telemetry_log = Some(Vec::new());
    let clip_pelvis_x = state
        .human_frame
        .as_ref()
        .and_then(|f| f.position(Segment::Pelvis))
        .unwrap()
        .x;
    assert!(clip_pelvis_x.abs() < 2.0, "{clip_pelvis_x}");
    state.start_live("mvn://127.0.0.1:0").expect("binds");
    let addr = state.live.as_ref().unwrap().addr;
    assert_ne!(addr.port(), 0);
    state
        .start_loop(Backend::Sim)
        .expect("simulated loop starts");
    let stop = Arc::new(AtomicBool::new(false));
    let sender = stream_until(addr, Arc::clone(&stop));

    let mut h = harness(state, egui::vec2(1280.0, 1000.0));
    step_until(&mut h, "streamed frames in the human view", |a| {
        pelvis_x(a) > SHIFT_X_M - 2.0
    });
    step_until(&mut h, "a second of stream statistics", |a| {
        a.state
            .live
            .as_ref()
            .is_some_and(|l| l.stats.samples_complete > 150 && l.rate_hz() > 20.0)
    });
    // The loop imitates the stream: fresh ticks without a clip clock.
    step_until(&mut h, "loop ticks fed by the stream", |a| {
        a.state.telemetry_log.as_ref().is_some_and(|log| {
            log.iter()
                .filter(|t| t.input_fresh && t.clip_t_s.is_none())
                .count()
                > 20
        })
    });
    {
        let l = h.state().state.live.as_ref().unwrap();
        assert_eq!(l.stats.lost, 0, "{:?}", l.stats);
        assert_eq!(l.stats.malformed, 0, "{:?}", l.stats);
        // 120 Hz streamed; the rate is measured over the last second of UI frames.
        assert!(l.rate_hz() > 20.0 && l.rate_hz() < 200.0, "{}", l.rate_hz());
        // The samples kept for *learn this walk*: nearly every one received so far (the
        // stream is shorter than the 20 s kept; the recorder reads the mailbox every
        // millisecond, not once per UI frame, so only samples arriving within a millisecond
        // of each other under load can be missed), at about the streamed rate.
        let recent = l.recent_clip().expect("recorded samples");
        let received = usize::try_from(l.stats.samples_complete).unwrap();
        assert!(
            recent.frames.len() * 10 >= received * 9,
            "{} frames kept of {received} received",
            recent.frames.len()
        );
        assert!(
            recent.rate_hz > 60.0 && recent.rate_hz < 150.0,
            "recorded at {} Hz",
            recent.rate_hz
        );
        assert!(recent
            .frames
            .iter()
            .all(|f| f.pose(Segment::Pelvis).is_some()));
    }
    // The panel shows them.
    h.get_by_label_contains(&format!("{addr}"));
    h.get_by_label_contains(" complete, ");
    h.get_by_label("lost / incomplete");

    // A second sender (another loopback address) is dropped, counted and shown; the stream
    // stays pinned to the first one heard.
    let mut intruder = MvnSender::connect_addr(
        addr,
        SenderConfig {
            from: Some("127.0.0.3".parse().unwrap()),
            ..SenderConfig::default()
        },
    )
    .unwrap();
    let frame = load_clip(&clip_path()).unwrap().frames[0].clone();
    for k in 0..20u32 {
        intruder.send_frame(&frame, k * 8).unwrap();
    }
    let t0 = std::time::Instant::now();
    while h
        .state()
        .state
        .live
        .as_ref()
        .unwrap()
        .stats
        .sender
        .dropped_foreign
        < 20
    {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "intruder not counted"
        );
        h.step();
    }
    {
        let st = h.state().state.live.as_ref().unwrap().stats;
        assert_eq!(
            st.sender.peer.unwrap().ip().to_string(),
            "127.0.0.1",
            "{st:?}"
        );
        assert_eq!(
            st.sender.last_foreign.unwrap().ip().to_string(),
            "127.0.0.3"
        );
    }
    h.get_by_label(SENDER_LABEL);
    h.get_by_label_contains("(first heard)");
    h.get_by_label(DROPPED_LABEL);
    h.get_by_label_contains("(latest from 127.0.0.3:");

    // Closing the stream gives the loop the clip back.
    h.get_by_label(STOP_LISTEN_LABEL).click();
    h.step();
    assert!(h.state().state.live.is_none());
    let n = h.state().state.telemetry_log.as_ref().unwrap().len();
    step_until(&mut h, "ticks on the clip clock again", |a| {
        a.state
            .telemetry_log
            .as_ref()
            .is_some_and(|log| log.iter().skip(n).any(|t| t.clip_t_s.is_some()))
    });
    step_until(&mut h, "the clip's pose", |a| pelvis_x(a) < 2.0);
    stop.store(true, Ordering::Relaxed);
    assert!(sender.join().unwrap() > 150);
    h.state_mut().state.stop_loop();
}

#[test]
fn a_listen_address_that_cannot_be_bound_is_said_so() {
    let mut state = test_state();
    let err = state.start_live("mvn://10.255.255.1:9763").unwrap_err();
    assert!(err.to_string().contains("10.255.255.1"), "{err}");
    assert!(state.live.is_none());
    let mut h = harness(state, egui::vec2(1280.0, 1000.0));
    h.run();
    h.get_by_label_contains("10.255.255.1:9763");
}

#[test]
fn the_mode_buttons_switch_the_running_loop_to_prediction() {
    let mut state = test_state();
    state.seek(0.5);
    state.playback.playing = true;
    state.telemetry_log = Some(Vec::new());
    state
        .start_loop(Backend::Sim)
        .expect("simulated loop starts");
    // The simulator's robot layer is under the parameters the loop runs with.
    let sim = robot_params(&Backend::Sim).unwrap();
    assert_ne!(sim, RuntimeParams::default());
    assert_eq!(state.params.applied, sim);
    let mut h = harness(state, egui::vec2(1280.0, 1000.0));
    step_until(&mut h, "direct-mode ticks", |a| {
        a.state
            .loop_view
            .latest
            .is_some_and(|t| t.mode == Mode::Direct)
    });
    h.get_by_label("predict").click();
    h.step();
    assert_eq!(h.state().state.params.applied.mode, Some(Mode::Predict));
    step_until(
        &mut h,
        "predict-mode ticks with a recognised primitive",
        |a| {
            a.state
                .loop_view
                .latest
                .is_some_and(|t| t.mode == Mode::Predict && t.primitive.valid)
        },
    );
    h.get_by_label_contains("predict: ");
    h.state_mut().state.stop_loop();
}
