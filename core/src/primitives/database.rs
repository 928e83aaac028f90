//! Primitive model files and the primitive database.
//!
//! A primitive model file is an HMM model file of [`crate::hmm::io`] (versioned, `kind =
//! "gaussian_hmm"`, with its temporal Gaussians) whose `metadata.primitive` object holds the
//! [`PrimitiveMeta`] (its own `format_version` = [`PRIMITIVE_FORMAT_VERSION`]): name, feature
//! set and parameters, stance-estimator parameters, frame rate, cycle period, per-state entry
//! phases and durations, the stance timeline over one cycle and what it was trained on.
//! Loading checks both versions and every field; errors are typed ([`PrimitiveError::Hmm`] for
//! the HMM part, [`PrimitiveError::Metadata`] for the primitive part).
//!
//! On loading, a table of the GMR mean of the spatial features over one cycle (one entry per
//! frame period of the model) is built from the temporal Gaussians (source paper eq. 4-6, HMM-forward
//! weights), so the predictor reads predicted trajectories without running GMR per frame.
//!
//! Phases are seconds of the learned cycle (see the module documentation of
//! [`crate::primitives`]).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::features::{FeatureParams, FeatureSet};
use super::{PrimitiveError, Result};
use crate::hmm::{
    load_model, model_from_json_str, model_to_json_string, save_model, CovarianceConvention, Hmm,
    ModelFile, TemporalGaussians, WeightMode,
};
use crate::mocap::stance::{Stance, StanceParams};

/// Version of the `metadata.primitive` object written by this build (the only one it reads).
pub const PRIMITIVE_FORMAT_VERSION: u32 = 1;

/// A stance change at a phase of the learned cycle.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseEvent {
    /// Mean phase of the change in training, seconds in `[0, period_s)`.
    pub phase_s: f64,
    /// Circular standard deviation of that phase over the training cycles, seconds.
    pub phase_sd_s: f64,
    /// Stance before.
    pub from: Stance,
    /// Stance after.
    pub to: Stance,
    /// How many training occurrences it was estimated from.
    pub count: usize,
}

/// What a primitive was trained on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingInfo {
    /// Training files (or descriptions of built clips).
    pub files: Vec<String>,
    /// Number of states.
    pub n_states: usize,
    /// EM iterations.
    pub n_iter: usize,
    /// `ln P(data)` before each M-step.
    pub loglik_history: Vec<f64>,
    /// `ln P(data)` after the last M-step.
    pub loglik_final: f64,
    /// Frames used.
    pub n_frames: usize,
    /// Sequences used.
    pub n_sequences: usize,
    /// Complete cycles in the data (between consecutive phase-0 events).
    pub n_cycles: usize,
}

/// How well a primitive explains its own training data, for the online recognition
/// confidence: the mean log-likelihood per frame over a window (`ln P(x_t | x_<t)`, the online
/// filter's one-step predictive density, uniform start, as the predictor runs it) at every
/// training frame whose window is full. A window of live motion far below these is motion the
/// primitive does not explain.
#[derive(Copy, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecognitionCalibration {
    /// Window the figures were taken over, seconds.
    pub window_s: f64,
    /// Median over the training windows of the mean log-likelihood per frame, nats.
    pub median_nats: f64,
    /// Its 5th percentile, nats.
    pub p05_nats: f64,
    /// Its 1st percentile, nats.
    pub p01_nats: f64,
    /// Training windows measured.
    pub windows: usize,
}

/// Primitive metadata stored in `metadata.primitive` of the model file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PrimitiveMeta {
    /// [`PRIMITIVE_FORMAT_VERSION`].
    pub format_version: u32,
    /// Primitive name (`walking`, `standing`, ...).
    pub name: String,
    /// Feature set of the observations.
    pub feature_set: FeatureSet,
    /// Names of the observation values.
    pub feature_names: Vec<String>,
    /// Feature extraction parameters.
    pub feature_params: FeatureParams,
    /// Stance estimator parameters used for the labels (and to be used online).
    pub stance_params: StanceParams,
    /// Frame rate of the training frames (the HMM's transitions are per frame at this rate).
    pub rate_hz: f64,
    /// Mean cycle period, seconds.
    pub period_s: f64,
    /// Mean phase at which the training paths enter each state, seconds.
    pub state_entry_phase_s: Vec<f64>,
    /// Learned duration of each state (phase from its entry to the next state's), seconds.
    pub state_duration_s: Vec<f64>,
    /// Stance changes over one cycle, by increasing phase.
    pub stance_events: Vec<PhaseEvent>,
    /// Mean pelvis speed of the training frames, m/s (0 if the set has none).
    pub mean_speed_m_s: f64,
    /// Training summary.
    pub training: TrainingInfo,
    /// The recognition calibration (absent in models learned before it existed: the
    /// predictor then reports no confidence for the primitive).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recognition: Option<RecognitionCalibration>,
}

