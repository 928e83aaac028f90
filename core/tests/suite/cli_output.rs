//! The `mimic` command line and its standard output: a reader that goes away (a pipe into
//! `head` closed early) ends the program quietly, never with a panic.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use std::process::{Command, Stdio};

/// Regression: `mimic learn … | head -1` panicked ("failed printing to stdout: Broken pipe")
/// once `head` had exited.
#[test]
fn a_closed_stdout_ends_the_program_without_a_panic() {
    let clip = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/mocap/cmu/subject07/07_01.bvh"
    );
    let mut child = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["stance", clip, "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Close the reading end before the program has parsed the clip and written anything.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(out.status.code(), Some(141), "{stderr}");
}
