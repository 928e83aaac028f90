//! Deterministic replay: re-run the pipeline on a session's recorded inputs.
//!
//! The pipeline is rebuilt from `session.toml` (robot) and the recorded header (mode) and
//! parameter snapshots (not from the parameter files, which may have changed since), then
//! fed each recorded [`TickInput`] in order, with each recorded parameter snapshot applied
//! before its tick. With `check`, every output command is compared with the recorded one
//! bit for bit (`f64::to_bits` of every position and stiffness, every LED value, the sonar
//! flags). [`replay_observed`] also hands every replayed tick to a [`TickObserver`] (the
//! rerun logger of `mimic replay --rrd`).

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::record::{read_records, Record, RecordDamage, RECORDS_VERSION};
#[cfg(feature = "rerun")]
use super::rerun_log::{RerunLogger, RerunSink};
use super::{load_primitives, SessionError, SessionFile};
use crate::robot::RobotCommand;
use crate::runtime::{Mode, NoObserver, Pipeline, RuntimeParams, TickObserver, TickOutput};

/// First difference found by a check.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Mismatch {
    /// Tick index.
    pub tick: u64,
    /// Field (`position_rad[3]`, `stiffness[0]`, `leds`, `sonar_enabled`).
    pub field: String,
    /// Recorded value.
    pub recorded: f64,
    /// Replayed value.
    pub replayed: f64,
}

/// What a replay did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplayReport {
    /// Ticks replayed.
    pub ticks: u64,
    /// Ticks whose command differed (only with `check`).
    pub mismatched_ticks: u64,
    /// The first difference.
    pub first_mismatch: Option<Mismatch>,
    /// Parameter snapshots applied.
    pub params_changes: u64,
    /// Bytes of a torn tail skipped when reading (a crash while recording; the records
    /// before it replay).
    pub skipped_tail_bytes: usize,
    /// The first damaged or missing record: the replay stopped before it.
    pub damage: Option<RecordDamage>,
    /// Whether the recording was closed by its recorder (no crash).
    pub finished: bool,
    /// Whether the check ran.
    pub checked: bool,
}

impl ReplayReport {
    /// Whether a check ran, no record was damaged or missing and every command matched.
    pub fn is_exact(&self) -> bool {
        self.checked && self.damage.is_none() && self.mismatched_ticks == 0 && self.ticks > 0
    }
}

fn bits_eq(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits()
}

/// First field where two commands differ in bits.
pub fn command_difference(
    recorded: &RobotCommand,
    replayed: &RobotCommand,
) -> Option<(String, f64, f64)> {
    for (j, (a, b)) in recorded
        .position_rad
        .iter()
        .zip(&replayed.position_rad)
        .enumerate()
    {
        if !bits_eq(*a, *b) {
            return Some((format!("position_rad[{j}]"), *a, *b));
        }
    }
    for (j, (a, b)) in recorded
        .stiffness
        .iter()
        .zip(&replayed.stiffness)
        .enumerate()
    {
        if !bits_eq(*a, *b) {
            return Some((format!("stiffness[{j}]"), *a, *b));
        }
    }
    let (l, r) = (&recorded.leds, &replayed.leds);
    let groups: [(&str, &[f64], &[f64]); 8] = [
        ("leds.chest_rgb", &l.chest_rgb, &r.chest_rgb),
        ("leds.left_ear", &l.left_ear, &r.left_ear),
        ("leds.right_ear", &l.right_ear, &r.right_ear),
        ("leds.left_eye", &l.left_eye, &r.left_eye),
        ("leds.right_eye", &l.right_eye, &r.right_eye),
        ("leds.left_foot_rgb", &l.left_foot_rgb, &r.left_foot_rgb),
        ("leds.right_foot_rgb", &l.right_foot_rgb, &r.right_foot_rgb),
        ("leds.skull", &l.skull, &r.skull),
    ];
    for (name, a, b) in groups {
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            if !bits_eq(*x, *y) {
                return Some((format!("{name}[{i}]"), *x, *y));
            }
        }
    }
    if recorded.sonar_enabled != replayed.sonar_enabled {
        return Some(("sonar_enabled".to_owned(), 0.0, 0.0));
    }
    None
}

/// Replay the session in `dir`; with `check`, compare every command bit for bit.
pub fn replay(dir: &Path, check: bool) -> Result<ReplayReport, SessionError> {
    replay_observed(dir, check, &mut NoObserver)
}