/// A learned primitive: the model file, its metadata and derived tables.
#[derive(Clone, Debug, PartialEq)]
pub struct PrimitiveModel {
    file: ModelFile,
    meta: PrimitiveMeta,
    temporal: TemporalGaussians,
    /// GMR mean per table entry (`m x dim`, row-major), entry `j` at phase `j * table_dt_s`.
    table: Vec<f64>,
    table_len: usize,
    table_dt_s: f64,
}

fn meta_err(file: &Path, field: &str, reason: impl Into<String>) -> PrimitiveError {
    PrimitiveError::Metadata {
        file: file.to_path_buf(),
        field: field.to_string(),
        reason: reason.into(),
    }
}

fn check_meta(meta: &PrimitiveMeta, hmm: &Hmm, file: &Path) -> Result<()> {
    let n = hmm.n_states();
    let f = "metadata.primitive";
    if meta.format_version != PRIMITIVE_FORMAT_VERSION {
        return Err(meta_err(
            file,
            &format!("{f}.format_version"),
            format!(
                "unsupported version {} (this build reads {PRIMITIVE_FORMAT_VERSION})",
                meta.format_version
            ),
        ));
    }
    if meta.name.is_empty() {
        return Err(meta_err(file, &format!("{f}.name"), "must not be empty"));
    }
    let pos = |v: f64| v.is_finite() && v > 0.0;
    if !pos(meta.rate_hz) {
        return Err(meta_err(
            file,
            &format!("{f}.rate_hz"),
            format!("must be finite and > 0, got {}", meta.rate_hz),
        ));
    }
    if !pos(meta.period_s) {
        return Err(meta_err(
            file,
            &format!("{f}.period_s"),
            format!("must be finite and > 0, got {}", meta.period_s),
        ));
    }
    match meta.feature_set.dim() {
        Some(d) if d == hmm.dim() => {}
        other => {
            return Err(meta_err(
                file,
                &format!("{f}.feature_set"),
                format!(
                    "set {:?} has {:?} values but the HMM observes {}",
                    meta.feature_set,
                    other,
                    hmm.dim()
                ),
            ))
        }
    }
    let stance_dim = meta.feature_set.stance_index(hmm.dim());
    if stance_dim != hmm.discrete().map(|d| d.dim()) {
        return Err(meta_err(
            file,
            &format!("{f}.feature_set"),
            "the stance element of the set is not the HMM's discrete element",
        ));
    }
    if meta.feature_names.len() != hmm.dim() {
        return Err(meta_err(
            file,
            &format!("{f}.feature_names"),
            format!(
                "expected {} names, found {}",
                hmm.dim(),
                meta.feature_names.len()
            ),
        ));
    }
    for (name, v) in [
        ("state_entry_phase_s", &meta.state_entry_phase_s),
        ("state_duration_s", &meta.state_duration_s),
    ] {
        if v.len() != n {
            return Err(meta_err(
                file,
                &format!("{f}.{name}"),
                format!("expected {n} values, found {}", v.len()),
            ));
        }
        if let Some(i) = v
            .iter()
            .position(|x| !(x.is_finite() && *x >= 0.0 && *x <= meta.period_s * (1.0 + 1e-9)))
        {
            return Err(meta_err(
                file,
                &format!("{f}.{name}[{i}]"),
                format!("must lie in [0, period_s = {}]", meta.period_s),
            ));
        }
    }
    for (i, e) in meta.stance_events.iter().enumerate() {
        if !(e.phase_s.is_finite() && e.phase_s >= 0.0 && e.phase_s < meta.period_s) {
            return Err(meta_err(
                file,
                &format!("{f}.stance_events[{i}].phase_s"),
                format!("must lie in [0, period_s = {})", meta.period_s),
            ));
        }
        if e.from == e.to {
            return Err(meta_err(
                file,
                &format!("{f}.stance_events[{i}]"),
                "from and to are the same stance",
            ));
        }
    }
    if meta
        .stance_events
        .windows(2)
        .any(|w| w[1].phase_s < w[0].phase_s)
    {
        return Err(meta_err(
            file,
            &format!("{f}.stance_events"),
            "must be sorted by phase",
        ));
    }
    if !meta.mean_speed_m_s.is_finite() {
        return Err(meta_err(
            file,
            &format!("{f}.mean_speed_m_s"),
            "must be finite",
        ));
    }
    if let Some(r) = &meta.recognition {
        let ordered = r.p01_nats <= r.p05_nats && r.p05_nats <= r.median_nats;
        let finite = [r.median_nats, r.p05_nats, r.p01_nats]
            .iter()
            .all(|v| v.is_finite());
        if !(pos(r.window_s) && finite && ordered && r.windows > 0) {
            return Err(meta_err(
                file,
                &format!("{f}.recognition"),
                "needs window_s > 0, finite p01 <= p05 <= median and windows > 0",
            ));
        }
    }
    Ok(())
}

