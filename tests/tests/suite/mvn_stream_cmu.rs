//! Round trip of the live MVN stream: a CMU BVH clip streamed over loopback comes back unchanged.
use mimic_core::mocap::mvn_stream::{MvnReceiver, MvnSender, ReceiverConfig, SenderConfig};
use mimic_core::mocap::Segment;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

#[test]
fn cmu_clip_round_trip_over_loopback() {
    let clip = mimic_core::mocap::bvh::load(&mimic_tests::cmu_trials()[0]).unwrap();
    let n = clip.frames.len();
    let present = clip.present_segments();
    assert!(present.len() >= 20, "{present:?}");
    let mut rx = MvnReceiver::bind(&ReceiverConfig {
        bind: "127.0.0.1:0".parse().unwrap(),
        ..ReceiverConfig::default()
    })
    .unwrap();
    let addr = rx.local_addr();
    let c2 = clip.clone();
    // Replay at 4x speed to keep the test short.
    let rate = clip.rate_hz * 4.0;
    let tx = std::thread::spawn(move || {
        // rate != clip rate resamples; use the clip rate but fast clock instead:
        let mut c = c2;
        c.rate_hz = rate;
        for (k, f) in c.frames.iter_mut().enumerate() {
            f.t_s = k as f64 / rate;
        }
        let mut tx = MvnSender::connect_addr(addr, SenderConfig::default()).unwrap();
        tx.stream_clip(&c, &AtomicBool::new(false)).unwrap()
    });
    let mut got = Vec::new();
    loop {
        match rx.recv_sample(Duration::from_millis(300)).unwrap() {
            Some(s) => got.push(s.clone()),
            None if tx.is_finished() => break,
            None => {}
        }
    }
    let rep = tx.join().unwrap();
    let st = rx.stats();
    assert_eq!(rep.samples as usize, n);
    assert_eq!(got.len(), n, "{st:?}");
    let mut worst_p = 0.0f64;
    let mut worst_r = 0.0f64;
    for s in &got {
        let want = &clip.frames[s.sample_counter as usize];
        for seg in Segment::ALL {
            match (s.frame.pose(seg), want.pose(seg)) {
                (Some(a), Some(b)) => {
                    worst_p = worst_p.max((a.translation.vector - b.translation.vector).norm());
                    worst_r = worst_r.max(a.rotation.angle_to(&b.rotation));
                }
                (None, None) => {}
                (a, b) => panic!("{seg:?}: {a:?} vs {b:?}"),
            }
        }
    }
    println!("frames {n} worst position {worst_p:e} m, rotation {worst_r:e} rad, {st:?}");
    assert!(worst_p < 1e-6 && worst_r < 1e-6);
}
