//! Motion primitives: `mimic learn`, `predict`, `reproduce` and `hmm fit`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use mimic_core::mocap::load::load_clips;
use mimic_core::primitives::features::FeatureSet;
use mimic_core::primitives::BuildKind;
use serde_json::json;

use crate::motion::load;

#[derive(Args)]
pub struct LearnArgs {
    files: Vec<PathBuf>,
    /// Model file to write.
    #[arg(short, long)]
    out: PathBuf,
    /// Number of HMM states.
    #[arg(long, default_value_t = 20)]
    states: usize,
    /// EM iterations.
    #[arg(long, default_value_t = 30)]
    iters: usize,
    /// Feature set: walking-normalised (leg lengths, independent of body size),
    /// walking (metres) or walking-no-stance.
    #[arg(long, value_enum, default_value_t = FeatureSet::WalkingNormalised)]
    features: FeatureSet,
    /// Primitive name.
    #[arg(long, default_value = "walking")]
    name: String,
    /// Build the training clips from the files instead of using them as they are:
    /// `standing` or `squatting` (from each file's double-support frame with the feet
    /// closest together, moved by the pelvis sway of --sway).
    #[arg(long, value_enum)]
    build: Option<BuildKind>,
    /// Recording whose pelvis sway is used by --build.
    #[arg(long)]
    sway: Option<PathBuf>,
    /// Fixed cycle period in seconds (default: gait cycles from the stance; 2 s with --build).
    #[arg(long)]
    period_s: Option<f64>,
    /// Ridge added to the feature covariances (m^2, (m/s)^2).
    #[arg(long, default_value_t = 1e-3)]
    ridge: f64,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct PredictArgs {
    /// Primitive model files (repeat for a database).
    #[arg(long, required = true)]
    model: Vec<PathBuf>,
    file: PathBuf,
    #[arg(long, default_value_t = 1.2)]
    horizon_s: f64,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct ReproduceArgs {
    #[arg(long)]
    model: PathBuf,
    /// Duration, seconds.
    #[arg(long)]
    duration: f64,
    /// CSV file to write.
    #[arg(short, long)]
    out: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
pub enum HmmCommand {
    /// Baum-Welch on a CSV (first column the sequence id) from an init JSON (hmm_oracle.py
    /// formats); prints the log-likelihood after K M-steps (hmmlearn's score() after fit).
    Fit(HmmFitArgs),
}

#[derive(Args)]
pub struct HmmFitArgs {
    #[arg(long)]
    data: PathBuf,
    #[arg(long)]
    init: PathBuf,
    #[arg(long, default_value_t = 50)]
    iters: usize,
    /// Ridge added to the covariance diagonals after each M-step (0: maximum likelihood).
    #[arg(long, default_value_t = 0.0)]
    ridge: f64,
    #[arg(long)]
    json: bool,
}

/// The period of the built clips when `--period-s` is not given (s).
const BUILT_PERIOD_S: f64 = 2.0;

/// A progress bar over EM iterations.
fn em_bar(iters: usize, template: Option<&str>) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(iters as u64);
    if let Some(t) = template {
        bar.set_style(
            indicatif::ProgressStyle::with_template(t)
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
    }
    bar
}

pub fn learn(a: &LearnArgs) -> Result<()> {
    use mimic_core::primitives::{
        build_training_clips, learn_primitive, CycleSource, LearnOptions,
    };
    let mut opts = LearnOptions {
        name: a.name.clone(),
        feature_set: a.features,
        n_states: a.states,
        n_iter: a.iters,
        ridge: a.ridge,
        ..LearnOptions::default()
    };
    let source = load_clips(&a.files)?;
    let clips = match a.build {
        None => source,
        Some(kind) => {
            let sway_path = a
                .sway
                .as_deref()
                .context("--build needs --sway FILE (a recording whose pelvis sway is used)")?;
            let sway = load(sway_path)?;
            let period_s = a.period_s.unwrap_or(BUILT_PERIOD_S);
            let sway_name = sway_path.display().to_string();
            build_training_clips(
                &source,
                kind,
                &sway,
                &sway_name,
                period_s,
                &opts.stance_params,
            )?
        }
    };
    if let Some(p) = a.period_s {
        opts.cycle = CycleSource::Fixed { period_s: p };
    } else if a.build.is_some() {
        opts.cycle = CycleSource::Fixed {
            period_s: BUILT_PERIOD_S,
        };
    }
    let bar = em_bar(a.iters, Some("{bar:40} {pos}/{len} EM iterations  {msg}"));
    let (model, report) = learn_primitive(&clips, &opts, &mut |_, ll| {
        bar.set_message(format!("log-likelihood {ll:.3}"));
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    let out = &a.out;
    model.save(out)?;
    if a.json {
        let v = json!({"model": out.display().to_string(), "primitive": a.name, "report": report,
            "stance_events": model.meta().stance_events});
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "{}: `{}` from {} files, {} frames, {} cycles of {:.3} s, {} states, {} iterations, log-likelihood {:.3}, {:.2} s",
            out.display(),
            a.name,
            clips.len(),
            report.n_frames,
            report.n_cycles,
            report.period_s,
            a.states,
            report.loglik_history.len(),
            report.loglik_final,
            report.learn_time_s
        );
        for e in &model.meta().stance_events {
            println!(
                "  phase {:6.3} s  {} -> {}",
                e.phase_s,
                e.from.name(),
                e.to.name()
            );
        }
    }
    Ok(())
}

pub fn predict(a: &PredictArgs) -> Result<()> {
    use mimic_core::primitives::{Predictor, PredictorOptions, PrimitiveDatabase};
    let db = PrimitiveDatabase::load(&a.model)?;
    let names: Vec<String> = db
        .primitives()
        .iter()
        .map(|p| p.name().to_string())
        .collect();
    let clip = load(&a.file)?;
    let horizon_s = a.horizon_s;
    let opts = PredictorOptions {
        horizon_s,
        ..PredictorOptions::default()
    };
    let mut pred = Predictor::new(db, clip.rate_hz, opts)?;
    let mut frames = Vec::new();
    for f in &clip.frames {
        let p = match pred.step(f) {
            Ok(p) => p,
            Err(e) => {
                if !a.json {
                    println!("{:8.3} s  {e}", f.t_s);
                }
                continue;
            }
        };
        let coming = p.changes.iter().filter(|c| c.ahead_s <= horizon_s);
        let name = names.get(p.primitive).cloned().unwrap_or_default();
        if a.json {
            let changes: Vec<_> = coming
                .map(|c| json!({"t_s": c.t_s, "from": c.from.name(), "to": c.to.name()}))
                .collect();
            let lls: serde_json::Map<String, serde_json::Value> = names
                .iter()
                .zip(&p.log_likelihoods)
                .map(|(n, l)| (n.clone(), json!(l.is_finite().then_some(*l))))
                .collect();
            frames.push(json!({"t_s": p.t_s, "primitive": name, "state": p.state,
                "phase_s": p.phase_s, "velocity_factor": p.velocity_factor,
                "stance": p.stance.name(), "log_likelihoods": lls, "changes": changes}));
        } else {
            let next: Vec<String> = coming
                .map(|c| format!("{:.3} {}->{}", c.t_s, c.from.name(), c.to.name()))
                .collect();
            println!(
                "{:8.3} s  {:10} state {:2} phase {:.3} v {:.2} {}  next: {}",
                p.t_s,
                name,
                p.state,
                p.phase_s,
                p.velocity_factor,
                p.stance.name(),
                next.join(", ")
            );
        }
    }
    if a.json {
        let v = json!({"file": a.file.display().to_string(), "rate_hz": clip.rate_hz,
            "horizon_s": horizon_s, "primitives": names, "frames": frames});
        println!("{}", serde_json::to_string_pretty(&v)?);
    }
    Ok(())
}

pub fn reproduce(a: &ReproduceArgs) -> Result<()> {
    use mimic_core::primitives::{reproduce_primitive, PrimitiveModel};
    let m = PrimitiveModel::load(&a.model)?;
    let duration = a.duration;
    let r = reproduce_primitive(&m, duration, None)?;
    if let Some(p) = &a.out {
        r.write_csv(p)?;
    }
    let changes: Vec<_> = r
        .stance_changes()
        .iter()
        .map(|(t, a, b)| json!({"t_s": t, "from": a.name(), "to": b.name()}))
        .collect();
    if a.json {
        let v = json!({"model": a.model.display().to_string(), "primitive": r.primitive,
            "frames": r.times_s.len(), "duration_s": duration, "stance_changes": changes,
            "trajectory": if a.out.is_none() { Some(&r) } else { None }});
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "{}: `{}` reproduced for {duration} s ({} frames), {} stance changes{}",
            a.model.display(),
            r.primitive,
            r.times_s.len(),
            changes.len(),
            a.out
                .as_ref()
                .map(|p| format!(", written to {}", p.display()))
                .unwrap_or_default()
        );
    }
    Ok(())
}

pub fn hmm_fit(a: &HmmFitArgs) -> Result<()> {
    use mimic_core::hmm::{fit_files, CovarianceRegularisation, FitOptions, ScatterPrior};
    let opts = FitOptions {
        n_iter: a.iters,
        regularisation: CovarianceRegularisation {
            ridge: a.ridge,
            prior: ScatterPrior::None,
        },
        ..FitOptions::default()
    };
    let bar = em_bar(a.iters, None);
    let out = fit_files(&a.data, &a.init, &opts, &mut |_, ll| {
        bar.set_message(format!("log-likelihood {ll:.6}"));
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "{} ({} sequences, {} frames, {} dims), {} states, {} iterations: log_likelihood {:.10} (initial {:.6}), {:.3} s",
            a.data.display(),
            out.n_sequences,
            out.n_frames,
            out.dim,
            out.n_states,
            out.n_iter,
            out.log_likelihood,
            out.loglik_init,
            out.fit_time_s
        );
    }
    Ok(())
}
