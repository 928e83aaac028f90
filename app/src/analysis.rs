//! Offline analysis of a loaded clip, computed once per clip on a background thread so
//! that scrubbing is a table look-up:
//! * **retargeting**: the core retargeter over the whole clip ([`retarget_clip`]) onto the
//!   viewed robot ([`ViewedRobot`]: NAO V50 with its shipped mapping, or any humanoid URDF
//!   with its automatic mapping): the robot pose for any playhead frame;
//! * **recognition and prediction**: the core [`Predictor`] run causally frame by frame over
//!   the clip (as the control loop would see it): per frame the window log-likelihood of
//!   every primitive, the recognised primitive, its Viterbi state, phase and velocity
//!   factor, the predicted stance changes and the predicted feature trajectory (GMR mean);
//! * the **predicted stance track**: at each frame time `t`, the stance that the prediction
//!   issued [`PREDICTION_LEAD_S`] earlier expected for `t` (the stance then, with the
//!   predicted changes up to `t` applied); its changes are the timeline's predicted markers;
//! * **GMR reproduction** of every primitive over one cycle (mean and sd of the features).
//!
//! The primitive database comes from `assets/models/*.json` (or a session's `model`).
//! Units: seconds, metres; features as in `mimic_core::primitives::features`.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver};
use std::sync::Arc;

use mimic_core::kinematics::RobotModel;
use mimic_core::mocap::skeleton::HumanClip;
use mimic_core::mocap::stance::{Stance, StanceChange, StanceParams, StanceTrack};
use mimic_core::primitives::{
    reproduce_primitive, PredictedChange, Predictor, PredictorOptions, PrimitiveDatabase,
    PrimitiveModel, Recognition, ReproducedTrajectory,
};
use mimic_core::retarget::mapping::{Mapping, MappingFile};
use mimic_core::retarget::retargeter::{
    choose_mapping, load_robot_with_warnings, retarget_clip, MappingChoice, RetargetOptions,
};

use crate::state::{frame_index, repo_root};

/// Lead of the predicted stance track, seconds.
pub const PREDICTION_LEAD_S: f64 = 0.5;

pub use mimic_core::primitives::BUNDLED_MODELS;

