//! The demo never falls: the bundled demo session (CMU 07_01 in predict mode on the simulated
//! NAO) driven through the workbench's own control loop, playhead and input source for ten
//! minutes of robot time, as visitors and operators use it: the clip's loop points, 20
//! restarts at random playheads, a scrub, 5 live mode switches, playback speeds from 0.5× to
//! 2×, a switch to a live stream and back, and a reset (the simulated robot stood up again).
//! The robot must not fall, and it must really walk: most of the human's lifts are followed
//! by a robot step of the same foot.

#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    reason = "test code: a failed setup fails the test"
)]

use std::sync::Arc;

use mimic_core::runtime::Mode;
use mimic_workbench::control::{run_scripted, ScriptEvent};
use mimic_workbench::state::{repo_root, Source, WorkbenchState};

/// Robot time of the drive (s); `SOAK_S` shortens it when exploring.
fn duration_s() -> f64 {
    std::env::var("SOAK_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(600.0)
}

/// A small deterministic generator for the restart playheads.
fn lcg(state: &mut u64) -> f64 {
    *state = state
        .wrapping_mul(6_364_136_223_846_793_005)
        .wrapping_add(1_442_695_040_888_963_407);
    (*state >> 11) as f64 / (1u64 << 53) as f64
}

/// The visitors' and operators' actions; `jumps`: with the 20 restarts and the scrub.
fn script(
    duration_clip_s: f64,
    live: Arc<mimic_core::mocap::skeleton::HumanClip>,
    jumps: bool,
) -> Vec<(f64, ScriptEvent)> {
    let mut events = Vec::new();
    let mut seed = 7u64;
    if jumps {
        // 20 restarts at random playheads, every 27 s from 15 s on.
        for k in 0..20 {
            let t = 15.0 + 27.0 * f64::from(k);
            events.push((t, ScriptEvent::Seek(lcg(&mut seed) * duration_clip_s)));
        }
        // A scrub: the playhead dragged forward in small jumps.
        for k in 0..8 {
            events.push((
                50.0 + 0.15 * f64::from(k),
                ScriptEvent::Seek(0.4 * f64::from(k)),
            ));
        }
    }
    // 5 live mode switches (with the jumps: the scenario that is open).
    if jumps {
        for (t, m) in [
            (90.0, Mode::Direct),
            (140.0, Mode::Predict),
            (190.0, Mode::Direct),
            (250.0, Mode::Reproduce),
            (280.0, Mode::Predict),
        ] {
            events.push((t, ScriptEvent::Mode(m)));
        }
    }
    if jumps {
        // Playback speeds, a pause and play, a live stream and back, a reset.
        for (t, v) in [(320.0, 0.5), (350.0, 2.0), (380.0, 1.5), (410.0, 1.0)] {
            events.push((t, ScriptEvent::Speed(v)));
        }
        events.push((430.0, ScriptEvent::Playing(false)));
        events.push((436.0, ScriptEvent::Playing(true)));
        events.push((460.0, ScriptEvent::LiveInput(live)));
        events.push((500.0, ScriptEvent::ClipInput));
        events.push((540.0, ScriptEvent::Reset));
    }
    events.sort_by(|a, b| a.0.total_cmp(&b.0));
    events
}

/// Two and a half minutes of the demo as it plays, in predict mode: about 70 loop points
/// (every 2.1 s), each carried on at a matching gait phase. (Before the loops were carried on,
/// the robot fell at a loop point within 10-60 s.)
#[test]
fn the_demo_session_walks_through_its_loop_points() {
    drive(false);
}

/// The whole scenario: ten minutes with 20 restarts at random playheads, a scrub, 5 live
/// mode switches, speeds from 0.5x to 2x, a pause, a live stream and back and a reset. (The
/// robot walks about 4 m a minute: its last fall in this scenario, after five minutes, was
/// the simulated ground's edge, 20 m from the start.)
#[test]
fn the_demo_session_walks_ten_minutes_with_restarts_scrubbing_and_mode_switches() {
    drive(true);
}

fn drive(jumps: bool) {
    let duration_s = || {
        if jumps {
            duration_s()
        } else {
            duration_s().min(150.0)
        }
    };
    let mut state = WorkbenchState::open(Source::Session(repo_root().join("sessions/demo")));
    assert!(state.load_error.is_none(), "{:?}", state.load_error);
    state.wait_for_analysis();
    let params = state.params.applied;
    assert_eq!(
        params.mode,
        Some(Mode::Predict),
        "the demo runs predict mode"
    );
    assert!(!params.kinematic_only, "the demo runs balanced");
    let loaded = state.loaded.as_ref().unwrap();
    let plan = loaded.loop_plan;
    assert!(plan.phase_matched, "{plan:?}");
    let playback = loaded.playback();
    let clip = Arc::clone(&loaded.clip);
    // SOAK_EVENTS=0: no events (exploration), SOAK_MODE=direct|oracle: another start.
    // SOAK_LIVE=FILE,RATE[,f32|feet|mvn]: instead a live stream from the start, FILE played
    // on in its loop at RATE Hz as `mimic stream --loop` sends it (f32: positions rounded to
    // the stream's single precision; feet: the feet's sole points placed from the segments
    // as the MVN receiver places them; mvn: both, the poses through the wire's f32 items and
    // the times at its millisecond time code), as `scripts/soak` feeds `mimic run`
    // (exploration).
    let events = if let Ok(v) = std::env::var("SOAK_LIVE") {
        let mut it = v.split(',');
        let file = it.next().unwrap();
        let rate: f64 = it.next().unwrap().parse().unwrap();
        let wire = it.next().unwrap_or("");
        vec![(
            0.0,
            ScriptEvent::LiveInput(Arc::new(looped_stream(
                file,
                rate,
                wire,
                duration_s() + 5.0,
            ))),
        )]
    } else if std::env::var("SOAK_EVENTS").is_ok_and(|v| v == "0") {
        Vec::new()
    } else {
        script(clip.duration_s(), Arc::clone(&clip), jumps)
    };
    let mut params = params;
    match std::env::var("SOAK_MODE").as_deref() {
        Ok("direct") => params.mode = Some(Mode::Direct),
        Ok("oracle") => params.prediction = mimic_core::runtime::PredictionSource::Oracle,
        _ => {}
    }
    // SOAK_PARAMS=FILE: a runtime parameter layer over the session's (exploration).
    if let Ok(f) = std::env::var("SOAK_PARAMS") {
        let text = std::fs::read_to_string(&f).unwrap();
        params = params.with_layer(&text, std::path::Path::new(&f)).unwrap();
    }
    if let Some(g) = std::env::var("SOAK_GAIN").ok().and_then(|v| v.parse().ok()) {
        params.imitation_gain = g;
    }
    let r = run_scripted(
        clip,
        playback,
        params,
        state.database.clone(),
        &events,
        duration_s(),
    )
    .unwrap();
    // SOAK_TRACE=T0,T1: the ticks between these robot times, one line each (exploration).
    if let Some((t0, t1)) = std::env::var("SOAK_TRACE").ok().and_then(|v| {
        let (a, b) = v.split_once(',')?;
        Some((a.parse::<f64>().ok()?, b.parse::<f64>().ok()?))
    }) {
        for t in r
            .telemetry
            .iter()
            .filter(|t| t.time_s >= t0 && t.time_s <= t1)
        {
            let tilt = t.world_from_torso.map_or(0.0, |w| {
                let z = w.rotation * mimic_core::spatial::Vec3::z();
                z.z.clamp(-1.0, 1.0).acos()
            });
            let soles = t.soles_in_world.unwrap_or_default();
            println!(
                "t {:8.3} clip {:6.3} {:?} h {:?} sup {:?} fb {} un {} prim {} st {} ch {} \
                 safety {:?} tilt {:.3} contact {:?} soles z {:.3} {:.3} y {:.3} {:.3} zmp {:?} \
                 dl {} rst {:?} nl {:?} zd {:?} com {:?}",
                t.time_s,
                t.clip_t_s.unwrap_or(-1.0),
                t.mode,
                t.stance,
                t.support,
                t.prediction_fallback,
                t.prediction_unrecognised,
                t.primitive.primitive,
                t.primitive.state,
                t.primitive.change_count,
                t.safety.mode,
                tilt,
                t.sole_contact,
                soles[0][2],
                soles[1][2],
                soles[0][1],
                soles[1][1],
                t.zmp_in_world,
                t.balance.delayed_reference,
                t.balance.robot_stance,
                t.balance.next_lift,
                t.balance.zmp_desired_in_world,
                t.balance.com_measured_in_world
            );
        }
    }
    // SOAK_DUMP=FILE,T0,T1: every field an analysis needs, a tab-separated line per tick.
    if let Some((file, t0, t1)) = std::env::var("SOAK_DUMP").ok().and_then(|v| {
        let mut it = v.split(',');
        Some((
            it.next()?.to_owned(),
            it.next()?.parse::<f64>().ok()?,
            it.next()?.parse::<f64>().ok()?,
        ))
    }) {
        use std::fmt::Write as _;
        let mut out = String::new();
        for t in r
            .telemetry
            .iter()
            .filter(|t| t.time_s >= t0 && t.time_s <= t1)
        {
            let (roll, pitch, yaw) = t
                .world_from_torso
                .map_or((0.0, 0.0, 0.0), |w| w.rotation.euler_angles());
            let com = t.com_in_world.unwrap_or_default();
            let zmp = t.zmp_in_world.unwrap_or_default();
            let soles = t.soles_in_world.unwrap_or_default();
            let _ = write!(
                out,
                "{:.3}\t{:?}\t{:?}\t{:?}\t{}\t{}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{:.3}\t{:.3}",
                t.time_s, t.stance, t.support, t.sole_contact, t.primitive.state,
                t.prediction_fallback, roll, pitch, yaw, com[0], com[1], com[2], zmp[0], zmp[1],
                soles[0][0], soles[0][1], soles[0][2], soles[1][0], soles[1][1], soles[1][2],
                t.sole_yaw_rad[0], t.sole_yaw_rad[1]
            );
            let b = &t.balance;
            let _ = write!(
                out,
                "\t{:?}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{:.4}\t{}\t{:?}",
                b.robot_stance,
                b.zmp_desired_in_world[0],
                b.zmp_desired_in_world[1],
                b.com_desired_in_world[0],
                b.com_desired_in_world[1],
                b.com_desired_in_world[2],
                b.com_measured_in_world[0],
                b.com_measured_in_world[1],
                b.com_measured_in_world[2],
                b.errors,
                b.next_lift
            );
            for j in 0..t.command_rad.len() {
                let _ = write!(out, "\t{:.4}\t{:.4}", t.command_rad[j], t.measured_rad[j]);
            }
            out.push('\n');
        }
        std::fs::write(&file, out).unwrap();
    }
    let f = &r.figures;
    println!(
        "ticks {} (direct/predict/reproduce {:?}), falls {} (first at {:?} s), fallen ticks {}, \
         human lifts {} followed {}, true CoP margin min {:.4} m, max torso tilt {:.3} rad, \
         balance ticks {}",
        r.report.ticks,
        r.ticks_per_mode,
        f.falls,
        r.first_fall_s,
        r.fallen_ticks,
        r.human_lifts,
        r.followed_lifts,
        f.cop_margin_m.min,
        f.max_torso_tilt_rad,
        r.report.balance_ticks
    );
    assert!(r.report.run_time_s >= duration_s() - 0.02, "{:?}", r.report);
    assert_eq!(f.falls, 0, "the robot fell");
    assert_eq!(r.fallen_ticks, 0, "the safety layer latched a fall");
    // Every mode the script asks for ran, balanced.
    if jumps {
        assert!(
            r.ticks_per_mode.iter().all(|&n| n > 1000),
            "{:?}",
            r.ticks_per_mode
        );
    } else {
        assert_eq!(
            r.ticks_per_mode[1], r.report.ticks,
            "predict mode throughout"
        );
    }
    assert!(
        r.report.balance_ticks * 100 >= r.report.ticks * 99,
        "balance stage ran {} of {} ticks",
        r.report.balance_ticks,
        r.report.ticks
    );
    // It walks: minutes of a walk are hundreds of human lifts, most followed.
    assert!(r.human_lifts > 200, "{} human lifts", r.human_lifts);
    assert!(
        r.followed_lifts * 10 >= r.human_lifts * 8,
        "{} of {} human lifts followed by a robot step",
        r.followed_lifts,
        r.human_lifts
    );
    // Upright and on its soles: the torso never leans past 20 degrees, and the true centre
    // of pressure stays within 4 cm of the soles in contact (a landing foot rocks onto its
    // edge; the contact model's sole is the URDF's 0.16 x 0.09 m box).
    assert!(
        f.max_torso_tilt_rad < 0.35,
        "torso tilt {} rad",
        f.max_torso_tilt_rad
    );
    assert!(
        f.cop_margin_m.min > -0.04,
        "true CoP margin {} m",
        f.cop_margin_m.min
    );
}

/// `duration_s` of `file` looped as `mimic stream --loop` sends it at `rate_hz`.
fn looped_stream(
    file: &str,
    rate_hz: f64,
    wire: &str,
    duration_s: f64,
) -> mimic_core::mocap::skeleton::HumanClip {
    use mimic_core::mocap::mvn_stream::codec::{quaternion_item_from_pose, quaternion_item_pose};
    use mimic_core::mocap::skeleton::{FootPoints, LengthUnit, Side, SideSegments};
    let f32 = wire == "f32";
    use mimic_core::mocap::looping::LoopedPlayback;
    use mimic_core::mocap::stance::StanceParams;
    let clip = mimic_core::mocap::load::load_clip(std::path::Path::new(file))
        .unwrap()
        .resample(rate_hz);
    let mut playback = LoopedPlayback::of_clip(&clip, &StanceParams::default());
    let mut frame = clip.frames[0].clone();
    let n = (duration_s * rate_hz) as usize;
    let mut frames = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 / rate_hz;
        let _ = playback.frame(&clip, t, &mut frame);
        let mut f = frame.clone();
        f.t_s = t;
        if f32 {
            for p in f.segments.iter_mut().flatten() {
                for c in p.translation.vector.iter_mut() {
                    *c = f64::from(*c as f32);
                }
            }
        }
        if wire == "mvn" || wire == "feet" {
            if wire == "mvn" {
                f.t_s = (t * 1000.0).round() * 1e-3;
                for p in f.segments.iter_mut().flatten() {
                    *p = quaternion_item_pose(
                        &quaternion_item_from_pose(1, p, LengthUnit::Metres),
                        LengthUnit::Metres,
                    );
                }
            }
            for side in Side::BOTH {
                f.feet[side.index()] = match (f.pose(side.foot()), f.pose(side.toe())) {
                    (Some(h), Some(t)) => Some(FootPoints::from_mvn_segments(h, t)),
                    _ => None,
                };
            }
        }
        frames.push(f);
    }
    mimic_core::mocap::skeleton::HumanClip {
        frames,
        contacts: None,
        ..clip
    }
}
