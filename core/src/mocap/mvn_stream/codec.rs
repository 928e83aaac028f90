//! MXTP datagram codec: the wire format of Xsens MVN real-time network streaming.
//!
//! Layout (MVN real-time network streaming protocol specification, rev. N, §2.4; every
//! multi-byte value is big-endian, "network byte order"):
//!
//! | bytes | field |
//! | --- | --- |
//! | 0..6 | ID string `MXTP##`, ASCII, `##` = message type as two ASCII digits |
//! | 6..10 | sample counter, u32 (same for every datagram of one sample) |
//! | 10 | datagram counter: 7-bit index, bit 7 set on the last datagram of the sample |
//! | 11 | number of items in this datagram, u8 |
//! | 12..16 | time code, u32, milliseconds since the MVN clock started (start of recording) |
//! | 16 | character id, u8 (0 in single-character setups) |
//! | 17 | number of body segments (23; MVN 2019 and later, 0 before) |
//! | 18 | number of props (0..4) |
//! | 19 | number of finger tracking segments (0 or 40) |
//! | 20..22 | reserved |
//! | 22..24 | payload size in bytes, u16 (MVN 2018 and later; 0 from older senders) |
//!
//! Payloads decoded here: 01 pose Euler (28 bytes per segment: i32 id, position
//! 3×f32, rotation 3×f32 in degrees, **Y up**), 02 pose quaternion (32 bytes per
//! segment: i32 id, position 3×f32, quaternion 4×f32 `w, x, y, z`, **Z up**), 12 meta
//! data (i32 length + UTF-8 `tag:value` lines), 13 scale information (segment origins
//! and points of the null pose), 24 centre of mass (3×f32, optionally followed by
//! velocity and acceleration), 25 time code (i32 length + 12 ASCII bytes
//! `HH:MM:SS.mmm`). Strings are UTF-8 preceded by an i32 length, not 0-terminated.
//! Segment ids are 1-based: 1..=23 are the body segments in [`Segment::ALL`] order,
//! then props, then left- and right-hand finger segments.
//!
//! Units: the specification (§2.5.6) states centimetres for every position, but the
//! reference receiver Xsens publishes with it divides only the Euler (01) and marker
//! (03) positions by 100 and uses quaternion (02) positions as they are, because MVN
//! streams its internal unit, metres, in type 02. The decoder therefore returns raw wire
//! values and the conversions to the canonical model ([`quaternion_item_pose`],
//! [`euler_item_pose`]) take the unit as a parameter (defaults in
//! [`StreamUnits`]). Rotations are `world_from_segment`.
//!
//! Nothing here allocates: decoding borrows the datagram and yields plain values,
//! encoding writes into a caller-provided buffer.

use crate::mocap::skeleton::{LengthUnit, Segment, SEGMENT_COUNT};
use crate::spatial::{zup_from_yup, Iso3, Quat};
use nalgebra as na;
use thiserror::Error;

/// Length of the MXTP header, bytes.
pub const HEADER_LEN: usize = 24;
/// First four bytes of every MXTP datagram.
pub const MAGIC: [u8; 4] = *b"MXTP";
/// Bytes per segment in a type-02 (quaternion pose) payload.
pub const QUATERNION_ITEM_LEN: usize = 32;
/// Bytes per segment in a type-01 (Euler pose) payload.
pub const EULER_ITEM_LEN: usize = 28;
/// Bit of the datagram counter set on the last datagram of a sample.
pub const LAST_DATAGRAM_BIT: u8 = 0x80;
/// Highest datagram index (7 bits).
pub const MAX_DATAGRAM_INDEX: u8 = 0x7f;
/// Largest UDP payload over IPv4, bytes.
pub const MAX_UDP_PAYLOAD: usize = 65_507;
/// UDP payload that fits one 1500-byte Ethernet frame (1500 − 20 IP − 8 UDP).
pub const ETHERNET_DATAGRAM_LEN: usize = 1472;
/// Body segments of an MVN character.
pub const BODY_SEGMENT_COUNT: u8 = 23;
/// Largest segment id when the header does not give the counts (23 body + 4 props +
/// 40 finger segments).
pub const MAX_SEGMENT_ID: i32 = 67;
/// Largest accepted deviation of a wire quaternion's norm from 1 (the specification
/// says "always normalized"; f32 rounding stays far below this).
pub const QUATERNION_NORM_TOLERANCE: f32 = 0.01;
/// Length of the time-code text `HH:MM:SS.mmm`.
pub const TIME_CODE_TEXT_LEN: usize = 12;

/// Errors of the MXTP codec. Byte offsets are from the start of the datagram.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum MxtpError {
    #[error("MXTP datagram truncated: {what} needs {needed} bytes, datagram has {got}")]
    Truncated {
        what: &'static str,
        needed: usize,
        got: usize,
    },
    #[error("not an MXTP datagram: bytes 0..4 are {found:?}")]
    BadMagic { found: [u8; 4] },
    #[error("bad MXTP message type {found:?} at byte 4 (two ASCII digits expected)")]
    BadMessageType { found: [u8; 2] },
    #[error("expected an MXTP{expected} datagram, got MXTP{found}")]
    WrongMessageType {
        expected: MessageType,
        found: MessageType,
    },
    #[error("MXTP{message}: payload has {actual} bytes, header (byte 22) declares {declared}")]
    TrailingBytes {
        message: MessageType,
        declared: usize,
        actual: usize,
    },
    #[error(
        "MXTP{message}: {items} items of {item_len} bytes do not fill the {payload_len}-byte payload"
    )]
    ItemCountMismatch {
        message: MessageType,
        items: u8,
        item_len: usize,
        payload_len: usize,
    },
    #[error("MXTP{message}: segment id {id} at byte {offset} outside 1..={max}")]
    BadSegmentId {
        message: MessageType,
        offset: usize,
        id: i32,
        max: i32,
    },
    #[error("MXTP{message}: non-finite {field} at byte {offset}")]
    NonFinite {
        message: MessageType,
        offset: usize,
        field: &'static str,
    },
    #[error("MXTP{message}: quaternion at byte {offset} has norm {norm}, not 1")]
    NotUnitQuaternion {
        message: MessageType,
        offset: usize,
        norm: f32,
    },
    #[error("MXTP{message}: {what} at byte {offset} runs past the payload end")]
    Overrun {
        message: MessageType,
        offset: usize,
        what: &'static str,
    },
    #[error("MXTP{message}: bad string length {len} at byte {offset}")]
    BadStringLength {
        message: MessageType,
        offset: usize,
        len: i64,
    },
    #[error("MXTP{message}: invalid UTF-8 string at byte {offset}")]
    InvalidUtf8 { message: MessageType, offset: usize },
    #[error("MXTP{message}: payload of {actual} bytes, {expected} expected")]
    BadPayloadLength {
        message: MessageType,
        expected: &'static str,
        actual: usize,
    },
    #[error("bad MXTP25 time code {text:?} at byte {offset} (HH:MM:SS.mmm expected)")]
    BadTimeCode {
        offset: usize,
        text: [u8; TIME_CODE_TEXT_LEN],
    },
    #[error("datagram index {index} exceeds {MAX_DATAGRAM_INDEX}")]
    DatagramIndexOutOfRange { index: u8 },
    #[error("output buffer of {capacity} bytes too small, {needed} needed")]
    BufferTooSmall { needed: usize, capacity: usize },
    #[error("{count} items exceed the {max} that fit one datagram")]
    TooManyItems { count: usize, max: usize },
    #[error("payload of {len} bytes exceeds the u16 payload-size field")]
    PayloadTooLarge { len: usize },
}

impl MxtpError {
    /// Whether the datagram was cut short (as opposed to being malformed).
    pub fn is_truncation(&self) -> bool {
        matches!(self, MxtpError::Truncated { .. })
    }
}

