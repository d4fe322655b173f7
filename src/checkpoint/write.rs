//! Writing a checkpoint: sections cut into frames, frames filtered and compressed in parallel,
//! written in order by one writer thread while the next frames compress, then fsync and an
//! atomic rename.
//!
//! The frames of all sections form one sequence. It is processed in batches of a few frames
//! per worker: the workers filter and compress one batch (rayon, on the current pool) while
//! the writer thread writes the batch before, hashes it and asks the kernel to start writing
//! it back to disk (`sync_file_range`), so that the final `fsync` finds little left to do.
//! Memory beyond the state is two batches of compressed frames and one filter buffer per
//! worker. Frames are compressed independently with fixed parameters, so the file's bytes do
//! not depend on the number of threads.

use super::filter::{self, Filter, Predictable};
use super::shuffle;
use super::{
    bincode_config, combine_file_hash, table_checksum, temp_file_name, CheckpointError, Header,
    SectionInfo, SectionKind, FORMAT_VERSION, FRAME_RAW_BYTES, MAGIC, PREFIX_LEN, TRAILER_LEN,
};
use serde::Serialize;
use std::borrow::Cow;
use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};
use xxhash_rust::xxh3::{xxh3_64, Xxh3};

/// The named compression settings a run chooses between (job key `[checkpoint] level` for
/// periodic checkpoints, `on_stop_level` for the one written on a stop signal).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Setting {
    /// The smaller file: zstd level 1 after the filters (higher levels cost several times the
    /// time for little: docs/checkpoints.md).
    #[default]
    Small,
    /// The fastest write: zstd's fast mode, level -3 (a few per cent larger).
    Fast,
}

impl Setting {
    /// The zstd level of this setting.
    pub fn zstd_level(self) -> i32 {
        match self {
            Setting::Small => 1,
            Setting::Fast => -3,
        }
    }

    /// Its name in job files, headers and logs.
    pub fn name(self) -> &'static str {
        match self {
            Setting::Small => "small",
            Setting::Fast => "fast",
        }
    }
}

/// Compression settings for [`CheckpointWriter::write_atomic`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriteOptions {
    /// zstd level: 1..=19; negative levels are zstd's fast mode (faster, larger files); 0
    /// means 3.
    pub zstd_level: i32,
    /// 0 or 1: filter and compress in the calling thread; more: frames in parallel on the
    /// current rayon pool (size it with `ThreadPool::install`). The bytes are the same either way.
    pub threads: u32,
    /// Apply the filters: byte shuffle of float arrays, prediction of lattice fields. Off
    /// stores every section as [`Filter::None`] (for measurements).
    pub filters: bool,
}

impl WriteOptions {
    /// The options of a named setting, on the current rayon pool.
    pub fn of(setting: Setting) -> Self {
        WriteOptions {
            zstd_level: setting.zstd_level(),
            threads: rayon::current_num_threads() as u32,
            filters: true,
        }
    }
}

impl Default for WriteOptions {
    fn default() -> Self {
        Self::of(Setting::default())
    }
}

/// Where a write's time went. Filter and compression times are summed over the workers (CPU
/// seconds); the writer thread's times are wall seconds, overlapping the workers'.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StageTimes {
    /// Shuffle and prediction.
    pub filter_s: f64,
    /// zstd.
    pub compress_s: f64,
    /// xxh3 of the stored bytes.
    pub checksum_s: f64,
    /// `write` calls (into the page cache) and the start of write-back.
    pub write_s: f64,
    /// The file's fsync, the rename and the folder's fsync.
    pub sync_s: f64,
    /// Time the writer thread waited for the workers.
    pub writer_idle_s: f64,
}

/// What a write did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WriteStats {
    /// Sum of the sections' raw sizes.
    pub raw_bytes: u64,
    /// Size of the file.
    pub stored_bytes: u64,
    /// Wall time of the whole write, fsyncs included (s).
    pub seconds: f64,
    /// [`super::Checkpoint::file_hash`] of the written file (for lineage records).
    pub file_hash: u64,
    /// Where the time went.
    pub stages: StageTimes,
}

