//! End-to-end on loopback: a CMU clip streamed with the MVN sender → `session::run` against
//! the mock LoLA server → commands at ≈ 83 Hz inside the limits, a session recorded, a live
//! parameter change taking effect on the next tick, and `replay --check` bit-exact.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failure should panic with its message

use crate::common::{free_udp_port, standing_mock, stream_later};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use mimic_core::mocap::load::load_clip;
use mimic_core::mocap::mvn_stream::SenderConfig;
use mimic_core::runtime::pipeline::safety_config_for;
use mimic_core::runtime::{params_channel, Mode, Pipeline, RuntimeParams};
use mimic_core::session::record::{read_records, Record};
use mimic_core::session::replay::replay;
use mimic_core::session::{run, RunConfig};

fn asset(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../")).join(rel)
}

#[test]
fn stream_to_mock_lola_records_and_replays_bit_exact() {
    let tmp = std::env::temp_dir().join(format!("mimic-e2e-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    let clip_path = asset("assets/mocap/cmu/subject07/07_05.bvh");
    let clip = load_clip(&clip_path).unwrap();

    // Mock LoLA server, starting in the stand pose.
    let params = RuntimeParams::default();
    let probe = Pipeline::nao_v50(params, Mode::Direct).unwrap();
    let stand = *probe.stand_pose_rad();
    let limits = safety_config_for(&RobotModelHolder::nao(), &params)
        .unwrap()
        .limits;
    let sock = tmp.join("lola.sock");
    let server = standing_mock(&sock, stand);

    // A free UDP port for the MVN stream.
    let port = free_udp_port();
    let stop = Arc::new(AtomicBool::new(false));
    let sender = stream_later(port, clip, SenderConfig::default(), Arc::clone(&stop));

    // Live parameter change after 2 s: imitation gain 0 (stand still).
    let (params_tx, params_rx) = params_channel();
    let changer = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(2000));
        let p = RuntimeParams {
            imitation_gain: 0.0,
            ..RuntimeParams::for_backend(&mimic_core::runtime::Backend::Lola(None)).unwrap()
        };
        assert!(params_tx.send(p).unwrap());
    });

    let session = tmp.join("sessions").join("e2e");
    let config = RunConfig {
        source: format!("mvn://127.0.0.1:{port}"),
        backend: mimic_core::runtime::Backend::Lola(Some(sock.clone())),
        mode: Mode::Direct,
        record: Some(session.clone()),
        duration_s: Some(3.5),
        params_files: Vec::new(),
        ..RunConfig::default()
    };
    let summary = run(&config, None, Some(&params_rx)).unwrap();
    changer.join().unwrap();
    let send_report = sender.join().unwrap();
    let mock = server.stop();
    let report = &summary.report;
    eprintln!("run report: {report:#?}");
    eprintln!("sender: {send_report:?}");

    // Commands at ≈ 83 Hz, one per state.
    assert!(report.ticks >= 250, "ticks {}", report.ticks);
    let cmds = &mock.commands;
    assert!(cmds.len() as u64 >= report.ticks, "{} commands", cmds.len());
    let span = cmds.last().unwrap().arrival_s - cmds.first().unwrap().arrival_s;
    let rate = (cmds.len() - 1) as f64 / span;
    assert!((75.0..=92.0).contains(&rate), "command rate {rate} Hz");

    // Inside the position limits (commands travel as float32) and the velocity limits.
    for c in cmds {
        for j in 0..25 {
            let q = c.command.position_rad[j];
            assert!(
                q >= limits.min_position_rad[j] - 1e-6 && q <= limits.max_position_rad[j] + 1e-6,
                "joint {j} = {q}"
            );
        }
    }
    for w in cmds.windows(2) {
        for j in 0..25 {
            let dq = (w[1].command.position_rad[j] - w[0].command.position_rad[j]).abs();
            assert!(
                dq <= limits.max_velocity_radps[j] * 0.05 + 1e-5,
                "joint {j} jumps {dq}"
            );
        }
    }

    // The session: every tick recorded, two parameter snapshots.
    let read = read_records(&session).unwrap();
    assert_eq!(read.skipped_tail_bytes, 0);
    let ticks: Vec<_> = read.ticks().collect();
    assert_eq!(ticks.len() as u64, report.ticks);
    let changes: Vec<u64> = read
        .records
        .iter()
        .filter_map(|r| match r {
            Record::Params { tick, .. } => Some(*tick),
            _ => None,
        })
        .collect();
    assert_eq!(changes.len(), 2, "{changes:?}");
    let k = changes[1];
    assert!(k > 0);
    // Tracking happened before the change ...
    let fresh = ticks.iter().filter(|(_, o)| o.input_fresh).count();
    assert!(
        fresh * 3 > ticks.len(),
        "only {fresh} of {} ticks fresh",
        ticks.len()
    );
    let moved_before = ticks[..k as usize]
        .iter()
        .any(|(_, o)| o.input_fresh && o.target_rad != stand);
    assert!(
        moved_before,
        "the controller never left the stand pose before the change"
    );
    // ... and from tick k on, the mapped joints (head, arms, hands) are the stand pose
    // exactly; the legs are the balance stage's, which keeps the robot standing.
    let mapped = (0..7).chain(18..25);
    for (i, o) in &ticks[k as usize..] {
        for j in mapped.clone() {
            assert_eq!(
                o.target_rad[j], stand[j],
                "joint {j}, tick {} after the change at {k}",
                i.tick
            );
        }
        assert!(
            o.balance.active,
            "tick {}: balance stage not active",
            i.tick
        );
    }
    let first_after = ticks[k as usize].0.tick;
    assert_eq!(first_after, k);

    // Replay reproduces every command bit for bit.
    let rep = replay(&session, true).unwrap();
    eprintln!("replay: {rep:?}");
    assert!(rep.is_exact(), "{rep:?}");
    assert_eq!(rep.ticks, report.ticks);
    assert_eq!(rep.params_changes, 1);

    // A second recording into the same folder is refused.
    let again = run(&config, None, None);
    assert!(again.is_err());
    std::fs::remove_dir_all(&tmp).unwrap();
}

