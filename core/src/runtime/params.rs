//! Runtime parameters: one typed snapshot ([`RuntimeParams`]) of every gain and threshold
//! the tick uses, loaded in layers and swapped in live.
//!
//! * Layers: defaults → robot file → session file (each a TOML table; a later layer
//!   overrides the keys it names, tables merge key by key). Unknown keys are errors
//!   (`deny_unknown_fields`), missing keys keep the lower layer's value.
//! * Live change: a [`ParamsSender`] (UI thread, file watcher, test) sends whole snapshots
//!   over a `std::sync::mpsc` channel; the loop drains the channel at the start of each tick
//!   ([`ParamsReceiver::latest`]) and applies the newest one from that tick on. Receiving
//!   does not allocate on the loop side (the sender allocated the message); dropping the
//!   previous snapshot frees nothing on the heap (the struct is plain data).
//!
//! Units: seconds, radians, fractions; names carry them.

use std::path::{Path, PathBuf};
use std::sync::mpsc;

use serde::{Deserialize, Serialize};

use super::backend::Backend;
use super::pipeline::Mode;
use crate::balance::feedback::check_feedback_stability;
use crate::balance::filter::LowPass;
use crate::balance::BalanceParams;
use crate::imitation::{ControllerParams, ImitationParams};
use crate::mocap::stance::StanceParams;
use crate::retarget::retargeter::{RetargetError, RetargetTuning};

/// Errors of parameter loading.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    /// A parameter file could not be read.
    #[error("cannot read parameter file {}: {source}", file.display())]
    Read {
        /// The file.
        file: PathBuf,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A parameter file is not valid TOML or has unknown/mistyped keys.
    #[error("parameter file {}: {message}", file.display())]
    Parse {
        /// The file (or `<inline>`).
        file: PathBuf,
        /// Parser message (with line and key).
        message: String,
    },
    /// A value is out of range.
    #[error("parameter {field} = {value}: {reason}")]
    Invalid {
        /// Field path.
        field: &'static str,
        /// Value given.
        value: f64,
        /// What is wrong.
        reason: &'static str,
    },
}

/// Safety parameters that may change live (the limits and poses come from the robot model).
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyParams {
    /// Upper stiffness bound, `(0, 1]`.
    pub max_stiffness: f64,
    /// Stiffness ramp-up after start (s).
    pub stiffness_ramp_up_s: f64,
    /// Stiffness ramp-down after stop (s).
    pub stiffness_ramp_down_s: f64,
    /// Hold time after a mocap dropout (s).
    pub dropout_hold_s: f64,
    /// Blend time from the held pose to the stand pose (s).
    pub dropout_blend_s: f64,
    /// Blend time back to the controller after recovery (s).
    pub recovery_blend_s: f64,
    /// Stiffness in the stand pose.
    pub stand_stiffness: f64,
    /// Torso tilt beyond which the robot is falling (rad).
    pub fall_angle_threshold_rad: f64,
    /// Stiffness once fallen.
    pub fallen_stiffness: f64,
    /// The pose the robot goes to when the motion input is lost (after the hold and the
    /// blend): `stand` (knees bent 0.8 rad) or `crouch` (knees bent 2 rad, the hips 7.6 cm
    /// lower, the centre of mass over the soles; the real robot's layer).
    pub dropout_pose: SafePose,
}

/// The safe pose of the safety layer (see [`SafetyParams::dropout_pose`]).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SafePose {
    /// [`crate::robot::nao_stand_pose`].
    #[default]
    Stand,
    /// [`crate::robot::nao_crouch_pose`].
    Crouch,
}

impl Default for SafetyParams {
    fn default() -> Self {
        Self {
            max_stiffness: 1.0,
            stiffness_ramp_up_s: 1.0,
            stiffness_ramp_down_s: 1.0,
            dropout_hold_s: 0.1,
            dropout_blend_s: 1.0,
            recovery_blend_s: 0.5,
            stand_stiffness: 0.8,
            fall_angle_threshold_rad: 0.7,
            fallen_stiffness: 0.1,
            dropout_pose: SafePose::Stand,
        }
    }
}

