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

pub mod pack;
pub mod record;
pub mod replay;
#[cfg(feature = "rerun")]
pub mod rerun_log;

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::mocap::load::load_clip;
use crate::mocap::mvn_stream::{is_mvn_url, ReceiverConfig, ReceiverThread};
use crate::mocap::skeleton::{ClipMeta, HumanClip, LengthUnit};
use crate::primitives::PrimitiveDatabase;
#[cfg(feature = "sim")]
use crate::robot::RobotInterface;
#[cfg(feature = "sim")]
use crate::runtime::simulate::SimFigures;
use crate::runtime::{
    run_loop, Backend, ClipSource, InputSource, LoopOptions, Mode, MvnSource, ObserverList,
    ParamsReceiver, Pipeline, RunReport, RuntimeError, RuntimeParams, TickObserver,
};
use record::{read_records, Record, Recorder};
#[cfg(feature = "rerun")]
use rerun_log::{RerunLogger, RerunSink};

/// Name of the session description file.
pub const SESSION_FILE: &str = "session.toml";
/// Name of the parameter file the workbench saves into a session folder (a
/// [`RuntimeParams`] layer applied after `session.toml`'s `[params]`).
pub const SESSION_PARAMS_FILE: &str = "params.toml";
/// Format of `session.toml` this build writes and the newest it reads.
pub const SESSION_FORMAT: u32 = 1;

fn first_format() -> u32 {
    1
}

