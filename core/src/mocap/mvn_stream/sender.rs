//! MXTP02 sender: replays a [`HumanClip`] as a live MVN stream, with optional faults.
//!
//! * One sample per output tick at `rate_hz` (default: the clip's rate; another rate
//!   samples the clip by interpolation), paced in real time against an absolute
//!   schedule, optionally looping. A loop is seamless, as the workbench plays a clip
//!   ([`crate::mocap::looping`]): at a matching gait phase, each pass carried on where the
//!   last one ended, so the performer walks on instead of jumping back to the start. The
//!   time code is the stream time in milliseconds (it keeps increasing across loops); the
//!   sample counter starts at 0.
//! * Present segments are sent as type-02 items (id = [`Segment::mvn_id`], positions
//!   in [`SenderConfig::unit`], default metres, Z up); absent ones are skipped, as the
//!   specification prescribes. A sample whose items do not fit
//!   [`SenderConfig::max_datagram_len`] is split over several datagrams (index 0, 1,
//!   …, the last flagged), at most 128.
//! * Fault injection for tests ([`FaultConfig`]): per datagram, with a seeded
//!   xorshift64 generator, drop (loss), hold back behind the next datagram (reorder)
//!   or send twice (duplicate), plus an outage window in stream time that drops
//!   everything. The first sample, and the last one of a non-looping run, are never
//!   faulted, so every fault is observable by a receiver; the datagram after a held
//!   one is always sent; a held datagram released by an outage goes out in order and
//!   is not counted as reordered. [`FaultCounts`] says what was done.
//!
//! The per-sample path does not allocate: items and datagram buffers are allocated
//! once in [`MvnSender::connect`].

use super::codec::{
    encode_quaternion_datagram, quaternion_item_from_pose, Header, MessageType, QuaternionItem,
    HEADER_LEN, MAX_DATAGRAM_INDEX, MAX_UDP_PAYLOAD, QUATERNION_ITEM_LEN,
};
use super::StreamError;
use crate::mocap::looping::{LoopedPlayback, PlaybackStep};
use crate::mocap::skeleton::{HumanClip, HumanFrame, LengthUnit, Segment, SEGMENT_COUNT};
use crate::mocap::stance::StanceParams;
use serde::Serialize;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr, ToSocketAddrs, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Sender options.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct SenderConfig {
    /// Output rate, Hz; `None` sends the clip's frames at the clip's rate.
    pub rate_hz: Option<f64>,
    /// Start over at the end of the clip (until the stop flag is set).
    pub looping: bool,
    /// Largest datagram, bytes (default 1472: one Ethernet frame).
    pub max_datagram_len: usize,
    pub character_id: u8,
    /// Unit of the positions on the wire (default metres, as MVN sends type 02).
    pub unit: LengthUnit,
    pub faults: Option<FaultConfig>,
    /// Local address to send from (default: the unspecified address of the target's
    /// family); tests play a second sender from another loopback address with it.
    pub from: Option<IpAddr>,
}

impl Default for SenderConfig {
    fn default() -> Self {
        SenderConfig {
            rate_hz: None,
            looping: false,
            max_datagram_len: super::codec::ETHERNET_DATAGRAM_LEN,
            character_id: 0,
            unit: LengthUnit::Metres,
            faults: None,
            from: None,
        }
    }
}

/// Faults to inject (probabilities per datagram, 0..=1).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct FaultConfig {
    /// Seed of the xorshift64 generator (0 is replaced by a fixed constant).
    pub seed: u64,
    pub loss: f64,
    pub duplicate: f64,
    pub reorder: f64,
    /// Everything with stream time in `[start_s, start_s + duration_s)` is dropped.
    pub outage: Option<Outage>,
}

/// An outage window in stream time.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Outage {
    pub start_s: f64,
    pub duration_s: f64,
}

/// What the fault injector did.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct FaultCounts {
    /// Datagrams dropped (loss and outage).
    pub datagrams_dropped: u64,
    /// Samples of which every datagram was dropped.
    pub samples_lost: u64,
    /// Samples of which some, not all, datagrams were dropped.
    pub samples_damaged: u64,
    /// Datagrams sent twice.
    pub duplicated: u64,
    /// Datagrams sent after the datagram that followed them.
    pub reordered: u64,
    /// Datagrams dropped by the outage window.
    pub outage_datagrams: u64,
    /// Samples inside the outage window.
    pub outage_samples: u64,
}

