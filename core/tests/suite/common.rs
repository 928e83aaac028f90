//! Helpers the loopback tests share: a free UDP port, a mock LoLA server with the robot in
//! its stand pose, and a clip streamed as MVN from another thread.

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
