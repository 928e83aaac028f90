//! Files: versioned JSON model files, and the data / init formats of `hmm_oracle.py gen`.
//!
//! * Model file (JSON, [`MODEL_FORMAT_VERSION`] = 1): `format_version`, `kind =
//!   "gaussian_hmm"`, `n_states`, `dim`, `start`, `transitions` (rows), `means` and
//!   `covariances` (over the continuous dimensions), optional `discrete` (`dim`, `probs`,
//!   `smoothing`), `topology`, `temporal` (joint `[t, x]` Gaussians: `priors`, `means`,
//!   `covariances`, `period_s`) and free `metadata`. Unknown fields are rejected. Floats are
//!   written in shortest round-trip form; reading them back is bit-exact when serde_json's
//!   `float_roundtrip` feature is on, and otherwise within 1 ulp.
//! * Data CSV: optional header line (e.g. `seq,x0,x1,...`), then one frame per row; the first
//!   column is an integer sequence id, rows of one sequence are contiguous and in time order
//!   (a change of id starts a new sequence).
//! * Init JSON: `startprob` (N), `transmat` (N x N), `means` (N x D), `covars` (N x D x D).
//!
//! Load errors are typed: [`HmmError::Io`], [`HmmError::Json`] (syntax or wrong type, with line
//! and column), [`HmmError::UnsupportedVersion`], [`HmmError::FileField`] (a field that parsed
//! but is invalid, named with its indices) and [`HmmError::Csv`].

use std::path::{Path, PathBuf};

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::gmr::{TemporalGaussians, TemporalParts};
use super::model::{DiscreteEmission, Hmm, Topology};
use super::train::{FitOptions, SequenceSet};
use super::{HmmError, Result};

/// Model file format version written by this build (and the only one it reads).
pub const MODEL_FORMAT_VERSION: u32 = 1;

const MODEL_KIND: &str = "gaussian_hmm";

/// Contents of a model file.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelFile {
    /// The HMM.
    pub hmm: Hmm,
    /// Topology it was built with, if known.
    pub topology: Option<Topology>,
    /// Temporal Gaussians for reproduction, if computed.
    pub temporal: Option<TemporalGaussians>,
    /// Free metadata (feature names, frame rate, training files...); `Null` if none.
    pub metadata: serde_json::Value,
}

impl ModelFile {
    /// A file holding just `hmm`.
    pub fn new(hmm: Hmm) -> Self {
        Self {
            hmm,
            topology: None,
            temporal: None,
            metadata: serde_json::Value::Null,
        }
    }
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct DiscreteDto {
    dim: usize,
    probs: Vec<Vec<f64>>,
    smoothing: f64,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelDto {
    format_version: u32,
    kind: String,
    n_states: usize,
    dim: usize,
    start: Vec<f64>,
    transitions: Vec<Vec<f64>>,
    means: Vec<Vec<f64>>,
    covariances: Vec<Vec<Vec<f64>>>,
    #[serde(default)]
    discrete: Option<DiscreteDto>,
    #[serde(default)]
    topology: Option<Topology>,
    #[serde(default)]
    temporal: Option<TemporalParts>,
    #[serde(default)]
    metadata: serde_json::Value,
}

fn rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| m.row(i).iter().copied().collect())
        .collect()
}

fn matrix_from_rows(
    file: &Path,
    field: &str,
    r: &[Vec<f64>],
    ncols: usize,
) -> Result<DMatrix<f64>> {
    let mut m = DMatrix::zeros(r.len(), ncols);
    for (i, row) in r.iter().enumerate() {
        if row.len() != ncols {
            return Err(HmmError::FileField {
                file: file.to_path_buf(),
                field: format!("{field}[{i}]"),
                reason: format!("expected {ncols} values, found {}", row.len()),
            });
        }
        for (j, v) in row.iter().enumerate() {
            m[(i, j)] = *v;
        }
    }
    Ok(m)
}