/// Errors of the offline analyses.
#[derive(Debug, thiserror::Error)]
pub enum AnalysisError {
    /// A primitive model, the database or the predictor.
    #[error(transparent)]
    Primitive(#[from] mimic_core::primitives::PrimitiveError),
    /// The robot model.
    #[error(transparent)]
    Kinematics(#[from] mimic_core::kinematics::KinematicsError),
    /// The NAO mapping.
    #[error(transparent)]
    Mapping(#[from] mimic_core::retarget::mapping::MappingError),
    /// Retargeting the clip.
    #[error(transparent)]
    Retarget(#[from] mimic_core::retarget::retargeter::RetargetError),
}

/// Loads the bundled primitive database (all compatible bundled models; at least walking).
pub fn load_bundled_database() -> Result<PrimitiveDatabase, AnalysisError> {
    let root = repo_root();
    let paths: Vec<PathBuf> = BUNDLED_MODELS.iter().map(|p| root.join(p)).collect();
    load_database(&paths)
}

/// Loads the primitive models of `paths` as one database; models incompatible with the
/// first are left out.
pub fn load_database(paths: &[PathBuf]) -> Result<PrimitiveDatabase, AnalysisError> {
    let mut models: Vec<PrimitiveModel> = Vec::with_capacity(paths.len());
    let mut first_error = None;
    for p in paths {
        match PrimitiveModel::load(p) {
            Ok(m) => {
                let mut trial = models.clone();
                trial.push(m.clone());
                if PrimitiveDatabase::new(trial).is_ok() {
                    models.push(m);
                }
            }
            Err(e) => {
                first_error.get_or_insert(e);
            }
        }
    }
    PrimitiveDatabase::new(models).map_err(|e| first_error.unwrap_or(e).into())
}

/// One frame of the predictor's output.
#[derive(Clone, Debug, PartialEq)]
pub struct FramePrediction {
    pub t_s: f64,
    /// Whether the predictor accepted the frame.
    pub valid: bool,
    pub primitive: usize,
    pub state: usize,
    pub phase_s: f64,
    pub velocity_factor: f64,
    pub stance: Stance,
    /// Window log-likelihood per primitive (database order).
    pub log_likelihoods: Vec<f64>,
    /// How well the recognised primitive explains the window (its recognition margin).
    pub recognition: Recognition,
    /// Predicted stance changes, in time order.
    pub changes: Vec<PredictedChange>,
}

/// The predictor over a clip.
#[derive(Clone, Debug)]
pub struct HmmAnalysis {
    pub db: Arc<PrimitiveDatabase>,
    pub names: Vec<String>,
    pub frames: Vec<FramePrediction>,
    /// Predicted feature trajectories, `frames × steps × dim` (f32).
    pub trajectories: Vec<f32>,
    pub steps: usize,
    pub dim: usize,
    pub trajectory_dt_s: f64,
    /// Predicted stance track with [`PREDICTION_LEAD_S`] lead.
    pub predicted: StanceTrack,
    /// GMR reproduction of each primitive over one cycle.
    pub reproductions: Vec<Option<ReproducedTrajectory>>,
}

impl HmmAnalysis {
    /// Index of the frame at or before `t_s`.
    pub fn frame_at(&self, t_s: f64) -> Option<usize> {
        let i = self.frames.partition_point(|f| f.t_s <= t_s);
        i.checked_sub(1).or(if self.frames.is_empty() {
            None
        } else {
            Some(0)
        })
    }

    /// The prediction at the playhead.
    pub fn at(&self, t_s: f64) -> Option<&FramePrediction> {
        self.frames.get(self.frame_at(t_s)?)
    }

    /// The predicted feature trajectory of frame `i` (`steps` rows of `dim`).
    pub fn trajectory(&self, i: usize) -> Option<&[f32]> {
        let n = self.steps * self.dim;
        self.trajectories.get(i * n..(i + 1) * n)
    }
}

/// The retargeted robot joints over a clip (model order).
#[derive(Clone, Debug)]
pub struct RetargetedClip {
    pub t_s: Vec<f64>,
    pub dof: usize,
    pub positions: Vec<f64>,
}

impl RetargetedClip {
    /// Joint positions of the frame at or before `t_s`.
    pub fn at(&self, t_s: f64) -> Option<&[f64]> {
        let i = frame_index(&self.t_s, t_s)?;
        self.positions.get(i * self.dof..(i + 1) * self.dof)
    }
}

/// Everything computed for one clip.
#[derive(Clone, Debug, Default)]
pub struct ClipAnalysis {
    pub retargeted: Option<RetargetedClip>,
    pub retarget_error: Option<String>,
    pub hmm: Option<Arc<HmmAnalysis>>,
    pub hmm_error: Option<String>,
}

/// The robot the 3D view shows: NAO V50 (the control loop's robot) or another humanoid,
/// which is retargeted kinematically.
#[derive(Clone, Debug)]
pub struct ViewedRobot {
    /// Its URDF (`None`: the embedded NAO V50).
    pub path: Option<PathBuf>,
    /// Its kinematics (stated default limits where the URDF has none).
    pub model: RobotModel,
    /// The mapping: NAO's and OP3's shipped ones, else the automatic one.
    pub mapping: Mapping,
    /// Which mapping (`shipped:…` or `auto`).
    pub mapping_name: String,
    /// What loading changed (limits the URDF lacks).
    pub warnings: Vec<String>,
}

impl ViewedRobot {
    /// NAO V50 with its shipped mapping.
    pub fn nao() -> Result<ViewedRobot, AnalysisError> {
        let model = RobotModel::nao_v50()?;
        let mapping = MappingFile::nao().and_then(|f| f.resolve(&model))?;
        Ok(ViewedRobot {
            path: None,
            model,
            mapping,
            mapping_name: "shipped:assets/mappings/nao.toml".to_owned(),
            warnings: Vec::new(),
        })
    }

    /// A humanoid URDF with its default mapping (shipped for NAO and OP3, else automatic).
    pub fn load(path: &Path) -> Result<ViewedRobot, AnalysisError> {
        let (model, warnings) = load_robot_with_warnings(Some(path))?;
        let (file, mapping_name) = choose_mapping(&model, MappingChoice::Default)?;
        let mapping = file.resolve(&model)?;
        Ok(ViewedRobot {
            path: Some(path.to_owned()),
            model,
            mapping,
            mapping_name,
            warnings,
        })
    }

    /// Whether this is the control loop's robot (the embedded NAO).
    pub fn is_loop_robot(&self) -> bool {
        self.path.is_none()
    }
}

/// The humanoid URDFs shipped in `assets/robots/`, sorted.
pub fn shipped_robots() -> Vec<PathBuf> {
    let dir = repo_root().join("assets/robots");
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| {
            d.filter_map(Result::ok)
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "urdf"))
                .collect()
        })
        .unwrap_or_default();
    out.sort();
    out
}

/// Retargets a whole clip onto `robot`.
pub fn retarget_whole_clip(
    clip: &HumanClip,
    stance: &StanceParams,
    robot: &ViewedRobot,
) -> Result<RetargetedClip, AnalysisError> {
    let options = RetargetOptions {
        stance: *stance,
        ..RetargetOptions::default()
    };
    let out = retarget_clip(
        &robot.model,
        &robot.mapping,
        &robot.mapping_name,
        clip,
        &options,
    )?;
    Ok(RetargetedClip {
        t_s: out.trajectory.t_s,
        dof: robot.model.dof(),
        positions: out.trajectory.positions,
    })
}

/// Runs the predictor over a clip (see the module docs).
pub fn predict_clip(
    db: &Arc<PrimitiveDatabase>,
    clip: &HumanClip,
) -> Result<HmmAnalysis, AnalysisError> {
    let rate = if clip.rate_hz > 0.0 {
        clip.rate_hz
    } else {
        100.0
    };
    let opts = PredictorOptions::default();
    let mut pred = Predictor::new(PrimitiveDatabase::clone(db), rate, opts)?;
    let dim = db.primitives().first().map_or(0, PrimitiveModel::dim);
    let mut frames = Vec::with_capacity(clip.frames.len());
    let mut trajectories: Vec<f32> = Vec::new();
    let mut steps = 0;
    let mut dt = opts.trajectory_dt_s;
    for f in &clip.frames {
        match pred.step(f) {
            Ok(p) => {
                steps = p.trajectory_steps;
                dt = p.trajectory_dt_s;
                if trajectories.is_empty() {
                    trajectories.reserve(clip.frames.len() * steps * dim);
                }
                // Frames before the first valid one were padded with zeros below.
                let want = frames.len() * steps * dim;
                trajectories.resize(want, 0.0);
                trajectories.extend(p.trajectory.iter().take(steps * dim).map(|v| *v as f32));
                frames.push(FramePrediction {
                    t_s: f.t_s,
                    valid: true,
                    primitive: p.primitive,
                    state: p.state,
                    phase_s: p.phase_s,
                    velocity_factor: p.velocity_factor,
                    stance: p.stance,
                    log_likelihoods: p.log_likelihoods.clone(),
                    recognition: p.recognition,
                    changes: p.changes.clone(),
                });
            }
            Err(_) => {
                let last = frames.last().cloned();
                frames.push(match last {
                    Some(mut l) => {
                        l.t_s = f.t_s;
                        l.valid = false;
                        l
                    }
                    None => FramePrediction {
                        t_s: f.t_s,
                        valid: false,
                        primitive: 0,
                        state: 0,
                        phase_s: 0.0,
                        velocity_factor: 1.0,
                        stance: Stance::DS,
                        log_likelihoods: vec![f64::NEG_INFINITY; db.len()],
                        recognition: Recognition::Filling,
                        changes: Vec::new(),
                    },
                });
            }
        }
    }
    trajectories.resize(frames.len() * steps * dim, 0.0);
    let predicted = predicted_track(&frames, PREDICTION_LEAD_S);
    let reproductions = db
        .primitives()
        .iter()
        .map(|p| reproduce_primitive(p, p.period_s(), None).ok())
        .collect();
    Ok(HmmAnalysis {
        names: db
            .primitives()
            .iter()
            .map(|p| p.name().to_owned())
            .collect(),
        db: Arc::clone(db),
        frames,
        trajectories,
        steps,
        dim,
        trajectory_dt_s: dt,
        predicted,
        reproductions,
    })
}

/// The stance expected at each frame time by the prediction issued `lead_s` earlier.
pub fn predicted_track(frames: &[FramePrediction], lead_s: f64) -> StanceTrack {
    let mut track = StanceTrack {
        t_s: Vec::with_capacity(frames.len()),
        stance: Vec::with_capacity(frames.len()),
        support: Vec::with_capacity(frames.len()),
        changes: Vec::new(),
    };
    let mut prev: Option<Stance> = None;
    for f in frames {
        let t = f.t_s;
        let issue = frames.partition_point(|g| g.t_s <= t - lead_s + 1e-9);
        let stance = match issue.checked_sub(1).and_then(|i| frames.get(i)) {
            Some(p) if p.valid => {
                let mut s = p.stance;
                for c in &p.changes {
                    if c.t_s <= t {
                        s = c.to;
                    }
                }
                s
            }
            _ => f.stance,
        };
        if let Some(before) = prev {
            if before != stance {
                track.changes.push(StanceChange {
                    t_s: t,
                    from: before,
                    to: stance,
                });
            }
        }
        prev = Some(stance);
        track.t_s.push(t);
        track.stance.push(stance);
        track.support.push(match stance {
            Stance::DS => [true, true],
            Stance::LS => [true, false],
            Stance::RS => [false, true],
        });
    }
    track
}

/// A background job computing a [`ClipAnalysis`].
#[derive(Debug)]
pub struct AnalysisJob {
    /// The clip the job is for.
    pub path: PathBuf,
    rx: Receiver<ClipAnalysis>,
}

impl AnalysisJob {
    /// Starts the analysis of `clip` on a background thread.
    pub fn spawn(
        path: &Path,
        clip: Arc<HumanClip>,
        stance: StanceParams,
        db: Option<Arc<PrimitiveDatabase>>,
        robot: Arc<ViewedRobot>,
    ) -> AnalysisJob {
        let (tx, rx) = mpsc::channel();
        let job = move || {
            let mut a = ClipAnalysis::default();
            match retarget_whole_clip(&clip, &stance, &robot) {
                Ok(r) => a.retargeted = Some(r),
                Err(e) => a.retarget_error = Some(e.to_string()),
            }
            match db.as_ref() {
                Some(db) => match predict_clip(db, &clip) {
                    Ok(h) => a.hmm = Some(Arc::new(h)),
                    Err(e) => a.hmm_error = Some(e.to_string()),
                },
                None => a.hmm_error = Some("no primitive model loaded".to_owned()),
            }
            let _ = tx.send(a);
        };
        if let Err(e) = std::thread::Builder::new()
            .name("mimic-analysis".into())
            .spawn(job)
        {
            tracing_fallback(&e.to_string());
        }
        AnalysisJob {
            path: path.to_path_buf(),
            rx,
        }
    }

