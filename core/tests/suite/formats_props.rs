//! Property tests over the project's own file formats, mutated from the real shipped files:
//! `session.toml`, `records.mpk`, mapping TOML and parameter TOML. Every mutation is read
//! back as the data or as a typed error that names the file; nothing panics and nothing else
//! in a session folder is touched.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use std::path::{Path, PathBuf};

use mimic_core::kinematics::RobotModel;
use mimic_core::retarget::mapping::{MappingError, MappingFile};
use mimic_core::runtime::{ParamsError, RuntimeParams};
use mimic_core::session::record::RECORDS_FILE;
use mimic_core::session::replay::replay;
use mimic_core::session::{SessionError, SessionFile, SESSION_FILE};
use proptest::prelude::*;

fn asset(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../")).join(rel)
}

/// One edit of a file: flip a byte, cut it, delete a span, insert bytes, or repeat a line.
#[derive(Clone, Debug)]
enum Mutation {
    Flip(prop::sample::Index, u8),
    Truncate(prop::sample::Index),
    Delete(prop::sample::Index, usize),
    Insert(prop::sample::Index, Vec<u8>),
    RepeatLine(prop::sample::Index),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let text = prop::collection::vec(
        prop::sample::select(b"=[]\"'.,#\n 0123456789-+eEaz_xinf".to_vec()),
        1..12,
    );
    prop_oneof![
        (any::<prop::sample::Index>(), 1u8..=255).prop_map(|(i, b)| Mutation::Flip(i, b)),
        any::<prop::sample::Index>().prop_map(Mutation::Truncate),
        (any::<prop::sample::Index>(), 1usize..40).prop_map(|(i, n)| Mutation::Delete(i, n)),
        (any::<prop::sample::Index>(), text).prop_map(|(i, t)| Mutation::Insert(i, t)),
        any::<prop::sample::Index>().prop_map(Mutation::RepeatLine),
    ]
}

fn apply(bytes: &[u8], m: &Mutation) -> Vec<u8> {
    let mut out = bytes.to_vec();
    match m {
        Mutation::Flip(i, b) => out[i.index(bytes.len())] ^= b,
        Mutation::Truncate(i) => out.truncate(i.index(bytes.len())),
        Mutation::Delete(i, n) => {
            let at = i.index(bytes.len());
            out.drain(at..(at + n).min(bytes.len()));
        }
        Mutation::Insert(i, t) => {
            let at = i.index(bytes.len());
            out.splice(at..at, t.iter().copied());
        }
        Mutation::RepeatLine(i) => {
            let lines: Vec<&[u8]> = bytes.split_inclusive(|&b| b == b'\n').collect();
            let k = i.index(lines.len());
            out = lines[..=k].concat();
            out.extend_from_slice(lines[k]);
            out.extend(lines[k + 1..].concat());
        }
    }
    out
}

/// The files of a folder and their bytes.
fn snapshot(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            let name = e.file_name().to_string_lossy().into_owned();
            (name, std::fs::read(e.path()).unwrap())
        })
        .collect();
    v.sort();
    v
}

