//! `mimic`: the headless command-line interface. Thin: parses arguments, calls the
//! library, prints human-readable text or JSON.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use mimic_core::mocap::load::load_clip;
use mimic_core::mocap::stance::{estimate_clip, StanceParams};
use serde_json::json;

/// `println!` that ends the program when its standard output is gone (a pipe into `head`
/// closed early: exit status 141, as a shell reports SIGPIPE; any other write error: 1),
/// where `println!` would panic.
macro_rules! println {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = writeln!(std::io::stdout().lock(), $($arg)*) {
            std::process::exit(if e.kind() == std::io::ErrorKind::BrokenPipe { 141 } else { 1 });
        }
    }};
}

#[derive(Parser)]
#[command(
    name = "mimic",
    version,
    about = "Mimic: whole-body human motion imitation by NAO"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Summarise a motion file (format, frames, rate, segments, units, ground offset).
    Inspect {
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Per-frame foot stance (DS/LS/RS) and the stance changes of a motion file.
    Stance {
        file: PathBuf,
        #[arg(long)]
        json: bool,
        /// Stance parameters (TOML, fields of StanceParams); defaults otherwise.
        #[arg(long)]
        params: Option<PathBuf>,
    },
    /// Compare the stance estimator with force-plate contact on gait trials (C3D, or TRC
    /// with a `.forces` file beside it).
    StanceEval {
        files: Vec<PathBuf>,
        #[arg(long)]
        json: bool,
        #[arg(long)]
        params: Option<PathBuf>,
        /// Vertical force threshold of plate contact, newtons.
        #[arg(long, default_value_t = 20.0)]
        threshold_n: f64,
    },
    /// Replay a motion file as a live Xsens MVN (MXTP02) UDP stream in real time.
    Stream {
        file: PathBuf,
        /// Destination HOST:PORT (the MVN default port is 9763).
        #[arg(long, default_value = "127.0.0.1:9763")]
        to: String,
        /// Sample rate, Hz (default: the clip's own rate; other rates resample).
        #[arg(long)]
        rate: Option<f64>,
        /// Loop the clip until interrupted.
        #[arg(long = "loop")]
        looping: bool,
        /// Local IP address to send from (a receiver pinned to another sender drops
        /// these datagrams; on loopback, e.g. 127.0.0.2, plays a second sender).
        #[arg(long)]
        from: Option<std::net::IpAddr>,
        #[arg(long)]
        json: bool,
    },
    /// Retarget a motion file onto a robot: joint trajectories CSV (time + independent
    /// joints in actuator order, rad) and a report (limit violations, tracking errors,
    /// solve times).
    Retarget {
        file: PathBuf,
        /// Robot URDF (default: the embedded NAO V50).
        #[arg(long)]
        robot: Option<PathBuf>,
        /// Mapping TOML file, or `auto` to infer one from the URDF (default: the shipped
        /// mapping for NAO/OP3, auto otherwise).
        #[arg(long)]
        mapping: Option<String>,
        /// Write the mapping used as TOML (e.g. an auto mapping to edit).
        #[arg(long)]
        write_mapping: Option<PathBuf>,
        /// Joint trajectories CSV.
        #[arg(short, long)]
        out: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Learn a motion primitive (periodic HMM with temporal Gaussians) from motion files.
    Learn {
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
        #[arg(long, default_value = "walking-normalised")]
        features: String,
        /// Primitive name.
        #[arg(long, default_value = "walking")]
        name: String,
        /// Build the training clips from the files instead of using them as they are:
        /// `standing` or `squatting` (from each file's double-support frame with the feet
        /// closest together, moved by the pelvis sway of --sway).
        #[arg(long)]
        build: Option<String>,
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
    },
    /// Recognise the primitive and predict the next stance changes, frame by frame.
    Predict {
        /// Primitive model files (repeat for a database).
        #[arg(long, required = true)]
        model: Vec<PathBuf>,
        file: PathBuf,
        #[arg(long, default_value_t = 1.2)]
        horizon_s: f64,
        #[arg(long)]
        json: bool,
    },
    /// Reproduce a primitive by GMR for a duration (features, their sd, stance, state).
    Reproduce {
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
    },
    /// Plain HMM tools.
    Hmm {
        #[command(subcommand)]
        command: HmmCommand,
    },
    /// Evaluations.
    Eval {
        #[command(subcommand)]
        command: EvalCommand,
    },
    /// Run the imitation loop: source (mvn://HOST:PORT, a motion file or a session folder)
    /// onto a robot backend (sim, mock, lola or lola:PATH), optionally recording a session
    /// and logging to rerun.
    Run {
        #[arg(long)]
        source: String,
        #[arg(long, default_value = "sim")]
        robot: String,
        /// The mode (default: the source session's, else predict).
        #[arg(long, value_enum)]
        mode: Option<CliMode>,
        /// Predict mode's source of stance changes (default: the parameters', hmm).
        #[arg(long, value_enum)]
        prediction: Option<CliPrediction>,
        /// Loop a clip source forever at a matching gait phase, the root carried on (give
        /// --duration-s to end).
        #[arg(long = "loop")]
        looping: bool,
        /// New session folder to record into (never overwritten).
        #[arg(long)]
        record: Option<PathBuf>,
        /// Stop after this many seconds of robot time.
        #[arg(long)]
        duration_s: Option<f64>,
        /// Parameter TOML files applied over the defaults, in order (robot, session).
        #[arg(long)]
        params: Vec<PathBuf>,
        /// Primitive model files for the predict and reproduce modes (repeat for a
        /// database; default: the source session's `model`/`models`).
        #[arg(long)]
        model: Vec<PathBuf>,
        /// Write a rerun recording (.rrd) of every tick.
        #[arg(long)]
        rrd: Option<PathBuf>,
        /// Stream every tick to a rerun viewer (HOST:PORT or rerun+http://HOST:PORT/proxy).
        #[arg(long)]
        rerun: Option<String>,
    },
    /// Run the full balanced imitation pipeline on the simulated NAO.
    Simulate {
        /// Human clip (BVH, MVNX, C3D, TRC).
        file: PathBuf,
        /// Primitive model files for `--prediction on` (default: the bundled walking,
        /// standing and squatting models).
        #[arg(long)]
        model: Vec<PathBuf>,
        /// hmm (predict mode with the HMM predictor; `on` is an alias), off (direct mode: the
        /// robot lags by the preview length) or oracle (predict mode with the clip's own
        /// future stance changes: an upper bound).
        #[arg(long, value_enum, default_value_t = SimPrediction::Hmm)]
        prediction: SimPrediction,
        /// Runtime parameter TOML files applied over the defaults and the simulator's robot
        /// layer, in order (the same files as `mimic run --params`).
        #[arg(long)]
        params: Vec<PathBuf>,
        /// Simulator parameter TOML (a `SimConfig` table: physics step, solver substeps,
        /// servo gains, friction, sensor noise, …).
        #[arg(long)]
        sim: Option<PathBuf>,
        /// Seconds the clip's first frame is held before it plays (the human stands in the
        /// first pose, as a live session starts; 0: the recording as it is). CMU walks lift
        /// the first foot 70-100 ms in, too soon for any prediction; the default 0.5 measures
        /// the delays of a walk that starts from standing.
        #[arg(long, default_value_t = 0.5)]
        lead_in: f64,
        /// Resample the clip to this rate first, Hz (a stream of another rate).
        #[arg(long)]
        rate: Option<f64>,
        #[arg(long)]
        json: bool,
        /// Write a rerun recording (.rrd) of every simulated tick.
        #[arg(long)]
        rrd: Option<PathBuf>,
        /// Stream every simulated tick to a rerun viewer (HOST:PORT or rerun+http://…).
        #[arg(long)]
        rerun: Option<String>,
    },
    /// Re-run a recorded session; --check compares every command bit for bit; --rrd/--rerun
    /// export the replayed ticks to rerun.
    Replay {
        session: PathBuf,
        #[arg(long)]
        check: bool,
        /// Write a rerun recording (.rrd) of the replayed ticks.
        #[arg(long)]
        rrd: Option<PathBuf>,
        /// Stream the replayed ticks to a rerun viewer.
        #[arg(long)]
        rerun: Option<String>,
    },
}

/// `mimic run --mode`.
#[derive(Copy, Clone, Debug, PartialEq, Eq, clap::ValueEnum)]
enum CliMode {
    /// The retargeted human, balanced on the reference delayed by the preview length.
    Direct,
    /// The retargeted human, balanced with the predicted stance changes.
    Predict,
    /// A learned primitive reproduced by GMR, balanced.
    Reproduce,
}

impl From<CliMode> for mimic_core::runtime::Mode {
    fn from(m: CliMode) -> Self {
        match m {
            CliMode::Direct => mimic_core::runtime::Mode::Direct,
            CliMode::Predict => mimic_core::runtime::Mode::Predict,
            CliMode::Reproduce => mimic_core::runtime::Mode::Reproduce,
        }
    }
}

/// `mimic run --prediction`.
#[derive(Copy, Clone, Debug, PartialEq, Eq, clap::ValueEnum)]
enum CliPrediction {
    /// The HMM predictor of the primitive models.
    Hmm,
    /// The clip source's own future stance changes.
    Oracle,
    /// None: the reference delayed by the preview length.
    None,
}

/// The mode a session folder names (`None`: not a session, or none named).
fn session_mode(source: &str) -> Result<Option<mimic_core::runtime::Mode>> {
    let path = std::path::Path::new(source);
    if !mimic_core::session::is_session_dir(path) {
        return Ok(None);
    }
    Ok(mimic_core::session::SessionFile::load(path)?.mode)
}

impl From<CliPrediction> for mimic_core::runtime::PredictionSource {
    fn from(p: CliPrediction) -> Self {
        match p {
            CliPrediction::Hmm => mimic_core::runtime::PredictionSource::Hmm,
            CliPrediction::Oracle => mimic_core::runtime::PredictionSource::Oracle,
            CliPrediction::None => mimic_core::runtime::PredictionSource::None,
        }
    }
}

/// `mimic simulate --prediction`.
#[derive(Copy, Clone, Debug, PartialEq, Eq, clap::ValueEnum)]
enum SimPrediction {
    /// Predict mode with the HMM predictor of the primitive models.
    #[value(alias = "on")]
    Hmm,
    /// Direct mode: no prediction.
    Off,
    /// Predict mode with the clip's own future stance changes.
    Oracle,
}

#[derive(Subcommand)]
enum HmmCommand {
    /// Baum-Welch on a CSV (first column the sequence id) from an init JSON (hmm_oracle.py
    /// formats); prints the log-likelihood after K M-steps (hmmlearn's score() after fit).
    Fit {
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
    },
}

#[derive(Subcommand)]
enum EvalCommand {
    /// Stance-change timing of the predictor (the source paper's Table 1).
    Prediction {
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
    },
    /// Leave-one-subject-out: each subject (the folder a clip lies in) held out once, the
    /// primitives learned from the others with the bundled models' settings; the held-out
    /// clips scored for stance-change timing and run on the simulated NAO (off, oracle,
    /// HMM). Per fold and pooled.
    Subjects {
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
        #[arg(long)]
        features: Option<String>,
        /// Clips scored when their subject is held out but never learned from (repeatable;
        /// also listed among FILES or not: they are added), e.g. walks on uneven terrain,
        /// which the bundled walking primitive leaves out.
        #[arg(long = "eval-only")]
        eval_only: Vec<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// The balance table: every clip through the runtime loop on the simulated NAO in
    /// direct mode, with the oracle and with the HMM predictor; a row per clip and mode,
    /// then the modes pooled.
    Balance {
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
        corrupt: Option<String>,
        #[arg(long)]
        json: bool,
    },
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Inspect { file, json } => inspect(&file, json),
        Command::Stance { file, json, params } => stance(&file, json, params.as_deref()),
        Command::Retarget {
            file,
            robot,
            mapping,
            write_mapping,
            out,
            json,
        } => retarget(
            &file,
            robot.as_deref(),
            mapping.as_deref(),
            write_mapping.as_deref(),
            out.as_deref(),
            json,
        ),
        Command::Stream {
            file,
            to,
            rate,
            looping,
            from,
            json,
        } => stream(&file, &to, rate, looping, from, json),
        Command::StanceEval {
            files,
            json,
            params,
            threshold_n,
        } => stance_eval(&files, json, params.as_deref(), threshold_n),
        Command::Learn {
            files,
            out,
            states,
            iters,
            features,
            name,
            build,
            sway,
            period_s,
            ridge,
            json,
        } => learn(
            &files,
            &out,
            (states, iters, ridge),
            &features,
            &name,
            (build.as_deref(), sway.as_deref(), period_s),
            json,
        ),
        Command::Predict {
            model,
            file,
            horizon_s,
            json,
        } => predict(&model, &file, horizon_s, json),
        Command::Reproduce {
            model,
            duration,
            out,
            json,
        } => reproduce(&model, duration, out.as_deref(), json),
        Command::Hmm {
            command:
                HmmCommand::Fit {
                    data,
                    init,
                    iters,
                    ridge,
                    json,
                },
        } => hmm_fit(&data, &init, iters, ridge, json),
        Command::Eval {
            command:
                EvalCommand::Prediction {
                    model,
                    files,
                    horizon_s,
                    rate,
                    json,
                },
        } => eval_prediction(&model, &files, horizon_s, rate, json),
        Command::Eval {
            command:
                EvalCommand::Subjects {
                    files,
                    lead_in,
                    rate,
                    horizon_s,
                    sway,
                    prediction_only,
                    features,
                    eval_only,
                    json,
                },
        } => {
            let features = match features.as_deref() {
                Some(name) => mimic_core::primitives::features::FeatureSet::parse(name)
                    .with_context(|| format!("unknown feature set `{name}`"))?,
                None => mimic_core::primitives::LearnOptions::default().feature_set,
            };
            #[cfg(feature = "sim")]
            {
                eval_subjects(
                    (&files, &eval_only),
                    (lead_in, rate, horizon_s),
                    sway.as_deref(),
                    (prediction_only, features),
                    json,
                )
            }
            #[cfg(not(feature = "sim"))]
            {
                let _ = (files, eval_only, lead_in, rate, horizon_s, sway);
                let _ = (prediction_only, features, json);
                Err(not_built_in("mimic eval subjects", "simulator", "sim"))
            }
        }
        Command::Eval {
            command:
                EvalCommand::Balance {
                    files,
                    model,
                    lead_in,
                    rate,
                    params,
                    corrupt,
                    json,
                },
        } => {
            let corruption = match corrupt.as_deref() {
                Some(text) => toml::from_str(&text.replace(',', "\n"))
                    .with_context(|| format!("--corrupt {text:?}"))?,
                None => mimic_core::runtime::corrupt::Corruption::default(),
            };
            #[cfg(feature = "sim")]
            {
                eval_balance(&files, &model, (lead_in, rate), &params, &corruption, json)
            }
            #[cfg(not(feature = "sim"))]
            {
                let _ = (files, model, lead_in, rate, params, corruption, json);
                Err(not_built_in("`mimic eval balance`", "simulator", "sim"))
            }
        }
        Command::Run {
            source,
            robot,
            mode,
            prediction,
            looping,
            record,
            duration_s,
            params,
            model,
            rrd,
            rerun,
        } => {
            let mode = match mode {
                Some(m) => m.into(),
                None => session_mode(&source)?.unwrap_or(mimic_core::runtime::Mode::Predict),
            };
            let config = mimic_core::session::RunConfig {
                source,
                backend: robot,
                mode,
                record,
                duration_s,
                params_files: params,
                models: model,
                rrd,
                rerun_addr: rerun,
                looping,
                prediction: prediction.map(Into::into),
            };
            let summary = mimic_core::session::run(&config, None, None)?;
            println!("{}", serde_json::to_string_pretty(&summary)?);
            Ok(())
        }
        Command::Simulate {
            file,
            model,
            prediction,
            params,
            sim,
            lead_in,
            rate,
            json,
            rrd,
            rerun,
        } => {
            #[cfg(feature = "sim")]
            {
                simulate(
                    &file,
                    &model,
                    (prediction, lead_in, rate),
                    (&params, sim.as_deref()),
                    json,
                    (rrd.as_deref(), rerun.as_deref()),
                )
            }
            #[cfg(not(feature = "sim"))]
            {
                let _ = (
                    file, model, prediction, lead_in, rate, params, sim, json, rrd, rerun,
                );
                Err(not_built_in("`mimic simulate`", "simulator", "sim"))
            }
        }
        Command::Replay {
            session,
            check,
            rrd,
            rerun,
        } => {
            let report = match (&rrd, &rerun) {
                (None, None) => mimic_core::session::replay::replay(&session, check)?,
                #[cfg(feature = "rerun")]
                _ => mimic_core::session::replay::replay_to_rerun(
                    &session,
                    check,
                    rrd.as_deref(),
                    rerun.as_deref(),
                )?,
                #[cfg(not(feature = "rerun"))]
                _ => {
                    return Err(not_built_in(
                        "`mimic replay --rrd/--rerun`",
                        "rerun logging",
                        "rerun",
                    ))
                }
            };
            println!("{}", serde_json::to_string_pretty(&report)?);
            if report.skipped_tail_bytes > 0 {
                eprintln!(
                    "note: {} ends in a torn tail of {} bytes (the recorder was stopped while \
                     writing); the records before it replayed",
                    session.display(),
                    report.skipped_tail_bytes
                );
            }
            if let Some(d) = report.damage {
                if check {
                    anyhow::bail!(
                        "{}/records.mpk is damaged: {d}; replayed the {} ticks before it",
                        session.display(),
                        report.ticks
                    );
                }
                eprintln!("warning: {}/records.mpk is damaged: {d}", session.display());
            }
            if check && !report.is_exact() {
                anyhow::bail!(
                    "replay of {} does not reproduce the recorded commands",
                    session.display()
                );
            }
            Ok(())
        }
    }
}

fn inspect(file: &std::path::Path, as_json: bool) -> Result<()> {
    let clip = load_clip(file).with_context(|| format!("loading {}", file.display()))?;
    let segments: Vec<&str> = clip.present_segments().iter().map(|s| s.name()).collect();
    let v = json!({
        "file": file.display().to_string(),
        "format": clip.meta.format,
        "skeleton": clip.meta.skeleton,
        "frames": clip.frames.len(),
        "rate_hz": clip.rate_hz,
        "duration_s": clip.duration_s(),
        "segments": segments,
        "units": clip.meta.unit.symbol(),
        "converted_from_y_up": clip.meta.converted_from_y_up,
        "ground_offset_m": clip.meta.ground_offset_m,
        "dropped_calibration_frames": clip.meta.dropped_calibration_frames,
        "has_contacts": clip.contacts.is_some(),
    });
    if as_json {
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "{}: {} ({}), {} frames at {:.2} Hz = {:.3} s, {} segments, units {}, ground offset {:+.4} m, {} calibration frames dropped",
            file.display(),
            clip.meta.format,
            clip.meta.skeleton,
            clip.frames.len(),
            clip.rate_hz,
            clip.duration_s(),
            segments.len(),
            clip.meta.unit.symbol(),
            clip.meta.ground_offset_m,
            clip.meta.dropped_calibration_frames
        );
    }
    Ok(())
}

