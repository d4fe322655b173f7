//! Synthetic D3Q19 states: distributions of a fluid at rest and in motion, for checkpoint
//! tests and the checkpoint benchmark, without running a fluid.

use crate::lbm::lattice::{C, W};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Second-order equilibrium minus the rest weight, `f_i^eq - w_i` (Krüger et al. eq. 3.54).
fn feq_shifted(i: usize, rho: f64, u: [f64; 3]) -> f64 {
    let cu = C[i][0] as f64 * u[0] + C[i][1] as f64 * u[1] + C[i][2] as f64 * u[2];
    let uu = u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
    let w = W[i];
    w * rho * (1.0 + 3.0 * cu + 4.5 * cu * cu - 1.5 * uu) - w
}

/// Distributions `f_i - w_i` of a fluid at rest on an `n[0] x n[1] x n[2]` grid, direction-major
/// (`f[i * cells + cell]`): density `1 + delta` with `|delta| < 1e-7` per cell and per-direction
/// noise below 1e-8, like round-off of a settled lattice.
pub fn fluid_at_rest(n: [usize; 3], seed: u64) -> Vec<f64> {
    let cells = n[0] * n[1] * n[2];
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut f = vec![0.0; 19 * cells];
    let delta: Vec<f64> = (0..cells)
        .map(|_| 1e-7 * rng.random_range(-1.0..1.0))
        .collect();
    for i in 0..19 {
        for (c, d) in delta.iter().enumerate() {
            f[i * cells + c] = W[i] * d + 1e-8 * rng.random_range(-1.0..1.0);
        }
    }
    f
}

/// Distributions `f_i - w_i` of a fluid in motion: a smooth periodic velocity field of
/// amplitude 0.05 (lattice units, Mach ~0.09), a density wave of 1e-3, and non-equilibrium
/// noise of relative size 1e-5.
pub fn fluid_in_motion(n: [usize; 3], seed: u64) -> Vec<f64> {
    in_motion(n, seed, |v| v)
}

/// [`fluid_in_motion`] stored as f32 straight away (the same values rounded once), without the
/// f64 copy: for lattices of tens of millions of cells.
pub fn fluid_in_motion_f32(n: [usize; 3], seed: u64) -> Vec<f32> {
    in_motion(n, seed, |v| v as f32)
}

fn in_motion<T: Copy + Default>(n: [usize; 3], seed: u64, conv: impl Fn(f64) -> T) -> Vec<T> {
    let cells = n[0] * n[1] * n[2];
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut f = vec![T::default(); 19 * cells];
    let tau = std::f64::consts::TAU;
    for z in 0..n[2] {
        for y in 0..n[1] {
            for x in 0..n[0] {
                let c = x + n[0] * (y + n[1] * z);
                let (sx, sy, sz) = (
                    tau * x as f64 / n[0] as f64,
                    tau * y as f64 / n[1] as f64,
                    tau * z as f64 / n[2] as f64,
                );
                let u = [
                    0.05 * sy.sin() * sz.cos(),
                    0.025 * sx.cos(),
                    0.01 * (sx + sy).sin(),
                ];
                let rho = 1.0 + 1e-3 * sx.cos() * sy.sin();
                for i in 0..19 {
                    f[i * cells + c] =
                        conv(feq_shifted(i, rho, u) + 1e-5 * W[i] * rng.random_range(-1.0..1.0));
                }
            }
        }
    }
    f
}

/// Converts to f32 (the default lattice precision).
pub fn to_f32(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}
