//! Format dispatch: one entry point that loads any supported capture file as a
//! [`HumanClip`], choosing the parser by file extension.

use std::path::Path;

use thiserror::Error;

use super::bvh::{self, BvhError};
use super::c3d::{self, C3dError};
use super::mvnx::{self, MvnxError};
use super::skeleton::HumanClip;
use super::trc::{self, TrcError};

/// Errors of [`load_clip`]: the parser's own error, or an unknown format.
#[derive(Debug, Error)]
pub enum LoadError {
    #[error(transparent)]
    Bvh(#[from] BvhError),
    #[error(transparent)]
    Mvnx(#[from] MvnxError),
    #[error(transparent)]
    C3d(#[from] C3dError),
    #[error(transparent)]
    Trc(#[from] TrcError),
    #[error("{path}: unknown motion file format `{extension}` (known: bvh, mvnx, c3d, trc)")]
    UnknownFormat { path: String, extension: String },
}

/// Loads motion files, each named by its path as given (the name the evaluations and the
/// learned models report), stopping at the first that fails.
pub fn load_clips<P: AsRef<Path>>(paths: &[P]) -> Result<Vec<(String, HumanClip)>, LoadError> {
    paths
        .iter()
        .map(|p| {
            let p = p.as_ref();
            Ok((p.display().to_string(), load_clip(p)?))
        })
        .collect()
}

/// Loads a motion file (BVH, MVNX, C3D, TRC) as a normalised clip.
pub fn load_clip(path: &Path) -> Result<HumanClip, LoadError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    match ext.as_str() {
        "bvh" => Ok(bvh::load(path)?),
        "mvnx" => Ok(mvnx::load(path)?),
        "c3d" => Ok(c3d::load_clip(path)?),
        "trc" => Ok(trc::load_clip(path)?),
        _ => Err(LoadError::UnknownFormat {
            path: path.display().to_string(),
            extension: ext,
        }),
    }
}
