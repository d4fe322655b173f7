//! Checkpoint throughput and compression benchmark.
//!
//! [`run`] writes a set of arrays as a checkpoint with each of a list of settings and thread
//! counts, and reports write and read throughput (MB/s of raw data, 1 MB = 10^6 bytes; the
//! write includes the fsyncs and the rename, the read includes open, verify and decode), the
//! compression ratio, and where the write's time went ([`crate::checkpoint::StageTimes`]).
//! Reads are checked bitwise against the input. `lbdem bench checkpoint` feeds it a real
//! checkpoint's sections and a synthetic lattice in motion
//! ([`crate::testing::fluid::fluid_in_motion_f32`]).

use crate::checkpoint::{
    Checkpoint, CheckpointError, CheckpointWriter, Header, StageTimes, WriteOptions,
};
use std::path::Path;
use std::time::Instant;

/// One array to benchmark.
#[derive(Debug, Clone, Copy)]
pub enum BenchArray<'a> {
    /// f32 data.
    F32(&'a [f32]),
    /// f64 data.
    F64(&'a [f64]),
    /// f32 lattice fields of `n` cells each, back to back (written with the lattice filter).
    F32Lattice(&'a [f32], [usize; 3]),
    /// binary16 lattice fields (16-bit fluid storage), as [`BenchArray::F32Lattice`].
    F16Lattice(&'a [half::f16], [usize; 3]),
    /// Opaque bytes (e.g. a serde section of a real checkpoint).
    Bytes(&'a [u8]),
}

/// A setting to measure: a name, zstd level and whether the filters are on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BenchSetting {
    /// Row label.
    pub name: &'static str,
    /// zstd level.
    pub zstd_level: i32,
    /// Filters on (shuffle, lattice prediction) or off.
    pub filters: bool,
    /// Lattice arrays written with the lattice filter (`false`: byte shuffle only, as format
    /// version 1 stored them).
    pub lattice: bool,
}

/// The settings `lbdem bench checkpoint` compares: format version 1's (byte shuffle, zstd 3),
/// then the lattice filter with the run's two settings.
pub const SETTINGS: [BenchSetting; 4] = [
    BenchSetting {
        name: "shuffle, zstd 3 (v1)",
        zstd_level: 3,
        filters: true,
        lattice: false,
    },
    BenchSetting {
        name: "shuffle, zstd -3",
        zstd_level: -3,
        filters: true,
        lattice: false,
    },
    BenchSetting {
        name: "small (lattice, zstd 1)",
        zstd_level: 1,
        filters: true,
        lattice: true,
    },
    BenchSetting {
        name: "fast (lattice, zstd -3)",
        zstd_level: -3,
        filters: true,
        lattice: true,
    },
];

/// Measured numbers for one setting and thread count.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchResult {
    /// The setting.
    pub setting: BenchSetting,
    /// Threads of the pool it ran on.
    pub threads: usize,
    /// Raw bytes of all arrays.
    pub raw_bytes: u64,
    /// File size.
    pub stored_bytes: u64,
    /// raw / stored.
    pub ratio: f64,
    /// Median write time over the repeats (s).
    pub write_s: f64,
    /// Median read time over the repeats (s).
    pub read_s: f64,
    /// raw MB / write_s.
    pub write_mb_s: f64,
    /// raw MB / read_s.
    pub read_mb_s: f64,
    /// Stage times of the median write.
    pub stages: StageTimes,
    /// Per section: name, raw bytes, stored bytes.
    pub sections: Vec<(String, u64, u64)>,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Writes and reads `arrays` in `dir` (median of `repeats`, at least 1) for every setting and
/// thread count. Removes its file afterwards.
pub fn run(
    dir: &Path,
    arrays: &[(&str, BenchArray<'_>)],
    settings: &[BenchSetting],
    threads: &[usize],
    repeats: usize,
) -> Result<Vec<BenchResult>, CheckpointError> {
    let path = dir.join("bench.lbdem");
    let mut results = Vec::new();
    for &t in threads {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(t.max(1))
            .build()
            .map_err(|e| CheckpointError::Encode {
                section: "thread pool".into(),
                reason: e.to_string(),
            })?;
        for &setting in settings {
            let r = pool.install(|| measure(&path, arrays, setting, t, repeats))?;
            results.push(r);
        }
    }
    let _ = std::fs::remove_file(&path);
    Ok(results)
}

fn measure(
    path: &Path,
    arrays: &[(&str, BenchArray<'_>)],
    setting: BenchSetting,
    threads: usize,
    repeats: usize,
) -> Result<BenchResult, CheckpointError> {
    let mut w = CheckpointWriter::new(Header::new("bench", 0, 0.0));
    for (name, a) in arrays {
        match *a {
            BenchArray::F32(v) => w.add_f32(name, v),
            BenchArray::F64(v) => w.add_f64(name, v),
            BenchArray::F32Lattice(v, n) if setting.lattice => {
                w.add_f32_lattice(name, n, v.chunks(n[0] * n[1] * n[2]).collect())
            }
            BenchArray::F32Lattice(v, _) => w.add_f32(name, v),
            BenchArray::F16Lattice(v, n) if setting.lattice => {
                w.add_f16_lattice(name, n, v.chunks(n[0] * n[1] * n[2]).collect())
            }
            BenchArray::F16Lattice(v, _) => w.add_f16(name, v),
            BenchArray::Bytes(b) => w.add_bytes(name, b),
        }
    }
    let opts = WriteOptions {
        zstd_level: setting.zstd_level,
        threads: threads as u32,
        filters: setting.filters,
    };
    let mut writes = Vec::new();
    let (mut wt, mut rt) = (Vec::new(), Vec::new());
    let mut stored_bytes = 0;
    let mut sections = Vec::new();
    for _ in 0..repeats.max(1) {
        let stats = w.write_atomic(path, &opts)?;
        wt.push(stats.seconds);
        writes.push(stats);
        stored_bytes = stats.stored_bytes;
        let t = Instant::now();
        let c = Checkpoint::open(path)?;
        c.verify()?;
        sections = c
            .sections()
            .iter()
            .map(|s| (s.name.clone(), s.raw_bytes, s.stored_bytes))
            .collect();
        for (name, a) in arrays {
            let same = match a {
                BenchArray::F32(v) | BenchArray::F32Lattice(v, _) => bits_eq(&c.read_f32(name)?, v),
                BenchArray::F64(v) => bits_eq(&c.read_f64(name)?, v),
                BenchArray::F16Lattice(v, _) => bits_eq(&c.read_f16(name)?, v),
                BenchArray::Bytes(b) => c.read_bytes(name)? == *b,
            };
            if !same {
                return Err(CheckpointError::Corrupt {
                    path: path.to_path_buf(),
                    reason: format!("bench: section '{name}' read back differently"),
                });
            }
        }
        rt.push(t.elapsed().as_secs_f64());
    }
    let write_s = median(&mut wt);
    let stages = writes
        .iter()
        .find(|s| s.seconds == write_s)
        .map_or_else(StageTimes::default, |s| s.stages);
    let read_s = median(&mut rt);
    let raw_bytes = w.raw_bytes();
    let mb = raw_bytes as f64 / 1e6;
    Ok(BenchResult {
        setting,
        threads,
        raw_bytes,
        stored_bytes,
        ratio: raw_bytes as f64 / stored_bytes.max(1) as f64,
        write_s,
        read_s,
        write_mb_s: mb / write_s,
        read_mb_s: mb / read_s,
        stages,
        sections,
    })
}

/// Whether two float arrays hold the same bits (NaNs and signed zeros included).
fn bits_eq<T: crate::checkpoint::shuffle::Element>(a: &[T], b: &[T]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits64() == y.to_bits64())
}

/// The CSV header of [`csv_row`].
pub const CSV_HEADER: &str = "state,setting,threads,raw_bytes,stored_bytes,ratio,write_s,write_mb_s,read_mb_s,filter_s,compress_s,checksum_s,write_calls_s,sync_s,writer_idle_s";

/// One CSV row of a result.
pub fn csv_row(state: &str, r: &BenchResult) -> String {
    let s = r.stages;
    format!(
        "{state},{},{},{},{},{:.4},{:.5},{:.1},{:.1},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5}",
        r.setting.name,
        r.threads,
        r.raw_bytes,
        r.stored_bytes,
        r.ratio,
        r.write_s,
        r.write_mb_s,
        r.read_mb_s,
        s.filter_s,
        s.compress_s,
        s.checksum_s,
        s.write_s,
        s.sync_s,
        s.writer_idle_s
    )
}

/// The compression ratio of each section with each setting (from the first thread count's
/// rows), for the sections of at least `min_bytes` raw bytes.
pub fn format_sections(results: &[BenchResult], min_bytes: u64) -> String {
    let Some(first) = results.first() else {
        return String::new();
    };
    let rows: Vec<&BenchResult> = results
        .iter()
        .filter(|r| r.threads == first.threads)
        .collect();
    let mut s = format!("{:<14} {:>12}", "section", "raw_B");
    for r in &rows {
        s += &format!("  {:>24}", r.setting.name);
    }
    s.push('\n');
    for (k, (name, raw, _)) in first.sections.iter().enumerate() {
        if *raw < min_bytes {
            continue;
        }
        s += &format!("{name:<14} {raw:>12}");
        for r in &rows {
            let stored = r.sections.get(k).map_or(0, |x| x.2);
            s += &format!("  {:>24.3}", *raw as f64 / stored.max(1) as f64);
        }
        s.push('\n');
    }
    s
}

/// A plain-text table of results. The stage columns are seconds: filter and compression summed
/// over the workers, the writer thread's checksum, write calls and waits, and the final syncs.
pub fn format_results(results: &[BenchResult]) -> String {
    let mut s = String::from(
        "setting                   thr  raw_MB  stored_MB  ratio  write_s  write_MB/s  read_MB/s | filter  compress  checksum  write  sync   idle\n",
    );
    for r in results {
        let t = r.stages;
        s += &format!(
            "{:<24}  {:>3}  {:>6.1}  {:>9.2}  {:>5.2}  {:>7.3}  {:>10.0}  {:>9.0} | {:>6.3}  {:>8.3}  {:>8.4}  {:>5.3}  {:>5.3}  {:>5.3}\n",
            r.setting.name,
            r.threads,
            r.raw_bytes as f64 / 1e6,
            r.stored_bytes as f64 / 1e6,
            r.ratio,
            r.write_s,
            r.write_mb_s,
            r.read_mb_s,
            t.filter_s,
            t.compress_s,
            t.checksum_s,
            t.write_s,
            t.sync_s,
            t.writer_idle_s
        );
    }
    s
}
