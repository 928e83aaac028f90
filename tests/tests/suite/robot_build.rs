//! The robot build (`scripts/build-robot`): a `mimic` for the NAO V6 linked against glibc
//! 2.27 or older, without the simulator, that starts and drives the mock LoLA socket.
//!
//! Ignored in `scripts/test`: the build is an optimised cross build of the whole dependency
//! tree (about 15 minutes cold on two cores). Run it with
//! `scripts/build-robot && cargo nextest run -p mimic-tests --run-ignored all -E 'test(/robot_build/)'`.

#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    reason = "test code: a failed setup fails the test"
)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// The glibc the robot build may need at most (the stock NAO OS's is not published; the
/// HULKs-OS releases carry 2.37 and newer).
const GLIBC_FLOOR: (u32, u32) = (2, 27);

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn robot_binary() -> PathBuf {
    let bin = repo().join("target/robot/mimic");
    assert!(
        bin.is_file(),
        "{} is missing: run scripts/build-robot first",
        bin.display()
    );
    bin
}

/// The `GLIBC_x.y[.z]` versions of the dynamic symbols `objdump -T` lists.
fn glibc_versions(objdump_t: &str) -> Vec<(u32, u32)> {
    objdump_t
        .split(|c: char| c.is_whitespace() || c == '(' || c == ')')
        .filter_map(|w| w.strip_prefix("GLIBC_"))
        .filter_map(|v| {
            let mut it = v.split('.').map(str::parse::<u32>);
            match (it.next(), it.next()) {
                (Some(Ok(a)), Some(Ok(b))) => Some((a, b)),
                _ => None,
            }
        })
        .collect()
}

#[test]
fn glibc_versions_are_read_from_objdump_lines() {
    let text = "0000000000000000      DF *UND*\t0000000000000000 (GLIBC_2.17) clock_gettime\n\
                0000000000000000      DF *UND*\t0000000000000000  GLIBC_2.2.5 memcpy\n\
                0000000000000000  w   D  *UND*\t0000000000000000  Base        __gmon_start__";
    assert_eq!(glibc_versions(text), vec![(2, 17), (2, 2)]);
}

#[test]
#[ignore = "needs the robot build: scripts/build-robot (an optimised cross build)"]
fn robot_build_needs_no_newer_glibc_than_the_floor() {
    let out = Command::new("objdump")
        .arg("-T")
        .arg(robot_binary())
        .output()
        .expect("objdump (binutils)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let versions = glibc_versions(&String::from_utf8_lossy(&out.stdout));
    assert!(
        !versions.is_empty(),
        "no GLIBC symbol versions: not a glibc binary?"
    );
    let newest = versions.iter().max().copied().unwrap();
    println!("newest glibc symbol version: {}.{}", newest.0, newest.1);
    assert!(
        newest <= GLIBC_FLOOR,
        "the robot build needs glibc {}.{} (floor {}.{})",
        newest.0,
        newest.1,
        GLIBC_FLOOR.0,
        GLIBC_FLOOR.1
    );
}

#[test]
#[ignore = "needs the robot build: scripts/build-robot (an optimised cross build)"]
fn robot_build_starts_and_leaves_the_simulator_out() {
    let bin = robot_binary();
    let version = Command::new(&bin).arg("--version").output().unwrap();
    assert!(version.status.success());
    let text = String::from_utf8_lossy(&version.stdout);
    assert!(text.starts_with("mimic "), "{text}");
    // The simulator is not in it: a typed refusal, not a crash.
    let sim = Command::new(&bin)
        .args(["run", "--robot", "sim", "--duration-s", "1", "--source"])
        .arg(repo().join("assets/mocap/cmu/subject07/07_01.bvh"))
        .output()
        .unwrap();
    assert!(!sim.status.success());
    let err = String::from_utf8_lossy(&sim.stderr);
    assert!(
        err.contains("the simulated NAO is not in this build"),
        "{err}"
    );
}

#[test]
#[ignore = "needs the robot build: scripts/build-robot (an optimised cross build)"]
fn robot_build_drives_the_mock_lola_socket() {
    let out = Command::new(robot_binary())
        .args([
            "run",
            "--robot",
            "mock",
            "--mode",
            "predict",
            "--duration-s",
            "3",
            "--remote",
            "127.0.0.1:0?from=127.0.0.1",
        ])
        .arg("--source")
        .arg(repo().join("assets/mocap/cmu/subject07/07_01.bvh"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let ticks = report["report"]["ticks"].as_u64().unwrap();
    // 3 s at LoLA's 12 ms cycle.
    assert!(ticks > 200, "{report}");
    assert_eq!(report["mode"], "predict", "{report}");
    assert!(report["balance_share"].as_f64().unwrap() > 0.9, "{report}");
    // The workbench's remote channel is in the robot build.
    assert!(
        report["remote"]["bound"]
            .as_str()
            .is_some_and(|a| a.starts_with("127.0.0.1:")),
        "{report}"
    );
}