/// MXTP message types (the two digits after `MXTP`).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub enum MessageType {
    /// 01: absolute segment position and Euler rotation, Y up.
    PoseEuler,
    /// 02: absolute segment position and quaternion, Z up.
    PoseQuaternion,
    /// 03: virtual marker positions.
    PointPositions,
    /// 05: Unity3D pose (relative, left-handed).
    PoseUnity3d,
    /// 12: character meta data (`tag:value` lines).
    MetaData,
    /// 13: scale information (null-pose segment origins and points).
    ScaleInfo,
    /// 20: joint angles.
    JointAngles,
    /// 21: linear segment kinematics.
    LinearKinematics,
    /// 22: angular segment kinematics.
    AngularKinematics,
    /// 23: motion tracker kinematics.
    TrackerKinematics,
    /// 24: centre of mass.
    CentreOfMass,
    /// 25: time code string.
    TimeCode,
    /// Any other pair of ASCII digits (deprecated or future types).
    Other([u8; 2]),
}

impl MessageType {
    /// Type from the two ASCII bytes after `MXTP`.
    pub fn from_code(code: [u8; 2]) -> Result<MessageType, MxtpError> {
        if !code.iter().all(u8::is_ascii_digit) {
            return Err(MxtpError::BadMessageType { found: code });
        }
        Ok(match &code {
            b"01" => MessageType::PoseEuler,
            b"02" => MessageType::PoseQuaternion,
            b"03" => MessageType::PointPositions,
            b"05" => MessageType::PoseUnity3d,
            b"12" => MessageType::MetaData,
            b"13" => MessageType::ScaleInfo,
            b"20" => MessageType::JointAngles,
            b"21" => MessageType::LinearKinematics,
            b"22" => MessageType::AngularKinematics,
            b"23" => MessageType::TrackerKinematics,
            b"24" => MessageType::CentreOfMass,
            b"25" => MessageType::TimeCode,
            _ => MessageType::Other(code),
        })
    }

    /// The two ASCII bytes of the type.
    pub fn code(self) -> [u8; 2] {
        match self {
            MessageType::PoseEuler => *b"01",
            MessageType::PoseQuaternion => *b"02",
            MessageType::PointPositions => *b"03",
            MessageType::PoseUnity3d => *b"05",
            MessageType::MetaData => *b"12",
            MessageType::ScaleInfo => *b"13",
            MessageType::JointAngles => *b"20",
            MessageType::LinearKinematics => *b"21",
            MessageType::AngularKinematics => *b"22",
            MessageType::TrackerKinematics => *b"23",
            MessageType::CentreOfMass => *b"24",
            MessageType::TimeCode => *b"25",
            MessageType::Other(c) => c,
        }
    }
}

impl std::fmt::Display for MessageType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [a, b] = self.code();
        write!(f, "{}{}", char::from(a), char::from(b))
    }
}

/// The 24-byte MXTP header.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct Header {
    pub message_type: MessageType,
    /// Incremented by one per sample; shared by all datagrams (and all message types)
    /// of one sample.
    pub sample_counter: u32,
    /// Index of this datagram within its sample, 0..=127.
    pub datagram_index: u8,
    /// Whether this is the last datagram of its sample (bit 7 of the counter byte).
    pub last_datagram: bool,
    /// Number of items (segments, points) in this datagram.
    pub item_count: u8,
    /// Milliseconds since the MVN clock started.
    pub time_code_ms: u32,
    pub character_id: u8,
    /// 23 from MVN 2019 on, 0 from older senders.
    pub body_segment_count: u8,
    pub prop_count: u8,
    pub finger_segment_count: u8,
    /// Bytes 20..22, kept as received.
    pub reserved: [u8; 2],
    /// Payload bytes after the header; 0 from senders older than MVN 2018.
    pub payload_len: u16,
}

impl Header {
    /// Header of a single-datagram sample of one character with 23 body segments, no
    /// props and no fingers; `item_count` and `payload_len` are filled by the encoders.
    pub fn single(message_type: MessageType, sample_counter: u32, time_code_ms: u32) -> Header {
        Header {
            message_type,
            sample_counter,
            datagram_index: 0,
            last_datagram: true,
            item_count: 0,
            time_code_ms,
            character_id: 0,
            body_segment_count: BODY_SEGMENT_COUNT,
            prop_count: 0,
            finger_segment_count: 0,
            reserved: [0; 2],
            payload_len: 0,
        }
    }

    /// The datagram counter byte (index | last bit).
    pub fn datagram_counter(&self) -> u8 {
        (self.datagram_index & MAX_DATAGRAM_INDEX)
            | if self.last_datagram {
                LAST_DATAGRAM_BIT
            } else {
                0
            }
    }

    /// Largest segment id this header allows: body + props + fingers, or
    /// [`MAX_SEGMENT_ID`] when an old sender leaves the counts at 0.
    pub fn max_segment_id(&self) -> i32 {
        let n = i32::from(self.body_segment_count)
            + i32::from(self.prop_count)
            + i32::from(self.finger_segment_count);
        if n == 0 {
            MAX_SEGMENT_ID
        } else {
            n
        }
    }

    /// Decodes the header at the start of `bytes`.
    pub fn decode(bytes: &[u8]) -> Result<Header, MxtpError> {
        let Some(h) = bytes.get(..HEADER_LEN) else {
            return Err(MxtpError::Truncated {
                what: "header",
                needed: HEADER_LEN,
                got: bytes.len(),
            });
        };
        let magic = arr4(h, 0).unwrap_or_default();
        if magic != MAGIC {
            return Err(MxtpError::BadMagic { found: magic });
        }
        let code = [byte(h, 4), byte(h, 5)];
        let message_type = MessageType::from_code(code)?;
        let counter = byte(h, 10);
        Ok(Header {
            message_type,
            sample_counter: be_u32(h, 6).unwrap_or(0),
            datagram_index: counter & MAX_DATAGRAM_INDEX,
            last_datagram: counter & LAST_DATAGRAM_BIT != 0,
            item_count: byte(h, 11),
            time_code_ms: be_u32(h, 12).unwrap_or(0),
            character_id: byte(h, 16),
            body_segment_count: byte(h, 17),
            prop_count: byte(h, 18),
            finger_segment_count: byte(h, 19),
            reserved: [byte(h, 20), byte(h, 21)],
            payload_len: be_u16(h, 22).unwrap_or(0),
        })
    }

    /// Writes the header into the first 24 bytes of `out`.
    pub fn encode(&self, out: &mut [u8]) -> Result<(), MxtpError> {
        if self.datagram_index > MAX_DATAGRAM_INDEX {
            return Err(MxtpError::DatagramIndexOutOfRange {
                index: self.datagram_index,
            });
        }
        let capacity = out.len();
        let Some(h) = out.get_mut(..HEADER_LEN) else {
            return Err(MxtpError::BufferTooSmall {
                needed: HEADER_LEN,
                capacity,
            });
        };
        let [c0, c1] = self.message_type.code();
        let sc = self.sample_counter.to_be_bytes();
        let tc = self.time_code_ms.to_be_bytes();
        let pl = self.payload_len.to_be_bytes();
        let bytes: [u8; HEADER_LEN] = [
            MAGIC[0],
            MAGIC[1],
            MAGIC[2],
            MAGIC[3],
            c0,
            c1,
            sc[0],
            sc[1],
            sc[2],
            sc[3],
            self.datagram_counter(),
            self.item_count,
            tc[0],
            tc[1],
            tc[2],
            tc[3],
            self.character_id,
            self.body_segment_count,
            self.prop_count,
            self.finger_segment_count,
            self.reserved[0],
            self.reserved[1],
            pl[0],
            pl[1],
        ];
        h.copy_from_slice(&bytes);
        Ok(())
    }
}

