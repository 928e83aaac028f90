//! The evaluations: `mimic eval prediction`, `eval subjects` and `eval balance`.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand};
use mimic_core::mocap::load::load_clips;
use mimic_core::primitives::features::FeatureSet;
use mimic_core::runtime::corrupt::Corruption;

#[derive(Subcommand)]
pub enum EvalCommand {
    /// Stance-change timing of the predictor (the source paper's Table 1).
    Prediction(PredictionArgs),
    /// Leave-one-subject-out: each subject (the folder a clip lies in) held out once, the
    /// primitives learned from the others with the bundled models' settings; the held-out
    /// clips scored for stance-change timing and run on the simulated NAO (off, oracle,
    /// HMM). Per fold and pooled.
    Subjects(SubjectsArgs),
    /// The balance table: every clip through the runtime loop on the simulated NAO in
    /// direct mode, with the oracle and with the HMM predictor; a row per clip and mode,
    /// then the modes pooled.
    Balance(BalanceArgs),
}

#[derive(Args)]
pub struct PredictionArgs {
    /// Primitive model files (repeat for a database).
    #[arg(long, required = true)]
    model: Vec<PathBuf>,
    files: Vec<PathBuf>,
    #[arg(long, default_value_t = 1.2)]
    horizon_s: f64,
    /// Resample the test clips to this rate first, Hz.
    #[arg(long)]
    rate: Option<f64>,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct SubjectsArgs {
    files: Vec<PathBuf>,
    /// Seconds each clip's first frame is held first (0: the recordings as they are).
    #[arg(long, default_value_t = 0.5)]
    lead_in: f64,
    /// Resample the clips to this rate first, Hz.
    #[arg(long)]
    rate: Option<f64>,
    #[arg(long, default_value_t = 1.2)]
    horizon_s: f64,
    /// The recording whose pelvis sway the built standing and squatting clips carry
    /// (default: the one the bundled models were built with).
    #[arg(long)]
    sway: Option<PathBuf>,
    /// Stance-change timing only, no balance runs.
    #[arg(long)]
    prediction_only: bool,
    /// Feature set of the learned primitives (default: the one `mimic learn` uses).
    #[arg(long, value_enum)]
    features: Option<FeatureSet>,
    /// Clips scored when their subject is held out but never learned from (repeatable;
    /// also listed among FILES or not: they are added), e.g. walks on uneven terrain,
    /// which the bundled walking primitive leaves out.
    #[arg(long = "eval-only")]
    eval_only: Vec<PathBuf>,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct BalanceArgs {
    files: Vec<PathBuf>,
    /// Primitive model files of the HMM predictor (default: the bundled ones).
    #[arg(long)]
    model: Vec<PathBuf>,
    /// Seconds each clip's first frame is held first (0: the recordings as they are).
    #[arg(long, default_value_t = 0.5)]
    lead_in: f64,
    /// Resample the clips to this rate first, Hz.
    #[arg(long)]
    rate: Option<f64>,
    /// Runtime parameter TOML files over the defaults and the simulator's layer.
    #[arg(long)]
    params: Vec<PathBuf>,
    /// Corrupt the oracle's announced stance changes (a wrong predictor on purpose),
    /// e.g. `shift_s=0.2`, `wrong_foot_share=0.5`, `missing_share=0.3`,
    /// `spurious_per_s=0.5`, `jitter_sd_s=0.1`, `phase_loss_at_s=2.0`, `seed=3`
    /// (comma-separated).
    #[arg(long)]
    corrupt: Option<Corruption>,
    #[arg(long)]
    json: bool,
}

pub fn eval(command: EvalCommand) -> Result<()> {
    match command {
        EvalCommand::Prediction(a) => prediction(&a),
        #[cfg(feature = "sim")]
        EvalCommand::Subjects(a) => subjects(&a),
        #[cfg(feature = "sim")]
        EvalCommand::Balance(a) => balance(&a),
        #[cfg(not(feature = "sim"))]
        EvalCommand::Subjects(_) => Err(crate::not_built_in(
            "mimic eval subjects",
            "simulator",
            "sim",
        )),
        #[cfg(not(feature = "sim"))]
        EvalCommand::Balance(_) => Err(crate::not_built_in(
            "`mimic eval balance`",
            "simulator",
            "sim",
        )),
    }
}

fn prediction(a: &PredictionArgs) -> Result<()> {
    use mimic_core::primitives::{
        evaluate_prediction, EvalOptions, PredictorOptions, PrimitiveDatabase,
    };
    let db = PrimitiveDatabase::load(&a.model)?;
    let clips = load_clips(&a.files)?;
    let opts = EvalOptions {
        horizon_s: a.horizon_s,
        rate_hz: a.rate,
        ..EvalOptions::default()
    };
    let e = evaluate_prediction(&db, &clips, &opts, &PredictorOptions::default())?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&e)?);
    } else {
        let s = &e.timing_error_s;
        println!(
            "{} DS->SS changes scored ({} skipped), {} missed; timing error mean {:+.3} s, sd {:.3}, max {:+.3}, min {:+.3}",
            e.stance_changes, e.skipped, e.missed, s.mean, s.sd, s.max, s.min
        );
        for l in &e.by_lead_s {
            println!(
                "  lead {:.1} s: {} matched, {} missed, mean {:+.3} sd {:.3}",
                l.lead_s, l.matched, l.missed, l.timing_error_s.mean, l.timing_error_s.sd
            );
        }
        println!(
            "{} {:+.1} (predictions set aside)",
            recognition_line(&e.recognition),
            opts.recognition_floor_nats
        );
    }
    Ok(())
}

