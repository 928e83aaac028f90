//! # Sessions: recorded runs that replay bit for bit
//!
//! A session is a folder `sessions/<name>/` holding
//! * `session.toml` ([`SessionFile`]): `name`, `robot` (the robot model, `nao-v50`), and
//!   optionally `clip` (a motion file, relative to the folder, for a file source), `source`
//!   (what the run read: a file, `mvn://…` or another session), `backend` (`sim`, `mock`,
//!   `lola:PATH`), `mode`, `mapping`, `model` (one primitive model file) and `models` (more
//!   of them: together the primitive database of the predict and reproduce modes, in this
//!   order; relative paths are relative to the folder) and `[params]` (a [`RuntimeParams`]
//!   layer applied after the robot's parameter file);
//! * `records.mpk` (see [`record`]): the header, every parameter snapshot with the tick it
//!   applies from, and every tick's whole input (robot state and mocap frame with their
//!   timestamps, the frame's age) and output (command, stance, safety status), appended and
//!   flushed every second so a killed recording keeps everything up to the last second.
//!
//! A recording never touches an existing folder: [`create_session_dir`] refuses one that
//! exists. [`replay::replay`] re-runs the pipeline on the recorded inputs.
//!
//! [`run`] is the `mimic run` entry point: source (file, live MVN stream, or a session's
//! recorded mocap frames) × robot backend (simulator, LoLA socket, in-process mock LoLA
//! server) × optional recording. [`simulate_to_rerun`] is `mimic simulate --rrd/--rerun`.

pub mod record;
pub mod replay;
pub mod rerun_log;

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::mocap::load::load_clip;
use crate::mocap::mvn_stream::{is_mvn_url, ReceiverConfig, ReceiverThread};
use crate::mocap::skeleton::{ClipMeta, HumanClip, LengthUnit};
use crate::primitives::PrimitiveDatabase;
use crate::robot::lola::{LolaBackend, LolaConfig};
use crate::robot::mock::{MockConfig, MockLolaServer};
use crate::robot::RobotInterface;
use crate::runtime::{
    run_loop, BothObservers, ClipSource, InputSource, LoopOptions, Mode, MvnSource, NoObserver,
    ParamsReceiver, Pipeline, RunReport, RuntimeError, RuntimeParams, TickObserver,
};
use record::{read_records, Record, Recorder};
use rerun_log::{RerunLogger, RerunSink};

/// Name of the session description file.
pub const SESSION_FILE: &str = "session.toml";

