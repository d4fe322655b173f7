//! Throughput of the fluid kernel, for `lbdem bench lbm` and `benches/lbm.rs`.
//!
//! MLUPS (million lattice-cell updates per second) of [`Fluid::step`] on the issue-4 cases
//! (a periodic 128^3 box, a 256 x 128 x 64 box with walls on every face), in f32 and f64, on a
//! local rayon pool of the requested size, next to the memory-bandwidth roofline measured by a
//! read-modify-write sweep in the same process (the in-place AA kernel moves 2 x 19 x the float
//! size bytes per cell update, so roofline MLUPS = bandwidth / (38 x size)).

use super::{Fluid, FluidParams, Grid, PartialSolid, Precision};
use std::time::Instant;

/// One measured case.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LbmBenchResult {
    /// Short name ("periodic-128^3", "walls-256x128x64").
    pub case: String,
    /// Cells per axis.
    pub n: [usize; 3],
    /// Precision of the distributions.
    pub precision: Precision,
    /// Rayon threads.
    pub threads: usize,
    /// Timed steps.
    pub steps: u64,
    /// Wall time of the timed steps (s).
    pub seconds: f64,
    /// Million cell updates per second.
    pub mlups: f64,
    /// Memory traffic implied by `mlups` (GB/s), 2 x 19 x size bytes per update.
    pub gbytes_s: f64,
}

/// Bandwidth of a read-modify-write sweep (GB/s, counting the read and the write) over
/// `bytes` of f64 on `threads` threads; the best of `reps` sweeps. The peer stream.c "Update".
pub fn update_bandwidth_gbs(threads: usize, bytes: usize, reps: usize) -> f64 {
    use rayon::prelude::*;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    let n = bytes / 8;
    let mut a = vec![1.0f64; n];
    pool.install(|| {
        let mut best = f64::INFINITY;
        for _ in 0..reps.max(1) {
            let t = Instant::now();
            a.par_chunks_mut(1 << 16)
                .for_each(|c| c.iter_mut().for_each(|v| *v *= 1.000_000_1));
            best = best.min(t.elapsed().as_secs_f64());
        }
        std::hint::black_box(&a);
        2.0 * (n * 8) as f64 / best / 1e9
    })
}

/// MLUPS of one grid: `warmup` untimed steps, then the best of `reps` runs of `steps` steps.
pub fn measure(
    grid: Grid,
    precision: Precision,
    threads: usize,
    steps: u64,
    reps: usize,
) -> LbmBenchResult {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    let mut fluid = Fluid::new(grid, precision).expect("bench grid");
    let c = [grid.n[0] as f64, grid.n[1] as f64, grid.n[2] as f64];
    fluid.set_equilibrium(|[x, y, _]| {
        let k = 2.0 * std::f64::consts::PI;
        (
            1.0,
            [
                0.02 * (k * (y as f64 + 0.5) / c[1]).sin(),
                0.02 * (k * (x as f64 + 0.5) / c[0]).cos(),
                0.0,
            ],
        )
    });
    let mut params = FluidParams::bgk(0.6);
    params.face_velocity[1][1] = [0.01, 0.0, 0.0];
    let mut psm = PartialSolid::new();
    let best = pool.install(|| {
        for _ in 0..2 {
            fluid.step(&params, &mut psm);
        }
        let mut best = f64::INFINITY;
        for _ in 0..reps.max(1) {
            let t = Instant::now();
            for _ in 0..steps {
                fluid.step(&params, &mut psm);
            }
            best = best.min(t.elapsed().as_secs_f64());
        }
        best
    });
    let cells = grid.cells() as f64;
    let mlups = cells * steps as f64 / best / 1e6;
    let name = if grid.periodic.iter().all(|&p| p) {
        format!("periodic-{}x{}x{}", grid.n[0], grid.n[1], grid.n[2])
    } else {
        format!("walls-{}x{}x{}", grid.n[0], grid.n[1], grid.n[2])
    };
    LbmBenchResult {
        case: name,
        n: grid.n,
        precision,
        threads,
        steps,
        seconds: best,
        mlups,
        gbytes_s: mlups * 1e6 * (2 * 19 * precision.bytes()) as f64 / 1e9,
    }
}

/// The issue-4 cases for each thread count: periodic 128^3 and walls 256 x 128 x 64, f32 and f64.
pub fn standard(threads: &[usize], steps: u64, reps: usize) -> Vec<LbmBenchResult> {
    let grids = [
        Grid {
            n: [128, 128, 128],
            periodic: [true; 3],
        },
        Grid {
            n: [256, 128, 64],
            periodic: [false; 3],
        },
    ];
    let mut out = Vec::new();
    for &t in threads {
        for g in grids {
            for p in [Precision::F32, Precision::F64] {
                out.push(measure(g, p, t, steps, reps));
            }
        }
    }
    out
}