fn load_stance_params(path: Option<&std::path::Path>) -> Result<StanceParams> {
    match path {
        None => Ok(StanceParams::default()),
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str(&text).with_context(|| format!("parsing {}", p.display()))
        }
    }
}

fn stance(file: &std::path::Path, as_json: bool, params: Option<&std::path::Path>) -> Result<()> {
    let params = load_stance_params(params)?;
    let clip = load_clip(file).with_context(|| format!("loading {}", file.display()))?;
    let track = estimate_clip(&clip, &params);
    if as_json {
        let frames: Vec<_> = track
            .t_s
            .iter()
            .zip(&track.stance)
            .map(|(t, s)| json!({"t_s": t, "stance": s.name()}))
            .collect();
        let changes: Vec<_> = track
            .changes
            .iter()
            .map(|c| json!({"t_s": c.t_s, "from": c.from.name(), "to": c.to.name()}))
            .collect();
        let v = json!({"file": file.display().to_string(), "rate_hz": clip.rate_hz, "frames": frames, "changes": changes, "steps": track.step_count()});
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "{}: {} frames, {} steps",
            file.display(),
            track.t_s.len(),
            track.step_count()
        );
        for c in &track.changes {
            println!("  {:8.3} s  {} -> {}", c.t_s, c.from.name(), c.to.name());
        }
    }
    Ok(())
}

