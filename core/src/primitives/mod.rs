//! Motion primitives (placeholder while being written).
pub mod features;
