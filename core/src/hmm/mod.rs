//! Hidden Markov models with Gaussian emissions, temporal Gaussians and Gaussian mixture
//! regression (source paper §2, equations 1-6), plus an online filter for recognition (eq. 7).
//!
//! Generic over observation vectors (`f64`, nalgebra `DVector`/`DMatrix`); knows nothing of
//! motion capture. The feature layer builds the vectors; this module learns and decodes them.
//!
//! # Conventions
//! * `N` states, observation dimension `D`. Frames of a sequence are the *columns* of a `D x T`
//!   matrix inside [`SequenceSet`] (nalgebra is column-major, so a frame is contiguous).
//! * Transition matrix `A[(i, j)] = P(state j at t+1 | state i at t)`; rows sum to 1.
//!   Start probabilities `pi[k] = P(state k at t = 0)`.
//! * Emissions: one full-covariance Gaussian per state over the continuous dimensions. One
//!   dimension may instead be declared *discrete* (an integer-valued category such as the stance
//!   DS = 0 / LS = 1 / RS = 2); it is then modelled per state by a categorical distribution and
//!   the emission likelihood is the product `N(x_cont | mu_k, Sigma_k) * P_k(category)` (the
//!   category is treated as independent of the continuous part given the state). See
//!   [`DiscreteEmission`] for why and for the smoothing used.
//! * Log-likelihoods are natural logarithms of densities (nats).
//! * Forward-backward is *scaled* (Rabiner): every frame's emission probabilities are divided by
//!   `exp(s_t)` with `s_t` the largest log-emission among the states reachable at `t`, and the
//!   forward vector is normalised to sum 1 with factor `c_t`; `log P(X) = sum_t (ln c_t + s_t)`.
//!   This never underflows for any sequence length and costs no logarithms per state.
//! * Viterbi runs in log space (`ln 0 = -inf` for forbidden transitions).
//! * Exact zeros in the start vector and the transition matrix stay exactly zero under EM (the
//!   topology is preserved), as in hmmlearn.
//! * Covariance regularisation is the explicit [`CovarianceRegularisation`] parameter of
//!   [`FitOptions`]; its default (ridge 0, no prior) is pure maximum likelihood.
//! * Time in the temporal Gaussians is in seconds (for periodic primitives: the phase time since
//!   the cycle's entry into its first state, see [`cycle_times_s`]).
//!
//! # Files
//! * [`model`]: [`Hmm`], [`Topology`], initialisation by uniform segmentation.
//! * [`train`]: [`SequenceSet`], Baum-Welch ([`Hmm::fit`]), [`FitOptions`].
//! * [`infer`]: forward-backward, scoring, Viterbi, [`OnlineFilter`] (incremental forward,
//!   sliding-window log-likelihood and online Viterbi).
//! * [`gmr`]: [`Gmm`], [`Gmr`] conditioning, [`TemporalGaussians`] (source paper eq. 1-3) and
//!   reproduction (source paper eq. 4-6).
//! * [`io`]: versioned model files, the CSV / init-JSON formats of `hmm_oracle.py`, and
//!   [`fit_files`] used by `mimic hmm fit`.

pub mod gmr;
pub mod infer;
pub mod io;
pub mod model;
pub mod train;

use std::path::PathBuf;

pub use gmr::{
    cycle_times_s, CovarianceConvention, Gmm, Gmr, GmrPrediction, Reproduction, TemporalGaussians,
    WeightMode,
};
pub use infer::{OnlineFilter, Posteriors, ViterbiPath};
pub use io::{
    fit_files, load_model, model_from_json_str, model_to_json_string, read_init_json,
    read_sequences_csv, save_model, FitOutcome, ModelFile, MODEL_FORMAT_VERSION,
};
pub use model::{DiscreteEmission, Hmm, Segmentation, Topology};
pub use train::{
    CovarianceRegularisation, FitOptions, FitReport, ScatterPrior, SequenceSet, UpdateMask,
};

/// Errors of the HMM module. Every variant names what was wrong and where.
#[derive(Debug, thiserror::Error)]
pub enum HmmError {
    /// A vector or matrix had the wrong size.
    #[error("{what}: expected size {expected}, found {found}")]
    DimensionMismatch {
        /// What was being checked (e.g. "observation", "transition matrix rows").
        what: String,
        /// Expected size.
        expected: usize,
        /// Size found.
        found: usize,
    },
    /// A parameter value is out of its valid range.
    #[error("invalid parameter `{field}`: {reason}")]
    InvalidParameter {
        /// Parameter name, with an index where useful (e.g. `transitions[3]`).
        field: String,
        /// Why it is invalid.
        reason: String,
    },
    /// A covariance matrix is not symmetric positive definite (Cholesky failed).
    #[error("covariance of state {state} is not positive definite ({context}); increase the ridge of CovarianceRegularisation")]
    NotPositiveDefinite {
        /// State index.
        state: usize,
        /// Where it happened (e.g. "M-step of iteration 3").
        context: String,
    },
    /// No data, or a sequence with no frames.
    #[error("empty data: {0}")]
    EmptyData(String),
    /// An observation holds NaN or infinity, or a discrete element that is not a valid category.
    #[error("invalid observation in sequence {sequence}, frame {frame}: {reason}")]
    InvalidObservation {
        /// Sequence index.
        sequence: usize,
        /// Frame index inside the sequence.
        frame: usize,
        /// What is wrong.
        reason: String,
    },
    /// The data has zero probability under the model (e.g. a forbidden category).
    #[error("sequence {sequence} has zero likelihood at frame {frame}")]
    ZeroLikelihood {
        /// Sequence index.
        sequence: usize,
        /// Frame index inside the sequence.
        frame: usize,
    },
    /// Reading or writing a file failed.
    #[error("{}: {source}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A JSON file could not be parsed (syntax, or a field of the wrong type).
    #[error("{}:{line}:{column}: {message}", file.display())]
    Json {
        /// The file (or a name given to an in-memory string).
        file: PathBuf,
        /// 1-based line (0 when unknown).
        line: usize,
        /// 1-based column (0 when unknown).
        column: usize,
        /// serde_json's message (names the field where it can).
        message: String,
    },
    /// A model or init file parsed but one of its fields is invalid.
    #[error("{}: field `{field}`: {reason}", file.display())]
    FileField {
        /// The file.
        file: PathBuf,
        /// The field, with indices (e.g. `covariances[2]`).
        field: String,
        /// Why it is invalid.
        reason: String,
    },
    /// A model file has a `format_version` this build cannot read.
    #[error("{}: unsupported format_version {found} (this build reads {supported})", file.display())]
    UnsupportedVersion {
        /// The file.
        file: PathBuf,
        /// The version found.
        found: u64,
        /// The version supported.
        supported: u32,
    },
    /// A CSV data file is malformed.
    #[error("{}:{line}: {reason}", file.display())]
    Csv {
        /// The file.
        file: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
}

/// Result alias of this module.
pub type Result<T> = std::result::Result<T, HmmError>;
