//! Crash-safe session recording: an append-only file of framed, checksummed MessagePack
//! records that detects damage.
//!
//! File `records.mpk` (format [`RECORDS_VERSION`] 3): a sequence of frames
//! `[u32 LE payload length][u64 LE sequence number][u32 LE CRC-32][payload]`, the CRC
//! (IEEE, as zlib) taken over the length, the sequence number and the payload; each payload
//! one [`Record`] encoded with `rmp_serde` (structs as arrays). Sequence numbers count from
//! 0 (the [`Record::Header`]) without gaps; a finished recording ends with
//! [`Record::End`], which states how many records came before it. Writing:
//! * each record is encoded into a reused buffer (capacity reserved up front) and appended
//!   to a 1 MiB `BufWriter`; every second (and at the end) the writer is flushed to the
//!   kernel, so a killed process (SIGKILL) loses at most the last second;
//! * a background thread `fsync`s (`sync_data`) a clone of the file handle every second
//!   (power loss), so the tick never waits for the disk.
//!
//! Reading ([`read_records`]) checks every frame. A frame cut short by the end of the file
//! with nothing valid after it is a *torn tail* (a crash while writing): reported with its
//! size, the records before it are good. Anything else — a checksum that does not match, a
//! sequence number out of order (a missing record), a payload that does not decode, a
//! length that runs into later records — is *damage*: [`RecordsRead::damage`] names the
//! first damaged record (its sequence number and byte offset), reading resynchronises on
//! the next valid frame, and `replay --check` fails. Records of format 2 (no frames) are
//! refused with [`SessionError::RecordsVersion`].

use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::SessionError;
use crate::runtime::{Mode, RuntimeParams, TickInput, TickObserver, TickOutput};

/// File name of the records inside a session folder.
pub const RECORDS_FILE: &str = "records.mpk";
/// Records format version (3: framed records with sequence numbers and checksums).
pub const RECORDS_VERSION: u32 = 3;
/// Flush (to the kernel) and fsync period (s).
pub const FLUSH_PERIOD_S: f64 = 1.0;
/// Bytes of a frame before its payload: length, sequence number, CRC.
pub const FRAME_HEADER_LEN: usize = 16;
/// Largest payload a reader accepts (a parameter snapshot or tick is a few kB; a length
/// beyond this is damage, not a record).
pub const MAX_PAYLOAD_LEN: usize = 16 << 20;

/// One record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Record {
    /// First record of a file.
    Header {
        /// [`RECORDS_VERSION`].
        version: u32,
        /// Mode the session ran in.
        mode: Mode,
    },
    /// A parameter snapshot in force from `tick` on.
    Params {
        /// First tick it applies to.
        tick: u64,
        /// The snapshot (boxed: it is large).
        params: Box<RuntimeParams>,
    },
    /// One tick: its whole input and output.
    Tick {
        /// Input (robot state, mocap frame, ages).
        input: Box<TickInput>,
        /// Output (command, stance, safety status).
        output: Box<TickOutput>,
    },
    /// Last record of a finished recording.
    End {
        /// Records before this one (the header included).
        records: u64,
    },
}

/// Borrowed form of [`Record`] (same encoding), to write without cloning.
#[derive(Serialize)]
enum RecordRef<'a> {
    Header {
        version: u32,
        mode: Mode,
    },
    Params {
        tick: u64,
        params: &'a RuntimeParams,
    },
    Tick {
        input: &'a TickInput,
        output: &'a TickOutput,
    },
    End {
        records: u64,
    },
}

/// CRC-32 of a frame: its length and sequence number fields, then the payload.
fn frame_crc(len: u32, seq: u64, payload: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(&len.to_le_bytes());
    h.update(&seq.to_le_bytes());
    h.update(payload);
    h.finalize()
}

/// Appends records to a session's `records.mpk`.
#[derive(Debug)]
pub struct Recorder {
    path: PathBuf,
    file: BufWriter<File>,
    buf: Vec<u8>,
    last_flush: Instant,
    records: u64,
    stop_sync: Arc<AtomicBool>,
    sync_thread: Option<JoinHandle<()>>,
}