/// Errors of sessions.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// File system error.
    #[error("{}: {source}", path.display())]
    Io {
        /// The path.
        path: PathBuf,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The session folder exists already (recordings never overwrite).
    #[error("session folder {} exists already; recordings never overwrite", path.display())]
    Exists {
        /// The folder.
        path: PathBuf,
    },
    /// `session.toml` is invalid.
    #[error("{}: {message}", path.display())]
    BadSessionFile {
        /// The file.
        path: PathBuf,
        /// Parser message.
        message: String,
    },
    /// A record could not be encoded.
    #[error("cannot encode a record for {}: {message}", path.display())]
    Encode {
        /// The records file.
        path: PathBuf,
        /// Encoder message.
        message: String,
    },
    /// The records are not a valid session.
    #[error("{}: bad records: {reason}", path.display())]
    BadRecords {
        /// The folder.
        path: PathBuf,
        /// What is wrong.
        reason: &'static str,
    },
    /// A robot model this build does not know.
    #[error("unknown robot model {robot:?} (known: nao-v50)")]
    UnknownRobot {
        /// The name.
        robot: String,
    },
    /// A bad `--robot` backend.
    #[error("bad robot backend {backend:?}: expected sim, mock, lola or lola:PATH")]
    BadBackend {
        /// The text.
        backend: String,
    },
    /// The input source failed.
    #[error("input source {source_name}: {message}")]
    Source {
        /// The source.
        source_name: String,
        /// What failed.
        message: String,
    },
    /// A primitive model could not be loaded.
    #[error("primitive model: {message}")]
    Model {
        /// Loader message (with the file).
        message: String,
    },
    /// The rerun logger failed.
    #[error(transparent)]
    Rerun(#[from] rerun_log::RerunLogError),
    #[error(transparent)]
    Simulate(#[from] crate::runtime::simulate::SimulateError),
    /// The runtime failed.
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
}

/// `session.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionFile {
    /// Session name.
    pub name: String,
    /// Robot model (`nao-v50`).
    pub robot: String,
    /// Motion file for a file source, relative to the session folder.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clip: Option<String>,
    /// What the recorded run read (file path, `mvn://…`, session folder).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// Robot backend of the recorded run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backend: Option<String>,
    /// Mode (`direct`, `predict`, `reproduce`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<Mode>,
    /// Mapping file (default: the shipped one for the robot).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mapping: Option<String>,
    /// Primitive model file (the first of the database).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// Further primitive model files.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub models: Vec<String>,
    /// Parameter layer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub params: Option<toml::Table>,
}

impl SessionFile {
    /// Read `dir/session.toml`.
    pub fn load(dir: &Path) -> Result<Self, SessionError> {
        let path = dir.join(SESSION_FILE);
        let text = std::fs::read_to_string(&path).map_err(|source| SessionError::Io {
            path: path.clone(),
            source,
        })?;
        toml::from_str(&text).map_err(|e| SessionError::BadSessionFile {
            path,
            message: e.to_string(),
        })
    }

    /// Parameters: defaults, then the session's `[params]` layer.
    pub fn params(&self, dir: &Path) -> Result<RuntimeParams, SessionError> {
        let p = RuntimeParams::default();
        Ok(match &self.params {
            Some(t) => p
                .with_table(t.clone(), &dir.join(SESSION_FILE))
                .map_err(RuntimeError::from)?,
            None => p,
        })
    }
}

impl SessionFile {
    /// The primitive model files (`model`, then `models`), resolved against `dir`.
    pub fn model_paths(&self, dir: &Path) -> Vec<PathBuf> {
        self.model
            .iter()
            .chain(&self.models)
            .map(|m| dir.join(m))
            .collect()
    }
}

/// Load a primitive database from model files (`None` for no files).
pub fn load_primitives(paths: &[PathBuf]) -> Result<Option<PrimitiveDatabase>, SessionError> {
    if paths.is_empty() {
        return Ok(None);
    }
    PrimitiveDatabase::load(paths)
        .map(Some)
        .map_err(|e| SessionError::Model {
            message: e.to_string(),
        })
}

/// Check a robot model name.
pub fn check_robot_model(robot: &str) -> Result<(), SessionError> {
    match robot {
        "nao-v50" | "nao" => Ok(()),
        _ => Err(SessionError::UnknownRobot {
            robot: robot.to_owned(),
        }),
    }
}

/// Create a new session folder with its `session.toml`; refuses an existing folder.
pub fn create_session_dir(dir: &Path, file: &SessionFile) -> Result<(), SessionError> {
    if dir.exists() {
        return Err(SessionError::Exists {
            path: dir.to_path_buf(),
        });
    }
    if let Some(parent) = dir.parent() {
        if !parent.as_os_str().is_empty() {
            std::fs::create_dir_all(parent).map_err(|source| SessionError::Io {
                path: parent.to_path_buf(),
                source,
            })?;
        }
    }
    // create_dir (not _all) fails if another process created it meanwhile.
    std::fs::create_dir(dir).map_err(|source| match source.kind() {
        std::io::ErrorKind::AlreadyExists => SessionError::Exists {
            path: dir.to_path_buf(),
        },
        _ => SessionError::Io {
            path: dir.to_path_buf(),
            source,
        },
    })?;
    let text = toml::to_string(file).map_err(|e| SessionError::BadSessionFile {
        path: dir.join(SESSION_FILE),
        message: e.to_string(),
    })?;
    let path = dir.join(SESSION_FILE);
    std::fs::write(&path, text).map_err(|source| SessionError::Io { path, source })
}

/// Whether `path` is a session folder.
pub fn is_session_dir(path: &Path) -> bool {
    path.join(SESSION_FILE).is_file()
}

/// The mocap input of a session: its recorded frames (as consumed by the ticks) if it has
/// records, else its `clip`.
pub fn session_clip(dir: &Path) -> Result<HumanClip, SessionError> {
    let file = SessionFile::load(dir)?;
    if dir.join(record::RECORDS_FILE).is_file() {
        let read = read_records(dir)?;
        let frames: Vec<_> = read
            .records
            .into_iter()
            .filter_map(|r| match r {
                Record::Tick { input, .. } if input.mocap_new => Some(input.mocap.clone()),
                _ => None,
            })
            .collect();
        let span = match (frames.first(), frames.last()) {
            (Some(a), Some(b)) if frames.len() > 1 => b.t_s - a.t_s,
            _ => 0.0,
        };
        let rate_hz = if span > 0.0 {
            (frames.len() - 1) as f64 / span
        } else {
            100.0
        };
        return Ok(HumanClip {
            meta: ClipMeta {
                format: "session".to_owned(),
                source: dir.display().to_string(),
                unit: LengthUnit::Metres,
                converted_from_y_up: false,
                ground_offset_m: 0.0,
                dropped_calibration_frames: 0,
                skeleton: String::new(),
            },
            rate_hz,
            frames,
            contacts: None,
        });
    }
    let clip = file.clip.ok_or_else(|| SessionError::Source {
        source_name: dir.display().to_string(),
        message: "session has neither records nor a clip".to_owned(),
    })?;
    let path = dir.join(clip);
    load_clip(&path).map_err(|e| SessionError::Source {
        source_name: path.display().to_string(),
        message: e.to_string(),
    })
}

/// Options of `mimic run`.
#[derive(Clone, Debug, Default)]
pub struct RunConfig {
    /// `mvn://HOST:PORT`, a motion file, or a session folder.
    pub source: String,
    /// `sim`, `mock`, `lola` or `lola:PATH`.
    pub backend: String,
    /// Mode.
    pub mode: Mode,
    /// Record into this new session folder.
    pub record: Option<PathBuf>,
    /// Stop after this much robot time (s); file sources also stop at their end.
    pub duration_s: Option<f64>,
    /// Parameter files applied in order over the defaults (robot file, session file).
    pub params_files: Vec<PathBuf>,
    /// Primitive model files (the database of the predict and reproduce modes); empty: the
    /// source session's models, if the source is a session.
    pub models: Vec<PathBuf>,
    /// Write a rerun recording to this `.rrd` file.
    pub rrd: Option<PathBuf>,
    /// Stream to a rerun viewer at this address (`HOST:PORT` or a `rerun+http://` URL).
    pub rerun_addr: Option<String>,
}

/// Summary of `mimic run`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// Loop report.
    pub report: RunReport,
    /// Session folder written.
    pub recorded: Option<PathBuf>,
    /// Records written.
    pub records: u64,
}