/// Errors of sessions.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The remote channel could not be set up.
    #[error(transparent)]
    Remote(Box<crate::runtime::remote::RemoteError>),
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
    /// A session folder without records (a clip-only session such as `sessions/demo`).
    #[error(
        "{} is a clip-only session (its session.toml names what to play, but it has no \
         records.mpk): there is nothing to replay. Record a run of it first, e.g. `mimic run \
         --source {} --robot sim --record NEW_FOLDER --duration-s 10`, then replay NEW_FOLDER",
        path.display(),
        path.display()
    )]
    NotRecorded {
        /// The folder.
        path: PathBuf,
    },
    /// Records of a format version this build does not read.
    #[error(
        "{}: records of format version {found}; this build reads version {supported} \
         (re-record the session: `mimic run --source … --record NEW_FOLDER`)",
        path.display()
    )]
    RecordsVersion {
        /// The records file.
        path: PathBuf,
        /// Version found in its header.
        found: u32,
        /// [`record::RECORDS_VERSION`].
        supported: u32,
    },
    /// `session.toml` of a newer format than this build reads.
    #[error(
        "{}: session format {found}; this build reads formats up to {supported}",
        path.display()
    )]
    SessionFormat {
        /// The file.
        path: PathBuf,
        /// Its `format`.
        found: u32,
        /// [`SESSION_FORMAT`].
        supported: u32,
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
    /// The robot backend could not be opened.
    #[error(transparent)]
    Backend(#[from] crate::runtime::BackendError),
    /// The input source failed.
    #[error("input source {source_name}: {reason}")]
    Source {
        /// The source.
        source_name: String,
        /// What failed.
        reason: Box<SourceError>,
    },
    /// A primitive model could not be loaded.
    #[error(transparent)]
    Model(#[from] crate::primitives::PrimitiveError),
    /// The rerun logger failed.
    #[cfg(feature = "rerun")]
    #[error(transparent)]
    Rerun(#[from] rerun_log::RerunLogError),
    #[cfg(feature = "sim")]
    #[error(transparent)]
    Simulate(#[from] crate::runtime::simulate::SimulateError),
    /// The run asks for something this build leaves out (the robot build has no simulator).
    #[error(
        "this build of mimic has no {what}: it was built without the cargo feature `{feature}`"
    )]
    NotBuiltIn {
        /// What was asked for.
        what: &'static str,
        /// The cargo feature that brings it.
        feature: &'static str,
    },
    /// The runtime failed.
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
}

/// Why an input source could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The motion file could not be loaded.
    #[error(transparent)]
    Load(#[from] crate::mocap::load::LoadError),
    /// The MVN stream could not be opened.
    #[error(transparent)]
    Stream(#[from] crate::mocap::mvn_stream::StreamError),
    /// A session folder with neither records nor a clip.
    #[error("the session has neither records nor a clip")]
    NoClip,
}

/// `session.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionFile {
    /// Format of this file ([`SESSION_FORMAT`]; files without it are format 1).
    #[serde(default = "first_format")]
    pub format: u32,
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
    /// Robot backend of the recorded run (`sim`, `mock`, `lola`, `lola:PATH`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backend: Option<Backend>,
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
        let file: SessionFile =
            toml::from_str(&text).map_err(|e| SessionError::BadSessionFile {
                path: path.clone(),
                message: e.to_string(),
            })?;
        if file.format > SESSION_FORMAT {
            return Err(SessionError::SessionFormat {
                path,
                found: file.format,
                supported: SESSION_FORMAT,
            });
        }
        Ok(file)
    }

    /// The parameters a run of this session on `backend` uses: the defaults with the
    /// session's layers (`[params]`, then [`SESSION_PARAMS_FILE`] beside it when present)
    /// moved onto the robot layer of `backend` (defaults → robot → session). The mode
    /// stays the parameters' (the session's `mode` is the caller's default). `mimic run
    /// --session` and the workbench take a session's parameters from here.
    pub fn layered_params(
        &self,
        dir: &Path,
        backend: &Backend,
    ) -> Result<RuntimeParams, SessionError> {
        let robot = RuntimeParams::for_backend(backend).map_err(RuntimeError::from)?;
        Ok(self
            .own_params(dir)?
            .rebased(&RuntimeParams::default(), &robot)
            .map_err(RuntimeError::from)?)
    }

    /// The session's own layers over the defaults: `[params]`, then
    /// [`SESSION_PARAMS_FILE`] beside `session.toml` when present.
    pub fn own_params(&self, dir: &Path) -> Result<RuntimeParams, SessionError> {
        let p = self.params(dir)?;
        let extra = dir.join(SESSION_PARAMS_FILE);
        if !extra.is_file() {
            return Ok(p);
        }
        let text = std::fs::read_to_string(&extra).map_err(|source| SessionError::Io {
            path: extra.clone(),
            source,
        })?;
        Ok(p.with_layer(&text, &extra).map_err(RuntimeError::from)?)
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
        .map_err(SessionError::Model)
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

/// The mode the session folder `source` names (`None`: not a session folder, or it names
/// none).
pub fn source_mode(source: &str) -> Result<Option<Mode>, SessionError> {
    let path = Path::new(source);
    if !is_session_dir(path) {
        return Ok(None);
    }
    Ok(SessionFile::load(path)?.mode)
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
        reason: Box::new(SourceError::NoClip),
    })?;
    let path = dir.join(clip);
    load_clip(&path).map_err(|e| SessionError::Source {
        source_name: path.display().to_string(),
        reason: Box::new(SourceError::Load(e)),
    })
}

/// Options of `mimic run`.
#[derive(Clone, Debug, Default)]
pub struct RunConfig {
    /// `mvn://HOST:PORT`, a motion file, or a session folder.
    pub source: String,
    /// The robot.
    pub backend: Backend,
    /// Mode.
    pub mode: Mode,
    /// Record into this new session folder.
    pub record: Option<PathBuf>,
    /// Stop after this much robot time (s); file sources also stop at their end.
    pub duration_s: Option<f64>,
    /// Parameter files applied in order over the defaults (robot file, session file).
    pub params_files: Vec<PathBuf>,
    /// Primitive model files (the database of the predict and reproduce modes); empty: the
    /// source session's models, if the source is a session that names some, else the
    /// bundled ones.
    pub models: Vec<PathBuf>,
    /// Write a rerun recording to this `.rrd` file.
    pub rrd: Option<PathBuf>,
    /// Stream to a rerun viewer at this address (`HOST:PORT` or a `rerun+http://` URL).
    pub rerun_addr: Option<String>,
    /// A clip source loops forever at a matching gait phase, the root carried on (needs a
    /// duration to end).
    pub looping: bool,
    /// Predict mode's source of stance changes, over the parameter files' (`None`: theirs).
    pub prediction: Option<crate::runtime::PredictionSource>,
    /// The remote channel for the workbench (telemetry out; requests and parameter
    /// snapshots in, from the one admitted peer): `runtime::remote`.
    pub remote: Option<crate::runtime::remote::RemoteAddress>,
    /// When the robot link closes, try this long to connect again (s).
    pub reconnect_s: Option<f64>,
    /// A session folder whose settings the run takes (its models unless `models` are
    /// given, its parameter layers over the robot layer and under `params_files`) with
    /// another source (a live stream on the robot). A session given as the source is used
    /// so without this.
    pub session: Option<PathBuf>,
}

/// Summary of `mimic run`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// Mode the run ended in.
    pub mode: Mode,
    /// Where predict mode's stance changes came from.
    pub prediction: crate::runtime::PredictionSource,
    /// Share of the ticks whose joint targets the balance stage produced.
    pub balance_share: f64,
    /// On the simulated robot: falls, the true centre-of-pressure margin, the largest torso
    /// tilt, and the human lifts of a clip source with the robot steps that followed them
    /// (the figures of `mimic simulate`).
    #[cfg(feature = "sim")]
    pub simulated: Option<crate::runtime::simulate::SimulateReport>,
    /// Loop report.
    pub report: RunReport,
    /// Session folder written.
    pub recorded: Option<PathBuf>,
    /// Records written.
    pub records: u64,
    /// A live stream's counters: samples, losses, the sender admitted and the datagrams
    /// dropped from other senders.
    #[serde(default)]
    pub stream: Option<crate::mocap::mvn_stream::StreamStats>,
    /// The remote channel's counters (peer admitted, requests, snapshots, telemetry sent).
    #[serde(default)]
    pub remote: Option<crate::runtime::remote::RemoteStats>,
}

