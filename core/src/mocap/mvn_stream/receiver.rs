//! UDP receiver of a live MVN stream: reassembly, loss accounting, latest pose.
//!
//! * [`Reassembler`] is the socket-free core: feed it datagrams ([`Reassembler::push`]),
//!   it validates them, reassembles multi-datagram samples (same sample counter,
//!   datagram index 0..=127, last one flagged) and keeps the latest complete pose as a
//!   [`StreamSample`]. It never panics and never allocates after construction
//!   (meta-data strings reuse their capacity).
//! * [`MvnReceiver`] owns a UDP socket (default `0.0.0.0:9763`) and a reassembler, and
//!   admits one sender only ([`crate::net::PeerPin`]): the configured one
//!   (`mvn://0.0.0.0:9763?from=192.168.1.20`) or the first whose datagram is valid, kept
//!   until the receiver stops. Datagrams of other senders are dropped before they are
//!   parsed and counted in [`StreamStats::sender`].
//! * [`ReceiverThread`] runs a receiver on its own thread and publishes the latest
//!   sample in a mutex-protected mailbox with a sequence number, so a control loop can
//!   copy it out without allocating ([`LatestSample::read_newer`]).
//!
//! Policy: the receiver only moves forward. A sample is delivered when all its
//! datagrams are in and it is newer than the last delivered one; once a sample is
//! delivered, older samples still being assembled are given up. Counting rules (the
//! fields of [`StreamStats`]): `lost` = samples of which no datagram arrived (gaps in
//! the sample counter, so losses after the last received sample are not yet known),
//! `incomplete` = samples given up with datagrams missing, `duplicates` = datagrams
//! whose (sample, index) was already received, `reordered` = datagrams arriving after
//! one that was sent later, `late` = datagrams dropped because their sample was older
//! than the last delivered one (a reordered single-datagram sample is both reordered
//! and late). A jump of the sample counter by more than [`RESTART_BACKWARD`] back or
//! [`RESTART_FORWARD`] ahead is a sender restart: tracking starts afresh.
//!
//! Frames: segment ids 1..=23 fill [`HumanFrame::segments`] in [`Segment::ALL`] order
//! (props and finger segments are skipped); the feet's sole points are placed from the Foot
//! (ankle) and Toe (ball of the foot) segments as MVN's body model places its heel and toe
//! ([`FootPoints::from_mvn_segments`]); `t_s` is the
//! header time code in seconds. Positions are converted to metres with
//! [`StreamUnits`]; MVN streams Z up, so no axis change is needed for type 02 (type 01
//! is converted from Y up).

use super::codec::{
    euler_item_pose, quaternion_item_pose, segment_of_id, yup_pose_to_zup, Datagram, EulerItems,
    MessageType, MxtpError, QuaternionItems, StreamUnits, TimeCode, HEADER_LEN, MAX_UDP_PAYLOAD,
};
use super::{StreamError, DEFAULT_PORT};
use crate::mocap::skeleton::SideSegments;
use crate::mocap::skeleton::{FootPoints, HumanFrame, Segment, Side, SEGMENT_COUNT};
use crate::net::{split_from_query, Admission, PeerPin, PeerPolicy, PeerStats};
use crate::spatial::{Iso3, Vec3};
use serde::{Deserialize, Serialize};
use std::io::ErrorKind;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Samples tracked at once for reassembly and duplicate detection.
pub const WINDOW: usize = 64;
/// Backward jump of the sample counter taken as a sender restart.
pub const RESTART_BACKWARD: u32 = 1024;
/// Forward jump of the sample counter taken as a sender restart (≈ 19 h at 240 Hz).
pub const RESTART_FORWARD: u32 = 1 << 24;

/// Which pose message the receiver assembles into frames.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Default)]
pub enum PoseFormat {
    /// Type 02, position + quaternion, Z up (what MVN's own network monitor uses).
    #[default]
    Quaternion,
    /// Type 01, position + Euler angles, Y up.
    Euler,
}

/// Receiver options.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct ReceiverConfig {
    /// Local address to bind (default `0.0.0.0:9763`).
    pub bind: SocketAddr,
    /// Longest a blocking read waits; also how often [`ReceiverThread`] checks for a
    /// stop request (default 20 ms).
    pub read_timeout: Duration,
    /// Character to follow (0 in single-character setups); others are ignored.
    pub character_id: u8,
    pub pose: PoseFormat,
    pub units: StreamUnits,
    /// Which sender drives the robot (default: the first one heard).
    pub peer: PeerPolicy,
}

impl Default for ReceiverConfig {
    fn default() -> Self {
        ReceiverConfig {
            bind: SocketAddr::new(IpAddr::V4(Ipv4Addr::UNSPECIFIED), DEFAULT_PORT),
            read_timeout: Duration::from_millis(20),
            character_id: 0,
            pose: PoseFormat::Quaternion,
            units: StreamUnits::default(),
            peer: PeerPolicy::FirstHeard,
        }
    }
}

