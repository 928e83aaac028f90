//! Motion files: `mimic inspect`, `stance`, `stance-eval`, `stream` and `retarget`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use mimic_core::mocap::load::load_clip;
use mimic_core::mocap::stance::{estimate_clip, StanceParams};
use serde_json::json;

#[derive(Args)]
pub struct InspectArgs {
    file: PathBuf,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub struct StanceArgs {
    file: PathBuf,
    #[arg(long)]
    json: bool,
    /// Stance parameters (TOML, fields of StanceParams); defaults otherwise.
    #[arg(long)]
    params: Option<PathBuf>,
}

#[derive(Args)]
pub struct StanceEvalArgs {
    files: Vec<PathBuf>,
    #[arg(long)]
    json: bool,
    #[arg(long)]
    params: Option<PathBuf>,
    /// Vertical force threshold of plate contact, newtons.
    #[arg(long, default_value_t = 20.0)]
    threshold_n: f64,
}

#[derive(Args)]
pub struct StreamArgs {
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
}

#[derive(Args)]
pub struct RetargetArgs {
    file: PathBuf,
    /// Robot URDF (default: the embedded NAO V50).
    #[arg(long)]
    robot: Option<PathBuf>,
    /// Mapping TOML file, or `auto` to infer one from the URDF (default: the shipped
    /// mapping for NAO/OP3, auto otherwise).
    #[arg(long, value_parser = parse_mapping)]
    mapping: Option<MappingArg>,
    /// Write the mapping used as TOML (e.g. an auto mapping to edit).
    #[arg(long)]
    write_mapping: Option<PathBuf>,
    /// Joint trajectories CSV.
    #[arg(short, long)]
    out: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

/// `--mapping`: `auto` or a mapping file.
#[derive(Clone, Debug)]
enum MappingArg {
    Auto,
    File(PathBuf),
}

fn parse_mapping(text: &str) -> Result<MappingArg, std::convert::Infallible> {
    Ok(match text {
        "auto" => MappingArg::Auto,
        path => MappingArg::File(PathBuf::from(path)),
    })
}

/// Loads a motion file, the error naming it.
pub fn load(file: &Path) -> Result<mimic_core::mocap::skeleton::HumanClip> {
    load_clip(file).with_context(|| format!("loading {}", file.display()))
}

pub fn inspect(a: &InspectArgs) -> Result<()> {
    let file = &a.file;
    let clip = load(file)?;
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
    if a.json {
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

fn load_stance_params(path: Option<&Path>) -> Result<StanceParams> {
    match path {
        None => Ok(StanceParams::default()),
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str(&text).with_context(|| format!("parsing {}", p.display()))
        }
    }
}

pub fn stance(a: &StanceArgs) -> Result<()> {
    let params = load_stance_params(a.params.as_deref())?;
    let file = &a.file;
    let clip = load(file)?;
    let track = estimate_clip(&clip, &params);
    if a.json {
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

pub fn stance_eval(a: &StanceEvalArgs) -> Result<()> {
    let params = load_stance_params(a.params.as_deref())?;
    let opts = mimic_core::mocap::forceplate::GroundTruthOptions {
        threshold_n: a.threshold_n,
        ..Default::default()
    };
    let paths: Vec<&Path> = a.files.iter().map(PathBuf::as_path).collect();
    let s = mimic_core::mocap::stance_eval::evaluate(&paths, &params, &opts)?;
    if a.json {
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

pub fn stream(a: &StreamArgs) -> Result<()> {
    use mimic_core::mocap::mvn_stream::{MvnSender, SenderConfig};
    let clip = load(&a.file)?;
    let to = &a.to;
    let mut tx = MvnSender::connect(
        to,
        SenderConfig {
            rate_hz: a.rate,
            looping: a.looping,
            from: a.from,
            ..Default::default()
        },
    )
    .with_context(|| format!("connecting to {to}"))?;
    let stop = std::sync::atomic::AtomicBool::new(false);
    let r = tx.stream_clip(&clip, &stop)?;
    if a.json {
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

pub fn retarget(a: &RetargetArgs) -> Result<()> {
    use mimic_core::retarget::retargeter::{
        choose_mapping, load_robot_with_warnings, retarget_clip, MappingChoice, RetargetOptions,
    };
    let choice = match &a.mapping {
        None => MappingChoice::Default,
        Some(MappingArg::Auto) => MappingChoice::Auto,
        Some(MappingArg::File(p)) => MappingChoice::File(p),
    };
    let file = &a.file;
    let clip = load(file)?;
    let (model, warnings) = load_robot_with_warnings(a.robot.as_deref())?;
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    let (map_file, map_name) = choose_mapping(&model, choice)?;
    if let Some(p) = &a.write_mapping {
        std::fs::write(p, map_file.to_toml_string()?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    let resolved = map_file.resolve(&model)?;
    let mut o = retarget_clip(
        &model,
        &resolved,
        &map_name,
        &clip,
        &RetargetOptions::default(),
    )?;
    o.report.warnings = warnings;
    if let Some(p) = &a.out {
        o.trajectory.write_csv_file(p)?;
    }
    let r = &o.report;
    if a.json {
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
