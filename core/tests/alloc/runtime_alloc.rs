//! After the warm-up (the retargeter is built on the first mocap frame, the predictor after
//! the tenth), a runtime tick does not allocate in any mode: source poll, live parameter
//! change, pipeline tick, the session recorder's append and the remote channel's side of
//! the tick (requests polled, telemetry handed over while a workbench listens), checked with
//! a counting global allocator on this thread.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use std::cell::Cell;
use std::path::PathBuf;

use mimic_core::mocap::load::load_clip;
use mimic_core::primitives::PrimitiveDatabase;
use mimic_core::robot::RobotState;
use mimic_core::runtime::remote::{decode, encode, RemoteAddress, RemoteMessage, RemoteServer};
use mimic_core::runtime::{
    ClipSource, InputSource, Mode, Pipeline, RuntimeParams, TickInput, TickObserver, TickOutput,
};
use mimic_core::session::record::Recorder;

use crate::COUNT;

fn allocations() -> usize {
    COUNT.with(Cell::get)
}

/// Allocations in 200 steady-state ticks of `mode` and the number of fresh ticks.
fn steady_state(mode: Mode, balance: bool) -> (usize, usize) {
    let clip = load_clip(&PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/mocap/cmu/subject07/07_01.bvh"
    )))
    .unwrap();
    let mut source = ClipSource::new(clip);
    let params = RuntimeParams {
        kinematic_only: !balance,
        ..RuntimeParams::default()
    };
    let db = PrimitiveDatabase::load(&[PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/models/walking.json"
    ))])
    .unwrap();
    let mut pipeline = Pipeline::nao_v50_with(params, mode, Some(db)).unwrap();
    let dir = std::env::temp_dir().join(format!("mimic-alloc-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mut recorder = Recorder::create(&dir, mode).unwrap();
    recorder.on_params(0, &params).unwrap();
    let (params_tx, _params_rx) = mimic_core::runtime::params_channel();
    let (remote, mut observer) = RemoteServer::bind(
        RemoteAddress {
            bind: "127.0.0.1:0".parse().unwrap(),
            peer: mimic_core::net::PeerPolicy::FirstHeard,
        },
        params_tx,
        0.012,
    )
    .unwrap();
    observer.on_params(0, &params).unwrap();
    let workbench = listening_workbench(remote.local_addr());
    // The workbench is heard (its hello and its request) before the ticks start.
    let t0 = std::time::Instant::now();
    while remote.stats().datagrams < 2 {
        assert!(t0.elapsed().as_secs() < 10, "the workbench was not heard");
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    let mut input = TickInput::empty();
    let mut output = TickOutput::empty();
    let mut state = RobotState::default();
    state.joints.position_rad = *pipeline.stand_pose_rad();
    state.imu.accelerometer_mps2 = [0.0, 0.0, 9.81];
    let mut changed = params;
    changed.imitation_gain = 0.5;
    let mut run = |tick: u64, pipeline: &mut Pipeline, recorder: &mut Recorder| {
        state.cycle = tick;
        state.time_s = tick as f64 * 0.012;
        input.set_robot(&state);
        input.tick = tick;
        source.poll(state.time_s, &mut input);
        if tick == 150 {
            pipeline.set_params(changed).unwrap();
            recorder.on_params(tick, &changed).unwrap();
            observer.on_params(tick, &changed).unwrap();
        }
        while let Some(r) = observer.poll_request() {
            pipeline.operator_request(r);
        }
        pipeline.tick(&input, &mut output);
        recorder.on_tick(&input, &output).unwrap();
        observer.on_tick(&input, &output).unwrap();
        state.joints.position_rad = output.command.position_rad;
        if tick > 0 {
            assert_eq!(output.balance.active, balance, "tick {tick}");
        }
        (output.input_fresh, output.primitive.valid)
    };
    for tick in 0..30 {
        run(tick, &mut pipeline, &mut recorder);
    }
    assert!(pipeline.is_tracking_ready());
    assert_eq!(pipeline.is_predictor_ready(), mode == Mode::Predict);
    let before = allocations();
    let mut fresh = 0;
    let mut valid = 0;
    for tick in 30..230 {
        let (f, v) = run(tick, &mut pipeline, &mut recorder);
        fresh += usize::from(f);
        valid += usize::from(v);
    }
    let n = allocations() - before;
    let heard = workbench.join().unwrap();
    let stats = remote.stop();
    assert!(
        heard > 0 && stats.requests == 1,
        "{heard} telemetry datagrams, {stats:?}"
    );
    recorder.finish().unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(
        valid > 150,
        mode != Mode::Direct,
        "{valid} ticks with a primitive"
    );
    (n, fresh)
}

/// A workbench on another thread: it says hello, asks for stiffness once and counts the
/// telemetry datagrams it gets for a second.
fn listening_workbench(robot: std::net::SocketAddr) -> std::thread::JoinHandle<usize> {
    std::thread::spawn(move || {
        let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(std::time::Duration::from_millis(20)))
            .unwrap();
        let mut buf = Vec::new();
        for m in [
            RemoteMessage::Hello,
            RemoteMessage::Request {
                seq: 1,
                request: mimic_core::runtime::OperatorRequest::StiffnessOn,
            },
        ] {
            encode(&m, &mut buf).unwrap();
            socket.send_to(&buf, robot).unwrap();
        }
        let mut heard = 0;
        let mut datagram = vec![0u8; 65536];
        let t0 = std::time::Instant::now();
        while t0.elapsed().as_secs_f64() < 1.0 {
            if let Ok(n) = socket.recv(&mut datagram) {
                heard += usize::from(matches!(
                    decode(&datagram[..n]),
                    Ok(RemoteMessage::Telemetry(_))
                ));
            }
        }
        heard
    })
}

#[test]
fn steady_state_tick_does_not_allocate() {
    for (mode, balance) in [
        (Mode::Direct, false),
        (Mode::Predict, false),
        (Mode::Reproduce, false),
        (Mode::Direct, true),
        (Mode::Predict, true),
    ] {
        let (n, fresh) = steady_state(mode, balance);
        assert_eq!(
            n, 0,
            "{mode:?} (balance {balance}): {n} allocations in 200 steady-state ticks"
        );
        assert!(
            fresh > 150,
            "{mode:?}: only {fresh} fresh ticks: the test did not exercise tracking"
        );
    }
}
