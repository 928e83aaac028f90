//! "Export .rrd" and "Open in rerun" of the current source, on a worker thread (the UI never
//! waits for it).
//!
//! A session folder with records is replayed through the core pipeline into the recording
//! ([`mimic_core::session::replay::replay_to_rerun`], the same ticks bit for bit); a session
//! without records, or a plain clip, is run once through the pipeline on the simulated NAO
//! ([`mimic_core::session::run`] with `rrd` set; predict mode when the session names models).
//! "Open in rerun" then starts the official viewer (`rerun FILE`, from `pip install
//! rerun-sdk==0.36.3`) when it is on `PATH`, and says so when it is not.

use std::path::{Path, PathBuf};
use std::thread::JoinHandle;

use mimic_core::runtime::Mode;
use mimic_core::session::{is_session_dir, record::RECORDS_FILE, RunConfig, SessionFile};

use crate::state::Source;

/// Where an export of `source` goes by default: `export.rrd` inside a session folder, else
/// `<clip stem>.rrd` in the system's temporary folder (never next to a user's data file).
pub fn default_rrd_path(source: &Source) -> PathBuf {
    match source {
        Source::Session(dir) => dir.join("export.rrd"),
        Source::Clip(path) => {
            let stem = path
                .file_stem()
                .map_or_else(|| "clip".to_owned(), |s| s.to_string_lossy().into_owned());
            std::env::temp_dir().join(format!("mimic-{stem}.rrd"))
        }
    }
}

/// Writes the `.rrd` of `source` to `out` (blocking; see the module docs).
///
/// # Errors
/// The session, source, pipeline or rerun error, as text for the UI.
pub fn export_rrd(source: &Source, out: &Path) -> Result<(), String> {
    let text = |e: &dyn std::fmt::Display| e.to_string();
    match source {
        Source::Session(dir) if dir.join(RECORDS_FILE).is_file() => {
            mimic_core::session::replay::replay_to_rerun(dir, false, Some(out), None)
                .map(|_| ())
                .map_err(|e| text(&e))
        }
        Source::Session(dir) | Source::Clip(dir) => {
            let models = if is_session_dir(dir) {
                SessionFile::load(dir)
                    .map_err(|e| text(&e))?
                    .model_paths(dir)
            } else {
                Vec::new()
            };
            let config = RunConfig {
                source: dir.display().to_string(),
                backend: mimic_core::runtime::Backend::Sim,
                mode: if models.is_empty() {
                    Mode::Direct
                } else {
                    Mode::Predict
                },
                models,
                rrd: Some(out.to_path_buf()),
                ..RunConfig::default()
            };
            mimic_core::session::run(&config, None, None)
                .map(|_| ())
                .map_err(|e| text(&e))
        }
    }
}

/// Starts the rerun viewer on `file`.
///
/// # Errors
/// A message saying how to get the viewer when `rerun` is not on `PATH`.
pub fn open_in_viewer(file: &Path) -> Result<(), String> {
    std::process::Command::new("rerun")
        .arg(file)
        .spawn()
        .map(|_| ())
        .map_err(|e| {
            format!(
                "cannot start the rerun viewer ({e}); install it with `pip install rerun-sdk==0.36.3`, \
                 then open {}",
                file.display()
            )
        })
}

/// A running export: output file, whether to open the viewer, the worker.
#[derive(Debug)]
struct ExportJob {
    out: PathBuf,
    open: bool,
    handle: JoinHandle<Result<(), String>>,
}

/// One export at a time, polled by the UI each frame.
#[derive(Debug, Default)]
pub struct RerunExport {
    job: Option<ExportJob>,
    /// Result of the last export: the file written, or why not.
    pub status: Option<Result<PathBuf, String>>,
}

impl RerunExport {
    /// Whether an export is running.
    pub fn busy(&self) -> bool {
        self.job.is_some()
    }

    /// Starts exporting `source` to `out` (ignored while one runs); with `open`, the viewer
    /// is started on the file when it is written.
    pub fn start(&mut self, source: &Source, out: PathBuf, open: bool) {
        if self.job.is_some() {
            return;
        }
        let source = source.clone();
        let file = out.clone();
        let handle = std::thread::Builder::new()
            .name("mimic-rrd-export".into())
            .spawn(move || export_rrd(&source, &file));
        match handle {
            Ok(h) => {
                self.status = None;
                self.job = Some(ExportJob {
                    out,
                    open,
                    handle: h,
                });
            }
            Err(e) => self.status = Some(Err(format!("cannot start the export thread: {e}"))),
        }
    }

    /// Collects a finished export; returns whether one finished now.
    pub fn poll(&mut self) -> bool {
        if !self.job.as_ref().is_some_and(|j| j.handle.is_finished()) {
            return false;
        }
        self.wait();
        true
    }

    /// Waits for the running export (tests, shutdown).
    pub fn wait(&mut self) {
        if let Some(ExportJob { out, open, handle }) = self.job.take() {
            let result = match handle.join() {
                Ok(r) => r,
                Err(_) => Err("the export thread panicked".to_owned()),
            };
            self.status = Some(match result {
                Ok(()) if open => open_in_viewer(&out).map(|()| out),
                Ok(()) => Ok(out),
                Err(e) => Err(e),
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clip_exports_to_an_rrd_and_a_bad_source_says_why() {
        let clip = PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../assets/mocap/cmu/subject07/07_05.bvh"
        ));
        let dir = std::env::temp_dir().join(format!("mimic-export-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let out = dir.join("clip.rrd");
        let mut export = RerunExport::default();
        export.start(&Source::Clip(clip), out.clone(), false);
        assert!(export.busy());
        export.wait();
        assert_eq!(export.status, Some(Ok(out.clone())));
        let bytes = std::fs::read(&out).unwrap();
        assert!(bytes.len() > 10_000, "{} bytes", bytes.len());
        assert_eq!(&bytes[..4], b"RRF2");
        assert_eq!(&bytes[bytes.len() - 12..bytes.len() - 4], b"RRF2FOOT");

        export.start(
            &Source::Clip(dir.join("missing.bvh")),
            dir.join("x.rrd"),
            false,
        );
        export.wait();
        let err = export.status.clone().unwrap().unwrap_err();
        assert!(err.contains("missing.bvh"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn default_paths_stay_out_of_the_users_data_folder() {
        let clip = Source::Clip(PathBuf::from("/data/walk.bvh"));
        assert_eq!(
            default_rrd_path(&clip),
            std::env::temp_dir().join("mimic-walk.rrd")
        );
        let session = Source::Session(PathBuf::from("/s/demo"));
        assert_eq!(
            default_rrd_path(&session),
            PathBuf::from("/s/demo/export.rrd")
        );
    }
}
