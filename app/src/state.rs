//! UI-independent workbench state: the loaded clip and its stance tracks, the offline
//! analysis (retargeting, recognition/prediction), the playhead, selection, view layout
//! and cameras, the parameter edit buffer, the control loop link and its traces. Nothing
//! here depends on egui, so tests drive it directly and panels only read and edit it.
//!
//! The robot pose shown: the running loop's last command while playing (or while a live
//! stream is the input), else the retargeter's output for the playhead frame, else the
//! neutral pose. The human pose: the live stream's latest frame while one is open, else
//! the clip at the playhead.
//!
//! Parameters are layered defaults → robot (the backend's layer, e.g. the simulator's
//! short stiffness ramp) → session (`session.toml`'s `[params]`, then `params.toml`) →
//! the panel's edits; starting the loop on another backend moves the session's and the
//! user's changes onto that backend's layer ([`RuntimeParams::rebased`]).
//!
//! Times are seconds from the start of the clip; positions metres, world Z up.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mimic_core::mocap::load::load_clip;
use mimic_core::mocap::looping::{LoopPlan, LoopedPlayback};
use mimic_core::mocap::skeleton::{HumanClip, HumanFrame, Segment};
use mimic_core::mocap::stance::{estimate_clip, Stance, StanceParams, StanceTrack};
use mimic_core::primitives::PrimitiveDatabase;
use mimic_core::runtime::{OperatorRequest, RuntimeParams};
use thiserror::Error;

use crate::analysis::{AnalysisJob, ClipAnalysis};
use crate::control::{
    Backend, ControlError, ControlLoop, InputChoice, LoopEvent, LoopTarget, Telemetry,
};
use crate::live::LiveStream;
use crate::robot_view::{PoseSource, RobotView};
use crate::viewport::camera::OrbitCamera;

/// Bundled default clip, relative to the repository root.
pub const DEFAULT_CLIP: &str = "assets/mocap/cmu/subject07/07_01.bvh";
/// Bundled demo session, relative to the repository root.
pub const DEMO_SESSION: &str = "sessions/demo";

/// Errors of loading what the workbench shows.
#[derive(Debug, Error)]
pub enum StateError {
    #[error("cannot read session file {path}: {message}")]
    SessionRead { path: String, message: String },
    #[error("session file {path} is not valid: {message}")]
    SessionParse { path: String, message: String },
    #[error("session file {path} names no `clip`")]
    SessionNoClip { path: String },
    #[error(transparent)]
    Load(#[from] mimic_core::mocap::load::LoadError),
    #[error("{path}: clip has no frames")]
    EmptyClip { path: String },
    #[error("session parameters {path}: {message}")]
    SessionParams { path: String, message: String },
    #[error("nothing to save to: the source is not a session folder")]
    NotASession,
    #[error("cannot save the parameters to {path}: {message} (the old file is unchanged)")]
    SaveParams { path: String, message: String },
    #[error(transparent)]
    Control(#[from] ControlError),
    #[error("robot parameter layer for {backend}")]
    RobotLayer {
        backend: Backend,
        #[source]
        source: mimic_core::runtime::ParamsError,
    },
    #[error(transparent)]
    Live(#[from] crate::live::LiveError),
}

/// Defaults with the robot layer of `backend` ([`RuntimeParams::for_backend`]).
pub fn robot_params(backend: &Backend) -> Result<RuntimeParams, StateError> {
    RuntimeParams::for_backend(backend).map_err(|source| StateError::RobotLayer {
        backend: backend.clone(),
        source,
    })
}

pub use mimic_core::session::SESSION_PARAMS_FILE;

/// The repository root as seen from this crate's build (for bundled assets).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// Resolves a data path: as given if it exists, else relative to `base`, else relative
/// to the repository root.
pub fn resolve_path(path: &Path, base: Option<&Path>) -> PathBuf {
    if path.is_absolute() || path.exists() {
        return path.to_path_buf();
    }
    if let Some(b) = base {
        let p = b.join(path);
        if p.exists() {
            return p;
        }
    }
    let p = repo_root().join(path);
    if p.exists() {
        return p;
    }
    path.to_path_buf()
}

/// Reads `clip = "..."` from `DIR/session.toml`; the path is resolved against the
/// session folder, then the working directory, then the repository root.
pub fn session_clip_path(dir: &Path) -> Result<PathBuf, StateError> {
    let file = dir.join("session.toml");
    let path = file.display().to_string();
    let text = std::fs::read_to_string(&file).map_err(|e| StateError::SessionRead {
        path: path.clone(),
        message: e.to_string(),
    })?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| StateError::SessionParse {
        path: path.clone(),
        message: e.to_string(),
    })?;
    let clip = table
        .get("clip")
        .and_then(toml::Value::as_str)
        .ok_or(StateError::SessionNoClip { path })?;
    Ok(resolve_path(Path::new(clip), Some(dir)))
}

/// What the user asked to open.
#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    /// A session folder (`session.toml`).
    Session(PathBuf),
    /// A single motion file.
    Clip(PathBuf),
}

impl Source {
    /// The default: the demo session if it has a `session.toml`, else the bundled clip.
    pub fn default_source() -> Source {
        let demo = repo_root().join(DEMO_SESSION);
        if demo.join("session.toml").exists() {
            Source::Session(demo)
        } else {
            Source::Clip(repo_root().join(DEFAULT_CLIP))
        }
    }
}

/// A loaded clip with its observed stance.
#[derive(Clone, Debug)]
pub struct LoadedClip {
    pub path: PathBuf,
    pub clip: Arc<HumanClip>,
    /// Stance estimated from the motion with the current parameters.
    pub observed: StanceTrack,
    /// Stance from the source's own contact flags (MVNX `footContacts`), when present.
    pub ground_truth: Option<Vec<Stance>>,
    /// Standing height estimate (max head height over the clip), metres.
    pub height_m: f64,
    /// Where the clip loops (a matching gait phase, the root carried on).
    pub loop_plan: LoopPlan,
    /// The observed stance changes, times from the first frame (s).
    pub changes: Vec<(f64, Stance, Stance)>,
}

impl LoadedClip {
    /// Loads a clip and estimates its stance.
    pub fn load(path: &Path, params: &StanceParams) -> Result<LoadedClip, StateError> {
        let clip = load_clip(path)?;
        Self::from_clip(path, clip, params)
    }