/// The recognition margins of evaluated frames, one line.
fn recognition_line(r: &mimic_core::primitives::eval::RecognitionStats) -> String {
    format!(
        "recognition margin over {} frames: p01 {:+.1}, p05 {:+.1}, median {:+.1} nats/frame; \
         {:.1} % of them below the floor",
        r.frames,
        r.p01_nats,
        r.p05_nats,
        r.median_nats,
        100.0 * r.below_floor_share
    )
}

/// One mode's pooled balance figures as `mimic eval balance` prints them.
#[cfg(feature = "sim")]
fn pooled_line(label: &str, p: &mimic_core::runtime::simulate::PooledFigures) -> String {
    format!(
        "{label:>6}: falls {} of {} runs, {} of {} followed lifts without delay ({:.0} %), {} \
         missed, mean delay {:.3} s, true CoP min {:+.1} mm, tipping {:.2} s, tilt max {:.1} \
         deg, limit breaches {}, prediction set aside {:.0} % of the time ({:.0} % no primitive \
         explained the motion)",
        p.falls,
        p.runs,
        p.without_delay,
        p.followed,
        100.0 * p.without_delay_share(),
        p.missed,
        p.mean_delay_s,
        p.cop_margin_min_m * 1e3,
        p.tipping_s,
        p.max_torso_tilt_rad.to_degrees(),
        p.joint_limit_breaches,
        100.0 * p.fallback_share,
        100.0 * p.unrecognised_share
    )
}

/// One run of the balance table as `mimic eval balance` prints it.
#[cfg(feature = "sim")]
fn run_line(run: &mimic_core::runtime::simulate::BalanceRun) -> String {
    let (r, d) = (&run.report, &run.report.delay_s);
    format!(
        "{:>10} {:>6}: {}  {}/{} lifts without delay, {} missed, mean {:.3} s, true CoP min \
         {:+.1} mm, tipping {:.2} s, tilt max {:.1} deg, limit breaches {}",
        run.clip,
        run.mode,
        if r.fell { "FELL" } else { "up  " },
        d.zero_count,
        d.count,
        d.missed,
        d.mean,
        r.cop_margin_m.min * 1e3,
        r.tipping_s,
        r.max_torso_tilt_rad.to_degrees(),
        r.joint_limit_breaches
    )
}

