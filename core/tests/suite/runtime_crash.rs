//! A recording killed with SIGKILL at several points keeps everything up to the last second
//! and replays bit for bit with its torn tail reported; an older session folder is never
//! touched, and recording into an existing folder is refused.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use mimic_core::session::record::{read_records, Record, RECORDS_FILE};
use mimic_core::session::{create_session_dir, SessionFile};

fn asset(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../")).join(rel)
}

fn snapshot(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

/// Records a run into `new`, kills it (SIGKILL) `extra_ms` after the first one-second flush;
/// returns the span of robot time readable.
fn record_and_kill(clip: &std::path::Path, new: &std::path::Path, extra_ms: u64) -> f64 {
    let mut child = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["run", "--source"])
        .arg(clip)
        .args([
            "--robot",
            "mock",
            "--mode",
            "direct",
            "--duration-s",
            "60",
            "--record",
        ])
        .arg(new)
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    // Wait for the first one-second flush (the header alone is a few bytes).
    let t0 = Instant::now();
    let records = new.join(RECORDS_FILE);
    loop {
        let len = std::fs::metadata(&records).map(|m| m.len()).unwrap_or(0);
        if len > 4096 {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "no data flushed");
        assert!(child.try_wait().unwrap().is_none(), "mimic exited early");
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(extra_ms));
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let read = read_records(new).unwrap();
    assert!(read.damage.is_none(), "{:?}", read.damage);
    assert!(!read.finished);
    let times: Vec<f64> = read
        .records
        .iter()
        .filter_map(|r| match r {
            Record::Tick { input, .. } => Some(input.robot.time_s),
            _ => None,
        })
        .collect();
    assert!(times.windows(2).all(|w| w[1] > w[0]));
    let span = times.last().unwrap() - times.first().unwrap();
    eprintln!(
        "+{extra_ms} ms: {} ticks over {span:.2} s readable, {} tail bytes skipped",
        times.len(),
        read.skipped_tail_bytes
    );
    span
}

#[test]
fn sigkill_keeps_the_last_second_and_older_sessions() {
    let root = std::env::temp_dir().join(format!("mimic-crash-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    let old = root.join("old");
    create_session_dir(
        &old,
        &SessionFile {
            format: mimic_core::session::SESSION_FORMAT,
            name: "old".into(),
            robot: "nao-v50".into(),
            clip: Some("x.bvh".into()),
            source: None,
            backend: None,
            mode: None,
            mapping: None,
            model: None,
            models: Vec::new(),
            params: None,
        },
    )
    .unwrap();
    std::fs::write(old.join(RECORDS_FILE), b"older session data").unwrap();
    let before = snapshot(&old);

    let clip = asset("assets/mocap/cmu/subject07/07_05.bvh");
    // Killed at several points after the first flush: what survived replays bit for bit
    // (exit 0), the torn tail reported as such, the recording reported as not closed.
    for (k, extra_ms) in [0u64, 700, 2000].into_iter().enumerate() {
        let new = root.join(format!("new{k}"));
        let span = record_and_kill(&clip, &new, extra_ms);
        // Flushed every second: all but the last second is readable.
        assert!(
            span >= extra_ms as f64 * 1e-3 - 0.1,
            "kill after +{extra_ms} ms: only {span} s readable"
        );
        let out = Command::new(env!("CARGO_BIN_EXE_mimic"))
            .args(["replay", "--check"])
            .arg(&new)
            .output()
            .unwrap();
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert!(
            out.status.success(),
            "{report}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(report["finished"], false, "{report}");
        assert!(report["damage"].is_null(), "{report}");
        assert!(report["ticks"].as_u64().unwrap() > 50, "{report}");
        let torn = report["skipped_tail_bytes"].as_u64().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(torn > 0, stderr.contains("torn tail"), "{stderr}");
    }
    assert_eq!(snapshot(&old), before, "older session touched");

    // Recording into the existing folder is refused and leaves it as it was.
    let out = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["run", "--source"])
        .arg(&clip)
        .args(["--robot", "mock", "--record"])
        .arg(&old)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("exists already"));
    assert_eq!(snapshot(&old), before, "older session touched");
    std::fs::remove_dir_all(&root).unwrap();
}