impl ReceiverConfig {
    /// Configuration from a source URL `mvn://HOST:PORT[?from=SENDER]` (`mvn://`,
    /// `mvn://HOST` and `mvn://:PORT` default to `0.0.0.0` and port 9763; `SENDER` is an
    /// IP address, any port, or `IP:PORT`; without it the first sender heard is pinned).
    pub fn from_url(url: &str) -> Result<ReceiverConfig, StreamError> {
        let bad = |reason: &'static str| StreamError::BadUrl {
            url: url.to_string(),
            reason,
        };
        let rest = url
            .strip_prefix("mvn://")
            .ok_or_else(|| bad("expected mvn://HOST:PORT"))?;
        let (rest, peer) = split_from_query(rest).map_err(|source| StreamError::BadSender {
            url: url.to_string(),
            source,
        })?;
        let rest = rest.trim_end_matches('/');
        let (host, port) = if rest.starts_with('[') {
            // [v6]:port or [v6]
            let end = rest.find(']').ok_or_else(|| bad("unclosed '['"))?;
            let host = rest.get(1..end).unwrap_or_default();
            let tail = rest.get(end + 1..).unwrap_or_default();
            let port = tail.strip_prefix(':').unwrap_or(tail);
            (host, port)
        } else {
            match rest.rsplit_once(':') {
                Some((h, p)) => (h, p),
                None => (rest, ""),
            }
        };
        let ip: IpAddr = if host.is_empty() {
            IpAddr::V4(Ipv4Addr::UNSPECIFIED)
        } else {
            host.parse()
                .map_err(|_| bad("host must be an IP address"))?
        };
        let port: u16 = if port.is_empty() {
            DEFAULT_PORT
        } else {
            port.parse().map_err(|_| bad("port must be 0..=65535"))?
        };
        Ok(ReceiverConfig {
            bind: SocketAddr::new(ip, port),
            peer,
            ..ReceiverConfig::default()
        })
    }
}

/// Whether `source` names a live MVN stream (`mvn://…`).
pub fn is_mvn_url(source: &str) -> bool {
    source.starts_with("mvn://")
}

/// Counters of a receiver (see the module notes for the exact rules).
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StreamStats {
    /// Datagrams received, of every type.
    pub received: u64,
    /// Complete samples delivered as frames.
    pub samples_complete: u64,
    /// Samples of which no datagram arrived.
    pub lost: u64,
    /// Samples given up with some datagrams missing.
    pub incomplete: u64,
    /// Datagrams received twice (dropped).
    pub duplicates: u64,
    /// Datagrams arriving after one that was sent later.
    pub reordered: u64,
    /// Datagrams dropped because their sample was already superseded.
    pub late: u64,
    /// Datagrams shorter than their header or declared payload.
    pub truncated: u64,
    /// Datagrams that failed validation for another reason.
    pub malformed: u64,
    /// Valid datagrams not used: other characters, the other pose format, or message
    /// types the receiver does not interpret.
    pub ignored: u64,
    /// Sender restarts detected from the sample counter.
    pub restarts: u64,
    /// Socket read errors other than time-outs (the receiver carries on).
    pub socket_errors: u64,
    /// The admitted sender and the datagrams dropped from others (not in `received`).
    #[serde(default)]
    pub sender: PeerStats,
}

/// The latest complete pose sample.
#[derive(Clone, Debug, PartialEq)]
pub struct StreamSample {
    /// Segment poses and feet; `t_s` is the MVN time code in seconds.
    pub frame: HumanFrame,
    pub sample_counter: u32,
    /// MVN time code, milliseconds since the MVN clock started.
    pub time_code_ms: u32,
    pub character_id: u8,
    /// Datagrams the sample arrived in.
    pub datagrams: u8,
    /// When its last datagram arrived (local clock; for dropout detection and latency).
    pub received_at: Instant,
}

impl StreamSample {
    /// A sample without segments, e.g. the buffer a control loop copies into with
    /// [`LatestSample::read_newer`].
    pub fn empty(now: Instant) -> StreamSample {
        StreamSample {
            frame: HumanFrame::empty(0.0),
            sample_counter: 0,
            time_code_ms: 0,
            character_id: 0,
            datagrams: 0,
            received_at: now,
        }
    }
}

/// Data of the non-pose message types, latest values.
#[derive(Clone, Debug, PartialEq)]
pub struct StreamExtras {
    /// Centre of mass in the world (metres) with its sample counter (type 24).
    pub centre_of_mass: Option<(u32, Vec3)>,
    /// Time code string of a sample (type 25).
    pub time_code: Option<(u32, TimeCode)>,
    /// Meta data (type 12); empty until received.
    pub name: String,
    pub xmid: String,
    /// Colour `RRGGBB`.
    pub color: String,
    /// Segment origins in the null pose, metres (type 13).
    pub null_pose_origins: [Option<Vec3>; SEGMENT_COUNT],
    /// Null-pose points received in type-13 packets (not interpreted further).
    pub null_pose_points: u64,
}

impl StreamExtras {
    /// Copies into `dst`, reusing its strings' capacity.
    pub fn copy_into(&self, dst: &mut StreamExtras) {
        dst.centre_of_mass = self.centre_of_mass;
        dst.time_code = self.time_code;
        dst.name.clone_from(&self.name);
        dst.xmid.clone_from(&self.xmid);
        dst.color.clone_from(&self.color);
        dst.null_pose_origins = self.null_pose_origins;
        dst.null_pose_points = self.null_pose_points;
    }

    fn new() -> StreamExtras {
        StreamExtras {
            centre_of_mass: None,
            time_code: None,
            name: String::with_capacity(64),
            xmid: String::with_capacity(32),
            color: String::with_capacity(16),
            null_pose_origins: [None; SEGMENT_COUNT],
            null_pose_points: 0,
        }
    }
}

