//! Memory layout: a Morton (Z-order) ordering of the particles, so that particles close in
//! space are close in memory and the pair and gather passes hit the cache. The step does not
//! reorder particles by itself (their order is public: outputs and the runner's observers index
//! by it); [`super::Dem::permute_particles`] applies an order, and the benchmark uses it
//! (`DEM_BENCH_MORTON=1`, docs/dem-performance.md).

use nalgebra::Vector3;

/// Spreads the low 21 bits of `v` to every third bit (for a 63-bit Morton code).
fn spread3(v: u64) -> u64 {
    let mut x = v & 0x1f_ffff;
    x = (x | (x << 32)) & 0x001f_0000_0000_ffff;
    x = (x | (x << 16)) & 0x001f_0000_ff00_00ff;
    x = (x | (x << 8)) & 0x100f_00f0_0f00_f00f;
    x = (x | (x << 4)) & 0x10c3_0c30_c30c_30c3;
    x = (x | (x << 2)) & 0x1249_2492_4924_9249;
    x
}

/// The Morton order of `pos`: `order[k]` is the index of the particle that goes to place k.
/// Positions are quantised on cells of `cell_m` from the particles' lower corner; ties keep the
/// current order, so the result is a pure function of the positions and their order.
pub fn morton_order(pos: &[Vector3<f64>], cell_m: f64, order: &mut Vec<u32>) {
    let mut lo = [f64::INFINITY; 3];
    for p in pos {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
        }
    }
    let inv = 1.0 / cell_m;
    let q = |x: f64, a: usize| -> u64 {
        let c = ((x - lo[a]) * inv).floor();
        if c >= 0.0 {
            (c as u64).min(0x1f_ffff)
        } else {
            0
        }
    };
    let mut keyed: Vec<(u64, u32)> = pos
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let code = spread3(q(p.x, 0)) | (spread3(q(p.y, 1)) << 1) | (spread3(q(p.z, 2)) << 2);
            (code, k as u32)
        })
        .collect();
    keyed.sort_unstable();
    order.clear();
    order.extend(keyed.iter().map(|&(_, k)| k));
}
