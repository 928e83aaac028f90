//! The primitive CLI commands end to end: `mimic hmm fit` against hmmlearn's oracle fit
//! (`tests/golden/oracle/hmm_ml.json`), `mimic learn` → `mimic eval prediction` →
//! `mimic reproduce` → `mimic predict` on the bundled CMU data, and the per-frame predictor
//! step allocating nothing.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::process::Command;

use mimic_core::mocap::load::load_clip;
use mimic_core::primitives::{Predictor, PredictorOptions, PrimitiveDatabase, PrimitiveModel};
use serde_json::Value;

use crate::COUNT;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn mimic(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(args)
        .current_dir(root())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "mimic {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn cmu(i: usize) -> String {
    format!("assets/mocap/cmu/subject07/07_{i:02}.bvh")
}

#[test]
fn hmm_fit_cli_matches_hmmlearn_ml() {
    let o: Value = serde_json::from_str(
        &std::fs::read_to_string(root().join("tests/golden/oracle/hmm_ml.json")).unwrap(),
    )
    .unwrap();
    let text = mimic(&[
        "hmm",
        "fit",
        "--data",
        "tests/golden/oracle/walk_data.csv",
        "--init",
        "tests/golden/oracle/walk_init.json",
        "--iters",
        "50",
        "--json",
    ]);
    let v: Value = serde_json::from_str(&text).unwrap();
    let ll = v["log_likelihood"].as_f64().unwrap();
    let want = o["loglik_final"].as_f64().unwrap();
    let rel = (ll - want).abs() / want.abs();
    assert!(
        rel < 1e-8,
        "log_likelihood {ll} vs hmmlearn {want} (rel {rel:e})"
    );
    assert_eq!(v["viterbi_paths"], o["viterbi"]["paths"]);
}

#[test]
fn learn_eval_reproduce_predict_cli() {
    let dir = std::env::temp_dir().join(format!("mimic_prim_cli_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let model = dir.join("walk.json");
    let model_s = model.to_str().unwrap();
    let (a, b, c) = (cmu(1), cmu(2), cmu(4));
    let learned: Value = serde_json::from_str(&mimic(&[
        "learn", &a, &b, &c, "-o", model_s, "--states", "16", "--iters", "10", "--json",
    ]))
    .unwrap();
    let hist = learned["report"]["loglik_history"].as_array().unwrap();
    assert_eq!(hist.len(), 10);
    // EM never decreases the log-likelihood (up to rounding).
    for w in hist.windows(2) {
        assert!(w[1].as_f64().unwrap() >= w[0].as_f64().unwrap() - 1e-6);
    }
    let (t1, t2) = (cmu(3), cmu(7));
    let e: Value = serde_json::from_str(&mimic(&[
        "eval",
        "prediction",
        "--model",
        model_s,
        &t1,
        &t2,
        "--json",
    ]))
    .unwrap();
    for key in [
        "stance_changes",
        "missed",
        "skipped",
        "timing_error_s",
        "by_lead_s",
    ] {
        assert!(e.get(key).is_some(), "missing {key}");
    }
    assert!(e["stance_changes"].as_u64().unwrap() >= 4);
    assert_eq!(e["missed"].as_u64().unwrap(), 0);
    assert!(e["timing_error_s"]["mean"].as_f64().unwrap().abs() < 0.1);
    let csv = dir.join("rep.csv");
    let r: Value = serde_json::from_str(&mimic(&[
        "reproduce",
        "--model",
        model_s,
        "--duration",
        "3",
        "-o",
        csv.to_str().unwrap(),
        "--json",
    ]))
    .unwrap();
    assert!(r["stance_changes"].as_array().unwrap().len() >= 6);
    let lines = std::fs::read_to_string(&csv).unwrap().lines().count();
    assert_eq!(lines, 1 + 361);
    let p: Value =
        serde_json::from_str(&mimic(&["predict", "--model", model_s, &t1, "--json"])).unwrap();
    let frames = p["frames"].as_array().unwrap();
    assert!(frames.len() > 300);
    let last = frames.last().unwrap();
    assert_eq!(last["primitive"], "walking");
    assert!(!last["changes"].as_array().unwrap().is_empty());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn predictor_step_does_not_allocate() {
    let paths: Vec<PathBuf> = ["walking", "standing", "squatting"]
        .iter()
        .map(|n| root().join(format!("assets/models/{n}.json")))
        .collect();
    let db = PrimitiveDatabase::load(&paths).unwrap();
    let clip = load_clip(&root().join(cmu(3))).unwrap();
    let mut pred = Predictor::new(db, clip.rate_hz, PredictorOptions::default()).unwrap();
    // Warm up (first frames set up the state history).
    for f in clip.frames.iter().take(20) {
        pred.step(f).unwrap();
    }
    let before = COUNT.with(Cell::get);
    let mut n_changes = 0;
    for f in clip.frames.iter().skip(20) {
        n_changes += pred.step(f).unwrap().changes.len();
    }
    let allocs = COUNT.with(Cell::get) - before;
    assert_eq!(
        allocs,
        0,
        "{allocs} allocations in {} steps",
        clip.frames.len() - 20
    );
    assert!(n_changes > 0);
    let _ = PrimitiveModel::load(&paths[0]).unwrap();
}
