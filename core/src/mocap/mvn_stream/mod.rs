//! Live Xsens MVN network streaming (the MXTP protocol over UDP): codec, receiver and
//! a sender that replays any clip as if a suit were streaming.
//!
//! * [`codec`]: the 24-byte `MXTP##` header and the payloads of types 01, 02, 12, 13,
//!   24 and 25 (MVN real-time network streaming protocol specification, rev. N),
//!   decoded without allocation.
//! * [`receiver`]: UDP receiver (default port [`DEFAULT_PORT`] 9763), multi-datagram
//!   reassembly, accounting of lost, duplicated, reordered, late, truncated and
//!   malformed datagrams, the latest pose as a [`HumanFrame`], and a receiver thread.
//! * [`sender`]: MXTP02 replay of a [`HumanClip`] in real time, with datagram
//!   splitting and seeded fault injection for tests.
//!
//! Conventions: frames are in the canonical model (metres, Z up, X forward,
//! `world_from_segment` with the origin at the proximal joint, segment id = index + 1
//! in [`Segment::ALL`]); `t_s` of a received frame is the MVN time code (milliseconds
//! since MVN's clock started) in seconds. Type-02 positions are metres on the wire by
//! default, type-01 centimetres (see [`codec`] on the specification's units).
//!
//! [`HumanFrame`]: crate::mocap::skeleton::HumanFrame
//! [`HumanClip`]: crate::mocap::skeleton::HumanClip
//! [`Segment::ALL`]: crate::mocap::skeleton::Segment::ALL

pub mod codec;
pub mod receiver;
pub mod sender;

pub use codec::{Datagram, Header, MessageType, MxtpError, StreamUnits};
pub use receiver::{
    is_mvn_url, LatestSample, MvnReceiver, PoseFormat, PushOutcome, Reassembler, ReceiverConfig,
    ReceiverThread, StreamExtras, StreamSample, StreamStats,
};
pub use sender::{
    FaultConfig, FaultCounts, MvnSender, Outage, SendReport, SenderConfig, XorShift64,
};

use std::net::SocketAddr;
use thiserror::Error;

/// Default UDP port of MVN network streaming ("9 = X, M = 6, E = 3", spec §2.3).
pub const DEFAULT_PORT: u16 = 9763;

/// Errors of the stream receiver and sender.
#[derive(Debug, Error)]
pub enum StreamError {
    #[error("cannot bind UDP socket {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("UDP socket {addr}: {op} failed: {source}")]
    Socket {
        addr: SocketAddr,
        op: &'static str,
        source: std::io::Error,
    },
    #[error("cannot resolve {target}: {source}")]
    Resolve {
        target: String,
        source: std::io::Error,
    },
    #[error("{target} resolves to no address")]
    NoAddress { target: String },
    #[error("sending to {addr} failed: {source}")]
    Send {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("bad MVN source URL {url:?}: {reason}")]
    BadUrl { url: String, reason: &'static str },
    #[error("bad MVN source URL {url:?}: {source}")]
    BadSender {
        url: String,
        source: crate::net::FromQueryError,
    },
    #[error("stream rate {rate_hz} Hz must be positive and finite")]
    BadRate { rate_hz: f64 },
    #[error("fault probability {name} = {probability} is outside 0..=1")]
    BadProbability {
        name: &'static str,
        probability: f64,
    },
    #[error(
        "max datagram size {max_datagram_len} B cannot carry 23 segments in at most 128 \
         datagrams (24-byte header + 32 bytes per segment)"
    )]
    DatagramTooSmall { max_datagram_len: usize },
    #[error("clip {clip:?} has no frames to stream")]
    EmptyClip { clip: String },
    #[error(transparent)]
    Codec(#[from] MxtpError),
    #[error("MVN receiver thread panicked")]
    ThreadPanicked,
}

#[cfg(test)]
mod tests {
    use super::codec::{encode_euler_datagram, euler_item_from_pose, Header, MessageType};
    use super::*;
    use crate::mocap::skeleton::SideSegments;
    use crate::mocap::skeleton::{
        ClipMeta, FootPoints, HumanClip, HumanFrame, LengthUnit, Segment, Side, SEGMENT_COUNT,
    };
    use crate::spatial::{Iso3, Quat, Vec3};
    use nalgebra as na;
    use std::sync::atomic::AtomicBool;
    use std::time::{Duration, Instant};

