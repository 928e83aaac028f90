//! Golden tests of the HMM module against the Python oracles (hmmlearn 0.3.3, gmr 2.0.3).
//!
//! Inputs and outputs live in `tests/golden/oracle/` (made by `../shared/oracles/run_all.sh`)
//! and `tests/golden/hmm/` (see `tests/golden/README.md`).
#![allow(
    clippy::unwrap_used,
    reason = "test helpers: a malformed golden file must fail the test loudly"
)]

use std::path::{Path, PathBuf};

use mimic_core::hmm::{
    fit_files, read_init_json, read_sequences_csv, CovarianceRegularisation, FitOptions, Gmm, Gmr,
    Hmm, ScatterPrior, Segmentation, Topology,
};
use nalgebra::{DMatrix, DVector};
use serde_json::Value;

fn golden(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/golden")
        .join(rel)
}

fn load_json(rel: &str) -> Value {
    let text = std::fs::read_to_string(golden(rel)).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn vec1(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn vec2(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().unwrap().iter().map(vec1).collect()
}

fn vec3(v: &Value) -> Vec<Vec<Vec<f64>>> {
    v.as_array().unwrap().iter().map(vec2).collect()
}

fn rel_diff(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-300)
}

fn check_fit(oracle: &str, regularisation: CovarianceRegularisation) {
    let o = load_json(oracle);
    let opts = FitOptions {
        n_iter: 50,
        regularisation,
        ..FitOptions::default()
    };
    let out = fit_files(
        &golden("oracle/walk_data.csv"),
        &golden("oracle/walk_init.json"),
        &opts,
        &mut |_, _| {},
    )
    .unwrap();
    let ll_init = o["loglik_init"].as_f64().unwrap();
    assert!(
        rel_diff(out.loglik_init, ll_init) < 1e-12,
        "init loglik {} vs {}",
        out.loglik_init,
        ll_init
    );
    let hist = vec1(&o["loglik_history"]);
    assert_eq!(out.loglik_history.len(), hist.len());
    let mut worst = 0.0f64;
    for (a, b) in out.loglik_history.iter().zip(&hist) {
        worst = worst.max(rel_diff(*a, *b));
    }
    assert!(worst < 1e-8, "{oracle}: history max rel diff {worst}");
    let fin = o["loglik_final"].as_f64().unwrap();
    let rd = rel_diff(out.log_likelihood, fin);
    eprintln!(
        "{oracle}: final loglik {} vs hmmlearn {} (rel {rd:.2e}); history max rel {worst:.2e}",
        out.log_likelihood, fin
    );
    assert!(rd < 1e-8, "{oracle}: final rel diff {rd}");
    // parameters
    let means = vec2(&o["means"]);
    let covars = vec3(&o["covars"]);
    let trans = vec2(&o["transmat"]);
    let mut dm = 0.0f64;
    let mut dc = 0.0f64;
    let mut dt = 0.0f64;
    for k in 0..out.model.n_states() {
        for (i, v) in means[k].iter().enumerate() {
            dm = dm.max((out.model.means()[k][i] - v).abs());
        }
        for (i, row) in covars[k].iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                dc = dc.max((out.model.covariances()[k][(i, j)] - v).abs());
            }
        }
        for (j, v) in trans[k].iter().enumerate() {
            let a = out.model.transitions()[(k, j)];
            if *v == 0.0 {
                assert_eq!(a, 0.0, "zero transition {k}->{j} must stay zero");
            }
            dt = dt.max((a - v).abs());
        }
    }
    eprintln!("{oracle}: max |diff| means {dm:.2e} covars {dc:.2e} transmat {dt:.2e}");
    assert!(dm < 1e-6 && dc < 1e-8 && dt < 1e-6);
    // Viterbi
    let paths: Vec<Vec<usize>> = o["viterbi"]["paths"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            p.as_array()
                .unwrap()
                .iter()
                .map(|s| s.as_u64().unwrap() as usize)
                .collect()
        })
        .collect();
    assert_eq!(out.viterbi_paths, paths, "{oracle}: Viterbi paths differ");
    let lp = vec1(&o["viterbi"]["log_prob"]);
    for (a, b) in out.viterbi_log_probs.iter().zip(&lp) {
        assert!(rel_diff(*a, *b) < 1e-8, "viterbi log prob {a} vs {b}");
    }
}

#[test]
fn baum_welch_ml_matches_hmmlearn() {
    check_fit("oracle/hmm_ml.json", CovarianceRegularisation::default());
}

#[test]
fn baum_welch_hmmlearn_covars_prior_matches_hmmlearn() {
    check_fit(
        "oracle/hmm_hmmlearn.json",
        CovarianceRegularisation::hmmlearn_default(),
    );
}

#[test]
fn baum_welch_ml_ridge_matches_hmmlearn_subclass() {
    check_fit(
        "oracle/hmm_ml_ridge.json",
        CovarianceRegularisation {
            ridge: 1e-6,
            prior: ScatterPrior::None,
        },
    );
}

