//! Motion input: parsers for every capture format, the canonical human model, and stance
//! estimation. Every parser returns a [`skeleton::HumanClip`] in metres, Z up, ground at 0.

pub mod bvh;
pub mod load;
pub mod skeleton;
pub mod stance;

pub use skeleton::{HumanClip, HumanFrame, Segment, Side};