enum Source {
    Clip(Box<ClipSource>),
    Mvn(Box<MvnSource>, ReceiverThread),
}

fn open_source(source: &str, looping: bool) -> Result<Source, SessionError> {
    let err = |reason: SourceError| SessionError::Source {
        source_name: source.to_owned(),
        reason: Box::new(reason),
    };
    if is_mvn_url(source) {
        let config = ReceiverConfig::from_url(source).map_err(|e| err(SourceError::Stream(e)))?;
        let thread = ReceiverThread::spawn(&config).map_err(|e| err(SourceError::Stream(e)))?;
        let src = Box::new(MvnSource::new(std::sync::Arc::clone(thread.mailbox())));
        return Ok(Source::Mvn(src, thread));
    }
    let path = Path::new(source);
    let clip = if is_session_dir(path) {
        session_clip(path)?
    } else {
        load_clip(path).map_err(|e| err(SourceError::Load(e)))?
    };
    let clip = ClipSource::new(clip);
    Ok(Source::Clip(Box::new(if looping {
        clip.looping()
    } else {
        clip
    })))
}

/// `mimic run` (see the module docs). `stop` ends the run from another thread; `params_rx`
/// delivers live parameter snapshots.
pub fn run(
    config: &RunConfig,
    stop: Option<Arc<AtomicBool>>,
    params_rx: Option<&ParamsReceiver>,
) -> Result<RunSummary, SessionError> {
    let files: Vec<&Path> = config.params_files.iter().map(PathBuf::as_path).collect();
    let mut params = match run_session_dir(config) {
        Some(dir) => SessionFile::load(dir)?
            .layered_params(dir, &config.backend)?
            .apply_files(&files)
            .map_err(RuntimeError::from)?,
        None => {
            RuntimeParams::load_for_backend(&config.backend, &files).map_err(RuntimeError::from)?
        }
    };
    if let Some(p) = config.prediction {
        params.prediction = p;
    }
    let model_paths = run_model_paths(config)?;
    let primitives = load_primitives(&model_paths)?;
    let mut pipeline = Pipeline::nao_v50_with(params, config.mode, primitives)?;
    let mut source = open_source(&config.source, config.looping)?;
    let live = matches!(source, Source::Mvn(..));
    let opened = config.backend.open(pipeline.stand_pose_rad())?;
    let mut robot = opened.robot.into_interface();
    let mut recorder = start_recording(config, &model_paths)?;
    let options = LoopOptions {
        duration_s: config.duration_s,
        // A reproduction needs the source for its first frame only: with a duration it runs
        // on after a file source's end.
        stop_at_source_end: !(live
            || (pipeline.mode() == Mode::Reproduce && config.duration_s.is_some())),
        pace_to_wall_clock: live && config.backend.is_sim(),
        stop,
        reconnect_s: config.reconnect_s,
    };
    let (mut remote_server, mut remote_observer, remote_params) = match config.remote {
        Some(address) => {
            let (tx, rx) = crate::runtime::params_channel();
            let (server, observer) =
                crate::runtime::remote::RemoteServer::bind(address, tx, robot.nominal_cycle_s())
                    .map_err(|e| SessionError::Remote(Box::new(e)))?;
            tracing::info!(addr = %server.local_addr(), "remote channel bound");
            (Some(server), Some(observer), Some(rx))
        }
        None => (None, None, None),
    };
    let params_rx = remote_params.as_ref().or(params_rx);
    #[cfg(feature = "sim")]
    let mut figures = sim_figures(config, &source, &pipeline, robot.as_ref());
    #[cfg(feature = "rerun")]
    let mut rerun = start_rerun(config, &pipeline)?;
    #[cfg(not(feature = "rerun"))]
    if config.rrd.is_some() || config.rerun_addr.is_some() {
        return Err(SessionError::NotBuiltIn {
            what: "rerun logging",
            feature: "rerun",
        });
    }
    let result = {
        let mut list: Vec<&mut dyn TickObserver> = Vec::with_capacity(4);
        if let Some(r) = recorder.as_mut() {
            list.push(r);
        }
        if let Some(o) = remote_observer.as_mut() {
            list.push(o);
        }
        #[cfg(feature = "rerun")]
        if let Some(l) = rerun.as_mut() {
            list.push(l);
        }
        #[cfg(feature = "sim")]
        if let Some(f) = figures.as_mut() {
            list.push(f);
        }
        let mut observers = ObserverList(list);
        let src: &mut dyn InputSource = match &mut source {
            Source::Clip(c) => c.as_mut(),
            Source::Mvn(m, _) => m.as_mut(),
        };
        run_loop(
            &mut pipeline,
            robot.as_mut(),
            src,
            params_rx,
            &mut observers,
            &options,
        )
    };
    let records = match recorder {
        Some(r) => r.finish()?,
        None => 0,
    };
    #[cfg(feature = "rerun")]
    if let Some(r) = rerun {
        r.finish()?;
    }
    drop(robot);
    if let Some(server) = opened.mock {
        let _ = server.stop();
    }
    let stream = match source {
        Source::Mvn(_, thread) => thread.stop().ok(),
        Source::Clip(_) => None,
    };
    let remote = remote_server
        .take()
        .map(crate::runtime::remote::RemoteServer::stop);
    let report = result?;
    #[cfg(feature = "sim")]
    let simulated = figures.map(|f| {
        f.report(crate::runtime::simulate::TickTimeStats {
            median: report.timing.median_s * 1e6,
            p99: report.timing.p99_s * 1e6,
        })
    });
    let balance_share = report.balance_ticks as f64 / report.ticks.max(1) as f64;
    Ok(RunSummary {
        mode: pipeline.mode(),
        prediction: pipeline.params().prediction,
        balance_share,
        #[cfg(feature = "sim")]
        simulated,
        report,
        recorded: config.record.clone(),
        records,
        stream,
        remote,
    })
}

