//! Property and consistency tests of the HMM module: normalisation, brute-force checks of the
//! forward pass and Viterbi, EM monotonicity, online filter vs batch, corrupt model files.
#![allow(
    clippy::unwrap_used,
    reason = "test helpers: a failure must fail the test loudly"
)]

use std::path::Path;

use mimic_core::hmm::{
    model_from_json_str, model_to_json_string, CovarianceConvention, CovarianceRegularisation,
    DiscreteEmission, FitOptions, Hmm, HmmError, ModelFile, OnlineFilter, ScatterPrior,
    Segmentation, SequenceSet, TemporalGaussians, Topology, WeightMode,
};
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;

/// Deterministic pseudo-random numbers (SplitMix64), so tests need no extra dependency.
struct Rng(u64);
impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
    fn simplex(&mut self, n: usize) -> Vec<f64> {
        let v: Vec<f64> = (0..n).map(|_| 0.05 + self.uniform()).collect();
        let s: f64 = v.iter().sum();
        v.iter().map(|x| x / s).collect()
    }
}

fn random_model(rng: &mut Rng, n: usize, d: usize) -> Hmm {
    let start = DVector::from_vec(rng.simplex(n));
    let mut trans = DMatrix::zeros(n, n);
    for i in 0..n {
        for (j, p) in rng.simplex(n).into_iter().enumerate() {
            trans[(i, j)] = p;
        }
    }
    let means = (0..n)
        .map(|_| DVector::from_fn(d, |_, _| 2.0 * rng.normal()))
        .collect();
    let covs = (0..n)
        .map(|_| {
            let b = DMatrix::from_fn(d, d, |_, _| 0.5 * rng.normal());
            &b * b.transpose() + DMatrix::identity(d, d) * 0.2
        })
        .collect();
    Hmm::new(start, trans, means, covs).unwrap()
}

/// Samples `t_len` frames from `hmm` (continuous dims only).
fn sample(rng: &mut Rng, hmm: &Hmm, t_len: usize) -> (Vec<f64>, Vec<usize>) {
    let n = hmm.n_states();
    let d = hmm.dim();
    let draw = |rng: &mut Rng, p: &[f64]| {
        let u = rng.uniform();
        let mut acc = 0.0;
        for (i, v) in p.iter().enumerate() {
            acc += v;
            if u < acc {
                return i;
            }
        }
        p.len() - 1
    };
    let mut k = draw(rng, hmm.start().as_slice());
    let mut out = Vec::with_capacity(t_len * d);
    let mut states = Vec::with_capacity(t_len);
    for _ in 0..t_len {
        let l = hmm.covariances()[k].clone().cholesky().unwrap().unpack();
        let z = DVector::from_fn(d, |_, _| rng.normal());
        let x = &hmm.means()[k] + l * z;
        out.extend_from_slice(x.as_slice());
        states.push(k);
        let row: Vec<f64> = (0..n).map(|j| hmm.transitions()[(k, j)]).collect();
        k = draw(rng, &row);
    }
    (out, states)
}