/// Where the planner's predicted stance changes come from, as the mode of a simulated run
/// (`mimic simulate --prediction`, the rows of `mimic eval balance`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Prediction {
    /// Direct mode: no prediction, the reference delayed by the preview length.
    Off,
    /// Predict mode with the clip's own future stance changes (perfect predictor).
    Oracle,
    /// Predict mode with the HMM predictor of the primitive database given.
    #[value(name = "hmm", alias = "on")]
    Model,
}

impl Prediction {
    /// The pipeline mode and prediction source of this choice.
    pub fn mode(self) -> (Mode, PredictionSource) {
        match self {
            Prediction::Off => (Mode::Direct, PredictionSource::None),
            Prediction::Oracle => (Mode::Predict, PredictionSource::Oracle),
            Prediction::Model => (Mode::Predict, PredictionSource::Hmm),
        }
    }
}

/// Where predict mode's stance changes come from.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum PredictionSource {
    /// The primitives' online predictor (recognition, phase, the recognised primitive's
    /// coming stance changes).
    #[default]
    Hmm,
    /// The source's own future stance changes ([`crate::runtime::TickInput::oracle`]; a clip
    /// has them, a live stream has none): an upper bound for any predictor.
    Oracle,
    /// No prediction: the balance stage delays the reference by the preview length.
    None,
}

impl PredictionSource {
    /// Its name in parameter files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            PredictionSource::Hmm => "hmm",
            PredictionSource::Oracle => "oracle",
            PredictionSource::None => "none",
        }
    }
}

/// Every gain and threshold of the tick, as one snapshot.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeParams {
    /// A mocap frame older than this (s, local receive clock) means input dropout.
    pub input_timeout_s: f64,
    /// Stiffness requested for every joint while tracking, `[0, 1]` (the safety layer
    /// ramps and caps it).
    pub command_stiffness: f64,
    /// Gain applied to the retargeted joint offsets from the stand pose, `[0, 1]`
    /// (0: stand still, 1: full imitation).
    pub imitation_gain: f64,
    /// CLIK steps per tick.
    pub retarget_iterations: usize,
    /// CLIK steps on the first mocap frame (settling, once).
    pub settle_steps: usize,
    /// Compute-time budget of one tick (s); longer ticks count as deadline misses.
    pub deadline_s: f64,
    /// Mode requested by this snapshot (`direct`, `predict`, `reproduce`); absent keeps the
    /// mode in force (the one the run started with, or the last one requested). A snapshot
    /// asking for a mode the pipeline cannot run (no primitive model) is refused whole.
    pub mode: Option<Mode>,
    /// Predict mode: a predicted stance change due within this time (s) already sets the
    /// support foot handed to the mapping (0: the observed support only; the predictions
    /// still go to the output for the balance stage). `[0, 2]`.
    pub predict_lead_s: f64,
    /// Reproduce mode: index of the primitive (in the order the model files were given).
    pub reproduce_primitive: usize,
    /// Reproduce mode: phase speed relative to the learned cadence, `(0, 3]`.
    pub reproduce_speed: f64,
    /// Stance estimator parameters.
    pub stance: StanceParams,
    /// Safety layer parameters.
    pub safety: SafetyParams,
    /// Retargeting (CLIK damping and task weights), applied to the running retargeter.
    pub retarget: RetargetTuning,
    /// Balance parameters (preview length, feedback gains `K_p`/`K_c`, ZMP filter cut-off);
    /// carried in the snapshot for the balance stage and the workbench's ZMP display.
    pub balance: BalanceParams,
    /// The balanced imitation controller's own parameters (whole body, timed swing,
    /// footholds, foot-contact thresholds, servo compliance); read when the balance stage is
    /// built (the first mocap frame).
    pub controller: ControllerParams,
    /// Predict mode: where the predicted stance changes come from (`hmm`: the primitives'
    /// online predictor; `oracle`: the source's own future stance changes, which only a
    /// recorded clip has, for evaluation; `none`: no prediction, the robot lags by the
    /// preview length as in direct mode).
    pub prediction: PredictionSource,
    /// Expert option: copy the mapped pose kinematically, without the balance stage (a robot
    /// hanging in a harness, mapping studies). Off by default: every mode runs balanced.
    /// Read when the balance stage would be built (the first mocap frame).
    pub kinematic_only: bool,
    /// Predict mode checks its predictions against the human's observed lifts and falls
    /// back to the delayed reference while they are wrong ([`super::trust`]).
    pub prediction_check: super::trust::PredictionCheckParams,
    /// The start checklist of a real robot: battery, joint temperatures, chest button
    /// ([`crate::robot::preflight`]).
    pub preflight: crate::robot::preflight::PreflightParams,
}