    /// The result, if it is ready (never blocks).
    pub fn try_take(&self) -> Option<ClipAnalysis> {
        self.rx.try_recv().ok()
    }

    /// Waits for the result (tests, headless snapshots).
    pub fn wait(&self) -> Option<ClipAnalysis> {
        self.rx.recv().ok()
    }
}

fn tracing_fallback(message: &str) {
    eprintln!("mimic-workbench: cannot start the analysis thread: {message}");
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(t: f64, stance: Stance, changes: &[(f64, Stance, Stance)]) -> FramePrediction {
        FramePrediction {
            t_s: t,
            valid: true,
            primitive: 0,
            state: 0,
            phase_s: 0.0,
            velocity_factor: 1.0,
            stance,
            log_likelihoods: vec![0.0],
            recognition: Recognition::Filling,
            changes: changes
                .iter()
                .map(|(tc, from, to)| PredictedChange {
                    t_s: *tc,
                    ahead_s: tc - t,
                    from: *from,
                    to: *to,
                })
                .collect(),
        }
    }

    #[test]
    fn predicted_track_uses_the_prediction_issued_a_lead_earlier() {
        // Frames every 0.1 s; the prediction at 0.0 s says DS→LS at 0.55 s; later ones
        // say 0.75 s (a changed mind).
        let mut frames = vec![frame(0.0, Stance::DS, &[(0.55, Stance::DS, Stance::LS)])];
        for k in 1..12 {
            frames.push(frame(
                f64::from(k) * 0.1,
                Stance::DS,
                &[(0.75, Stance::DS, Stance::LS)],
            ));
        }
        let track = predicted_track(&frames, 0.5);
        // At 0.6 s the prediction issued at 0.1 s (0.75 s) holds: still DS.
        assert_eq!(track.stance[6], Stance::DS);
        // At 0.8 s the prediction from 0.3 s: LS.
        assert_eq!(track.stance[8], Stance::LS);
        assert_eq!(track.changes.len(), 1);
        assert!((track.changes[0].t_s - 0.8).abs() < 1e-9);
        assert_eq!(track.support[8], [true, false]);
    }
}