/// The session whose settings a run takes: `--session`, else the source when it is a
/// session folder.
fn run_session_dir(config: &RunConfig) -> Option<&Path> {
    config.session.as_deref().or_else(|| {
        let src = Path::new(&config.source);
        is_session_dir(src).then_some(src)
    })
}

/// The primitive model files of a run: the configured ones, else the session's, else the
/// bundled ones.
fn run_model_paths(config: &RunConfig) -> Result<Vec<PathBuf>, SessionError> {
    if !config.models.is_empty() {
        return Ok(config.models.clone());
    }
    let session_models = match run_session_dir(config) {
        Some(dir) => SessionFile::load(dir)?.model_paths(dir),
        None => Vec::new(),
    };
    Ok(if session_models.is_empty() {
        crate::primitives::bundled_model_paths()
    } else {
        session_models
    })
}

/// Creates the session folder of `config.record` and its recorder (`None` without one).
fn start_recording(
    config: &RunConfig,
    model_paths: &[PathBuf],
) -> Result<Option<Recorder>, SessionError> {
    let Some(dir) = &config.record else {
        return Ok(None);
    };
    // Written relative to the new session folder where they can be (a committed recording
    // must not name this machine's paths), else absolute.
    let session_paths: Vec<String> = model_paths
        .iter()
        .map(|p| path_for_session(p, Some(dir.as_path())))
        .collect();
    let clip = if is_mvn_url(&config.source) || is_session_dir(Path::new(&config.source)) {
        None
    } else {
        std::path::absolute(&config.source)
            .ok()
            .map(|p| p.display().to_string())
    };
    let file = SessionFile {
        format: SESSION_FORMAT,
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
        model: session_paths.first().cloned(),
        models: session_paths
            .get(1..)
            .map(<[String]>::to_vec)
            .unwrap_or_default(),
        params: None,
    };
    create_session_dir(dir, &file)?;
    Ok(Some(Recorder::create(dir, config.mode)?))
}