    /// Wraps an already loaded clip.
    pub fn from_clip(
        path: &Path,
        clip: HumanClip,
        params: &StanceParams,
    ) -> Result<LoadedClip, StateError> {
        if clip.frames.is_empty() {
            return Err(StateError::EmptyClip {
                path: path.display().to_string(),
            });
        }
        let observed = estimate_clip(&clip, params);
        let ground_truth = clip.contacts.as_ref().map(|c| {
            let mut prev = Stance::DS;
            c.iter()
                .map(|fc| {
                    if let Some(s) = Stance::from_support(fc.contact) {
                        prev = s;
                    }
                    prev
                })
                .collect()
        });
        let height_m = clip
            .frames
            .iter()
            .filter_map(|f| f.position(Segment::Head))
            .map(|p| p.z)
            .fold(0.0, f64::max)
            + 0.12;
        let t0 = clip.frames.first().map_or(0.0, |f| f.t_s);
        let changes: Vec<_> = observed
            .changes
            .iter()
            .map(|c| (c.t_s - t0, c.from, c.to))
            .collect();
        let loop_plan = LoopPlan::find(&clip, &changes);
        Ok(LoadedClip {
            path: path.to_path_buf(),
            clip: Arc::new(clip),
            observed,
            ground_truth,
            height_m,
            loop_plan,
            changes,
        })
    }

    /// The control loop's playback of this clip: its loop, jumps phase-matched on its stance.
    pub fn playback(&self) -> LoopedPlayback {
        LoopedPlayback::with_changes(self.loop_plan, self.changes.clone())
    }

    /// Observed stance at time `t_s` (the frame at or before it).
    pub fn observed_at(&self, t_s: f64) -> Option<(Stance, [bool; 2])> {
        let i = frame_index(&self.observed.t_s, t_s)?;
        Some((
            *self.observed.stance.get(i)?,
            *self.observed.support.get(i)?,
        ))
    }
}

/// How *learn this walk* names a stretch of a live stream.
fn live_stretch_description(duration_s: f64, url: &str) -> String {
    format!("the last {duration_s:.1} s of {url}")
}

/// Index of the last time stamp at or before `t_s` (0 before the first).
pub fn frame_index(times_s: &[f64], t_s: f64) -> Option<usize> {
    if times_s.is_empty() {
        return None;
    }
    Some(times_s.partition_point(|&x| x <= t_s).saturating_sub(1))
}

/// Playback of a recording.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Playback {
    pub t_s: f64,
    pub playing: bool,
    /// Playback speed factor (1 = real time).
    pub speed: f64,
    pub looping: bool,
    /// Looping: the clip plays to `loop_out_s` (the end when unset), then goes on at
    /// `loop_in_s` (a matching gait phase, [`LoopPlan`]).
    pub loop_in_s: f64,
    pub loop_out_s: Option<f64>,
}

impl Default for Playback {
    fn default() -> Self {
        Playback {
            t_s: 0.0,
            playing: false,
            speed: 1.0,
            looping: true,
            loop_in_s: 0.0,
            loop_out_s: None,
        }
    }
}

impl Playback {
    /// Advances by `dt_s` of wall time when playing; wraps or stops at the end.
    pub fn advance(&mut self, dt_s: f64, duration_s: f64) {
        if !self.playing || duration_s <= 0.0 {
            return;
        }
        self.t_s += dt_s * self.speed;
        let out_s = self.loop_out_s.unwrap_or(duration_s).min(duration_s);
        let in_s = self.loop_in_s.clamp(0.0, out_s);
        if self.looping && self.t_s > out_s {
            let period = out_s - in_s;
            self.t_s = if period > 0.0 {
                in_s + (self.t_s - out_s) % period
            } else {
                in_s
            };
        } else if self.t_s > duration_s {
            self.t_s = duration_s;
            self.playing = false;
        }
        if self.t_s < 0.0 {
            self.t_s = 0.0;
        }
    }

    /// Moves the playhead, clamped to the clip.
    pub fn seek(&mut self, t_s: f64, duration_s: f64) {
        self.t_s = t_s.clamp(0.0, duration_s.max(0.0));
    }
}

/// Layout of the 3D area.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum ViewLayout {
    /// Human on the left, robot on the right.
    SideBySide,
    /// Human and robot in one view.
    Overlay,
}

/// Parameter edit buffer: what the panel edits, what is applied (sent to the loop, used
/// for the stance tracks) and the defaults to reset to.
#[derive(Copy, Clone, Debug, PartialEq, Default)]
pub struct ParamBuffer {
    /// The panel's edits.
    pub edit: RuntimeParams,
    /// The snapshot applied last (valid).
    pub applied: RuntimeParams,
    /// What "reset to defaults" restores (the core defaults with the robot layer of the
    /// backend the buffer is layered for).
    pub defaults: RuntimeParams,
}

impl ParamBuffer {
    /// A buffer whose edits and applied snapshot start at `start`.
    pub fn starting_at(start: RuntimeParams) -> ParamBuffer {
        ParamBuffer {
            edit: start,
            applied: start,
            defaults: RuntimeParams::default(),
        }
    }

    /// Puts every parameter back to its default.
    pub fn reset_to_defaults(&mut self) {
        self.edit = self.defaults;
    }

    /// Whether the edits differ from what was applied.
    pub fn dirty(&self) -> bool {
        self.edit != self.applied
    }
}

/// A time-stamped ground-plane trace (ZMP, CoM projection), kept to a fixed length.
#[derive(Clone, Debug, Default)]
pub struct Trace {
    /// (t_s, x_m, y_m, z_m)
    pub points: std::collections::VecDeque<[f64; 4]>,
}

impl Trace {
    /// Most points kept.
    pub const CAPACITY: usize = 600;

    /// Appends a point, dropping the oldest past capacity.
    pub fn push(&mut self, t_s: f64, p: [f64; 3]) {
        if self.points.len() >= Self::CAPACITY {
            self.points.pop_front();
        }
        self.points.push_back([t_s, p[0], p[1], p[2]]);
    }
}