/// Maps a constructor error to a file-field error, renaming fields with `names`
/// (`(constructor name, file name)` pairs).
fn to_field_error(file: &Path, e: HmmError, names: &[(&str, &str)]) -> HmmError {
    let rename = |f: String| -> String {
        for (from, to) in names {
            if let Some(rest) = f.strip_prefix(from) {
                return format!("{to}{rest}");
            }
        }
        f
    };
    match e {
        HmmError::InvalidParameter { field, reason } => HmmError::FileField {
            file: file.to_path_buf(),
            field: rename(field),
            reason,
        },
        HmmError::DimensionMismatch {
            what,
            expected,
            found,
        } => HmmError::FileField {
            file: file.to_path_buf(),
            field: rename(what),
            reason: format!("expected size {expected}, found {found}"),
        },
        HmmError::NotPositiveDefinite { state, context } => HmmError::FileField {
            file: file.to_path_buf(),
            field: rename(format!("covariances[{state}]")),
            reason: format!("not positive definite ({context})"),
        },
        other => other,
    }
}

fn json_error(file: &Path, e: &serde_json::Error) -> HmmError {
    HmmError::Json {
        file: file.to_path_buf(),
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    }
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|source| HmmError::Io {
        file: path.to_path_buf(),
        source,
    })
}

/// Serialises a model file to JSON text.
pub fn model_to_json_string(model: &ModelFile) -> Result<String> {
    let h = &model.hmm;
    let dto = ModelDto {
        format_version: MODEL_FORMAT_VERSION,
        kind: MODEL_KIND.to_string(),
        n_states: h.n_states(),
        dim: h.dim(),
        start: h.start().as_slice().to_vec(),
        transitions: rows(h.transitions()),
        means: h.means().iter().map(|m| m.as_slice().to_vec()).collect(),
        covariances: h.covariances().iter().map(rows).collect(),
        discrete: h.discrete().map(|d| DiscreteDto {
            dim: d.dim(),
            probs: rows(d.probs()),
            smoothing: d.smoothing(),
        }),
        topology: model.topology,
        temporal: model.temporal.as_ref().map(|t| t.to_parts()),
        metadata: model.metadata.clone(),
    };
    serde_json::to_string(&dto).map_err(|e| json_error(Path::new("<model>"), &e))
}

/// Parses a model file from JSON text; `file` names the source in errors.
pub fn model_from_json_str(text: &str, file: &Path) -> Result<ModelFile> {
    let value: serde_json::Value = serde_json::from_str(text).map_err(|e| json_error(file, &e))?;
    let version = value
        .get("format_version")
        .ok_or_else(|| HmmError::FileField {
            file: file.to_path_buf(),
            field: "format_version".into(),
            reason: "missing".into(),
        })?;
    let version = version.as_u64().ok_or_else(|| HmmError::FileField {
        file: file.to_path_buf(),
        field: "format_version".into(),
        reason: format!("must be a non-negative integer, found {version}"),
    })?;
    if version != u64::from(MODEL_FORMAT_VERSION) {
        return Err(HmmError::UnsupportedVersion {
            file: file.to_path_buf(),
            found: version,
            supported: MODEL_FORMAT_VERSION,
        });
    }
    let dto: ModelDto = serde_json::from_str(text).map_err(|e| json_error(file, &e))?;
    if dto.kind != MODEL_KIND {
        return Err(HmmError::FileField {
            file: file.to_path_buf(),
            field: "kind".into(),
            reason: format!("expected \"{MODEL_KIND}\", found \"{}\"", dto.kind),
        });
    }
    let n = dto.n_states;
    let field = |f: &str, reason: String| HmmError::FileField {
        file: file.to_path_buf(),
        field: f.to_string(),
        reason,
    };
    if dto.start.len() != n {
        return Err(field(
            "start",
            format!("expected {n} values (n_states), found {}", dto.start.len()),
        ));
    }
    let dc = dto.dim.saturating_sub(usize::from(dto.discrete.is_some()));
    let trans = matrix_from_rows(file, "transitions", &dto.transitions, n)?;
    let mut means = Vec::with_capacity(dto.means.len());
    for (k, m) in dto.means.iter().enumerate() {
        if m.len() != dc {
            return Err(field(
                &format!("means[{k}]"),
                format!("expected {dc} values (continuous dims), found {}", m.len()),
            ));
        }
        means.push(DVector::from_column_slice(m));
    }
    let mut covs = Vec::with_capacity(dto.covariances.len());
    for (k, c) in dto.covariances.iter().enumerate() {
        covs.push(matrix_from_rows(file, &format!("covariances[{k}]"), c, dc)?);
    }
    let start = DVector::from_vec(dto.start);
    let names: &[(&str, &str)] = &[];
    let hmm = match dto.discrete {
        Some(d) => {
            let c = d.probs.first().map(|r| r.len()).unwrap_or(0);
            let probs = matrix_from_rows(file, "discrete.probs", &d.probs, c)?;
            let de = DiscreteEmission::new(d.dim, probs, d.smoothing)
                .map_err(|e| to_field_error(file, e, names))?;
            Hmm::new_with_discrete(start, trans, means, covs, de)
        }
        None => Hmm::new(start, trans, means, covs),
    }
    .map_err(|e| to_field_error(file, e, names))?;
    if hmm.dim() != dto.dim {
        return Err(field(
            "dim",
            format!("model has {} dims, file says {}", hmm.dim(), dto.dim),
        ));
    }
    let temporal = match &dto.temporal {
        Some(p) => Some(TemporalGaussians::from_parts(&hmm, p).map_err(|e| match e {
            HmmError::NotPositiveDefinite { state, .. } => field(
                &format!("temporal.covariances[{state}]"),
                "not positive definite".into(),
            ),
            other => to_field_error(file, other, names),
        })?),
        None => None,
    };
    Ok(ModelFile {
        hmm,
        topology: dto.topology,
        temporal,
        metadata: dto.metadata,
    })
}