enum Source {
    Clip(ClipSource),
    Mvn(Box<MvnSource>, ReceiverThread),
}

fn open_source(source: &str) -> Result<Source, SessionError> {
    let err = |message: String| SessionError::Source {
        source_name: source.to_owned(),
        message,
    };
    if is_mvn_url(source) {
        let config = ReceiverConfig::from_url(source).map_err(|e| err(e.to_string()))?;
        let thread = ReceiverThread::spawn(&config).map_err(|e| err(e.to_string()))?;
        let src = Box::new(MvnSource::new(std::sync::Arc::clone(thread.mailbox())));
        return Ok(Source::Mvn(src, thread));
    }
    let path = Path::new(source);
    let clip = if is_session_dir(path) {
        session_clip(path)?
    } else {
        load_clip(path).map_err(|e| err(e.to_string()))?
    };
    Ok(Source::Clip(ClipSource::new(clip)))
}

/// `mimic run` (see the module docs). `stop` ends the run from another thread; `params_rx`
/// delivers live parameter snapshots.
pub fn run(
    config: &RunConfig,
    stop: Option<Arc<AtomicBool>>,
    params_rx: Option<&ParamsReceiver>,
) -> Result<RunSummary, SessionError> {
    let files: Vec<&Path> = config.params_files.iter().map(PathBuf::as_path).collect();
    let params =
        RuntimeParams::load_for_backend(&config.backend, &files).map_err(RuntimeError::from)?;
    let model_paths: Vec<PathBuf> = if config.models.is_empty() {
        let src = Path::new(&config.source);
        if is_session_dir(src) {
            SessionFile::load(src)?.model_paths(src)
        } else {
            Vec::new()
        }
    } else {
        config.models.clone()
    };
    let primitives = load_primitives(&model_paths)?;
    let mut pipeline = Pipeline::nao_v50_with(params, config.mode, primitives)?;
    let mut source = open_source(&config.source)?;
    let live = matches!(source, Source::Mvn(..));

    let mut mock: Option<MockLolaServer> = None;
    let mut robot: Box<dyn RobotInterface> = match config.backend.as_str() {
        "sim" => Box::new(
            crate::sim::SimulatedNao::nao_v50(crate::sim::SimConfig::default()).map_err(|e| {
                RuntimeError::Setup {
                    what: "simulated NAO",
                    message: e.to_string(),
                }
            })?,
        ),
        "mock" => {
            let path = mock_socket_path();
            let mut mc = MockConfig::new(&path);
            mc.initial_position_rad = *pipeline.stand_pose_rad();
            let server = MockLolaServer::start(mc).map_err(RuntimeError::from)?;
            mock = Some(server);
            Box::new(
                LolaBackend::connect(LolaConfig::with_socket_path(&path))
                    .map_err(RuntimeError::from)?,
            )
        }
        "lola" => {
            Box::new(LolaBackend::connect(LolaConfig::default()).map_err(RuntimeError::from)?)
        }
        other => match other.strip_prefix("lola:") {
            Some(path) if !path.is_empty() => Box::new(
                LolaBackend::connect(LolaConfig::with_socket_path(path))
                    .map_err(RuntimeError::from)?,
            ),
            _ => {
                return Err(SessionError::BadBackend {
                    backend: other.to_owned(),
                })
            }
        },
    };

    let absolute_paths: Vec<String> = model_paths
        .iter()
        .map(|p| {
            std::path::absolute(p)
                .unwrap_or_else(|_| p.clone())
                .display()
                .to_string()
        })
        .collect();
    let mut recorder = match &config.record {
        Some(dir) => {
            let clip = if is_mvn_url(&config.source) || is_session_dir(Path::new(&config.source)) {
                None
            } else {
                std::path::absolute(&config.source)
                    .ok()
                    .map(|p| p.display().to_string())
            };
            let file = SessionFile {
                name: dir
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                robot: "nao-v50".to_owned(),
                clip,
                source: Some(config.source.clone()),
                backend: Some(config.backend.clone()),
                mode: Some(config.mode),
                mapping: None,
                model: absolute_paths.first().cloned(),
                models: absolute_paths
                    .get(1..)
                    .map(<[String]>::to_vec)
                    .unwrap_or_default(),
                params: None,
            };
            create_session_dir(dir, &file)?;
            Some(Recorder::create(dir, config.mode)?)
        }
        None => None,
    };
    let options = LoopOptions {
        duration_s: config.duration_s,
        // A reproduction needs the source for its first frame only: with a duration it runs
        // on after a file source's end.
        stop_at_source_end: !(live
            || (pipeline.mode() == Mode::Reproduce && config.duration_s.is_some())),
        pace_to_wall_clock: live && config.backend == "sim",
        stop,
    };
    let src: &mut dyn InputSource = match &mut source {
        Source::Clip(c) => c,
        Source::Mvn(m, _) => m.as_mut(),
    };
    let mut rerun = match (&config.rrd, &config.rerun_addr) {
        (None, None) => None,
        (rrd, addr) => Some(RerunLogger::new(
            &RerunSink::from_options(rrd.as_deref(), addr.as_deref()),
            "mimic-run",
        )?),
    };
    if let (Some(r), Some(db)) = (rerun.as_mut(), pipeline.primitives()) {
        r.set_primitive_names(db.primitives().iter().map(|p| p.name().to_owned()));
    }
    let mut none = NoObserver;
    let mut none2 = NoObserver;
    let mut both;
    let observer: &mut dyn TickObserver = match (recorder.as_mut(), rerun.as_mut()) {
        (Some(r), None) => r,
        (None, Some(l)) => l,
        (Some(r), Some(l)) => {
            both = BothObservers {
                first: r,
                second: l,
            };
            &mut both
        }
        (None, None) => {
            both = BothObservers {
                first: &mut none,
                second: &mut none2,
            };
            &mut both
        }
    };
    let result = run_loop(
        &mut pipeline,
        robot.as_mut(),
        src,
        params_rx,
        observer,
        &options,
    );
    let records = match recorder {
        Some(r) => r.finish()?,
        None => 0,
    };
    if let Some(r) = rerun {
        r.finish()?;
    }
    drop(robot);
    if let Some(server) = mock {
        let _ = server.stop();
    }
    if let Source::Mvn(_, thread) = source {
        let _ = thread.stop();
    }
    Ok(RunSummary {
        report: result?,
        recorded: config.record.clone(),
        records,
    })
}