/// A copy of the recorded demo session in a fresh temporary folder, with its model paths
/// made absolute so the copy replays from anywhere.
fn demo_copy(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mimic-props-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let src = asset("sessions/demo-recorded");
    let mut file = SessionFile::load(&src).unwrap();
    let abs = |m: &String| src.join(m).canonicalize().unwrap().display().to_string();
    file.model = file.model.as_ref().map(abs);
    file.models = file.models.iter().map(abs).collect();
    std::fs::write(dir.join(SESSION_FILE), toml::to_string(&file).unwrap()).unwrap();
    std::fs::copy(src.join(RECORDS_FILE), dir.join(RECORDS_FILE)).unwrap();
    dir
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    /// A mutated `session.toml` loads or fails with a typed error naming the file (a parse
    /// error with its line); the records beside it are untouched.
    #[test]
    fn mutated_session_files_load_or_name_the_file(m in mutation()) {
        let dir = demo_copy("session");
        let good = std::fs::read(dir.join(SESSION_FILE)).unwrap();
        std::fs::write(dir.join(SESSION_FILE), apply(&good, &m)).unwrap();
        let before = snapshot(&dir);
        match SessionFile::load(&dir) {
            Ok(f) => prop_assert!(f.format <= mimic_core::session::SESSION_FORMAT),
            Err(SessionError::BadSessionFile { path, message }) => {
                prop_assert!(path.ends_with(SESSION_FILE));
                prop_assert!(message.contains("line"), "{message}");
            }
            Err(SessionError::SessionFormat { path, .. }) => {
                prop_assert!(path.ends_with(SESSION_FILE));
            }
            // Not UTF-8 any more.
            Err(SessionError::Io { path, source }) => {
                prop_assert!(path.ends_with(SESSION_FILE));
                prop_assert_eq!(source.kind(), std::io::ErrorKind::InvalidData);
            }
            Err(e) => prop_assert!(false, "unexpected error {e}"),
        }
        prop_assert_eq!(snapshot(&dir), before);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A mutated mapping file parses and resolves on NAO, or fails with a typed error naming
    /// the file (parse errors with their line).
    #[test]
    fn mutated_mapping_files_resolve_or_name_the_file(m in mutation()) {
        let path = asset("assets/mappings/nao.toml");
        let bytes = apply(&std::fs::read(&path).unwrap(), &m);
        let Ok(text) = String::from_utf8(bytes) else { return Ok(()) };
        match MappingFile::from_toml_str(&text, "nao.toml") {
            Ok(file) => {
                let model = RobotModel::nao_v50().unwrap();
                // Resolving a mutated mapping: a mapping or a typed error, never a panic.
                let _ = file.resolve(&model);
            }
            Err(MappingError::Parse { source_name, message }) => {
                prop_assert_eq!(source_name, "nao.toml");
                prop_assert!(message.contains("line"), "{message}");
            }
            Err(e) => prop_assert!(false, "unexpected error {e}"),
        }
    }

    /// A mutated parameter file loads (valid values only) or fails naming the file and line,
    /// or the field and why.
    #[test]
    fn mutated_parameter_files_load_or_name_the_field(m in mutation()) {
        let dir = std::env::temp_dir().join(format!("mimic-props-params-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("sim.toml");
        let good = std::fs::read(asset("assets/params/sim.toml")).unwrap();
        std::fs::write(&path, apply(&good, &m)).unwrap();
        match RuntimeParams::load_layers(&[path.as_path()]) {
            Ok(p) => prop_assert!(p.validate().is_ok()),
            Err(ParamsError::Parse { file, message }) => {
                prop_assert_eq!(file, path.clone());
                prop_assert!(message.contains("line"), "{message}");
            }
            Err(ParamsError::Invalid { field, reason, .. }) => {
                prop_assert!(!field.is_empty() && !reason.is_empty());
            }
            Err(ParamsError::Read { file, source }) => {
                prop_assert_eq!(file, path.clone());
                prop_assert_eq!(source.kind(), std::io::ErrorKind::InvalidData);
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(6))]

    /// One flipped byte anywhere in the recorded demo's records: `replay --check` is not
    /// exact and names the damaged record (or reports a torn tail, when it hit the last record's
    /// length), and nothing in
    /// the folder changes.
    #[test]
    fn a_damaged_recording_never_replays_as_exact(at in any::<prop::sample::Index>(), b in 1u8..=255) {
        let dir = demo_copy("records");
        let rec = dir.join(RECORDS_FILE);
        let mut bytes = std::fs::read(&rec).unwrap();
        let k = at.index(bytes.len());
        bytes[k] ^= b;
        std::fs::write(&rec, &bytes).unwrap();
        let before = snapshot(&dir);
        match replay(&dir, true) {
            // Exact only when the flip made the last record look cut short, and then the
            // report says so (a torn tail, the recording not closed).
            Ok(report) if report.is_exact() => {
                prop_assert!(report.skipped_tail_bytes > 0 && !report.finished, "{report:?}");
            }
            Ok(report) => prop_assert!(report.damage.is_some(), "flip at byte {k}: {report:?}"),
            // The header record itself: not a session any more, said so.
            Err(SessionError::BadRecords { .. }) => {}
            Err(e) => prop_assert!(false, "unexpected error {e}"),
        }
        prop_assert_eq!(snapshot(&dir), before);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
