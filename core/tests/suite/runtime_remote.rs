//! The robot's remote channel and its link to LoLA, on the mock LoLA server and the
//! loopback range: the workbench's emergency stop reaches the robot with the next command,
//! only the admitted peer steers it, its parameter snapshots come into force (or are
//! refused with the reason), and a LoLA link that closes is connected again with the start's
//! stiffness ramp from the measured pose.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use mimic_core::mocap::load::load_clip;
use mimic_core::net::PeerPolicy;
use mimic_core::robot::lola::{LolaBackend, LolaConfig};
use mimic_core::robot::mock::{MockConfig, MockLolaServer, ReceivedCommand};
use mimic_core::robot::RobotInterface;
use mimic_core::runtime::remote::{
    decode, encode, RemoteAddress, RemoteMessage, RemoteServer, RemoteStats,
};
use mimic_core::runtime::{
    params_channel, run_loop, Backend, ClipSource, LoopOptions, Mode, OperatorRequest, Pipeline,
    RunReport, RuntimeError, RuntimeParams,
};

fn clip_07_05() -> mimic_core::mocap::skeleton::HumanClip {
    load_clip(&PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/mocap/cmu/subject07/07_05.bvh"
    )))
    .unwrap()
}

fn lola_pipeline() -> Pipeline {
    Pipeline::nao_v50(
        RuntimeParams::for_backend(&Backend::Lola(None)).unwrap(),
        Mode::Direct,
    )
    .unwrap()
}

fn socket_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("mimic-remote-{name}-{}.sock", std::process::id()))
}

fn max_stiffness(c: &ReceivedCommand) -> f64 {
    c.command.stiffness.iter().copied().fold(0.0f64, f64::max)
}

/// The workbench's end, as the workbench speaks it: a UDP socket on the loopback range.
struct Workbench {
    socket: UdpSocket,
    robot: SocketAddr,
    seq: u32,
}

impl Workbench {
    fn new(ip: &str, robot: SocketAddr) -> Workbench {
        let socket = UdpSocket::bind(format!("{ip}:0")).unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        Workbench {
            socket,
            robot,
            seq: 0,
        }
    }

    fn send(&self, m: &RemoteMessage) {
        let mut buf = Vec::new();
        encode(m, &mut buf).unwrap();
        self.socket.send_to(&buf, self.robot).unwrap();
    }

    fn request(&mut self, request: OperatorRequest) {
        self.seq += 1;
        // Sent three times, as the workbench does: applied once.
        for _ in 0..3 {
            self.send(&RemoteMessage::Request {
                seq: self.seq,
                request,
            });
        }
    }

    /// Says hello and reads what arrives for `for_s`.
    fn listen(&self, for_s: f64) -> Vec<RemoteMessage> {
        let end = Instant::now() + Duration::from_secs_f64(for_s);
        let mut got = Vec::new();
        let mut buf = vec![0u8; 65536];
        let mut last_hello = None::<Instant>;
        while Instant::now() < end {
            if last_hello.is_none_or(|t| t.elapsed() > Duration::from_millis(200)) {
                self.send(&RemoteMessage::Hello);
                last_hello = Some(Instant::now());
            }
            if let Ok((n, _)) = self.socket.recv_from(&mut buf) {
                got.push(decode(&buf[..n]).unwrap());
            }
        }
        got
    }
}

/// The loop on the mock LoLA with the remote channel in it, on its own thread; the test
/// plays the workbench meanwhile. Returns the loop's result, the channel's counters and
/// the mock's commands.
fn run_with_remote<T: Send + 'static>(
    name: &str,
    cycles: u64,
    peer: PeerPolicy,
    workbench: impl FnOnce(SocketAddr, Arc<MockLolaServer>) -> T + Send + 'static,
) -> (
    Result<RunReport, RuntimeError>,
    RemoteStats,
    Vec<ReceivedCommand>,
    T,
) {
    let path = socket_path(name);
    let mut pipeline = lola_pipeline();
    let mut mc = MockConfig::new(&path);
    mc.max_cycles = Some(cycles);
    mc.initial_position_rad = *pipeline.stand_pose_rad();
    let server = Arc::new(MockLolaServer::start(mc).unwrap());
    let mut backend = LolaBackend::connect(LolaConfig::with_socket_path(&path)).unwrap();
    let (tx, rx) = params_channel();
    let address = RemoteAddress {
        bind: "127.0.0.1:0".parse().unwrap(),
        peer,
    };
    let (remote, mut observer) =
        RemoteServer::bind(address, tx, backend.nominal_cycle_s()).unwrap();
    let addr = remote.local_addr();
    let driver = {
        let server = Arc::clone(&server);
        std::thread::spawn(move || workbench(addr, server))
    };
    let mut source = ClipSource::new(clip_07_05());
    let result = run_loop(
        &mut pipeline,
        &mut backend,
        &mut source,
        Some(&rx),
        &mut observer,
        &LoopOptions::default(),
    );
    let seen = driver.join().unwrap();
    drop(backend);
    let stats = remote.stop();
    let commands = Arc::into_inner(server).unwrap().stop().commands;
    (result, stats, commands, seen)
}

