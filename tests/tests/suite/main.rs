//! End-to-end tests on the shared real data in one binary: mocap files, the MVN stream of CMU
//! clips, primitives, retargeting, stance against force plates.

mod mocap_real;
mod mvn_stream_cmu;
mod primitives_real;
mod retarget_real;
mod robot_build;
mod stance_forceplate;