impl PrimitiveModel {
    /// Assembles a primitive from its model file (which must hold temporal Gaussians) and
    /// metadata; the metadata is written into `file.metadata.primitive`.
    pub fn new(mut file: ModelFile, meta: PrimitiveMeta) -> Result<Self> {
        let mem = PathBuf::from(format!("<primitive {}>", meta.name));
        check_meta(&meta, &file.hmm, &mem)?;
        let value =
            serde_json::to_value(&meta).map_err(|e| meta_err(&mem, "metadata", e.to_string()))?;
        let mut obj = match file.metadata.take() {
            serde_json::Value::Object(m) => m,
            _ => serde_json::Map::new(),
        };
        obj.insert("primitive".into(), value);
        file.metadata = serde_json::Value::Object(obj);
        Self::assemble(file, meta, &mem)
    }

    fn assemble(file: ModelFile, meta: PrimitiveMeta, path: &Path) -> Result<Self> {
        let Some(temporal) = file.temporal.clone() else {
            return Err(meta_err(
                path,
                "temporal",
                "a primitive needs temporal Gaussians",
            ));
        };
        if temporal.period_s().is_none() {
            return Err(meta_err(
                path,
                "temporal.period_s",
                "a primitive's temporal Gaussians need a period",
            ));
        }
        let m = ((meta.period_s * meta.rate_hz).round() as usize).max(2);
        // Table step: the period split into m steps of about one frame period.
        let dt = meta.period_s / m as f64;
        // Two cycles of HMM-forward GMR; the second (past the start transient) is kept.
        let times: Vec<f64> = (0..2 * m).map(|j| j as f64 * dt).collect();
        let rep =
            temporal.reproduce(&times, WeightMode::HmmForward, CovarianceConvention::Total)?;
        let d = file.hmm.dim();
        let mut table = vec![0.0; m * d];
        for j in 0..m {
            // Entry j holds phase j * dt; query m + j is at time (m + j) dt = period + j dt.
            let q = rep.means.get(m + j).ok_or_else(|| {
                meta_err(path, "temporal", "reproduction returned too few frames")
            })?;
            table[j * d..(j + 1) * d].copy_from_slice(q);
        }
        Ok(Self {
            file,
            meta,
            temporal,
            table,
            table_len: m,
            table_dt_s: dt,
        })
    }

    /// Reads a primitive from a model file's JSON text (`file` names it in errors).
    pub fn from_json_str(text: &str, file: &Path) -> Result<Self> {
        let mf = model_from_json_str(text, file)?;
        Self::from_model_file(mf, file)
    }

    /// Interprets a loaded HMM model file as a primitive (`file` names it in errors).
    pub fn from_model_file(mf: ModelFile, file: &Path) -> Result<Self> {
        let Some(v) = mf.metadata.get("primitive") else {
            return Err(meta_err(
                file,
                "metadata.primitive",
                "missing: not a primitive model file",
            ));
        };
        let meta: PrimitiveMeta = serde_json::from_value(v.clone())
            .map_err(|e| meta_err(file, "metadata.primitive", e.to_string()))?;
        check_meta(&meta, &mf.hmm, file)?;
        Self::assemble(mf, meta, file)
    }

    /// Loads a primitive model file.
    pub fn load(path: &Path) -> Result<Self> {
        let mf = load_model(path)?;
        Self::from_model_file(mf, path)
    }

    /// Writes the primitive model file.
    pub fn save(&self, path: &Path) -> Result<()> {
        Ok(save_model(path, &self.file)?)
    }

    /// JSON text of the model file.
    pub fn to_json_string(&self) -> Result<String> {
        Ok(model_to_json_string(&self.file)?)
    }

    /// Name.
    pub fn name(&self) -> &str {
        &self.meta.name
    }
    /// Metadata.
    pub fn meta(&self) -> &PrimitiveMeta {
        &self.meta
    }
    /// The underlying model file.
    pub fn model_file(&self) -> &ModelFile {
        &self.file
    }
    /// The HMM.
    pub fn hmm(&self) -> &Hmm {
        &self.file.hmm
    }
    /// The temporal Gaussians.
    pub fn temporal(&self) -> &TemporalGaussians {
        &self.temporal
    }
    /// Number of states.
    pub fn n_states(&self) -> usize {
        self.file.hmm.n_states()
    }
    /// Observation dimension.
    pub fn dim(&self) -> usize {
        self.file.hmm.dim()
    }
    /// Cycle period, seconds.
    pub fn period_s(&self) -> f64 {
        self.meta.period_s
    }