#[cfg(feature = "rerun")]
/// [`replay`] into rerun: every replayed tick is logged to the `.rrd` file `rrd` and/or the
/// viewer at `viewer` (the `mimic replay --rrd/--rerun` path and the workbench's export), with
/// the session's primitive names on the HMM log. Blocks until the recording is flushed.
pub fn replay_to_rerun(
    dir: &Path,
    check: bool,
    rrd: Option<&Path>,
    viewer: Option<&str>,
) -> Result<ReplayReport, SessionError> {
    let sink = RerunSink::from_options(rrd, viewer);
    let mut logger = RerunLogger::new(&sink, "mimic-replay")?;
    let file = SessionFile::load(dir)?;
    if let Some(db) = load_primitives(&file.model_paths(dir))? {
        logger.set_primitive_names(db.primitives().iter().map(|p| p.name().to_owned()));
    }
    let report = replay_observed(dir, check, &mut logger)?;
    logger.finish()?;
    Ok(report)
}

/// [`replay`], handing every parameter snapshot, replayed tick and safety event to
/// `observer`.
pub fn replay_observed(
    dir: &Path,
    check: bool,
    observer: &mut dyn TickObserver,
) -> Result<ReplayReport, SessionError> {
    let file = SessionFile::load(dir)?;
    if !dir.join(super::record::RECORDS_FILE).is_file() {
        return Err(SessionError::NotRecorded {
            path: dir.to_path_buf(),
        });
    }
    let read = read_records(dir)?;
    let mut records = read.records.into_iter().take(read.before_damage);
    let io = |source| SessionError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mode = match records.next() {
        Some(Record::Header { version, mode }) if version == RECORDS_VERSION => mode,
        Some(Record::Header { .. }) => {
            return Err(SessionError::BadRecords {
                path: dir.to_path_buf(),
                reason: "records of another format version",
            })
        }
        _ => {
            return Err(SessionError::BadRecords {
                path: dir.to_path_buf(),
                reason: "first record is not a header",
            })
        }
    };
    let mut pipeline: Option<Pipeline> = None;
    let mut output = TickOutput::empty();
    let mut event_seq = 0u64;
    let mut report = ReplayReport {
        ticks: 0,
        mismatched_ticks: 0,
        first_mismatch: None,
        params_changes: 0,
        skipped_tail_bytes: read.skipped_tail_bytes,
        damage: read.damage,
        finished: read.finished,
        checked: check,
    };
    for record in records {
        match record {
            Record::Header { .. } => {
                return Err(SessionError::BadRecords {
                    path: dir.to_path_buf(),
                    reason: "second header",
                })
            }
            // The reader keeps the end record out of the list (it sets `finished`).
            Record::End { .. } => break,
            Record::Params { tick, params } => {
                let params = *params;
                match pipeline.as_mut() {
                    Some(p) => {
                        p.set_params(params)?;
                        report.params_changes += 1;
                    }
                    None => {
                        let p = build_pipeline(&file, dir, params, mode)?;
                        event_seq = p.safety().log().next_seq();
                        pipeline = Some(p);
                    }
                }
                observer.on_params(tick, &params).map_err(io)?;
            }
            Record::Tick {
                input,
                output: recorded,
            } => {
                let p = match pipeline.as_mut() {
                    Some(p) => p,
                    None => {
                        return Err(SessionError::BadRecords {
                            path: dir.to_path_buf(),
                            reason: "tick before the first parameter snapshot",
                        })
                    }
                };
                p.tick(&input, &mut output);
                report.ticks += 1;
                observer.on_tick(&input, &output).map_err(io)?;
                for event in p.safety().log().since(event_seq) {
                    observer.on_safety_event(event).map_err(io)?;
                }
                event_seq = p.safety().log().next_seq();
                if check {
                    if let Some((field, a, b)) =
                        command_difference(&recorded.command, &output.command)
                    {
                        report.mismatched_ticks += 1;
                        if report.first_mismatch.is_none() {
                            report.first_mismatch = Some(Mismatch {
                                tick: input.tick,
                                field,
                                recorded: a,
                                replayed: b,
                            });
                        }
                    }
                }
            }
        }
    }
    Ok(report)
}

fn build_pipeline(
    file: &SessionFile,
    dir: &Path,
    params: RuntimeParams,
    mode: Mode,
) -> Result<Pipeline, SessionError> {
    super::check_robot_model(&file.robot)?;
    let primitives = load_primitives(&file.model_paths(dir))?;
    Ok(Pipeline::nao_v50_with(params, mode, primitives)?)
}