/// What [`Reassembler::push`] did with a datagram.
#[derive(Clone, Debug, PartialEq)]
pub enum PushOutcome {
    /// Completed a sample, now [`Reassembler::latest`].
    Delivered,
    /// Stored; its sample still misses datagrams.
    Pending,
    Duplicate,
    /// Dropped: its sample is older than the last delivered one.
    Late,
    /// A non-pose message (meta, scale, centre of mass, time code) was taken in.
    Extra,
    Ignored,
    /// Dropped unread: it came from a sender other than the admitted one.
    Foreign,
    Truncated(MxtpError),
    Malformed(MxtpError),
}

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
enum SlotState {
    Assembling,
    Delivered,
    GivenUp,
}

#[derive(Clone, Debug)]
struct Slot {
    used: bool,
    sample: u32,
    state: SlotState,
    /// Bit i: datagram i received.
    mask: u128,
    last_index: Option<u8>,
    time_code_ms: u32,
    /// Bit i: segment i written.
    present: u32,
    poses: [Iso3; SEGMENT_COUNT],
}

impl Slot {
    fn new() -> Slot {
        Slot {
            used: false,
            sample: 0,
            state: SlotState::Assembling,
            mask: 0,
            last_index: None,
            time_code_ms: 0,
            present: 0,
            poses: [Iso3::identity(); SEGMENT_COUNT],
        }
    }

    fn reset(&mut self, sample: u32, time_code_ms: u32) {
        self.used = true;
        self.sample = sample;
        self.state = SlotState::Assembling;
        self.mask = 0;
        self.last_index = None;
        self.time_code_ms = time_code_ms;
        self.present = 0;
    }

    fn complete(&self) -> bool {
        match self.last_index {
            Some(li) => {
                let need = if li >= 127 {
                    u128::MAX
                } else {
                    (1u128 << (u32::from(li) + 1)) - 1
                };
                self.mask & need == need
            }
            None => false,
        }
    }
}

/// `a - b` in serial-number arithmetic (wrapping u32 counters).
fn serial_diff(a: u32, b: u32) -> i64 {
    i64::from(a.wrapping_sub(b) as i32)
}

