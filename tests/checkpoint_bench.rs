//! Checkpoint benchmark: the byte shuffle must pay on lattice-like data, and the bench's
//! read-back check must hold. `cargo test --release --test checkpoint_bench -- --ignored
//! --nocapture` runs the full-size measurement and prints the numbers.

use lbdem::bench::checkpoint::{self as bench, BenchArray};
use lbdem::testing::fluid;

fn measure(n: [usize; 3], repeats: usize, threads: u32, level: i32) {
    let dir = tempfile::tempdir().unwrap();
    for (label, f64s) in [
        ("at rest", fluid::fluid_at_rest(n, 1)),
        ("in motion", fluid::fluid_in_motion(n, 2)),
    ] {
        let f32s = fluid::to_f32(&f64s);
        for (precision, arrays) in [
            ("f32", vec![("f", BenchArray::F32(&f32s))]),
            ("f64", vec![("f", BenchArray::F64(&f64s))]),
        ] {
            let r = bench::run(dir.path(), &arrays, level, threads, repeats).unwrap();
            println!(
                "fluid {label}, {precision}, grid {n:?}, zstd {level}, {threads} threads:\n{}",
                bench::format_results(&r)
            );
            let (plain, shuffled) = (r[0], r[1]);
            assert!(!plain.shuffle && shuffled.shuffle);
            assert_eq!(plain.raw_bytes, shuffled.raw_bytes);
            // The shuffle groups the slowly varying exponent bytes; it must compress better.
            assert!(
                shuffled.ratio > plain.ratio,
                "{label} {precision}: shuffled {:.3} vs plain {:.3}",
                shuffled.ratio,
                plain.ratio
            );
            assert!(
                shuffled.ratio > 1.05,
                "{label} {precision}: {:.3}",
                shuffled.ratio
            );
        }
    }
}

#[test]
fn shuffle_pays_on_small_lattice() {
    measure([24, 16, 12], 1, 1, 3);
}

#[test]
#[ignore = "full-size measurement; run with --ignored --nocapture"]
fn full_size_measurement() {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get() as u32);
    // 128 x 64 x 32 cells x 19 directions: 19.9 MB in f32, 39.8 MB in f64.
    for (t, level) in [(1, 3), (threads, 3), (threads, 1), (threads, -3)] {
        measure([128, 64, 32], 3, t, level);
    }
}