/// Totals of a sender.
#[derive(Copy, Clone, Debug, Default, PartialEq, Serialize)]
pub struct SendReport {
    /// Samples produced (each with a new sample counter).
    pub samples: u64,
    /// Datagrams put on the wire (duplicates included).
    pub datagrams: u64,
    pub bytes: u64,
    /// Completed passes over the clip.
    pub loops: u64,
    /// Ticks that started more than one period behind schedule.
    pub late_ticks: u64,
    /// Wall time of [`MvnSender::stream_clip`], seconds.
    pub duration_s: f64,
    pub faults: FaultCounts,
}

/// Small xorshift64 generator (Marsaglia 2003), for reproducible fault injection.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct XorShift64 {
    state: u64,
}

impl XorShift64 {
    /// Generator from a seed (0 is replaced by a fixed non-zero constant).
    pub fn new(seed: u64) -> XorShift64 {
        XorShift64 {
            state: if seed == 0 {
                0x9E37_79B9_7F4A_7C15
            } else {
                seed
            },
        }
    }

    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.state;
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        self.state = x;
        x
    }

    /// Uniform in `[0, 1)`.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.next_f64() < p
    }
}

#[derive(Debug)]
struct FaultInjector {
    cfg: FaultConfig,
    rng: XorShift64,
    held: Vec<u8>,
    holding: bool,
    counts: FaultCounts,
    dropped_in_sample: usize,
}

enum Route {
    Send,
    SendTwice,
    Drop,
    Hold,
    SendThenHeld,
    HeldThenDrop,
}

impl FaultInjector {
    fn decide(&mut self, in_outage: bool, protect: bool) -> Route {
        if in_outage && !protect {
            self.counts.outage_datagrams += 1;
            self.counts.datagrams_dropped += 1;
            self.dropped_in_sample += 1;
            return if self.holding {
                Route::HeldThenDrop
            } else {
                Route::Drop
            };
        }
        if self.holding {
            self.counts.reordered += 1;
            return Route::SendThenHeld;
        }
        if protect {
            return Route::Send;
        }
        if self.rng.chance(self.cfg.loss) {
            self.counts.datagrams_dropped += 1;
            self.dropped_in_sample += 1;
            return Route::Drop;
        }
        if self.rng.chance(self.cfg.reorder) {
            return Route::Hold;
        }
        if self.rng.chance(self.cfg.duplicate) {
            self.counts.duplicated += 1;
            return Route::SendTwice;
        }
        Route::Send
    }

    fn end_sample(&mut self, datagrams: usize, in_outage: bool) {
        if self.dropped_in_sample == datagrams && datagrams > 0 {
            self.counts.samples_lost += 1;
        } else if self.dropped_in_sample > 0 {
            self.counts.samples_damaged += 1;
        }
        if in_outage && self.dropped_in_sample > 0 {
            self.counts.outage_samples += 1;
        }
        self.dropped_in_sample = 0;
    }
}

/// Replays clips as an MXTP02 stream to one UDP target.
#[derive(Debug)]
pub struct MvnSender {
    socket: UdpSocket,
    target: SocketAddr,
    config: SenderConfig,
    items_per_datagram: usize,
    items: Vec<QuaternionItem>,
    buf: Vec<u8>,
    injector: Option<FaultInjector>,
    sample_counter: u32,
    report: SendReport,
}

impl MvnSender {
    /// Resolves `target` (`HOST:PORT`), binds an ephemeral local socket and checks the
    /// configuration.
    pub fn connect(target: &str, config: SenderConfig) -> Result<MvnSender, StreamError> {
        let addr = target
            .to_socket_addrs()
            .map_err(|source| StreamError::Resolve {
                target: target.to_string(),
                source,
            })?
            .next()
            .ok_or_else(|| StreamError::NoAddress {
                target: target.to_string(),
            })?;
        MvnSender::connect_addr(addr, config)
    }

