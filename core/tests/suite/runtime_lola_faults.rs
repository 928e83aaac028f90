//! Fault test through the runtime: the mock LoLA server sends truncated and malformed state
//! maps (garbage, a missing key, a short array, a wrong type, a map cut inside its frame),
//! late packets and one packet later than the state timeout, while `run_loop` drives the
//! pipeline on a CMU clip. No panic; every bad state is a typed error turned into a skipped,
//! counted cycle (the backend answers it with the last command); late ones are counted and
//! served; the robot still gets exactly one command per state, all inside the limits.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use std::path::PathBuf;

use mimic_core::mocap::load::load_clip;
use mimic_core::robot::lola::{LolaBackend, LolaConfig};
use mimic_core::robot::mock::{
    MalformedKind, MockConfig, MockFault, MockLolaServer, ScheduledFault,
};
use mimic_core::robot::RobotInterface;
use mimic_core::runtime::{
    run_loop, ClipSource, LoopOptions, Mode, NoObserver, Pipeline, RuntimeError, RuntimeParams,
};

fn clip_07_05() -> mimic_core::mocap::skeleton::HumanClip {
    load_clip(&PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/mocap/cmu/subject07/07_05.bvh"
    )))
    .unwrap()
}

/// Runs `pipeline` on CMU 07_05 against a mock LoLA server started with `mc`, its world
/// edited by `world` first. A mock ends its run by closing the link, so every run here
/// ends with an error: it, the backend's link counters and what the mock received.
fn run_on_mock(
    pipeline: &mut Pipeline,
    mc: MockConfig,
    world: impl FnOnce(&mut mimic_core::robot::mock::MockWorld),
    state_timeout_s: Option<f64>,
) -> (
    RuntimeError,
    mimic_core::robot::LinkStats,
    mimic_core::robot::mock::MockReport,
) {
    let mut lola = LolaConfig::with_socket_path(&mc.socket_path);
    if let Some(t) = state_timeout_s {
        lola.state_timeout_s = t;
    }
    let server = MockLolaServer::start(mc).unwrap();
    server.with_world(world);
    let mut backend = LolaBackend::connect(lola).unwrap();
    let mut source = ClipSource::new(clip_07_05());
    let err = run_loop(
        pipeline,
        &mut backend,
        &mut source,
        None,
        &mut NoObserver,
        &LoopOptions::default(),
    )
    .unwrap_err();
    let link = backend.link_stats();
    drop(backend);
    (err, link, server.stop())
}

#[test]
fn bad_and_late_lola_states_are_skipped_and_counted_by_the_runtime() {
    let mut pipeline = Pipeline::nao_v50(
        RuntimeParams::for_backend(&mimic_core::runtime::Backend::Lola(None)).unwrap(),
        Mode::Direct,
    )
    .unwrap();
    let limits = pipeline.safety().config().limits.clone();
    let path = std::env::temp_dir().join(format!("mimic-rt-faults-{}.sock", std::process::id()));
    let n = 300u64;
    let mut mc = MockConfig::new(&path);
    mc.max_cycles = Some(n);
    mc.initial_position_rad = *pipeline.stand_pose_rad();
    let bad = [
        (30, MockFault::Truncated { keep_bytes: 300 }),
        (
            50,
            MockFault::Malformed(MalformedKind::Garbage { seed: 11 }),
        ),
        (70, MockFault::Malformed(MalformedKind::MissingKey)),
        (90, MockFault::Malformed(MalformedKind::ShortArray)),
        (110, MockFault::Malformed(MalformedKind::WrongType)),
        (
            130,
            MockFault::Malformed(MalformedKind::CutInFrame { keep_bytes: 450 }),
        ),
        (150, MockFault::Truncated { keep_bytes: 1 }),
    ];
    let late = [
        (170, MockFault::Late { delay_s: 0.030 }),
        (190, MockFault::Late { delay_s: 0.025 }),
    ];
    // Later than the backend's state timeout: the wait times out once, then the state
    // arrives and is served.
    let too_late = (210, MockFault::Late { delay_s: 0.35 });
    mc.faults = bad
        .iter()
        .chain(&late)
        .chain(std::iter::once(&too_late))
        .map(|(cycle, fault)| ScheduledFault {
            cycle: *cycle,
            fault: *fault,
        })
        .collect();
    // The server closes the socket after its last cycle: the run ends with the typed
    // link-lost error (never as a clean run), after a tick for every good state.
    let (err, link, mock) = run_on_mock(&mut pipeline, mc, |_| {}, Some(0.2));
    println!("{err}: {link:?}");
    let RuntimeError::LinkLost { ticks, .. } = err else {
        panic!("expected the link-lost error, got {err}");
    };

    assert_eq!(link.truncated_states, 2);
    assert_eq!(link.malformed_states, 5);
    assert_eq!(link.timeouts, 1);
    assert!(link.late_states >= 3, "late {}", link.late_states);
    assert!(link.max_inter_arrival_s > 0.3);
    // Every good state got a tick.
    assert_eq!(ticks, n - bad.len() as u64);
    assert_eq!(link.states_received, ticks);
    // One command per state message, the skipped ones answered by the backend.
    assert_eq!(mock.commands.len() as u64, n);
    assert_eq!(link.auto_replies, bad.len() as u64);
    assert_eq!(mock.command_decode_errors, 0);
    assert_eq!(mock.faults_injected.len(), bad.len() + late.len() + 1);
    // The tracking ran on through the faults, inside the limits (f32 on the wire).
    assert!(pipeline.is_tracking_ready());
    for c in &mock.commands {
        let p = c.command.position_rad;
        let clamped: Vec<f64> = p
            .iter()
            .enumerate()
            .map(|(j, v)| limits.clamp_position(j, *v))
            .collect();
        for (a, b) in p.iter().zip(&clamped) {
            assert!((a - b).abs() < 1e-6, "command out of limits: {a} vs {b}");
        }
    }
}

