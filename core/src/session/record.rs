//! Crash-safe session recording: an append-only file of length-prefixed MessagePack records.
//!
//! File `records.mpk`: a sequence of `[u32 little-endian payload length][payload]`, each
//! payload one [`Record`] encoded with `rmp_serde` (structs as arrays). Writing:
//! * each record is encoded into a reused buffer (capacity reserved up front) and appended
//!   to a 1 MiB `BufWriter`; every second (and at the end) the writer is flushed to the
//!   kernel, so a killed process (SIGKILL) loses at most the last second;
//! * a background thread `fsync`s (`sync_data`) a clone of the file handle every second
//!   (power loss), so the tick never waits for the disk.
//!
//! Reading ([`read_records`]) stops at the first record that is cut short or does not decode
//! (a torn tail after a crash) and reports how many bytes it skipped.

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
/// Records format version.
pub const RECORDS_VERSION: u32 = 2;
/// Flush (to the kernel) and fsync period (s).
pub const FLUSH_PERIOD_S: f64 = 1.0;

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
}

/// Borrowed form of [`Record`] (same encoding), to write without cloning.
#[derive(Serialize)]
enum RecordRef<'a> {
    #[allow(dead_code)]
    Header { version: u32, mode: Mode },
    Params {
        tick: u64,
        params: &'a RuntimeParams,
    },
    Tick {
        input: &'a TickInput,
        output: &'a TickOutput,
    },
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
        let stop2 = Arc::clone(&stop_sync);
        let sync_thread = std::thread::Builder::new()
            .name("session-fsync".into())
            .spawn(move || {
                let step = Duration::from_millis(50);
                let mut since = Duration::ZERO;
                while !stop2.load(Ordering::Relaxed) {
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
        let len = u32::try_from(self.buf.len()).map_err(|_| SessionError::Encode {
            path: self.path.clone(),
            message: "record larger than 4 GiB".to_owned(),
        })?;
        let io = |source| SessionError::Io {
            path: self.path.clone(),
            source,
        };
        self.file.write_all(&len.to_le_bytes()).map_err(io)?;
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

    /// Flush, fsync and stop the fsync thread.
    pub fn finish(mut self) -> Result<u64, SessionError> {
        self.flush()?;
        self.file
            .get_ref()
            .sync_all()
            .map_err(|source| SessionError::Io {
                path: self.path.clone(),
                source,
            })?;
        self.stop_thread();
        Ok(self.records)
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

/// Records read back from a file.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordsRead {
    /// Records in order.
    pub records: Vec<Record>,
    /// Bytes after the last good record (a torn tail), skipped.
    pub skipped_tail_bytes: usize,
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

/// Read `records.mpk` of a session folder, skipping a torn tail.
pub fn read_records(dir: &Path) -> Result<RecordsRead, SessionError> {
    let path = dir.join(RECORDS_FILE);
    let mut bytes = Vec::new();
    File::open(&path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|source| SessionError::Io {
            path: path.clone(),
            source,
        })?;
    Ok(decode_records(&bytes))
}

/// Decode a records byte stream, stopping at the first cut or undecodable record.
pub fn decode_records(bytes: &[u8]) -> RecordsRead {
    let mut records = Vec::new();
    let mut at = 0usize;
    while let Some(len_bytes) = bytes.get(at..at + 4) {
        let mut len = [0u8; 4];
        len.copy_from_slice(len_bytes);
        let len = u32::from_le_bytes(len) as usize;
        let Some(payload) = bytes.get(at + 4..at + 4 + len) else {
            break;
        };
        match rmp_serde::from_slice::<Record>(payload) {
            Ok(r) => records.push(r),
            Err(_) => break,
        }
        at += 4 + len;
    }
    RecordsRead {
        records,
        skipped_tail_bytes: bytes.len() - at,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_round_trip_and_torn_tail_is_skipped() {
        let dir = std::env::temp_dir().join(format!("mimic-rec-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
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
        rec.finish().unwrap();

        let read = read_records(&dir).unwrap();
        assert_eq!(read.skipped_tail_bytes, 0);
        assert_eq!(read.records.len(), 1 + 1 + 11);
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

        // Cut the file inside the last record: everything before it still reads.
        let bytes = std::fs::read(dir.join(RECORDS_FILE)).unwrap();
        let torn = decode_records(&bytes[..bytes.len() - 7]);
        assert_eq!(torn.records.len(), read.records.len() - 1);
        assert!(torn.skipped_tail_bytes > 0);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