    /// As [`MvnSender::connect`] with a resolved address.
    pub fn connect_addr(
        target: SocketAddr,
        config: SenderConfig,
    ) -> Result<MvnSender, StreamError> {
        if let Some(r) = config.rate_hz {
            if !(r.is_finite() && r > 0.0) {
                return Err(StreamError::BadRate { rate_hz: r });
            }
        }
        if let Some(f) = &config.faults {
            for (name, p) in [
                ("loss", f.loss),
                ("duplicate", f.duplicate),
                ("reorder", f.reorder),
            ] {
                if !(0.0..=1.0).contains(&p) {
                    return Err(StreamError::BadProbability {
                        name,
                        probability: p,
                    });
                }
            }
        }
        let max_len = config.max_datagram_len.min(MAX_UDP_PAYLOAD);
        let items_per_datagram =
            (max_len.saturating_sub(HEADER_LEN) / QUATERNION_ITEM_LEN).min(usize::from(u8::MAX));
        let datagrams = SEGMENT_COUNT.div_ceil(items_per_datagram.max(1));
        if items_per_datagram == 0 || datagrams > usize::from(MAX_DATAGRAM_INDEX) + 1 {
            return Err(StreamError::DatagramTooSmall {
                max_datagram_len: config.max_datagram_len,
            });
        }
        let local = match (config.from, target.ip()) {
            (Some(ip), _) => SocketAddr::new(ip, 0),
            (None, IpAddr::V4(_)) => SocketAddr::new(IpAddr::V4(Ipv4Addr::UNSPECIFIED), 0),
            (None, IpAddr::V6(_)) => SocketAddr::new(IpAddr::V6(Ipv6Addr::UNSPECIFIED), 0),
        };
        let socket = UdpSocket::bind(local).map_err(|source| StreamError::Bind {
            addr: local,
            source,
        })?;
        let buf_len = HEADER_LEN + items_per_datagram * QUATERNION_ITEM_LEN;
        Ok(MvnSender {
            socket,
            target,
            config,
            items_per_datagram,
            items: Vec::with_capacity(SEGMENT_COUNT),
            buf: vec![0u8; buf_len],
            injector: config.faults.map(|cfg| FaultInjector {
                cfg,
                rng: XorShift64::new(cfg.seed),
                held: vec![0u8; buf_len],
                holding: false,
                counts: FaultCounts::default(),
                dropped_in_sample: 0,
            }),
            sample_counter: 0,
            report: SendReport::default(),
        })
    }

    /// The target address.
    pub fn target(&self) -> SocketAddr {
        self.target
    }

    /// Totals so far.
    pub fn report(&self) -> SendReport {
        let mut r = self.report;
        if let Some(inj) = &self.injector {
            r.faults = inj.counts;
        }
        r
    }

    /// Datagrams one full frame (23 segments) takes.
    pub fn datagrams_per_sample(&self) -> usize {
        SEGMENT_COUNT.div_ceil(self.items_per_datagram)
    }

    /// Sends one frame as the next sample with time code `time_code_ms` (faults
    /// apply, except to the first sample). Returns the datagrams put on the wire.
    pub fn send_frame(
        &mut self,
        frame: &HumanFrame,
        time_code_ms: u32,
    ) -> Result<usize, StreamError> {
        let protect = self.sample_counter == 0;
        self.send_sample(frame, time_code_ms, f64::from(time_code_ms) * 1e-3, protect)
    }

    /// Sends a datagram still held back for reordering, in order.
    pub fn flush(&mut self) -> Result<(), StreamError> {
        if let Some(inj) = self.injector.as_mut() {
            if inj.holding {
                inj.holding = false;
                send_to(&self.socket, self.target, &inj.held, &mut self.report)?;
            }
        }
        Ok(())
    }

