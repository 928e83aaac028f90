//! A session folder made self-contained for another machine (the robot): `mimic
//! pack-session DIR OUT` copies what `session.toml` names (primitive models, the clip, the
//! mapping) beside it, with the paths rewritten, and the saved parameter file. Recorded
//! ticks are not copied: a packed session is settings to run with, not a recording.

use std::path::{Path, PathBuf};

use super::{create_session_dir, SessionError, SessionFile, SESSION_FILE, SESSION_PARAMS_FILE};

/// Copies `from` to `dir/rel` (its folder created), returning `rel` as the session names it.
fn copy_into(from: &Path, dir: &Path, rel: &Path) -> Result<String, SessionError> {
    let to = dir.join(rel);
    if let Some(parent) = to.parent() {
        std::fs::create_dir_all(parent).map_err(|source| SessionError::Io {
            path: parent.to_path_buf(),
            source,
        })?;
    }
    std::fs::copy(from, &to).map_err(|source| SessionError::Io {
        path: from.to_path_buf(),
        source,
    })?;
    Ok(rel.display().to_string())
}

/// A file name for `path` under `folder` that no earlier file took (`2-name`, `3-name`, …).
fn unique_name(path: &Path, folder: &str, taken: &mut Vec<PathBuf>) -> PathBuf {
    let name = path
        .file_name()
        .map_or_else(|| "file".into(), |n| n.to_string_lossy().into_owned());
    let mut rel = Path::new(folder).join(&name);
    let mut k = 2;
    while taken.contains(&rel) {
        rel = Path::new(folder).join(format!("{k}-{name}"));
        k += 1;
    }
    taken.push(rel.clone());
    rel
}

/// Writes a self-contained copy of the session `dir` into the new folder `out` (refused if
/// it exists). Returns the files written, relative to `out`.
pub fn pack(dir: &Path, out: &Path) -> Result<Vec<PathBuf>, SessionError> {
    let original = SessionFile::load(dir)?;
    // Everything named must exist before anything is written.
    let models = original.model_paths(dir);
    let named: Vec<PathBuf> = models
        .iter()
        .cloned()
        .chain(original.clip.iter().map(|c| dir.join(c)))
        .chain(original.mapping.iter().map(|m| dir.join(m)))
        .collect();
    if let Some(missing) = named.iter().find(|p| !p.is_file()) {
        return Err(SessionError::Io {
            path: missing.clone(),
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("named by {}", dir.join(SESSION_FILE).display()),
            ),
        });
    }
    let mut file = SessionFile {
        source: None,
        backend: None,
        model: None,
        models: Vec::new(),
        clip: None,
        mapping: None,
        ..original.clone()
    };
    create_session_dir(out, &file)?;
    let mut written = vec![PathBuf::from(SESSION_FILE)];
    let mut taken = Vec::new();
    for (k, model) in models.iter().enumerate() {
        let rel = unique_name(model, "models", &mut taken);
        let named = copy_into(model, out, &rel)?;
        if k == 0 {
            file.model = Some(named);
        } else {
            file.models.push(named);
        }
        written.push(rel);
    }
    if let Some(clip) = &original.clip {
        let rel = unique_name(Path::new(clip), "clip", &mut taken);
        file.clip = Some(copy_into(&dir.join(clip), out, &rel)?);
        written.push(rel);
    }
    if let Some(mapping) = &original.mapping {
        let rel = unique_name(Path::new(mapping), "mapping", &mut taken);
        file.mapping = Some(copy_into(&dir.join(mapping), out, &rel)?);
        written.push(rel);
    }
    let params = dir.join(SESSION_PARAMS_FILE);
    if params.is_file() {
        copy_into(&params, out, Path::new(SESSION_PARAMS_FILE))?;
        written.push(PathBuf::from(SESSION_PARAMS_FILE));
    }
    let path = out.join(SESSION_FILE);
    let text = toml::to_string(&file).map_err(|e| SessionError::BadSessionFile {
        path: path.clone(),
        message: e.to_string(),
    })?;
    std::fs::write(&path, text).map_err(|source| SessionError::Io { path, source })?;
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::{Backend, RuntimeParams};

    fn temp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("mimic-pack-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn demo() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../sessions/demo")
    }

    /// The bundled demo packed elsewhere runs with the same settings: the same models (byte
    /// for byte), clip, mode and parameters; nothing names a path outside the copy.
    #[test]
    fn a_packed_session_carries_its_models_and_settings() {
        let src = temp("demo-src");
        let out = temp("demo-out");
        // The demo with a saved parameter file beside it.
        std::fs::create_dir_all(&src).unwrap();
        let text = std::fs::read_to_string(demo().join(SESSION_FILE))
            .unwrap()
            .replace("../../", &format!("{}/../../", demo().display()));
        std::fs::write(src.join(SESSION_FILE), text).unwrap();
        std::fs::write(
            src.join(SESSION_PARAMS_FILE),
            "[safety]\ndropout_hold_s = 0.3\n",
        )
        .unwrap();
        let written = pack(&src, &out).unwrap();
        assert!(written.len() >= 6, "{written:?}");
        let packed = SessionFile::load(&out).unwrap();
        let original = SessionFile::load(&src).unwrap();
        assert_eq!(packed.mode, original.mode);
        for (a, b) in packed
            .model_paths(&out)
            .iter()
            .zip(original.model_paths(&src))
        {
            assert!(a.starts_with(&out), "{}", a.display());
            assert_eq!(std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
        }
        assert_eq!(packed.model_paths(&out).len(), 3);
        let clip = out.join(packed.clip.as_deref().unwrap());
        assert!(clip.is_file());
        let backend = Backend::Lola(None);
        let p = packed.layered_params(&out, &backend).unwrap();
        assert_eq!(p, original.layered_params(&src, &backend).unwrap());
        assert_eq!(p.safety.dropout_hold_s, 0.3);
        assert_eq!(
            p.balance.preview.dt_s,
            RuntimeParams::for_backend(&backend)
                .unwrap()
                .balance
                .preview
                .dt_s
        );
        // Packing again over the copy is refused; a session naming a missing model is an
        // error that names it, and writes nothing.
        assert!(matches!(pack(&src, &out), Err(SessionError::Exists { .. })));
        std::fs::write(
            src.join(SESSION_FILE),
            "name = \"x\"\nrobot = \"nao-v50\"\nmodel = \"nowhere.json\"\n",
        )
        .unwrap();
        let again = temp("missing-out");
        let e = pack(&src, &again).unwrap_err();
        assert!(e.to_string().contains("nowhere.json"), "{e}");
        assert!(!again.exists());
        let _ = std::fs::remove_dir_all(&src);
        let _ = std::fs::remove_dir_all(&out);
    }
}
