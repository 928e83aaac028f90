//! The imitation loop: `mimic run`, `simulate` and `replay`.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use mimic_core::runtime::params::Prediction;
use mimic_core::runtime::{Backend, Mode, PredictionSource};

#[derive(Args)]
pub struct RunArgs {
    #[arg(long)]
    source: String,
    /// The robot: sim, mock, lola or lola:PATH.
    #[arg(long, default_value = "sim")]
    robot: Backend,
    /// The mode (default: the source session's, else predict).
    #[arg(long, value_enum)]
    mode: Option<Mode>,
    /// Predict mode's source of stance changes (default: the parameters', hmm).
    #[arg(long, value_enum)]
    prediction: Option<PredictionSource>,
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
    /// Open the workbench's remote channel here: IP:PORT[?from=WORKBENCH_IP] (telemetry to
    /// the workbench; stiffness, emergency stop and parameter snapshots from it, and from
    /// nobody else), e.g. 0.0.0.0:9764?from=192.168.1.30.
    #[arg(long)]
    remote: Option<mimic_core::runtime::remote::RemoteAddress>,
    /// When the robot link closes (LoLA restarted), try this many seconds to connect again;
    /// the robot then starts over from its measured pose with a stiffness ramp. Without it
    /// a closed link ends the run with an error.
    #[arg(long)]
    reconnect_s: Option<f64>,
    /// Take the settings of this session folder (mode, models, its parameter layers over
    /// the robot layer and under --params) with another source, e.g. a live stream on the
    /// robot. A session given as --source is used so anyway.
    #[arg(long)]
    session: Option<PathBuf>,
}

#[derive(Args)]
pub struct PackSessionArgs {
    /// The session folder.
    session: PathBuf,
    /// The new folder to write (never overwritten).
    out: PathBuf,
}

pub fn pack_session(a: &PackSessionArgs) -> Result<()> {
    let files = mimic_core::session::pack::pack(&a.session, &a.out)?;
    for f in files {
        println!("{}", a.out.join(f).display());
    }
    Ok(())
}

#[derive(Args)]
pub struct SimulateArgs {
    /// Human clip (BVH, MVNX, C3D, TRC).
    file: PathBuf,
    /// Primitive model files for `--prediction hmm` (default: the bundled walking,
    /// standing and squatting models).
    #[arg(long)]
    model: Vec<PathBuf>,
    /// hmm (predict mode with the HMM predictor; `on` is an alias), off (direct mode: the
    /// robot lags by the preview length) or oracle (predict mode with the clip's own
    /// future stance changes: an upper bound).
    #[arg(long, value_enum, default_value_t = Prediction::Model)]
    prediction: Prediction,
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
}

#[derive(Args)]
pub struct ReplayArgs {
    session: PathBuf,
    #[arg(long)]
    check: bool,
    /// Write a rerun recording (.rrd) of the replayed ticks.
    #[arg(long)]
    rrd: Option<PathBuf>,
    /// Stream the replayed ticks to a rerun viewer.
    #[arg(long)]
    rerun: Option<String>,
}

pub fn run(a: RunArgs) -> Result<()> {
    let session_mode = match &a.session {
        Some(dir) => mimic_core::session::SessionFile::load(dir)?.mode,
        None => mimic_core::session::source_mode(&a.source)?,
    };
    let mode = a.mode.or(session_mode).unwrap_or(Mode::Predict);
    let config = mimic_core::session::RunConfig {
        source: a.source,
        backend: a.robot,
        mode,
        record: a.record,
        duration_s: a.duration_s,
        params_files: a.params,
        models: a.model,
        rrd: a.rrd,
        rerun_addr: a.rerun,
        looping: a.looping,
        prediction: a.prediction,
        remote: a.remote,
        reconnect_s: a.reconnect_s,
        session: a.session,
    };
    if let Some(r) = a.reconnect_s {
        if !(r.is_finite() && r >= 0.0) {
            anyhow::bail!("--reconnect-s {r}: expected a non-negative number of seconds");
        }
    }
    let summary = mimic_core::session::run(&config, None, None)?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(())
}

#[cfg(not(feature = "sim"))]
pub fn simulate(_: &SimulateArgs) -> Result<()> {
    Err(crate::not_built_in("`mimic simulate`", "simulator", "sim"))
}

#[cfg(feature = "sim")]
pub fn simulate(a: &SimulateArgs) -> Result<()> {
    use anyhow::Context;
    use mimic_core::primitives::{models_or_bundled, PrimitiveDatabase};
    use mimic_core::runtime::simulate::{simulate_observed, SimulateOptions};
    use mimic_core::runtime::RuntimeParams;
    let mut clip = crate::motion::load(&a.file)?;
    if let Some(r) = a.rate {
        if !(r.is_finite() && r > 0.0) {
            anyhow::bail!("--rate {r}: expected a positive rate in Hz");
        }
        clip = clip.resample(r);
    }
    let lead_in_s = a.lead_in;
    if !(lead_in_s.is_finite() && lead_in_s >= 0.0) {
        anyhow::bail!("--lead-in {lead_in_s}: expected a non-negative number of seconds");
    }
    let files: Vec<&std::path::Path> = a.params.iter().map(PathBuf::as_path).collect();
    let mut options = SimulateOptions {
        lead_in_s,
        params: RuntimeParams::load_for_backend(&Backend::Sim, &files)?,
        prediction: a.prediction,
        ..SimulateOptions::default()
    };
    if let Some(p) = &a.sim {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        options.sim = toml::from_str::<mimic_core::sim::SimConfig>(&text)
            .with_context(|| format!("parsing {}", p.display()))?;
    }
    let primitives = if options.prediction == Prediction::Model {
        Some(PrimitiveDatabase::load(&models_or_bundled(&a.model))?)
    } else {
        None
    };
    let robot = mimic_core::kinematics::RobotModel::nao_v50()?;
    let report = if a.rrd.is_some() || a.rerun.is_some() {
        #[cfg(feature = "rerun")]
        {
            let sink = mimic_core::session::rerun_log::RerunSink::from_options(
                a.rrd.as_deref(),
                a.rerun.as_deref(),
            );
            mimic_core::session::simulate_to_rerun(&robot, &clip, &options, primitives, &sink)?
        }
        #[cfg(not(feature = "rerun"))]
        {
            return Err(crate::not_built_in(
                "`mimic simulate --rrd/--rerun`",
                "rerun logging",
                "rerun",
            ));
        }
    } else {
        simulate_observed(&robot, &clip, &options, primitives, None)?
    };
    if a.json {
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

pub fn replay(a: &ReplayArgs) -> Result<()> {
    let session = &a.session;
    let report = match (&a.rrd, &a.rerun) {
        (None, None) => mimic_core::session::replay::replay(session, a.check)?,
        #[cfg(feature = "rerun")]
        _ => mimic_core::session::replay::replay_to_rerun(
            session,
            a.check,
            a.rrd.as_deref(),
            a.rerun.as_deref(),
        )?,
        #[cfg(not(feature = "rerun"))]
        _ => {
            return Err(crate::not_built_in(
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
        if a.check {
            anyhow::bail!(
                "{}/records.mpk is damaged: {d}; replayed the {} ticks before it",
                session.display(),
                report.ticks
            );
        }
        eprintln!("warning: {}/records.mpk is damaged: {d}", session.display());
    }
    if a.check && !report.is_exact() {
        anyhow::bail!(
            "replay of {} does not reproduce the recorded commands",
            session.display()
        );
    }
    Ok(())
}