    fn send_sample(
        &mut self,
        frame: &HumanFrame,
        time_code_ms: u32,
        stream_t_s: f64,
        protect: bool,
    ) -> Result<usize, StreamError> {
        self.items.clear();
        for s in Segment::ALL {
            if let Some(p) = frame.pose(s) {
                let id = i32::try_from(s.mvn_id()).unwrap_or(i32::MAX);
                self.items
                    .push(quaternion_item_from_pose(id, p, self.config.unit));
            }
        }
        let in_outage = self
            .injector
            .as_ref()
            .and_then(|i| i.cfg.outage)
            .is_some_and(|o| stream_t_s >= o.start_s && stream_t_s < o.start_s + o.duration_s);
        let n_dgrams = self.items.len().div_ceil(self.items_per_datagram).max(1);
        let mut header = Header::single(
            MessageType::PoseQuaternion,
            self.sample_counter,
            time_code_ms,
        );
        header.character_id = self.config.character_id;
        let mut sent = 0;
        for k in 0..n_dgrams {
            let lo = (k * self.items_per_datagram).min(self.items.len());
            let hi = ((k + 1) * self.items_per_datagram).min(self.items.len());
            header.datagram_index = u8::try_from(k).unwrap_or(MAX_DATAGRAM_INDEX);
            header.last_datagram = k + 1 == n_dgrams;
            let chunk = self.items.get(lo..hi).unwrap_or_default();
            let len = encode_quaternion_datagram(&header, chunk, &mut self.buf)?;
            let dgram = self.buf.get(..len).unwrap_or_default();
            let Some(inj) = self.injector.as_mut() else {
                send_to(&self.socket, self.target, dgram, &mut self.report)?;
                sent += 1;
                continue;
            };
            match inj.decide(in_outage, protect) {
                Route::Send => {
                    send_to(&self.socket, self.target, dgram, &mut self.report)?;
                    sent += 1;
                }
                Route::SendTwice => {
                    send_to(&self.socket, self.target, dgram, &mut self.report)?;
                    send_to(&self.socket, self.target, dgram, &mut self.report)?;
                    sent += 2;
                }
                Route::Drop => {}
                Route::Hold => {
                    inj.held.clear();
                    inj.held.extend_from_slice(dgram);
                    inj.holding = true;
                }
                Route::SendThenHeld => {
                    send_to(&self.socket, self.target, dgram, &mut self.report)?;
                    send_to(&self.socket, self.target, &inj.held, &mut self.report)?;
                    inj.holding = false;
                    sent += 2;
                }
                Route::HeldThenDrop => {
                    send_to(&self.socket, self.target, &inj.held, &mut self.report)?;
                    inj.holding = false;
                    sent += 1;
                }
            }
        }
        if let Some(inj) = self.injector.as_mut() {
            inj.end_sample(n_dgrams, in_outage);
        }
        self.sample_counter = self.sample_counter.wrapping_add(1);
        self.report.samples += 1;
        Ok(sent)
    }

    /// Streams `clip` in real time (see the module notes) until its end, or until
    /// `stop` is set when looping. Returns the totals of this sender.
    pub fn stream_clip(
        &mut self,
        clip: &HumanClip,
        stop: &AtomicBool,
    ) -> Result<SendReport, StreamError> {
        if clip.frames.is_empty() {
            return Err(StreamError::EmptyClip {
                clip: clip.meta.source.clone(),
            });
        }
        let rate = self.config.rate_hz.unwrap_or(clip.rate_hz);
        if !(rate.is_finite() && rate > 0.0) {
            return Err(StreamError::BadRate { rate_hz: rate });
        }
        let same_rate = self.config.rate_hz.is_none() || (rate - clip.rate_hz).abs() < 1e-9;
        if self.config.looping {
            return if same_rate {
                self.stream_looped(clip, rate, stop)
            } else {
                self.stream_looped(&clip.resample(rate), rate, stop)
            };
        }
        let per_loop = if same_rate {
            clip.frames.len()
        } else {
            (clip.duration_s() * rate + 1e-9).floor() as usize + 1
        };
        let t0_clip = clip.frames.first().map_or(0.0, |f| f.t_s);
        let period = Duration::from_secs_f64(1.0 / rate);
        let start = Instant::now();
        let mut k: u64 = 0;
        'outer: loop {
            for j in 0..per_loop {
                if stop.load(Ordering::Relaxed) {
                    break 'outer;
                }
                let t_stream = k as f64 / rate;
                self.pace(start + Duration::from_secs_f64(t_stream), period);
                let time_code_ms = (t_stream * 1000.0).round().min(f64::from(u32::MAX)) as u32;
                let protect = k == 0 || (!self.config.looping && j + 1 == per_loop);
                if same_rate {
                    if let Some(f) = clip.frames.get(j) {
                        self.send_sample(f, time_code_ms, t_stream, protect)?;
                    }
                } else if let Some(f) = clip.sample(t0_clip + j as f64 / rate) {
                    self.send_sample(&f, time_code_ms, t_stream, protect)?;
                }
                k += 1;
            }
            self.report.loops += 1;
            if !self.config.looping {
                break;
            }
        }
        self.flush()?;
        self.report.duration_s = start.elapsed().as_secs_f64();
        Ok(self.report())
    }
}

