//! Real-data tests of the motion input layer: every bundled CMU trial and the MVN BVH
//! export load, and walking clips give plausible stance sequences.

use mimic_core::mocap::load::load_clip;
use mimic_core::mocap::stance::{estimate_clip, Stance, StanceParams};
use mimic_core::mocap::Segment;
use mimic_tests::{cmu_trials, test_data};

#[test]
fn all_cmu_trials_load_in_metres_with_ground_at_zero() {
    for path in cmu_trials() {
        let clip = load_clip(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(clip.meta.skeleton, "cmu-daz");
        assert!((clip.rate_hz - 120.0).abs() < 0.01, "{}", path.display());
        assert!(clip.frames.len() > 250, "{}", path.display());
        assert!(
            clip.meta.dropped_calibration_frames >= 1,
            "{}",
            path.display()
        );
        // Pelvis at a human height over the whole clip.
        for f in &clip.frames {
            let z = f.position(Segment::Pelvis).unwrap().z;
            assert!((0.45..1.2).contains(&z), "{}: pelvis z {z}", path.display());
        }
        // The lower foot is on the ground: per-frame lowest foot point, 5th percentile
        // within 3 cm and median within 5 cm of z = 0 (rolling feet, derived heels).
        let mut lows: Vec<f64> = clip
            .frames
            .iter()
            .filter_map(|f| f.lowest_foot_height_m())
            .collect();
        lows.sort_by(f64::total_cmp);
        let p5 = lows[lows.len() / 20];
        let median = lows[lows.len() / 2];
        assert!(p5.abs() < 0.03, "{}: 5th percentile {p5}", path.display());
        // 07_12 (see README) lifts its feet far more than a walk: median not checked.
        if !path.ends_with("07_12.bvh") {
            assert!(median.abs() < 0.05, "{}: median {median}", path.display());
        }
        // The derived toe is flagged.
        assert!(clip.frames[0].derived & (1 << Segment::LeftToe.index()) != 0);
        // Leg segment lengths plausible for an adult (thigh 0.3–0.5 m).
        let lengths = clip.segment_lengths_m();
        let thigh = lengths[Segment::LeftUpperLeg.index()].unwrap();
        assert!((0.3..0.5).contains(&thigh), "thigh {thigh}");
    }
}

#[test]
fn cmu_07_12_offset_and_two_converter_frames_are_removed() {
    let clip = load_clip(&cmu_trials()[11]).unwrap();
    assert_eq!(clip.meta.dropped_calibration_frames, 2);
    assert!(
        clip.meta.ground_offset_m > 0.7,
        "{}",
        clip.meta.ground_offset_m
    );
    assert_eq!(clip.frames.len(), 262);
}

#[test]
fn cmu_walks_alternate_feet_with_double_support_between() {
    // 07_12 is excluded here: see README (the Daz conversion of that trial has the root
    // moving backwards by 0.2 m each stride and the ankles rising to 0.75 m).
    let mut total_direct = 0;
    let mut total_single = 0;
    for path in cmu_trials().iter().take(11) {
        let clip = load_clip(path).unwrap();
        let track = estimate_clip(&clip, &StanceParams::default());
        let steps = track.step_count();
        assert!(
            (4..=8).contains(&steps),
            "{}: {steps} steps",
            path.display()
        );
        let singles: Vec<Stance> = track
            .changes
            .iter()
            .map(|c| c.to)
            .filter(|s| *s != Stance::DS)
            .collect();
        // Single-support phases alternate feet.
        for w in singles.windows(2) {
            assert_ne!(w[0], w[1], "{}: {:?}", path.display(), track.changes);
        }
        // Mostly through double support: at most two direct LS↔RS per clip (the fastest
        // trials, 1.5–1.65 m/s, have double-support phases of a few frames).
        let direct = track
            .changes
            .windows(2)
            .filter(|w| w[0].to != Stance::DS && w[1].to != Stance::DS)
            .count();
        assert!(direct <= 2, "{}: {:?}", path.display(), track.changes);
        total_direct += direct;
        total_single += singles.len();
    }
    assert!(
        total_direct * 10 <= total_single,
        "{total_direct} direct changes of {total_single} single-support phases"
    );
}

#[test]
fn mvn_bvh_export_loads_with_toes() {
    let clip = load_clip(&test_data("mvnx/test_mocap.bvh")).unwrap();
    assert_eq!(clip.meta.skeleton, "mvn-bvh");
    assert!((clip.rate_hz - 60.0).abs() < 0.01);
    assert_eq!(clip.present_segments().len(), 23);
    assert_eq!(clip.frames[0].derived, 0);
}

#[test]
fn stance_is_stable_across_frame_rates_30_to_240_hz() {
    let clip = load_clip(&cmu_trials()[5]).unwrap();
    let base = estimate_clip(&clip, &StanceParams::default());
    for rate in [30.0, 60.0, 100.0, 240.0] {
        let r = clip.resample(rate);
        assert!((r.rate_hz - rate).abs() < 1e-12);
        let expected = (clip.duration_s() * rate).floor() as usize + 1;
        assert_eq!(r.frames.len(), expected, "rate {rate}");
        // Resampled frames interpolate the originals: the pelvis at t matches.
        let mid = r.frames.len() / 2;
        let t = r.frames[mid].t_s;
        let a = r.frames[mid].position(Segment::Pelvis).unwrap();
        let b = clip.sample(t).unwrap().position(Segment::Pelvis).unwrap();
        assert!((a - b).norm() < 1e-9);
        let track = estimate_clip(&r, &StanceParams::default());
        assert!(
            (track.step_count() as i64 - base.step_count() as i64).abs() <= 1,
            "rate {rate}: {} steps vs {} at 120 Hz",
            track.step_count(),
            base.step_count()
        );
        // Each single-support onset found at 120 Hz is found within 2 frames of the new rate.
        for c in base.changes.iter().filter(|c| c.to != Stance::DS) {
            let near = track
                .changes
                .iter()
                .filter(|d| d.to == c.to)
                .map(|d| (d.t_s - c.t_s).abs())
                .fold(f64::INFINITY, f64::min);
            assert!(
                near <= 2.0 / rate + 0.02,
                "rate {rate}: {c:?} nearest {near}"
            );
        }
    }
}
