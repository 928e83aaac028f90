//! A recording killed with SIGKILL keeps everything up to the last second; an older
//! session folder is never touched, and recording into an existing folder is refused.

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

#[test]
fn sigkill_keeps_the_last_second_and_older_sessions() {
    let root = std::env::temp_dir().join(format!("mimic-crash-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    let old = root.join("old");
    create_session_dir(
        &old,
        &SessionFile {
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
    let new = root.join("new");
    let mut child = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["run", "--source"])
        .arg(&clip)
        .args(["--robot", "mock", "--duration-s", "60", "--record"])
        .arg(&new)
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
    std::thread::sleep(Duration::from_millis(2000));
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();

    let read = read_records(&new).unwrap();
    let times: Vec<f64> = read
        .records
        .iter()
        .filter_map(|r| match r {
            Record::Tick { input, .. } => Some(input.robot.time_s),
            _ => None,
        })
        .collect();
    let span = times.last().unwrap() - times.first().unwrap();
    eprintln!(
        "{} ticks over {span:.2} s readable, {} tail bytes skipped",
        times.len(),
        read.skipped_tail_bytes
    );
    // Alive for ≥ 3 s of ticks, flushed every second: ≥ 2 s must be readable.
    assert!(span >= 1.9, "only {span} s readable");
    assert!(times.windows(2).all(|w| w[1] > w[0]));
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
