//! Shared helpers of the end-to-end tests: where the bundled real data lives.
use std::path::PathBuf;

/// Repository root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(PathBuf::from)
        .unwrap_or_default()
}

/// The 12 CMU subject-07 walking trials bundled in `assets/mocap/cmu/subject07`.
pub fn cmu_trials() -> Vec<PathBuf> {
    (1..=12)
        .map(|i| repo_root().join(format!("assets/mocap/cmu/subject07/07_{i:02}.bvh")))
        .collect()
}

/// Test fixtures in `tests/data`.
pub fn test_data(rel: &str) -> PathBuf {
    repo_root().join("tests/data").join(rel)
}