#[cfg(feature = "sim")]
fn balance(a: &BalanceArgs) -> Result<()> {
    use mimic_core::primitives::{models_or_bundled, PrimitiveDatabase};
    use mimic_core::runtime::simulate::{balance_table, SimulateOptions, BALANCE_MODES};
    use mimic_core::runtime::{Backend, RuntimeParams};
    let layers: Vec<&std::path::Path> = a.params.iter().map(PathBuf::as_path).collect();
    let base = SimulateOptions {
        lead_in_s: a.lead_in,
        params: RuntimeParams::load_for_backend(&Backend::Sim, &layers)?,
        corruption: a.corrupt.unwrap_or_default(),
        ..SimulateOptions::default()
    };
    let db = PrimitiveDatabase::load(&models_or_bundled(&a.model))?;
    let robot = mimic_core::kinematics::RobotModel::nao_v50()?;
    let mut clips = Vec::with_capacity(a.files.len());
    for file in &a.files {
        let mut clip = crate::motion::load(file)?;
        if let Some(r) = a.rate {
            clip = clip.resample(r);
        }
        let name = file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        clips.push((name, clip));
    }
    let table = balance_table(&robot, &clips, &base, &db, &mut |run| {
        if !a.json {
            println!("{}", run_line(run));
        }
    })?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&table)?);
    } else {
        for (mode, _) in BALANCE_MODES {
            if let Some(p) = table.pooled.get(mode) {
                println!("pooled {}", pooled_line(mode, p));
            }
        }
    }
    Ok(())
}

#[cfg(feature = "sim")]
fn print_fold(f: &mimic_core::runtime::subjects::SubjectFold) {
    let p = &f.prediction;
    let s = &p.timing_error_s;
    println!(
        "{}: learned from {} clips of the other subjects, {} held out",
        f.subject,
        f.training_clips,
        p.clips.len()
    );
    println!(
        "  stance changes: {} scored ({} skipped), {} missed; timing error mean {:+.3} s, sd {:.3}",
        p.stance_changes, p.skipped, p.missed, s.mean, s.sd
    );
    println!("  {}", recognition_line(&p.recognition));
    for (label, pooled) in &f.pooled {
        if pooled.runs > 0 {
            println!("  {}", pooled_line(label, pooled));
        }
    }
}

#[cfg(feature = "sim")]
fn subjects(a: &SubjectsArgs) -> Result<()> {
    use mimic_core::primitives::{bundled_sway_path, EvalOptions, LearnOptions};
    use mimic_core::runtime::simulate::SimulateOptions;
    use mimic_core::runtime::subjects::{leave_one_subject_out, SubjectClips, SubjectsOptions};
    let mut all: Vec<&PathBuf> = a.files.iter().collect();
    all.extend(a.eval_only.iter().filter(|f| !a.files.contains(f)));
    let subjects = SubjectClips::by_folder(&all)?;
    let sway_path = a.sway.clone().unwrap_or_else(bundled_sway_path);
    let sway = crate::motion::load(&sway_path)?;
    let options = SubjectsOptions {
        eval: EvalOptions {
            horizon_s: a.horizon_s,
            rate_hz: a.rate,
            ..EvalOptions::default()
        },
        simulate: SimulateOptions {
            lead_in_s: a.lead_in,
            ..SimulateOptions::default()
        },
        sway,
        prediction_only: a.prediction_only,
        features: a.features.unwrap_or(LearnOptions::default().feature_set),
        eval_only: a
            .eval_only
            .iter()
            .map(|f| f.display().to_string())
            .collect(),
    };
    let report = leave_one_subject_out(&subjects, &options, &mut |f| {
        if !a.json {
            print_fold(f);
        }
    })?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    let p = &report.prediction;
    let s = &p.timing_error_s;
    println!(
        "pooled over {} held-out subjects: stance changes {} scored ({} skipped), {} missed; timing error mean {:+.3} s, sd {:.3}, max {:+.3}, min {:+.3}",
        report.folds.len(),
        p.stance_changes,
        p.skipped,
        p.missed,
        s.mean,
        s.sd,
        s.max,
        s.min
    );
    println!(
        "pooled recognition: {:.1} % of {} held-out frames below the floor",
        100.0 * p.below_recognition_floor_share,
        p.recognition_frames
    );
    for (label, pooled) in &report.pooled {
        if pooled.runs > 0 {
            println!("pooled {}", pooled_line(label, pooled));
        }
    }
    Ok(())
}
