//! `mimic`: the headless command-line interface. It parses arguments, calls the library and
//! prints what the library returns as text or JSON; one module per group of commands:
//! [`motion`] (inspect, stance, stance-eval, stream, retarget), [`learning`] (learn, predict,
//! reproduce, hmm fit), [`eval`] (the evaluations) and [`robot`] (run, simulate, replay).

use anyhow::Result;
use clap::{Parser, Subcommand};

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

mod eval;
mod learning;
mod motion;
mod robot;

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
    Inspect(motion::InspectArgs),
    /// Per-frame foot stance (DS/LS/RS) and the stance changes of a motion file.
    Stance(motion::StanceArgs),
    /// Compare the stance estimator with force-plate contact on gait trials (C3D, or TRC
    /// with a `.forces` file beside it).
    StanceEval(motion::StanceEvalArgs),
    /// Replay a motion file as a live Xsens MVN (MXTP02) UDP stream in real time.
    Stream(motion::StreamArgs),
    /// Retarget a motion file onto a robot: joint trajectories CSV (time + independent
    /// joints in actuator order, rad) and a report (limit violations, tracking errors,
    /// solve times).
    Retarget(motion::RetargetArgs),
    /// Learn a motion primitive (periodic HMM with temporal Gaussians) from motion files.
    Learn(learning::LearnArgs),
    /// Recognise the primitive and predict the next stance changes, frame by frame.
    Predict(learning::PredictArgs),
    /// Reproduce a primitive by GMR for a duration (features, their sd, stance, state).
    Reproduce(learning::ReproduceArgs),
    /// Plain HMM tools.
    Hmm {
        #[command(subcommand)]
        command: learning::HmmCommand,
    },
    /// Evaluations.
    Eval {
        #[command(subcommand)]
        command: eval::EvalCommand,
    },
    /// Run the imitation loop: source (mvn://HOST:PORT, a motion file or a session folder)
    /// onto a robot backend (sim, mock, lola or lola:PATH), optionally recording a session
    /// and logging to rerun.
    Run(robot::RunArgs),
    /// Run the full balanced imitation pipeline on the simulated NAO.
    Simulate(robot::SimulateArgs),
    /// Re-run a recorded session; --check compares every command bit for bit; --rrd/--rerun
    /// export the replayed ticks to rerun.
    Replay(robot::ReplayArgs),
    /// Copy a session folder with the files it names (models, clip, mapping, saved
    /// parameters) into a new self-contained folder, paths rewritten (for the robot:
    /// scripts/deploy install --session).
    PackSession(robot::PackSessionArgs),
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Inspect(a) => motion::inspect(&a),
        Command::Stance(a) => motion::stance(&a),
        Command::StanceEval(a) => motion::stance_eval(&a),
        Command::Stream(a) => motion::stream(&a),
        Command::Retarget(a) => motion::retarget(&a),
        Command::Learn(a) => learning::learn(&a),
        Command::Predict(a) => learning::predict(&a),
        Command::Reproduce(a) => learning::reproduce(&a),
        Command::Hmm {
            command: learning::HmmCommand::Fit(a),
        } => learning::hmm_fit(&a),
        Command::Eval { command } => eval::eval(command),
        Command::Run(a) => robot::run(a),
        Command::Simulate(a) => robot::simulate(&a),
        Command::Replay(a) => robot::replay(&a),
        Command::PackSession(a) => robot::pack_session(&a),
    }
}

/// The error of a command this build leaves out (the robot build has no simulator).
#[cfg(not(all(feature = "sim", feature = "rerun")))]
fn not_built_in(command: &str, what: &str, feature: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "{command} needs the {what}, which this build of mimic leaves out (built without the \
         cargo feature `{feature}`; the robot build has no simulator): run it with the desktop build"
    )
}
