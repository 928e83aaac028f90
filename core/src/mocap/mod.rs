//! Motion input: parsers for every capture format, the canonical human model, and stance
//! estimation. Every parser returns a [`skeleton::HumanClip`] in metres, Z up, ground at 0.

pub mod bvh;
pub mod c3d;
pub mod forceplate;
pub mod load;
pub mod looping;
pub mod markers;
pub mod mvn_stream;
pub mod mvnx;
pub mod skeleton;
pub mod stance;
pub mod stance_eval;
pub mod trc;

pub use skeleton::{HumanClip, HumanFrame, Segment, Side};