impl Default for RuntimeParams {
    fn default() -> Self {
        Self {
            input_timeout_s: 0.05,
            command_stiffness: 0.8,
            imitation_gain: 1.0,
            retarget_iterations: 2,
            settle_steps: 200,
            deadline_s: 0.010,
            mode: None,
            predict_lead_s: 0.0,
            reproduce_primitive: 0,
            reproduce_speed: 1.0,
            stance: StanceParams::default(),
            safety: SafetyParams::default(),
            retarget: RetargetTuning::default(),
            balance: BalanceParams::default(),
            controller: ControllerParams::default(),
            prediction: PredictionSource::Hmm,
            kinematic_only: false,
            prediction_check: super::trust::PredictionCheckParams::default(),
            preflight: crate::robot::preflight::PreflightParams::default(),
        }
    }
}

impl RuntimeParams {
    /// Check ranges.
    pub fn validate(&self) -> Result<(), ParamsError> {
        let check = |field: &'static str, v: f64, ok: bool, reason: &'static str| {
            if ok {
                Ok(())
            } else {
                Err(ParamsError::Invalid {
                    field,
                    value: v,
                    reason,
                })
            }
        };
        let pc = &self.prediction_check;
        check(
            "prediction_check.tolerance_s / hold_s",
            pc.tolerance_s.min(pc.hold_s),
            pc.is_valid(),
            "must be finite and >= 0",
        )?;
        let t = self.input_timeout_s;
        check(
            "input_timeout_s",
            t,
            t.is_finite() && t > 0.0,
            "must be > 0",
        )?;
        let s = self.command_stiffness;
        check(
            "command_stiffness",
            s,
            (0.0..=1.0).contains(&s),
            "must be in [0, 1]",
        )?;
        let g = self.imitation_gain;
        check(
            "imitation_gain",
            g,
            (0.0..=1.0).contains(&g),
            "must be in [0, 1]",
        )?;
        let k = self.retarget_iterations as f64;
        check(
            "retarget_iterations",
            k,
            self.retarget_iterations > 0,
            "must be > 0",
        )?;
        let d = self.deadline_s;
        check("deadline_s", d, d.is_finite() && d > 0.0, "must be > 0")?;
        if let Err(RetargetError::InvalidOption { name, value }) = self.retarget.validate() {
            return Err(ParamsError::Invalid {
                field: name,
                value,
                reason: "retarget tuning out of range (damping >= 0, threshold and weights > 0)",
            });
        }
        let b = &self.balance;
        if b.preview.validate().is_err() {
            return Err(ParamsError::Invalid {
                field: "balance.preview.preview_s",
                value: b.preview.preview_s,
                reason: "preview parameters out of range (horizon, dt, CoM height, weights > 0)",
            });
        }
        if LowPass::new(&b.zmp_filter, b.preview.dt_s).is_err() {
            return Err(ParamsError::Invalid {
                field: "balance.zmp_filter.cutoff_hz",
                value: b.zmp_filter.cutoff_hz,
                reason: "must lie in (0, Nyquist) of the control period",
            });
        }
        if b.feedback.enabled
            && check_feedback_stability(
                &b.feedback,
                &b.zmp_filter,
                b.preview.dt_s,
                b.preview.com_height_m,
                b.preview.gravity_m_s2,
            )
            .is_err()
        {
            return Err(ParamsError::Invalid {
                field: "balance.feedback.k_c_per_s",
                value: b.feedback.k_c_per_s,
                reason: "unstable feedback gains: need K_p >= 0, K_c > K_p, stable when sampled",
            });
        }
        if let Err(crate::imitation::ImitationError::InvalidParameter { name, value }) =
            self.imitation().validate()
        {
            return Err(ParamsError::Invalid {
                field: name,
                value,
                reason: "balanced controller parameter out of range ([controller] table)",
            });
        }
        let l = self.predict_lead_s;
        check(
            "predict_lead_s",
            l,
            (0.0..=2.0).contains(&l),
            "must be in [0, 2]",
        )?;
        let v = self.reproduce_speed;
        check(
            "reproduce_speed",
            v,
            v > 0.0 && v <= 3.0,
            "must be in (0, 3]",
        )?;
        Ok(())
    }