/// One segment of a type-02 payload, raw wire values.
#[derive(Copy, Clone, Debug, PartialEq, Default)]
pub struct QuaternionItem {
    /// 1-based segment id.
    pub segment_id: i32,
    /// Segment origin in the world, Z up, in the stream's position unit.
    pub position: [f32; 3],
    /// `world_from_segment` rotation, components `w, x, y, z`.
    pub orientation_wxyz: [f32; 4],
}

/// One segment of a type-01 payload, raw wire values.
#[derive(Copy, Clone, Debug, PartialEq, Default)]
pub struct EulerItem {
    /// 1-based segment id.
    pub segment_id: i32,
    /// Segment origin in the world, **Y up**, in the stream's position unit (cm).
    pub position: [f32; 3],
    /// Rotation about the Y-up frame's fixed x, y, z axes, in that order, degrees
    /// (`R = Rz · Ry · Rx`).
    pub rotation_deg: [f32; 3],
}

/// Centre of mass (type 24).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct CentreOfMass {
    /// Position, Z up, in the stream's position unit.
    pub position: [f32; 3],
    /// Velocity and acceleration, when the sender appends them (36-byte payload).
    pub velocity: Option<[f32; 3]>,
    pub acceleration: Option<[f32; 3]>,
}

/// Time code of type 25 (`HH:MM:SS.mmm`).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Default)]
pub struct TimeCode {
    pub hours: u8,
    pub minutes: u8,
    pub seconds: u8,
    pub millis: u16,
}

impl TimeCode {
    /// Seconds since midnight (or the time-code origin).
    pub fn to_seconds(&self) -> f64 {
        f64::from(self.hours) * 3600.0
            + f64::from(self.minutes) * 60.0
            + f64::from(self.seconds)
            + f64::from(self.millis) * 1e-3
    }

    /// Time code of `t_s` seconds (wrapped to 100 hours, the two-digit limit).
    pub fn from_seconds(t_s: f64) -> TimeCode {
        let total_ms = if t_s.is_finite() && t_s > 0.0 {
            ((t_s * 1000.0).round() as u64) % (100 * 3_600_000)
        } else {
            0
        };
        TimeCode {
            hours: (total_ms / 3_600_000) as u8,
            minutes: ((total_ms / 60_000) % 60) as u8,
            seconds: ((total_ms / 1000) % 60) as u8,
            millis: (total_ms % 1000) as u16,
        }
    }

    fn text(&self) -> [u8; TIME_CODE_TEXT_LEN] {
        let d = |v: u32, div: u32| b'0' + ((v / div) % 10) as u8;
        let (h, m, s, ms) = (
            u32::from(self.hours),
            u32::from(self.minutes),
            u32::from(self.seconds),
            u32::from(self.millis),
        );
        [
            d(h, 10),
            d(h, 1),
            b':',
            d(m, 10),
            d(m, 1),
            b':',
            d(s, 10),
            d(s, 1),
            b'.',
            d(ms, 100),
            d(ms, 10),
            d(ms, 1),
        ]
    }

    fn parse(text: [u8; TIME_CODE_TEXT_LEN], offset: usize) -> Result<TimeCode, MxtpError> {
        let bad = MxtpError::BadTimeCode { offset, text };
        let digits = |a: usize, n: usize| -> Option<u32> {
            let mut v = 0u32;
            for c in text.get(a..a + n)? {
                if !c.is_ascii_digit() {
                    return None;
                }
                v = v * 10 + u32::from(c - b'0');
            }
            Some(v)
        };
        if byte(&text, 2) != b':' || byte(&text, 5) != b':' || byte(&text, 8) != b'.' {
            return Err(bad);
        }
        match (digits(0, 2), digits(3, 2), digits(6, 2), digits(9, 3)) {
            (Some(h), Some(m), Some(s), Some(ms)) if m < 60 && s < 60 => Ok(TimeCode {
                hours: h as u8,
                minutes: m as u8,
                seconds: s as u8,
                millis: ms as u16,
            }),
            _ => Err(bad),
        }
    }
}

/// A parsed datagram: header plus the payload it declares.
#[derive(Copy, Clone, Debug)]
pub struct Datagram<'a> {
    pub header: Header,
    /// Payload bytes (offset [`HEADER_LEN`] in the datagram).
    pub payload: &'a [u8],
}

impl<'a> Datagram<'a> {
    /// Parses the header and checks the payload length against it.
    pub fn parse(bytes: &'a [u8]) -> Result<Datagram<'a>, MxtpError> {
        let header = Header::decode(bytes)?;
        let payload = bytes.get(HEADER_LEN..).unwrap_or_default();
        let declared = usize::from(header.payload_len);
        if declared != 0 {
            if payload.len() < declared {
                return Err(MxtpError::Truncated {
                    what: "declared payload",
                    needed: HEADER_LEN + declared,
                    got: bytes.len(),
                });
            }
            if payload.len() > declared {
                return Err(MxtpError::TrailingBytes {
                    message: header.message_type,
                    declared,
                    actual: payload.len(),
                });
            }
        }
        Ok(Datagram { header, payload })
    }

    fn expect(&self, t: MessageType) -> Result<(), MxtpError> {
        if self.header.message_type == t {
            Ok(())
        } else {
            Err(MxtpError::WrongMessageType {
                expected: t,
                found: self.header.message_type,
            })
        }
    }

    fn check_items(&self, item_len: usize) -> Result<(), MxtpError> {
        let items = self.header.item_count;
        let needed = usize::from(items) * item_len;
        if self.payload.len() == needed {
            return Ok(());
        }
        if self.header.payload_len == 0 && self.payload.len() < needed {
            return Err(MxtpError::Truncated {
                what: "pose items",
                needed: HEADER_LEN + needed,
                got: HEADER_LEN + self.payload.len(),
            });
        }
        Err(MxtpError::ItemCountMismatch {
            message: self.header.message_type,
            items,
            item_len,
            payload_len: self.payload.len(),
        })
    }

    /// Validated type-02 items (ids in range, finite values, unit quaternions).
    pub fn quaternion_items(&self) -> Result<QuaternionItems<'a>, MxtpError> {
        let t = MessageType::PoseQuaternion;
        self.expect(t)?;
        self.check_items(QUATERNION_ITEM_LEN)?;
        let max = self.header.max_segment_id();
        let items = QuaternionItems {
            payload: self.payload,
            at: 0,
        };
        for (k, it) in items.enumerate() {
            let offset = HEADER_LEN + k * QUATERNION_ITEM_LEN;
            check_id(t, offset, it.segment_id, max)?;
            check_finite(t, offset + 4, "position", &it.position)?;
            check_finite(t, offset + 16, "quaternion", &it.orientation_wxyz)?;
            let q = it.orientation_wxyz;
            let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
            if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
                return Err(MxtpError::NotUnitQuaternion {
                    message: t,
                    offset: offset + 16,
                    norm,
                });
            }
        }
        Ok(QuaternionItems {
            payload: self.payload,
            at: 0,
        })
    }

    /// Decodes the type-02 items into `out`; returns how many were written.
    pub fn decode_quaternion_items(&self, out: &mut [QuaternionItem]) -> Result<usize, MxtpError> {
        let items = self.quaternion_items()?;
        let n = items.len();
        if out.len() < n {
            return Err(MxtpError::BufferTooSmall {
                needed: n,
                capacity: out.len(),
            });
        }
        for (dst, src) in out.iter_mut().zip(items) {
            *dst = src;
        }
        Ok(n)
    }

    /// Validated type-01 items (ids in range, finite values).
    pub fn euler_items(&self) -> Result<EulerItems<'a>, MxtpError> {
        let t = MessageType::PoseEuler;
        self.expect(t)?;
        self.check_items(EULER_ITEM_LEN)?;
        let max = self.header.max_segment_id();
        let items = EulerItems {
            payload: self.payload,
            at: 0,
        };
        for (k, it) in items.enumerate() {
            let offset = HEADER_LEN + k * EULER_ITEM_LEN;
            check_id(t, offset, it.segment_id, max)?;
            check_finite(t, offset + 4, "position", &it.position)?;
            check_finite(t, offset + 16, "rotation", &it.rotation_deg)?;
        }
        Ok(EulerItems {
            payload: self.payload,
            at: 0,
        })
    }

    /// Type-12 meta data.
    pub fn meta_data(&self) -> Result<MetaData<'a>, MxtpError> {
        let t = MessageType::MetaData;
        self.expect(t)?;
        let mut r = Reader::new(t, self.payload);
        let text = r.string("meta-data text")?;
        Ok(MetaData { text })
    }

    /// Type-13 scale information, fully validated.
    pub fn scale_info(&self) -> Result<ScaleInfo<'a>, MxtpError> {
        let t = MessageType::ScaleInfo;
        self.expect(t)?;
        let mut r = Reader::new(t, self.payload);
        let segment_count = r.u32("segment count")?;
        let seg_start = r.at;
        for _ in 0..segment_count {
            r.string("segment name")?;
            r.f32x3("segment origin")?;
        }
        let point_count = r.u32("point count")?;
        let point_start = r.at;
        for _ in 0..point_count {
            r.u16("point segment id")?;
            r.u16("point id")?;
            r.string("point name")?;
            r.u32("point flags")?;
            r.f32x3("point position")?;
        }
        Ok(ScaleInfo {
            segments: ScaleSegments {
                r: Reader {
                    message: t,
                    bytes: self.payload,
                    at: seg_start,
                },
                left: segment_count,
            },
            points: ScalePoints {
                r: Reader {
                    message: t,
                    bytes: self.payload,
                    at: point_start,
                },
                left: point_count,
            },
        })
    }

    /// Type-24 centre of mass (12-byte position, or 36 bytes with velocity and
    /// acceleration).
    pub fn centre_of_mass(&self) -> Result<CentreOfMass, MxtpError> {
        let t = MessageType::CentreOfMass;
        self.expect(t)?;
        let n = self.payload.len();
        if n != 12 && n != 36 {
            return Err(MxtpError::BadPayloadLength {
                message: t,
                expected: "12 or 36",
                actual: n,
            });
        }
        let mut r = Reader::new(t, self.payload);
        let position = r.f32x3("centre of mass")?;
        let (velocity, acceleration) = if n == 36 {
            (
                Some(r.f32x3("centre of mass velocity")?),
                Some(r.f32x3("centre of mass acceleration")?),
            )
        } else {
            (None, None)
        };
        check_finite(t, HEADER_LEN, "centre of mass", &position)?;
        Ok(CentreOfMass {
            position,
            velocity,
            acceleration,
        })
    }

    /// Type-25 time code.
    pub fn time_code(&self) -> Result<TimeCode, MxtpError> {
        let t = MessageType::TimeCode;
        self.expect(t)?;
        if self.payload.len() != 4 + TIME_CODE_TEXT_LEN {
            return Err(MxtpError::BadPayloadLength {
                message: t,
                expected: "16",
                actual: self.payload.len(),
            });
        }
        let len = be_i32(self.payload, 0).unwrap_or(-1);
        if usize::try_from(len).ok() != Some(TIME_CODE_TEXT_LEN) {
            return Err(MxtpError::BadStringLength {
                message: t,
                offset: HEADER_LEN,
                len: i64::from(len),
            });
        }
        let mut text = [0u8; TIME_CODE_TEXT_LEN];
        if let Some(src) = self.payload.get(4..4 + TIME_CODE_TEXT_LEN) {
            text.copy_from_slice(src);
        }
        TimeCode::parse(text, HEADER_LEN + 4)
    }
}

