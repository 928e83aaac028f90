//! *Learn this walk*: a walking primitive of the person in front of the sensors, learned on
//! a background thread from the last [`LEARN_THIS_WALK_S`] of the live stream or of the
//! loaded clip up to the playhead ([`mimic_core::primitives::learn_this_walk`], the bundled
//! walking model's options), added to the workbench's primitive database (the HMM
//! inspector shows it at once; the control loop uses it from its next start) and saved as a
//! model file on request.
//!
//! Units: seconds.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, TryRecvError};

use mimic_core::mocap::skeleton::HumanClip;
use mimic_core::primitives::{
    learn_this_walk, LearnReport, PrimitiveError, PrimitiveModel, LEARN_THIS_WALK_S,
};

/// Errors of learning or saving a walk.
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    /// Learning failed (too short a stretch, no gait cycle in it, ...).
    #[error("learning `{name}` from {from}: {source}")]
    Learn {
        name: String,
        from: String,
        #[source]
        source: Box<PrimitiveError>,
    },
    /// The learning thread could not be started or ended without an answer.
    #[error("learning `{name}`: the learning thread {what}")]
    Thread { name: String, what: &'static str },
    /// Nothing learned yet to save.
    #[error("no learned walk to save")]
    NothingToSave,
    /// Writing the model file.
    #[error("saving `{name}` to {}: {source}", path.display())]
    Save {
        name: String,
        path: PathBuf,
        #[source]
        source: Box<PrimitiveError>,
    },
    /// Creating the folder of the model file.
    #[error("creating {}: {source}", path.display())]
    Folder {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// A walk learned.
#[derive(Clone, Debug)]
pub struct Learned {
    pub model: PrimitiveModel,
    pub report: LearnReport,
    /// What it was learned from (the clip or stream and the stretch).
    pub from: String,
}

type Answer = Result<Learned, LearnError>;

/// The *learn this walk* action's state in the workbench.
#[derive(Debug)]
pub struct LearnWalk {
    /// Name the next learned primitive gets.
    pub name: String,
    job: Option<(String, Receiver<Answer>)>,
    /// The last walk learned (in the database), and where it was saved.
    pub learned: Option<Learned>,
    pub saved_to: Option<PathBuf>,
    /// The last error (learning or saving).
    pub error: Option<String>,
}

impl Default for LearnWalk {
    fn default() -> Self {
        Self {
            name: "this walk".to_owned(),
            job: None,
            learned: None,
            saved_to: None,
            error: None,
        }
    }
}

impl LearnWalk {
    /// Whether a walk is being learned.
    pub fn busy(&self) -> bool {
        self.job.is_some()
    }

    /// Starts learning `clip` from `t0_s` to `t1_s` (at most its last
    /// [`LEARN_THIS_WALK_S`]) on a background thread; `from` names it for the UI.
    pub fn start(&mut self, clip: HumanClip, t0_s: f64, t1_s: f64, from: String) {
        let name = self.name.trim().to_owned();
        let (tx, rx) = mpsc::channel();
        let label = from.clone();
        let job_name = name.clone();
        let spawned = std::thread::Builder::new()
            .name("learn-this-walk".into())
            .spawn(move || {
                let answer = learn_this_walk(&clip, t0_s, t1_s, &job_name)
                    .map(|(model, report)| Learned {
                        model,
                        report,
                        from: label.clone(),
                    })
                    .map_err(|source| LearnError::Learn {
                        name: job_name,
                        from: label,
                        source: Box::new(source),
                    });
                let _ = tx.send(answer);
            });
        match spawned {
            Ok(_) => {
                self.error = None;
                self.job = Some((name, rx));
            }
            Err(_) => {
                self.error = Some(
                    LearnError::Thread {
                        name,
                        what: "could not be started",
                    }
                    .to_string(),
                );
            }
        }
    }

    /// The walk just learned, once the thread answers (`None` while it learns or when it
    /// failed: the error is then in [`Self::error`]).
    pub fn poll(&mut self) -> Option<Learned> {
        let (name, rx) = self.job.as_ref()?;
        let answer = match rx.try_recv() {
            Ok(a) => a,
            Err(TryRecvError::Empty) => return None,
            Err(TryRecvError::Disconnected) => Err(LearnError::Thread {
                name: name.clone(),
                what: "ended without an answer",
            }),
        };
        self.job = None;
        match answer {
            Ok(l) => {
                self.learned = Some(l.clone());
                self.saved_to = None;
                self.error = None;
                Some(l)
            }
            Err(e) => {
                self.error = Some(e.to_string());
                None
            }
        }
    }

    /// Blocks until the running job answers (tests, scripted use).
    pub fn wait(&mut self) -> Option<Learned> {
        loop {
            if !self.busy() {
                return None;
            }
            if let Some(l) = self.poll() {
                return Some(l);
            }
            if !self.busy() {
                return None;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }

    /// Saves the last learned walk as `dir/<name>.json` (the name in lower case, words
    /// joined by `-`), creating `dir`; returns the path.
    pub fn save(&mut self, dir: &Path) -> Result<PathBuf, LearnError> {
        let learned = self.learned.as_ref().ok_or(LearnError::NothingToSave)?;
        let name = learned.model.name().to_owned();
        std::fs::create_dir_all(dir).map_err(|source| LearnError::Folder {
            path: dir.to_path_buf(),
            source,
        })?;
        let path = dir.join(format!("{}.json", file_stem(&name)));
        learned
            .model
            .save(&path)
            .map_err(|source| LearnError::Save {
                name,
                path: path.clone(),
                source: Box::new(source),
            })?;
        self.saved_to = Some(path.clone());
        Ok(path)
    }
}

/// A file name for a primitive name: letters and digits kept (lower case), anything else
/// one `-`.
pub fn file_stem(name: &str) -> String {
    let mut out = String::new();
    for c in name.chars() {
        if c.is_alphanumeric() {
            out.extend(c.to_lowercase());
        } else if !out.ends_with('-') && !out.is_empty() {
            out.push('-');
        }
    }
    let out = out.trim_end_matches('-').to_owned();
    if out.is_empty() {
        "learned".to_owned()
    } else {
        out
    }
}

/// The stretch of a clip *learn this walk* takes with the playhead at `playhead_s`: the
/// [`LEARN_THIS_WALK_S`] before the playhead, or the whole clip while the playhead is less
/// than two seconds in (a short clip played from its start).
pub fn clip_stretch_s(duration_s: f64, playhead_s: f64) -> (f64, f64) {
    let end = playhead_s.clamp(0.0, duration_s);
    if end < mimic_core::primitives::LEARN_THIS_WALK_MIN_S {
        (0.0, duration_s)
    } else {
        ((end - LEARN_THIS_WALK_S).max(0.0), end)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_stems_are_plain() {
        assert_eq!(file_stem("this walk"), "this-walk");
        assert_eq!(file_stem("  Anna's walk #2 "), "anna-s-walk-2");
        assert_eq!(file_stem("///"), "learned");
    }

    #[test]
    fn the_stretch_ends_at_the_playhead() {
        assert_eq!(clip_stretch_s(30.0, 25.0), (5.0, 25.0));
        assert_eq!(clip_stretch_s(30.0, 10.0), (0.0, 10.0));
        // A short clip played from its start: all of it.
        assert_eq!(clip_stretch_s(2.6, 0.5), (0.0, 2.6));
        assert_eq!(clip_stretch_s(4.0, 9.0), (0.0, 4.0));
    }
}
