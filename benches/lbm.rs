//! `cargo bench --bench lbm`: MLUPS of the fluid kernel on the standard cases (periodic 128^3,
//! walls 256 x 128 x 64; f32 and f64) next to the
//! read-modify-write bandwidth roofline measured in the same process.
//! Environment: LBM_BENCH_THREADS (default "1,2"), LBM_BENCH_STEPS (default 20),
//! LBM_BENCH_REPS (default 3). LBM_BENCH_PSM set: also the fluid step of the quick collapse
//! (240 x 144 x 20 cells, 5,000 grains of 4 cells) with and without its partially saturated
//! cells, f32, on each thread count.

use lbdem::lbm::bench;

fn main() {
    let threads: Vec<usize> = std::env::var("LBM_BENCH_THREADS")
        .unwrap_or_else(|_| "1,2".into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    let steps: u64 = std::env::var("LBM_BENCH_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let reps: usize = std::env::var("LBM_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    if std::env::var("LBM_BENCH_SMALL").is_ok() {
        // In-cache grid: measures the arithmetic, not memory.
        for p in [lbdem::lbm::Precision::F32, lbdem::lbm::Precision::F64] {
            let g = lbdem::lbm::Grid {
                n: [64, 16, 8],
                periodic: [true; 3],
            };
            let r = bench::measure(g, p, 1, 200, 3);
            println!("in-cache {:?} 1 thread: {:.1} MLUPS", p, r.mlups);
        }
    }
    if std::env::var("LBM_BENCH_PSM").is_ok() {
        let grid = lbdem::lbm::Grid {
            n: [240, 144, 20],
            periodic: [false, false, true],
        };
        for &t in &threads {
            let r = bench::measure_psm(grid, lbdem::lbm::Precision::F32, t, 5000, 4.0, 10, reps);
            println!(
                "quick collapse f32 threads {t}: {} covered cells ({} entries) of {}; step {:.2} ms plain, {:.2} ms with the partially saturated cells ({:.2}x)",
                r.covered_cells,
                r.entries,
                grid.cells(),
                1e3 * r.plain_step_s,
                1e3 * r.psm_step_s,
                r.psm_step_s / r.plain_step_s
            );
        }
    }
    for &t in &threads {
        let bw = bench::update_bandwidth_gbs(t, 512 << 20, 5);
        println!(
            "threads {t}: update bandwidth {bw:.1} GB/s -> roofline {:.0} MLUPS f32, {:.0} MLUPS f64",
            bw * 1e9 / (38.0 * 4.0) / 1e6,
            bw * 1e9 / (38.0 * 8.0) / 1e6
        );
        for r in bench::standard(&[t], steps, reps) {
            let roof = bw * 1e9 / (38.0 * r.precision.bytes() as f64) / 1e6;
            println!(
                "  {:<20} {:?} threads {}: {:7.1} MLUPS ({:5.1} GB/s, {:4.0}% of roofline)",
                r.case,
                r.precision,
                r.threads,
                r.mlups,
                r.gbytes_s,
                100.0 * r.mlups / roof
            );
        }
    }
}
