//! `mimic`: the headless command-line interface. Thin: parses arguments, calls the
//! library, prints human-readable text or JSON.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use mimic_core::mocap::load::load_clip;
use mimic_core::mocap::stance::{estimate_clip, StanceParams};
use serde_json::json;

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
            json,
        } => stream(&file, &to, rate, looping, json),
        Command::StanceEval {
            files,
            json,
            params,
            threshold_n,
        } => stance_eval(&files, json, params.as_deref(), threshold_n),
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
    as_json: bool,
) -> Result<()> {
    use mimic_core::mocap::mvn_stream::{MvnSender, SenderConfig};
    let clip = load_clip(file).with_context(|| format!("loading {}", file.display()))?;
    let mut tx = MvnSender::connect(
        to,
        SenderConfig {
            rate_hz: rate,
            looping,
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