fn wait_for_states(server: &MockLolaServer, n: u64) {
    while server.states_sent() < n {
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// The workbench's emergency stop, sent after 120 cycles, ramps stiffness down from the
/// command answering the next state (the state in flight may already be answered), and
/// nothing raises it again; the workbench sees the latch in the telemetry.
#[test]
fn an_emergency_stop_from_the_workbench_reaches_the_robot_on_the_next_cycle() {
    let (result, stats, commands, (seen_latched, stopped_at)) = run_with_remote(
        "estop",
        400,
        PeerPolicy::Only("127.0.0.1".parse().unwrap()),
        |addr, server| {
            let mut wb = Workbench::new("127.0.0.1", addr);
            let before = wb.listen(0.3);
            assert!(
                before
                    .iter()
                    .any(|m| matches!(m, RemoteMessage::Telemetry(t) if !t.emergency_stopped)),
                "no telemetry before the stop: {} messages",
                before.len()
            );
            wait_for_states(&server, 120);
            let at = server.states_sent();
            wb.request(OperatorRequest::EmergencyStop);
            let after = wb.listen(0.5);
            let latched = after
                .iter()
                .any(|m| matches!(m, RemoteMessage::Telemetry(t) if t.emergency_stopped));
            (latched, at)
        },
    );
    assert!(seen_latched, "the telemetry never showed the stop");
    assert!(
        matches!(result, Err(RuntimeError::LinkLost { .. })),
        "{result:?}"
    );
    assert_eq!(stats.emergency_stops, 1, "{stats:?}");
    assert_eq!(stats.requests, 1, "repeats applied again: {stats:?}");
    assert!(stats.telemetry_sent > 100, "{stats:?}");
    crate::common::assert_stops_from(&commands, stopped_at);
}

/// Pinned to the workbench's socket, the channel ignores a stranger on another loopback
/// address (its stop and its snapshot are dropped and counted, it gets no telemetry); the
/// workbench's snapshot comes into force and is reported back; a snapshot whose balance
/// period is not LoLA's cycle is refused with the reason.
#[test]
fn only_the_admitted_peer_steers_the_robot_and_its_snapshots_come_into_force() {
    let workbench = UdpSocket::bind("127.0.0.1:0").unwrap();
    let wb_addr = workbench.local_addr().unwrap();
    let (result, stats, commands, (stranger_got, replies)) = run_with_remote(
        "peer",
        300,
        PeerPolicy::Only(mimic_core::net::PeerAddr::Socket(wb_addr)),
        |addr, server| {
            let mut stranger = Workbench::new("127.0.0.2", addr);
            stranger.send(&RemoteMessage::Hello);
            stranger.request(OperatorRequest::EmergencyStop);
            let mut p = RuntimeParams::for_backend(&Backend::Lola(None)).unwrap();
            p.safety.dropout_hold_s *= 0.9;
            stranger.send(&RemoteMessage::Params {
                seq: 1,
                params: Box::new(p),
            });
            let stranger_got = stranger.listen(0.3).len();
            wait_for_states(&server, 60);
            let wb = Workbench {
                socket: workbench,
                robot: addr,
                seq: 0,
            };
            wb.socket
                .set_read_timeout(Some(Duration::from_millis(20)))
                .unwrap();
            let mut wanted = RuntimeParams::for_backend(&Backend::Lola(None)).unwrap();
            wanted.safety.dropout_hold_s = 0.61;
            wb.send(&RemoteMessage::Params {
                seq: 2,
                params: Box::new(wanted),
            });
            let mut wrong = wanted;
            wrong.balance.preview.dt_s = 0.01;
            wb.send(&RemoteMessage::Params {
                seq: 3,
                params: Box::new(wrong),
            });
            (stranger_got, wb.listen(1.5))
        },
    );
    assert!(matches!(result, Err(RuntimeError::LinkLost { .. })));
    assert_eq!(stranger_got, 0, "the stranger got telemetry");
    assert!(stats.peer.dropped_foreign >= 5, "{stats:?}");
    assert_eq!(
        stats.peer.last_foreign.map(|a| a.ip()),
        Some("127.0.0.2".parse().unwrap())
    );
    assert_eq!(stats.emergency_stops, 0, "{stats:?}");
    assert_eq!(
        (stats.snapshots, stats.snapshots_refused),
        (1, 1),
        "{stats:?}"
    );
    let in_force = replies.iter().rev().find_map(|m| match m {
        RemoteMessage::ParamsInForce { tick, params } => Some((*tick, **params)),
        _ => None,
    });
    let (tick, params) = in_force.expect("no snapshot in force reported");
    assert!(tick > 0, "the start's snapshot, not the new one");
    assert_eq!(params.safety.dropout_hold_s, 0.61);
    let refusal = replies.iter().find_map(|m| match m {
        RemoteMessage::Refused { seq, reason } => Some((*seq, reason.clone())),
        _ => None,
    });
    let (seq, reason) = refusal.expect("no refusal");
    assert_eq!(seq, 3);
    assert!(reason.contains("0.012"), "{reason}");
    // The stranger's stop did nothing: the robot kept its stiffness to the end.
    let last = commands.last().map(max_stiffness).unwrap();
    assert!(last > 0.7, "stiffness at the end {last}");
}

/// LoLA closes the link after 150 cycles and comes back 0.3 s later with the robot crouched:
/// with `reconnect_s` the loop connects again, checks the robot again and starts over from
/// the measured pose: the first command to the new link holds the crouch with stiffness
/// near zero, stiffness ramps up as at the start, no joint moves faster than its limit.
/// Without `reconnect_s` the same close ends the run with an error.
#[test]
fn a_lola_link_that_closes_is_connected_again_with_a_stiffness_ramp() {
    let path = socket_path("reconnect");
    let mut pipeline = lola_pipeline();
    let limits = pipeline.safety().config().limits.clone();
    let crouch = mimic_core::robot::nao_crouch_pose();
    let mut first = MockConfig::new(&path);
    first.max_cycles = Some(150);
    first.initial_position_rad = *pipeline.stand_pose_rad();
    let server = MockLolaServer::start(first).unwrap();
    let mut backend = LolaBackend::connect(LolaConfig::with_socket_path(&path)).unwrap();
    let restarter = {
        let path = path.clone();
        std::thread::spawn(move || {
            while !server.is_finished() {
                std::thread::sleep(Duration::from_millis(2));
            }
            let first_commands = server.stop().commands;
            std::thread::sleep(Duration::from_millis(300));
            let mut second = MockConfig::new(&path);
            second.max_cycles = Some(200);
            second.initial_position_rad = crouch;
            let again = MockLolaServer::start(second).unwrap();
            while !again.is_finished() {
                std::thread::sleep(Duration::from_millis(2));
            }
            (first_commands, again.stop())
        })
    };
    let mut source = ClipSource::new(clip_07_05());
    let options = LoopOptions {
        reconnect_s: Some(3.0),
        ..LoopOptions::default()
    };
    let result = run_loop(
        &mut pipeline,
        &mut backend,
        &mut source,
        None,
        &mut mimic_core::runtime::NoObserver,
        &options,
    );
    let (first_commands, second) = restarter.join().unwrap();
    // The second link closes too, and nobody comes back: the run ends with the error, having
    // waited the reconnect time.
    let Err(RuntimeError::LinkLost {
        waited_s, ticks, ..
    }) = result
    else {
        panic!("{result:?}");
    };
    assert_eq!(waited_s, 3.0);
    assert!(ticks > 300, "{ticks} ticks");
    assert_eq!(backend.link_stats().reconnects, 1);
    assert!(first_commands.iter().any(|c| max_stiffness(c) > 0.7));
    let cmds: Vec<_> = second.commands.iter().map(|c| c.command).collect();
    assert!(cmds.len() >= 190, "{} commands on the new link", cmds.len());
    crate::common::assert_start_ramp(
        &cmds,
        &crouch,
        &limits,
        pipeline.params().safety.stiffness_ramp_up_s,
    );
}
