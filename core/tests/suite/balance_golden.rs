//! Golden comparison of the balance module with `shared/oracles/preview_oracle.py`
//! (JSON in `tests/golden/oracle/`, made by `run_all.sh`; see tests/golden/README.md).
//!
//! Gains must equal the oracle's to 1e-8 (absolute, or relative for entries above 1), the
//! simulated CoM/ZMP trajectories to 1e-9 m and the tracking-error statistics to 1e-9 m.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    reason = "test helpers: a panic is a test failure"
)]

use mimic_core::balance::lipm::CartState;
use mimic_core::balance::preview::{
    Axis, AxisState, PreviewController, PreviewForm, PreviewParams, RiccatiSolution,
};
use serde_json::Value;
use std::path::PathBuf;

fn golden(name: &str) -> Value {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/golden/oracle")
        .join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

fn vec_f(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(f).collect()
}

/// |a - b| <= tol * max(1, |b|).
fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * b.abs().max(1.0)
}

fn params_of(j: &Value) -> PreviewParams {
    let s = &j["settings"];
    PreviewParams {
        preview_s: f(&s["preview"]),
        dt_s: f(&s["dt"]),
        com_height_m: f(&s["zc"]),
        gravity_m_s2: f(&s["g"]),
        q_e: f(&s["Qe"]),
        q_x: f(&s["Qx"]),
        r: f(&s["R"]),
        form: match s["form"].as_str().unwrap() {
            "katayama" => PreviewForm::Katayama,
            "direct" => PreviewForm::Direct,
            other => panic!("form {other}"),
        },
    }
}

/// Largest deviation relative to max(1, |b|) over two sequences.
fn max_dev(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / y.abs().max(1.0))
        .fold(0.0, f64::max)
}

fn check_gains(name: &str) -> PreviewController {
    let j = golden(name);
    let params = params_of(&j);
    let c = PreviewController::new(&params).unwrap();
    let g = c.gains();
    assert_eq!(g.n_preview() as u64, j["NL"].as_u64().unwrap(), "{name}");
    match params.form {
        PreviewForm::Katayama => {
            assert!(
                close(g.gi, f(&j["Gi"]), 1e-8),
                "{name} Gi {} vs {}",
                g.gi,
                f(&j["Gi"])
            );
            let gx = vec_f(&j["Gx"]);
            let dev_gx = max_dev(&g.gx, &gx);
            let dev_gd = max_dev(&g.gd, &vec_f(&j["Gd"]));
            eprintln!(
                "{name}: Gi dev {:e}, Gx dev {dev_gx:e}, Gd dev {dev_gd:e}, DARE steps {}, residual {:e}",
                (g.gi - f(&j["Gi"])).abs() / f(&j["Gi"]).abs().max(1.0),
                g.dare_iterations,
                g.dare_residual
            );
            assert!(
                dev_gx <= 1e-8,
                "{name} Gx deviation {dev_gx:e}: {:?} vs {gx:?}",
                g.gx
            );
            assert!(dev_gd <= 1e-8, "{name} Gd deviation {dev_gd:e}");
            let RiccatiSolution::Katayama(k) = g.riccati else {
                panic!("{name}: wrong Riccati form")
            };
            let kj = j["K"].as_array().unwrap();
            for r in 0..4 {
                let row = vec_f(&kj[r]);
                for c in 0..4 {
                    assert!(
                        close(k[(r, c)], row[c], 1e-8),
                        "{name} K[{r}][{c}] {} vs {}",
                        k[(r, c)],
                        row[c]
                    );
                }
            }
        }
        PreviewForm::Direct => {
            let kk = vec_f(&j["K"]);
            let dev_k = max_dev(&g.gx, &kk);
            let f_ours: Vec<f64> = g.direct_f().collect();
            let dev_f = max_dev(&f_ours, &vec_f(&j["f"]));
            eprintln!(
                "{name}: K dev {dev_k:e}, f dev {dev_f:e}, DARE steps {}, residual {:e}",
                g.dare_iterations, g.dare_residual
            );
            assert!(dev_k <= 1e-8, "{name} K deviation {dev_k:e}");
            assert!(dev_f <= 1e-8, "{name} f deviation {dev_f:e}");
            let RiccatiSolution::Direct(p) = g.riccati else {
                panic!("{name}: wrong Riccati form")
            };
            let pj = j["P"].as_array().unwrap();
            for r in 0..3 {
                let row = vec_f(&pj[r]);
                for c in 0..3 {
                    assert!(close(p[(r, c)], row[c], 1e-8), "{name} P[{r}][{c}]");
                }
            }
        }
    }
    c
}

