//! Fault test on loopback: an MVN stream with 5 % loss, duplicates, reordering and a 2 s
//! outage → the runtime against the mock LoLA server holds for the dropout time, blends to
//! the real robot's safe crouch during the outage (within 1.2 s of robot time after the last
//! frame), recovers
//! after it, every command inside the velocity limits; the faulty session replays bit-exact.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use crate::common::{free_udp_port, standing_mock, stream_later};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use mimic_core::mocap::load::load_clip;
use mimic_core::mocap::mvn_stream::{FaultConfig, Outage, SenderConfig};
use mimic_core::robot::safety::SafetyMode;
use mimic_core::runtime::{Mode, Pipeline, RuntimeParams};
use mimic_core::session::record::read_records;
use mimic_core::session::replay::replay;
use mimic_core::session::{run, RunConfig};

#[test]
fn lossy_stream_with_outage_reaches_safe_stand_and_recovers() {
    let tmp = std::env::temp_dir().join(format!("mimic-faults-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    let clip = load_clip(&PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/mocap/cmu/subject07/07_05.bvh"
    )))
    .unwrap();
    let params = RuntimeParams::default();
    let stand = *Pipeline::nao_v50(params, Mode::Direct)
        .unwrap()
        .stand_pose_rad();
    let sock = tmp.join("lola.sock");
    let server = standing_mock(&sock, stand);
    let port = free_udp_port();
    let stop = Arc::new(AtomicBool::new(false));
    let config = SenderConfig {
        looping: true,
        faults: Some(FaultConfig {
            seed: 7,
            loss: 0.05,
            duplicate: 0.03,
            reorder: 0.03,
            outage: Some(Outage {
                start_s: 1.5,
                duration_s: 2.0,
            }),
        }),
        ..SenderConfig::default()
    };
    let sender = stream_later(port, clip, config, Arc::clone(&stop));
    let session = tmp.join("faulty");
    let config = RunConfig {
        source: format!("mvn://127.0.0.1:{port}"),
        backend: mimic_core::runtime::Backend::Lola(Some(sock.clone())),
        mode: Mode::Direct,
        record: Some(session.clone()),
        duration_s: Some(5.5),
        params_files: Vec::new(),
        ..RunConfig::default()
    };
    let summary = run(&config, None, None).unwrap();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let send_report = sender.join().unwrap();
    let _ = server.stop();
    eprintln!("sender faults: {:?}", send_report.faults);
    assert!(send_report.faults.outage_samples > 200);
    assert!(send_report.faults.datagrams_dropped > send_report.faults.outage_datagrams);

    let read = read_records(&session).unwrap();
    let ticks: Vec<_> = read.ticks().collect();
    assert_eq!(ticks.len() as u64, summary.report.ticks);
    // The outage: the longest run of ticks without a new frame.
    let (mut best, mut cur) = ((0, 0), (0, 0));
    for (i, (inp, _)) in ticks.iter().enumerate() {
        if inp.mocap_new {
            cur = (i + 1, i + 1);
        } else {
            cur.1 = i + 1;
            if cur.1 - cur.0 > best.1 - best.0 {
                best = cur;
            }
        }
    }
    let (gap_start, gap_end) = best;
    let gap_s = ticks[gap_end - 1].1.time_s - ticks[gap_start].1.time_s;
    assert!((1.8..2.4).contains(&gap_s), "outage seen as {gap_s} s");
    let t_gap = ticks[gap_start].1.time_s;
    let first_not_tracking = ticks[gap_start..gap_end]
        .iter()
        .find(|(_, o)| o.safety.mode != SafetyMode::Tracking)
        .unwrap();
    let first_blend = ticks[gap_start..gap_end]
        .iter()
        .find(|(_, o)| o.safety.mode == SafetyMode::BlendToStand)
        .unwrap();
    // Detected within the input timeout, blending after the 100 ms hold (+ a tick or two).
    let detect_s = first_not_tracking.1.time_s - t_gap;
    let blend_s = first_blend.1.time_s - first_not_tracking.1.time_s;
    assert!(
        detect_s <= params.input_timeout_s + 0.03,
        "detected after {detect_s} s"
    );
    assert!(
        (params.safety.dropout_hold_s - 0.013..=params.safety.dropout_hold_s + 0.03)
            .contains(&blend_s),
        "blend after {blend_s} s"
    );
    // The safe pose is reached inside the outage: exactly the LoLA layer's crouch (knees
    // bent 2 rad, not the 0.8 rad of the stand the robot started in).
    let lola =
        RuntimeParams::load_for_backend(&mimic_core::runtime::Backend::Lola(None), &[]).unwrap();
    let model = mimic_core::kinematics::RobotModel::nao_v50().unwrap();
    let crouch = mimic_core::runtime::pipeline::safety_config_for(&model, &lola)
        .unwrap()
        .dropout_pose_rad;
    let knee = mimic_core::robot::joint_index("LKneePitch").unwrap();
    assert!((crouch[knee] - 2.0).abs() < 1e-9, "{}", crouch[knee]);
    assert!((stand[knee] - 0.8).abs() < 1e-9, "{}", stand[knee]);
    let stood = ticks[gap_start..gap_end]
        .iter()
        .find(|(_, o)| o.safety.mode == SafetyMode::SafeStand)
        .unwrap();
    assert_eq!(stood.1.command.position_rad, crouch);
    // Robot time from the last frame received before the outage to the safe stand: the
    // input timeout, the hold and the blend, at most 1.2 s as designed.
    let last_frame_s = ticks[gap_start.saturating_sub(1)].1.time_s;
    let to_stand_s = stood.1.time_s - last_frame_s;
    let designed_s =
        params.input_timeout_s + params.safety.dropout_hold_s + params.safety.dropout_blend_s;
    assert!(designed_s <= 1.2 + 1e-9, "designed {designed_s} s");
    assert!(
        to_stand_s <= designed_s + 0.03,
        "safe stand {to_stand_s:.3} s after the last frame (designed {designed_s} s)"
    );
    // Every command of the run, through loss, duplicates, reordering and the outage, inside
    // the velocity limits over its cycle (12 ms at LoLA's rate; commands travel as float32).
    let limits = mimic_core::runtime::pipeline::safety_config_for(
        &mimic_core::kinematics::RobotModel::nao_v50().unwrap(),
        &params,
    )
    .unwrap()
    .limits;
    for w in ticks.windows(2) {
        let dt = w[1].0.robot.time_s - w[0].0.robot.time_s;
        for j in 0..25 {
            let dq = (w[1].1.command.position_rad[j] - w[0].1.command.position_rad[j]).abs();
            assert!(
                dq <= limits.max_velocity_radps[j] * dt.min(0.012 + 2e-3) + 1e-6,
                "tick {}: joint {j} moved {dq} rad in {dt} s",
                w[1].0.tick
            );
        }
    }
    // Recovery after the outage.
    let recovered = ticks[gap_end..]
        .iter()
        .any(|(_, o)| o.safety.mode == SafetyMode::Tracking && o.input_fresh);
    assert!(recovered, "no recovery after the outage");

    let rep = replay(&session, true).unwrap();
    assert!(rep.is_exact(), "{rep:?}");
    std::fs::remove_dir_all(&tmp).unwrap();
}