    /// The balance stage's parameters: `balance`, `stance` and `controller`, at the balance
    /// period `balance.preview.dt_s`.
    pub fn imitation(&self) -> ImitationParams {
        ImitationParams {
            balance: self.balance,
            stance: self.stance,
            dt_s: self.balance.preview.dt_s,
            controller: self.controller,
        }
    }

    /// Parse one TOML layer on top of `self` (keys present override, tables merge).
    pub fn with_layer(&self, text: &str, file: &Path) -> Result<Self, ParamsError> {
        let parse_err = |message: String| ParamsError::Parse {
            file: file.to_path_buf(),
            message,
        };
        let layer: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| parse_err(e.to_string()))?;
        self.with_table(layer, file).map_err(|e| match e {
            // The merged table has no positions: the layer read on its own (over the
            // defaults) names the line of an unknown key or a mistyped value.
            ParamsError::Parse { .. } => match toml::from_str::<RuntimeParams>(text) {
                Err(located) => parse_err(located.to_string()),
                Ok(_) => e,
            },
            other => other,
        })
    }

    /// Apply a TOML table on top of `self`.
    pub fn with_table(&self, layer: toml::Table, file: &Path) -> Result<Self, ParamsError> {
        let parse_err = |message: String| ParamsError::Parse {
            file: file.to_path_buf(),
            message,
        };
        let base = toml::Table::try_from(self).map_err(|e| parse_err(e.to_string()))?;
        let merged = merge(base, layer);
        let out: RuntimeParams = toml::Value::Table(merged)
            .try_into()
            .map_err(|e: toml::de::Error| parse_err(e.to_string()))?;
        out.validate()?;
        Ok(out)
    }

    /// Defaults, then the robot layer of `backend` ([`Backend::robot_layer`]), then each
    /// file in order (session file, `--params` files, ...).
    pub fn load_for_backend(backend: &Backend, files: &[&Path]) -> Result<Self, ParamsError> {
        let (name, text) = backend.robot_layer();
        RuntimeParams::default()
            .with_layer(text, Path::new(name))?
            .apply_files(files)
    }

    /// Defaults with the robot layer of `backend` ([`Backend::robot_layer`]) applied.
    pub fn for_backend(backend: &Backend) -> Result<Self, ParamsError> {
        Self::load_for_backend(backend, &[])
    }

    /// Moves the layers above `base` onto `onto`: every value in which `self` differs from
    /// `base` (what a session or a user changed over `base`) applied over `onto`; values
    /// equal to `base` take `onto`'s. The workbench uses it to swap the robot layer under
    /// a session's and the user's edits when the backend changes (defaults → robot →
    /// session stays the order). A value a layer set equal to `base` is not seen as set.
    pub fn rebased(&self, base: &RuntimeParams, onto: &RuntimeParams) -> Result<Self, ParamsError> {
        onto.with_table(self.layer_over(base)?, Path::new("<rebase>"))
    }

    /// The TOML layer that turns `base` into `self`: only the values that differ (what a
    /// session file saved over a robot layer holds).
    pub fn layer_over(&self, base: &RuntimeParams) -> Result<toml::Table, ParamsError> {
        let to_table = |p: &RuntimeParams| {
            toml::Table::try_from(p).map_err(|e| ParamsError::Parse {
                file: PathBuf::from("<layer>"),
                message: e.to_string(),
            })
        };
        Ok(table_diff(to_table(self)?, &to_table(base)?))
    }

    /// Defaults, then each file in order (robot file, session file, ...).
    pub fn load_layers(files: &[&Path]) -> Result<Self, ParamsError> {
        RuntimeParams::default().apply_files(files)
    }

    /// `self`, then each file in order.
    pub fn apply_files(&self, files: &[&Path]) -> Result<Self, ParamsError> {
        let mut p = *self;
        for file in files {
            let text = std::fs::read_to_string(file).map_err(|source| ParamsError::Read {
                file: file.to_path_buf(),
                source,
            })?;
            p = p.with_layer(&text, file)?;
        }
        Ok(p)
    }
}