/// Simulates like the oracle (state from zero, reference held beyond its end) and compares
/// trajectories and tracking statistics.
fn check_tracking(name: &str) {
    let j = golden(name);
    let mut c = check_gains(name);
    let n = c.n_preview();
    let t = vec_f(&j["trajectory"]["t"]);
    let step_time = f(&j["settings"]["step_time"]);
    let axes: &[(&str, Axis)] = if j["trajectory"].get("y").is_some() {
        &[("x", Axis::X), ("y", Axis::Y)]
    } else {
        &[("x", Axis::X)]
    };
    for &(key, axis) in axes {
        let tr = &j["trajectory"][key];
        let pref = vec_f(&tr["pref"]);
        c.set_state(
            axis,
            AxisState {
                com: CartState::default(),
                error_sum_m: 0.0,
            },
        );
        let (mut com, mut dcom, mut ddcom, mut zmp, mut u) =
            (vec![], vec![], vec![], vec![], vec![]);
        for k in 0..pref.len() {
            // The window is a slice of the reference; the controller holds its last value.
            let end = (k + n + 1).min(pref.len());
            let s = c.step_axis(axis, &pref[k..end]).unwrap();
            com.push(s.com.pos_m);
            dcom.push(s.com.vel_m_s);
            ddcom.push(s.com.acc_m_s2);
            zmp.push(s.zmp_m);
            u.push(s.jerk_m_s3);
        }
        for (label, ours, theirs, tol) in [
            ("com", &com, vec_f(&tr["com"]), 1e-9),
            ("dcom", &dcom, vec_f(&tr["dcom"]), 1e-8),
            ("ddcom", &ddcom, vec_f(&tr["ddcom"]), 1e-7),
            ("zmp", &zmp, vec_f(&tr["zmp"]), 1e-9),
            ("u", &u, vec_f(&tr["u"]), 1e-6),
        ] {
            let d = max_dev(ours, &theirs);
            eprintln!("{name} {key} {label}: max deviation {d:e}");
            assert!(d <= tol, "{name} {key} {label}: deviation {d:e} > {tol:e}");
        }
        // Tracking statistics, recomputed from our trajectory.
        let e: Vec<f64> = zmp.iter().zip(&pref).map(|(p, r)| p - r).collect();
        let max_abs = e.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let rms = (e.iter().map(|v| v * v).sum::<f64>() / e.len() as f64).sqrt();
        let t_end = *t.last().unwrap();
        let after: f64 = e
            .iter()
            .zip(&t)
            .filter(|(_, &tt)| tt >= step_time)
            .fold(0.0, |m, (v, _)| m.max(v.abs()));
        let last: f64 = e
            .iter()
            .zip(&t)
            .filter(|(_, &tt)| tt >= t_end - 0.5)
            .fold(0.0, |m, (v, _)| m.max(v.abs()));
        let st = &j["tracking"][key];
        for (label, ours, theirs) in [
            ("max_abs_err", max_abs, f(&st["max_abs_err"])),
            ("rms_err", rms, f(&st["rms_err"])),
            (
                "max_abs_err_after_step",
                after,
                f(&st["max_abs_err_after_step"]),
            ),
            (
                "final_abs_err",
                e.last().unwrap().abs(),
                f(&st["final_abs_err"]),
            ),
            (
                "max_abs_err_last_0p5s",
                last,
                f(&st["max_abs_err_last_0p5s"]),
            ),
        ] {
            assert!(
                (ours - theirs).abs() <= 1e-9,
                "{name} {key} {label}: {ours:e} vs {theirs:e}"
            );
        }
    }
}

#[test]
fn gains_step_default_nao() {
    check_gains("preview_step.json");
}

#[test]
fn gains_direct_form() {
    check_gains("preview_direct_step.json");
}

#[test]
fn gains_kajita2003() {
    check_gains("preview_kajita2003.json");
}

#[test]
fn tracking_step_default_nao() {
    check_tracking("preview_step.json");
}

#[test]
fn tracking_step_direct_form() {
    check_tracking("preview_direct_step.json");
}

#[test]
fn tracking_step_kajita2003() {
    check_tracking("preview_kajita2003.json");
}

#[test]
fn tracking_walk() {
    check_tracking("preview_walk.json");
}