    /// A synthetic walking-like clip: every segment present, all moving and turning.
    pub(crate) fn synthetic_clip(rate_hz: f64, n: usize) -> HumanClip {
        let frames = (0..n)
            .map(|k| {
                let t = k as f64 / rate_hz;
                let mut f = HumanFrame::empty(t);
                let yaw = 0.3 * (0.7 * t).sin();
                let pelvis = Vec3::new(
                    0.8 * t,
                    0.05 * (6.0 * t).sin(),
                    0.95 + 0.02 * (12.0 * t).cos(),
                );
                for s in Segment::ALL {
                    let i = s.index() as f64;
                    let local = Vec3::new(
                        0.05 * (i * 0.7).cos(),
                        0.15 * (i * 1.3).sin(),
                        0.9 - 0.08 * i,
                    );
                    let swing = Quat::from_euler_angles(
                        0.2 * (3.0 * t + i).sin(),
                        0.4 * (6.0 * t + 0.5 * i).sin(),
                        yaw,
                    );
                    let p = pelvis + Quat::from_axis_angle(&Vec3::z_axis(), yaw) * local
                        - Vec3::new(0.0, 0.0, 0.9);
                    f.segments[s.index()] =
                        Some(Iso3::from_parts(na::Translation3::from(p), swing));
                }
                for side in Side::BOTH {
                    let heel = f.position(side.foot()).unwrap();
                    let toe = f.position(side.toe()).unwrap();
                    f.feet[side.index()] = Some(FootPoints {
                        heel_in_world: heel,
                        toe_in_world: toe,
                    });
                }
                f
            })
            .collect();
        HumanClip {
            meta: ClipMeta::in_metres("synthetic", "mvn_stream test", "mvn"),
            rate_hz,
            frames,
            contacts: None,
        }
    }

    fn loopback_rx() -> MvnReceiver {
        MvnReceiver::bind(&ReceiverConfig {
            bind: "127.0.0.1:0".parse().unwrap(),
            ..ReceiverConfig::default()
        })
        .unwrap()
    }

    /// Streams `clip` to a receiver on loopback; returns every delivered sample.
    fn stream(
        clip: HumanClip,
        config: SenderConfig,
    ) -> (Vec<StreamSample>, StreamStats, SendReport) {
        let mut rx = loopback_rx();
        let addr = rx.local_addr();
        let tx = std::thread::spawn(move || {
            let mut tx = MvnSender::connect_addr(addr, config).unwrap();
            tx.stream_clip(&clip, &AtomicBool::new(false)).unwrap()
        });
        let mut got = Vec::new();
        loop {
            match rx.recv_sample(Duration::from_millis(300)).unwrap() {
                Some(s) => got.push(s.clone()),
                None if tx.is_finished() => break,
                None => {}
            }
        }
        let report = tx.join().unwrap();
        (got, rx.stats(), report)
    }

    fn assert_same_poses(clip: &HumanClip, got: &[StreamSample]) {
        for s in got {
            let k = s.sample_counter as usize;
            let want = &clip.frames[k];
            assert!(
                (s.frame.t_s - want.t_s).abs() <= 0.5e-3 + 1e-9,
                "t {} vs {}",
                s.frame.t_s,
                want.t_s
            );
            for seg in Segment::ALL {
                let a = s.frame.pose(seg).unwrap();
                let b = want.pose(seg).unwrap();
                // Positions are exactly the f32 roundings of the originals.
                let bp = b.translation.vector.map(|v| f64::from(v as f32));
                assert_eq!(a.translation.vector, bp, "sample {k} {seg:?}");
                let ang = a.rotation.angle_to(&b.rotation);
                assert!(ang < 1e-6, "sample {k} {seg:?}: {ang} rad");
            }
            for side in Side::BOTH {
                let f = s.frame.foot(side).unwrap();
                let want = FootPoints::from_mvn_segments(
                    s.frame.pose(side.foot()).unwrap(),
                    s.frame.pose(side.toe()).unwrap(),
                );
                assert_eq!(*f, want);
            }
        }
    }

