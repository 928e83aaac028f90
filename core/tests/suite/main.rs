//! Integration tests of mimic-core in one binary (one module per area: balance, HMM, kinematics,
//! runtime, session, simulator, file formats); the allocation checks have their own binary.

mod balance_golden;
mod cli_output;
mod common;
mod deploy;
mod formats_props;
mod hmm_golden;
mod hmm_props;
mod imitation_margin;
mod kinematics_golden;
mod prediction_faults;
mod recognition;
mod runtime_balance;
mod runtime_crash;
mod runtime_e2e;
mod runtime_faults;
mod runtime_lola_faults;
mod runtime_modes;
mod runtime_remote;
mod runtime_rerun;
mod sim_articulation;
mod sim_clips;
mod sim_compliance;
mod sim_push;
mod sim_simulate;
mod sim_stand;
mod subjects_eval;