/// Balance traces of the robot; filled by the control loop when one runs (empty otherwise).
#[derive(Clone, Debug, Default)]
pub struct Traces {
    pub zmp_desired: Trace,
    pub zmp_measured: Trace,
    pub com: Trace,
    /// The robot's support polygon (convex hull of the soles in contact), world XY.
    pub robot_support: Vec<[f32; 2]>,
}

impl Traces {
    /// Forgets everything.
    pub fn clear(&mut self) {
        self.zmp_desired.points.clear();
        self.zmp_measured.points.clear();
        self.com.points.clear();
        self.robot_support.clear();
    }

    /// Adds one tick of telemetry at time `t_s`.
    pub fn push_telemetry(&mut self, t_s: f64, t: &Telemetry) {
        if let Some(z) = t.zmp_in_world {
            self.zmp_measured.push(t_s, [z[0], z[1], 0.0]);
        }
        if let Some(c) = t.com_in_world {
            self.com.push(t_s, c);
        }
        if let Some(soles) = t.soles_in_world {
            let mut pts: Vec<[f32; 2]> = Vec::with_capacity(8);
            for k in 0..2 {
                let (Some(p), Some(yaw), Some(on)) =
                    (soles.get(k), t.sole_yaw_rad.get(k), t.sole_contact.get(k))
                else {
                    continue;
                };
                if *on {
                    pts.extend_from_slice(&robot_sole_corners(*p, *yaw, k == 0));
                }
            }
            crate::viewport::build::convex_hull(&mut pts, &mut self.robot_support);
        }
    }
}

/// NAO sole rectangle around a sole frame origin (the core's default sole geometry).
pub fn robot_sole_corners(p: [f64; 3], yaw_rad: f64, left: bool) -> [[f32; 2]; 4] {
    use mimic_core::balance::Foot;
    let sole = mimic_core::balance::support::SoleGeometry::default();
    let (s, c) = yaw_rad.sin_cos();
    let centre = sole.centre_in_foot(if left { Foot::Left } else { Foot::Right });
    let (hl, hw) = (0.5 * sole.length_m, 0.5 * sole.width_m);
    let corner = |dx: f64, dy: f64| {
        let x = centre.x + dx;
        let y = centre.y + dy;
        [(p[0] + c * x - s * y) as f32, (p[1] + s * x + c * y) as f32]
    };
    [
        corner(-hl, -hw),
        corner(hl, -hw),
        corner(hl, hw),
        corner(-hl, hw),
    ]
}

/// What the running loop reported, for the panels.
#[derive(Clone, Debug, Default)]
pub struct LoopView {
    /// The latest tick.
    pub latest: Option<Telemetry>,
    /// Safety events and loop news, newest last: (robot time s, text).
    pub events: VecDeque<(f64, String)>,
    /// Parameter snapshots that came into force: (tick, snapshot).
    pub params_applied: VecDeque<(u64, RuntimeParams)>,
    /// Ticks received.
    pub received: u64,
    /// The loop's last error, if it failed.
    pub error: Option<String>,
    /// Whether the operator asked for stiffness (the loop starts with it on).
    pub stiffness_requested: bool,
    /// Whether an emergency stop was requested (latched in the loop).
    pub emergency_stop: bool,
    /// Ticks the loop had completed when the last parameter snapshot was sent.
    pub last_send_tick: Option<u64>,
    /// The largest torso tilt of the ticks received (rad; the simulator's true torso).
    pub max_torso_tilt_rad: f64,
    /// How the last loop ended: its report and what it counted.
    pub finished: Option<(
        Option<mimic_core::runtime::RunReport>,
        Option<crate::control::StepCounts>,
    )>,
}

impl LoopView {
    /// Most events kept.
    pub const EVENTS: usize = 200;

    fn push_event(&mut self, t_s: f64, text: String) {
        if self.events.len() >= Self::EVENTS {
            self.events.pop_front();
        }
        self.events.push_back((t_s, text));
    }
}

/// Everything the workbench shows and edits.
#[derive(Debug)]
pub struct WorkbenchState {
    pub source: Source,
    pub loaded: Option<LoadedClip>,
    /// Last load error, shown in the source panel.
    pub load_error: Option<String>,
    pub playback: Playback,
    /// Selected human segment (highlighted in the 3D view).
    pub selected_segment: Option<Segment>,
    pub layout: ViewLayout,
    pub demo_mode: bool,
    /// Cameras of the human view (also the overlay view) and the robot view.
    pub cameras: [OrbitCamera; 2],
    pub params: ParamBuffer,
    /// Why the last parameter edit was refused (shown in the parameter panel).
    pub params_error: Option<String>,
    /// Result of the last "save to session".
    pub save_status: Option<Result<PathBuf, String>>,
    /// "Export .rrd" / "Open in rerun" of the current source.
    pub rerun_export: crate::export::RerunExport,
    /// Human pose at the playhead (refreshed by [`WorkbenchState::refresh_pose`]).
    pub human_frame: Option<HumanFrame>,
    pub traces: Traces,
    /// The robot model and its current link poses, when a robot model is available.
    pub robot: Option<RobotView>,
    /// The robot the 3D view shows and the clip is retargeted onto (NAO V50, the control
    /// loop's robot, unless another humanoid URDF is chosen).
    pub viewed_robot: Option<Arc<crate::analysis::ViewedRobot>>,
    /// Why the last robot model chosen could not be loaded.
    pub viewed_robot_error: Option<String>,
    /// Predicted stance track from the primitive predictor, once the analysis is ready.
    pub predicted: Option<StanceTrack>,
    /// The primitive database (bundled models, or the session's `model`).
    pub database: Option<Arc<PrimitiveDatabase>>,
    pub database_error: Option<String>,
    /// Offline analysis of the loaded clip (filled when the background job is done).
    pub analysis: ClipAnalysis,
    analysis_job: Option<AnalysisJob>,
    /// The HMM inspector's choices: primitive shown (None: the recognised one) and state
    /// whose mean pose is drawn as a ghost (None: the current Viterbi state).
    pub hmm_primitive: Option<usize>,
    pub hmm_state: Option<usize>,
    /// Whether the HMM ghost and the GMR prediction are drawn in the 3D view.
    pub show_hmm_overlay: bool,
    /// *Learn this walk* (HMM inspector).
    pub learn: crate::learn::LearnWalk,
    /// The control loop, when one runs.
    pub control: Option<ControlLoop>,
    /// What the loop reported.
    pub loop_view: LoopView,
    /// The backend the robot panel starts.
    pub backend_choice: LoopTarget,
    /// The backend whose robot layer is under the parameter buffer.
    pub params_backend: Backend,
    /// The live MVN stream, when one is open (it is then the loop's input and the human
    /// pose).
    pub live: Option<LiveStream>,
    /// The address the source panel listens on (`mvn://HOST:PORT`).
    pub live_url: String,
    /// Why the last live stream could not be opened.
    pub live_error: Option<String>,
    /// Every telemetry message of the running loop since it started, when recording is
    /// on (tests; off by default).
    pub telemetry_log: Option<Vec<Telemetry>>,
    /// A fixed tick to show instead of a running loop (headless snapshots of a
    /// synchronous simulated run, see [`WorkbenchState::show_simulated_run`]).
    pub pinned_tick: Option<Telemetry>,
    telemetry_scratch: Vec<Telemetry>,
    events_scratch: Vec<LoopEvent>,
}