/// Writes a model file (JSON).
pub fn save_model(path: &Path, model: &ModelFile) -> Result<()> {
    let text = model_to_json_string(model)?;
    std::fs::write(path, text).map_err(|source| HmmError::Io {
        file: path.to_path_buf(),
        source,
    })
}

/// Reads a model file (JSON).
pub fn load_model(path: &Path) -> Result<ModelFile> {
    let text = read_text(path)?;
    model_from_json_str(&text, path)
}

/// Reads the data CSV format of `hmm_oracle.py gen` (see the module documentation).
pub fn read_sequences_csv(path: &Path) -> Result<SequenceSet> {
    let text = read_text(path)?;
    parse_sequences_csv(&text, path)
}

/// Parses CSV text (see [`read_sequences_csv`]); `file` names the source in errors.
pub fn parse_sequences_csv(text: &str, file: &Path) -> Result<SequenceSet> {
    let csv_err = |line: usize, reason: String| HmmError::Csv {
        file: file.to_path_buf(),
        line,
        reason,
    };
    let mut set: Option<SequenceSet> = None;
    let mut current_id: Option<i64> = None;
    let mut buf: Vec<f64> = Vec::new();
    let mut ncols = 0usize;
    let mut row: Vec<f64> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let lineno = i + 1;
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        row.clear();
        let mut parse_failed = false;
        for tok in line.split(',') {
            match tok.trim().parse::<f64>() {
                Ok(v) => row.push(v),
                Err(_) => {
                    parse_failed = true;
                    break;
                }
            }
        }
        if parse_failed {
            if set.is_none() && current_id.is_none() && ncols == 0 {
                // header line
                continue;
            }
            return Err(csv_err(lineno, "not a number".into()));
        }
        if row.len() < 2 {
            return Err(csv_err(
                lineno,
                "need a sequence id and at least one feature".into(),
            ));
        }
        if ncols == 0 {
            ncols = row.len();
            set = Some(SequenceSet::new(ncols - 1));
        } else if row.len() != ncols {
            return Err(csv_err(
                lineno,
                format!("expected {ncols} columns, found {}", row.len()),
            ));
        }
        let id_f = row[0];
        if !(id_f.is_finite() && id_f.fract() == 0.0) {
            return Err(csv_err(
                lineno,
                format!("sequence id {id_f} is not an integer"),
            ));
        }
        let id = id_f as i64;
        if current_id != Some(id) {
            if let (Some(s), false) = (set.as_mut(), buf.is_empty()) {
                s.push_frame_major(&buf)
                    .map_err(|e| csv_err(lineno, e.to_string()))?;
            }
            buf.clear();
            current_id = Some(id);
        }
        if let Some(j) = row[1..].iter().position(|v| !v.is_finite()) {
            return Err(csv_err(lineno, format!("column {} is not finite", j + 1)));
        }
        buf.extend_from_slice(&row[1..]);
    }
    let mut set = set.ok_or_else(|| csv_err(1, "no data rows".into()))?;
    if !buf.is_empty() {
        let last = text.lines().count();
        set.push_frame_major(&buf)
            .map_err(|e| csv_err(last, e.to_string()))?;
    }
    Ok(set)
}