/// The entries of `table` that differ from `base` (recursing into tables; keys missing
/// from `base` count as different).
fn table_diff(table: toml::Table, base: &toml::Table) -> toml::Table {
    let mut out = toml::Table::new();
    for (k, v) in table {
        match (v, base.get(&k)) {
            (toml::Value::Table(t), Some(toml::Value::Table(b))) => {
                let d = table_diff(t, b);
                if !d.is_empty() {
                    out.insert(k, toml::Value::Table(d));
                }
            }
            (v, Some(b)) if &v == b => {}
            (v, _) => {
                out.insert(k, v);
            }
        }
    }
    out
}

fn merge(mut base: toml::Table, layer: toml::Table) -> toml::Table {
    for (k, v) in layer {
        let merged = match (base.remove(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(l)) => toml::Value::Table(merge(b, l)),
            (_, v) => v,
        };
        base.insert(k, merged);
    }
    base
}

/// Sending side of live parameter snapshots (cloneable, any thread).
#[derive(Clone, Debug)]
pub struct ParamsSender {
    tx: mpsc::Sender<RuntimeParams>,
}

impl ParamsSender {
    /// Send a snapshot; it takes effect at the start of the loop's next tick. Invalid
    /// snapshots are refused here. Returns `false` when the loop is gone.
    pub fn send(&self, params: RuntimeParams) -> Result<bool, ParamsError> {
        params.validate()?;
        Ok(self.tx.send(params).is_ok())
    }
}

/// Receiving side, owned by the loop.
#[derive(Debug)]
pub struct ParamsReceiver {
    rx: mpsc::Receiver<RuntimeParams>,
}

impl ParamsReceiver {
    /// Drain the channel; the newest snapshot, if any arrived. Does not block or allocate.
    pub fn latest(&self) -> Option<RuntimeParams> {
        let mut newest = None;
        while let Ok(p) = self.rx.try_recv() {
            newest = Some(p);
        }
        newest
    }
}

