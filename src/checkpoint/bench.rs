//! Checkpoint throughput and compression benchmark.
//!
//! [`run`] writes a set of float arrays as a checkpoint with and without the byte shuffle and
//! reports write and read throughput (MB/s of raw data, 1 MB = 10^6 bytes; write includes the
//! fsyncs, read includes open, verify and decode) and the compression ratio. Reads are checked
//! bitwise against the input. The runner feeds it a realistic state; [`fluid_at_rest`] and
//! [`fluid_in_motion`] make synthetic D3Q19 distributions for a quick measurement.

use super::{Checkpoint, CheckpointError, CheckpointWriter, Header, WriteOptions};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use std::time::Instant;

/// One array to benchmark.
#[derive(Debug, Clone, Copy)]
pub enum BenchArray<'a> {
    /// f32 data.
    F32(&'a [f32]),
    /// f64 data.
    F64(&'a [f64]),
}

/// Measured numbers for one setting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BenchResult {
    /// Whether float arrays were byte-shuffled.
    pub shuffle: bool,
    /// Raw bytes of all arrays.
    pub raw_bytes: u64,
    /// File size.
    pub stored_bytes: u64,
    /// raw / stored.
    pub ratio: f64,
    /// Best write time over the repeats (s).
    pub write_s: f64,
    /// Best read time over the repeats (s).
    pub read_s: f64,
    /// raw MB / write_s.
    pub write_mb_s: f64,
    /// raw MB / read_s.
    pub read_mb_s: f64,
}

/// Writes and reads `arrays` in `dir` (best of `repeats`, at least 1), shuffle off and on, with
/// the given zstd level and thread count. Removes its file afterwards.
pub fn run(
    dir: &Path,
    arrays: &[(&str, BenchArray<'_>)],
    zstd_level: i32,
    threads: u32,
    repeats: usize,
) -> Result<Vec<BenchResult>, CheckpointError> {
    let path = dir.join("bench.lbdem");
    let mut results = Vec::new();
    for shuffle in [false, true] {
        let mut w = CheckpointWriter::new(Header::new("bench", 0, 0.0));
        for (name, a) in arrays {
            match a {
                BenchArray::F32(v) => w.add_f32(name, v),
                BenchArray::F64(v) => w.add_f64(name, v),
            }
        }
        let opts = WriteOptions {
            zstd_level,
            threads,
            shuffle,
        };
        let (mut write_s, mut read_s) = (f64::INFINITY, f64::INFINITY);
        let mut stored_bytes = 0;
        for _ in 0..repeats.max(1) {
            let stats = w.write_atomic(&path, &opts)?;
            write_s = write_s.min(stats.seconds);
            stored_bytes = stats.stored_bytes;
            let t = Instant::now();
            let c = Checkpoint::open(&path)?;
            c.verify()?;
            for (name, a) in arrays {
                let same = match a {
                    BenchArray::F32(v) => bits_eq32(&c.read_f32(name)?, v),
                    BenchArray::F64(v) => bits_eq64(&c.read_f64(name)?, v),
                };
                if !same {
                    return Err(CheckpointError::Corrupt {
                        path: path.clone(),
                        reason: format!("bench: section '{name}' read back differently"),
                    });
                }
            }
            read_s = read_s.min(t.elapsed().as_secs_f64());
        }
        let _ = std::fs::remove_file(&path);
        let raw_bytes = w.raw_bytes();
        let mb = raw_bytes as f64 / 1e6;
        results.push(BenchResult {
            shuffle,
            raw_bytes,
            stored_bytes,
            ratio: raw_bytes as f64 / stored_bytes.max(1) as f64,
            write_s,
            read_s,
            write_mb_s: mb / write_s,
            read_mb_s: mb / read_s,
        });
    }
    Ok(results)
}

fn bits_eq32(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

fn bits_eq64(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// A plain-text table of results.
pub fn format_results(results: &[BenchResult]) -> String {
    let mut s = String::from("shuffle  raw_MB  stored_MB  ratio  write_MB/s  read_MB/s\n");
    for r in results {
        s += &format!(
            "{:<7}  {:>6.1}  {:>9.2}  {:>5.2}  {:>10.0}  {:>9.0}\n",
            r.shuffle,
            r.raw_bytes as f64 / 1e6,
            r.stored_bytes as f64 / 1e6,
            r.ratio,
            r.write_mb_s,
            r.read_mb_s
        );
    }
    s
}

/// D3Q19 lattice velocities and weights (Krüger et al. 2017, table 3.3).
const C: [[i32; 3]; 19] = [
    [0, 0, 0],
    [1, 0, 0],
    [-1, 0, 0],
    [0, 1, 0],
    [0, -1, 0],
    [0, 0, 1],
    [0, 0, -1],
    [1, 1, 0],
    [-1, -1, 0],
    [1, -1, 0],
    [-1, 1, 0],
    [1, 0, 1],
    [-1, 0, -1],
    [1, 0, -1],
    [-1, 0, 1],
    [0, 1, 1],
    [0, -1, -1],
    [0, 1, -1],
    [0, -1, 1],
];

fn weight(i: usize) -> f64 {
    match i {
        0 => 1.0 / 3.0,
        1..=6 => 1.0 / 18.0,
        _ => 1.0 / 36.0,
    }
}

/// Second-order equilibrium minus the rest weight, `f_i^eq - w_i` (Krüger et al. eq. 3.54).
fn feq_shifted(i: usize, rho: f64, u: [f64; 3]) -> f64 {
    let cu = C[i][0] as f64 * u[0] + C[i][1] as f64 * u[1] + C[i][2] as f64 * u[2];
    let uu = u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
    let w = weight(i);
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
            f[i * cells + c] = weight(i) * d + 1e-8 * rng.random_range(-1.0..1.0);
        }
    }
    f
}

/// Distributions `f_i - w_i` of a fluid in motion: a smooth periodic velocity field of
/// amplitude 0.05 (lattice units, Mach ~0.09), a density wave of 1e-3, and non-equilibrium
/// noise of relative size 1e-5.
pub fn fluid_in_motion(n: [usize; 3], seed: u64) -> Vec<f64> {
    let cells = n[0] * n[1] * n[2];
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut f = vec![0.0; 19 * cells];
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
                        feq_shifted(i, rho, u) + 1e-5 * weight(i) * rng.random_range(-1.0..1.0);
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