impl WorkbenchState {
    /// State for a source; a load failure is kept in `load_error` (the UI shows it).
    pub fn open(source: Source) -> WorkbenchState {
        let mut s = Self::empty(source);
        s.reload();
        s
    }

    fn empty(source: Source) -> WorkbenchState {
        let (database, database_error) = match crate::analysis::load_bundled_database() {
            Ok(db) => (Some(Arc::new(db)), None),
            Err(e) => (None, Some(e.to_string())),
        };
        let (params, params_error) = match robot_params(&Backend::Sim) {
            Ok(p) => (
                ParamBuffer {
                    defaults: p,
                    ..ParamBuffer::starting_at(p)
                },
                None,
            ),
            Err(e) => (ParamBuffer::default(), Some(e.to_string())),
        };
        WorkbenchState {
            source,
            loaded: None,
            load_error: None,
            playback: Playback::default(),
            selected_segment: None,
            layout: ViewLayout::SideBySide,
            demo_mode: false,
            cameras: [
                OrbitCamera::framing(glam::Vec3::new(0.0, 0.0, 0.9), 1.8),
                OrbitCamera::framing(glam::Vec3::new(0.0, 0.0, 0.3), 0.6),
            ],
            params,
            params_error,
            save_status: None,
            rerun_export: crate::export::RerunExport::default(),
            human_frame: None,
            traces: Traces::default(),
            robot: RobotView::nao(),
            viewed_robot: crate::analysis::ViewedRobot::nao().ok().map(Arc::new),
            viewed_robot_error: None,
            predicted: None,
            database,
            database_error,
            analysis: ClipAnalysis::default(),
            analysis_job: None,
            hmm_primitive: None,
            hmm_state: None,
            show_hmm_overlay: true,
            learn: crate::learn::LearnWalk::default(),
            control: None,
            loop_view: LoopView::default(),
            backend_choice: LoopTarget::Local(Backend::Sim),
            params_backend: Backend::Sim,
            live: None,
            live_url: crate::live::DEFAULT_URL.to_owned(),
            live_error: None,
            telemetry_log: None,
            pinned_tick: None,
            telemetry_scratch: Vec::with_capacity(crate::control::TELEMETRY_CAPACITY),
            events_scratch: Vec::new(),
        }
    }

    /// State with an already loaded clip (tests, headless tools).
    pub fn with_clip(path: &Path, clip: HumanClip) -> Result<WorkbenchState, StateError> {
        let mut s = Self::empty(Source::Clip(path.to_path_buf()));
        s.loaded = Some(LoadedClip::from_clip(path, clip, &s.params.applied.stance)?);
        s.load_error = None;
        s.start_analysis();
        s.refresh_pose();
        s.frame_cameras();
        Ok(s)
    }

    /// The session folder, when the source is one.
    pub fn session_dir(&self) -> Option<&Path> {
        match &self.source {
            Source::Session(d) => Some(d.as_path()),
            Source::Clip(_) => None,
        }
    }

    /// Parameters of a session: defaults, `session.toml`'s `[params]`, then its
    /// [`SESSION_PARAMS_FILE`] if present.
    pub fn session_params(dir: &Path) -> Result<RuntimeParams, StateError> {
        let err = |path: &Path, message: String| StateError::SessionParams {
            path: path.display().to_string(),
            message,
        };
        let file = mimic_core::session::SessionFile::load(dir)
            .map_err(|e| err(&dir.join("session.toml"), e.to_string()))?;
        let mut p = file
            .own_params(dir)
            .map_err(|e| err(&dir.join("session.toml"), e.to_string()))?;
        // The session's mode, unless its parameters name one.
        if p.mode.is_none() {
            p.mode = file.mode;
        }
        Ok(p)
    }

    /// (Re)loads the source (and a session's parameters).
    pub fn reload(&mut self) {
        if let Some(dir) = self.session_dir().map(Path::to_path_buf) {
            let layered = robot_params(&self.params_backend).and_then(|base| {
                let p = Self::session_params(&dir)?
                    .rebased(&RuntimeParams::default(), &base)
                    .map_err(|e| StateError::SessionParams {
                        path: dir.display().to_string(),
                        message: e.to_string(),
                    })?;
                Ok((base, p))
            });
            match layered {
                Ok((base, p)) => {
                    self.params = ParamBuffer {
                        defaults: base,
                        ..ParamBuffer::starting_at(p)
                    };
                    self.params_error = None;
                }
                Err(e) => self.params_error = Some(e.to_string()),
            }
        }
        let result = match &self.source {
            Source::Clip(p) => {
                LoadedClip::load(&resolve_path(p, None), &self.params.applied.stance)
            }
            Source::Session(dir) => session_clip_path(dir)
                .and_then(|p| LoadedClip::load(&p, &self.params.applied.stance)),
        };
        match result {
            Ok(l) => {
                self.loaded = Some(l);
                self.load_error = None;
            }
            Err(e) => {
                self.loaded = None;
                self.load_error = Some(e.to_string());
            }
        }
        self.start_analysis();
        if let (Some(c), Some(l), None) = (self.control.as_ref(), self.loaded.as_ref(), &self.live)
        {
            c.set_clip(Arc::clone(&l.clip), l.playback());
        }
        self.playback.t_s = 0.0;
        match self.loaded.as_ref() {
            Some(l) => {
                self.playback.loop_in_s = l.loop_plan.in_s;
                self.playback.loop_out_s = Some(l.loop_plan.out_s);
            }
            None => {
                self.playback.loop_in_s = 0.0;
                self.playback.loop_out_s = None;
            }
        }
        self.refresh_pose();
        self.frame_cameras();
    }