/// A fresh socket path for the in-process mock LoLA server: process id and a per-process
/// counter, so concurrent runs in one process (tests, the workbench) never share a socket.
fn mock_socket_path() -> PathBuf {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    std::env::temp_dir().join(format!("mimic-mock-{}-{n}.sock", std::process::id()))
}

/// `mimic simulate --rrd FILE / --rerun ADDR`: the balanced imitation on the simulated NAO
/// ([`crate::runtime::simulate::simulate_observed`]) with every tick logged to rerun: the
/// human frame, the commanded and measured robot (drawn at the simulator's true torso pose),
/// desired and measured CoM and ZMP, the support polygon of the feet that carry load, the
/// observed human stance and the predicted DS→SS changes handed to the planner.
pub fn simulate_to_rerun(
    model: &crate::kinematics::RobotModel,
    clip: &HumanClip,
    options: &crate::runtime::simulate::SimulateOptions,
    predictor: Option<&mut crate::primitives::Predictor>,
    sink: &RerunSink,
) -> Result<crate::runtime::simulate::SimulateReport, SessionError> {
    use crate::balance::support::SupportPolygon;
    use crate::primitives::PredictedChange;
    use crate::runtime::simulate::{simulate_observed, SimTick};
    let mut logger = RerunLogger::with_model(sink, "mimic-simulate", model.clone())?;
    if let Some(p) = predictor.as_ref() {
        logger.set_primitive_names(
            p.database()
                .primitives()
                .iter()
                .map(|m| m.name().to_owned()),
        );
    }
    let torso = model.frame_id("torso").ok();
    let sole = options.control.balance.sole;
    let mut predicted: Vec<PredictedChange> = Vec::with_capacity(16);
    let mut observe = |t: &SimTick<'_>| -> Result<(), String> {
        let tel = t.telemetry;
        predicted.clear();
        let mut from = tel.human_stance;
        for c in t.predicted.iter().take(predicted.capacity()) {
            predicted.push(PredictedChange {
                t_s: c.t_s,
                ahead_s: c.t_s - t.t_s,
                from,
                to: c.stance,
            });
            from = c.stance;
        }
        let polygon = tel.measured_stance.and_then(|st| {
            let [l, r] = &tel.world_from_foot;
            SupportPolygon::of_stance(st, &sole, l, r).ok()
        });
        let log = rerun_log::TickLog {
            tick: t.tick,
            time_s: t.t_s,
            human: Some(t.frame),
            joints_commanded_rad: Some(&t.command.position_rad),
            joints_measured_rad: Some(&t.robot.joints.position_rad),
            world_from_torso: torso.and_then(|f| t.sim.world().world_from_frame(f)),
            fsr: Some(&t.robot.fsr),
            com_desired_in_world: Some(tel.com_desired_in_world),
            com_measured_in_world: Some(tel.com_measured_in_world),
            zmp_desired_in_world: Some(tel.zmp_desired_in_world),
            zmp_measured_in_world: tel.zmp_measured_in_world,
            support_polygon_in_world: polygon.as_ref().map(SupportPolygon::vertices),
            stance_observed: Some(tel.human_stance),
            predicted_changes: &predicted,
            ..rerun_log::TickLog::default()
        };
        logger.log_tick(&log).map_err(|e| e.to_string())
    };
    let report = simulate_observed(model, clip, options, predictor, Some(&mut observe))?;
    logger.finish()?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mock_socket_paths_are_unique_within_a_process() {
        // Regression: two `--robot mock` runs in one process (the parallel tests of
        // runtime_modes) shared `mimic-mock-PID.sock`, and the second failed with AddrInUse.
        let a = mock_socket_path();
        let b = mock_socket_path();
        assert_ne!(a, b);
        assert!(a
            .to_string_lossy()
            .contains(&format!("mimic-mock-{}-", std::process::id())));
    }
}