/// On the simulated robot the run is measured as `mimic simulate` measures it, when its
/// length is known (a live stream without a duration would grow the samples forever).
#[cfg(feature = "sim")]
fn sim_figures(
    config: &RunConfig,
    source: &Source,
    pipeline: &Pipeline,
    robot: &dyn RobotInterface,
) -> Option<SimFigures> {
    if !config.backend.is_sim() {
        return None;
    }
    let measured_s = match (source, config.duration_s) {
        (_, Some(d)) => d,
        (Source::Clip(c), None) => c.duration_s(),
        (Source::Mvn(..), None) => return None,
    };
    let changes = match source {
        Source::Clip(c) => c.changes_until(measured_s),
        Source::Mvn(..) => Vec::new(),
    };
    let figures = SimFigures::new(changes, pipeline.params(), robot.nominal_cycle_s(), None)
        .with_limits(pipeline.safety().config().limits.clone());
    let figures = match source {
        Source::Clip(_) => figures,
        Source::Mvn(..) => figures.observing_human_stance(),
    };
    Some(figures.reserving_for(measured_s))
}

/// The rerun logger of `--rrd` / `--rerun` (`None` without either).
#[cfg(feature = "rerun")]
fn start_rerun(
    config: &RunConfig,
    pipeline: &Pipeline,
) -> Result<Option<RerunLogger>, SessionError> {
    if config.rrd.is_none() && config.rerun_addr.is_none() {
        return Ok(None);
    }
    let mut logger = RerunLogger::new(
        &RerunSink::from_options(config.rrd.as_deref(), config.rerun_addr.as_deref()),
        "mimic-run",
    )?;
    if let Some(db) = pipeline.primitives() {
        logger.set_primitive_names(db.primitives().iter().map(|p| p.name().to_owned()));
    }
    Ok(Some(logger))
}

/// `path` as a session file names it: relative to the session folder `dir` when both lie
/// under one root, else absolute.
fn path_for_session(path: &Path, dir: Option<&Path>) -> String {
    let abs = lexical(&std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf()));
    let Some(base) = dir
        .and_then(|d| std::path::absolute(d).ok())
        .map(|d| lexical(&d))
    else {
        return abs.display().to_string();
    };
    let (a, b): (Vec<_>, Vec<_>) = (abs.components().collect(), base.components().collect());
    let common = a.iter().zip(&b).take_while(|(x, y)| x == y).count();
    if common <= 1 {
        return abs.display().to_string();
    }
    let mut rel = PathBuf::new();
    for _ in common..b.len() {
        rel.push("..");
    }
    for c in a.iter().skip(common) {
        rel.push(c.as_os_str());
    }
    rel.display().to_string()
}

/// `path` with its `.` and `..` components resolved lexically (no file system access).
fn lexical(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            std::path::Component::CurDir => {}
            std::path::Component::ParentDir => {
                if !out.pop() {
                    out.push(c.as_os_str());
                }
            }
            other => out.push(other.as_os_str()),
        }
    }
    out
}

#[cfg(all(feature = "sim", feature = "rerun"))]
/// `mimic simulate --rrd FILE / --rerun ADDR`: the simulated run
/// ([`crate::runtime::simulate::simulate_observed`], the runtime loop on the simulated NAO)
/// with every tick logged to rerun by the same logger as `mimic run`: the human frame, the
/// commanded and measured robot, desired and measured CoM and ZMP, the observed human stance
/// and the predicted stance changes.
pub fn simulate_to_rerun(
    model: &crate::kinematics::RobotModel,
    clip: &HumanClip,
    options: &crate::runtime::simulate::SimulateOptions,
    primitives: Option<PrimitiveDatabase>,
    sink: &RerunSink,
) -> Result<crate::runtime::simulate::SimulateReport, SessionError> {
    let mut logger = RerunLogger::with_model(sink, "mimic-simulate", model.clone())?;
    if let Some(db) = primitives.as_ref() {
        logger.set_primitive_names(db.primitives().iter().map(|m| m.name().to_owned()));
    }
    let report = crate::runtime::simulate::simulate_observed(
        model,
        clip,
        options,
        primitives,
        Some(&mut logger),
    )?;
    logger.finish()?;
    Ok(report)
}