    #[test]
    fn a_looping_stream_walks_on_instead_of_jumping_back() {
        // Regression: `mimic stream --loop` sent the clip again from its first frame, so the
        // performer jumped back metres at every loop, and the soak's robot fell at one.
        let clip = crate::mocap::load::load_clip(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../assets/mocap/cmu/subject07/07_01.bvh"
        )))
        .unwrap();
        let mut rx = loopback_rx();
        let addr = rx.local_addr();
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let stop_tx = std::sync::Arc::clone(&stop);
        let config = SenderConfig {
            looping: true,
            ..SenderConfig::default()
        };
        let sent = clip.clone();
        let tx = std::thread::spawn(move || {
            let mut tx = MvnSender::connect_addr(addr, config).unwrap();
            tx.stream_clip(&sent, &stop_tx).unwrap()
        });
        let start = std::time::Instant::now();
        let mut pelvis = Vec::new();
        while start.elapsed() < Duration::from_secs_f64(2.0 * clip.duration_s() + 0.5) {
            if let Some(s) = rx.recv_sample(Duration::from_millis(300)).unwrap() {
                pelvis.push(s.frame.position(Segment::Pelvis).unwrap());
            }
        }
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let report = tx.join().unwrap();
        assert!(report.loops >= 2, "{report:?}");
        let largest_step = pelvis
            .windows(2)
            .map(|w| (w[1] - w[0]).xy().norm())
            .fold(0.0, f64::max);
        // 1.4 m/s at 120 Hz is 12 mm per sample.
        assert!(largest_step < 0.05, "the pelvis jumped {largest_step} m");
        let start_x = pelvis.first().unwrap().x;
        let walked = pelvis
            .iter()
            .map(|p| (p.x - start_x).abs())
            .fold(0.0, f64::max);
        let clip_span = {
            let xs: Vec<f64> = clip
                .frames
                .iter()
                .filter_map(|f| f.position(Segment::Pelvis).map(|p| p.x))
                .collect();
            xs.iter().cloned().fold(f64::MIN, f64::max)
                - xs.iter().cloned().fold(f64::MAX, f64::min)
        };
        assert!(
            walked > 1.5 * clip_span,
            "walked {walked} m, the clip spans {clip_span} m"
        );
    }

    #[test]
    fn loopback_round_trip_single_datagram() {
        let clip = synthetic_clip(120.0, 121);
        let (got, st, rep) = stream(clip.clone(), SenderConfig::default());
        assert_eq!(rep.samples, 121);
        assert_eq!(rep.datagrams, 121);
        assert_eq!(
            st.received, rep.datagrams,
            "the loopback itself dropped datagrams: {st:?}"
        );
        assert_eq!(got.len(), 121, "{st:?}");
        assert_eq!(
            (st.lost, st.duplicates, st.reordered, st.late, st.malformed),
            (0, 0, 0, 0, 0)
        );
        let counters: Vec<u32> = got.iter().map(|s| s.sample_counter).collect();
        assert_eq!(counters, (0..121).collect::<Vec<u32>>());
        assert_same_poses(&clip, &got);
        // Real time: 120 periods at 120 Hz take one second.
        assert!(rep.duration_s >= 120.0 / 120.0 - 2e-3, "{}", rep.duration_s);
        assert!(rep.duration_s < 2.0, "{}", rep.duration_s);
    }

    #[test]
    fn loopback_round_trip_multi_datagram() {
        let clip = synthetic_clip(240.0, 120);
        let config = SenderConfig {
            max_datagram_len: 24 + 5 * 32,
            ..SenderConfig::default()
        };
        let (got, st, rep) = stream(clip.clone(), config);
        assert_eq!(rep.datagrams, 120 * 5);
        assert_eq!(st.received, rep.datagrams, "{st:?}");
        assert_eq!(got.len(), 120, "{st:?}");
        assert!(got.iter().all(|s| s.datagrams == 5));
        assert_eq!((st.lost, st.incomplete, st.reordered), (0, 0, 0));
        assert_same_poses(&clip, &got);
    }

    #[test]
    fn loopback_resampled_rate() {
        let clip = synthetic_clip(120.0, 121);
        let config = SenderConfig {
            rate_hz: Some(60.0),
            ..SenderConfig::default()
        };
        let (got, st, rep) = stream(clip.clone(), config);
        assert_eq!(rep.samples, 61);
        assert_eq!(got.len(), 61, "{st:?}");
        // Every second frame of the 120 Hz clip.
        for s in &got {
            let want = &clip.frames[2 * s.sample_counter as usize];
            let a = s.frame.position(Segment::Head).unwrap();
            let b = want.position(Segment::Head).unwrap();
            assert!((a - b).norm() < 1e-6, "{}", (a - b).norm());
        }
    }

    #[test]
    fn injected_faults_are_counted_single_datagram() {
        let rate = 200.0;
        let clip = synthetic_clip(rate, 401);
        let config = SenderConfig {
            faults: Some(FaultConfig {
                seed: 2024,
                loss: 0.05,
                duplicate: 0.05,
                reorder: 0.05,
                outage: Some(Outage {
                    start_s: 0.8,
                    duration_s: 0.25,
                }),
            }),
            ..SenderConfig::default()
        };
        let (got, st, rep) = stream(clip, config);
        let f = rep.faults;
        assert_eq!(
            st.received, rep.datagrams,
            "the loopback itself dropped datagrams: {st:?}"
        );
        assert_eq!(f.outage_samples, 50, "{f:?}");
        assert!(
            f.samples_lost > f.outage_samples && f.duplicated > 5 && f.reordered > 5,
            "{f:?}"
        );
        assert_eq!(st.lost, f.samples_lost, "{st:?} vs {f:?}");
        assert_eq!(st.duplicates, f.duplicated, "{st:?} vs {f:?}");
        assert_eq!(st.reordered, f.reordered, "{st:?} vs {f:?}");
        // A reordered single-datagram sample arrives after its successor: late.
        assert_eq!(st.late, f.reordered, "{st:?} vs {f:?}");
        assert_eq!(st.incomplete, 0);
        assert_eq!(
            st.samples_complete,
            rep.samples - f.samples_lost - f.reordered
        );
        assert_eq!(got.len() as u64, st.samples_complete);
        // Delivered samples only move forward.
        assert!(got
            .windows(2)
            .all(|w| w[1].sample_counter > w[0].sample_counter));
        // The outage shows as a gap of at least its length in the arrivals.
        let gap = got
            .windows(2)
            .map(|w| w[1].received_at - w[0].received_at)
            .max()
            .unwrap();
        assert!(gap >= Duration::from_millis(240), "{gap:?}");
    }

    #[test]
    fn injected_faults_are_counted_multi_datagram() {
        let clip = synthetic_clip(200.0, 300);
        let config = SenderConfig {
            max_datagram_len: 24 + 6 * 32,
            faults: Some(FaultConfig {
                seed: 7,
                loss: 0.03,
                duplicate: 0.03,
                reorder: 0.03,
                outage: Some(Outage {
                    start_s: 0.5,
                    duration_s: 0.1,
                }),
            }),
            ..SenderConfig::default()
        };
        let (got, st, rep) = stream(clip, config);
        let f = rep.faults;
        assert_eq!(
            st.received, rep.datagrams,
            "the loopback itself dropped datagrams: {st:?}"
        );
        assert!(
            f.samples_damaged > 5 && f.duplicated > 5 && f.reordered > 5,
            "{f:?}"
        );
        assert_eq!(st.lost, f.samples_lost, "{st:?} vs {f:?}");
        assert_eq!(st.incomplete, f.samples_damaged, "{st:?} vs {f:?}");
        assert_eq!(st.duplicates, f.duplicated, "{st:?} vs {f:?}");
        assert_eq!(st.reordered, f.reordered, "{st:?} vs {f:?}");
        assert_eq!(st.late, 0, "{st:?}");
        assert_eq!(
            st.samples_complete,
            rep.samples - f.samples_lost - f.samples_damaged,
            "{st:?} vs {f:?}"
        );
        assert_eq!(got.len() as u64, st.samples_complete);
    }

    #[test]
    fn receiver_thread_publishes_latest() {
        let clip = synthetic_clip(120.0, 60);
        let rx = ReceiverThread::spawn(&ReceiverConfig {
            bind: "127.0.0.1:0".parse().unwrap(),
            ..ReceiverConfig::default()
        })
        .unwrap();
        let mailbox = std::sync::Arc::clone(rx.mailbox());
        let mut tx = MvnSender::connect_addr(rx.local_addr(), SenderConfig::default()).unwrap();
        let mut out = StreamSample::empty(Instant::now());
        let mut seen = 0;
        let mut newer = 0;
        for (k, f) in clip.frames.iter().enumerate() {
            tx.send_frame(f, (k * 1000 / 120) as u32).unwrap();
            std::thread::sleep(Duration::from_millis(2));
            if let Some(s) = mailbox.read_newer(seen, &mut out) {
                seen = s;
                newer += 1;
            }
        }
        let deadline = Instant::now() + Duration::from_secs(5);
        while rx.stats().samples_complete < 60 && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        let latest = rx.latest().unwrap();
        assert_eq!(latest.sample_counter, 59);
        let a = latest.frame.position(Segment::LeftHand).unwrap();
        let b = clip.frames[59].position(Segment::LeftHand).unwrap();
        assert!((a - b).norm() < 1e-6);
        assert!(newer > 10, "{newer}");
        let st = rx.stop().unwrap();
        assert_eq!(st.samples_complete, 60, "{st:?}");
    }

    #[test]
    fn poll_drains_without_blocking() {
        let clip = synthetic_clip(100.0, 3);
        let mut rx = loopback_rx();
        let mut tx = MvnSender::connect_addr(rx.local_addr(), SenderConfig::default()).unwrap();
        let t = Instant::now();
        assert!(!rx.poll().unwrap());
        assert!(t.elapsed() < Duration::from_millis(15), "{:?}", t.elapsed());
        for (k, f) in clip.frames.iter().enumerate() {
            assert_eq!(tx.send_frame(f, 10 * k as u32).unwrap(), 1);
        }
        std::thread::sleep(Duration::from_millis(50));
        assert!(rx.poll().unwrap());
        assert_eq!(rx.latest().unwrap().sample_counter, 2);
        assert_eq!(rx.stats().samples_complete, 3);
        assert!(!rx.poll().unwrap());
        // Blocking read times out cleanly.
        assert!(rx.recv_sample(Duration::from_millis(30)).unwrap().is_none());
    }

    #[test]
    fn euler_stream_gives_the_same_poses() {
        let clip = synthetic_clip(100.0, 5);
        let mut r = Reassembler::new(0, PoseFormat::Euler, StreamUnits::default());
        let mut buf = [0u8; 1024];
        for (k, f) in clip.frames.iter().enumerate() {
            let items: Vec<_> = Segment::ALL
                .iter()
                .map(|s| {
                    euler_item_from_pose(
                        s.mvn_id() as i32,
                        f.pose(*s).unwrap(),
                        LengthUnit::Centimetres,
                    )
                })
                .collect();
            let h = Header::single(MessageType::PoseEuler, k as u32, (k * 10) as u32);
            let n = encode_euler_datagram(&h, &items, &mut buf).unwrap();
            assert_eq!(r.push(&buf[..n], Instant::now()), PushOutcome::Delivered);
            let got = &r.latest().unwrap().frame;
            for s in Segment::ALL {
                let (a, b) = (got.pose(s).unwrap(), f.pose(s).unwrap());
                assert!((a.translation.vector - b.translation.vector).norm() < 1e-5);
                assert!(a.rotation.angle_to(&b.rotation) < 1e-4);
            }
        }
        assert_eq!(SEGMENT_COUNT, 23);
    }

    /// A sender on loopback address `from`.
    fn sender_from(from: &str, to: SocketAddr) -> MvnSender {
        let config = SenderConfig {
            from: Some(from.parse().unwrap()),
            ..SenderConfig::default()
        };
        MvnSender::connect_addr(to, config).unwrap()
    }

    /// Sends `frames` of `clip` as the sender's next samples.
    fn send(tx: &mut MvnSender, clip: &HumanClip, frames: std::ops::Range<usize>) {
        for k in frames {
            tx.send_frame(&clip.frames[k], (k * 10) as u32).unwrap();
        }
    }

    fn drain(rx: &mut MvnReceiver) -> Vec<StreamSample> {
        let mut got = Vec::new();
        while let Some(s) = rx.recv_sample(Duration::from_millis(150)).unwrap() {
            got.push(s.clone());
        }
        got
    }

    #[test]
    fn the_stream_is_pinned_to_its_first_valid_sender() {
        let clip = synthetic_clip(100.0, 20);
        let mut rx = loopback_rx();
        let to = rx.local_addr();
        // A stranger's garbage first: invalid, so it does not take the stream.
        let stranger = std::net::UdpSocket::bind("127.0.0.3:0").unwrap();
        stranger.send_to(b"MXTP02 not a pose", to).unwrap();
        let mut a = sender_from("127.0.0.2", to);
        send(&mut a, &clip, 0..10);
        let first = drain(&mut rx);
        assert_eq!(first.len(), 10);
        // The second sender's samples, newer counters and all, are dropped unread.
        let mut b = sender_from("127.0.0.3", to);
        send(&mut b, &clip, 0..20);
        assert!(drain(&mut rx).is_empty());
        let st = rx.stats();
        assert_eq!(
            st.sender.peer.map(|p| p.ip()),
            Some("127.0.0.2".parse().unwrap())
        );
        assert_eq!(st.sender.dropped_foreign, 20, "{st:?}");
        assert_eq!(
            st.sender.last_foreign.map(|p| p.ip()),
            Some("127.0.0.3".parse().unwrap())
        );
        assert_eq!(st.malformed + st.truncated, 1, "{st:?}");
        // The pinned sender goes on being heard.
        send(&mut a, &clip, 10..20);
        assert_eq!(drain(&mut rx).len(), 10);
    }

    #[test]
    fn a_configured_sender_is_the_only_one_heard() {
        let clip = synthetic_clip(100.0, 10);
        let config = ReceiverConfig::from_url("mvn://127.0.0.1:0?from=127.0.0.3").unwrap();
        let mut rx = MvnReceiver::bind(&config).unwrap();
        let to = rx.local_addr();
        send(&mut sender_from("127.0.0.2", to), &clip, 0..10);
        assert!(drain(&mut rx).is_empty());
        send(&mut sender_from("127.0.0.3", to), &clip, 0..10);
        assert_eq!(drain(&mut rx).len(), 10);
        let st = rx.stats();
        assert_eq!((st.sender.dropped_foreign, st.received), (10, 10), "{st:?}");
    }

    #[test]
    fn source_urls_carry_the_sender() {
        use crate::net::{PeerAddr, PeerPolicy};
        let c = ReceiverConfig::from_url("mvn://0.0.0.0:9763?from=192.168.1.20").unwrap();
        assert_eq!(c.bind, "0.0.0.0:9763".parse().unwrap());
        assert_eq!(
            c.peer,
            PeerPolicy::Only(PeerAddr::Host("192.168.1.20".parse().unwrap()))
        );
        let c = ReceiverConfig::from_url("mvn://[::1]:9000?from=[::1]:7").unwrap();
        assert_eq!(c.bind, "[::1]:9000".parse().unwrap());
        assert_eq!(
            c.peer,
            PeerPolicy::Only(PeerAddr::Socket("[::1]:7".parse().unwrap()))
        );
        assert_eq!(
            ReceiverConfig::from_url("mvn://").unwrap().peer,
            PeerPolicy::FirstHeard
        );
        for bad in ["mvn://:9763?from=somehost", "mvn://:9763?to=1.2.3.4"] {
            assert!(
                matches!(
                    ReceiverConfig::from_url(bad),
                    Err(StreamError::BadSender { .. })
                ),
                "{bad}"
            );
        }
    }
}