/// A float section is the concatenation of its parts (one part, or the 19 packed direction
/// arrays of a lattice).
enum Payload<'a> {
    Bytes(Cow<'a, [u8]>),
    F32(Vec<Cow<'a, [f32]>>),
    F64(Vec<Cow<'a, [f64]>>),
    F16(Vec<Cow<'a, [half::f16]>>),
}

fn parts_len<T: Clone>(parts: &[Cow<'_, [T]>]) -> usize {
    parts.iter().map(|p| p.len()).sum()
}

impl Payload<'_> {
    fn raw_len(&self) -> u64 {
        match self {
            Payload::Bytes(b) => b.len() as u64,
            Payload::F32(v) => 4 * parts_len(v) as u64,
            Payload::F64(v) => 8 * parts_len(v) as u64,
            Payload::F16(v) => 2 * parts_len(v) as u64,
        }
    }
}

struct Pending<'a> {
    name: String,
    kind: SectionKind,
    /// Lattice dimensions, for a section of lattice fields.
    lattice: Option<[usize; 3]>,
    payload: Payload<'a>,
}

/// Collects sections and writes them as one checkpoint file.
///
/// Float arrays are borrowed for `'a` (no copy).
pub struct CheckpointWriter<'a> {
    header: Header,
    sections: Vec<Pending<'a>>,
    duplicate: Option<String>,
}

impl<'a> CheckpointWriter<'a> {
    /// A writer with this header (its `format_version` is set to [`FORMAT_VERSION`]).
    pub fn new(meta: Header) -> Self {
        let mut header = meta;
        header.format_version = FORMAT_VERSION;
        CheckpointWriter {
            header,
            sections: Vec::new(),
            duplicate: None,
        }
    }

    /// The header as it will be written.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// The header, to add to it before writing.
    pub fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }

    fn push(
        &mut self,
        name: &str,
        kind: SectionKind,
        lattice: Option<[usize; 3]>,
        payload: Payload<'a>,
    ) {
        if self.duplicate.is_none() && self.sections.iter().any(|s| s.name == name) {
            self.duplicate = Some(name.to_string());
        }
        self.sections.push(Pending {
            name: name.to_string(),
            kind,
            lattice,
            payload,
        });
    }

    /// Adds a serde value, encoded now with bincode 2 (standard configuration).
    pub fn add_serde<T: Serialize + ?Sized>(
        &mut self,
        name: &str,
        value: &T,
    ) -> Result<(), CheckpointError> {
        let bytes = bincode::serde::encode_to_vec(value, bincode_config()).map_err(|e| {
            CheckpointError::Encode {
                section: name.to_string(),
                reason: e.to_string(),
            }
        })?;
        self.push(
            name,
            SectionKind::Serde,
            None,
            Payload::Bytes(Cow::Owned(bytes)),
        );
        Ok(())
    }

    /// Adds opaque bytes (borrowed).
    pub fn add_bytes(&mut self, name: &str, data: &'a [u8]) {
        self.push(
            name,
            SectionKind::Bytes,
            None,
            Payload::Bytes(Cow::Borrowed(data)),
        );
    }

    /// Adds an f32 array (borrowed); stored byte-shuffled and zstd-compressed.
    pub fn add_f32(&mut self, name: &str, data: &'a [f32]) {
        self.add_f32_parts(name, vec![data]);
    }

    /// Adds an f64 array (borrowed); stored byte-shuffled and zstd-compressed.
    pub fn add_f64(&mut self, name: &str, data: &'a [f64]) {
        self.add_f64_parts(name, vec![data]);
    }

    /// Adds the concatenation of borrowed f32 arrays as one section, stored exactly as
    /// [`CheckpointWriter::add_f32`] of the concatenated array (the same frames and bytes)
    /// without building it.
    pub fn add_f32_parts(&mut self, name: &str, parts: Vec<&'a [f32]>) {
        let parts = parts.into_iter().map(Cow::Borrowed).collect();
        self.push(name, SectionKind::F32, None, Payload::F32(parts));
    }

    /// Adds the concatenation of borrowed f64 arrays, as [`CheckpointWriter::add_f32_parts`].
    pub fn add_f64_parts(&mut self, name: &str, parts: Vec<&'a [f64]>) {
        let parts = parts.into_iter().map(Cow::Borrowed).collect();
        self.push(name, SectionKind::F64, None, Payload::F64(parts));
    }

    /// Adds lattice fields of `n` cells each (x fastest), e.g. the 19 direction arrays of the
    /// distributions, stored with the lattice filter ([`Filter::Lattice`]). Reads back with
    /// [`super::Checkpoint::read_f32`] as their concatenation.
    ///
    /// # Panics
    /// If a field does not hold `n[0] * n[1] * n[2]` values.
    pub fn add_f32_lattice(&mut self, name: &str, n: [usize; 3], fields: Vec<&'a [f32]>) {
        assert!(fields.iter().all(|f| f.len() == n[0] * n[1] * n[2]));
        let parts = fields.into_iter().map(Cow::Borrowed).collect();
        self.push(name, SectionKind::F32, Some(n), Payload::F32(parts));
    }

    /// The f64 form of [`CheckpointWriter::add_f32_lattice`].
    ///
    /// # Panics
    /// If a field does not hold `n[0] * n[1] * n[2]` values.
    pub fn add_f64_lattice(&mut self, name: &str, n: [usize; 3], fields: Vec<&'a [f64]>) {
        assert!(fields.iter().all(|f| f.len() == n[0] * n[1] * n[2]));
        let parts = fields.into_iter().map(Cow::Borrowed).collect();
        self.push(name, SectionKind::F64, Some(n), Payload::F64(parts));
    }

    /// Adds a binary16 array (borrowed); stored byte-shuffled and zstd-compressed.
    pub fn add_f16(&mut self, name: &str, data: &'a [half::f16]) {
        self.push(
            name,
            SectionKind::F16,
            None,
            Payload::F16(vec![Cow::Borrowed(data)]),
        );
    }

    /// The binary16 form of [`CheckpointWriter::add_f32_lattice`].
    ///
    /// # Panics
    /// If a field does not hold `n[0] * n[1] * n[2]` values.
    pub fn add_f16_lattice(&mut self, name: &str, n: [usize; 3], fields: Vec<&'a [half::f16]>) {
        assert!(fields.iter().all(|f| f.len() == n[0] * n[1] * n[2]));
        let parts = fields.into_iter().map(Cow::Borrowed).collect();
        self.push(name, SectionKind::F16, Some(n), Payload::F16(parts));
    }

    /// Sum of the raw sizes of the sections added so far.
    pub fn raw_bytes(&self) -> u64 {
        self.sections.iter().map(|s| s.payload.raw_len()).sum()
    }

    /// Writes the checkpoint to `path` atomically: a temporary file in the same folder
    /// (`.<name>.tmp-<pid>-<n>`), fsync, rename over `path`, fsync of the folder.
    ///
    /// On failure the temporary file is removed, `path` keeps its previous content, and the
    /// error carries `path`, the stage and the OS error.
    pub fn write_atomic(
        &self,
        path: &Path,
        opts: &WriteOptions,
    ) -> Result<WriteStats, CheckpointError> {
        let start = Instant::now();
        if let Some(section) = &self.duplicate {
            return Err(CheckpointError::DuplicateSection {
                section: section.clone(),
            });
        }
        let file_name = path
            .file_name()
            .ok_or_else(|| CheckpointError::InvalidPath {
                path: path.to_path_buf(),
            })?
            .to_string_lossy()
            .into_owned();
        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let tmp = dir.join(temp_file_name(&file_name));
        let err = |stage: &'static str| {
            let path = path.to_path_buf();
            move |source: io::Error| CheckpointError::Write {
                path,
                stage,
                source,
            }
        };
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(err("creating the temporary file"))?;
        let mut stages = StageTimes::default();
        let result = self
            .write_to(file, opts, &mut stages)
            .map_err(err("writing"));
        let (stored_bytes, file_hash) = match result {
            Ok(v) => v,
            Err(e) => {
                // Best effort: the write's own error is the one to report.
                let _ = std::fs::remove_file(&tmp);
                return Err(e);
            }
        };
        let t = Instant::now();
        if let Err(e) = std::fs::rename(&tmp, path) {
            let _ = std::fs::remove_file(&tmp);
            return Err(err("renaming the temporary file")(e));
        }
        // fsync of the folder makes the rename itself durable (POSIX leaves it in the page
        // cache otherwise). The new file is complete either way, so no cleanup is needed.
        File::open(&dir)
            .and_then(|d| d.sync_all())
            .map_err(err("syncing the folder"))?;
        stages.sync_s += t.elapsed().as_secs_f64();
        Ok(WriteStats {
            raw_bytes: self.raw_bytes(),
            stored_bytes,
            seconds: start.elapsed().as_secs_f64(),
            file_hash,
            stages,
        })
    }

    /// The frames of every section, in file order.
    fn frames(&self, opts: &WriteOptions) -> Vec<Frame<'_, 'a>> {
        let mut out = Vec::new();
        for (si, s) in self.sections.iter().enumerate() {
            let width = s.kind.width();
            match (s.lattice, opts.filters) {
                (Some(n), true) => {
                    let fields = match &s.payload {
                        Payload::F32(v) => v.len(),
                        Payload::F64(v) => v.len(),
                        Payload::F16(v) => v.len(),
                        Payload::Bytes(_) => unreachable!("lattice sections hold floats"),
                    };
                    for (field, z, planes) in
                        filter::lattice_frames(n, fields, width, FRAME_RAW_BYTES as usize)
                    {
                        out.push(Frame {
                            section: si,
                            pending: s,
                            what: FrameOf::Lattice { field, z, planes },
                        });
                    }
                }
                _ => {
                    let elems = (s.payload.raw_len() / width as u64) as usize;
                    let per = FRAME_RAW_BYTES as usize / width;
                    for k in 0..elems.div_ceil(per) {
                        out.push(Frame {
                            section: si,
                            pending: s,
                            what: FrameOf::Range {
                                lo: k * per,
                                hi: ((k + 1) * per).min(elems),
                            },
                        });
                    }
                }
            }
        }
        out
    }

    /// Writes the whole file into `file` and fsyncs it; returns (file length, file hash).
    fn write_to(
        &self,
        mut file: File,
        opts: &WriteOptions,
        stages: &mut StageTimes,
    ) -> io::Result<(u64, u64)> {
        let header_bytes = bincode::serde::encode_to_vec(&self.header, bincode_config())
            .map_err(|e| io::Error::other(e.to_string()))?;
        let mut prefix = Vec::with_capacity(PREFIX_LEN as usize + header_bytes.len() + 8);
        prefix.extend_from_slice(&MAGIC);
        prefix.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        prefix.extend_from_slice(&0u32.to_le_bytes());
        prefix.extend_from_slice(&(header_bytes.len() as u64).to_le_bytes());
        prefix.extend_from_slice(&header_bytes);
        let header_sum = xxh3_64(&prefix);
        prefix.extend_from_slice(&header_sum.to_le_bytes());
        file.write_all(&prefix)?;
        let data_start = prefix.len() as u64;

        let frames = self.frames(opts);
        let parallel = opts.threads > 1;
        let workers = if parallel {
            rayon::current_num_threads()
        } else {
            1
        };
        // Batches of about two frames of FRAME_RAW_BYTES per worker: by bytes, not by count,
        // so that small sections ride along with a large frame instead of holding a worker.
        let batch_bytes = 2 * workers.max(1) as u64 * FRAME_RAW_BYTES;
        let mut batches = Vec::new();
        let (mut start, mut acc) = (0, 0u64);
        for (k, f) in frames.iter().enumerate() {
            acc += f.raw_len();
            if acc >= batch_bytes {
                batches.push(start..k + 1);
                (start, acc) = (k + 1, 0);
            }
        }
        if start < frames.len() {
            batches.push(start..frames.len());
        }
        let filter_ns = AtomicU64::new(0);
        let compress_ns = AtomicU64::new(0);
        let level = opts.zstd_level;
        let encode = |f: &Frame<'_, 'a>, sc: &mut Scratch| -> io::Result<(usize, u64, Vec<u8>)> {
            let t = Instant::now();
            let raw = f.filtered(opts.filters, sc);
            let t1 = Instant::now();
            let raw_len = raw.len() as u64;
            let z = zstd::bulk::compress(raw, level)?;
            filter_ns.fetch_add((t1 - t).as_nanos() as u64, Ordering::Relaxed);
            compress_ns.fetch_add(t1.elapsed().as_nanos() as u64, Ordering::Relaxed);
            Ok((f.section, raw_len, z))
        };

        // The writer thread owns the file; this thread (inside the caller's rayon pool)
        // compresses. Per section it collects the stored and raw size of each frame and the
        // running checksum.
        let n = self.sections.len();
        type Batch = Vec<(usize, u64, Vec<u8>)>;
        let (tx, rx) = std::sync::mpsc::sync_channel::<Batch>(1);
        let (file, written) = std::thread::scope(|scope| -> io::Result<(File, Written)> {
            let writer = scope.spawn(move || -> io::Result<(File, Written)> {
                let mut w = Written::new(n, data_start);
                use std::os::fd::AsRawFd;
                let fd = file.as_raw_fd();
                loop {
                    let t = Instant::now();
                    let Ok(batch) = rx.recv() else { break };
                    w.idle += t.elapsed();
                    let start_off = w.offset;
                    for (si, raw_len, z) in &batch {
                        let t = Instant::now();
                        w.hashers[*si].update(z);
                        w.checksum += t.elapsed();
                        let t = Instant::now();
                        file.write_all(z)?;
                        w.write += t.elapsed();
                        w.frame_bytes[*si].push(z.len() as u64);
                        w.frame_raw[*si].push(*raw_len);
                        w.offset += z.len() as u64;
                    }
                    let t = Instant::now();
                    start_writeback(fd, start_off, w.offset - start_off);
                    w.write += t.elapsed();
                }
                Ok((file, w))
            });
            let mut result = Ok(());
            for range in batches {
                let chunk = &frames[range];
                use rayon::prelude::*;
                let out: io::Result<Batch> = if parallel {
                    chunk
                        .par_iter()
                        .map_init(Scratch::default, |sc, f| encode(f, sc))
                        .collect()
                } else {
                    let mut sc = Scratch::default();
                    chunk.iter().map(|f| encode(f, &mut sc)).collect()
                };
                match out {
                    // A send fails only when the writer stopped on an error, which join gives.
                    Ok(b) => {
                        if tx.send(b).is_err() {
                            break;
                        }
                    }
                    Err(e) => {
                        result = Err(e);
                        break;
                    }
                }
            }
            drop(tx);
            let joined = writer
                .join()
                .map_err(|_| io::Error::other("the checkpoint writer thread panicked"))?;
            result.and(joined)
        })?;
        let Written {
            mut frame_bytes,
            mut frame_raw,
            hashers,
            offset,
            ..
        } = written;
        stages.checksum_s = written.checksum.as_secs_f64();
        stages.write_s = written.write.as_secs_f64();
        stages.writer_idle_s = written.idle.as_secs_f64();
        let mut file = file;

        let mut table = Vec::with_capacity(n);
        let mut at = data_start;
        for (i, s) in self.sections.iter().enumerate() {
            let stored_bytes = frame_bytes[i].iter().sum();
            let filter = match (opts.filters, s.kind, s.lattice) {
                (false, ..) | (true, SectionKind::Serde | SectionKind::Bytes, _) => Filter::None,
                (true, _, Some(n)) => Filter::Lattice {
                    n: n.map(|v| v as u64),
                },
                (true, _, None) => Filter::Shuffle,
            };
            table.push(SectionInfo {
                name: s.name.clone(),
                kind: s.kind,
                filter,
                raw_bytes: s.payload.raw_len(),
                stored_bytes,
                offset: at,
                checksum: hashers[i].digest(),
                frame_bytes: std::mem::take(&mut frame_bytes[i]),
                frame_raw: std::mem::take(&mut frame_raw[i]),
            });
            at += stored_bytes;
        }
        debug_assert_eq!(at, offset);

        let table_bytes = bincode::serde::encode_to_vec(&table, bincode_config())
            .map_err(|e| io::Error::other(e.to_string()))?;
        let table_offset = offset;
        let table_len = table_bytes.len() as u64;
        let table_sum = table_checksum(&table_bytes, table_offset, table_len);
        let mut tail = table_bytes;
        tail.extend_from_slice(&table_offset.to_le_bytes());
        tail.extend_from_slice(&table_len.to_le_bytes());
        tail.extend_from_slice(&table_sum.to_le_bytes());
        tail.extend_from_slice(&super::END_MAGIC);
        file.write_all(&tail)?;
        let t = Instant::now();
        file.sync_all()?;
        stages.sync_s += t.elapsed().as_secs_f64();
        stages.filter_s = filter_ns.load(Ordering::Relaxed) as f64 * 1e-9;
        stages.compress_s = compress_ns.load(Ordering::Relaxed) as f64 * 1e-9;
        Ok((
            table_offset + table_len + TRAILER_LEN,
            combine_file_hash(header_sum, table_sum),
        ))
    }
}