/// Iterator over validated type-02 items.
#[derive(Clone, Debug)]
pub struct QuaternionItems<'a> {
    payload: &'a [u8],
    at: usize,
}

impl Iterator for QuaternionItems<'_> {
    type Item = QuaternionItem;

    fn next(&mut self) -> Option<QuaternionItem> {
        let b = self.payload.get(self.at..self.at + QUATERNION_ITEM_LEN)?;
        self.at += QUATERNION_ITEM_LEN;
        Some(QuaternionItem {
            segment_id: be_i32(b, 0)?,
            position: [be_f32(b, 4)?, be_f32(b, 8)?, be_f32(b, 12)?],
            orientation_wxyz: [
                be_f32(b, 16)?,
                be_f32(b, 20)?,
                be_f32(b, 24)?,
                be_f32(b, 28)?,
            ],
        })
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let n = self.payload.len().saturating_sub(self.at) / QUATERNION_ITEM_LEN;
        (n, Some(n))
    }
}

impl ExactSizeIterator for QuaternionItems<'_> {}

/// Iterator over validated type-01 items.
#[derive(Clone, Debug)]
pub struct EulerItems<'a> {
    payload: &'a [u8],
    at: usize,
}

impl Iterator for EulerItems<'_> {
    type Item = EulerItem;

    fn next(&mut self) -> Option<EulerItem> {
        let b = self.payload.get(self.at..self.at + EULER_ITEM_LEN)?;
        self.at += EULER_ITEM_LEN;
        Some(EulerItem {
            segment_id: be_i32(b, 0)?,
            position: [be_f32(b, 4)?, be_f32(b, 8)?, be_f32(b, 12)?],
            rotation_deg: [be_f32(b, 16)?, be_f32(b, 20)?, be_f32(b, 24)?],
        })
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let n = self.payload.len().saturating_sub(self.at) / EULER_ITEM_LEN;
        (n, Some(n))
    }
}

impl ExactSizeIterator for EulerItems<'_> {}

/// Type-12 meta data: `tag:value` lines.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct MetaData<'a> {
    /// The whole text.
    pub text: &'a str,
}

impl<'a> MetaData<'a> {
    /// `(tag, value)` pairs in order; lines without a colon are skipped.
    pub fn tags(&self) -> impl Iterator<Item = (&'a str, &'a str)> + 'a {
        self.text
            .split('\n')
            .map(|l| l.trim_end_matches('\r'))
            .filter_map(|l| l.split_once(':'))
    }

    /// Value of `tag`, if present.
    pub fn get(&self, tag: &str) -> Option<&'a str> {
        self.tags().find(|(k, _)| *k == tag).map(|(_, v)| v)
    }
}

/// One segment origin of the null pose (type 13).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct ScaleSegment<'a> {
    pub name: &'a str,
    /// Origin in the world in the null pose, Z up, stream position unit.
    pub origin: [f32; 3],
}

/// One point of the null pose (type 13).
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct ScalePoint<'a> {
    pub segment_id: u16,
    pub point_id: u16,
    pub name: &'a str,
    pub flags: u32,
    /// Position relative to the segment origin in the null pose.
    pub position: [f32; 3],
}

/// Validated type-13 payload.
#[derive(Clone, Debug)]
pub struct ScaleInfo<'a> {
    pub segments: ScaleSegments<'a>,
    pub points: ScalePoints<'a>,
}

/// Iterator over the segments of a type-13 payload.
#[derive(Clone, Debug)]
pub struct ScaleSegments<'a> {
    r: Reader<'a>,
    left: u32,
}

impl<'a> Iterator for ScaleSegments<'a> {
    type Item = ScaleSegment<'a>;

    fn next(&mut self) -> Option<ScaleSegment<'a>> {
        if self.left == 0 {
            return None;
        }
        self.left -= 1;
        let name = self.r.string("segment name").ok()?;
        let origin = self.r.f32x3("segment origin").ok()?;
        Some(ScaleSegment { name, origin })
    }
}

/// Iterator over the points of a type-13 payload.
#[derive(Clone, Debug)]
pub struct ScalePoints<'a> {
    r: Reader<'a>,
    left: u32,
}

impl<'a> Iterator for ScalePoints<'a> {
    type Item = ScalePoint<'a>;

