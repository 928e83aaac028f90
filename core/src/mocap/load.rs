//! Format dispatch: one entry point that loads any supported capture file as a
//! [`HumanClip`], choosing the parser by file extension.

use std::path::Path;

use thiserror::Error;

use super::bvh::{self, BvhError};
use super::skeleton::HumanClip;

/// Errors of [`load_clip`]: the parser's own error, or an unknown format.
#[derive(Debug, Error)]
pub enum LoadError {
    #[error(transparent)]
    Bvh(#[from] BvhError),
    #[error("{path}: unknown motion file format `{extension}` (known: bvh)")]
    UnknownFormat { path: String, extension: String },
}

/// Loads a motion file (BVH) as a normalised clip.
pub fn load_clip(path: &Path) -> Result<HumanClip, LoadError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    match ext.as_str() {
        "bvh" => Ok(bvh::load(path)?),
        _ => Err(LoadError::UnknownFormat {
            path: path.display().to_string(),
            extension: ext,
        }),
    }
}
