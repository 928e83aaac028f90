//! `mimic-workbench`: opens the workbench window, or renders one headless snapshot.
//! See [`mimic_workbench::cli`] for the arguments.

use clap::Parser;
use mimic_workbench::cli::{run_snapshot, run_window, Args};

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    match args.snapshot.clone() {
        Some(out) => run_snapshot(&args, &out),
        None => run_window(&args),
    }
}