impl Recorder {
    /// Create `records.mpk` in `dir` (which must exist; the file must not) and write the
    /// header.
    pub fn create(dir: &Path, mode: Mode) -> Result<Self, SessionError> {
        let path = dir.join(RECORDS_FILE);
        let io = |source| SessionError::Io {
            path: path.clone(),
            source,
        };
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(io)?;
        let sync_file = file.try_clone().map_err(io)?;
        let stop_sync = Arc::new(AtomicBool::new(false));
        let stop_flag = Arc::clone(&stop_sync);
        let sync_thread = std::thread::Builder::new()
            .name("session-fsync".into())
            .spawn(move || {
                let step = Duration::from_millis(50);
                let mut since = Duration::ZERO;
                while !stop_flag.load(Ordering::Relaxed) {
                    std::thread::sleep(step);
                    since += step;
                    if since.as_secs_f64() >= FLUSH_PERIOD_S {
                        since = Duration::ZERO;
                        if let Err(e) = sync_file.sync_data() {
                            tracing::warn!(error = %e, "session fsync failed");
                        }
                    }
                }
            })
            .map_err(io)?;
        let mut rec = Self {
            path,
            file: BufWriter::with_capacity(1 << 20, file),
            buf: Vec::with_capacity(64 * 1024),
            last_flush: Instant::now(),
            records: 0,
            stop_sync,
            sync_thread: Some(sync_thread),
        };
        rec.append(&RecordRef::Header {
            version: RECORDS_VERSION,
            mode,
        })?;
        rec.flush()?;
        Ok(rec)
    }

    /// Records written.
    pub fn records(&self) -> u64 {
        self.records
    }

    /// Capacity of the encode buffer (does not grow after the first ticks).
    pub fn buffer_capacity(&self) -> usize {
        self.buf.capacity()
    }

    fn append(&mut self, record: &RecordRef<'_>) -> Result<(), SessionError> {
        self.buf.clear();
        rmp_serde::encode::write(&mut self.buf, record).map_err(|e| SessionError::Encode {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
        let len = u32::try_from(self.buf.len())
            .ok()
            .filter(|&l| l as usize <= MAX_PAYLOAD_LEN)
            .ok_or_else(|| SessionError::Encode {
                path: self.path.clone(),
                message: format!("record of {} bytes, over the 16 MiB limit", self.buf.len()),
            })?;
        let seq = self.records;
        let crc = frame_crc(len, seq, &self.buf);
        let io = |source| SessionError::Io {
            path: self.path.clone(),
            source,
        };
        let mut head = [0u8; FRAME_HEADER_LEN];
        head[..4].copy_from_slice(&len.to_le_bytes());
        head[4..12].copy_from_slice(&seq.to_le_bytes());
        head[12..].copy_from_slice(&crc.to_le_bytes());
        self.file.write_all(&head).map_err(io)?;
        self.file.write_all(&self.buf).map_err(io)?;
        self.records += 1;
        if self.last_flush.elapsed().as_secs_f64() >= FLUSH_PERIOD_S {
            self.flush()?;
        }
        Ok(())
    }

    /// Flush buffered records to the kernel.
    pub fn flush(&mut self) -> Result<(), SessionError> {
        self.last_flush = Instant::now();
        self.file.flush().map_err(|source| SessionError::Io {
            path: self.path.clone(),
            source,
        })
    }

    /// Write the end record, flush, fsync and stop the fsync thread. Returns the records
    /// written before the end record.
    pub fn finish(mut self) -> Result<u64, SessionError> {
        let records = self.records;
        self.append(&RecordRef::End { records })?;
        self.flush()?;
        self.file
            .get_ref()
            .sync_all()
            .map_err(|source| SessionError::Io {
                path: self.path.clone(),
                source,
            })?;
        self.stop_thread();
        Ok(records)
    }

    fn stop_thread(&mut self) {
        self.stop_sync.store(true, Ordering::Relaxed);
        if let Some(t) = self.sync_thread.take() {
            if t.join().is_err() {
                tracing::error!("session fsync thread panicked");
            }
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        let _ = self.file.flush();
        self.stop_thread();
    }
}

fn to_io(e: SessionError) -> std::io::Error {
    match e {
        SessionError::Io { source, .. } => source,
        other => std::io::Error::other(other.to_string()),
    }
}

impl TickObserver for Recorder {
    fn on_params(&mut self, tick: u64, params: &RuntimeParams) -> std::io::Result<()> {
        self.append(&RecordRef::Params { tick, params })
            .map_err(to_io)
    }
    fn on_tick(&mut self, input: &TickInput, output: &TickOutput) -> std::io::Result<()> {
        self.append(&RecordRef::Tick { input, output })
            .map_err(to_io)
    }
}

/// What is wrong with the first damaged record.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DamageKind {
    /// The frame's checksum does not match its bytes.
    Checksum,
    /// The frame is intact but its payload is no record.
    Undecodable,
    /// The next intact frame has a later sequence number: records are missing.
    Missing,
    /// A length that cannot be a record's (over the limit, or running into later frames).
    Length,
    /// Bytes after the end record.
    AfterEnd,
}

/// The first damage found in a records file.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecordDamage {
    /// Sequence number of the first record that is damaged or missing.
    pub first_seq: u64,
    /// Byte offset in `records.mpk` where it was expected.
    pub offset: u64,
    pub kind: DamageKind,
    /// Records lost in all (damaged or missing), as far as the sequence numbers tell.
    pub records_lost: u64,
}

impl std::fmt::Display for RecordDamage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let what = match self.kind {
            DamageKind::Checksum => "checksum mismatch",
            DamageKind::Undecodable => "payload does not decode",
            DamageKind::Missing => "missing",
            DamageKind::Length => "bad length",
            DamageKind::AfterEnd => "bytes after the end record",
        };
        write!(
            f,
            "record {} at byte {}: {what} ({} records lost)",
            self.first_seq, self.offset, self.records_lost
        )
    }
}