enum PoseItems<'a> {
    Quaternion(QuaternionItems<'a>),
    Euler(EulerItems<'a>),
}

/// Socket-free reassembly and accounting (see the module notes).
#[derive(Clone, Debug)]
pub struct Reassembler {
    character_id: u8,
    pose: PoseFormat,
    units: StreamUnits,
    slots: Vec<Slot>,
    newest: Option<u32>,
    max_seen: Option<(u32, u8)>,
    last_delivered: Option<u32>,
    epoch_first: u32,
    epoch_distinct: u64,
    lost_before_epoch: u64,
    stats: StreamStats,
    latest: StreamSample,
    has_latest: bool,
    extras: StreamExtras,
}

impl Reassembler {
    /// A reassembler following `character_id` in the given pose format.
    pub fn new(character_id: u8, pose: PoseFormat, units: StreamUnits) -> Reassembler {
        Reassembler {
            character_id,
            pose,
            units,
            slots: vec![Slot::new(); WINDOW],
            newest: None,
            max_seen: None,
            last_delivered: None,
            epoch_first: 0,
            epoch_distinct: 0,
            lost_before_epoch: 0,
            stats: StreamStats::default(),
            latest: StreamSample::empty(Instant::now()),
            has_latest: false,
            extras: StreamExtras::new(),
        }
    }

    /// A reassembler configured like a receiver.
    pub fn from_config(config: &ReceiverConfig) -> Reassembler {
        Reassembler::new(config.character_id, config.pose, config.units)
    }

    /// Counters so far.
    pub fn stats(&self) -> StreamStats {
        let mut s = self.stats;
        s.lost = self.lost_before_epoch + self.epoch_lost();
        s
    }

    /// The latest complete sample.
    pub fn latest(&self) -> Option<&StreamSample> {
        self.has_latest.then_some(&self.latest)
    }

    /// Latest values of the non-pose messages.
    pub fn extras(&self) -> &StreamExtras {
        &self.extras
    }

    fn epoch_lost(&self) -> u64 {
        match self.newest {
            Some(n) => {
                let span = u64::try_from(serial_diff(n, self.epoch_first) + 1).unwrap_or(0);
                span.saturating_sub(self.epoch_distinct)
            }
            None => 0,
        }
    }

    fn restart(&mut self) {
        self.lost_before_epoch += self.epoch_lost();
        for s in &mut self.slots {
            if s.used && s.state == SlotState::Assembling {
                self.stats.incomplete += 1;
            }
            s.used = false;
        }
        self.newest = None;
        self.max_seen = None;
        self.last_delivered = None;
        self.epoch_distinct = 0;
        self.stats.restarts += 1;
    }

    /// Takes in one datagram received at `received_at`.
    pub fn push(&mut self, bytes: &[u8], received_at: Instant) -> PushOutcome {
        self.stats.received += 1;
        let d = match Datagram::parse(bytes) {
            Ok(d) => d,
            Err(e) => return self.failed(e),
        };
        if d.header.character_id != self.character_id {
            self.stats.ignored += 1;
            return PushOutcome::Ignored;
        }
        match (d.header.message_type, self.pose) {
            (MessageType::PoseQuaternion, PoseFormat::Quaternion) => match d.quaternion_items() {
                Ok(it) => self.push_pose(&d, PoseItems::Quaternion(it), received_at),
                Err(e) => self.failed(e),
            },
            (MessageType::PoseEuler, PoseFormat::Euler) => match d.euler_items() {
                Ok(it) => self.push_pose(&d, PoseItems::Euler(it), received_at),
                Err(e) => self.failed(e),
            },
            (MessageType::MetaData, _) => match d.meta_data() {
                Ok(m) => {
                    let x = &mut self.extras;
                    for (k, v) in m.tags() {
                        let dst = match k.trim() {
                            "name" => &mut x.name,
                            "xmid" => &mut x.xmid,
                            "color" => &mut x.color,
                            _ => continue,
                        };
                        dst.clear();
                        dst.push_str(v.trim());
                    }
                    PushOutcome::Extra
                }
                Err(e) => self.failed(e),
            },
            (MessageType::ScaleInfo, _) => match d.scale_info() {
                Ok(s) => {
                    let k = self.units.quaternion_position.to_metres();
                    for seg in s.segments {
                        if let Some(i) = Segment::from_name(seg.name).map(Segment::index) {
                            if let Some(dst) = self.extras.null_pose_origins.get_mut(i) {
                                let [x, y, z] = seg.origin.map(f64::from);
                                *dst = Some(Vec3::new(x * k, y * k, z * k));
                            }
                        }
                    }
                    self.extras.null_pose_points += s.points.count() as u64;
                    PushOutcome::Extra
                }
                Err(e) => self.failed(e),
            },
            (MessageType::CentreOfMass, _) => match d.centre_of_mass() {
                Ok(c) => {
                    let k = self.units.quaternion_position.to_metres();
                    let [x, y, z] = c.position.map(f64::from);
                    let p = Vec3::new(x * k, y * k, z * k);
                    let p = if self.units.quaternion_y_up {
                        crate::spatial::yup_to_zup(p)
                    } else {
                        p
                    };
                    self.extras.centre_of_mass = Some((d.header.sample_counter, p));
                    PushOutcome::Extra
                }
                Err(e) => self.failed(e),
            },
            (MessageType::TimeCode, _) => match d.time_code() {
                Ok(t) => {
                    self.extras.time_code = Some((d.header.sample_counter, t));
                    PushOutcome::Extra
                }
                Err(e) => self.failed(e),
            },
            _ => {
                self.stats.ignored += 1;
                PushOutcome::Ignored
            }
        }
    }

    fn failed(&mut self, e: MxtpError) -> PushOutcome {
        if e.is_truncation() {
            self.stats.truncated += 1;
            PushOutcome::Truncated(e)
        } else {
            self.stats.malformed += 1;
            PushOutcome::Malformed(e)
        }
    }

    fn push_pose(&mut self, d: &Datagram<'_>, items: PoseItems<'_>, at: Instant) -> PushOutcome {
        let s = d.header.sample_counter;
        let idx = d.header.datagram_index;
        if let Some(n) = self.newest {
            let dd = serial_diff(s, n);
            if dd < -i64::from(RESTART_BACKWARD) || dd > i64::from(RESTART_FORWARD) {
                self.restart();
            }
        }
        match self.newest {
            None => {
                self.newest = Some(s);
                self.epoch_first = s;
            }
            Some(n) => {
                let dd = serial_diff(s, n);
                if dd <= -(WINDOW as i64) {
                    self.stats.late += 1;
                    return PushOutcome::Late;
                }
                if dd > 0 {
                    self.newest = Some(s);
                }
                if serial_diff(s, self.epoch_first) < 0 {
                    self.epoch_first = s;
                }
            }
        }
        let slot_i = (s as usize) % WINDOW;
        let Some(slot) = self.slots.get_mut(slot_i) else {
            return PushOutcome::Ignored;
        };
        if !slot.used || slot.sample != s {
            // Within the window the occupant is always an older sample.
            if slot.used && slot.state == SlotState::Assembling {
                self.stats.incomplete += 1;
            }
            slot.reset(s, d.header.time_code_ms);
            self.epoch_distinct += 1;
        }
        let bit = 1u128 << u32::from(idx);
        if slot.mask & bit != 0 {
            self.stats.duplicates += 1;
            return PushOutcome::Duplicate;
        }
        slot.mask |= bit;
        match self.max_seen {
            Some((ms, mi)) if serial_diff(s, ms) < 0 || (s == ms && idx < mi) => {
                self.stats.reordered += 1;
            }
            _ => self.max_seen = Some((s, idx)),
        }
        if d.header.last_datagram && slot.last_index.is_none() {
            slot.last_index = Some(idx);
        }
        let superseded = self
            .last_delivered
            .is_some_and(|ld| serial_diff(s, ld) <= 0);
        if slot.state != SlotState::Assembling || superseded {
            // An assembling slot older than the last delivery was given up (and
            // counted incomplete) at that delivery, so one still assembling here was
            // opened by this very datagram: the whole sample is late.
            slot.state = SlotState::GivenUp;
            self.stats.late += 1;
            return PushOutcome::Late;
        }
        match items {
            PoseItems::Quaternion(it) => {
                let unit = self.units.quaternion_position;
                let y_up = self.units.quaternion_y_up;
                for item in it {
                    if let Some(seg) = segment_of_id(item.segment_id) {
                        if let Some(p) = slot.poses.get_mut(seg.index()) {
                            let pose = quaternion_item_pose(&item, unit);
                            *p = if y_up { yup_pose_to_zup(&pose) } else { pose };
                            slot.present |= 1 << seg.index();
                        }
                    }
                }
            }
            PoseItems::Euler(it) => {
                let unit = self.units.euler_position;
                for item in it {
                    if let Some(seg) = segment_of_id(item.segment_id) {
                        if let Some(p) = slot.poses.get_mut(seg.index()) {
                            *p = euler_item_pose(&item, unit);
                            slot.present |= 1 << seg.index();
                        }
                    }
                }
            }
        }
        if !slot.complete() {
            return PushOutcome::Pending;
        }
        slot.state = SlotState::Delivered;
        let out = &mut self.latest;
        out.sample_counter = s;
        out.time_code_ms = slot.time_code_ms;
        out.character_id = self.character_id;
        out.datagrams = slot.last_index.map_or(1, |l| l.saturating_add(1));
        out.received_at = at;
        let f = &mut out.frame;
        f.t_s = f64::from(slot.time_code_ms) * 1e-3;
        f.derived = 0;
        for (i, (dst, src)) in f.segments.iter_mut().zip(&slot.poses).enumerate() {
            *dst = (slot.present & (1 << i) != 0).then_some(*src);
        }
        for side in Side::BOTH {
            let points = match (f.pose(side.foot()), f.pose(side.toe())) {
                (Some(foot), Some(toe)) => Some(FootPoints::from_mvn_segments(foot, toe)),
                _ => None,
            };
            if let Some(dst) = f.feet.get_mut(side.index()) {
                *dst = points;
            }
        }
        self.has_latest = true;
        self.last_delivered = Some(s);
        self.stats.samples_complete += 1;
        for other in &mut self.slots {
            if other.used
                && other.state == SlotState::Assembling
                && serial_diff(other.sample, s) < 0
            {
                other.state = SlotState::GivenUp;
                self.stats.incomplete += 1;
            }
        }
        PushOutcome::Delivered
    }
}

/// A UDP socket plus a [`Reassembler`].
#[derive(Debug)]
pub struct MvnReceiver {
    socket: UdpSocket,
    addr: SocketAddr,
    read_timeout: Duration,
    nonblocking: bool,
    buf: Vec<u8>,
    core: Reassembler,
    pin: PeerPin,
}

impl MvnReceiver {
    /// Binds the socket of `config`.
    pub fn bind(config: &ReceiverConfig) -> Result<MvnReceiver, StreamError> {
        let socket = UdpSocket::bind(config.bind).map_err(|source| StreamError::Bind {
            addr: config.bind,
            source,
        })?;
        let addr = socket.local_addr().map_err(|source| StreamError::Socket {
            addr: config.bind,
            op: "local_addr",
            source,
        })?;
        let timeout = config.read_timeout.max(Duration::from_millis(1));
        socket
            .set_read_timeout(Some(timeout))
            .map_err(|source| StreamError::Socket {
                addr,
                op: "set_read_timeout",
                source,
            })?;
        Ok(MvnReceiver {
            socket,
            addr,
            read_timeout: timeout,
            nonblocking: false,
            buf: vec![0u8; MAX_UDP_PAYLOAD + HEADER_LEN + 1],
            core: Reassembler::from_config(config),
            pin: PeerPin::new(config.peer),
        })
    }

    /// The bound address (useful with port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Counters so far.
    pub fn stats(&self) -> StreamStats {
        StreamStats {
            sender: self.pin.stats(),
            ..self.core.stats()
        }
    }

    /// The latest complete sample.
    pub fn latest(&self) -> Option<&StreamSample> {
        self.core.latest()
    }

    /// Latest values of the non-pose messages.
    pub fn extras(&self) -> &StreamExtras {
        self.core.extras()
    }

    fn set_nonblocking(&mut self, on: bool) -> Result<(), StreamError> {
        if self.nonblocking != on {
            self.socket
                .set_nonblocking(on)
                .map_err(|source| StreamError::Socket {
                    addr: self.addr,
                    op: "set_nonblocking",
                    source,
                })?;
            self.nonblocking = on;
        }
        Ok(())
    }

    /// One read: `Some(outcome)` for a datagram, `None` when nothing came.
    fn read_one(&mut self) -> Option<PushOutcome> {
        loop {
            match self.socket.recv_from(&mut self.buf) {
                Ok((n, from)) => {
                    let admission = self.pin.check(from);
                    if admission == Admission::Drop {
                        return Some(PushOutcome::Foreign);
                    }
                    let bytes = self.buf.get(..n).unwrap_or_default();
                    let outcome = self.core.push(bytes, Instant::now());
                    if admission == Admission::Unpinned
                        && !matches!(
                            outcome,
                            PushOutcome::Truncated(_) | PushOutcome::Malformed(_)
                        )
                    {
                        self.pin.pin(from);
                    }
                    return Some(outcome);
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    return None
                }
                Err(e) => {
                    // ICMP errors and the like: count, carry on.
                    self.core.stats.socket_errors += 1;
                    tracing::debug!(addr = %self.addr, error = %e, "MVN receiver socket error");
                    return None;
                }
            }
        }
    }

    /// Reads every datagram already queued without blocking; returns whether a new
    /// sample was delivered.
    pub fn poll(&mut self) -> Result<bool, StreamError> {
        self.set_nonblocking(true)?;
        let mut delivered = false;
        while let Some(o) = self.read_one() {
            delivered |= o == PushOutcome::Delivered;
        }
        Ok(delivered)
    }

    /// Reads datagrams until one completes a sample (returned) or `timeout` passes
    /// (`None`).
    pub fn recv_sample(&mut self, timeout: Duration) -> Result<Option<&StreamSample>, StreamError> {
        self.set_nonblocking(false)?;
        let deadline = Instant::now() + timeout;
        loop {
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let wait = (deadline - now).clamp(Duration::from_millis(1), self.read_timeout);
            self.socket
                .set_read_timeout(Some(wait))
                .map_err(|source| StreamError::Socket {
                    addr: self.addr,
                    op: "set_read_timeout",
                    source,
                })?;
            if self.read_one() == Some(PushOutcome::Delivered) {
                return Ok(self.core.latest());
            }
        }
    }
}

/// Shared mailbox of a [`ReceiverThread`]: the latest sample and counters.
#[derive(Debug)]
pub struct LatestSample {
    inner: Mutex<Mailbox>,
}

#[derive(Debug)]
struct Mailbox {
    seq: u64,
    sample: Option<StreamSample>,
    stats: StreamStats,
    extras: Option<StreamExtras>,
}

impl Default for LatestSample {
    fn default() -> Self {
        Self::new()
    }
}

impl LatestSample {
    /// An empty mailbox (a receiver thread makes its own; tests and in-process senders feed
    /// one with [`LatestSample::publish`]).
    pub fn new() -> Self {
        LatestSample {
            inner: Mutex::new(Mailbox {
                seq: 0,
                sample: None,
                stats: StreamStats::default(),
                extras: None,
            }),
        }
    }

    /// Makes `sample` the latest (its sequence number one more than the last).
    pub fn publish(&self, sample: &StreamSample) {
        let mut g = self.lock();
        match g.sample.as_mut() {
            Some(dst) => dst.clone_from(sample),
            None => g.sample = Some(sample.clone()),
        }
        g.seq += 1;
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Mailbox> {
        // A panic while holding the lock cannot leave the plain data inconsistent.
        self.inner
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Sequence number of the latest sample (0 before the first).
    pub fn seq(&self) -> u64 {
        self.lock().seq
    }

    /// Copies the latest sample into `out` if it is newer than `seen_seq`; returns its
    /// sequence number. Does not allocate.
    pub fn read_newer(&self, seen_seq: u64, out: &mut StreamSample) -> Option<u64> {
        let g = self.lock();
        match &g.sample {
            Some(s) if g.seq > seen_seq => {
                out.clone_from(s);
                Some(g.seq)
            }
            _ => None,
        }
    }

    /// A copy of the latest sample.
    pub fn latest(&self) -> Option<StreamSample> {
        self.lock().sample.clone()
    }

    /// Counters as last published by the thread.
    pub fn stats(&self) -> StreamStats {
        self.lock().stats
    }

    /// A copy of the non-pose data (allocates; not for the control tick).
    pub fn extras(&self) -> Option<StreamExtras> {
        self.lock().extras.clone()
    }
}

/// A receiver running on its own thread.
#[derive(Debug)]
pub struct ReceiverThread {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    latest: Arc<LatestSample>,
    handle: Option<JoinHandle<()>>,
}

impl ReceiverThread {
    /// Binds (errors come back here) and starts the thread.
    pub fn spawn(config: &ReceiverConfig) -> Result<ReceiverThread, StreamError> {
        let mut rx = MvnReceiver::bind(config)?;
        let addr = rx.local_addr();
        let stop = Arc::new(AtomicBool::new(false));
        let latest = Arc::new(LatestSample::new());
        let (stop_flag, latest2) = (Arc::clone(&stop), Arc::clone(&latest));
        let timeout = config.read_timeout.max(Duration::from_millis(1));
        let handle = std::thread::Builder::new()
            .name(format!("mvn-rx-{}", addr.port()))
            .spawn(move || {
                let mut last_extras_publish = Instant::now();
                while !stop_flag.load(Ordering::Relaxed) {
                    let got = match rx.recv_sample(timeout) {
                        Ok(s) => s.cloned(),
                        Err(e) => {
                            tracing::warn!(%addr, error = %e, "MVN receiver thread stops");
                            break;
                        }
                    };
                    let stats = rx.stats();
                    let publish_extras = last_extras_publish.elapsed() > Duration::from_millis(500);
                    let mut g = latest2.lock();
                    if let Some(s) = got {
                        match g.sample.as_mut() {
                            Some(dst) => dst.clone_from(&s),
                            None => g.sample = Some(s),
                        }
                        g.seq += 1;
                    }
                    g.stats = stats;
                    if publish_extras || g.extras.is_none() {
                        match g.extras.as_mut() {
                            Some(dst) => rx.extras().copy_into(dst),
                            None => g.extras = Some(rx.extras().clone()),
                        }
                        last_extras_publish = Instant::now();
                    }
                }
                let stats = rx.stats();
                let mut g = latest2.lock();
                g.stats = stats;
                g.extras = Some(rx.extras().clone());
            })
            .map_err(|source| StreamError::Socket {
                addr,
                op: "spawn receiver thread",
                source,
            })?;
        Ok(ReceiverThread {
            addr,
            stop,
            latest,
            handle: Some(handle),
        })
    }

    /// The bound address.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The shared mailbox (clone the `Arc` to read from other threads).
    pub fn mailbox(&self) -> &Arc<LatestSample> {
        &self.latest
    }

    /// A copy of the latest sample.
    pub fn latest(&self) -> Option<StreamSample> {
        self.latest.latest()
    }

    /// Counters as last published.
    pub fn stats(&self) -> StreamStats {
        self.latest.stats()
    }

    /// Stops the thread and returns the final counters.
    pub fn stop(mut self) -> Result<StreamStats, StreamError> {
        self.shutdown()?;
        Ok(self.latest.stats())
    }

    fn shutdown(&mut self) -> Result<(), StreamError> {
        self.stop.store(true, Ordering::Relaxed);
        match self.handle.take() {
            Some(h) => h.join().map_err(|_| StreamError::ThreadPanicked),
            None => Ok(()),
        }
    }
}

impl Drop for ReceiverThread {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}

#[cfg(test)]
mod tests {
    use super::super::codec::{
        encode_centre_of_mass_datagram, encode_meta_datagram, encode_quaternion_datagram,
        encode_time_code_datagram, CentreOfMass, Header, QuaternionItem,
    };
    use super::*;
    use proptest::prelude::*;

    fn item(id: i32, x: f32) -> QuaternionItem {
        QuaternionItem {
            segment_id: id,
            position: [x, 0.5, 1.0],
            orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
        }
    }

    /// Datagrams of sample `s` split `per` items per datagram.
    fn sample(s: u32, per: usize) -> Vec<Vec<u8>> {
        let items: Vec<QuaternionItem> = (1..=23).map(|id| item(id, s as f32)).collect();
        let chunks: Vec<&[QuaternionItem]> = items.chunks(per).collect();
        let n = chunks.len();
        chunks
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let mut h = Header::single(MessageType::PoseQuaternion, s, s.wrapping_mul(10));
                h.datagram_index = i as u8;
                h.last_datagram = i + 1 == n;
                let mut b = vec![0u8; 2048];
                let len = encode_quaternion_datagram(&h, c, &mut b).unwrap();
                b.truncate(len);
                b
            })
            .collect()
    }

    fn rx() -> Reassembler {
        Reassembler::new(0, PoseFormat::Quaternion, StreamUnits::default())
    }

    #[test]
    fn single_datagram_faults_are_counted() {
        let mut r = rx();
        let t = Instant::now();
        // 0, 1, (2 lost), 4, 3 (reordered, late), 5, 5 (dup), 6
        for s in [0u32, 1, 4, 3, 5, 5, 6] {
            r.push(&sample(s, 23)[0], t);
        }
        let st = r.stats();
        assert_eq!(st.received, 7);
        assert_eq!(st.samples_complete, 5, "{st:?}");
        assert_eq!(st.lost, 1, "{st:?}");
        assert_eq!(st.reordered, 1, "{st:?}");
        assert_eq!(st.late, 1, "{st:?}");
        assert_eq!(st.duplicates, 1, "{st:?}");
        assert_eq!(st.incomplete, 0, "{st:?}");
        let l = r.latest().unwrap();
        assert_eq!(l.sample_counter, 6);
        assert_eq!(l.time_code_ms, 60);
        assert!((l.frame.t_s - 0.06).abs() < 1e-12);
        assert_eq!(
            l.frame.position(Segment::Pelvis),
            Some(Vec3::new(6.0, 0.5, 1.0))
        );
        let foot = l.frame.foot(Side::Left).unwrap();
        let want = FootPoints::from_mvn_segments(
            l.frame.pose(Segment::LeftFoot).unwrap(),
            l.frame.pose(Segment::LeftToe).unwrap(),
        );
        assert_eq!(*foot, want);
    }

    #[test]
    fn multi_datagram_reassembly() {
        let mut r = rx();
        let t = Instant::now();
        let s0 = sample(0, 5); // 5 datagrams
        assert_eq!(s0.len(), 5);
        // Out of order within the sample.
        for i in [1usize, 0, 3, 4] {
            assert_eq!(r.push(&s0[i], t), PushOutcome::Pending);
        }
        assert_eq!(r.push(&s0[2], t), PushOutcome::Delivered);
        assert_eq!(r.latest().unwrap().datagrams, 5);
        assert_eq!(
            r.latest().unwrap().frame.segments.iter().flatten().count(),
            23
        );
        // Sample 1 misses a datagram; sample 2 completes and gives it up.
        let s1 = sample(1, 5);
        for i in [0usize, 1, 2, 4] {
            r.push(&s1[i], t);
        }
        for d in sample(2, 5) {
            r.push(&d, t);
        }
        // The missing one arrives too late.
        assert_eq!(r.push(&s1[3], t), PushOutcome::Late);
        let st = r.stats();
        assert_eq!(st.samples_complete, 2, "{st:?}");
        assert_eq!(st.incomplete, 1, "{st:?}");
        assert_eq!(st.lost, 0, "{st:?}");
        assert_eq!(st.reordered, 3, "{st:?}");
        assert_eq!(st.late, 1, "{st:?}");
        assert_eq!(r.latest().unwrap().sample_counter, 2);
    }

    #[test]
    fn restart_and_wrap_around() {
        let mut r = rx();
        let t = Instant::now();
        for s in [u32::MAX - 1, u32::MAX, 0, 1] {
            assert_eq!(r.push(&sample(s, 23)[0], t), PushOutcome::Delivered, "{s}");
        }
        assert_eq!(r.stats().lost, 0);
        // Sender restarted far back: a new epoch, not a run of late datagrams.
        let mut r = rx();
        for s in [5000u32, 5001, 5002, 10, 12] {
            assert_eq!(r.push(&sample(s, 23)[0], t), PushOutcome::Delivered, "{s}");
        }
        let st = r.stats();
        assert_eq!(st.restarts, 1, "{st:?}");
        assert_eq!(st.lost, 1, "{st:?}");
        assert_eq!(st.samples_complete, 5, "{st:?}");
    }

    #[test]
    fn extras_and_ignored() {
        let mut r = rx();
        let t = Instant::now();
        let mut b = [0u8; 512];
        let h = Header::single(MessageType::MetaData, 3, 0);
        let n = encode_meta_datagram(
            &h,
            &[("name", "Actor"), ("xmid", "42"), ("color", "00FF00")],
            &mut b,
        )
        .unwrap();
        assert_eq!(r.push(&b[..n], t), PushOutcome::Extra);
        assert_eq!(r.extras().name, "Actor");
        assert_eq!(r.extras().xmid, "42");
        let com = CentreOfMass {
            position: [0.1, 0.2, 0.9],
            velocity: None,
            acceleration: None,
        };
        let n = encode_centre_of_mass_datagram(&h, &com, &mut b).unwrap();
        assert_eq!(r.push(&b[..n], t), PushOutcome::Extra);
        let (sc, c) = r.extras().centre_of_mass.unwrap();
        assert_eq!(sc, 3);
        assert!((c - Vec3::new(0.1, 0.2, 0.9)).norm() < 1e-6);
        let tc = TimeCode {
            hours: 1,
            minutes: 2,
            seconds: 3,
            millis: 4,
        };
        let n = encode_time_code_datagram(&h, &tc, &mut b).unwrap();
        r.push(&b[..n], t);
        assert_eq!(r.extras().time_code, Some((3, tc)));
        // Another character and an unsupported type are ignored; garbage is malformed.
        let mut d = sample(0, 23).remove(0);
        d[16] = 1;
        assert_eq!(r.push(&d, t), PushOutcome::Ignored);
        d[16] = 0;
        d[4..6].copy_from_slice(b"21");
        assert_eq!(r.push(&d, t), PushOutcome::Ignored);
        assert!(matches!(
            r.push(b"hello world, not mxtp at all", t),
            PushOutcome::Malformed(_)
        ));
        assert!(matches!(r.push(b"MXTP02", t), PushOutcome::Truncated(_)));
        let st = r.stats();
        assert_eq!(
            (st.ignored, st.malformed, st.truncated, st.samples_complete),
            (2, 1, 1, 0)
        );
    }

    #[test]
    fn y_up_quaternion_stream_is_turned_z_up() {
        let units = StreamUnits {
            quaternion_y_up: true,
            ..StreamUnits::default()
        };
        let mut r = Reassembler::new(0, PoseFormat::Quaternion, units);
        // Pelvis 1 m up the Y axis, turned 90° about Y (MVN's vertical): in the world
        // it is 1 m up Z, turned 90° about Z.
        let h = std::f32::consts::FRAC_1_SQRT_2;
        let it = QuaternionItem {
            segment_id: 1,
            position: [0.0, 1.0, 0.0],
            orientation_wxyz: [h, 0.0, h, 0.0],
        };
        let mut b = [0u8; 64];
        let n = encode_quaternion_datagram(
            &Header::single(MessageType::PoseQuaternion, 0, 0),
            &[it],
            &mut b,
        )
        .unwrap();
        assert_eq!(r.push(&b[..n], Instant::now()), PushOutcome::Delivered);
        let p = *r.latest().unwrap().frame.pose(Segment::Pelvis).unwrap();
        assert!((p.translation.vector - Vec3::new(0.0, 0.0, 1.0)).norm() < 1e-6);
        let want =
            crate::spatial::Quat::from_axis_angle(&Vec3::z_axis(), std::f64::consts::FRAC_PI_2);
        assert!(p.rotation.angle_to(&want) < 1e-6);
    }

    #[test]
    fn url_parsing() {
        let c = ReceiverConfig::from_url("mvn://0.0.0.0:9763").unwrap();
        assert_eq!(c.bind, "0.0.0.0:9763".parse().unwrap());
        assert_eq!(
            ReceiverConfig::from_url("mvn://").unwrap().bind.port(),
            DEFAULT_PORT
        );
        assert_eq!(
            ReceiverConfig::from_url("mvn://:9000").unwrap().bind,
            "0.0.0.0:9000".parse().unwrap()
        );
        assert_eq!(
            ReceiverConfig::from_url("mvn://127.0.0.1").unwrap().bind,
            "127.0.0.1:9763".parse().unwrap()
        );
        assert_eq!(
            ReceiverConfig::from_url("mvn://[::1]:9764").unwrap().bind,
            "[::1]:9764".parse().unwrap()
        );
        assert!(ReceiverConfig::from_url("udp://0.0.0.0:9763").is_err());
        assert!(ReceiverConfig::from_url("mvn://host.example:9763").is_err());
        assert!(ReceiverConfig::from_url("mvn://0.0.0.0:99999").is_err());
        assert!(is_mvn_url("mvn://0.0.0.0:9763") && !is_mvn_url("clip.bvh"));
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]
        /// Any sequence of valid, mutated and random datagrams: no panic, and the
        /// counters account for every datagram.
        #[test]
        fn arbitrary_sequences_never_panic(ops in prop::collection::vec(
            (0u32..200, 1usize..24, any::<prop::sample::Index>(), prop::option::of((any::<prop::sample::Index>(), any::<u8>())), prop::collection::vec(any::<u8>(), 0..64), 0u8..4),
            1..120)) {
            let mut r = rx();
            let t = Instant::now();
            for (s, per, pick, flip, junk, kind) in ops {
                let dgs = sample(s, per);
                let mut d = dgs[pick.index(dgs.len())].clone();
                match kind {
                    0 => {}
                    1 => if let Some((i, v)) = flip { let k = i.index(d.len()); d[k] = v; },
                    2 => d.truncate(junk.len().min(d.len())),
                    _ => d = junk,
                }
                let _ = r.push(&d, t);
                let st = r.stats();
                prop_assert!(st.samples_complete + st.duplicates + st.late + st.truncated + st.malformed + st.ignored <= st.received);
            }
        }
    }
}
