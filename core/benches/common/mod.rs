//! A simulated walk recorded for the benchmarks: CMU 07_01 run through `mimic simulate`'s
//! loop (the runtime `Pipeline` under `run_loop` on the simulated NAO, safety layer
//! included), every tick's input (robot state with the simulated foot loads, IMU and joint
//! readings; the mocap frame; the oracle) and every command the robot received kept.
//!
//! Replaying the inputs through a fresh pipeline built by the same
//! [`simulation_pipeline`] repeats that walk tick for tick (the pipeline is deterministic), so
//! the control-tick benchmark times the ticks the robot ran, foot loads and stance changes
//! included. Replaying the commands on a fresh simulated NAO repeats the walk's physics, its
//! contact changes included.

#![allow(dead_code, reason = "each benchmark uses a different part")]

use std::path::PathBuf;

use mimic_core::kinematics::RobotModel;
use mimic_core::primitives::PrimitiveDatabase;
use mimic_core::robot::RobotCommand;
use mimic_core::runtime::simulate::{
    simulate_observed, simulation_pipeline, Prediction, SimulateOptions,
};
use mimic_core::runtime::{Pipeline, TickInput, TickObserver, TickOutput};

/// A file of the repository.
pub fn asset(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/..")).join(rel)
}

/// One recorded simulated run.
pub struct RecordedWalk {
    /// The NAO model the run used.
    pub model: RobotModel,
    /// The options of the run (prediction source, parameters, simulator).
    pub options: SimulateOptions,
    /// The primitive database (HMM prediction) or none.
    pub primitives: Option<PrimitiveDatabase>,
    /// Every tick's input, in order.
    pub inputs: Vec<TickInput>,
    /// Every tick's command to the robot, in order.
    pub commands: Vec<RobotCommand>,
    /// Ticks the balance stage ran.
    pub balance_ticks: usize,
    /// Human lifts in the clip, and those the robot followed with a step.
    pub lifts: (usize, usize),
    /// Whether the simulated robot fell.
    pub fell: bool,
}

impl RecordedWalk {
    /// A fresh pipeline as the recorded run started with.
    pub fn pipeline(&self) -> Pipeline {
        simulation_pipeline(&self.model, &self.options, self.primitives.clone())
            .expect("the recorded run's pipeline")
    }
}

#[derive(Default)]
struct Recorder {
    inputs: Vec<TickInput>,
    commands: Vec<RobotCommand>,
    balance_ticks: usize,
}

impl TickObserver for Recorder {
    fn on_tick(&mut self, input: &TickInput, output: &TickOutput) -> std::io::Result<()> {
        self.inputs.push(input.clone());
        self.commands.push(output.command);
        self.balance_ticks += usize::from(output.balance.active);
        Ok(())
    }
}

/// Runs CMU 07_01 from standing (the default lead-in) on the simulated NAO with
/// `prediction` (the bundled walking primitive for [`Prediction::Model`]) and records it.
pub fn record_walk(prediction: Prediction) -> RecordedWalk {
    let clip = mimic_core::mocap::load::load_clip(&asset("assets/mocap/cmu/subject07/07_01.bvh"))
        .expect("CMU 07_01");
    let model = RobotModel::nao_v50().expect("NAO V50");
    let primitives = (prediction == Prediction::Model).then(|| {
        PrimitiveDatabase::load(&[asset("assets/models/walking.json")]).expect("walking model")
    });
    let options = SimulateOptions {
        prediction,
        ..SimulateOptions::default()
    };
    let mut recorder = Recorder::default();
    let report = simulate_observed(
        &model,
        &clip,
        &options,
        primitives.clone(),
        Some(&mut recorder),
    )
    .expect("simulated walk");
    RecordedWalk {
        model,
        options,
        primitives,
        inputs: recorder.inputs,
        commands: recorder.commands,
        balance_ticks: recorder.balance_ticks,
        lifts: (
            report.lifts.len(),
            report.lifts.iter().filter(|l| l.delay_s.is_some()).count(),
        ),
        fell: report.fell,
    }
}