/// Regression: 567 malformed LoLA states in a row (6.8 s) held the last pose at stiffness 0.8
/// and the run went on, counting only good ticks. Now, after `MAX_BAD_CYCLES` bad cycles the
/// robot is answered with its safe pose (the LoLA layer's crouch; velocity-limited, from the
/// last good state) and the run ends with an error that says why.
#[test]
fn a_state_stream_that_stays_bad_ends_the_run_in_the_safe_stand() {
    use mimic_core::runtime::MAX_BAD_CYCLES;
    let mut pipeline = Pipeline::nao_v50(
        RuntimeParams::for_backend(&mimic_core::runtime::Backend::Lola(None)).unwrap(),
        Mode::Direct,
    )
    .unwrap();
    let limits = pipeline.safety().config().limits.clone();
    let stand = *pipeline.stand_pose_rad();
    // The real robot's safe pose is the crouch of its parameter layer.
    let safe = pipeline.safety().config().dropout_pose_rad;
    let knee = mimic_core::robot::joint_index("LKneePitch").unwrap();
    assert!((safe[knee] - 2.0).abs() < 1e-9, "{}", safe[knee]);
    let path = std::env::temp_dir().join(format!("mimic-rt-bad-{}.sock", std::process::id()));
    let mut mc = MockConfig::new(&path);
    mc.max_cycles = Some(400);
    mc.initial_position_rad = stand;
    let first_bad = 120u64;
    mc.faults = (first_bad..400)
        .map(|cycle| ScheduledFault {
            cycle,
            fault: MockFault::Malformed(MalformedKind::Garbage { seed: cycle }),
        })
        .collect();
    let (err, _, mock) = run_on_mock(&mut pipeline, mc, |_| {}, None);
    let RuntimeError::StateStreamFailed { cycles, .. } = err else {
        panic!("expected the failed-stream error, got {err}");
    };
    assert_eq!(cycles, MAX_BAD_CYCLES);
    let text = err.to_string();
    assert!(
        text.contains(&format!("{cycles} robot cycles in a row")),
        "{text}"
    );
    let cmds: Vec<_> = mock
        .commands
        .iter()
        .map(|c| c.command.position_rad)
        .collect();
    // The robot ends in the safe crouch, reached at the velocity limits over 12 ms cycles.
    let last = cmds.last().unwrap();
    for (j, (q, s)) in last.iter().zip(&safe).enumerate() {
        assert!((q - s).abs() < 1e-6, "joint {j}: {q} vs {s}");
    }
    for w in cmds.windows(2) {
        for (j, (a, b)) in w[0].iter().zip(&w[1]).enumerate() {
            let dq = (b - a).abs();
            assert!(
                dq <= limits.max_velocity_radps[j] * 0.012 + 1e-5,
                "joint {j} jumps {dq}"
            );
        }
    }
    // Not a command more than the safe stand needs after the bound.
    let answered = cmds.len() as u64 - first_bad;
    assert!(
        answered > MAX_BAD_CYCLES && answered < MAX_BAD_CYCLES + 110,
        "{answered}"
    );
}