#[test]
fn parallel_estep_matches_single_thread() {
    let data = read_sequences_csv(&golden("oracle/walk_data.csv")).unwrap();
    let init = read_init_json(&golden("oracle/walk_init.json")).unwrap();
    let mut a = init.clone();
    let mut b = init;
    let base = FitOptions {
        n_iter: 3,
        ..FitOptions::default()
    };
    let ra = a.fit(&data, &base, &mut |_, _| {}).unwrap();
    let rb = b
        .fit(
            &data,
            &FitOptions {
                parallel: true,
                ..base
            },
            &mut |_, _| {},
        )
        .unwrap();
    assert!(rel_diff(ra.loglik_final, rb.loglik_final) < 1e-12);
}

#[test]
fn periodic_segmentation_reproduces_oracle_init() {
    let data = read_sequences_csv(&golden("oracle/walk_data.csv")).unwrap();
    let o = read_init_json(&golden("oracle/walk_init.json")).unwrap();
    let topo = Topology::periodic_for_cycle(20, 60.0).unwrap();
    let h = Hmm::from_segmentation(
        &data,
        20,
        topo,
        Segmentation::Cyclic {
            frames_per_cycle: 60,
        },
        1e-3,
        None,
    )
    .unwrap();
    assert!((h.transitions() - o.transitions()).amax() < 1e-15);
    assert!((h.start() - o.start()).amax() < 1e-15);
    for k in 0..20 {
        assert!((&h.means()[k] - &o.means()[k]).amax() < 1e-13);
        assert!((&h.covariances()[k] - &o.covariances()[k]).amax() < 1e-13);
    }
}

fn gmm_from_json(v: &Value) -> Gmm {
    let priors = vec1(&v["priors"]);
    let means = vec2(&v["means"])
        .into_iter()
        .map(DVector::from_vec)
        .collect();
    let covs = vec3(&v["covariances"])
        .into_iter()
        .map(|c| {
            let d = c.len();
            DMatrix::from_fn(d, d, |i, j| c[i][j])
        })
        .collect();
    Gmm::new(priors, means, covs).unwrap()
}

#[test]
fn gmr_matches_gmr_package() {
    let gmm = gmm_from_json(&load_json("oracle/walk_gmm.json"));
    let o = load_json("hmm/gmr_walk_small.json");
    let gmr = Gmr::new(&gmm, &[0]).unwrap();
    let queries = vec2(&o["queries"]);
    let weights = vec2(&o["weights"]);
    let mean = vec2(&o["mean"]);
    let sub: Vec<usize> = o["sub_index"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    let cov_total = vec3(&o["cov_total_sub"]);
    let cov_h2 = vec3(&o["cov_h2_sub"]);
    let cond_means = vec3(&o["cond_means_sub"]);
    let mut worst = [0.0f64; 5];
    for (qi, q) in queries.iter().enumerate() {
        let p = gmr.predict(q).unwrap();
        for (a, b) in p.weights.iter().zip(&weights[qi]) {
            worst[0] = worst[0].max((a - b).abs());
        }
        for (a, b) in p.mean.iter().zip(&mean[qi]) {
            worst[1] = worst[1].max((a - b).abs());
        }
        if let Some(si) = sub.iter().position(|&s| s == qi) {
            for (i, row) in cov_total[si].iter().enumerate() {
                for (j, v) in row.iter().enumerate() {
                    worst[2] = worst[2].max((p.cov_total[(i, j)] - v).abs());
                    worst[3] = worst[3].max((p.cov_h2[(i, j)] - cov_h2[si][i][j]).abs());
                }
            }
            for (k, m) in cond_means[si].iter().enumerate() {
                for (i, v) in m.iter().enumerate() {
                    worst[4] = worst[4].max((p.component_means[k][i] - v).abs());
                }
            }
        }
    }
    eprintln!("GMR max |diff|: weights, mean, cov_total, cov_h2, cond_means = {worst:?}");
    assert!(worst.iter().all(|w| *w < 1e-9), "{worst:?}");

    // HMM-forward weights (Calinon HMM-GMR) over the query sequence
    let init = read_init_json(&golden("oracle/walk_init.json")).unwrap();
    let h = gmr
        .hmm_forward_weights(init.start().as_slice(), init.transitions(), &queries)
        .unwrap();
    let hw = vec2(&o["hmm_forward_weights"]);
    let hm = vec2(&o["hmm_forward_mean"]);
    let mut wf = 0.0f64;
    let mut mf = 0.0f64;
    for (qi, q) in queries.iter().enumerate() {
        for (a, b) in h[qi].iter().zip(&hw[qi]) {
            wf = wf.max((a - b).abs());
        }
        let p = gmr.predict_with_weights(q, &h[qi]).unwrap();
        for (a, b) in p.mean.iter().zip(&hm[qi]) {
            mf = mf.max((a - b).abs());
        }
    }
    eprintln!("HMM-forward GMR max |diff|: weights {wf:.2e}, mean {mf:.2e}");
    assert!(wf < 1e-9 && mf < 1e-9);
}
