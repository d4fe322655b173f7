//! Throughput of the fluid kernel, for `lbdem bench lbm`.
//!
//! MLUPS (million lattice-cell updates per second) of [`Fluid::step`] on the issue-4 cases
//! (a periodic 128^3 box, a 256 x 128 x 64 box with walls on every face), in f32 and f64, on a
//! local rayon pool of the requested size, next to the memory-bandwidth roofline measured by a
//! read-modify-write sweep in the same process (the in-place AA kernel moves 2 x 19 x the float
//! size bytes per cell update, so roofline MLUPS = bandwidth / (38 x size)).

use crate::lbm::{Fluid, FluidParams, Grid, PartialSolid, Precision};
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
/// `bytes` of f64 on `threads` threads: the median of `reps` timed sweeps after one untimed
/// one. The peer stream.c "Update" (`b[j] = s * b[j]`), done the way it does it: one
/// contiguous block per thread (OpenMP's static schedule) and AVX2 where the CPU has it.
pub fn update_bandwidth_gbs(threads: usize, bytes: usize, reps: usize) -> f64 {
    use rayon::prelude::*;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    let n = bytes / 8;
    let block = n.div_ceil(threads.max(1));
    let mut a = vec![2.0f64; n];
    let reps = reps.max(1);
    let mut times = Vec::with_capacity(reps);
    pool.install(|| {
        for rep in 0..=reps {
            let t = Instant::now();
            a.par_chunks_mut(block).for_each(scale_in_place);
            if rep > 0 {
                times.push(t.elapsed().as_secs_f64());
            }
        }
    });
    std::hint::black_box(&a);
    times.sort_by(f64::total_cmp);
    2.0 * (n * 8) as f64 / times[times.len() / 2] / 1e9
}

/// `v *= s` over a block, with AVX2 where the CPU has it.
fn scale_in_place(c: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    {
        if crate::simd::level().avx2() {
            // SAFETY: AVX2 is present (checked above).
            unsafe { scale_avx2(c) };
            return;
        }
    }
    scale_plain(c);
}

#[inline(always)]
fn scale_plain(c: &mut [f64]) {
    for v in c.iter_mut() {
        *v *= 1.000_000_1;
    }
}

/// [`scale_plain`] compiled for AVX2.
///
/// # Safety
/// The CPU must have AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn scale_avx2(c: &mut [f64]) {
    scale_plain(c);
}

/// MLUPS of one grid: two untimed steps, then the median of `reps` runs of `steps` steps.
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
    let median = pool.install(|| {
        for _ in 0..2 {
            fluid.step(&params, &mut psm);
        }
        let mut times: Vec<f64> = (0..reps.max(1))
            .map(|_| {
                let t = Instant::now();
                for _ in 0..steps {
                    fluid.step(&params, &mut psm);
                }
                t.elapsed().as_secs_f64()
            })
            .collect();
        times.sort_by(f64::total_cmp);
        times[times.len() / 2]
    });
    let cells = grid.cells() as f64;
    let mlups = cells * steps as f64 / median / 1e6;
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
        seconds: median,
        mlups,
        gbytes_s: mlups * 1e6 * (2 * 19 * precision.bytes()) as f64 / 1e9,
    }
}

/// The issue-4 grids: periodic 128^3 and walls 256 x 128 x 64.
pub fn standard_grids() -> Vec<Grid> {
    vec![
        Grid {
            n: [128, 128, 128],
            periodic: [true; 3],
        },
        Grid {
            n: [256, 128, 64],
            periodic: [false; 3],
        },
    ]
}

/// A grid of `n` cells measured both ways: periodic on every axis, and with walls on every
/// face (`lbdem bench lbm --grid`).
pub fn both_ways(n: [usize; 3]) -> Vec<Grid> {
    vec![
        Grid {
            n,
            periodic: [true; 3],
        },
        Grid {
            n,
            periodic: [false; 3],
        },
    ]
}

/// Every grid in f32, f16 and f64 for each thread count.
pub fn cases(grids: &[Grid], threads: &[usize], steps: u64, reps: usize) -> Vec<LbmBenchResult> {
    let mut out = Vec::new();
    for &t in threads {
        for &g in grids {
            for p in [Precision::F32, Precision::F16, Precision::F64] {
                out.push(measure(g, p, t, steps, reps));
            }
        }
    }
    out
}

/// The issue-4 cases ([`standard_grids`]) for each thread count, f32 and f64.
pub fn standard(threads: &[usize], steps: u64, reps: usize) -> Vec<LbmBenchResult> {
    cases(&standard_grids(), threads, steps, reps)
}

