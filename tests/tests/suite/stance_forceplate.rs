//! The stance estimator against force-plate ground truth on the bundled gait trials
//! (BMClab Gait.c3d, walk1/walk2 TRC + .forces; biomechZoo HC030A05.c3d).

use mimic_core::mocap::forceplate::GroundTruthOptions;
use mimic_core::mocap::stance::StanceParams;
use mimic_core::mocap::stance_eval::evaluate;
use mimic_tests::test_data;

#[test]
fn stance_matches_force_plates() {
    let files = [
        test_data("gait_forceplate/bmclab/Gait.c3d"),
        test_data("gait_forceplate/biomechzoo/HC030A05.c3d"),
        test_data("gait_forceplate/bmclab/walk1.trc"),
        test_data("gait_forceplate/bmclab/walk2.trc"),
    ];
    let paths: Vec<&std::path::Path> = files.iter().map(|p| p.as_path()).collect();
    let s = evaluate(
        &paths,
        &StanceParams::default(),
        &GroundTruthOptions::default(),
    )
    .unwrap();
    for t in &s.trials {
        assert!(
            t.known_foot_frames > 100,
            "{}: {}",
            t.file,
            t.known_foot_frames
        );
        assert!(t.agreement > 0.94, "{}: {}", t.file, t.agreement);
    }
    assert!(s.agreement >= 0.97, "pooled agreement {}", s.agreement);
    assert!(s.onsets >= 10, "{} onsets", s.onsets);
    assert_eq!(s.missed_onsets, 0);
    assert!(
        s.onset_error_max_abs_s <= 0.030,
        "max onset error {}",
        s.onset_error_max_abs_s
    );
}
