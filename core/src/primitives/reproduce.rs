//! Reproduction of a primitive by GMR (source paper eq. 4-6; the paper's reproduce switch): the spatial
//! feature trajectory and its conditional covariance for any duration, at the learned speed
//! (phase = time, wrapped around the cycle), with HMM-forward weights; the stance at each
//! time is the stance mode of the state with the highest temporal responsibility.

use std::io::Write;
use std::path::Path;

use serde::Serialize;

use super::database::PrimitiveModel;
use super::{PrimitiveError, Result};
use crate::hmm::{CovarianceConvention, WeightMode};
use crate::mocap::stance::Stance;

/// A reproduced trajectory.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReproducedTrajectory {
    /// Primitive name.
    pub primitive: String,
    /// Names of the feature values.
    pub feature_names: Vec<String>,
    /// Times, seconds.
    pub times_s: Vec<f64>,
    /// Feature means per time.
    pub means: Vec<Vec<f64>>,
    /// Standard deviation per feature per time (square roots of the covariance diagonal;
    /// 0 for the stance element).
    pub sd: Vec<Vec<f64>>,
    /// Stance per time.
    pub stance: Vec<Stance>,
    /// State with the highest responsibility per time.
    pub state: Vec<usize>,
}

/// Reproduces `model` for `duration_s` at `rate_hz` (default: the model's rate).
pub fn reproduce_primitive(
    model: &PrimitiveModel,
    duration_s: f64,
    rate_hz: Option<f64>,
) -> Result<ReproducedTrajectory> {
    let rate = rate_hz.unwrap_or(model.meta().rate_hz);
    if !(duration_s.is_finite() && duration_s >= 0.0 && rate.is_finite() && rate > 0.0) {
        return Err(PrimitiveError::InvalidParameter {
            field: "duration_s/rate_hz".into(),
            reason: format!("need duration >= 0 and rate > 0, got {duration_s}, {rate}"),
        });
    }
    let n = (duration_s * rate).floor() as usize + 1;
    let times: Vec<f64> = (0..n).map(|i| i as f64 / rate).collect();
    let rep =
        model
            .temporal()
            .reproduce(&times, WeightMode::HmmForward, CovarianceConvention::Total)?;
    let d = model.dim();
    let stance_dim = model.meta().feature_set.stance_index(d);
    let sd = rep
        .covariances
        .iter()
        .map(|c| {
            (0..d)
                .map(|i| c.get(i * d + i).copied().unwrap_or(0.0).max(0.0).sqrt())
                .collect()
        })
        .collect();
    let stance = rep
        .means
        .iter()
        .map(|m| {
            stance_dim
                .and_then(|s| m.get(s))
                .and_then(|v| Stance::from_code(v.round().clamp(0.0, 2.0) as u8))
                .unwrap_or_default()
        })
        .collect();
    Ok(ReproducedTrajectory {
        primitive: model.name().to_string(),
        feature_names: model.meta().feature_names.clone(),
        times_s: rep.times_s,
        means: rep.means,
        sd,
        stance,
        state: rep.top_state,
    })
}

impl ReproducedTrajectory {
    /// Stance changes `(t_s, from, to)` of the reproduction.
    pub fn stance_changes(&self) -> Vec<(f64, Stance, Stance)> {
        let mut v = Vec::new();
        for (i, w) in self.stance.windows(2).enumerate() {
            if w[0] != w[1] {
                v.push((self.times_s.get(i + 1).copied().unwrap_or(0.0), w[0], w[1]));
            }
        }
        v
    }

    /// Writes a CSV: `t_s`, the feature means, `<name>_sd` per feature, `stance`, `state`.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        let io = |source: std::io::Error| {
            PrimitiveError::Hmm(crate::hmm::HmmError::Io {
                file: path.to_path_buf(),
                source,
            })
        };
        let f = std::fs::File::create(path).map_err(io)?;
        let mut w = std::io::BufWriter::new(f);
        let mut header = vec!["t_s".to_string()];
        header.extend(self.feature_names.iter().cloned());
        header.extend(self.feature_names.iter().map(|n| format!("{n}_sd")));
        header.push("stance".into());
        header.push("state".into());
        writeln!(w, "{}", header.join(",")).map_err(io)?;
        for i in 0..self.times_s.len() {
            let mut row = vec![format!("{}", self.times_s[i])];
            if let (Some(m), Some(s)) = (self.means.get(i), self.sd.get(i)) {
                row.extend(m.iter().map(|v| format!("{v}")));
                row.extend(s.iter().map(|v| format!("{v}")));
            }
            row.push(
                self.stance
                    .get(i)
                    .map(|s| s.name().to_string())
                    .unwrap_or_default(),
            );
            row.push(self.state.get(i).map(|s| s.to_string()).unwrap_or_default());
            writeln!(w, "{}", row.join(",")).map_err(io)?;
        }
        w.flush().map_err(io)?;
        Ok(())
    }
}