    fn next(&mut self) -> Option<ScalePoint<'a>> {
        if self.left == 0 {
            return None;
        }
        self.left -= 1;
        let segment_id = self.r.u16("point segment id").ok()?;
        let point_id = self.r.u16("point id").ok()?;
        let name = self.r.string("point name").ok()?;
        let flags = self.r.u32("point flags").ok()?;
        let position = self.r.f32x3("point position").ok()?;
        Some(ScalePoint {
            segment_id,
            point_id,
            name,
            flags,
            position,
        })
    }
}

// ---------------------------------------------------------------------------------
// Encoding.

/// Writes a type-02 datagram: `header` with its type, item count and payload size
/// replaced by those of `items`. Returns the datagram length.
pub fn encode_quaternion_datagram(
    header: &Header,
    items: &[QuaternionItem],
    out: &mut [u8],
) -> Result<usize, MxtpError> {
    let mut w = Writer::start(header, MessageType::PoseQuaternion, items.len(), out)?;
    for it in items {
        w.i32(it.segment_id)?;
        for v in it.position.iter().chain(&it.orientation_wxyz) {
            w.f32(*v)?;
        }
    }
    w.finish()
}

/// Writes a type-01 datagram (see [`encode_quaternion_datagram`]).
pub fn encode_euler_datagram(
    header: &Header,
    items: &[EulerItem],
    out: &mut [u8],
) -> Result<usize, MxtpError> {
    let mut w = Writer::start(header, MessageType::PoseEuler, items.len(), out)?;
    for it in items {
        w.i32(it.segment_id)?;
        for v in it.position.iter().chain(&it.rotation_deg) {
            w.f32(*v)?;
        }
    }
    w.finish()
}

/// Writes a type-12 datagram with `tag:value` lines.
pub fn encode_meta_datagram(
    header: &Header,
    tags: &[(&str, &str)],
    out: &mut [u8],
) -> Result<usize, MxtpError> {
    let mut w = Writer::start(header, MessageType::MetaData, 1, out)?;
    let len: usize = tags.iter().map(|(k, v)| k.len() + v.len() + 2).sum();
    w.len_prefix(len)?;
    for (k, v) in tags {
        w.bytes(k.as_bytes())?;
        w.bytes(b":")?;
        w.bytes(v.as_bytes())?;
        w.bytes(b"\n")?;
    }
    w.finish()
}

/// Writes a type-13 datagram.
pub fn encode_scale_datagram(
    header: &Header,
    segments: &[ScaleSegment<'_>],
    points: &[ScalePoint<'_>],
    out: &mut [u8],
) -> Result<usize, MxtpError> {
    let mut w = Writer::start(header, MessageType::ScaleInfo, 1, out)?;
    w.u32(u32::try_from(segments.len()).unwrap_or(u32::MAX))?;
    for s in segments {
        w.string(s.name)?;
        for v in s.origin {
            w.f32(v)?;
        }
    }
    w.u32(u32::try_from(points.len()).unwrap_or(u32::MAX))?;
    for p in points {
        w.bytes(&p.segment_id.to_be_bytes())?;
        w.bytes(&p.point_id.to_be_bytes())?;
        w.string(p.name)?;
        w.u32(p.flags)?;
        for v in p.position {
            w.f32(v)?;
        }
    }
    w.finish()
}

/// Writes a type-24 datagram (12 bytes, or 36 with velocity and acceleration).
pub fn encode_centre_of_mass_datagram(
    header: &Header,
    com: &CentreOfMass,
    out: &mut [u8],
) -> Result<usize, MxtpError> {
    let mut w = Writer::start(header, MessageType::CentreOfMass, 1, out)?;
    for v in com.position {
        w.f32(v)?;
    }
    if let (Some(vel), Some(acc)) = (com.velocity, com.acceleration) {
        for v in vel.iter().chain(&acc) {
            w.f32(*v)?;
        }
    }
    w.finish()
}

/// Writes a type-25 datagram.
pub fn encode_time_code_datagram(
    header: &Header,
    tc: &TimeCode,
    out: &mut [u8],
) -> Result<usize, MxtpError> {
    let mut w = Writer::start(header, MessageType::TimeCode, 1, out)?;
    w.len_prefix(TIME_CODE_TEXT_LEN)?;
    w.bytes(&tc.text())?;
    w.finish()
}

// ---------------------------------------------------------------------------------
// Conversions between wire items and the canonical model.

/// Position units (and the type-02 up axis) of a stream.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct StreamUnits {
    /// Unit of type-02 positions and of the centre of mass (default metres, what MVN
    /// sends; see the module notes).
    pub quaternion_position: LengthUnit,
    /// Unit of type-01 positions (default centimetres).
    pub euler_position: LengthUnit,
    /// Type 02 is Z up by default, but MVN can be set to stream it Y up (spec
    /// §2.4.1.1); set this for such a sender. Type 01 is always Y up.
    pub quaternion_y_up: bool,
}

impl Default for StreamUnits {
    fn default() -> Self {
        StreamUnits {
            quaternion_position: LengthUnit::Metres,
            euler_position: LengthUnit::Centimetres,
            quaternion_y_up: false,
        }
    }
}

/// A `yup_from_segment` pose (MVN's Y-up frame: x, y up, z) as `world_from_segment`
/// in the Z-up world: `world_from_yup · pose · yup_from_world` on the rotation.
pub fn yup_pose_to_zup(pose: &Iso3) -> Iso3 {
    let c = zup_from_yup();
    Iso3::from_parts(
        na::Translation3::from(c * pose.translation.vector),
        c * pose.rotation * c.inverse(),
    )
}

/// Canonical segment of a 1-based MVN id (1..=23), `None` for props and fingers.
pub fn segment_of_id(id: i32) -> Option<Segment> {
    usize::try_from(id)
        .ok()
        .and_then(|i| i.checked_sub(1))
        .filter(|i| *i < SEGMENT_COUNT)
        .and_then(Segment::from_index)
}

/// `world_from_segment` of a type-02 item (Z up), positions converted to metres.
pub fn quaternion_item_pose(item: &QuaternionItem, unit: LengthUnit) -> Iso3 {
    let k = unit.to_metres();
    let [x, y, z] = item.position.map(f64::from);
    let [w, i, j, kq] = item.orientation_wxyz.map(f64::from);
    let q = Quat::from_quaternion(na::Quaternion::new(w, i, j, kq));
    Iso3::from_parts(na::Translation3::new(x * k, y * k, z * k), q)
}

/// Type-02 item of a canonical pose (metres in, `unit` on the wire).
pub fn quaternion_item_from_pose(segment_id: i32, pose: &Iso3, unit: LengthUnit) -> QuaternionItem {
    let k = 1.0 / unit.to_metres();
    let p = pose.translation.vector * k;
    let q = pose.rotation.quaternion();
    QuaternionItem {
        segment_id,
        position: [p.x as f32, p.y as f32, p.z as f32],
        orientation_wxyz: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
    }
}

/// `world_from_segment` (Z up, metres) of a type-01 item (Y up, degrees, `unit`).
pub fn euler_item_pose(item: &EulerItem, unit: LengthUnit) -> Iso3 {
    let k = unit.to_metres();
    let [x, y, z] = item.position.map(f64::from);
    let [rx, ry, rz] = item.rotation_deg.map(|a| f64::from(a).to_radians());
    let yup_from_segment = Iso3::from_parts(
        na::Translation3::new(x * k, y * k, z * k),
        Quat::from_euler_angles(rx, ry, rz),
    );
    yup_pose_to_zup(&yup_from_segment)
}

/// Type-01 item of a canonical pose (inverse of [`euler_item_pose`]).
pub fn euler_item_from_pose(segment_id: i32, pose: &Iso3, unit: LengthUnit) -> EulerItem {
    let k = 1.0 / unit.to_metres();
    let c = zup_from_yup();
    let p = c.inverse() * pose.translation.vector * k;
    let q = c.inverse() * pose.rotation * c;
    let (rx, ry, rz) = q.euler_angles();
    EulerItem {
        segment_id,
        position: [p.x as f32, p.y as f32, p.z as f32],
        rotation_deg: [
            rx.to_degrees() as f32,
            ry.to_degrees() as f32,
            rz.to_degrees() as f32,
        ],
    }
}

// ---------------------------------------------------------------------------------
// Byte helpers (bounds-checked, no panics).

fn byte(b: &[u8], at: usize) -> u8 {
    b.get(at).copied().unwrap_or(0)
}

fn arr4(b: &[u8], at: usize) -> Option<[u8; 4]> {
    b.get(at..at.checked_add(4)?)?.try_into().ok()
}

fn be_u16(b: &[u8], at: usize) -> Option<u16> {
    let a: [u8; 2] = b.get(at..at.checked_add(2)?)?.try_into().ok()?;
    Some(u16::from_be_bytes(a))
}

fn be_u32(b: &[u8], at: usize) -> Option<u32> {
    arr4(b, at).map(u32::from_be_bytes)
}

fn be_i32(b: &[u8], at: usize) -> Option<i32> {
    arr4(b, at).map(i32::from_be_bytes)
}

fn be_f32(b: &[u8], at: usize) -> Option<f32> {
    arr4(b, at).map(f32::from_be_bytes)
}

fn check_id(t: MessageType, offset: usize, id: i32, max: i32) -> Result<(), MxtpError> {
    if (1..=max).contains(&id) {
        Ok(())
    } else {
        Err(MxtpError::BadSegmentId {
            message: t,
            offset,
            id,
            max,
        })
    }
}

fn check_finite(
    t: MessageType,
    offset: usize,
    field: &'static str,
    v: &[f32],
) -> Result<(), MxtpError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(MxtpError::NonFinite {
            message: t,
            offset,
            field,
        })
    }
}

