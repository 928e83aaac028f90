//! UI-independent workbench state: the loaded clip and its stance tracks, the playhead,
//! selection, view layout and cameras, the parameter edit buffer, traces. Nothing here
//! depends on egui, so tests drive it directly and panels only read and edit it.
//!
//! Times are seconds from the start of the clip; positions metres, world Z up.

use std::path::{Path, PathBuf};

use mimic_core::mocap::load::load_clip;
use mimic_core::mocap::skeleton::{HumanClip, HumanFrame, Segment};
use mimic_core::mocap::stance::{estimate_clip, Stance, StanceParams, StanceTrack};
use thiserror::Error;

use crate::robot_view::RobotView;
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
}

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
    pub clip: HumanClip,
    /// Stance estimated from the motion with the current parameters.
    pub observed: StanceTrack,
    /// Stance from the source's own contact flags (MVNX `footContacts`), when present.
    pub ground_truth: Option<Vec<Stance>>,
    /// Standing height estimate (max head height over the clip), metres.
    pub height_m: f64,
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
        Ok(LoadedClip {
            path: path.to_path_buf(),
            clip,
            observed,
            ground_truth,
            height_m,
        })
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
}

impl Default for Playback {
    fn default() -> Self {
        Playback {
            t_s: 0.0,
            playing: false,
            speed: 1.0,
            looping: true,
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
        if self.t_s > duration_s {
            if self.looping {
                self.t_s %= duration_s;
            } else {
                self.t_s = duration_s;
                self.playing = false;
            }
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

/// Parameter edit buffer: what the panel edits, and the defaults to reset to.
#[derive(Copy, Clone, Debug, PartialEq, Default)]
pub struct ParamBuffer {
    pub stance: StanceParams,
    /// Parameters the stance tracks were last computed with.
    pub applied_stance: StanceParams,
}

impl ParamBuffer {
    /// Puts every parameter back to its default.
    pub fn reset_to_defaults(&mut self) {
        self.stance = StanceParams::default();
    }

    /// Whether the edits differ from what was applied.
    pub fn dirty(&self) -> bool {
        self.stance != self.applied_stance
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

/// Balance traces of the robot; filled by the runtime when one runs (empty otherwise).
#[derive(Clone, Debug, Default)]
pub struct Traces {
    pub zmp_desired: Trace,
    pub zmp_measured: Trace,
    pub com: Trace,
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
    /// Human pose at the playhead (refreshed by [`WorkbenchState::refresh_pose`]).
    pub human_frame: Option<HumanFrame>,
    pub traces: Traces,
    /// The robot model and its current link poses, when a robot model is available.
    pub robot: Option<RobotView>,
    /// Predicted stance track from an HMM model, when one is loaded.
    pub predicted: Option<StanceTrack>,
}

impl WorkbenchState {
    /// State for a source; a load failure is kept in `load_error` (the UI shows it).
    pub fn open(source: Source) -> WorkbenchState {
        let mut s = WorkbenchState {
            source: source.clone(),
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
            params: ParamBuffer::default(),
            human_frame: None,
            traces: Traces::default(),
            robot: RobotView::nao(),
            predicted: None,
        };
        s.reload();
        s
    }

    /// State with an already loaded clip (tests, headless tools).
    pub fn with_clip(path: &Path, clip: HumanClip) -> Result<WorkbenchState, StateError> {
        let mut s = WorkbenchState::open(Source::Clip(path.to_path_buf()));
        s.loaded = Some(LoadedClip::from_clip(path, clip, &s.params.applied_stance)?);
        s.load_error = None;
        s.refresh_pose();
        s.frame_cameras();
        Ok(s)
    }

    /// (Re)loads the source.
    pub fn reload(&mut self) {
        let result = match &self.source {
            Source::Clip(p) => {
                LoadedClip::load(&resolve_path(p, None), &self.params.applied_stance)
            }
            Source::Session(dir) => session_clip_path(dir)
                .and_then(|p| LoadedClip::load(&p, &self.params.applied_stance)),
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
        self.playback.t_s = 0.0;
        self.refresh_pose();
        self.frame_cameras();
    }

    /// Clip duration, 0 when nothing is loaded.
    pub fn duration_s(&self) -> f64 {
        self.loaded.as_ref().map_or(0.0, |l| l.clip.duration_s())
    }

    /// Moves the playhead and updates the pose.
    pub fn seek(&mut self, t_s: f64) {
        let d = self.duration_s();
        self.playback.seek(t_s, d);
        self.refresh_pose();
    }

    /// Advances playback by `dt_s` of wall time and updates the pose.
    pub fn tick(&mut self, dt_s: f64) {
        let d = self.duration_s();
        self.playback.advance(dt_s, d);
        self.refresh_pose();
    }

    /// Samples the human at the playhead and moves following cameras.
    pub fn refresh_pose(&mut self) {
        self.human_frame = self
            .loaded
            .as_ref()
            .and_then(|l| l.clip.sample(self.playback.t_s));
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
        if let Some(r) = self.robot.as_ref() {
            let c = r.centre_in_world();
            let cam = &mut self.cameras[1];
            if cam.follow {
                cam.target_in_world = glam::Vec3::new(c[0], c[1], cam.target_in_world.z);
            }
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

    /// Applies the edited parameters: recomputes the observed stance track.
    pub fn apply_params(&mut self) {
        self.params.applied_stance = self.params.stance;
        if let Some(l) = self.loaded.as_mut() {
            l.observed = estimate_clip(&l.clip, &self.params.applied_stance);
        }
    }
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
        b.stance.height_threshold_m = 0.2;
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