fn stance_eval(
    files: &[PathBuf],
    as_json: bool,
    params: Option<&std::path::Path>,
    threshold_n: f64,
) -> Result<()> {
    let params = load_stance_params(params)?;
    let opts = mimic_core::mocap::forceplate::GroundTruthOptions {
        threshold_n,
        ..Default::default()
    };
    let paths: Vec<&std::path::Path> = files.iter().map(|p| p.as_path()).collect();
    let s = mimic_core::mocap::stance_eval::evaluate(&paths, &params, &opts)?;
    if as_json {
        let v = json!({
            "agreement": s.agreement,
            "onset_error_s": {"mean": s.onset_error_mean_s, "max": s.onset_error_max_abs_s},
            "onsets": s.onsets,
            "missed_onsets": s.missed_onsets,
            "trials": s.trials,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        for t in &s.trials {
            println!(
                "{}: agreement {:.1} % of {} foot-frames, onset errors {:?} s, missed {}",
                t.file,
                100.0 * t.agreement,
                t.known_foot_frames,
                t.onset_errors_s,
                t.missed_onsets
            );
        }
        println!(
            "pooled: agreement {:.2} %, onset error mean {:+.3} s, max |{:.3}| s, {} onsets, {} missed",
            100.0 * s.agreement,
            s.onset_error_mean_s,
            s.onset_error_max_abs_s,
            s.onsets,
            s.missed_onsets
        );
    }
    Ok(())
}

fn stream(
    file: &std::path::Path,
    to: &str,
    rate: Option<f64>,
    looping: bool,
    from: Option<std::net::IpAddr>,
    as_json: bool,
) -> Result<()> {
    use mimic_core::mocap::mvn_stream::{MvnSender, SenderConfig};
    let clip = load_clip(file).with_context(|| format!("loading {}", file.display()))?;
    let mut tx = MvnSender::connect(
        to,
        SenderConfig {
            rate_hz: rate,
            looping,
            from,
            ..Default::default()
        },
    )
    .with_context(|| format!("connecting to {to}"))?;
    let stop = std::sync::atomic::AtomicBool::new(false);
    let r = tx.stream_clip(&clip, &stop)?;
    if as_json {
        let v = json!({"samples": r.samples, "datagrams": r.datagrams, "bytes": r.bytes,
            "loops": r.loops, "late_ticks": r.late_ticks, "duration_s": r.duration_s});
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "streamed {} samples ({} datagrams, {} bytes) to {to} in {:.2} s, {} late ticks",
            r.samples, r.datagrams, r.bytes, r.duration_s, r.late_ticks
        );
    }
    Ok(())
}

fn retarget(
    file: &std::path::Path,
    robot: Option<&std::path::Path>,
    mapping: Option<&str>,
    write_mapping: Option<&std::path::Path>,
    out: Option<&std::path::Path>,
    as_json: bool,
) -> Result<()> {
    use mimic_core::retarget::retargeter::{
        choose_mapping, load_robot, retarget_clip, MappingChoice, RetargetOptions,
    };
    let choice = match mapping {
        None => MappingChoice::Default,
        Some("auto") => MappingChoice::Auto,
        Some(p) => MappingChoice::File(std::path::Path::new(p)),
    };
    let clip = load_clip(file).with_context(|| format!("loading {}", file.display()))?;
    let model = load_robot(robot)?;
    let (map_file, map_name) = choose_mapping(&model, choice)?;
    if let Some(p) = write_mapping {
        std::fs::write(p, map_file.to_toml_string()?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    let resolved = map_file.resolve(&model)?;
    let o = retarget_clip(
        &model,
        &resolved,
        &map_name,
        &clip,
        &RetargetOptions::default(),
    )?;
    if let Some(p) = out {
        o.trajectory.write_csv_file(p)?;
    }
    let r = &o.report;
    if as_json {
        println!("{}", serde_json::to_string_pretty(r)?);
    } else {
        println!(
            "{}: {} frames onto {} ({}), {} joint-limit and {} velocity-limit violations, solve {:.0} us median / {:.0} us p99",
            file.display(),
            r.frames,
            r.robot,
            r.mapping,
            r.joint_limit_violations,
            r.velocity_limit_violations,
            r.solve_time_us.median,
            r.solve_time_us.p99
        );
        for (g, s) in &r.tracking_error_m {
            let rad = r.tracking_error_rad.get(g).copied().unwrap_or_default();
            println!(
                "  {g:6} tracking error {:.4} m median, {:.4} m max; {:.3} rad median, {:.3} rad max",
                s.median, s.max, rad.median, rad.max
            );
        }
    }
    Ok(())
}

fn primitive_clips(
    files: &[PathBuf],
) -> Result<Vec<(String, mimic_core::mocap::skeleton::HumanClip)>> {
    files
        .iter()
        .map(|f| {
            let clip = load_clip(f).with_context(|| format!("loading {}", f.display()))?;
            Ok((f.display().to_string(), clip))
        })
        .collect()
}

fn learn(
    files: &[PathBuf],
    out: &std::path::Path,
    (states, iters, ridge): (usize, usize, f64),
    features: &str,
    name: &str,
    (build, sway, period_s): (Option<&str>, Option<&std::path::Path>, Option<f64>),
    as_json: bool,
) -> Result<()> {
    use mimic_core::primitives::{
        learn_primitive, squat_clip, standing_clip, CycleSource, LearnOptions,
    };
    let feature_set =
        mimic_core::primitives::features::FeatureSet::parse(features).with_context(|| {
            format!(
                "unknown feature set `{features}` (walking, walking-no-stance, walking-normalised)"
            )
        })?;
    let mut opts = LearnOptions {
        name: name.to_string(),
        feature_set,
        n_states: states,
        n_iter: iters,
        ridge,
        ..LearnOptions::default()
    };
    let source = primitive_clips(files)?;
    let clips = match build {
        None => source,
        Some(kind) => {
            let sway_path =
                sway.context("--build needs --sway FILE (a recording whose pelvis sway is used)")?;
            let sway_clip =
                load_clip(sway_path).with_context(|| format!("loading {}", sway_path.display()))?;
            let period = period_s.unwrap_or(2.0);
            let mut v = Vec::new();
            for (fname, clip) in &source {
                let base = mimic_core::primitives::base_standing_frame(clip, &opts.stance_params)
                    .with_context(|| format!("{fname}: no double-support frame"))?;
                let built = match kind {
                    "standing" => {
                        standing_clip(&base, &sway_clip, 1.0, 3.0 * period, clip.rate_hz)?
                    }
                    "squatting" => squat_clip(&base, &sway_clip, 0.25, period, 3, clip.rate_hz)?,
                    other => anyhow::bail!("unknown --build `{other}` (standing, squatting)"),
                };
                v.push((
                    format!("{kind} built from {fname} (sway {})", sway_path.display()),
                    built,
                ));
            }
            v
        }
    };
    if let Some(p) = period_s {
        opts.cycle = CycleSource::Fixed { period_s: p };
    } else if build.is_some() {
        opts.cycle = CycleSource::Fixed { period_s: 2.0 };
    }
    let bar = indicatif::ProgressBar::new(iters as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} EM iterations  {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let (model, report) = learn_primitive(&clips, &opts, &mut |_, ll| {
        bar.set_message(format!("log-likelihood {ll:.3}"));
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    model.save(out)?;
    if as_json {
        let v = json!({"model": out.display().to_string(), "primitive": name, "report": report,
            "stance_events": model.meta().stance_events});
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "{}: `{}` from {} files, {} frames, {} cycles of {:.3} s, {} states, {} iterations, log-likelihood {:.3}, {:.2} s",
            out.display(),
            name,
            clips.len(),
            report.n_frames,
            report.n_cycles,
            report.period_s,
            states,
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

fn predict(
    models: &[PathBuf],
    file: &std::path::Path,
    horizon_s: f64,
    as_json: bool,
) -> Result<()> {
    use mimic_core::primitives::{Predictor, PredictorOptions, PrimitiveDatabase};
    let db = PrimitiveDatabase::load(models)?;
    let names: Vec<String> = db
        .primitives()
        .iter()
        .map(|p| p.name().to_string())
        .collect();
    let clip = load_clip(file).with_context(|| format!("loading {}", file.display()))?;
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
                if !as_json {
                    println!("{:8.3} s  {e}", f.t_s);
                }
                continue;
            }
        };
        let changes: Vec<_> = p
            .changes
            .iter()
            .filter(|c| c.ahead_s <= horizon_s)
            .map(|c| json!({"t_s": c.t_s, "from": c.from.name(), "to": c.to.name()}))
            .collect();
        let name = names.get(p.primitive).cloned().unwrap_or_default();
        if as_json {
            let lls: serde_json::Map<String, serde_json::Value> = names
                .iter()
                .zip(&p.log_likelihoods)
                .map(|(n, l)| {
                    (
                        n.clone(),
                        json!(if l.is_finite() { Some(*l) } else { None }),
                    )
                })
                .collect();
            frames.push(json!({"t_s": p.t_s, "primitive": name, "state": p.state,
                "phase_s": p.phase_s, "velocity_factor": p.velocity_factor,
                "stance": p.stance.name(), "log_likelihoods": lls, "changes": changes}));
        } else {
            let next: Vec<String> = p
                .changes
                .iter()
                .filter(|c| c.ahead_s <= horizon_s)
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
    if as_json {
        let v = json!({"file": file.display().to_string(), "rate_hz": clip.rate_hz,
            "horizon_s": horizon_s, "primitives": names, "frames": frames});
        println!("{}", serde_json::to_string_pretty(&v)?);
    }
    Ok(())
}

fn reproduce(
    model: &std::path::Path,
    duration: f64,
    out: Option<&std::path::Path>,
    as_json: bool,
) -> Result<()> {
    use mimic_core::primitives::{reproduce_primitive, PrimitiveModel};
    let m = PrimitiveModel::load(model)?;
    let r = reproduce_primitive(&m, duration, None)?;
    if let Some(p) = out {
        r.write_csv(p)?;
    }
    let changes: Vec<_> = r
        .stance_changes()
        .iter()
        .map(|(t, a, b)| json!({"t_s": t, "from": a.name(), "to": b.name()}))
        .collect();
    if as_json {
        let v = json!({"model": model.display().to_string(), "primitive": r.primitive,
            "frames": r.times_s.len(), "duration_s": duration, "stance_changes": changes,
            "trajectory": if out.is_none() { Some(&r) } else { None }});
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "{}: `{}` reproduced for {duration} s ({} frames), {} stance changes{}",
            model.display(),
            r.primitive,
            r.times_s.len(),
            changes.len(),
            out.map(|p| format!(", written to {}", p.display()))
                .unwrap_or_default()
        );
    }
    Ok(())
}

fn hmm_fit(
    data: &std::path::Path,
    init: &std::path::Path,
    iters: usize,
    ridge: f64,
    as_json: bool,
) -> Result<()> {
    use mimic_core::hmm::{fit_files, CovarianceRegularisation, FitOptions, ScatterPrior};
    let opts = FitOptions {
        n_iter: iters,
        regularisation: CovarianceRegularisation {
            ridge,
            prior: ScatterPrior::None,
        },
        ..FitOptions::default()
    };
    let bar = indicatif::ProgressBar::new(iters as u64);
    let out = fit_files(data, init, &opts, &mut |_, ll| {
        bar.set_message(format!("log-likelihood {ll:.6}"));
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    if as_json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "{} ({} sequences, {} frames, {} dims), {} states, {} iterations: log_likelihood {:.10} (initial {:.6}), {:.3} s",
            data.display(),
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

fn eval_prediction(
    models: &[PathBuf],
    files: &[PathBuf],
    horizon_s: f64,
    rate: Option<f64>,
    as_json: bool,
) -> Result<()> {
    use mimic_core::primitives::{
        evaluate_prediction, EvalOptions, PredictorOptions, PrimitiveDatabase,
    };
    let db = PrimitiveDatabase::load(models)?;
    let clips = primitive_clips(files)?;
    let opts = EvalOptions {
        horizon_s,
        rate_hz: rate,
        ..EvalOptions::default()
    };
    let e = evaluate_prediction(&db, &clips, &opts, &PredictorOptions::default())?;
    if as_json {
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

/// The error of a command this build leaves out (the robot build has no simulator).
#[cfg(not(all(feature = "sim", feature = "rerun")))]
fn not_built_in(command: &str, what: &str, feature: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "{command} needs the {what}, which this build of mimic leaves out (built without the \
         cargo feature `{feature}`; the robot build has no simulator): run it with the desktop build"
    )
}

#[cfg(feature = "sim")]
fn eval_balance(
    files: &[PathBuf],
    models: &[PathBuf],
    (lead_in_s, rate_hz): (f64, Option<f64>),
    params: &[PathBuf],
    corruption: &mimic_core::runtime::corrupt::Corruption,
    as_json: bool,
) -> Result<()> {
    use mimic_core::primitives::PrimitiveDatabase;
    use mimic_core::runtime::simulate::{
        simulate_observed, PooledFigures, Prediction, SimulateOptions, SimulateReport,
    };
    use mimic_core::runtime::RuntimeParams;
    let layers: Vec<&std::path::Path> = params.iter().map(PathBuf::as_path).collect();
    let base = SimulateOptions {
        lead_in_s,
        params: RuntimeParams::load_for_backend("sim", &layers)?,
        corruption: *corruption,
        ..SimulateOptions::default()
    };
    let model_files = if models.is_empty() {
        mimic_core::primitives::bundled_model_paths()
    } else {
        models.to_vec()
    };
    let db = PrimitiveDatabase::load(&model_files)?;
    let robot = mimic_core::kinematics::RobotModel::nao_v50()?;
    let modes = [
        ("off", Prediction::Off),
        ("oracle", Prediction::Oracle),
        ("hmm", Prediction::Model),
    ];
    let mut rows: Vec<(String, &str, SimulateReport)> = Vec::new();
    for file in files {
        let mut clip = load_clip(file).with_context(|| format!("loading {}", file.display()))?;
        if let Some(r) = rate_hz {
            clip = clip.resample(r);
        }
        let name = file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        for (label, prediction) in modes {
            let options = SimulateOptions {
                prediction,
                ..base.clone()
            };
            let primitives = (prediction == Prediction::Model).then(|| db.clone());
            let r = simulate_observed(&robot, &clip, &options, primitives, None)
                .with_context(|| format!("simulating {} ({label})", file.display()))?;
            if !as_json {
                let d = &r.delay_s;
                println!(
                    "{name:>10} {label:>6}: {}  {}/{} lifts without delay, {} missed, mean \
                     {:.3} s, true CoP min {:+.1} mm, tipping {:.2} s, tilt max {:.1} deg, \
                     limit breaches {}",
                    if r.fell { "FELL" } else { "up  " },
                    d.zero_count,
                    d.count,
                    d.missed,
                    d.mean,
                    r.cop_margin_m.min * 1e3,
                    r.tipping_s,
                    r.max_torso_tilt_rad.to_degrees(),
                    r.joint_limit_breaches
                );
            }
            rows.push((name.clone(), label, r));
        }
    }
    let pooled: Vec<(&str, PooledFigures)> = modes
        .iter()
        .map(|(label, _)| {
            let runs = rows.iter().filter(|r| r.1 == *label).map(|r| &r.2);
            (*label, PooledFigures::of(runs))
        })
        .collect();
    if as_json {
        let runs: Vec<_> = rows
            .iter()
            .map(|(n, m, r)| json!({"clip": n, "mode": m, "report": r}))
            .collect();
        let pooled: serde_json::Map<String, serde_json::Value> = pooled
            .iter()
            .map(|(m, p)| Ok(((*m).to_owned(), serde_json::to_value(p)?)))
            .collect::<Result<_>>()?;
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({"runs": runs, "pooled": pooled}))?
        );
    } else {
        for (label, p) in &pooled {
            println!("pooled {}", pooled_line(label, p));
        }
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

#[cfg(feature = "sim")]
fn eval_subjects(
    (files, eval_only): (&[PathBuf], &[PathBuf]),
    (lead_in_s, rate_hz, horizon_s): (f64, Option<f64>, f64),
    sway: Option<&std::path::Path>,
    (prediction_only, features): (bool, mimic_core::primitives::features::FeatureSet),
    as_json: bool,
) -> Result<()> {
    use mimic_core::primitives::EvalOptions;
    use mimic_core::runtime::simulate::SimulateOptions;
    use mimic_core::runtime::subjects::{
        leave_one_subject_out, SubjectClips, SubjectFold, SubjectsOptions,
    };
    let mut subjects: Vec<SubjectClips> = Vec::new();
    let mut all: Vec<&PathBuf> = files.iter().collect();
    all.extend(eval_only.iter().filter(|f| !files.contains(f)));
    for file in all {
        let subject = file
            .parent()
            .and_then(|p| p.file_name())
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let clip = load_clip(file).with_context(|| format!("loading {}", file.display()))?;
        let name = file.display().to_string();
        match subjects.iter_mut().find(|s| s.subject == subject) {
            Some(s) => s.clips.push((name, clip)),
            None => subjects.push(SubjectClips {
                subject,
                clips: vec![(name, clip)],
            }),
        }
    }
    let sway_path = sway.map_or_else(mimic_core::primitives::bundled_sway_path, PathBuf::from);
    let sway = load_clip(&sway_path).with_context(|| format!("loading {}", sway_path.display()))?;
    let options = SubjectsOptions {
        eval: EvalOptions {
            horizon_s,
            rate_hz,
            ..EvalOptions::default()
        },
        simulate: SimulateOptions {
            lead_in_s,
            ..SimulateOptions::default()
        },
        sway,
        prediction_only,
        features,
        eval_only: eval_only.iter().map(|f| f.display().to_string()).collect(),
    };
    let print_fold = |f: &SubjectFold| {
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
    };
    let report = leave_one_subject_out(&subjects, &options, &mut |f| {
        if !as_json {
            print_fold(f);
        }
    })?;
    if as_json {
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

#[cfg(feature = "sim")]
fn simulate(
    file: &std::path::Path,
    models: &[PathBuf],
    (prediction, lead_in_s, rate_hz): (SimPrediction, f64, Option<f64>),
    (params, sim): (&[PathBuf], Option<&std::path::Path>),
    as_json: bool,
    (rrd, viewer): (Option<&std::path::Path>, Option<&str>),
) -> Result<()> {
    use mimic_core::primitives::PrimitiveDatabase;
    use mimic_core::runtime::simulate::{simulate_observed, Prediction, SimulateOptions};
    use mimic_core::runtime::RuntimeParams;
    let mut clip = load_clip(file).with_context(|| format!("loading {}", file.display()))?;
    if let Some(r) = rate_hz {
        if !(r.is_finite() && r > 0.0) {
            anyhow::bail!("--rate {r}: expected a positive rate in Hz");
        }
        clip = clip.resample(r);
    }
    if !(lead_in_s.is_finite() && lead_in_s >= 0.0) {
        anyhow::bail!("--lead-in {lead_in_s}: expected a non-negative number of seconds");
    }
    let files: Vec<&std::path::Path> = params.iter().map(PathBuf::as_path).collect();
    let mut options = SimulateOptions {
        lead_in_s,
        params: RuntimeParams::load_for_backend("sim", &files)?,
        ..SimulateOptions::default()
    };
    if let Some(p) = sim {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        options.sim = toml::from_str::<mimic_core::sim::SimConfig>(&text)
            .with_context(|| format!("parsing {}", p.display()))?;
    }
    options.prediction = match prediction {
        SimPrediction::Hmm => Prediction::Model,
        SimPrediction::Off => Prediction::Off,
        SimPrediction::Oracle => Prediction::Oracle,
    };
    let primitives = if options.prediction == Prediction::Model {
        let files: Vec<PathBuf> = if models.is_empty() {
            mimic_core::primitives::bundled_model_paths()
        } else {
            models.to_vec()
        };
        Some(PrimitiveDatabase::load(&files)?)
    } else {
        None
    };
    let robot = mimic_core::kinematics::RobotModel::nao_v50()?;
    let report = if rrd.is_some() || viewer.is_some() {
        #[cfg(feature = "rerun")]
        {
            let sink = mimic_core::session::rerun_log::RerunSink::from_options(rrd, viewer);
            mimic_core::session::simulate_to_rerun(&robot, &clip, &options, primitives, &sink)?
        }
        #[cfg(not(feature = "rerun"))]
        {
            return Err(not_built_in(
                "`mimic simulate --rrd/--rerun`",
                "rerun logging",
                "rerun",
            ));
        }
    } else {
        simulate_observed(&robot, &clip, &options, primitives, None)?
    };
    if as_json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "fell {}  ticks {}  zmp margin min {:.4} m median {:.4} m  stance changes {}  \
             delay mean {:.3} s (zero {} of {}, missed {})  tick {:.0} us median, {:.0} us p99",
            report.fell,
            report.ticks,
            report.zmp_margin_m.min,
            report.zmp_margin_m.median,
            report.stance_changes,
            report.delay_s.mean,
            report.delay_s.zero_count,
            report.delay_s.count,
            report.delay_s.missed,
            report.tick_time_us.median,
            report.tick_time_us.p99
        );
    }
    Ok(())
}