    fn start_analysis(&mut self) {
        self.analysis = ClipAnalysis::default();
        self.predicted = None;
        let Some(robot) = self.viewed_robot.clone() else {
            self.analysis_job = None;
            return;
        };
        self.analysis_job = self.loaded.as_ref().map(|l| {
            AnalysisJob::spawn(
                &l.path,
                Arc::clone(&l.clip),
                self.params.applied.stance,
                self.database.clone(),
                robot,
            )
        });
    }

    /// Shows another robot in the 3D view (`None`: NAO V50), the loaded clip retargeted
    /// onto it with its mapping (NAO and OP3 shipped, else automatic). The control loop
    /// keeps driving its NAO; its commands are drawn only on the NAO. On an error the
    /// current robot stays and `viewed_robot_error` says why.
    pub fn set_viewed_robot(&mut self, urdf: Option<&Path>) {
        let loaded = match urdf {
            None => crate::analysis::ViewedRobot::nao(),
            Some(p) => crate::analysis::ViewedRobot::load(p),
        };
        let robot = match loaded {
            Ok(r) => r,
            Err(e) => {
                self.viewed_robot_error = Some(e.to_string());
                return;
            }
        };
        let Some(view) = RobotView::of_robot(&robot) else {
            self.viewed_robot_error = Some(format!("{}: no view of its links", robot.model.name()));
            return;
        };
        self.viewed_robot_error = None;
        self.robot = Some(view);
        self.viewed_robot = Some(Arc::new(robot));
        self.start_analysis();
        self.frame_cameras();
    }

    /// Whether the viewed robot is the control loop's (the loop's commands are drawn).
    pub fn viewing_loop_robot(&self) -> bool {
        self.viewed_robot.as_ref().is_none_or(|r| r.is_loop_robot())
    }

    fn take_analysis(&mut self, a: ClipAnalysis) {
        self.predicted = a.hmm.as_ref().map(|h| h.predicted.clone());
        self.analysis = a;
        self.analysis_job = None;
        self.refresh_robot_pose();
    }

    /// Whether the offline analysis is still running.
    pub fn analysis_pending(&self) -> bool {
        self.analysis_job.is_some()
    }

    /// Blocks until the offline analysis is done (tests, headless snapshots).
    pub fn wait_for_analysis(&mut self) {
        if let Some(a) = self.analysis_job.as_ref().and_then(AnalysisJob::wait) {
            self.take_analysis(a);
        }
        self.analysis_job = None;
    }

    /// Clip duration, 0 when nothing is loaded.
    pub fn duration_s(&self) -> f64 {
        self.loaded.as_ref().map_or(0.0, |l| l.clip.duration_s())
    }

    /// Moves the playhead and updates the pose.
    pub fn seek(&mut self, t_s: f64) {
        let d = self.duration_s();
        self.playback.seek(t_s, d);
        if let Some(c) = self.control.as_ref() {
            c.seek(self.playback.t_s);
        }
        self.refresh_pose();
    }

    /// Advances playback by `dt_s` of wall time and updates the pose.
    pub fn tick(&mut self, dt_s: f64) {
        // A loop that plays the clip owns its clock ([`ControlLoop::playhead`], taken in
        // [`WorkbenchState::update`]): the playhead moves with the robot's time.
        if !self.control.as_ref().is_some_and(ControlLoop::plays_clip) {
            let d = self.duration_s();
            self.playback.advance(dt_s, d);
        }
        self.refresh_pose();
    }

    /// What *learn this walk* would learn from now: the live stream's last
    /// [`mimic_core::primitives::LEARN_THIS_WALK_S`] while one is open, else the loaded clip up to the
    /// playhead ([`crate::learn::clip_stretch_s`]): `(clip, t0_s, t1_s, description)`. Copies the
    /// motion: call it to learn, [`Self::walk_to_learn_description`] to show it.
    pub fn walk_to_learn(&self) -> Option<(HumanClip, f64, f64, String)> {
        if let Some(clip) = self.live.as_ref().and_then(LiveStream::recent_clip) {
            let d = clip.duration_s();
            let from = live_stretch_description(d, &clip.meta.source);
            return Some((clip, 0.0, d, from));
        }
        let (loaded, t0, t1, from) = self.clip_stretch_to_learn()?;
        Some((HumanClip::clone(&loaded.clip), t0, t1, from))
    }

    /// What [`Self::walk_to_learn`] would learn from, said without copying the motion (the
    /// panel shows it every frame).
    pub fn walk_to_learn_description(&self) -> Option<String> {
        if let Some(l) = self.live.as_ref() {
            if let Some(d) = l.recent_span_s() {
                return Some(live_stretch_description(d, &l.url));
            }
        }
        self.clip_stretch_to_learn().map(|(_, _, _, from)| from)
    }