/// What the writer thread did.
struct Written {
    frame_bytes: Vec<Vec<u64>>,
    frame_raw: Vec<Vec<u64>>,
    hashers: Vec<Xxh3>,
    offset: u64,
    checksum: Duration,
    write: Duration,
    idle: Duration,
}

impl Written {
    fn new(sections: usize, offset: u64) -> Self {
        Written {
            frame_bytes: vec![Vec::new(); sections],
            frame_raw: vec![Vec::new(); sections],
            hashers: (0..sections).map(|_| Xxh3::new()).collect(),
            offset,
            checksum: Duration::ZERO,
            write: Duration::ZERO,
            idle: Duration::ZERO,
        }
    }
}

/// Asks the kernel to start writing these bytes back to disk now, without waiting, so the
/// final fsync overlaps with the compression of later frames. Only a hint: a failure is
/// harmless, the fsync still makes the file durable.
fn start_writeback(fd: std::os::fd::RawFd, offset: u64, len: u64) {
    #[cfg(target_os = "linux")]
    // SAFETY: sync_file_range reads no memory of ours; fd is a file this writer owns.
    unsafe {
        libc::sync_file_range(
            fd,
            offset as libc::off64_t,
            len as libc::off64_t,
            libc::SYNC_FILE_RANGE_WRITE,
        );
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (fd, offset, len);
}

/// What one frame holds.
enum FrameOf {
    /// Elements `lo..hi` of the section's concatenated parts.
    Range { lo: usize, hi: usize },
    /// Planes `z..z + planes` of lattice field `field`.
    Lattice {
        field: usize,
        z: usize,
        planes: usize,
    },
}

struct Frame<'w, 'a> {
    section: usize,
    pending: &'w Pending<'a>,
    what: FrameOf,
}

/// A worker's buffers, reused across frames.
#[derive(Default)]
struct Scratch {
    out: Vec<u8>,
    gather32: Vec<f32>,
    gather64: Vec<f64>,
    gather16: Vec<half::f16>,
}

impl Frame<'_, '_> {
    /// Raw bytes of the frame.
    fn raw_len(&self) -> u64 {
        let width = self.pending.kind.width() as u64;
        match self.what {
            FrameOf::Range { lo, hi } => (hi - lo) as u64 * width,
            FrameOf::Lattice { planes, .. } => {
                let n = self
                    .pending
                    .lattice
                    .expect("a lattice frame has dimensions");
                (planes * n[0] * n[1]) as u64 * width
            }
        }
    }

    /// The frame's bytes after its filter (borrowed from the section where no filter applies).
    fn filtered<'s>(&'s self, filters: bool, sc: &'s mut Scratch) -> &'s [u8] {
        let p = self.pending;
        match (&p.payload, &self.what) {
            (Payload::Bytes(b), FrameOf::Range { lo, hi }) => &b[*lo..*hi],
            (Payload::F32(parts), FrameOf::Range { lo, hi }) => {
                let data = gather(parts, *lo, *hi, &mut sc.gather32);
                encode_floats(data, filters, &mut sc.out);
                &sc.out
            }
            (Payload::F64(parts), FrameOf::Range { lo, hi }) => {
                let data = gather(parts, *lo, *hi, &mut sc.gather64);
                encode_floats(data, filters, &mut sc.out);
                &sc.out
            }
            (Payload::F16(parts), FrameOf::Range { lo, hi }) => {
                let data = gather(parts, *lo, *hi, &mut sc.gather16);
                encode_floats(data, filters, &mut sc.out);
                &sc.out
            }
            (Payload::F16(parts), FrameOf::Lattice { field, z, planes }) => {
                lattice_frame(&parts[*field], p.lattice, *z, *planes, sc)
            }
            (Payload::F32(parts), FrameOf::Lattice { field, z, planes }) => {
                lattice_frame(&parts[*field], p.lattice, *z, *planes, sc)
            }
            (Payload::F64(parts), FrameOf::Lattice { field, z, planes }) => {
                lattice_frame(&parts[*field], p.lattice, *z, *planes, sc)
            }
            (Payload::Bytes(_), FrameOf::Lattice { .. }) => {
                unreachable!("lattice sections hold floats")
            }
        }
    }
}

fn lattice_frame<'s, T: Predictable>(
    field: &[T],
    n: Option<[usize; 3]>,
    z: usize,
    planes: usize,
    sc: &'s mut Scratch,
) -> &'s [u8] {
    let n = n.expect("a lattice frame has dimensions");
    let plane = n[0] * n[1];
    T::encode_frame(
        &field[z * plane..(z + planes) * plane],
        n[0],
        n[1],
        &mut sc.out,
    );
    &sc.out
}