/// A quick-collapse-like set of partially saturated cells: `grains` spheres of diameter
/// `d_cells` on a jittered cubic packing (spacing 1.05 d) filling the low-x, low-y corner of
/// the grid, every cell within d/2 + 1/2 of a centre covered with B = clamp(d/2 + 1/2 - r,
/// 0, 1) (a linear ramp of the solid fraction across the boundary cell), weights scaled so a
/// cell's sum is at most 1, and a solid velocity of a few 1e-3 (lattice units). Built once,
/// outside the timed steps.
pub fn packed_grains(grid: Grid, grains: usize, d_cells: f64) -> PartialSolid {
    let [nx, ny, nz] = grid.n;
    let a = 1.05 * d_cells;
    let per_z = ((nz as f64 / a).floor() as usize).max(1);
    let per_layer = grains.div_ceil(per_z);
    let per_y = ((ny as f64 / a).floor() as usize).max(1);
    let per_x = per_layer.div_ceil(per_y);
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut rnd = move || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let r = 0.5 * d_cells;
    let mut entries: Vec<(u32, u32, f64, [f64; 3])> = Vec::new();
    let mut placed = 0u32;
    'outer: for ix in 0..per_x {
        for iy in 0..per_y {
            for iz in 0..per_z {
                if placed as usize == grains {
                    break 'outer;
                }
                let c = [
                    (ix as f64 + 0.5) * a + 0.05 * d_cells * (rnd() - 0.5),
                    (iy as f64 + 0.5) * a + 0.05 * d_cells * (rnd() - 0.5),
                    (iz as f64 + 0.5) * a + 0.05 * d_cells * (rnd() - 0.5),
                ];
                let us = [0.004 * (rnd() - 0.5), -0.002 * rnd(), 0.001 * (rnd() - 0.5)];
                let lo = |v: f64| (v - r - 1.0).floor().max(0.0) as usize;
                let hi = |v: f64, n: usize| ((v + r + 1.0).ceil() as usize).min(n);
                for z in lo(c[2])..hi(c[2], nz) {
                    for y in lo(c[1])..hi(c[1], ny) {
                        for x in lo(c[0])..hi(c[0], nx) {
                            let d = [
                                x as f64 + 0.5 - c[0],
                                y as f64 + 0.5 - c[1],
                                z as f64 + 0.5 - c[2],
                            ];
                            let dist = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                            let b = (r + 0.5 - dist).clamp(0.0, 1.0);
                            if b > 0.0 {
                                entries.push((grid.index(x, y, z) as u32, placed, b, us));
                            }
                        }
                    }
                }
                placed += 1;
            }
        }
    }
    entries.sort_unstable_by_key(|e| (e.0, e.1));
    let mut psm = PartialSolid::new();
    let mut k = 0;
    while k < entries.len() {
        let cell = entries[k].0;
        let mut end = k;
        while end < entries.len() && entries[end].0 == cell {
            end += 1;
        }
        let sum: f64 = entries[k..end].iter().map(|e| e.2).sum();
        let scale = if sum > 1.0 { 1.0 / sum } else { 1.0 };
        psm.cells.push(cell);
        for e in &entries[k..end] {
            psm.entry_particle.push(e.1);
            psm.entry_b.push(e.2 * scale);
            psm.entry_us.push(e.3);
        }
        psm.entry_start.push(psm.entry_b.len() as u32);
        k = end;
    }
    psm.sum_cells();
    psm
}

/// Cost of the partially saturated path on one grid.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PsmBenchResult {
    /// Cells per axis.
    pub n: [usize; 3],
    /// Precision of the distributions.
    pub precision: Precision,
    /// Rayon threads.
    pub threads: usize,
    /// Covered cells and their entries.
    pub covered_cells: usize,
    /// Entries (cell, particle pairs).
    pub entries: usize,
    /// Best wall time of one fluid step without partially saturated cells (s).
    pub plain_step_s: f64,
    /// Best wall time of one fluid step with them (s).
    pub psm_step_s: f64,
}

/// Fluid step time with and without the partially saturated cells of [`packed_grains`]
/// (the quick collapse: 240 x 144 x 20 cells, walls in x and y, periodic z, 5,000 grains of
/// 4 cells), the two interleaved `reps` times and the best of each taken.
pub fn measure_psm(
    grid: Grid,
    precision: Precision,
    threads: usize,
    grains: usize,
    d_cells: f64,
    steps: u64,
    reps: usize,
) -> PsmBenchResult {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    let mut covered = packed_grains(grid, grains, d_cells);
    let mut none = PartialSolid::new();
    let mut fluid = Fluid::new(grid, precision).expect("bench grid");
    let params = FluidParams::bgk(0.575);
    let (plain, psm) = pool.install(|| {
        let (mut plain, mut psm) = (f64::INFINITY, f64::INFINITY);
        for _ in 0..reps.max(1) {
            for (set, best) in [(&mut none, &mut plain), (&mut covered, &mut psm)] {
                fluid.step(&params, set);
                let t = Instant::now();
                for _ in 0..steps {
                    fluid.step(&params, set);
                }
                *best = best.min(t.elapsed().as_secs_f64() / steps as f64);
            }
        }
        (plain, psm)
    });
    PsmBenchResult {
        n: grid.n,
        precision,
        threads,
        covered_cells: covered.len(),
        entries: covered.entry_b.len(),
        plain_step_s: plain,
        psm_step_s: psm,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn update_sweep_reports_a_bandwidth_for_any_block_split() {
        // 3 MB split into 1, 2 and 3 blocks (the last one shorter), including 0 repeats
        // (taken as one): a finite, positive bandwidth, not a panic or a division by zero.
        for threads in 1..=3 {
            for reps in [0, 3] {
                let gbs = super::update_bandwidth_gbs(threads, 3 << 20, reps);
                assert!(gbs.is_finite() && gbs > 0.0, "{threads} threads: {gbs}");
            }
        }
    }
}