impl MvnSender {
    /// Sleeps until `deadline`; a sample already more than a `period` late counts as late.
    fn pace(&mut self, deadline: Instant, period: Duration) {
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        } else if now - deadline > period {
            self.report.late_ticks += 1;
        }
    }

    /// Streams `clip` (at `rate_hz`, its own rate) looping seamlessly until `stop` is set:
    /// the clip's stance changes give the loop ([`LoopedPlayback::of_clip`]) and each wrap carries
    /// the performer on ([`LoopedPlayback`]).
    fn stream_looped(
        &mut self,
        clip: &HumanClip,
        rate_hz: f64,
        stop: &AtomicBool,
    ) -> Result<SendReport, StreamError> {
        let mut playback = LoopedPlayback::of_clip(clip, &StanceParams::default());
        let Some(mut frame) = clip.frames.first().cloned() else {
            return Err(StreamError::EmptyClip {
                clip: clip.meta.source.clone(),
            });
        };
        let period = Duration::from_secs_f64(1.0 / rate_hz);
        let start = Instant::now();
        let mut k: u64 = 0;
        while !stop.load(Ordering::Relaxed) {
            let t_stream = k as f64 / rate_hz;
            self.pace(start + Duration::from_secs_f64(t_stream), period);
            if playback.frame(clip, t_stream, &mut frame) == PlaybackStep::Wrapped {
                self.report.loops += 1;
            }
            let time_code_ms = (t_stream * 1000.0).round().min(f64::from(u32::MAX)) as u32;
            self.send_sample(&frame, time_code_ms, t_stream, k == 0)?;
            k += 1;
        }
        self.flush()?;
        self.report.duration_s = start.elapsed().as_secs_f64();
        Ok(self.report())
    }
}

fn send_to(
    socket: &UdpSocket,
    target: SocketAddr,
    bytes: &[u8],
    report: &mut SendReport,
) -> Result<(), StreamError> {
    loop {
        match socket.send_to(bytes, target) {
            Ok(_) => {
                report.datagrams += 1;
                report.bytes += bytes.len() as u64;
                return Ok(());
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            // Nobody listening (ICMP port unreachable from an earlier datagram): UDP
            // carries on, as MVN does.
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => return Ok(()),
            Err(source) => {
                return Err(StreamError::Send {
                    addr: target,
                    source,
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xorshift_is_reproducible_and_uniform() {
        let mut a = XorShift64::new(42);
        let mut b = XorShift64::new(42);
        let xs: Vec<u64> = (0..5).map(|_| a.next_u64()).collect();
        let ys: Vec<u64> = (0..5).map(|_| b.next_u64()).collect();
        assert_eq!(xs, ys);
        assert_ne!(XorShift64::new(1).next_u64(), XorShift64::new(2).next_u64());
        let mut r = XorShift64::new(7);
        let n = 100_000;
        let mut hits = 0;
        let mut mean = 0.0;
        for _ in 0..n {
            let x = r.next_f64();
            assert!((0.0..1.0).contains(&x));
            mean += x;
            hits += usize::from(r.chance(0.05));
        }
        mean /= n as f64;
        assert!((mean - 0.5).abs() < 0.01, "{mean}");
        let p = hits as f64 / n as f64;
        assert!((p - 0.05).abs() < 0.005, "{p}");
        // Seed 0 must not get stuck at 0.
        assert_ne!(XorShift64::new(0).next_u64(), 0);
    }

    #[test]
    fn bad_configurations_are_typed_errors() {
        let addr: SocketAddr = "127.0.0.1:9".parse().unwrap();
        let small = SenderConfig {
            max_datagram_len: 40,
            ..SenderConfig::default()
        };
        assert!(matches!(
            MvnSender::connect_addr(addr, small),
            Err(StreamError::DatagramTooSmall { .. })
        ));
        let rate = SenderConfig {
            rate_hz: Some(0.0),
            ..SenderConfig::default()
        };
        assert!(matches!(
            MvnSender::connect_addr(addr, rate),
            Err(StreamError::BadRate { .. })
        ));
        let p = SenderConfig {
            faults: Some(FaultConfig {
                seed: 1,
                loss: 1.5,
                duplicate: 0.0,
                reorder: 0.0,
                outage: None,
            }),
            ..SenderConfig::default()
        };
        assert!(matches!(
            MvnSender::connect_addr(addr, p),
            Err(StreamError::BadProbability { name: "loss", .. })
        ));
        let one = SenderConfig {
            max_datagram_len: HEADER_LEN + QUATERNION_ITEM_LEN,
            ..SenderConfig::default()
        };
        let s = MvnSender::connect_addr(addr, one).unwrap();
        assert_eq!(s.datagrams_per_sample(), 23);
        assert!(MvnSender::connect("not a host name at all:xx", SenderConfig::default()).is_err());
    }
}