/// Elements `lo..hi` of the concatenation of `parts`: borrowed when they lie in one part,
/// gathered into `buf` when the range spans parts.
fn gather<'s, T: Copy>(
    parts: &'s [Cow<'_, [T]>],
    lo: usize,
    hi: usize,
    buf: &'s mut Vec<T>,
) -> &'s [T] {
    let mut start = 0;
    for (i, p) in parts.iter().enumerate() {
        if lo < start + p.len() {
            if hi <= start + p.len() {
                return &p[lo - start..hi - start];
            }
            buf.clear();
            let mut s = start;
            for q in &parts[i..] {
                if s >= hi {
                    break;
                }
                buf.extend_from_slice(&q[lo.max(s) - s..(hi - s).min(q.len())]);
                s += q.len();
            }
            return buf;
        }
        start += p.len();
    }
    &[]
}

/// Float bytes, shuffled per block of [`shuffle::BLOCK_ELEMS`] (filters on) or plain.
fn encode_floats<T: shuffle::Element>(data: &[T], filters: bool, out: &mut Vec<u8>) {
    out.clear();
    out.resize(data.len() * T::WIDTH, 0);
    for (chunk, dst) in data
        .chunks(shuffle::BLOCK_ELEMS)
        .zip(out.chunks_mut(shuffle::BLOCK_ELEMS * T::WIDTH))
    {
        shuffle::encode_block(chunk, filters, dst);
    }
}