/// Records read back from a file.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordsRead {
    /// Records in order (intact ones only).
    pub records: Vec<Record>,
    /// Bytes of a torn tail (a record cut short by a crash), skipped.
    pub skipped_tail_bytes: usize,
    /// The first damage, if any (the intact records after it are still in `records`).
    pub damage: Option<RecordDamage>,
    /// How many of `records` come before the first damage (all of them without damage).
    pub before_damage: usize,
    /// Whether the file ends with its end record (the recorder closed it).
    pub finished: bool,
}

impl RecordsRead {
    /// The tick records, in order: each tick's input and output.
    pub fn ticks(&self) -> impl Iterator<Item = (&TickInput, &TickOutput)> {
        self.records.iter().filter_map(|r| match r {
            Record::Tick { input, output } => Some((input.as_ref(), output.as_ref())),
            _ => None,
        })
    }
}

/// Read `records.mpk` of a session folder (see the module notes on damage and torn tails).
pub fn read_records(dir: &Path) -> Result<RecordsRead, SessionError> {
    let path = dir.join(RECORDS_FILE);
    let mut bytes = Vec::new();
    File::open(&path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|source| SessionError::Io {
            path: path.clone(),
            source,
        })?;
    decode_records(&bytes).map_err(|found| SessionError::RecordsVersion {
        path,
        found,
        supported: RECORDS_VERSION,
    })
}

/// One frame as read: where, its sequence number and payload.
struct Frame<'a> {
    seq: u64,
    payload: &'a [u8],
    end: usize,
}

/// Why no frame starts at an offset.
enum FrameError {
    /// The frame runs past the end of the bytes.
    Short,
    /// Bad length field.
    Length,
    /// Complete but its checksum does not match.
    Checksum,
}

/// The little-endian `u32` at `at`, if the bytes reach that far.
fn le_u32(bytes: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(bytes.get(at..at + 4)?.try_into().ok()?))
}

/// The little-endian `u64` at `at`, if the bytes reach that far.
fn le_u64(bytes: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(bytes.get(at..at + 8)?.try_into().ok()?))
}

