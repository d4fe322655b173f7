//! Checkpoint throughput and compression benchmark.
//!
//! [`run`] writes a set of float arrays as a checkpoint with and without the byte shuffle and
//! reports write and read throughput (MB/s of raw data, 1 MB = 10^6 bytes; write includes the
//! fsyncs, read includes open, verify and decode) and the compression ratio. Reads are checked
//! bitwise against the input. The runner feeds it a realistic state; [`crate::testing::fluid::fluid_at_rest`] and
//! [`crate::testing::fluid::fluid_in_motion`] make synthetic D3Q19 distributions for a quick measurement.

use crate::checkpoint::{Checkpoint, CheckpointError, CheckpointWriter, Header, WriteOptions};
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
