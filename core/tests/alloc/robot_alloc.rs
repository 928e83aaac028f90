//! Allocation and timing checks for the robot module's per-cycle paths (needs a
//! counting global allocator, hence `unsafe impl GlobalAlloc`).

use mimic_core::robot::lola::{
    decode_state, encode_command, encode_state_frame, BatteryLayout, ChargingFlag, LolaBackend,
    LolaConfig, LOLA_STATE_FRAME_BYTES,
};
use mimic_core::robot::mock::{MockConfig, MockLolaServer};
use mimic_core::robot::safety::{ControllerOutput, JointLimits, SafetyConfig, SafetyLayer};
use mimic_core::robot::{RobotCommand, RobotInterface, RobotState, JOINT_COUNT};
use std::cell::Cell;
use std::time::Instant;

use crate::COUNT;

fn allocs() -> u64 {
    COUNT.with(Cell::get) as u64
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn f(&mut self) -> f64 {
        match self.next() % 10 {
            0 => f64::NAN,
            1 => f64::INFINITY,
            2 => 1e300,
            _ => (self.next() % 6000) as f64 / 1000.0 - 3.0,
        }
    }
}

#[test]
fn safety_apply_does_not_allocate_and_is_fast() {
    let limits =
        JointLimits::new([-2.0; JOINT_COUNT], [2.0; JOINT_COUNT], [6.0; JOINT_COUNT]).unwrap();
    let mut layer = SafetyLayer::new(SafetyConfig::new(
        limits,
        [0.1; JOINT_COUNT],
        [0.0; JOINT_COUNT],
    ))
    .unwrap();
    layer.start();
    let mut rng = Rng(0x9e3779b97f4a7c15);
    let mut state = RobotState::default();
    let mut out = RobotCommand::default();
    let mut c = ControllerOutput {
        position_rad: [0.0; JOINT_COUNT],
        stiffness: [1.0; JOINT_COUNT],
        input_fresh: true,
    };
    let n = 100_000;
    let mut times = Vec::with_capacity(n);
    let before = allocs();
    for i in 0..n {
        state.time_s = 0.012 * i as f64;
        state.imu.torso_angles_rad = [0.0, if i % 5000 == 4999 { 1.0 } else { 0.0 }];
        if i % 5000 == 0 {
            layer.reset_fall();
        }
        for j in 0..JOINT_COUNT {
            c.position_rad[j] = rng.f();
            c.stiffness[j] = rng.f();
        }
        c.input_fresh = (i / 300) % 4 != 3;
        let t0 = Instant::now();
        layer.apply(&state, &c, &mut out);
        times.push(t0.elapsed().as_secs_f64());
    }
    let after = allocs();
    assert_eq!(after - before, 0, "allocations in apply");
    println!(
        "SafetyLayer::apply median {:.3} us over {n} calls, events total {}",
        median(&mut times) * 1e6,
        layer.events().total()
    );
}

#[test]
fn codec_does_not_allocate() {
    let mut state = RobotState::default();
    state.identity.update_from([
        "BODY0123456789ABCDEF",
        "6.0.0",
        "HEAD0123456789ABCDEF",
        "6.0.0",
    ]);
    let mut scratch = Vec::with_capacity(2048);
    let mut frame = [0u8; LOLA_STATE_FRAME_BYTES];
    encode_state_frame(&state, BatteryLayout::default(), &mut scratch, &mut frame).unwrap();
    let mut out = RobotState::default();
    decode_state(
        &frame,
        BatteryLayout::default(),
        ChargingFlag::Bit7Set,
        &mut out,
    )
    .unwrap();
    let mut cmd_buf = Vec::with_capacity(1024);
    let cmd = RobotCommand::default();
    let mut t_dec = Vec::new();
    let mut t_enc = Vec::new();
    t_dec.reserve(10_000);
    t_enc.reserve(10_000);
    let before = allocs();
    for _ in 0..10_000 {
        let t0 = Instant::now();
        decode_state(
            &frame,
            BatteryLayout::default(),
            ChargingFlag::Bit7Set,
            &mut out,
        )
        .unwrap();
        t_dec.push(t0.elapsed().as_secs_f64());
        let t0 = Instant::now();
        encode_command(&cmd, &mut cmd_buf).unwrap();
        t_enc.push(t0.elapsed().as_secs_f64());
    }
    assert_eq!(allocs() - before, 0, "allocations in decode/encode");
    println!(
        "decode_state median {:.3} us, encode_command median {:.3} us",
        median(&mut t_dec) * 1e6,
        median(&mut t_enc) * 1e6
    );
}

#[test]
fn backend_cycle_does_not_allocate() {
    let path = std::env::temp_dir().join(format!("mimic-lola-alloc-{}.sock", std::process::id()));
    let mut cfg = MockConfig::new(&path);
    cfg.max_cycles = Some(120);
    let server = MockLolaServer::start(cfg).unwrap();
    let mut backend = LolaBackend::connect(LolaConfig::with_socket_path(&path)).unwrap();
    let cmd = RobotCommand::default();
    // Warm up (first identity strings allocate once).
    for _ in 0..5 {
        backend.wait_for_state().unwrap();
        backend.send_command(&cmd).unwrap();
    }
    let before = allocs();
    for _ in 0..100 {
        backend.wait_for_state().unwrap();
        backend.send_command(&cmd).unwrap();
    }
    assert_eq!(
        allocs() - before,
        0,
        "allocations in wait_for_state/send_command"
    );
    drop(backend);
    server.stop();
}
