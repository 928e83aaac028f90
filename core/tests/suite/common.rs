//! Helpers the loopback tests share: a free UDP port, a mock LoLA server with the robot in
//! its stand pose, a clip streamed as MVN from another thread, and the checks of a start's
//! stiffness ramp from the measured pose.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use mimic_core::mocap::mvn_stream::{MvnSender, SendReport, SenderConfig};
use mimic_core::mocap::skeleton::HumanClip;
use mimic_core::robot::mock::{MockConfig, MockLolaServer};
use mimic_core::robot::JointArray;

/// A UDP port on 127.0.0.1 that was free a moment ago.
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A mock LoLA server on `sock` whose robot starts in `stand`.
pub fn standing_mock(sock: &Path, stand: JointArray) -> MockLolaServer {
    let mut mc = MockConfig::new(sock);
    mc.initial_position_rad = stand;
    MockLolaServer::start(mc).unwrap()
}

/// Streams `clip` to 127.0.0.1:`port` with `config` from 0.3 s on (so the receiver is up),
/// until its end or `stop`.
pub fn stream_later(
    port: u16,
    clip: HumanClip,
    config: SenderConfig,
    stop: Arc<AtomicBool>,
) -> JoinHandle<SendReport> {
    std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(300));
        let mut tx = MvnSender::connect(&format!("127.0.0.1:{port}"), config).unwrap();
        tx.stream_clip(&clip, &stop).unwrap()
    })
}

/// The commands a robot got from a start (power-on, or a link connected again) hold its
/// `measured` pose at first, within one 12 ms cycle's velocity limit, with stiffness near
/// zero; stiffness then rises over the `ramp_s` ramp (never down during it, under 0.7
/// halfway, over 0.75 after it); no command moves a joint faster than its limit.
pub fn assert_start_ramp(
    cmds: &[mimic_core::robot::RobotCommand],
    measured: &JointArray,
    limits: &mimic_core::robot::safety::JointLimits,
    ramp_s: f64,
) {
    let ramp_cycles = (ramp_s / 0.012) as usize;
    assert!(cmds.len() > ramp_cycles + 5, "{} commands", cmds.len());
    for (j, (q, m)) in cmds[0].position_rad.iter().zip(measured).enumerate() {
        assert!(
            (q - m).abs() <= limits.max_velocity_radps[j] * 0.012 + 1e-5,
            "joint {j}: first command {q} vs measured {m}"
        );
    }
    let stiffness = |k: usize| cmds[k].stiffness.iter().copied().fold(0.0f64, f64::max);
    assert!(stiffness(0) < 0.05, "first stiffness {}", stiffness(0));
    assert!((0..ramp_cycles).all(|k| stiffness(k + 1) >= stiffness(k) - 1e-9));
    assert!(
        stiffness(ramp_cycles / 2) < 0.7,
        "{}",
        stiffness(ramp_cycles / 2)
    );
    assert!(
        stiffness(ramp_cycles + 5) > 0.75,
        "{}",
        stiffness(ramp_cycles + 5)
    );
    for w in cmds.windows(2) {
        for (j, (a, b)) in w[0].position_rad.iter().zip(&w[1].position_rad).enumerate() {
            assert!(
                (b - a).abs() <= limits.max_velocity_radps[j] * 0.012 + 1e-5,
                "joint {j} jumps {}",
                (b - a).abs()
            );
        }
    }
}

/// The commands a mock LoLA got around an emergency stop made while it sent state `at`: up
/// before (some command above 0.7 stiffness), and from the command answering the next state
/// on (the state in flight may still be answered as before) stiffness ramps down, only
/// down, to below 0.05, over more than 100 commands.
pub fn assert_stops_from(commands: &[mimic_core::robot::mock::ReceivedCommand], at: u64) {
    let max_stiffness = |c: &mimic_core::robot::mock::ReceivedCommand| {
        c.command.stiffness.iter().copied().fold(0.0f64, f64::max)
    };
    let before: Vec<f64> = commands
        .iter()
        .filter(|c| c.after_state.is_some_and(|s| s + 1 < at))
        .map(max_stiffness)
        .collect();
    assert!(before.iter().any(|&s| s > 0.7), "{before:?}");
    let after: Vec<f64> = commands
        .iter()
        .filter(|c| c.after_state.is_some_and(|s| s >= at))
        .map(max_stiffness)
        .collect();
    assert!(after.len() > 100, "{} commands after the stop", after.len());
    let last_before = *before.last().unwrap();
    assert!(
        after[1] < last_before,
        "{last_before} then {:?}",
        &after[..5]
    );
    assert!(after.windows(2).all(|w| w[1] <= w[0] + 1e-12), "{after:?}");
    assert!(*after.last().unwrap() < 0.05, "{after:?}");
}
