//! MXTP02 decode cost: one 23-segment datagram (760 bytes), header + validated items
//! into a preallocated buffer, and the full receiver path (reassembly into a frame).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use mimic_core::mocap::mvn_stream::codec::{
    encode_quaternion_datagram, Datagram, Header, MessageType, QuaternionItem,
};
use mimic_core::mocap::mvn_stream::{PoseFormat, Reassembler, StreamUnits};
use std::time::Instant;

fn datagram(sample: u32) -> Vec<u8> {
    let items: Vec<QuaternionItem> = (1..=23)
        .map(|id| {
            let a = id as f32 * 0.1;
            let (s, c) = (0.5 * a).sin_cos();
            QuaternionItem {
                segment_id: id,
                position: [0.1 * a, -0.2 * a, 1.0 - 0.04 * a],
                orientation_wxyz: [c, 0.0, 0.0, s],
            }
        })
        .collect();
    let h = Header::single(MessageType::PoseQuaternion, sample, sample * 4);
    let mut buf = vec![0u8; 1024];
    let n = encode_quaternion_datagram(&h, &items, &mut buf).unwrap_or(0);
    buf.truncate(n);
    buf
}

fn bench(c: &mut Criterion) {
    let d = datagram(1);
    assert_eq!(d.len(), 760);
    let mut out = [QuaternionItem::default(); 23];
    c.bench_function("mxtp02_decode_23_segments", |b| {
        b.iter(|| {
            let dg = Datagram::parse(black_box(&d)).map_err(|e| e.to_string());
            let n = dg.and_then(|g| {
                g.decode_quaternion_items(&mut out)
                    .map_err(|e| e.to_string())
            });
            black_box((n, out[22].position[2]))
        })
    });
    // Full receive path: parse, validate, reassemble, convert to a HumanFrame.
    // The sample counter (bytes 6..10) advances by one per datagram, as in a stream.
    let mut d = datagram(0);
    let mut r = Reassembler::new(0, PoseFormat::Quaternion, StreamUnits::default());
    let now = Instant::now();
    let mut k = 0u32;
    c.bench_function("mxtp02_receive_to_frame", |b| {
        b.iter(|| {
            d[6..10].copy_from_slice(&k.to_be_bytes());
            k = k.wrapping_add(1);
            black_box(r.push(black_box(&d), now))
        })
    });
    assert_eq!(r.stats().samples_complete, u64::from(k));
}

criterion_group!(benches, bench);
criterion_main!(benches);