    /// The loaded clip, the stretch of it *learn this walk* takes and its description.
    fn clip_stretch_to_learn(&self) -> Option<(&LoadedClip, f64, f64, String)> {
        let loaded = self.loaded.as_ref()?;
        let (t0, t1) = crate::learn::clip_stretch_s(loaded.clip.duration_s(), self.playback.t_s);
        let name = loaded.path.file_name().map_or_else(
            || loaded.path.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        Some((
            loaded,
            t0,
            t1,
            format!("{name} from {t0:.1} s to {t1:.1} s"),
        ))
    }

    /// Starts *learn this walk* on [`Self::walk_to_learn`] (nothing to learn from: says so).
    pub fn learn_this_walk(&mut self) {
        if self.learn.busy() {
            return;
        }
        match self.walk_to_learn() {
            Some((clip, t0, t1, from)) => self.learn.start(clip, t0, t1, from),
            None => self.learn.error = Some("no clip or live stream to learn from".to_owned()),
        }
    }

    /// Adds a learned walk to the primitive database (in place of one of its name) and runs
    /// the analysis again with it.
    fn take_learned(&mut self, learned: crate::learn::Learned) {
        let db = match self.database.as_deref() {
            Some(db) => db.with_primitive(learned.model),
            None => PrimitiveDatabase::new(vec![learned.model]),
        };
        match db {
            Ok(db) => {
                self.database = Some(Arc::new(db));
                self.database_error = None;
                self.start_analysis();
            }
            Err(e) => self.learn.error = Some(e.to_string()),
        }
    }

    /// Blocks until a running *learn this walk* answers and takes its walk (tests, scripts).
    pub fn wait_for_learning(&mut self) {
        if let Some(l) = self.learn.wait() {
            self.take_learned(l);
        }
    }

    /// Where *save* writes a learned walk: the session's `models/` folder, else
    /// `sessions/learned/` of the repository.
    pub fn learned_walk_dir(&self) -> PathBuf {
        match self.session_dir() {
            Some(dir) => dir.join("models"),
            None => repo_root().join("sessions/learned"),
        }
    }

    /// Saves the last learned walk into [`Self::learned_walk_dir`].
    ///
    /// # Errors
    /// Nothing learned, or the file could not be written.
    pub fn save_learned_walk(&mut self) -> Result<PathBuf, crate::learn::LearnError> {
        let dir = self.learned_walk_dir();
        let r = self.learn.save(&dir);
        if let Err(e) = &r {
            self.learn.error = Some(e.to_string());
        }
        r
    }

    /// Once per UI frame: takes a finished analysis and everything the loop sent (never
    /// blocks), passes the playhead to the loop, and updates the robot pose.
    pub fn update(&mut self) {
        if let Some(a) = self.analysis_job.as_ref().and_then(AnalysisJob::try_take) {
            self.take_analysis(a);
        }
        if let Some(l) = self.learn.poll() {
            self.take_learned(l);
        }
        self.drain_loop();
        if let Some(c) = self.control.as_ref() {
            let p = &self.playback;
            c.set_transport(p.playing, p.speed, p.looping);
            if c.plays_clip() {
                if let Some(t) = c.playhead() {
                    if t != self.playback.t_s {
                        self.playback.t_s = t;
                        self.refresh_pose();
                    }
                }
            }
        }
        if self
            .live
            .as_mut()
            .is_some_and(|l| l.poll(std::time::Instant::now()))
        {
            self.refresh_pose();
        } else {
            self.refresh_robot_pose();
        }
    }

    /// Opens a live MVN stream at `url` (`mvn://HOST:PORT`): it becomes the human pose and,
    /// from its next tick, the running loop's input (a loop started later takes it too).
    /// A stream already open is closed first.
    pub fn start_live(&mut self, url: &str) -> Result<(), StateError> {
        self.stop_live();
        match LiveStream::start(url) {
            Ok(l) => {
                if let (Some(c), Some(src)) = (self.control.as_ref(), l.loop_source()) {
                    c.set_live(src);
                }
                self.live_url = l.url.clone();
                self.live = Some(l);
                self.live_error = None;
                Ok(())
            }
            Err(e) => {
                self.live_error = Some(e.to_string());
                Err(e.into())
            }
        }
    }

    /// Closes the live stream; the loop goes back to the clip at the playhead.
    pub fn stop_live(&mut self) {
        let Some(mut l) = self.live.take() else {
            return;
        };
        l.stop();
        if let (Some(c), Some(loaded)) = (self.control.as_ref(), self.loaded.as_ref()) {
            c.set_clip(Arc::clone(&loaded.clip), loaded.playback());
        }
        self.refresh_pose();
    }

    /// Moves the parameter buffer onto `backend`'s robot layer (the session's and the
    /// user's changes stay).
    fn layer_params_for(&mut self, backend: &Backend) -> Result<(), StateError> {
        if *backend == self.params_backend {
            return Ok(());
        }
        let from = robot_params(&self.params_backend)?;
        let onto = robot_params(backend)?;
        let err = |source| StateError::RobotLayer {
            backend: backend.clone(),
            source,
        };
        let applied = self.params.applied.rebased(&from, &onto).map_err(err)?;
        let edit = self.params.edit.rebased(&from, &onto).unwrap_or(applied);
        self.params = ParamBuffer {
            edit,
            applied,
            defaults: onto,
        };
        self.params_backend = backend.clone();
        Ok(())
    }

    fn drain_loop(&mut self) {
        let Some(c) = self.control.as_mut() else {
            return;
        };
        let remote = matches!(c.target, LoopTarget::Remote(_));
        let mut telemetry = std::mem::take(&mut self.telemetry_scratch);
        let mut events = std::mem::take(&mut self.events_scratch);
        telemetry.clear();
        events.clear();
        c.drain(&mut telemetry, &mut events);
        for t in &telemetry {
            self.traces.push_telemetry(t.time_s, t);
        }
        if let Some(log) = self.telemetry_log.as_mut() {
            log.extend_from_slice(&telemetry);
        }
        let v = &mut self.loop_view;
        for t in &telemetry {
            if let Some(w) = t.world_from_torso {
                let up = w.rotation * mimic_core::spatial::Vec3::z();
                v.max_torso_tilt_rad = v.max_torso_tilt_rad.max(up.z.clamp(-1.0, 1.0).acos());
            }
        }
        v.received += telemetry.len() as u64;
        if let Some(t) = telemetry.last() {
            v.latest = Some(*t);
        }
        let now = v.latest.map_or(0.0, |t| t.time_s);
        for e in events.drain(..) {
            match e {
                LoopEvent::Safety(ev) => {
                    let joint = ev
                        .joint
                        .and_then(|j| mimic_core::robot::LOLA_JOINT_NAMES.get(j))
                        .map(|n| format!(" ({n})"))
                        .unwrap_or_default();
                    v.push_event(ev.time_s, format!("{}{joint}", ev.kind.name()));
                }
                LoopEvent::Params { tick, params } => {
                    if v.params_applied.len() >= 64 {
                        v.params_applied.pop_front();
                    }
                    v.params_applied.push_back((tick, params));
                    // A remote robot runs its own parameter files: without edits pending,
                    // the panel shows what the robot runs.
                    if remote && self.params.edit == self.params.applied {
                        self.params.edit = params;
                        self.params.applied = params;
                    }
                }
                LoopEvent::Refused { reason } => {
                    let text = format!("the robot refused the snapshot: {reason}");
                    v.push_event(now, text.clone());
                    v.error = Some(text);
                }
                LoopEvent::Finished {
                    error,
                    report,
                    steps,
                } => {
                    let text = match (&error, &report) {
                        (Some(m), _) => format!("loop failed: {m}"),
                        (None, Some(r)) => format!("loop stopped after {} ticks", r.ticks),
                        (None, None) => "loop stopped".to_owned(),
                    };
                    v.error = error;
                    v.push_event(now, text);
                    v.finished = Some((report, steps));
                }
            }
        }
        self.telemetry_scratch = telemetry;
        self.events_scratch = events;
    }

    /// Starts the control loop on `backend` with the applied parameters, imitating the
    /// loaded clip at the playhead. A loop already running is stopped first.
    pub fn start_loop(&mut self, target: impl Into<LoopTarget>) -> Result<(), StateError> {
        let target = target.into();
        self.stop_loop();
        self.layer_params_for(&target.params_backend())?;
        let c = match &target {
            LoopTarget::Local(backend) => self.start_local(backend.clone())?,
            LoopTarget::Remote(addr) => ControlLoop::start_remote(*addr, self.params.applied)?,
        };
        self.control = Some(c);
        self.backend_choice = target;
        self.loop_view = LoopView {
            stiffness_requested: true,
            ..LoopView::default()
        };
        self.traces.clear();
        if let Some(log) = self.telemetry_log.as_mut() {
            log.clear();
        }
        Ok(())
    }

    fn start_local(&mut self, backend: Backend) -> Result<ControlLoop, StateError> {
        let input = match self.live.as_ref().and_then(LiveStream::loop_source) {
            Some(src) => Some(InputChoice::Live(Box::new(src))),
            None => self
                .loaded
                .as_ref()
                .map(|l| InputChoice::Clip(Arc::clone(&l.clip), l.playback())),
        };
        Ok(ControlLoop::start(
            backend,
            self.params.applied,
            input,
            self.playback.t_s,
            self.database.clone(),
        )?)
    }

    /// Shows a finished synchronous run of the simulated loop (`control::simulate_to`):
    /// its traces (on the clip clock) and its last tick's command as the robot pose.
    pub fn show_simulated_run(&mut self, run: &[Telemetry]) {
        self.traces.clear();
        for t in run {
            self.traces
                .push_telemetry(t.clip_t_s.unwrap_or(t.time_s), t);
        }
        self.loop_view.latest = run.last().copied();
        self.pinned_tick = run.last().copied();
        self.refresh_robot_pose();
    }

    /// Stops the control loop (waits for its thread).
    pub fn stop_loop(&mut self) {
        if let Some(mut c) = self.control.take() {
            c.stop();
            self.control = Some(c);
            self.drain_loop();
            self.control = None;
        }
        if let Some(r) = self.robot.as_mut() {
            r.world_from_torso = None;
        }
        self.refresh_robot_pose();
    }

    /// Sends an operator request to the running loop.
    pub fn operator_request(&mut self, request: OperatorRequest) {
        let v = &mut self.loop_view;
        match request {
            OperatorRequest::StiffnessOn => v.stiffness_requested = true,
            OperatorRequest::StiffnessOff => v.stiffness_requested = false,
            OperatorRequest::EmergencyStop => {
                v.emergency_stop = true;
                v.stiffness_requested = false;
            }
            OperatorRequest::ClearEmergencyStop => v.emergency_stop = false,
            OperatorRequest::ResetFall => {}
        }
        if let Some(c) = self.control.as_ref() {
            c.request(request);
        }
    }

    /// Samples the human (the live stream's latest frame, else the clip at the playhead)
    /// and moves following cameras.
    pub fn refresh_pose(&mut self) {
        self.human_frame = match self.live.as_ref().and_then(LiveStream::frame) {
            Some(f) => Some(f.clone()),
            None => self
                .loaded
                .as_ref()
                .and_then(|l| l.clip.sample(self.playback.t_s)),
        };
        if let Some(p) = self
            .human_frame
            .as_ref()
            .and_then(|f| f.position(Segment::Pelvis))
        {
            let cam = &mut self.cameras[0];
            if cam.follow {
                cam.target_in_world =
                    glam::Vec3::new(p.x as f32, p.y as f32, cam.target_in_world.z);
            }
        }
        self.refresh_robot_pose();
    }

    /// Sets the robot's pose: the loop's last command while playing, else the retargeted
    /// pose at the playhead, else neutral.
    pub fn refresh_robot_pose(&mut self) {
        let loop_robot = self.viewing_loop_robot();
        let Some(r) = self.robot.as_mut() else {
            return;
        };
        let live = self
            .loop_view
            .latest
            .filter(|_| self.control.is_some() && (self.playback.playing || self.live.is_some()))
            .or(self.pinned_tick)
            .filter(|_| loop_robot);
        match live {
            Some(t) => {
                r.world_from_torso = t.world_from_torso;
                r.set_lola_joints(&t.command_rad, PoseSource::LoopCommand);
            }
            None => match self
                .analysis
                .retargeted
                .as_ref()
                .and_then(|c| c.at(self.playback.t_s))
            {
                Some(q) => {
                    r.world_from_torso = None;
                    r.set_model_joints(q, PoseSource::Retargeted);
                }
                None => {
                    r.world_from_torso = None;
                    r.set_neutral();
                }
            },
        }
        let c = r.centre_in_world();
        let cam = &mut self.cameras[1];
        if cam.follow {
            cam.target_in_world = glam::Vec3::new(c[0], c[1], cam.target_in_world.z);
        }
    }

    /// Frames the cameras on the loaded human and the robot.
    pub fn frame_cameras(&mut self) {
        let h = self.loaded.as_ref().map_or(1.8, |l| l.height_m) as f32;
        let mut cam = OrbitCamera::framing(glam::Vec3::new(0.0, 0.0, 0.5 * h), h);
        if let Some(f) = self.loaded.as_ref().and_then(|l| l.clip.frames.first()) {
            // Look at the walker from its side: perpendicular to the pelvis heading.
            if let Some(pose) = f.pose(Segment::Pelvis) {
                let heading = mimic_core::spatial::heading_rad(&pose.rotation) as f32;
                cam.yaw_rad = heading + 1.2;
            }
        }
        self.cameras[0] = cam;
        let rh = self.robot.as_ref().map_or(0.58, |r| r.height_m) as f32;
        let mut rcam = OrbitCamera::framing(glam::Vec3::new(0.0, 0.0, 0.5 * rh), rh);
        rcam.yaw_rad = cam.yaw_rad;
        self.cameras[1] = rcam;
        self.refresh_pose();
    }

    /// Applies the edited parameters when they are valid: recomputes the observed stance
    /// track (when the stance parameters changed) and sends the snapshot to the running
    /// loop. Invalid edits are refused (`params_error` says why; nothing changes).
    pub fn apply_params(&mut self) {
        let edit = self.params.edit;
        if let Err(e) = edit.validate() {
            self.params_error = Some(e.to_string());
            return;
        }
        if let Some(c) = self.control.as_ref() {
            let ticks = c.ticks();
            if let Err(e) = c.send_params(edit) {
                self.params_error = Some(e);
                return;
            }
            self.loop_view.last_send_tick = Some(ticks);
        }
        self.params_error = None;
        let stance_changed = edit.stance != self.params.applied.stance;
        self.params.applied = edit;
        if stance_changed {
            if let Some(l) = self.loaded.as_mut() {
                l.observed = estimate_clip(&l.clip, &self.params.applied.stance);
            }
        }
    }

    /// Writes the applied parameters into the session folder's [`SESSION_PARAMS_FILE`]
    /// (only when asked: the UI's "save to session"). The file is written to a temporary
    /// name in the same folder and renamed over the old one, so a failure leaves the old
    /// file intact.
    pub fn save_params_to_session(&mut self) -> Result<PathBuf, StateError> {
        let dir = self
            .session_dir()
            .map(Path::to_path_buf)
            .ok_or(StateError::NotASession)?;
        let result = write_params_file(&dir, &self.params.applied, &self.params.defaults);
        self.save_status = Some(match &result {
            Ok(p) => Ok(p.clone()),
            Err(e) => Err(e.to_string()),
        });
        result
    }
}

/// Writes `params` as `dir/params.toml` through `dir/params.toml.tmp` and a rename: only
/// the values that differ from `base` (the defaults with the robot layer), so a layer
/// the simulator needs never becomes part of a session that later runs on a robot.
pub fn write_params_file(
    dir: &Path,
    params: &RuntimeParams,
    base: &RuntimeParams,
) -> Result<PathBuf, StateError> {
    use std::io::Write;
    let path = dir.join(SESSION_PARAMS_FILE);
    let err = |message: String| StateError::SaveParams {
        path: path.display().to_string(),
        message,
    };
    params.validate().map_err(|e| err(e.to_string()))?;
    let layer = params.layer_over(base).map_err(|e| err(e.to_string()))?;
    let body = toml::to_string(&layer).map_err(|e| err(e.to_string()))?;
    let text = format!(
        "# Runtime parameters saved by the Mimic workbench: the values changed over the defaults\n\
         # (a layer over session.toml's [params]).\n{body}"
    );
    let tmp = dir.join(format!("{SESSION_PARAMS_FILE}.tmp"));
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.sync_all()?;
        Ok(())
    };
    if let Err(e) = write() {
        let _ = std::fs::remove_file(&tmp);
        return Err(err(e.to_string()));
    }
    if let Err(e) = std::fs::rename(&tmp, &path) {
        let _ = std::fs::remove_file(&tmp);
        return Err(err(e.to_string()));
    }
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn playback_loops_and_stops() {
        let mut p = Playback {
            playing: true,
            ..Playback::default()
        };
        p.advance(1.5, 1.0);
        assert!((p.t_s - 0.5).abs() < 1e-9);
        p.looping = false;
        p.advance(1.0, 1.0);
        assert_eq!(p.t_s, 1.0);
        assert!(!p.playing);
        p.seek(-3.0, 1.0);
        assert_eq!(p.t_s, 0.0);
    }

