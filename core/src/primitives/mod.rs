//! Motion primitives (source paper §2): learning periodic HMM primitives with temporal Gaussians from
//! recordings, the primitive database, online recognition and prediction (source paper eq. 7), the
//! stance-timing evaluation of the source paper's Table 1, and reproduction by GMR.
//!
//! # Conventions
//! * Observations are the spatial feature vectors of [`features`] (the `walking` set by
//!   default: feet relative to the pelvis in the heading frame, pelvis height and speed,
//!   stance code as the discrete element). Units: metres, m/s, seconds.
//! * **Phase** (the *generalised time index*) is in seconds of the learned cycle,
//!   `0 <= phase < period_s`. For walking, phase 0 is the lift-off of the right foot (the
//!   DS→LS change) and the training frames between two such changes are mapped linearly onto
//!   `[0, period_s)`, `period_s` being the mean training cycle; so phase runs at the learned
//!   speed, and a person walking faster advances it faster by the **velocity factor** `v`
//!   (observed speed / learned speed, 1 at the learned cadence).
//! * Every state `k` has an *entry phase* (the mean phase at which training paths enter it)
//!   and a learned duration (phase until the next state's entry).
//! * The **stance timeline** of a primitive is the list of its stance changes over one
//!   cycle, each at the mean phase at which it happened in training.
//! * Frame rates: a model is learned at one rate (`rate_hz`, frames resampled to it); the
//!   predictor adapts the per-frame transition matrix to the input rate (see
//!   [`predictor`]).
//!
//! # Files
//! * [`features`]: the causal feature extractor (shared with the runtime).
//! * [`database`]: [`PrimitiveModel`] (a versioned model file: HMM + temporal Gaussians +
//!   primitive metadata) and [`PrimitiveDatabase`].
//! * [`learn`]: [`learn_primitive`] and the clip builders for the standing and squatting
//!   primitives.
//! * [`predictor`]: [`Predictor`], the allocation-free per-frame recogniser/predictor.
//! * [`eval`]: [`evaluate_prediction`], the stance-change timing evaluation (the source paper's Table 1).
//! * [`reproduce`]: [`reproduce_primitive`], GMR reproduction of a primitive for a duration.

pub mod database;
pub mod eval;
pub mod features;
pub mod learn;
pub mod predictor;
pub mod reproduce;

use std::path::PathBuf;

pub use database::{
    PhaseEvent, PrimitiveDatabase, PrimitiveMeta, PrimitiveModel, RecognitionCalibration,
    TrainingInfo,
};

/// The bundled primitive models (relative to the repository root), in database order.
pub const BUNDLED_MODELS: [&str; 3] = [
    "assets/models/walking.json",
    "assets/models/standing.json",
    "assets/models/squatting.json",
];
/// The bundled model files in this source tree (the repository's `assets/models`), for a
/// run that names none.
pub fn bundled_model_paths() -> Vec<std::path::PathBuf> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    BUNDLED_MODELS.iter().map(|p| root.join(p)).collect()
}

/// `models`, or the bundled models when it is empty.
pub fn models_or_bundled(models: &[std::path::PathBuf]) -> Vec<std::path::PathBuf> {
    if models.is_empty() {
        bundled_model_paths()
    } else {
        models.to_vec()
    }
}

/// The recording whose pelvis sway the bundled standing and squatting primitives carry (a
/// quiet 1.85 s Xsens MVNX recording, see `assets/models/README.md`), in this source tree.
pub fn bundled_sway_path() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/mvnx/test_mocap.mvnx")
}

pub use eval::{evaluate_prediction, EvalOptions, LeadStats, PredictionEval, TimingStats};
pub use learn::{
    base_standing_frame, build_training_clips, learn_primitive, learn_this_walk, squat_clip,
    standing_clip, BuildKind, CycleSource, LearnOptions, LearnReport, LEARN_THIS_WALK_MIN_S,
    LEARN_THIS_WALK_S,
};
pub use predictor::{PredictedChange, Prediction, Predictor, PredictorOptions, Recognition};
pub use reproduce::{reproduce_primitive, ReproducedTrajectory};

use crate::hmm::HmmError;

/// Errors of the primitives module.
#[derive(Debug, thiserror::Error)]
pub enum PrimitiveError {
    /// An error of the HMM layer (fitting, model file syntax, ...).
    #[error(transparent)]
    Hmm(#[from] HmmError),
    /// A motion file could not be loaded.
    #[error("{}: {message}", file.display())]
    Clip {
        /// The motion file.
        file: PathBuf,
        /// The loader's message.
        message: String,
    },
    /// A model file parsed as an HMM but its primitive metadata is missing or invalid.
    #[error("{}: primitive metadata field `{field}`: {reason}", file.display())]
    Metadata {
        /// The model file.
        file: PathBuf,
        /// The field (e.g. `metadata.primitive.period_s`).
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// Not enough usable training data.
    #[error("no usable data: {0}")]
    NoData(String),
    /// An option or argument is out of range.
    #[error("invalid parameter `{field}`: {reason}")]
    InvalidParameter {
        /// Parameter name.
        field: String,
        /// Why.
        reason: String,
    },
    /// A frame was not used (the prediction keeps its previous value).
    #[error("frame at {t_s} s rejected: {reason}")]
    FrameRejected {
        /// Frame time, seconds.
        t_s: f64,
        /// Why.
        reason: &'static str,
    },
    /// The primitives of a database are not compatible with each other.
    #[error("primitive `{name}` is incompatible with the database: {reason}")]
    Incompatible {
        /// The primitive.
        name: String,
        /// Why.
        reason: String,
    },
}

/// Result alias of this module.
pub type Result<T> = std::result::Result<T, PrimitiveError>;