/// A connected sender/receiver pair.
pub fn params_channel() -> (ParamsSender, ParamsReceiver) {
    let (tx, rx) = mpsc::channel();
    (ParamsSender { tx }, ParamsReceiver { rx })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sim_layer_shortens_the_start_ramp_and_files_still_override_it() {
        let d = RuntimeParams::default();
        let sim = RuntimeParams::load_for_backend(&Backend::Sim, &[]).unwrap();
        assert!(sim.safety.stiffness_ramp_up_s < 0.1 * d.safety.stiffness_ramp_up_s);
        assert_eq!(
            sim.safety.stiffness_ramp_down_s,
            d.safety.stiffness_ramp_down_s
        );
        // LoLA and the mock run the 12 ms cycle; the default gains stay, and pass the
        // sampled stability check thanks to the layer's filter cut-off.
        for name in ["lola", "lola:/tmp/x", "mock"] {
            let backend: Backend = name.parse().unwrap();
            let lola = RuntimeParams::load_for_backend(&backend, &[]).unwrap();
            assert_eq!(lola.balance.preview.dt_s, 0.012, "{backend}");
            assert_eq!(lola.balance.feedback, d.balance.feedback);
            // The real robot crouches when its input is lost; the rest of safety is the
            // defaults.
            assert_eq!(
                lola.safety,
                SafetyParams {
                    dropout_pose: SafePose::Crouch,
                    ..d.safety
                },
                "{backend}"
            );
            lola.validate().unwrap();
            let mut at_10_hz = lola;
            at_10_hz.balance.zmp_filter = d.balance.zmp_filter;
            assert!(at_10_hz.validate().is_err(), "10 Hz at 12 ms is unstable");
        }
        let dir = std::env::temp_dir().join(format!("mimic-layer-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("session.toml");
        std::fs::write(&file, "[safety]\nstiffness_ramp_up_s = 0.5\n").unwrap();
        let layered = RuntimeParams::load_for_backend(&Backend::Sim, &[file.as_path()]).unwrap();
        assert_eq!(layered.safety.stiffness_ramp_up_s, 0.5);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn rebase_moves_edits_onto_another_robot_layer() {
        let d = RuntimeParams::default();
        let sim = RuntimeParams::for_backend(&Backend::Sim).unwrap();
        // A session/user layer over the sim robot: K_p and the mode changed.
        let mut edited = sim;
        edited.balance.feedback.k_p_per_s = 0.5;
        edited.mode = Some(Mode::Predict);
        // Onto the plain defaults: the edits stay, the sim ramp goes.
        let plain = edited.rebased(&sim, &d).unwrap();
        assert_eq!(plain.balance.feedback.k_p_per_s, 0.5);
        assert_eq!(plain.mode, Some(Mode::Predict));
        assert_eq!(
            plain.safety.stiffness_ramp_up_s,
            d.safety.stiffness_ramp_up_s
        );
        // And back: the sim layer returns under the same edits.
        let back = plain.rebased(&d, &sim).unwrap();
        assert_eq!(back, edited);
        // Onto the LoLA layer: its 12 ms period and filter come in, the edits stay.
        let lola = RuntimeParams::for_backend(&Backend::Lola(None)).unwrap();
        let on_lola = edited.rebased(&sim, &lola).unwrap();
        assert_eq!(on_lola.balance.preview.dt_s, 0.012);
        assert_eq!(on_lola.balance.zmp_filter, lola.balance.zmp_filter);
        assert_eq!(on_lola.balance.feedback.k_p_per_s, 0.5);
        assert_eq!(on_lola.mode, Some(Mode::Predict));
        // Nothing edited: the result is the target layer itself.
        assert_eq!(d.rebased(&d, &sim).unwrap(), sim);
        // A rebase still validates.
        let mut bad = d;
        bad.command_stiffness = 2.0;
        assert!(bad.rebased(&d, &sim).is_err());
    }

    #[test]
    fn layers_override_and_merge_tables() {
        let robot = "command_stiffness = 0.5\n[safety]\ndropout_hold_s = 0.2\n";
        let session = "[safety]\nstand_stiffness = 0.6\n[stance]\nmin_still_s = 0.03\n";
        let p = RuntimeParams::default()
            .with_layer(robot, Path::new("robot.toml"))
            .unwrap()
            .with_layer(session, Path::new("session.toml"))
            .unwrap();
        assert_eq!(p.command_stiffness, 0.5);
        assert_eq!(p.safety.dropout_hold_s, 0.2);
        assert_eq!(p.safety.stand_stiffness, 0.6);
        assert_eq!(p.stance.min_still_s, 0.03);
        // untouched keys keep the defaults
        assert_eq!(
            p.safety.dropout_blend_s,
            SafetyParams::default().dropout_blend_s
        );
        assert_eq!(p.input_timeout_s, RuntimeParams::default().input_timeout_s);
        assert_eq!(p.mode, None);
        let q = p
            .with_layer(
                "mode = \"reproduce\"\nreproduce_speed = 1.5\n",
                Path::new("m.toml"),
            )
            .unwrap();
        assert_eq!(q.mode, Some(Mode::Reproduce));
        assert_eq!(q.reproduce_speed, 1.5);
        assert_eq!(q.command_stiffness, 0.5, "earlier layers kept");
        assert!(p
            .with_layer("mode = \"fly\"\n", Path::new("m.toml"))
            .is_err());
    }

    #[test]
    fn unknown_keys_and_bad_values_are_errors() {
        let e = RuntimeParams::default()
            .with_layer("bogus = 1\n", Path::new("x.toml"))
            .unwrap_err();
        assert!(e.to_string().contains("x.toml"), "{e}");
        let e = RuntimeParams::default()
            .with_layer("[safety]\nhold = 1.0\n", Path::new("y.toml"))
            .unwrap_err();
        assert!(matches!(e, ParamsError::Parse { .. }));
        let e = RuntimeParams::default()
            .with_layer("command_stiffness = 2.0\n", Path::new("z.toml"))
            .unwrap_err();
        assert!(matches!(
            e,
            ParamsError::Invalid {
                field: "command_stiffness",
                ..
            }
        ));
    }

    #[test]
    fn balance_and_retarget_layers_parse_and_validate() {
        let p = RuntimeParams::default()
            .with_layer(
                "[balance.feedback]\nk_p_per_s = 0.5\n[balance.preview]\npreview_s = 0.8\n\
                 [retarget]\ndamping_max = 0.1\nhands_weight = 2.0\n",
                Path::new("s.toml"),
            )
            .unwrap();
        assert_eq!(p.balance.feedback.k_p_per_s, 0.5);
        assert_eq!(p.balance.preview.preview_s, 0.8);
        assert_eq!(p.retarget.damping_max, 0.1);
        assert_eq!(p.retarget.hands_weight, 2.0);
        assert_eq!(p.retarget.feet_weight, 1.0);
        let e = RuntimeParams::default()
            .with_layer("[balance.feedback]\nk_c_per_s = 0.2\n", Path::new("u.toml"))
            .unwrap_err();
        assert!(
            matches!(e, ParamsError::Invalid { field, .. } if field == "balance.feedback.k_c_per_s"),
            "{e}"
        );
        let e = RuntimeParams::default()
            .with_layer(
                "[balance.zmp_filter]\ncutoff_hz = 80.0\n",
                Path::new("f.toml"),
            )
            .unwrap_err();
        assert!(matches!(e, ParamsError::Invalid { .. }), "{e}");
        let e = RuntimeParams::default()
            .with_layer("[retarget]\nhead_weight = 0.0\n", Path::new("r.toml"))
            .unwrap_err();
        assert!(
            matches!(
                e,
                ParamsError::Invalid {
                    field: "head_weight",
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn channel_delivers_the_newest_snapshot() {
        let (tx, rx) = params_channel();
        assert!(rx.latest().is_none());
        let a = RuntimeParams {
            imitation_gain: 0.1,
            ..RuntimeParams::default()
        };
        let mut b = a;
        b.imitation_gain = 0.2;
        assert!(tx.send(a).unwrap());
        assert!(tx.send(b).unwrap());
        assert_eq!(rx.latest().map(|p| p.imitation_gain), Some(0.2));
        assert!(rx.latest().is_none());
        let mut bad = a;
        bad.deadline_s = -1.0;
        assert!(tx.send(bad).is_err());
    }
}
