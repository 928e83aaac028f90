#![allow(clippy::unwrap_used)]
use mimic_core::hmm::{read_init_json, read_sequences_csv, FitOptions};
use std::path::Path;
fn main() {
    let n: usize = std::env::args().nth(1).unwrap().parse().unwrap();
    let par = std::env::args().nth(2).is_some();
    let g = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/golden/oracle");
    let data = read_sequences_csv(&g.join("walk_data.csv")).unwrap();
    let init = read_init_json(&g.join("walk_init.json")).unwrap();
    let o = FitOptions {
        parallel: par,
        ..FitOptions::default()
    };
    let mut s = 0.0;
    for _ in 0..n {
        let mut h = init.clone();
        s += h.em_step(&data, &o).unwrap();
    }
    println!("{s}");
}