    /// GMR mean of the features at `phase_s` (wrapped into the cycle, linear interpolation
    /// of the table; the stance element is taken from the nearer entry) into `out` (length
    /// [`PrimitiveModel::dim`]). No allocation.
    pub fn mean_features_at_phase(&self, phase_s: f64, out: &mut [f64]) {
        let d = self.dim();
        if out.len() != d || self.table_len == 0 {
            return;
        }
        let m = self.table_len;
        let x = (phase_s.rem_euclid(self.meta.period_s) / self.table_dt_s).max(0.0);
        let i0 = (x.floor() as usize) % m;
        let i1 = (i0 + 1) % m;
        let a = x - x.floor();
        let stance = self.meta.feature_set.stance_index(d);
        let (r0, r1) = (
            &self.table[i0 * d..(i0 + 1) * d],
            &self.table[i1 * d..(i1 + 1) * d],
        );
        for (j, o) in out.iter_mut().enumerate() {
            *o = if Some(j) == stance {
                if a < 0.5 {
                    r0[j]
                } else {
                    r1[j]
                }
            } else {
                r0[j] + a * (r1[j] - r0[j])
            };
        }
    }
}

/// Several primitives sharing one feature set, for recognition.
#[derive(Clone, Debug, PartialEq)]
pub struct PrimitiveDatabase {
    primitives: Vec<PrimitiveModel>,
}

impl PrimitiveDatabase {
    /// A database; all primitives must use the same feature set, feature parameters and
    /// observation dimension, and have distinct names.
    pub fn new(primitives: Vec<PrimitiveModel>) -> Result<Self> {
        let Some(first) = primitives.first() else {
            return Err(PrimitiveError::InvalidParameter {
                field: "primitives".into(),
                reason: "a database needs at least one primitive".into(),
            });
        };
        for (i, p) in primitives.iter().enumerate() {
            if p.meta.feature_set != first.meta.feature_set
                || p.meta.feature_params != first.meta.feature_params
                || p.dim() != first.dim()
            {
                return Err(PrimitiveError::Incompatible {
                    name: p.name().to_string(),
                    reason: format!(
                        "features {:?}/{:?} differ from `{}`'s {:?}/{:?}",
                        p.meta.feature_set,
                        p.meta.feature_params,
                        first.name(),
                        first.meta.feature_set,
                        first.meta.feature_params
                    ),
                });
            }
            if primitives[..i].iter().any(|q| q.name() == p.name()) {
                return Err(PrimitiveError::Incompatible {
                    name: p.name().to_string(),
                    reason: "two primitives have this name".into(),
                });
            }
        }
        Ok(Self { primitives })
    }

    /// This database with `primitive` added, or put in place of the primitive of its name
    /// (a person's walk learned again replaces the earlier one).
    ///
    /// # Errors
    /// [`PrimitiveError::Incompatible`] when its features differ from the database's.
    pub fn with_primitive(&self, primitive: PrimitiveModel) -> Result<Self> {
        let mut primitives = self.primitives.clone();
        match primitives.iter_mut().find(|p| p.name() == primitive.name()) {
            Some(slot) => *slot = primitive,
            None => primitives.push(primitive),
        }
        Self::new(primitives)
    }

    /// Loads every file (each a primitive model file).
    pub fn load(paths: &[PathBuf]) -> Result<Self> {
        let mut v = Vec::with_capacity(paths.len());
        for p in paths {
            v.push(PrimitiveModel::load(p)?);
        }
        Self::new(v)
    }

    /// The primitives.
    pub fn primitives(&self) -> &[PrimitiveModel] {
        &self.primitives
    }
    /// Number of primitives.
    pub fn len(&self) -> usize {
        self.primitives.len()
    }
    /// Whether the database is empty (never, by construction).
    pub fn is_empty(&self) -> bool {
        self.primitives.is_empty()
    }
    /// Index of the primitive called `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.primitives.iter().position(|p| p.name() == name)
    }
    /// Feature set shared by the primitives.
    pub fn feature_set(&self) -> FeatureSet {
        self.primitives
            .first()
            .map(|p| p.meta.feature_set)
            .unwrap_or_default()
    }
    /// Feature parameters shared by the primitives.
    pub fn feature_params(&self) -> FeatureParams {
        self.primitives
            .first()
            .map(|p| p.meta.feature_params)
            .unwrap_or_default()
    }
    /// Stance parameters of the first primitive (the online estimator uses them).
    pub fn stance_params(&self) -> StanceParams {
        self.primitives
            .first()
            .map(|p| p.meta.stance_params)
            .unwrap_or_default()
    }
}