fn frame_at(bytes: &[u8], at: usize) -> Result<Frame<'_>, FrameError> {
    let (Some(len), Some(seq), Some(crc)) = (
        le_u32(bytes, at),
        le_u64(bytes, at + 4),
        le_u32(bytes, at + 12),
    ) else {
        return Err(FrameError::Short);
    };
    if len as usize > MAX_PAYLOAD_LEN {
        return Err(FrameError::Length);
    }
    let start = at + FRAME_HEADER_LEN;
    let end = start + len as usize;
    let payload = bytes.get(start..end).ok_or(FrameError::Short)?;
    if frame_crc(len, seq, payload) != crc {
        return Err(FrameError::Checksum);
    }
    Ok(Frame { seq, payload, end })
}

/// The next intact frame after `from` whose sequence number is at least `min_seq` (a
/// resynchronisation after damage): its offset.
fn resync(bytes: &[u8], from: usize, min_seq: u64) -> Option<usize> {
    (from..bytes.len().saturating_sub(FRAME_HEADER_LEN - 1)).find(|&at| {
        // Sequence numbers only grow: check the cheap field before the checksum.
        le_u64(bytes, at + 4).is_some_and(|s| s >= min_seq && s - min_seq < 1 << 32)
            && frame_at(bytes, at).is_ok()
    })
}

/// Whether `bytes` start like a format-2 file (length-prefixed records, a header first).
fn legacy_version(bytes: &[u8]) -> Option<u32> {
    let len = le_u32(bytes, 0)? as usize;
    match rmp_serde::from_slice::<Record>(bytes.get(4..4 + len)?) {
        Ok(Record::Header { version, .. }) => Some(version),
        _ => None,
    }
}