#[derive(Debug, Deserialize)]
struct InitDto {
    startprob: Vec<f64>,
    transmat: Vec<Vec<f64>>,
    means: Vec<Vec<f64>>,
    covars: Vec<Vec<Vec<f64>>>,
}

/// Reads the init JSON of `hmm_oracle.py gen` (`startprob`, `transmat`, `means`, `covars`).
pub fn read_init_json(path: &Path) -> Result<Hmm> {
    let text = read_text(path)?;
    parse_init_json(&text, path)
}

/// Parses init JSON text (see [`read_init_json`]); `file` names the source in errors.
pub fn parse_init_json(text: &str, file: &Path) -> Result<Hmm> {
    let dto: InitDto = serde_json::from_str(text).map_err(|e| json_error(file, &e))?;
    let n = dto.startprob.len();
    let d = dto.means.first().map(|m| m.len()).unwrap_or(0);
    let trans = matrix_from_rows(file, "transmat", &dto.transmat, n)?;
    let means: Vec<DVector<f64>> = dto
        .means
        .iter()
        .map(|m| DVector::from_column_slice(m))
        .collect();
    let mut covs = Vec::with_capacity(dto.covars.len());
    for (k, c) in dto.covars.iter().enumerate() {
        covs.push(matrix_from_rows(file, &format!("covars[{k}]"), c, d)?);
    }
    let names: &[(&str, &str)] = &[
        ("start", "startprob"),
        ("transitions", "transmat"),
        ("transition matrix", "transmat"),
        ("covariances", "covars"),
        ("number of covariances", "covars"),
        ("number of means", "means"),
    ];
    Hmm::new(DVector::from_vec(dto.startprob), trans, means, covs)
        .map_err(|e| to_field_error(file, e, names))
}

/// Result of [`fit_files`] (what `mimic hmm fit --json` prints).
#[derive(Debug, Clone, Serialize)]
pub struct FitOutcome {
    /// Data file.
    pub data: PathBuf,
    /// Init file.
    pub init: PathBuf,
    /// Number of sequences.
    pub n_sequences: usize,
    /// Total frames.
    pub n_frames: usize,
    /// States.
    pub n_states: usize,
    /// Observation dimension.
    pub dim: usize,
    /// EM iterations run.
    pub n_iter: usize,
    /// `ln P(data)` under the initial parameters.
    pub loglik_init: f64,
    /// `history[i]` = `ln P(data)` after `i` M-steps (hmmlearn `monitor_.history`).
    pub loglik_history: Vec<f64>,
    /// `ln P(data)` after the last M-step (hmmlearn `score()` after `fit`).
    pub log_likelihood: f64,
    /// Viterbi path per sequence under the final model.
    pub viterbi_paths: Vec<Vec<usize>>,
    /// Viterbi log-probability per sequence.
    pub viterbi_log_probs: Vec<f64>,
    /// Wall time of the EM iterations (s).
    pub fit_time_s: f64,
    /// The fitted model.
    #[serde(skip)]
    pub model: Hmm,
}