/// The start checklist against the mock LoLA: a nearly empty battery, a very hot joint or a
/// held chest button each refuse the start with an error that says why, before any command
/// moves the robot; a good robot starts.
#[test]
fn the_robot_does_not_start_when_its_first_state_says_no() {
    use mimic_core::robot::mock::MockWorld;
    use mimic_core::robot::preflight::PreflightError;
    type Edit = fn(&mut MockWorld);
    let cases: [(&str, Edit); 4] = [
        ("battery", |w| w.battery.charge_fraction = 0.04),
        ("hot joint", |w| w.joint_status[14] = 2),
        ("chest button", |w| w.touch[0] = 1.0),
        ("good", |_| {}),
    ];
    for (k, (label, edit)) in cases.into_iter().enumerate() {
        let mut pipeline = Pipeline::nao_v50(
            RuntimeParams::for_backend(&mimic_core::runtime::Backend::Lola(None)).unwrap(),
            Mode::Direct,
        )
        .unwrap();
        let path = std::env::temp_dir().join(format!(
            "mimic-rt-preflight-{}-{k}.sock",
            std::process::id()
        ));
        let mut mc = MockConfig::new(&path);
        mc.max_cycles = Some(40);
        mc.initial_position_rad = *pipeline.stand_pose_rad();
        let (err, _, mock) = run_on_mock(&mut pipeline, mc, edit, None);
        println!("{label}: {err}");
        match (label, &err) {
            ("battery", RuntimeError::Preflight(PreflightError::BatteryLow { .. }))
            | ("hot joint", RuntimeError::Preflight(PreflightError::JointHot { status: 2, .. }))
            | ("chest button", RuntimeError::Preflight(PreflightError::ChestButtonHeld)) => {
                assert!(mock.commands.is_empty(), "{label}: a command was sent");
            }
            // The good robot ran until the mock closed the link.
            ("good", RuntimeError::LinkLost { ticks, .. }) => assert!(*ticks > 30),
            _ => panic!("{label}: unexpected {err}"),
        }
    }
}

/// The chest button is the robot's emergency stop during a run: pressed on the mock LoLA
/// after 120 cycles of walking, the next command ramps stiffness down and none after it
/// raises it again (the stop is latched while the button is released).
#[test]
fn the_chest_button_stops_the_robot_from_the_next_cycle() {
    let mut pipeline = Pipeline::nao_v50(
        RuntimeParams::for_backend(&mimic_core::runtime::Backend::Lola(None)).unwrap(),
        Mode::Direct,
    )
    .unwrap();
    let path = std::env::temp_dir().join(format!("mimic-rt-chest-{}.sock", std::process::id()));
    let mut mc = MockConfig::new(&path);
    mc.max_cycles = Some(400);
    mc.initial_position_rad = *pipeline.stand_pose_rad();
    let server = std::sync::Arc::new(MockLolaServer::start(mc).unwrap());
    let presser = {
        let server = std::sync::Arc::clone(&server);
        std::thread::spawn(move || {
            while server.states_sent() < 120 {
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            let at = server.with_world(|w| {
                w.touch[0] = 1.0;
                server.states_sent()
            });
            // Released again 10 cycles later: the stop stays latched.
            while server.states_sent() < at + 10 {
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            server.with_world(|w| w.touch[0] = 0.0);
            at
        })
    };
    let mut backend = LolaBackend::connect(LolaConfig::with_socket_path(&path)).unwrap();
    let mut source = ClipSource::new(clip_07_05());
    let _ = run_loop(
        &mut pipeline,
        &mut backend,
        &mut source,
        None,
        &mut NoObserver,
        &LoopOptions::default(),
    );
    drop(backend);
    let pressed_at = presser.join().unwrap();
    assert!(pipeline.is_emergency_stopped());
    let server = std::sync::Arc::into_inner(server).unwrap();
    let commands = server.stop().commands;
    // The command answering the first pressed state ramps down (the state in flight when the
    // button was pressed may still read released: at most one cycle later), and it only goes
    // down.
    crate::common::assert_stops_from(&commands, pressed_at);
}

/// The start on the real robot: the robot stands wherever it is (here crouched, 1.2 rad away
/// from the stand at the knees) and the first command holds that measured pose with its
/// stiffness still near zero; stiffness then rises over the 1 s ramp, and no command moves
/// a joint faster than its limit on the way to the imitation.
#[test]
fn the_start_ramps_stiffness_up_from_the_measured_pose() {
    let mut pipeline = Pipeline::nao_v50(
        RuntimeParams::for_backend(&mimic_core::runtime::Backend::Lola(None)).unwrap(),
        Mode::Direct,
    )
    .unwrap();
    let limits = pipeline.safety().config().limits.clone();
    let ramp_s = pipeline.params().safety.stiffness_ramp_up_s;
    let measured = mimic_core::robot::nao_crouch_pose();
    let path = std::env::temp_dir().join(format!("mimic-rt-start-{}.sock", std::process::id()));
    let mut mc = MockConfig::new(&path);
    mc.max_cycles = Some(150);
    mc.initial_position_rad = measured;
    let (_, _, mock) = run_on_mock(&mut pipeline, mc, |_| {}, None);
    let cmds: Vec<_> = mock.commands.iter().map(|c| c.command).collect();
    assert!(cmds.len() >= 140, "{} commands", cmds.len());
    crate::common::assert_start_ramp(&cmds, &measured, &limits, ramp_s);
}