/// Decode a records byte stream (see the module notes). `Err(version)` for a file of
/// another format version.
pub fn decode_records(bytes: &[u8]) -> Result<RecordsRead, u32> {
    if frame_at(bytes, 0).is_err() {
        if let Some(v) = legacy_version(bytes) {
            return Err(v);
        }
    }
    let mut read = RecordsRead {
        records: Vec::new(),
        skipped_tail_bytes: 0,
        damage: None,
        before_damage: 0,
        finished: false,
    };
    let mut at = 0usize;
    let mut next_seq = 0u64;
    let damage = |read: &mut RecordsRead, first_seq: u64, offset: usize, kind, lost: u64| match read
        .damage
        .as_mut()
    {
        Some(d) => d.records_lost += lost,
        None => {
            read.before_damage = read.records.len();
            read.damage = Some(RecordDamage {
                first_seq,
                offset: offset as u64,
                kind,
                records_lost: lost,
            })
        }
    };
    while at < bytes.len() {
        if read.finished {
            damage(&mut read, next_seq, at, DamageKind::AfterEnd, 0);
            break;
        }
        let frame = match frame_at(bytes, at) {
            Ok(f) => f,
            Err(e) => match resync(bytes, at + 1, next_seq) {
                Some(good) => {
                    let kind = match e {
                        FrameError::Checksum => DamageKind::Checksum,
                        FrameError::Length | FrameError::Short => DamageKind::Length,
                    };
                    // The lost records are counted from the sequence numbers below.
                    damage(&mut read, next_seq, at, kind, 0);
                    at = good;
                    continue;
                }
                None if matches!(e, FrameError::Short) => {
                    read.skipped_tail_bytes = bytes.len() - at;
                    break;
                }
                None => {
                    let kind = match e {
                        FrameError::Checksum => DamageKind::Checksum,
                        _ => DamageKind::Length,
                    };
                    damage(&mut read, next_seq, at, kind, 1);
                    break;
                }
            },
        };
        if frame.seq != next_seq {
            let lost = frame.seq.saturating_sub(next_seq);
            damage(&mut read, next_seq, at, DamageKind::Missing, lost);
        }
        next_seq = frame.seq + 1;
        match rmp_serde::from_slice::<Record>(frame.payload) {
            Ok(Record::End { .. }) => read.finished = true,
            Ok(r) => read.records.push(r),
            Err(_) => damage(&mut read, frame.seq, at, DamageKind::Undecodable, 1),
        }
        at = frame.end;
    }
    read.before_damage = match read.damage {
        Some(_) => read.before_damage,
        None => read.records.len(),
    };
    Ok(read)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn temp_dir(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("mimic-rec-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// A finished recording: header, parameters, `ticks` ticks, end. Returns its bytes.
    fn recording(tag: &str, ticks: u64) -> Vec<u8> {
        let dir = temp_dir(tag);
        let mut rec = Recorder::create(&dir, Mode::Direct).unwrap();
        rec.on_params(0, &RuntimeParams::default()).unwrap();
        let mut input = TickInput::empty();
        let mut output = TickOutput::empty();
        for t in 0..ticks {
            input.tick = t;
            input.robot.time_s = t as f64 * 0.012;
            output.tick = t;
            rec.on_tick(&input, &output).unwrap();
        }
        rec.finish().unwrap();
        let bytes = std::fs::read(dir.join(RECORDS_FILE)).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        bytes
    }

    /// Byte offsets of the frames of an intact file.
    fn frame_offsets(bytes: &[u8]) -> Vec<usize> {
        let mut at = 0;
        let mut out = Vec::new();
        while at < bytes.len() {
            out.push(at);
            at = frame_at(bytes, at).ok().unwrap().end;
        }
        out
    }

    fn tick_of(r: &Record) -> Option<u64> {
        match r {
            Record::Tick { input, .. } => Some(input.tick),
            _ => None,
        }
    }

    #[test]
    fn records_round_trip_and_torn_tail_is_skipped() {
        let dir = temp_dir("rt");
        let mut rec = Recorder::create(&dir, Mode::Direct).unwrap();
        let params = RuntimeParams::default();
        rec.on_params(0, &params).unwrap();
        let mut input = TickInput::empty();
        let mut output = TickOutput::empty();
        for t in 0..10u64 {
            input.tick = t;
            input.robot.time_s = t as f64 * 0.012;
            input.robot.joints.position_rad[3] = f64::from_bits(0x3ff0_0000_0000_0001 + t);
            output.tick = t;
            output.command.position_rad[5] = -(t as f64) * 1e-17;
            rec.on_tick(&input, &output).unwrap();
        }
        // Growth stops after the first record of each kind.
        let cap = rec.buffer_capacity();
        rec.on_tick(&input, &output).unwrap();
        assert_eq!(rec.buffer_capacity(), cap);
        assert!(
            Recorder::create(&dir, Mode::Direct).is_err(),
            "must not overwrite"
        );
        assert_eq!(rec.finish().unwrap(), 1 + 1 + 11);

        let read = read_records(&dir).unwrap();
        assert_eq!(read.skipped_tail_bytes, 0);
        assert!(read.finished && read.damage.is_none());
        assert_eq!(read.records.len(), 1 + 1 + 11);
        assert_eq!(read.before_damage, read.records.len());
        assert!(matches!(
            read.records[0],
            Record::Header {
                version: RECORDS_VERSION,
                mode: Mode::Direct
            }
        ));
        let Record::Tick {
            input: i3,
            output: o3,
        } = &read.records[5]
        else {
            panic!("not a tick: {:?}", read.records[5]);
        };
        assert_eq!(i3.tick, 3);
        assert_eq!(
            i3.robot.joints.position_rad[3].to_bits(),
            0x3ff0_0000_0000_0001 + 3
        );
        assert_eq!(
            o3.command.position_rad[5].to_bits(),
            (-(3.0f64) * 1e-17).to_bits()
        );
        assert_eq!(i3.mocap_age_s, f64::INFINITY);

        // Cut the file inside its end record, then inside the last tick: a torn tail, not
        // damage; everything before it still reads.
        let bytes = std::fs::read(dir.join(RECORDS_FILE)).unwrap();
        let torn = decode_records(&bytes[..bytes.len() - 3]).unwrap();
        assert_eq!(torn.records.len(), read.records.len());
        assert!(torn.skipped_tail_bytes > 0 && !torn.finished && torn.damage.is_none());
        let last_tick = *frame_offsets(&bytes).iter().rev().nth(1).unwrap();
        let torn = decode_records(&bytes[..last_tick + 40]).unwrap();
        assert_eq!(torn.records.len(), read.records.len() - 1);
        assert_eq!(torn.skipped_tail_bytes, 40);
        assert!(torn.damage.is_none());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_flipped_byte_mid_file_is_damage_that_names_the_record() {
        // Regression: a flipped byte in the middle of records.mpk dropped every record after
        // it and `replay --check` still reported exact.
        let bytes = recording("flip", 40);
        let offsets = frame_offsets(&bytes);
        let (k, at) = (20usize, offsets[20]);
        let mut bad = bytes.clone();
        bad[at + FRAME_HEADER_LEN + 7] ^= 0x40;
        let read = decode_records(&bad).unwrap();
        let d = read.damage.unwrap();
        assert_eq!(
            (d.first_seq, d.offset, d.kind),
            (k as u64, at as u64, DamageKind::Checksum)
        );
        assert_eq!(d.records_lost, 1);
        assert_eq!(read.before_damage, k);
        // The rest is still read, and the file was closed by its recorder.
        assert_eq!(read.records.len(), offsets.len() - 2);
        assert!(read.finished);
    }

    #[test]
    fn a_missing_record_is_named() {
        let bytes = recording("gap", 30);
        let offsets = frame_offsets(&bytes);
        let mut cut = bytes[..offsets[12]].to_vec();
        cut.extend_from_slice(&bytes[offsets[14]..]);
        let read = decode_records(&cut).unwrap();
        let d = read.damage.unwrap();
        assert_eq!(
            (d.first_seq, d.kind, d.records_lost),
            (12, DamageKind::Missing, 2)
        );
        assert_eq!(read.before_damage, 12);
    }

    #[test]
    fn a_damaged_length_field_resynchronises_on_the_next_record() {
        let bytes = recording("len", 30);
        let offsets = frame_offsets(&bytes);
        let mut bad = bytes.clone();
        bad[offsets[5] + 2] = 0x7f; // a length of megabytes, into later frames
        let read = decode_records(&bad).unwrap();
        let d = read.damage.unwrap();
        assert_eq!((d.first_seq, d.kind), (5, DamageKind::Length));
        assert_eq!(d.records_lost, 1);
        assert_eq!(read.records.len(), offsets.len() - 2);
    }

    #[test]
    fn records_of_the_previous_format_are_refused_with_their_version() {
        // Format 2: [u32 length][payload], no sequence number or checksum.
        let mut v2 = Vec::new();
        let header = rmp_serde::to_vec(&RecordRef::Header {
            version: 2,
            mode: Mode::Predict,
        })
        .unwrap();
        v2.extend_from_slice(&(header.len() as u32).to_le_bytes());
        v2.extend_from_slice(&header);
        assert_eq!(decode_records(&v2), Err(2));
        let dir = temp_dir("v2");
        std::fs::write(dir.join(RECORDS_FILE), &v2).unwrap();
        assert!(matches!(
            read_records(&dir),
            Err(SessionError::RecordsVersion {
                found: 2,
                supported: 3,
                ..
            })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// Any change of a recording is seen: damage, a torn tail or a missing end, and
        /// what is read is a subsequence of the original records, in order. Never a panic.
        #[test]
        fn every_mutation_is_detected(
            kind in 0u8..4,
            pos in any::<prop::sample::Index>(),
            len in 1usize..200,
            byte in any::<u8>(),
        ) {
            static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
            let bytes = BYTES.get_or_init(|| recording("prop", 12));
            let original = decode_records(bytes).unwrap();
            let at = pos.index(bytes.len());
            let mut m = bytes.clone();
            match kind {
                0 => m[at] ^= byte | 1,
                1 => m.truncate(at),
                2 => { m.drain(at..(at + len).min(bytes.len())); }
                _ => { m.splice(at..at, std::iter::repeat_n(byte, len)); }
            }
            let Ok(read) = decode_records(&m) else {
                // Only a surviving format-2 header could make it look like another version.
                return Err(TestCaseError::fail("read as another version"));
            };
            prop_assert!(
                read.damage.is_some() || read.skipped_tail_bytes > 0 || !read.finished,
                "undetected change: {read:?}"
            );
            let ticks: Vec<u64> = read.records.iter().filter_map(tick_of).collect();
            let all: Vec<u64> = original.records.iter().filter_map(tick_of).collect();
            prop_assert!(ticks.windows(2).all(|w| w[0] < w[1]));
            prop_assert!(ticks.iter().all(|t| all.contains(t)));
            prop_assert!(read.before_damage <= read.records.len());
        }
    }
}