/// Reads `data` (CSV) and `init` (JSON), runs `opts.n_iter` EM iterations and Viterbi: the
/// library side of `mimic hmm fit`. `on_iteration(i, loglik)` reports progress.
pub fn fit_files(
    data: &Path,
    init: &Path,
    opts: &FitOptions,
    on_iteration: &mut dyn FnMut(usize, f64),
) -> Result<FitOutcome> {
    let set = read_sequences_csv(data)?;
    let mut hmm = read_init_json(init)?;
    if hmm.dim() != set.dim() {
        return Err(HmmError::FileField {
            file: init.to_path_buf(),
            field: "means".into(),
            reason: format!(
                "model has {} dims but {} has {} feature columns",
                hmm.dim(),
                data.display(),
                set.dim()
            ),
        });
    }
    let loglik_init = hmm.log_likelihood(&set)?;
    let t0 = std::time::Instant::now();
    let report = hmm.fit(&set, opts, on_iteration)?;
    let fit_time_s = t0.elapsed().as_secs_f64();
    let paths = hmm.viterbi_all(&set)?;
    Ok(FitOutcome {
        data: data.to_path_buf(),
        init: init.to_path_buf(),
        n_sequences: set.n_sequences(),
        n_frames: set.n_frames(),
        n_states: hmm.n_states(),
        dim: hmm.dim(),
        n_iter: report.n_iter,
        loglik_init,
        loglik_history: report.loglik_history,
        log_likelihood: report.loglik_final,
        viterbi_log_probs: paths.iter().map(|p| p.log_prob).collect(),
        viterbi_paths: paths.into_iter().map(|p| p.states).collect(),
        fit_time_s,
        model: hmm,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> ModelFile {
        let hmm = Hmm::new(
            DVector::from_vec(vec![0.25, 0.75]),
            DMatrix::from_row_slice(2, 2, &[0.9, 0.1, 0.0, 1.0]),
            vec![
                DVector::from_vec(vec![0.1, 0.2]),
                DVector::from_vec(vec![-1.0, 3.0]),
            ],
            vec![
                DMatrix::from_row_slice(2, 2, &[1.0, 0.1, 0.1, 2.0]),
                DMatrix::from_row_slice(2, 2, &[0.3, 0.0, 0.0, 0.4]),
            ],
        )
        .unwrap();
        ModelFile::new(hmm)
    }

    #[test]
    fn model_round_trip_is_exact() {
        let m = tiny();
        let s = model_to_json_string(&m).unwrap();
        let back = model_from_json_str(&s, Path::new("mem.json")).unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn corrupt_model_files_give_typed_errors() {
        let p = Path::new("bad.json");
        let good = model_to_json_string(&tiny()).unwrap();
        assert!(matches!(
            model_from_json_str("{not json", p),
            Err(HmmError::Json { .. })
        ));
        let v2 = good.replace("\"format_version\":1", "\"format_version\":2");
        assert!(matches!(
            model_from_json_str(&v2, p),
            Err(HmmError::UnsupportedVersion { found: 2, .. })
        ));
        let nover = good.replace("\"format_version\":1,", "");
        assert!(matches!(
            model_from_json_str(&nover, p),
            Err(HmmError::FileField { ref field, .. }) if field == "format_version"
        ));
        let badrow = good.replace("[0.9,0.1]", "[0.9,0.2]");
        match model_from_json_str(&badrow, p) {
            Err(HmmError::FileField { field, .. }) => assert_eq!(field, "transitions[0]"),
            other => panic!("unexpected {other:?}"),
        }
        let badcov = good.replace("[0.3,0.0]", "[-0.3,0.0]");
        match model_from_json_str(&badcov, p) {
            Err(HmmError::FileField { field, .. }) => assert_eq!(field, "covariances[1]"),
            other => panic!("unexpected {other:?}"),
        }
    }

    #[test]
    fn csv_splits_sequences_on_id_change() {
        let text = "seq,x0,x1\n0,1,2\n0,3,4\n1,5,6\n";
        let s = parse_sequences_csv(text, Path::new("d.csv")).unwrap();
        assert_eq!(s.lengths(), vec![2, 1]);
        assert_eq!(s.frame(0, 1), &[3.0, 4.0]);
        let bad = "seq,x0,x1\n0,1,2\n0,3\n";
        assert!(matches!(
            parse_sequences_csv(bad, Path::new("d.csv")),
            Err(HmmError::Csv { line: 3, .. })
        ));
    }
}