/// Sequential payload reader with typed overrun errors.
#[derive(Clone, Debug)]
struct Reader<'a> {
    message: MessageType,
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn new(message: MessageType, bytes: &'a [u8]) -> Reader<'a> {
        Reader {
            message,
            bytes,
            at: 0,
        }
    }

    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], MxtpError> {
        let s = self
            .at
            .checked_add(n)
            .and_then(|end| self.bytes.get(self.at..end))
            .ok_or(MxtpError::Overrun {
                message: self.message,
                offset: HEADER_LEN + self.at,
                what,
            })?;
        self.at += n;
        Ok(s)
    }

    fn u16(&mut self, what: &'static str) -> Result<u16, MxtpError> {
        let s = self.take(2, what)?;
        Ok(be_u16(s, 0).unwrap_or(0))
    }

    fn u32(&mut self, what: &'static str) -> Result<u32, MxtpError> {
        let s = self.take(4, what)?;
        Ok(be_u32(s, 0).unwrap_or(0))
    }

    fn f32x3(&mut self, what: &'static str) -> Result<[f32; 3], MxtpError> {
        let s = self.take(12, what)?;
        Ok([
            be_f32(s, 0).unwrap_or(0.0),
            be_f32(s, 4).unwrap_or(0.0),
            be_f32(s, 8).unwrap_or(0.0),
        ])
    }

    fn string(&mut self, what: &'static str) -> Result<&'a str, MxtpError> {
        let offset = HEADER_LEN + self.at;
        let len = self.take(4, what)?;
        let len = be_i32(len, 0).unwrap_or(-1);
        let n = usize::try_from(len).map_err(|_| MxtpError::BadStringLength {
            message: self.message,
            offset,
            len: i64::from(len),
        })?;
        let s = self.take(n, what)?;
        std::str::from_utf8(s).map_err(|_| MxtpError::InvalidUtf8 {
            message: self.message,
            offset: offset + 4,
        })
    }
}

/// Sequential datagram writer; fills the header's counts on [`Writer::finish`].
struct Writer<'o> {
    header: Header,
    out: &'o mut [u8],
    at: usize,
}

