//! Motion input: parsers for every capture format, the canonical human model, and stance
//! estimation. Every parser returns a [`skeleton::HumanClip`] in metres, Z up, ground at 0.

pub mod skeleton;

pub use skeleton::{HumanClip, HumanFrame, Segment, Side};