struct RobotModelHolder;
impl RobotModelHolder {
    fn nao() -> mimic_core::kinematics::RobotModel {
        mimic_core::kinematics::RobotModel::nao_v50().unwrap()
    }
}

/// `mimic run` pinned to the first sender: a second `mimic stream` from another loopback
/// address does not drive the robot, and the JSON report counts its datagrams.
#[test]
fn a_second_sender_is_dropped_and_counted_in_the_run_report() {
    use std::process::{Command, Stdio};
    let port = free_udp_port();
    let clip = asset("assets/mocap/cmu/subject07/07_05.bvh");
    let run = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["run", "--source", &format!("mvn://127.0.0.1:{port}")])
        .args(["--robot", "mock", "--mode", "direct", "--duration-s", "3"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let stream_from = |from: &str| {
        Command::new(env!("CARGO_BIN_EXE_mimic"))
            .arg("stream")
            .arg(&clip)
            .args(["--to", &format!("127.0.0.1:{port}"), "--from", from])
            .stdout(Stdio::null())
            .spawn()
            .unwrap()
    };
    std::thread::sleep(Duration::from_millis(700));
    let mut first = stream_from("127.0.0.2");
    std::thread::sleep(Duration::from_millis(500));
    let mut second = stream_from("127.0.0.3");
    let out = run.wait_with_output().unwrap();
    let _ = first.kill();
    let _ = second.kill();
    let _ = (first.wait(), second.wait());
    assert!(out.status.success(), "mimic run failed");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let stream = &report["stream"];
    let sender = &stream["sender"];
    assert!(
        sender["peer"].as_str().unwrap().starts_with("127.0.0.2:"),
        "{stream}"
    );
    let dropped = sender["dropped_foreign"].as_u64().unwrap();
    // Two seconds of a 120 Hz clip from the second sender, one datagram per sample.
    assert!(dropped > 100, "{stream}");
    assert!(
        sender["last_foreign"]
            .as_str()
            .unwrap()
            .starts_with("127.0.0.3:"),
        "{stream}"
    );
    // The first sender's samples drove the run.
    assert!(
        stream["samples_complete"].as_u64().unwrap() > 100,
        "{stream}"
    );
    assert_eq!(stream["late"].as_u64().unwrap(), 0, "{stream}");
}

/// `mimic run` from a live MVN stream (CMU 07_05 at 240 Hz, looped) onto the simulated NAO
/// for 20 s in `mode`; the stream starts 1.5 s after the loop (the robot waits standing).
/// Returns the run's JSON summary, after the checks every mode must pass: no fall, the torso
/// within 0.2 rad, about 25 human steps of which at least 80 % are followed by a robot step,
/// the balance stage on the ticks with the stream's frames.
fn live_run(mode: &str) -> serde_json::Value {
    use std::process::{Command, Stdio};
    let port = free_udp_port();
    let clip = asset("assets/mocap/cmu/subject07/07_05.bvh");
    let run = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .args(["run", "--source", &format!("mvn://127.0.0.1:{port}")])
        .args(["--robot", "sim", "--mode", mode, "--duration-s", "20"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    let mut stream = Command::new(env!("CARGO_BIN_EXE_mimic"))
        .arg("stream")
        .arg(&clip)
        .args([
            "--to",
            &format!("127.0.0.1:{port}"),
            "--rate",
            "240",
            "--loop",
        ])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let out = run.wait_with_output().unwrap();
    let _ = stream.kill();
    let _ = stream.wait();
    assert!(out.status.success(), "mimic run failed");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let sim = &report["simulated"];
    assert_eq!(sim["falls"].as_u64(), Some(0), "{mode}: {sim}");
    let tilt = sim["max_torso_tilt_rad"].as_f64().unwrap();
    assert!(tilt < 0.2, "{mode}: torso tilt {tilt} rad");
    let delay = &sim["delay_s"];
    let followed = delay["count"].as_u64().unwrap();
    let missed = delay["missed"].as_u64().unwrap();
    assert!(followed + missed >= 20, "{mode}: {delay}");
    assert!(followed * 10 >= (followed + missed) * 8, "{mode}: {delay}");
    let share = report["balance_share"].as_f64().unwrap();
    assert!(
        share > 0.85,
        "{mode}: balance stage in {share} of the ticks"
    );
    report
}

/// Direct mode (the paper's switch 3): the robot walks with the human a preview length
/// (1.2 s) behind. (Two defects made it fall: the safety layer held the robot limp until
/// the first frame came, and the stream's feet had the ankle as their heel, so every heel
/// strike landed late and the robot's double supports came too short to shift its weight.)
#[test]
fn a_live_stream_walks_the_simulated_nao_in_direct_mode() {
    let report = live_run("direct");
    let delay = &report["simulated"]["delay_s"];
    let mean_s = delay["mean"].as_f64().unwrap();
    assert!((1.1..1.5).contains(&mean_s), "{delay}");
}

/// Predict mode (switch 2, the default): the robot steps with the human, its lifts on the
/// HMM's predictions. (Three of nine such runs fell in their first seconds, after predict
/// mode took its predictions up again: `docs/tuning.md`,
/// "`PlannerParams::switch_lift_com_outside_m`".)
#[test]
fn a_live_stream_walks_the_simulated_nao_in_predict_mode() {
    let report = live_run("predict");
    assert_eq!(report["mode"], "predict", "{report}");
    let delay = &report["simulated"]["delay_s"];
    let mean_s = delay["mean"].as_f64().unwrap();
    assert!(mean_s <= 0.03, "{delay}");
}