impl<'o> Writer<'o> {
    fn start(
        header: &Header,
        t: MessageType,
        items: usize,
        out: &'o mut [u8],
    ) -> Result<Writer<'o>, MxtpError> {
        let item_count = u8::try_from(items).map_err(|_| MxtpError::TooManyItems {
            count: items,
            max: usize::from(u8::MAX),
        })?;
        if out.len() < HEADER_LEN {
            return Err(MxtpError::BufferTooSmall {
                needed: HEADER_LEN,
                capacity: out.len(),
            });
        }
        let mut header = *header;
        header.message_type = t;
        header.item_count = item_count;
        Ok(Writer {
            header,
            out,
            at: HEADER_LEN,
        })
    }

    fn bytes(&mut self, b: &[u8]) -> Result<(), MxtpError> {
        let capacity = self.out.len();
        let end = self.at + b.len();
        let dst = self
            .out
            .get_mut(self.at..end)
            .ok_or(MxtpError::BufferTooSmall {
                needed: end,
                capacity,
            })?;
        dst.copy_from_slice(b);
        self.at = end;
        Ok(())
    }

    fn u32(&mut self, v: u32) -> Result<(), MxtpError> {
        self.bytes(&v.to_be_bytes())
    }

    fn i32(&mut self, v: i32) -> Result<(), MxtpError> {
        self.bytes(&v.to_be_bytes())
    }

    fn f32(&mut self, v: f32) -> Result<(), MxtpError> {
        self.bytes(&v.to_be_bytes())
    }

    fn len_prefix(&mut self, len: usize) -> Result<(), MxtpError> {
        let n = i32::try_from(len).map_err(|_| MxtpError::PayloadTooLarge { len })?;
        self.i32(n)
    }

    fn string(&mut self, s: &str) -> Result<(), MxtpError> {
        self.len_prefix(s.len())?;
        self.bytes(s.as_bytes())
    }

    fn finish(mut self) -> Result<usize, MxtpError> {
        let len = self.at - HEADER_LEN;
        self.header.payload_len =
            u16::try_from(len).map_err(|_| MxtpError::PayloadTooLarge { len })?;
        self.header.encode(self.out)?;
        Ok(self.at)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spatial::Vec3;
    use proptest::prelude::*;

    fn unit_quat() -> impl Strategy<Value = [f32; 4]> {
        (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0)
            .prop_filter("non-degenerate", |(a, b, c, d)| {
                a * a + b * b + c * c + d * d > 1e-3
            })
            .prop_map(|(a, b, c, d)| {
                let n = (a * a + b * b + c * c + d * d).sqrt();
                [
                    (a / n) as f32,
                    (b / n) as f32,
                    (c / n) as f32,
                    (d / n) as f32,
                ]
            })
    }

    fn quaternion_item(max_id: i32) -> impl Strategy<Value = QuaternionItem> {
        (1..=max_id, prop::array::uniform3(-1e4f32..1e4), unit_quat()).prop_map(
            |(segment_id, position, orientation_wxyz)| QuaternionItem {
                segment_id,
                position,
                orientation_wxyz,
            },
        )
    }

    fn header() -> impl Strategy<Value = Header> {
        (
            any::<u32>(),
            0u8..=127,
            any::<bool>(),
            any::<u32>(),
            any::<u8>(),
            (any::<u8>(), 0u8..=4, prop_oneof![Just(0u8), Just(40u8)]),
            any::<[u8; 2]>(),
        )
            .prop_map(
                |(sc, idx, last, tc, ch, (body, props, fingers), reserved)| Header {
                    message_type: MessageType::PoseQuaternion,
                    sample_counter: sc,
                    datagram_index: idx,
                    last_datagram: last,
                    item_count: 0,
                    time_code_ms: tc,
                    character_id: ch,
                    body_segment_count: body,
                    prop_count: props,
                    finger_segment_count: fingers,
                    reserved,
                    payload_len: 0,
                },
            )
    }

    fn quaternion_datagram() -> impl Strategy<Value = Vec<u8>> {
        (header(), prop::collection::vec(quaternion_item(23), 0..40)).prop_map(|(h, items)| {
            let mut h = h;
            h.body_segment_count = 23;
            let mut buf = vec![0u8; HEADER_LEN + items.len() * QUATERNION_ITEM_LEN];
            let n = encode_quaternion_datagram(&h, &items, &mut buf).unwrap();
            buf.truncate(n);
            buf
        })
    }

    proptest! {
        #[test]
        fn quaternion_round_trip(h in header(), items in prop::collection::vec(quaternion_item(MAX_SEGMENT_ID), 0..80)) {
            let mut h = h;
            // Counts of 0 allow ids up to MAX_SEGMENT_ID.
            h.body_segment_count = 0;
            h.prop_count = 0;
            h.finger_segment_count = 0;
            let mut buf = vec![0u8; 4096];
            let n = encode_quaternion_datagram(&h, &items, &mut buf).unwrap();
            prop_assert_eq!(n, HEADER_LEN + items.len() * QUATERNION_ITEM_LEN);
            let d = Datagram::parse(&buf[..n]).unwrap();
            let mut expect = h;
            expect.item_count = items.len() as u8;
            expect.payload_len = (items.len() * QUATERNION_ITEM_LEN) as u16;
            prop_assert_eq!(d.header, expect);
            let got: Vec<QuaternionItem> = d.quaternion_items().unwrap().collect();
            prop_assert_eq!(got, items.clone());
            let mut out = [QuaternionItem::default(); 80];
            prop_assert_eq!(d.decode_quaternion_items(&mut out).unwrap(), items.len());
            prop_assert_eq!(&out[..items.len()], &items[..]);
        }

        #[test]
        fn euler_round_trip(h in header(), items in prop::collection::vec(
            (1..=23i32, prop::array::uniform3(-1e4f32..1e4), prop::array::uniform3(-180f32..180.0)), 0..30)) {
            let items: Vec<EulerItem> = items.into_iter().map(|(segment_id, position, rotation_deg)| EulerItem { segment_id, position, rotation_deg }).collect();
            let mut h = h;
            h.body_segment_count = 23;
            let mut buf = vec![0u8; 2048];
            let n = encode_euler_datagram(&h, &items, &mut buf).unwrap();
            let d = Datagram::parse(&buf[..n]).unwrap();
            prop_assert_eq!(d.header.message_type, MessageType::PoseEuler);
            let got: Vec<EulerItem> = d.euler_items().unwrap().collect();
            prop_assert_eq!(got, items);
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..1200)) {
            exercise(&bytes);
        }

        #[test]
        fn arbitrary_bytes_after_magic_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..1200), t in prop::sample::select(vec![*b"01", *b"02", *b"12", *b"13", *b"24", *b"25", *b"99"])) {
            let mut b = b"MXTP".to_vec();
            b.extend_from_slice(&t);
            b.extend_from_slice(&bytes);
            exercise(&b);
        }

        #[test]
        fn mutated_datagrams_give_typed_errors(d in quaternion_datagram(), flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6), cut in any::<prop::sample::Index>(), do_cut in any::<bool>()) {
            let mut b = d.clone();
            for (i, v) in &flips {
                let k = i.index(b.len());
                b[k] = *v;
            }
            if do_cut {
                b.truncate(cut.index(b.len()));
            }
            exercise(&b);
            // A cut through a datagram that declares its payload size is a truncation.
            if do_cut && b.len() < d.len() && b.len() >= HEADER_LEN && b[..HEADER_LEN] == d[..HEADER_LEN] && d.len() > HEADER_LEN {
                let e = Datagram::parse(&b).unwrap_err();
                prop_assert!(e.is_truncation(), "{e}");
            }
        }
    }

    /// Runs every decoder on `b`; each must return Ok or a typed error.
    fn exercise(b: &[u8]) {
        let Ok(d) = Datagram::parse(b) else {
            return;
        };
        let mut out = [QuaternionItem::default(); 8];
        let _ = d.decode_quaternion_items(&mut out);
        if let Ok(it) = d.quaternion_items() {
            for q in it {
                let _ = quaternion_item_pose(&q, LengthUnit::Metres);
            }
        }
        if let Ok(it) = d.euler_items() {
            for e in it {
                let _ = euler_item_pose(&e, LengthUnit::Centimetres);
            }
        }
        if let Ok(m) = d.meta_data() {
            let _ = m.tags().count();
        }
        if let Ok(s) = d.scale_info() {
            let _ = s.segments.count() + s.points.count();
        }
        let _ = d.centre_of_mass();
        let _ = d.time_code();
    }

    #[test]
    fn header_layout_matches_specification() {
        let mut h = Header::single(MessageType::PoseQuaternion, 0x0102_0304, 0x0a0b_0c0d);
        h.datagram_index = 2;
        h.last_datagram = true;
        h.character_id = 7;
        h.prop_count = 1;
        h.finger_segment_count = 40;
        let items = [QuaternionItem {
            segment_id: 1,
            position: [1.0, 2.0, 3.0],
            orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
        }];
        let mut buf = [0u8; 64];
        let n = encode_quaternion_datagram(&h, &items, &mut buf).unwrap();
        assert_eq!(n, 24 + 32);
        assert_eq!(&buf[0..6], b"MXTP02");
        assert_eq!(&buf[6..10], &[1, 2, 3, 4]);
        assert_eq!(buf[10], 0x82);
        assert_eq!(buf[11], 1);
        assert_eq!(&buf[12..16], &[0x0a, 0x0b, 0x0c, 0x0d]);
        assert_eq!(&buf[16..20], &[7, 23, 1, 40]);
        assert_eq!(&buf[20..22], &[0, 0]);
        assert_eq!(&buf[22..24], &[0, 32]);
        assert_eq!(&buf[24..28], &[0, 0, 0, 1]);
        assert_eq!(&buf[28..32], &1.0f32.to_be_bytes());
        // A single-datagram sample has counter 0x80 (spec §2.4.1.3).
        assert_eq!(
            Header::single(MessageType::PoseEuler, 0, 0).datagram_counter(),
            0x80
        );
    }

    #[test]
    fn typed_errors_for_bad_datagrams() {
        assert!(matches!(
            Datagram::parse(b"MXTP02"),
            Err(MxtpError::Truncated { needed: 24, .. })
        ));
        let mut b = [0u8; 24];
        b[..6].copy_from_slice(b"XXTP02");
        assert!(matches!(
            Datagram::parse(&b),
            Err(MxtpError::BadMagic { .. })
        ));
        b[..6].copy_from_slice(b"MXTP0a");
        assert!(matches!(
            Datagram::parse(&b),
            Err(MxtpError::BadMessageType { .. })
        ));
        // Wrong segment id, NaN position, non-unit quaternion.
        let h = Header::single(MessageType::PoseQuaternion, 1, 0);
        let good = QuaternionItem {
            segment_id: 5,
            position: [0.0; 3],
            orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
        };
        let mut buf = [0u8; 128];
        for (bad, want) in [
            (
                QuaternionItem {
                    segment_id: 24,
                    ..good
                },
                "id",
            ),
            (
                QuaternionItem {
                    segment_id: 0,
                    ..good
                },
                "id",
            ),
            (
                QuaternionItem {
                    position: [f32::NAN, 0.0, 0.0],
                    ..good
                },
                "finite",
            ),
            (
                QuaternionItem {
                    orientation_wxyz: [0.5, 0.0, 0.0, 0.0],
                    ..good
                },
                "unit",
            ),
        ] {
            let n = encode_quaternion_datagram(&h, &[good, bad], &mut buf).unwrap();
            let e = Datagram::parse(&buf[..n])
                .unwrap()
                .quaternion_items()
                .unwrap_err();
            let ok = match want {
                "id" => matches!(e, MxtpError::BadSegmentId { offset: 56, .. }),
                "finite" => matches!(e, MxtpError::NonFinite { offset: 60, .. }),
                _ => matches!(e, MxtpError::NotUnitQuaternion { offset: 72, .. }),
            };
            assert!(ok, "{want}: {e}");
        }
        // Item count disagreeing with the payload.
        let n = encode_quaternion_datagram(&h, &[good], &mut buf).unwrap();
        buf[11] = 2;
        let e = Datagram::parse(&buf[..n])
            .unwrap()
            .quaternion_items()
            .unwrap_err();
        assert!(
            matches!(e, MxtpError::ItemCountMismatch { items: 2, .. }),
            "{e}"
        );
        // Legacy sender (payload size 0) cut short: truncation.
        buf[11] = 1;
        buf[22] = 0;
        buf[23] = 0;
        let e = Datagram::parse(&buf[..n - 4])
            .unwrap()
            .quaternion_items()
            .unwrap_err();
        assert!(e.is_truncation(), "{e}");
        // Extra bytes after the declared payload.
        let n = encode_quaternion_datagram(&h, &[good], &mut buf).unwrap();
        assert!(matches!(
            Datagram::parse(&buf[..n + 3]),
            Err(MxtpError::TrailingBytes { .. })
        ));
        // Asking for the wrong payload.
        let e = Datagram::parse(&buf[..n]).unwrap().time_code().unwrap_err();
        assert!(matches!(e, MxtpError::WrongMessageType { .. }));
    }

    #[test]
    fn other_message_types_round_trip() {
        let mut buf = [0u8; 1024];
        let h = Header::single(MessageType::MetaData, 9, 100);
        let n = encode_meta_datagram(
            &h,
            &[("name", "Actor 1"), ("xmid", "12345"), ("color", "FF0000")],
            &mut buf,
        )
        .unwrap();
        let d = Datagram::parse(&buf[..n]).unwrap();
        assert_eq!(d.header.message_type, MessageType::MetaData);
        let m = d.meta_data().unwrap();
        assert_eq!(m.get("name"), Some("Actor 1"));
        assert_eq!(m.get("xmid"), Some("12345"));
        assert_eq!(m.get("color"), Some("FF0000"));
        assert_eq!(m.get("nothing"), None);

        let segs = [
            ScaleSegment {
                name: "Pelvis",
                origin: [0.0, 0.0, 0.95],
            },
            ScaleSegment {
                name: "L5",
                origin: [0.0, 0.0, 1.05],
            },
        ];
        let pts = [ScalePoint {
            segment_id: 1,
            point_id: 13,
            name: "pSacrum",
            flags: 3,
            position: [-0.1, 0.0, 0.0],
        }];
        let n = encode_scale_datagram(&h, &segs, &pts, &mut buf).unwrap();
        let s = Datagram::parse(&buf[..n]).unwrap().scale_info().unwrap();
        assert_eq!(s.segments.collect::<Vec<_>>(), segs.to_vec());
        assert_eq!(s.points.collect::<Vec<_>>(), pts.to_vec());
        // A string length running past the end is a typed error.
        buf[24 + 4 + 3] = 200;
        let e = Datagram::parse(&buf[..n])
            .unwrap()
            .scale_info()
            .unwrap_err();
        assert!(matches!(e, MxtpError::Overrun { .. }), "{e}");

        for com in [
            CentreOfMass {
                position: [0.1, -0.2, 0.9],
                velocity: None,
                acceleration: None,
            },
            CentreOfMass {
                position: [0.1, -0.2, 0.9],
                velocity: Some([1.0, 0.0, 0.0]),
                acceleration: Some([0.0, 0.0, -9.8]),
            },
        ] {
            let n = encode_centre_of_mass_datagram(&h, &com, &mut buf).unwrap();
            let d = Datagram::parse(&buf[..n]).unwrap();
            assert_eq!(d.header.message_type, MessageType::CentreOfMass);
            assert_eq!(d.centre_of_mass().unwrap(), com);
        }

        let tc = TimeCode {
            hours: 13,
            minutes: 5,
            seconds: 59,
            millis: 7,
        };
        let n = encode_time_code_datagram(&h, &tc, &mut buf).unwrap();
        assert_eq!(n, 24 + 16);
        assert_eq!(&buf[28..40], b"13:05:59.007");
        let d = Datagram::parse(&buf[..n]).unwrap();
        assert_eq!(d.time_code().unwrap(), tc);
        assert!((tc.to_seconds() - (13.0 * 3600.0 + 5.0 * 60.0 + 59.007)).abs() < 1e-9);
        assert_eq!(TimeCode::from_seconds(tc.to_seconds()), tc);
        buf[28 + 3] = b'7';
        assert!(matches!(
            Datagram::parse(&buf[..n]).unwrap().time_code(),
            Err(MxtpError::BadTimeCode { offset: 28, .. })
        ));
    }

    #[test]
    fn euler_conversion_inverts_and_matches_axes() {
        // A segment 1 m up (Z up) and yawed 90° about world Z is, in MVN's Y-up Euler
        // frame, 100 cm along Y rotated 90° about Y.
        let pose = Iso3::from_parts(
            na::Translation3::new(0.2, 0.3, 1.0),
            Quat::from_axis_angle(&Vec3::z_axis(), std::f64::consts::FRAC_PI_2),
        );
        let e = euler_item_from_pose(7, &pose, LengthUnit::Centimetres);
        assert!((e.position[0] - 30.0).abs() < 1e-4, "{e:?}");
        assert!((e.position[1] - 100.0).abs() < 1e-4, "{e:?}");
        assert!((e.position[2] - 20.0).abs() < 1e-4, "{e:?}");
        assert!(
            e.rotation_deg[0].abs() < 1e-3 && e.rotation_deg[2].abs() < 1e-3,
            "{e:?}"
        );
        assert!((e.rotation_deg[1] - 90.0).abs() < 1e-3, "{e:?}");
        let back = euler_item_pose(&e, LengthUnit::Centimetres);
        assert!((back.translation.vector - pose.translation.vector).norm() < 1e-6);
        assert!(back.rotation.angle_to(&pose.rotation) < 1e-5);
    }

    proptest! {
        #[test]
        fn pose_conversions_round_trip(
            p in prop::array::uniform3(-5.0f64..5.0),
            axis in prop::array::uniform3(-1.0f64..1.0),
            angle in -3.1f64..3.1,
        ) {
            let a = Vec3::from(axis);
            prop_assume!(a.norm() > 1e-3);
            let pose = Iso3::from_parts(
                na::Translation3::new(p[0], p[1], p[2]),
                Quat::from_axis_angle(&na::Unit::new_normalize(a), angle),
            );
            let q = quaternion_item_from_pose(3, &pose, LengthUnit::Metres);
            let back = quaternion_item_pose(&q, LengthUnit::Metres);
            prop_assert!((back.translation.vector - pose.translation.vector).norm() < 1e-5);
            prop_assert!(back.rotation.angle_to(&pose.rotation) < 1e-5);
            let e = euler_item_from_pose(3, &pose, LengthUnit::Centimetres);
            let back = euler_item_pose(&e, LengthUnit::Centimetres);
            prop_assert!((back.translation.vector - pose.translation.vector).norm() < 1e-5);
            // f32 degrees near gimbal lock lose a little more.
            prop_assert!(back.rotation.angle_to(&pose.rotation) < 1e-3);
        }
    }

    #[test]
    fn segment_ids_map_to_canonical_order() {
        assert_eq!(segment_of_id(1), Some(Segment::Pelvis));
        assert_eq!(segment_of_id(18), Some(Segment::RightFoot));
        assert_eq!(segment_of_id(23), Some(Segment::LeftToe));
        assert_eq!(segment_of_id(0), None);
        assert_eq!(segment_of_id(24), None);
        assert_eq!(segment_of_id(-5), None);
        for s in Segment::ALL {
            assert_eq!(segment_of_id(s.mvn_id() as i32), Some(s));
        }
    }
}