    #[test]
    fn frame_index_is_last_at_or_before() {
        let t = [0.0, 0.1, 0.2];
        assert_eq!(frame_index(&t, -1.0), Some(0));
        assert_eq!(frame_index(&t, 0.15), Some(1));
        assert_eq!(frame_index(&t, 0.2), Some(2));
        assert_eq!(frame_index(&t, 9.0), Some(2));
        assert_eq!(frame_index(&[], 0.0), None);
    }

    #[test]
    fn trace_keeps_capacity() {
        let mut tr = Trace::default();
        for i in 0..(Trace::CAPACITY + 10) {
            tr.push(i as f64, [0.0; 3]);
        }
        assert_eq!(tr.points.len(), Trace::CAPACITY);
        assert_eq!(tr.points.front().map(|p| p[0]), Some(10.0));
    }

    #[test]
    fn params_reset_and_dirty() {
        let mut b = ParamBuffer::default();
        b.edit.stance.height_threshold_m = 0.2;
        assert!(b.dirty());
        b.reset_to_defaults();
        assert!(!b.dirty());
    }

    #[test]
    fn session_without_clip_is_an_error() {
        let dir = std::env::temp_dir().join(format!("mimic-wb-session-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("session.toml"), "name = \"x\"\n").unwrap();
        assert!(matches!(
            session_clip_path(&dir),
            Err(StateError::SessionNoClip { .. })
        ));
        std::fs::write(
            dir.join("session.toml"),
            "clip = \"assets/mocap/cmu/subject07/07_01.bvh\"\n",
        )
        .unwrap();
        let p = session_clip_path(&dir).unwrap();
        assert!(p.exists(), "{}", p.display());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
