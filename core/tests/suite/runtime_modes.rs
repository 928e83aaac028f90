//! The three switches on CMU clips: predict against the mock LoLA server (recognition and
//! predicted stance changes against the observed ones), reproduce on the mock LoLA robot (the
//! walking primitive played on the robot clock past the clip's end), and live mode switches through parameter
//! snapshots; every session replays bit for bit.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use std::path::PathBuf;
use std::time::Duration;

use mimic_core::mocap::stance::Stance;
use mimic_core::primitives::PrimitiveModel;
use mimic_core::robot::safety::SafetyMode;
use mimic_core::runtime::pipeline::safety_config_for;
use mimic_core::runtime::{params_channel, Mode, RuntimeParams, TickOutput};
use mimic_core::session::record::read_records;
use mimic_core::session::replay::replay;
use mimic_core::session::{run, RunConfig};

fn asset(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../")).join(rel)
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mimic-modes-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn limits() -> mimic_core::robot::safety::JointLimits {
    let model = mimic_core::kinematics::RobotModel::nao_v50().unwrap();
    safety_config_for(&model, &RuntimeParams::default())
        .unwrap()
        .limits
}

#[test]
fn predict_mode_on_mock_lola_recognises_walking_and_predicts_stance_changes() {
    let dir = tmp("predict");
    let session = dir.join("predict");
    let models = vec![
        asset("assets/models/walking.json"),
        asset("assets/models/standing.json"),
        asset("assets/models/squatting.json"),
    ];
    let config = RunConfig {
        source: asset("assets/mocap/cmu/subject07/07_05.bvh")
            .display()
            .to_string(),
        backend: mimic_core::runtime::Backend::MockLola,
        mode: Mode::Predict,
        record: Some(session.clone()),
        models,
        ..RunConfig::default()
    };
    let summary = run(&config, None, None).unwrap();
    assert!(summary.report.source_finished);
    let read = read_records(&session).unwrap();
    let ticks: Vec<_> = read.ticks().collect();
    assert_eq!(ticks.len() as u64, summary.report.ticks);
    let limits = limits();
    assert!(ticks
        .iter()
        .all(|(_, o)| o.mode == Mode::Predict && limits.contains(&o.command.position_rad)));
    // The balance stage runs in predict mode at LoLA's 12 ms cycle, on the live reference
    // while the predictions hold.
    assert!(
        summary.balance_share > 0.9,
        "balance share {}",
        summary.balance_share
    );
    let dts: Vec<f64> = ticks
        .windows(2)
        .map(|w| w[1].0.robot.time_s - w[0].0.robot.time_s)
        .collect();
    let mean_dt = dts.iter().sum::<f64>() / dts.len() as f64;
    assert!((mean_dt - 0.012).abs() < 0.002, "mean cycle {mean_dt} s");
    let live = ticks
        .iter()
        .filter(|(_, o)| o.balance.active && !o.balance.delayed_reference)
        .count();
    assert!(
        live * 2 > ticks.len(),
        "live reference on {live} of {} ticks",
        ticks.len()
    );

    // Recognition: walking (index 0) once the 0.5 s window has filled.
    let late: Vec<_> = ticks
        .iter()
        .filter(|(i, _)| i.mocap.t_s > 1.0)
        .map(|(_, o)| o)
        .collect();
    let walking = late
        .iter()
        .filter(|o| o.primitive.valid && o.primitive.primitive == 0)
        .count();
    assert!(
        walking * 10 >= late.len() * 9,
        "walking recognised on {walking} of {} ticks",
        late.len()
    );

    // Observed DS -> single-support changes (mocap clock) after the window, and what was
    // predicted for them 0.3-0.6 s before.
    // Only alternating steps are checked: the walking primitive predicts left and right in
    // turn, and a repeated support foot (a stop or a stance-estimation artefact at the clip's
    // end) is not a step it can predict.
    let mut checked = 0;
    let mut last_single: Option<Stance> = None;
    for w in ticks.windows(2) {
        let (prev, (inp, out)) = (&w[0].1, &w[1]);
        if !(prev.stance == Stance::DS && out.stance != Stance::DS) {
            continue;
        }
        let alternating = last_single != Some(out.stance);
        last_single = Some(out.stance);
        if !(alternating && inp.mocap.t_s > 1.7) {
            continue;
        }
        let t_change = inp.mocap.t_s;
        let Some((_, before)) = ticks
            .iter()
            .rfind(|(i, o)| o.primitive.valid && (0.3..=0.6).contains(&(t_change - i.mocap.t_s)))
        else {
            continue;
        };
        let predicted = before
            .primitive
            .changes()
            .iter()
            .filter(|c| c.from == Stance::DS && c.to == out.stance)
            .map(|c| c.t_s - t_change)
            .min_by(|a, b| a.abs().total_cmp(&b.abs()))
            .unwrap_or(f64::INFINITY);
        assert!(
            predicted.abs() < 0.25,
            "DS -> {} at {t_change:.3} s predicted {predicted:+.3} s off (at {:.3} s: {:?})",
            out.stance.name(),
            before.time_s,
            before.primitive.changes()
        );
        checked += 1;
    }
    assert!(checked >= 2, "only {checked} stance changes checked");

    let rep = replay(&session, true).unwrap();
    assert!(rep.is_exact(), "{rep:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn reproduce_mode_plays_the_walking_primitive_past_the_clip() {
    let dir = tmp("reproduce");
    let session = dir.join("reproduce");
    let model_path = asset("assets/models/walking.json");
    let walking = PrimitiveModel::load(&model_path).unwrap();
    let period = walking.period_s();
    let config = RunConfig {
        source: asset("assets/mocap/cmu/subject07/07_01.bvh")
            .display()
            .to_string(),
        backend: mimic_core::runtime::Backend::MockLola,
        mode: Mode::Reproduce,
        record: Some(session.clone()),
        duration_s: Some(3.0 * period + 1.0),
        models: vec![model_path],
        ..RunConfig::default()
    };
    let summary = run(&config, None, None).unwrap();
    let read = read_records(&session).unwrap();
    let ticks: Vec<_> = read.ticks().collect();
    assert_eq!(ticks.len() as u64, summary.report.ticks);
    // The clip (2.6 s) ends before the run: the reproduction goes on without mocap.
    let clip_end = ticks
        .iter()
        .filter(|(i, _)| i.mocap_new)
        .map(|(_, o)| o.time_s)
        .fold(0.0, f64::max);
    let last = &ticks.last().unwrap().1;
    assert!(last.time_s > clip_end + 0.5);
    assert!(
        last.input_fresh && last.safety.mode == SafetyMode::Tracking,
        "last tick at {:.2} s: fresh {} safety {:?}",
        last.time_s,
        last.input_fresh,
        last.safety
    );

    let played: Vec<_> = ticks.iter().filter(|(_, o)| o.primitive.valid).collect();
    assert!(
        played.len() + 2 >= ticks.len(),
        "reproduction did not start"
    );
    // Phase advances with the robot clock at the learned cadence.
    for w in played.windows(2) {
        let (a, b) = (&w[0].1, &w[1].1);
        let dphase = (b.primitive.phase_s - a.primitive.phase_s).rem_euclid(period);
        assert!(
            (dphase - (b.time_s - a.time_s)).abs() < 1e-9,
            "phase step {dphase} over {} s",
            b.time_s - a.time_s
        );
    }
    // The reproduced stance follows the learned timeline, in order.
    let events = &walking.meta().stance_events;
    let mut seen = Vec::new();
    for w in played.windows(2) {
        let (a, b) = (&w[0].1.primitive, &w[1].1.primitive);
        if a.stance != b.stance {
            seen.push((a.stance, b.stance));
        }
    }
    assert!(
        seen.len() >= 2 * events.len(),
        "{} changes in 3 cycles",
        seen.len()
    );
    let first = events
        .iter()
        .position(|e| (e.from, e.to) == seen[0])
        .expect("first reproduced change is on the timeline");
    for (k, change) in seen.iter().enumerate() {
        let e = &events[(first + k) % events.len()];
        assert_eq!(*change, (e.from, e.to), "change {k}");
    }
    // The primitive drives the legs: targets one period apart agree much better than half a
    // period apart (left knee pitch, LoLA index 9).
    let knee = |o: &TickOutput| o.target_rad[9];
    let at = |t: f64| {
        played
            .iter()
            .min_by(|a, b| (a.1.time_s - t).abs().total_cmp(&(b.1.time_s - t).abs()))
            .map(|(_, o)| knee(o))
            .unwrap()
    };
    let t0 = played.first().unwrap().1.time_s + 0.2;
    let (mut same, mut half) = (0.0, 0.0);
    for k in 0..40 {
        let t = t0 + k as f64 * period / 40.0;
        same += (at(t) - at(t + period)).abs();
        half += (at(t) - at(t + 0.5 * period)).abs();
    }
    assert!(half > 0.2, "knee hardly moves: {half}");
    assert!(
        same < 0.5 * half,
        "not periodic: one period {same}, half {half}"
    );
    let limits = limits();
    assert!(ticks
        .iter()
        .all(|(_, o)| limits.contains(&o.command.position_rad)));

    let rep = replay(&session, true).unwrap();
    assert!(rep.is_exact(), "{rep:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn modes_switch_live_through_parameter_snapshots() {
    let dir = tmp("switch");
    let session = dir.join("switch");
    let (tx, rx) = params_channel();
    let sender = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(1200));
        let predict = RuntimeParams {
            mode: Some(Mode::Predict),
            ..RuntimeParams::for_backend(&mimic_core::runtime::Backend::MockLola).unwrap()
        };
        assert!(tx.send(predict).unwrap());
        std::thread::sleep(Duration::from_millis(1500));
        let reproduce = RuntimeParams {
            mode: Some(Mode::Reproduce),
            ..RuntimeParams::for_backend(&mimic_core::runtime::Backend::MockLola).unwrap()
        };
        assert!(tx.send(reproduce).unwrap());
    });
    let config = RunConfig {
        source: asset("assets/mocap/cmu/subject07/07_05.bvh")
            .display()
            .to_string(),
        backend: mimic_core::runtime::Backend::MockLola,
        mode: Mode::Direct,
        record: Some(session.clone()),
        models: vec![asset("assets/models/walking.json")],
        ..RunConfig::default()
    };
    let summary = run(&config, None, Some(&rx)).unwrap();
    sender.join().unwrap();
    assert_eq!(summary.report.params_changes, 2);
    let read = read_records(&session).unwrap();
    let ticks: Vec<_> = read.ticks().collect();
    let modes: Vec<Mode> = ticks.iter().map(|(_, o)| o.mode).collect();
    let first_predict = modes.iter().position(|m| *m == Mode::Predict).unwrap();
    let first_reproduce = modes.iter().position(|m| *m == Mode::Reproduce).unwrap();
    assert!(first_predict > 50 && first_reproduce > first_predict + 50);
    assert!(modes[..first_predict].iter().all(|m| *m == Mode::Direct));
    assert!(modes[first_predict..first_reproduce]
        .iter()
        .all(|m| *m == Mode::Predict));
    assert!(modes[first_reproduce..]
        .iter()
        .all(|m| *m == Mode::Reproduce));
    // Direct reports no primitive; predict recognises (after its warm-up); reproduce plays.
    assert!(ticks[..first_predict]
        .iter()
        .all(|(_, o)| !o.primitive.valid));
    assert!(ticks[first_predict..first_reproduce]
        .iter()
        .any(|(_, o)| o.primitive.valid && o.primitive.change_count > 0));
    assert!(ticks[first_reproduce + 1..]
        .iter()
        .all(|(_, o)| o.primitive.valid && o.input_fresh));
    // The loop never stopped: one command per state throughout.
    assert_eq!(
        summary.report.link.commands_sent,
        summary.report.link.states_received
    );

    let rep = replay(&session, true).unwrap();
    assert!(rep.is_exact(), "{rep:?}");
    assert_eq!(rep.params_changes, 2);
    std::fs::remove_dir_all(&dir).unwrap();
}