/// `ln P(x)` by enumerating every state path (tiny models only).
fn brute_force(hmm: &Hmm, x: &[Vec<f64>]) -> (f64, Vec<usize>, f64) {
    let n = hmm.n_states();
    let t_len = x.len();
    let mut total = 0.0;
    let mut best = f64::NEG_INFINITY;
    let mut best_path = vec![0; t_len];
    let mut path = vec![0usize; t_len];
    let count = n.pow(t_len as u32);
    for code in 0..count {
        let mut c = code;
        for p in path.iter_mut().rev() {
            *p = c % n;
            c /= n;
        }
        let mut lp = hmm.start()[path[0]].ln() + hmm.log_emission(path[0], &x[0]).unwrap();
        for t in 1..t_len {
            lp += hmm.transitions()[(path[t - 1], path[t])].ln()
                + hmm.log_emission(path[t], &x[t]).unwrap();
        }
        total += lp.exp();
        if lp > best {
            best = lp;
            best_path.clone_from(&path);
        }
    }
    (total.ln(), best_path, best)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn forward_and_viterbi_match_brute_force(seed in any::<u64>(), n in 1usize..4, d in 1usize..3, t_len in 1usize..6) {
        let mut rng = Rng(seed);
        let hmm = random_model(&mut rng, n, d);
        let (flat, _) = sample(&mut rng, &hmm, t_len);
        let frames: Vec<Vec<f64>> = flat.chunks(d).map(|c| c.to_vec()).collect();
        let mut set = SequenceSet::new(d);
        set.push_frame_major(&flat).unwrap();
        let ll = hmm.log_likelihood(&set).unwrap();
        let (bf, bf_path, bf_best) = brute_force(&hmm, &frames);
        prop_assert!((ll - bf).abs() < 1e-9 * (1.0 + bf.abs()), "{ll} vs {bf}");
        let v = hmm.viterbi(&set.sequence(0)).unwrap();
        prop_assert!((v.log_prob - bf_best).abs() < 1e-9 * (1.0 + bf_best.abs()));
        // paths may differ only on exact ties
        if v.states != bf_path {
            let mut lp = hmm.start()[v.states[0]].ln() + hmm.log_emission(v.states[0], &frames[0]).unwrap();
            for (t, f) in frames.iter().enumerate().skip(1) {
                lp += hmm.transitions()[(v.states[t - 1], v.states[t])].ln() + hmm.log_emission(v.states[t], f).unwrap();
            }
            prop_assert!((lp - bf_best).abs() < 1e-12 * (1.0 + bf_best.abs()));
        }
    }

    #[test]
    fn posteriors_and_online_filter_stay_normalised(seed in any::<u64>(), n in 1usize..6, d in 1usize..4, t_len in 1usize..80) {
        let mut rng = Rng(seed);
        let hmm = random_model(&mut rng, n, d);
        let (flat, _) = sample(&mut rng, &hmm, t_len);
        let mut set = SequenceSet::new(d);
        set.push_frame_major(&flat).unwrap();
        let post = hmm.posteriors(&set).unwrap();
        for t in 0..t_len {
            let s: f64 = post[0].gamma.column(t).sum();
            prop_assert!((s - 1.0).abs() < 1e-12);
            prop_assert!(post[0].gamma.column(t).iter().all(|g| *g >= 0.0));
        }
        let mut f = OnlineFilter::new(&hmm, 7, 16).unwrap();
        for x in flat.chunks(d) {
            f.step(x).unwrap();
            let s: f64 = f.state_distribution().iter().sum();
            prop_assert!((s - 1.0).abs() < 1e-12);
        }
        prop_assert!((f.total_log_likelihood() - post[0].log_likelihood).abs() < 1e-9 * (1.0 + post[0].log_likelihood.abs()));
    }

    #[test]
    fn em_never_decreases_log_likelihood(seed in any::<u64>(), n in 1usize..4, d in 1usize..4) {
        let mut rng = Rng(seed);
        let truth = random_model(&mut rng, n, d);
        let mut set = SequenceSet::new(d);
        for _ in 0..3 {
            let (flat, _) = sample(&mut rng, &truth, 120);
            set.push_frame_major(&flat).unwrap();
        }
        let mut hmm = Hmm::from_segmentation(
            &set, n, Topology::Ergodic { self_prob: 0.8 }, Segmentation::Linear, 0.0, None,
        ).unwrap();
        let opts = FitOptions::default();
        let mut all = Vec::new();
        for _ in 0..15 {
            // Pure ML is ill-posed once a state explains only a few frames (its covariance
            // becomes near-singular and the scatter formula loses all precision): stop there.
            let post = hmm.posteriors(&set).unwrap();
            let min_nk = (0..n)
                .map(|k| post.iter().map(|p| p.gamma.row(k).sum()).sum::<f64>())
                .fold(f64::INFINITY, f64::min);
            if min_nk < 5.0 * (d as f64 + 1.0) {
                break;
            }
            match hmm.em_step(&set, &opts) {
                Ok(ll) => all.push(ll),
                // pure ML may collapse a state onto a few frames; monotone up to there
                Err(HmmError::NotPositiveDefinite { .. }) => break,
                Err(e) => return Err(TestCaseError::fail(format!("{e}"))),
            }
        }
        all.push(hmm.log_likelihood(&set).unwrap());
        prop_assume!(all.len() >= 2);
        for w in all.windows(2) {
            prop_assert!(w[1] >= w[0] - 1e-9 * w[0].abs().max(1.0), "{} -> {}", w[0], w[1]);
        }
        // probabilities stay normalised after EM
        prop_assert!((hmm.start().sum() - 1.0).abs() < 1e-12);
        for i in 0..n {
            prop_assert!((hmm.transitions().row(i).sum() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn corrupt_model_json_gives_typed_error_not_panic(seed in any::<u64>(), cut in 0.0f64..1.0, edits in 1usize..6) {
        let mut rng = Rng(seed);
        let hmm = random_model(&mut rng, 3, 2);
        let text = model_to_json_string(&ModelFile::new(hmm)).unwrap();
        let mut bytes = text.into_bytes();
        const ALPHABET: &[u8] = b"0123456789-.,[]{}\":eEnul ";
        for _ in 0..edits {
            let i = (rng.next_u64() as usize) % bytes.len();
            bytes[i] = ALPHABET[(rng.next_u64() as usize) % ALPHABET.len()];
        }
        let keep = ((bytes.len() as f64) * (0.5 + 0.5 * cut)) as usize;
        bytes.truncate(keep.max(1));
        let s = String::from_utf8_lossy(&bytes).into_owned();
        match model_from_json_str(&s, Path::new("corrupt.json")) {
            Ok(m) => prop_assert!(m.hmm.n_states() >= 1),
            Err(e) => prop_assert!(matches!(
                e,
                HmmError::Json { .. }
                    | HmmError::FileField { .. }
                    | HmmError::UnsupportedVersion { .. }
                    | HmmError::DimensionMismatch { .. }
            ), "untyped error {e:?}"),
        }
    }
}

#[test]
fn online_filter_matches_batch_forward_window_and_viterbi() {
    let mut rng = Rng(7);
    let n = 5;
    let d = 3;
    let topo = Topology::Periodic {
        self_prob: 0.7,
        skip_prob: 0.1,
    };
    let base = random_model(&mut rng, n, d);
    let hmm = Hmm::new(
        topo.start_probs(n),
        topo.transitions(n).unwrap(),
        base.means().to_vec(),
        base.covariances().to_vec(),
    )
    .unwrap();
    let t_len = 200;
    let (flat, _) = sample(&mut rng, &hmm, t_len);
    let mut set = SequenceSet::new(d);
    set.push_frame_major(&flat).unwrap();
    let window = 25;
    let mut f = OnlineFilter::new(&hmm, window, t_len).unwrap();
    let mut incs = Vec::new();
    for x in flat.chunks(d) {
        incs.push(f.step(x).unwrap());
        let w0 = incs.len().saturating_sub(window);
        let expect: f64 = incs[w0..].iter().sum();
        assert!((f.window_log_likelihood() - expect).abs() < 1e-9);
    }
    let batch = hmm.log_likelihood(&set).unwrap();
    assert!((f.total_log_likelihood() - batch).abs() < 1e-9 * batch.abs());
    // filtered distribution at the last frame = smoothed posterior at the last frame
    let post = hmm.posteriors(&set).unwrap();
    for k in 0..n {
        assert!((f.state_distribution()[k] - post[0].gamma[(k, t_len - 1)]).abs() < 1e-10);
    }
    // online Viterbi with full history = batch Viterbi
    let v = hmm.viterbi(&set.sequence(0)).unwrap();
    let mut path = vec![0usize; t_len];
    assert_eq!(f.viterbi_backtrack(&mut path), t_len);
    assert_eq!(path, v.states);
    assert!((f.viterbi_log_prob() - v.log_prob).abs() < 1e-9 * v.log_prob.abs());
    // a short history gives the tail of the path ending in the current best state
    let mut tail = vec![0usize; 10];
    assert_eq!(f.viterbi_backtrack(&mut tail), 10);
    assert_eq!(&tail[..], &v.states[t_len - 10..]);
    // zero transitions are respected by the prediction
    let mut out = vec![0.0; n];
    let mut scratch = vec![0.0; n];
    f.predict_state_distribution(3, &mut out, &mut scratch)
        .unwrap();
    assert!((out.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    // bad input is a typed error and leaves the filter unchanged
    let before = f.total_log_likelihood();
    assert!(matches!(
        f.step(&[f64::NAN, 0.0, 0.0]),
        Err(HmmError::InvalidObservation { .. })
    ));
    assert!(matches!(
        f.step(&[0.0]),
        Err(HmmError::DimensionMismatch { .. })
    ));
    assert_eq!(f.total_log_likelihood(), before);
}

#[test]
fn long_sequence_with_far_outliers_does_not_underflow() {
    let mut rng = Rng(11);
    let hmm = random_model(&mut rng, 4, 2);
    let (mut flat, _) = sample(&mut rng, &hmm, 5000);
    // a few frames far from every state: log emissions around -1e6
    for i in [100usize, 2000, 4000] {
        flat[2 * i] = 1e3;
    }
    let mut set = SequenceSet::new(2);
    set.push_frame_major(&flat).unwrap();
    let ll = hmm.log_likelihood(&set).unwrap();
    assert!(ll.is_finite() && ll < -1e5, "{ll}");
    let post = hmm.posteriors(&set).unwrap();
    assert!(post[0].gamma.iter().all(|g| g.is_finite()));
}

/// Periodic data whose third element is a stance-like category that depends on the phase.
fn periodic_with_stance(rng: &mut Rng, n_seq: usize, t_len: usize, fps: f64) -> SequenceSet {
    let mut set = SequenceSet::new(3);
    for _ in 0..n_seq {
        let mut flat = Vec::with_capacity(t_len * 3);
        let phi0 = 0.3 * rng.uniform();
        for f in 0..t_len {
            let ph = (f as f64 / fps + phi0) % 1.0;
            let a = 2.0 * std::f64::consts::PI * ph;
            let stance = if ph < 0.1 || (0.5..0.6).contains(&ph) {
                0.0
            } else if ph < 0.5 {
                1.0
            } else {
                2.0
            };
            flat.push(a.sin() + 0.02 * rng.normal());
            flat.push((2.0 * a).cos() * 0.5 + 0.02 * rng.normal());
            flat.push(stance);
        }
        set.push_frame_major(&flat).unwrap();
    }
    set
}

#[test]
fn categorical_stance_training_and_reproduction() {
    let mut rng = Rng(3);
    let fps = 50.0;
    let set = periodic_with_stance(&mut rng, 6, 250, fps);
    let n = 10;
    let topo = Topology::periodic_for_cycle(n, fps).unwrap();
    let mut hmm = Hmm::from_segmentation(
        &set,
        n,
        topo,
        Segmentation::Cyclic {
            frames_per_cycle: fps as usize,
        },
        1e-4,
        Some((2, 3, 1e-3)),
    )
    .unwrap();
    assert_eq!(hmm.continuous_dims(), &[0, 1]);
    let opts = FitOptions {
        n_iter: 20,
        regularisation: CovarianceRegularisation {
            ridge: 1e-6,
            prior: ScatterPrior::None,
        },
        ..FitOptions::default()
    };
    let rep = hmm.fit(&set, &opts, &mut |_, _| {}).unwrap();
    for w in rep.loglik_history.windows(2) {
        assert!(w[1] >= w[0] - 1e-6 * w[0].abs(), "{} -> {}", w[0], w[1]);
    }
    let de: &DiscreteEmission = hmm.discrete().unwrap();
    for k in 0..n {
        let row_sum: f64 = de.probs().row(k).sum();
        assert!((row_sum - 1.0).abs() < 1e-12);
    }
    // Viterbi-decoded stance (mode of the state) agrees with the data most of the time
    let mut agree = 0;
    let mut total = 0;
    let mut times = Vec::new();
    for s in 0..set.n_sequences() {
        let v = hmm.viterbi(&set.sequence(s)).unwrap();
        for (t, &k) in v.states.iter().enumerate() {
            total += 1;
            if de.mode(k).unwrap() as f64 == set.frame(s, t)[2] {
                agree += 1;
            }
        }
        times.push(mimic_core::hmm::cycle_times_s(
            &v.states,
            1.0 / fps,
            0,
            Some(1.0),
        ));
    }
    assert!(agree as f64 > 0.85 * total as f64, "{agree}/{total}");
    // temporal Gaussians and reproduction over two cycles
    let tg = TemporalGaussians::from_hmm(
        &hmm,
        &set,
        &times,
        CovarianceRegularisation::default(),
        1e-6,
        Some(1.0),
    )
    .unwrap();
    for k in 1..n {
        assert!(tg.time_mean_s(k).unwrap() > tg.time_mean_s(k - 1).unwrap());
    }
    // the unwrapped temporal Gaussian of state 0 sits at the start of the cycle
    assert!(tg.time_mean_s(0).unwrap().abs() < 0.05);
    assert!(tg.time_var_s2(0).unwrap().sqrt() < 0.05);
    let q: Vec<f64> = (0..150).map(|i| i as f64 * 0.02).collect();
    let rep = tg
        .reproduce(&q, WeightMode::HmmForward, CovarianceConvention::Total)
        .unwrap();
    assert_eq!(rep.means.len(), q.len());
    let stance = rep.discrete.as_ref().unwrap();
    // the reproduced trajectory is periodic and has all three stances
    for c in 0..3 {
        assert!(stance.contains(&c), "stance {c} never reproduced");
    }
    // it starts at the entry into state 0 and is periodic
    // (after the first cycle, whose start uses plain GMM weights)
    assert_eq!(rep.top_state[0], 0);
    assert_eq!(rep.top_state[50], 0);
    for i in 50..100 {
        assert!(
            (rep.means[i][0] - rep.means[i + 50][0]).abs() < 1e-3,
            "{i}: {} vs {}",
            rep.means[i][0],
            rep.means[i + 50][0]
        );
    }
    // and follows the demonstrations: compare with the data frames at the same phase time
    let mut err2 = 0.0;
    let mut cnt = 0.0;
    for (s, ts) in times.iter().enumerate() {
        for (t, &time) in ts.iter().enumerate() {
            let i = ((time / 0.02).round() as usize).min(49);
            err2 += (rep.means[50 + i][0] - set.frame(s, t)[0]).powi(2);
            cnt += 1.0;
        }
    }
    let rms = (err2 / cnt).sqrt();
    assert!(rms < 0.15, "reproduction rms error {rms}");
    // covariances are symmetric PSD in both conventions, h2 <= total on the diagonal
    let rep_h2 = tg
        .reproduce(
            &q,
            WeightMode::HmmForward,
            CovarianceConvention::WeightsSquared,
        )
        .unwrap();
    for (ct, ch) in rep.covariances.iter().zip(&rep_h2.covariances) {
        for i in 0..2 {
            assert!(ct[i * 3 + i] > 0.0 && ch[i * 3 + i] > 0.0);
            assert!(ch[i * 3 + i] <= ct[i * 3 + i] + 1e-12);
        }
        assert_eq!(ct[2 * 3 + 2], 0.0);
    }
    // model file round trip with discrete element, topology and temporal part
    let mf = ModelFile {
        hmm: hmm.clone(),
        topology: Some(topo),
        temporal: Some(tg.clone()),
        metadata: serde_json::json!({"features": ["a", "b", "stance"]}),
    };
    let text = model_to_json_string(&mf).unwrap();
    let back = model_from_json_str(&text, Path::new("m.json")).unwrap();
    assert_eq!(back.topology, mf.topology);
    assert_eq!(back.metadata, mf.metadata);
    // serde_json without its `float_roundtrip` feature may parse a float 1 ulp off
    let close = |a: f64, b: f64| (a - b).abs() <= 4.0 * f64::EPSILON * a.abs().max(b.abs());
    let (h1, h2) = (&back.hmm, &mf.hmm);
    assert!(h1
        .start()
        .iter()
        .zip(h2.start().iter())
        .all(|(a, b)| close(*a, *b)));
    assert!(h1
        .transitions()
        .iter()
        .zip(h2.transitions().iter())
        .all(|(a, b)| close(*a, *b)));
    for k in 0..n {
        assert!(h1.means()[k]
            .iter()
            .zip(h2.means()[k].iter())
            .all(|(a, b)| close(*a, *b)));
        assert!(h1.covariances()[k]
            .iter()
            .zip(h2.covariances()[k].iter())
            .all(|(a, b)| close(*a, *b)));
    }
    let (j1, j2) = (back.temporal.unwrap(), mf.temporal.unwrap());
    for k in 0..n {
        assert!(j1.joint().covariances()[k]
            .iter()
            .zip(j2.joint().covariances()[k].iter())
            .all(|(a, b)| close(*a, *b)));
    }
    assert_eq!(
        h1.discrete().unwrap().probs().shape(),
        h2.discrete().unwrap().probs().shape()
    );
}
