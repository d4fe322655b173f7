//! The checkpoint file format: a versioned header, named sections, byte shuffle + zstd, a
//! checksum per section, and atomic writes (docs/design.md, "Checkpoints").
//!
//! The container is generic: it knows sections, not physics. The runner maps the simulation
//! state onto sections (one per state component: `serde` sections encoded with bincode 2,
//! float arrays stored byte-shuffled and zstd-compressed), and reads them back by name.
//!
//! # Layout (all integers little-endian)
//!
//! ```text
//! magic      8 bytes  "LBDEMCKP"
//! version    u32      FORMAT_VERSION of the writer
//! flags      u32      0 (reserved)
//! header_len u64
//! header     header_len bytes, bincode of `Header`
//! hdr_sum    u64      xxh3-64 of every byte above (magic .. header)
//! payloads   section 0 stored bytes, section 1, ... (contiguous, in table order); each
//!            section is one or more zstd frames of FRAME_RAW_BYTES raw bytes
//! table      bincode of `Vec<SectionInfo>`: name, kind, sizes, offset, frame sizes,
//!            xxh3-64 of the stored bytes
//! trailer    table_offset u64, table_len u64, table_sum u64, end magic "LBDEMEND"
//!            (table_sum = xxh3-64 of table bytes ++ table_offset ++ table_len)
//! ```
//!
//! Every byte of the file is covered: the prefix and header by `hdr_sum`, the table and the
//! trailer offsets by `table_sum`, the payloads by their section checksums, the layout by the
//! requirement that sections tile the space between header and table exactly and that the
//! trailer ends the file. A flipped byte or a truncation anywhere is therefore an error, never
//! a silently wrong load: [`Checkpoint::open`] checks the header, table and layout, and every
//! `read_*` checks the section's checksum before decoding it ([`Checkpoint::verify`] checks all).
//!
//! The prefix (magic, version, flags, header length, header, header checksum) keeps this shape
//! in every future version, so an older reader can say "written by a newer lbdem" rather than
//! "corrupt".
//!
//! # Writing
//!
//! [`CheckpointWriter`] borrows the arrays it is given (no copy). Each section is cut into
//! frames of [`FRAME_RAW_BYTES`]; each frame is streamed through the shuffle (in blocks of
//! [`shuffle::BLOCK_ELEMS`] elements) into its own zstd frame, frames in parallel on the
//! current rayon pool. Peak memory is the state itself plus the compressed bytes of one
//! section plus a block per worker. Since frames are compressed independently with fixed
//! parameters, the file is byte-identical for any thread count, and reads decompress frames
//! in parallel as well. The write is atomic (temporary file in the same folder, fsync, rename, fsync of the folder): a crash at any
//! instant leaves the previous checkpoint in place, and a failed write removes its temporary
//! file and returns the path and the OS error.
//!
//! # Example
//!
//! ```
//! use lbdem::checkpoint::{checkpoint_file_name, newest_valid, prune, Checkpoint,
//!     CheckpointWriter, Header, WriteOptions};
//! # let dir = tempfile::tempdir().unwrap();
//! # let dir = dir.path();
//! let f = vec![0.0f32; 19 * 1000]; // distributions
//! let mut header = Header::new("demo", 10, 0.5);
//! header.job_text = "name = \"demo\"".into();
//! let mut w = CheckpointWriter::new(header);
//! w.add_f32("lbm.f", &f);
//! w.add_serde("clock", &(10u64, 0.5f64))?;
//! let stats = w.write_atomic(&dir.join(checkpoint_file_name(10)), &WriteOptions::default())?;
//! prune(dir, 3)?;
//!
//! let (path, c) = newest_valid(dir)?.expect("just written");
//! assert_eq!(c.file_hash(), stats.file_hash);
//! assert_eq!(c.read_f32("lbm.f")?, f);
//! let clock: (u64, f64) = c.read_serde("clock")?;
//! # assert_eq!(clock, (10, 0.5));
//! # let _ = (path, Checkpoint::open);
//! # Ok::<(), lbdem::checkpoint::CheckpointError>(())
//! ```

mod folder;
mod hash;
pub mod shuffle;
pub mod state;

pub use folder::{
    checkpoint_file_name, is_temp_file_name, list_checkpoints, newest_valid, newest_valid_report,
    parse_checkpoint_file_name, prune, CheckpointSlot, NewestValid, PruneReport, FINAL_FILE_NAME,
};
pub use hash::StateHasher;

use serde::{de::DeserializeOwned, Deserialize, Serialize};
use std::borrow::Cow;
use std::fs::File;
use std::io::{self, BufWriter, Read, Write};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::time::Instant;
use xxhash_rust::xxh3::{xxh3_64, Xxh3};

/// Version of the layout and of the header written by this build. Bump it when either changes.
pub const FORMAT_VERSION: u32 = 1;
/// First eight bytes of every checkpoint.
pub const MAGIC: [u8; 8] = *b"LBDEMCKP";
/// Last eight bytes of every complete checkpoint.
pub const END_MAGIC: [u8; 8] = *b"LBDEMEND";

const PREFIX_LEN: u64 = 8 + 4 + 4 + 8;
const TRAILER_LEN: u64 = 8 + 8 + 8 + 8;
/// Sanity bound on the header and the table (they hold names, metadata and the job text).
const MAX_META_LEN: u64 = 256 << 20;
/// Raw bytes per zstd frame. Sections are cut into frames of this size (a whole number of
/// shuffle blocks) that are compressed and decompressed independently, in parallel, so the
/// file is identical for any thread count and reads scale with cores too.
pub const FRAME_RAW_BYTES: u64 = 16 << 20;
/// Buffer between the encoder and the file.
const WRITE_BUFFER: usize = 1 << 20;

fn bincode_config() -> bincode::config::Configuration {
    bincode::config::standard()
}

pub use crate::sim::Lineage;

/// Metadata at the front of every checkpoint, readable without decoding any section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Layout version; [`CheckpointWriter::new`] sets it to [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Version of the lbdem crate that wrote the file.
    pub software_version: String,
    /// Job (run folder) name.
    pub job_name: String,
    /// Fluid step (or DEM step in a dry job) of the state.
    pub step: u64,
    /// Simulated time of this job, counted from its start (s).
    pub time_s: f64,
    /// Simulated time along the whole lineage: the parent's lineage time at the fork plus `time_s`.
    pub lineage_time_s: f64,
    /// Wall-clock creation time, unix seconds.
    pub created_unix_s: u64,
    /// The checkpoint this job was forked from, if any.
    pub lineage: Option<Lineage>,
    /// The resolved job file (TOML text).
    pub job_text: String,
    /// Hash of all evolving state in a fixed order, computed by the runner.
    pub state_hash: u64,
    /// Free-form key/value pairs for `lbdem inspect` (grid, precision, counts...).
    pub extra: Vec<(String, String)>,
}

impl Header {
    /// A header with the given identity, the current wall-clock time, no lineage, empty job
    /// text, zero state hash and no extras; fill the public fields in as needed.
    pub fn new(job_name: &str, step: u64, time_s: f64) -> Self {
        let created_unix_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        Header {
            format_version: FORMAT_VERSION,
            software_version: env!("CARGO_PKG_VERSION").to_string(),
            job_name: job_name.to_string(),
            step,
            time_s,
            lineage_time_s: time_s,
            created_unix_s,
            lineage: None,
            job_text: String::new(),
            state_hash: 0,
            extra: Vec::new(),
        }
    }

    /// The value of an `extra` key.
    pub fn extra(&self, key: &str) -> Option<&str> {
        self.extra
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

/// How a section's bytes are to be interpreted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum SectionKind {
    /// A bincode-2 (serde) encoded value.
    Serde,
    /// Opaque bytes.
    Bytes,
    /// A little-endian f32 array.
    F32,
    /// A little-endian f64 array.
    F64,
}

impl SectionKind {
    /// Element width in bytes (1 for byte-oriented kinds).
    pub fn width(self) -> usize {
        match self {
            SectionKind::Serde | SectionKind::Bytes => 1,
            SectionKind::F32 => 4,
            SectionKind::F64 => 8,
        }
    }
}

/// One entry of the section table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SectionInfo {
    /// Unique name within the file.
    pub name: String,
    /// Interpretation of the raw bytes.
    pub kind: SectionKind,
    /// Whether float bytes were shuffled (per block of [`shuffle::BLOCK_ELEMS`] elements).
    pub shuffled: bool,
    /// Size before compression.
    pub raw_bytes: u64,
    /// Size in the file (one zstd frame).
    pub stored_bytes: u64,
    /// Offset of the stored bytes from the start of the file.
    pub offset: u64,
    /// xxh3-64 of the stored bytes.
    pub checksum: u64,
    /// Stored size of each zstd frame; frame `k` holds raw bytes
    /// `[k * FRAME_RAW_BYTES, (k + 1) * FRAME_RAW_BYTES)` (the last one may be shorter).
    pub frame_bytes: Vec<u64>,
}

impl SectionInfo {
    /// raw / stored (1.0 for an empty section).
    pub fn compression_ratio(&self) -> f64 {
        if self.stored_bytes == 0 {
            1.0
        } else {
            self.raw_bytes as f64 / self.stored_bytes as f64
        }
    }
}

/// Errors of reading and writing checkpoints. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// The file could not be opened or read.
    #[error("cannot read checkpoint {path}: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    /// Writing failed; the previous checkpoint (if any) is untouched and no temporary file remains.
    #[error(
        "cannot write checkpoint {path} ({stage}): {source}; the previous checkpoint is intact"
    )]
    Write {
        path: PathBuf,
        stage: &'static str,
        #[source]
        source: io::Error,
    },
    /// The file does not start with the checkpoint magic bytes.
    #[error("{path} is not an lbdem checkpoint (wrong magic bytes)")]
    NotACheckpoint { path: PathBuf },
    /// Written by a format version this build cannot read.
    #[error("{path} has checkpoint format version {found}; this lbdem reads version {supported} (use the lbdem version that wrote it, {writer})")]
    UnsupportedVersion {
        path: PathBuf,
        found: u32,
        supported: u32,
        writer: String,
    },
    /// The file ends early (an interrupted write or a copy that did not finish).
    #[error("{path} is truncated: {reason}")]
    Truncated { path: PathBuf, reason: String },
    /// A checksum or a structural check failed.
    #[error("{path} is corrupt: {reason}")]
    Corrupt { path: PathBuf, reason: String },
    /// A section's checksum does not match its bytes.
    #[error("{path} is corrupt: checksum of section '{section}' does not match")]
    SectionChecksum { path: PathBuf, section: String },
    /// No section of that name.
    #[error("{path} has no section '{section}'")]
    NoSuchSection { path: PathBuf, section: String },
    /// The section exists with another kind.
    #[error("section '{section}' of {path} is {found:?}, not {expected:?}")]
    WrongKind {
        path: PathBuf,
        section: String,
        expected: SectionKind,
        found: SectionKind,
    },
    /// A serde value could not be encoded.
    #[error("cannot encode section '{section}': {reason}")]
    Encode { section: String, reason: String },
    /// A section name was added twice to one writer.
    #[error("section '{section}' was added twice")]
    DuplicateSection { section: String },
    /// The target path has no file name.
    #[error("invalid checkpoint path {path}")]
    InvalidPath { path: PathBuf },
    /// Listing a checkpoint folder failed.
    #[error("cannot list checkpoint folder {path}: {source}")]
    ListDir {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
}

/// Compression settings for [`CheckpointWriter::write_atomic`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriteOptions {
    /// zstd level: 1..=19 (3, zstd's default, balances speed and size); negative levels are
    /// zstd's fast mode (faster, larger files); 0 means 3.
    pub zstd_level: i32,
    /// 0 or 1: compress in the calling thread; more: compress the frames of a section in
    /// parallel on the current rayon pool (size it with `ThreadPool::install`). The output is
    /// the same bytes either way.
    pub threads: u32,
    /// Byte-shuffle float arrays before compression.
    pub shuffle: bool,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions {
            zstd_level: 3,
            threads: rayon::current_num_threads() as u32,
            shuffle: true,
        }
    }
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
    /// [`Checkpoint::file_hash`] of the written file (for lineage records).
    pub file_hash: u64,
}

/// A float section is the concatenation of its parts (one part, or the 19 packed direction
/// arrays of a padded lattice).
enum Payload<'a> {
    Bytes(Cow<'a, [u8]>),
    F32(Vec<Cow<'a, [f32]>>),
    F64(Vec<Cow<'a, [f64]>>),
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
        }
    }
}

struct Pending<'a> {
    name: String,
    kind: SectionKind,
    payload: Payload<'a>,
}

/// Collects sections and writes them as one checkpoint file.
///
/// Float arrays are borrowed for `'a` (no copy); use the `_owned` variants for temporaries.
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

    fn push(&mut self, name: &str, kind: SectionKind, payload: Payload<'a>) {
        if self.duplicate.is_none() && self.sections.iter().any(|s| s.name == name) {
            self.duplicate = Some(name.to_string());
        }
        self.sections.push(Pending {
            name: name.to_string(),
            kind,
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
        self.push(name, SectionKind::Serde, Payload::Bytes(Cow::Owned(bytes)));
        Ok(())
    }

    /// Adds opaque bytes (borrowed).
    pub fn add_bytes(&mut self, name: &str, data: &'a [u8]) {
        self.push(
            name,
            SectionKind::Bytes,
            Payload::Bytes(Cow::Borrowed(data)),
        );
    }

    /// Adds an f32 array (borrowed); stored byte-shuffled (if enabled) and zstd-compressed.
    pub fn add_f32(&mut self, name: &str, data: &'a [f32]) {
        self.add_f32_parts(name, vec![data]);
    }

    /// Adds an f64 array (borrowed); stored byte-shuffled (if enabled) and zstd-compressed.
    pub fn add_f64(&mut self, name: &str, data: &'a [f64]) {
        self.add_f64_parts(name, vec![data]);
    }

    /// Adds the concatenation of borrowed f32 arrays as one section, stored exactly as
    /// [`CheckpointWriter::add_f32`] of the concatenated array (the same frames and bytes)
    /// without building it.
    pub fn add_f32_parts(&mut self, name: &str, parts: Vec<&'a [f32]>) {
        let parts = parts.into_iter().map(Cow::Borrowed).collect();
        self.push(name, SectionKind::F32, Payload::F32(parts));
    }

    /// Adds the concatenation of borrowed f64 arrays, as [`CheckpointWriter::add_f32_parts`].
    pub fn add_f64_parts(&mut self, name: &str, parts: Vec<&'a [f64]>) {
        let parts = parts.into_iter().map(Cow::Borrowed).collect();
        self.push(name, SectionKind::F64, Payload::F64(parts));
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
        let result = self.write_to(file, opts).map_err(err("writing"));
        let (stored_bytes, file_hash) = match result {
            Ok(v) => v,
            Err(e) => {
                // Best effort: the write's own error is the one to report.
                let _ = std::fs::remove_file(&tmp);
                return Err(e);
            }
        };
        if let Err(e) = std::fs::rename(&tmp, path) {
            let _ = std::fs::remove_file(&tmp);
            return Err(err("renaming the temporary file")(e));
        }
        // fsync of the folder makes the rename itself durable (POSIX leaves it in the page
        // cache otherwise). The new file is complete either way, so no cleanup is needed.
        File::open(&dir)
            .and_then(|d| d.sync_all())
            .map_err(err("syncing the folder"))?;
        Ok(WriteStats {
            raw_bytes: self.raw_bytes(),
            stored_bytes,
            seconds: start.elapsed().as_secs_f64(),
            file_hash,
        })
    }

    /// Writes the whole file into `file` and fsyncs it; returns (file length, file hash).
    fn write_to(&self, file: File, opts: &WriteOptions) -> io::Result<(u64, u64)> {
        let mut out = BufWriter::with_capacity(WRITE_BUFFER, file);
        let header_bytes = bincode::serde::encode_to_vec(&self.header, bincode_config())
            .map_err(|e| io::Error::other(e.to_string()))?;
        let mut prefix = Vec::with_capacity(PREFIX_LEN as usize + header_bytes.len());
        prefix.extend_from_slice(&MAGIC);
        prefix.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        prefix.extend_from_slice(&0u32.to_le_bytes());
        prefix.extend_from_slice(&(header_bytes.len() as u64).to_le_bytes());
        prefix.extend_from_slice(&header_bytes);
        let header_sum = xxh3_64(&prefix);
        out.write_all(&prefix)?;
        out.write_all(&header_sum.to_le_bytes())?;
        let mut offset = prefix.len() as u64 + 8;

        let mut table = Vec::with_capacity(self.sections.len());
        for s in &self.sections {
            let raw_bytes = s.payload.raw_len();
            let shuffled = opts.shuffle && matches!(s.kind, SectionKind::F32 | SectionKind::F64);
            let level = opts.zstd_level;
            let parallel = opts.threads > 1;
            let frames = match &s.payload {
                Payload::Bytes(b) => compress_frames(b, parallel, |c| compress(c, level))?,
                Payload::F32(v) => {
                    compress_float_frames(v, parallel, |c| compress_floats(c, shuffled, level))?
                }
                Payload::F64(v) => {
                    compress_float_frames(v, parallel, |c| compress_floats(c, shuffled, level))?
                }
            };
            let mut hasher = Xxh3::new();
            let mut frame_bytes = Vec::with_capacity(frames.len());
            for f in &frames {
                out.write_all(f)?;
                hasher.update(f);
                frame_bytes.push(f.len() as u64);
            }
            let stored_bytes = frame_bytes.iter().sum();
            drop(frames);
            table.push(SectionInfo {
                name: s.name.clone(),
                kind: s.kind,
                shuffled,
                raw_bytes,
                stored_bytes,
                offset,
                checksum: hasher.digest(),
                frame_bytes,
            });
            offset += stored_bytes;
        }

        let table_bytes = bincode::serde::encode_to_vec(&table, bincode_config())
            .map_err(|e| io::Error::other(e.to_string()))?;
        let table_offset = offset;
        let table_len = table_bytes.len() as u64;
        let table_sum = table_checksum(&table_bytes, table_offset, table_len);
        out.write_all(&table_bytes)?;
        out.write_all(&table_offset.to_le_bytes())?;
        out.write_all(&table_len.to_le_bytes())?;
        out.write_all(&table_sum.to_le_bytes())?;
        out.write_all(&END_MAGIC)?;
        let file = out.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        Ok((
            table_offset + table_len + TRAILER_LEN,
            combine_file_hash(header_sum, table_sum),
        ))
    }
}

/// Elements of width `width` per frame.
fn frame_elems(width: usize) -> usize {
    FRAME_RAW_BYTES as usize / width
}

/// Cuts `data` into frames of [`FRAME_RAW_BYTES`] and compresses each with `f`, in parallel on
/// the current rayon pool when `parallel`. Output order is frame order either way.
fn compress_frames<T: Sync>(
    data: &[T],
    parallel: bool,
    f: impl Fn(&[T]) -> io::Result<Vec<u8>> + Sync,
) -> io::Result<Vec<Vec<u8>>> {
    use rayon::prelude::*;
    let per = frame_elems(std::mem::size_of::<T>());
    if parallel {
        data.par_chunks(per).map(&f).collect()
    } else {
        data.chunks(per).map(&f).collect()
    }
}

/// [`compress_frames`] over the concatenation of `parts`: the frames are cut at the same
/// offsets as for one array, a frame inside one part is compressed from it in place, and a
/// frame that spans parts is gathered into a copy of one frame first (at most one such copy
/// per worker at a time).
fn compress_float_frames<T: Copy + Sync + Send>(
    parts: &[Cow<'_, [T]>],
    parallel: bool,
    f: impl Fn(&[T]) -> io::Result<Vec<u8>> + Sync,
) -> io::Result<Vec<Vec<u8>>> {
    use rayon::prelude::*;
    if let [one] = parts {
        return compress_frames(one, parallel, f);
    }
    let per = frame_elems(std::mem::size_of::<T>());
    let total = parts_len(parts);
    let starts: Vec<usize> = parts
        .iter()
        .scan(0, |acc, p| {
            let s = *acc;
            *acc += p.len();
            Some(s)
        })
        .collect();
    let frame = |k: usize| -> io::Result<Vec<u8>> {
        let (lo, hi) = (k * per, ((k + 1) * per).min(total));
        // The part holding `lo` (the last part starting at or before it).
        let first = starts.partition_point(|&s| s <= lo) - 1;
        let off = lo - starts[first];
        if off + (hi - lo) <= parts[first].len() {
            return f(&parts[first][off..off + (hi - lo)]);
        }
        let mut buf = Vec::with_capacity(hi - lo);
        for (p, &s) in parts[first..].iter().zip(&starts[first..]) {
            if s >= hi {
                break;
            }
            buf.extend_from_slice(&p[lo.max(s) - s..(hi - s).min(p.len())]);
        }
        f(&buf)
    };
    let n = total.div_ceil(per);
    if parallel {
        (0..n).into_par_iter().map(frame).collect()
    } else {
        (0..n).map(frame).collect()
    }
}

/// One zstd frame of `bytes`.
fn compress(bytes: &[u8], level: i32) -> io::Result<Vec<u8>> {
    zstd::bulk::compress(bytes, level)
}

/// One zstd frame of float data, streamed through the shuffle in blocks of
/// [`shuffle::BLOCK_ELEMS`] so the shuffled copy never exceeds one block.
fn compress_floats<T: shuffle::Element>(
    data: &[T],
    shuffled: bool,
    level: i32,
) -> io::Result<Vec<u8>> {
    let raw = (data.len() * T::WIDTH) as u64;
    let mut enc = zstd::stream::write::Encoder::new(Vec::new(), level)?;
    enc.set_pledged_src_size(Some(raw))?;
    let mut block = Vec::new();
    for chunk in data.chunks(shuffle::BLOCK_ELEMS) {
        block.clear();
        block.resize(chunk.len() * T::WIDTH, 0);
        shuffle::encode_block(chunk, shuffled, &mut block);
        enc.write_all(&block)?;
    }
    enc.finish()
}

fn table_checksum(table: &[u8], offset: u64, len: u64) -> u64 {
    let mut h = Xxh3::new();
    h.update(table);
    h.update(&offset.to_le_bytes());
    h.update(&len.to_le_bytes());
    h.digest()
}

fn combine_file_hash(header_sum: u64, table_sum: u64) -> u64 {
    let mut bytes = [0u8; 16];
    bytes[..8].copy_from_slice(&header_sum.to_le_bytes());
    bytes[8..].copy_from_slice(&table_sum.to_le_bytes());
    xxh3_64(&bytes)
}

fn temp_file_name(target: &str) -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    format!(".{target}.tmp-{}-{n}", std::process::id())
}

/// An opened checkpoint: header and section table are read and checked; sections are read on
/// demand (each `read_*` checks the section checksum first).
#[derive(Debug)]
pub struct Checkpoint {
    path: PathBuf,
    file: File,
    header: Header,
    sections: Vec<SectionInfo>,
    file_len: u64,
    file_hash: u64,
}

impl Checkpoint {
    /// Opens `path`, checks magic, version, header checksum, trailer, table checksum and layout.
    pub fn open(path: &Path) -> Result<Self, CheckpointError> {
        let p = path.to_path_buf();
        let read_err = |source| CheckpointError::Read {
            path: p.clone(),
            source,
        };
        let truncated = |reason: String| CheckpointError::Truncated {
            path: p.clone(),
            reason,
        };
        let corrupt = |reason: String| CheckpointError::Corrupt {
            path: p.clone(),
            reason,
        };
        let file = File::open(path).map_err(read_err)?;
        let file_len = file.metadata().map_err(read_err)?.len();
        let read_at = |off: u64, len: u64| -> Result<Vec<u8>, CheckpointError> {
            let mut buf = vec![0u8; len as usize];
            file.read_exact_at(&mut buf, off).map_err(read_err)?;
            Ok(buf)
        };

        if file_len < 8 {
            return Err(truncated(format!(
                "{file_len} bytes, shorter than the magic"
            )));
        }
        let magic = read_at(0, 8)?;
        if magic != MAGIC {
            return Err(CheckpointError::NotACheckpoint { path: p.clone() });
        }
        if file_len < PREFIX_LEN + 8 + TRAILER_LEN {
            return Err(truncated(format!(
                "{file_len} bytes, shorter than the fixed fields"
            )));
        }
        let prefix = read_at(0, PREFIX_LEN)?;
        let version = u32::from_le_bytes(prefix[8..12].try_into().expect("4 bytes"));
        let header_len = u64::from_le_bytes(prefix[16..24].try_into().expect("8 bytes"));
        if header_len > MAX_META_LEN || PREFIX_LEN + header_len + 8 + TRAILER_LEN > file_len {
            return Err(truncated(format!(
                "header length {header_len} does not fit in {file_len} bytes"
            )));
        }
        let head = read_at(0, PREFIX_LEN + header_len + 8)?;
        let split = (PREFIX_LEN + header_len) as usize;
        let header_sum = u64::from_le_bytes(head[split..].try_into().expect("8 bytes"));
        if xxh3_64(&head[..split]) != header_sum {
            return Err(corrupt("header checksum does not match".into()));
        }
        let header_bytes = &head[PREFIX_LEN as usize..split];
        if version != FORMAT_VERSION {
            // Try to name the writer for the message; a newer header may not decode.
            let writer =
                bincode::serde::decode_from_slice::<Header, _>(header_bytes, bincode_config())
                    .map(|(h, _)| format!("lbdem {}", h.software_version))
                    .unwrap_or_else(|_| "a different lbdem".to_string());
            return Err(CheckpointError::UnsupportedVersion {
                path: p.clone(),
                found: version,
                supported: FORMAT_VERSION,
                writer,
            });
        }
        let header = decode_exact::<Header>(header_bytes)
            .map_err(|e| corrupt(format!("header does not decode: {e}")))?;

        let trailer = read_at(file_len - TRAILER_LEN, TRAILER_LEN)?;
        let word = |i: usize| u64::from_le_bytes(trailer[8 * i..8 * i + 8].try_into().expect("8"));
        if trailer[24..32] != END_MAGIC {
            return Err(truncated(
                "no end marker (the write did not finish or the file was cut)".into(),
            ));
        }
        let (table_offset, table_len, table_sum) = (word(0), word(1), word(2));
        let data_start = PREFIX_LEN + header_len + 8;
        if table_len > MAX_META_LEN
            || table_offset < data_start
            || table_offset
                .checked_add(table_len)
                .and_then(|x| x.checked_add(TRAILER_LEN))
                != Some(file_len)
        {
            return Err(corrupt(format!(
                "table at {table_offset} (+{table_len}) does not end a file of {file_len} bytes"
            )));
        }
        let table_bytes = read_at(table_offset, table_len)?;
        if table_checksum(&table_bytes, table_offset, table_len) != table_sum {
            return Err(corrupt("section table checksum does not match".into()));
        }
        let sections = decode_exact::<Vec<SectionInfo>>(&table_bytes)
            .map_err(|e| corrupt(format!("section table does not decode: {e}")))?;
        let mut expect = data_start;
        for (i, s) in sections.iter().enumerate() {
            if s.offset != expect {
                return Err(corrupt(format!(
                    "section '{}' is not where the table says",
                    s.name
                )));
            }
            if s.raw_bytes % s.kind.width() as u64 != 0 {
                return Err(corrupt(format!(
                    "section '{}' has a partial element",
                    s.name
                )));
            }
            let frames = s.raw_bytes.div_ceil(FRAME_RAW_BYTES);
            if s.frame_bytes.len() as u64 != frames
                || s.frame_bytes
                    .iter()
                    .try_fold(0u64, |a, &b| a.checked_add(b))
                    != Some(s.stored_bytes)
            {
                return Err(corrupt(format!(
                    "section '{}' has an inconsistent frame list",
                    s.name
                )));
            }
            if sections[..i].iter().any(|o| o.name == s.name) {
                return Err(corrupt(format!("section '{}' appears twice", s.name)));
            }
            expect = s
                .offset
                .checked_add(s.stored_bytes)
                .ok_or_else(|| corrupt("section sizes overflow".into()))?;
        }
        if expect != table_offset {
            return Err(corrupt(
                "sections do not fill the space before the table".into(),
            ));
        }
        Ok(Checkpoint {
            path: p.clone(),
            file,
            header,
            sections,
            file_len,
            file_hash: combine_file_hash(header_sum, table_sum),
        })
    }

    /// The path it was opened from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The header.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// The section table, in file order.
    pub fn sections(&self) -> &[SectionInfo] {
        &self.sections
    }

    /// The section of that name.
    pub fn section(&self, name: &str) -> Option<&SectionInfo> {
        self.sections.iter().find(|s| s.name == name)
    }

    /// File size in bytes.
    pub fn file_len(&self) -> u64 {
        self.file_len
    }

    /// Identity of the file for lineage: xxh3-64 over the header and table checksums, which
    /// cover the header, every section checksum and thus every byte of content.
    pub fn file_hash(&self) -> u64 {
        self.file_hash
    }

    /// Checks every section's checksum (reads the whole file in 8 MiB pieces).
    pub fn verify(&self) -> Result<(), CheckpointError> {
        let mut buf = vec![0u8; 8 << 20];
        for s in &self.sections {
            let mut h = Xxh3::new();
            let mut done = 0u64;
            while done < s.stored_bytes {
                let n = (s.stored_bytes - done).min(buf.len() as u64) as usize;
                self.file
                    .read_exact_at(&mut buf[..n], s.offset + done)
                    .map_err(|source| CheckpointError::Read {
                        path: self.path.clone(),
                        source,
                    })?;
                h.update(&buf[..n]);
                done += n as u64;
            }
            if h.digest() != s.checksum {
                return Err(self.checksum_error(s));
            }
        }
        Ok(())
    }

    fn checksum_error(&self, s: &SectionInfo) -> CheckpointError {
        CheckpointError::SectionChecksum {
            path: self.path.clone(),
            section: s.name.clone(),
        }
    }

    fn corrupt(&self, reason: String) -> CheckpointError {
        CheckpointError::Corrupt {
            path: self.path.clone(),
            reason,
        }
    }

    /// The stored bytes of a section of the expected kind, checksum verified.
    fn stored(
        &self,
        name: &str,
        kinds: &[SectionKind],
    ) -> Result<(&SectionInfo, Vec<u8>), CheckpointError> {
        let s = self
            .section(name)
            .ok_or_else(|| CheckpointError::NoSuchSection {
                path: self.path.clone(),
                section: name.to_string(),
            })?;
        if !kinds.contains(&s.kind) {
            return Err(CheckpointError::WrongKind {
                path: self.path.clone(),
                section: name.to_string(),
                expected: kinds[0],
                found: s.kind,
            });
        }
        let mut buf = vec![0u8; s.stored_bytes as usize];
        self.file
            .read_exact_at(&mut buf, s.offset)
            .map_err(|source| CheckpointError::Read {
                path: self.path.clone(),
                source,
            })?;
        if xxh3_64(&buf) != s.checksum {
            return Err(self.checksum_error(s));
        }
        Ok((s, buf))
    }

    /// Decompresses a whole byte-oriented section.
    fn read_raw(&self, name: &str, kinds: &[SectionKind]) -> Result<Vec<u8>, CheckpointError> {
        let (s, stored) = self.stored(name, kinds)?;
        let mut out = vec![0u8; s.raw_bytes as usize];
        self.decode_frames(s, &stored, &mut out, |frame, dst| {
            let mut dec = zstd::stream::read::Decoder::with_buffer(frame)?;
            dec.read_exact(dst)?;
            expect_end(&mut dec)
        })?;
        Ok(out)
    }

    /// Splits `stored` into the section's frames and decodes frame `k` into the `k`-th
    /// [`FRAME_RAW_BYTES`] of `out` with `f`, in parallel on the current rayon pool.
    fn decode_frames<T: Send>(
        &self,
        s: &SectionInfo,
        stored: &[u8],
        out: &mut [T],
        f: impl Fn(&[u8], &mut [T]) -> io::Result<()> + Sync,
    ) -> Result<(), CheckpointError> {
        use rayon::prelude::*;
        let mut frames = Vec::with_capacity(s.frame_bytes.len());
        let mut at = 0usize;
        for &len in &s.frame_bytes {
            frames.push(&stored[at..at + len as usize]);
            at += len as usize;
        }
        let per = frame_elems(std::mem::size_of::<T>());
        out.par_chunks_mut(per)
            .zip(frames.par_iter())
            .try_for_each(|(dst, frame)| f(frame, dst))
            .map_err(|e| self.corrupt(format!("section '{}' does not decompress: {e}", s.name)))
    }

    fn read_floats<T: shuffle::Element + Send>(
        &self,
        name: &str,
        kind: SectionKind,
    ) -> Result<Vec<T>, CheckpointError> {
        let (s, stored) = self.stored(name, &[kind])?;
        let len = (s.raw_bytes / T::WIDTH as u64) as usize;
        let mut out = vec![T::default(); len];
        let shuffled = s.shuffled;
        self.decode_frames(s, &stored, &mut out, |frame, dst| {
            let mut dec = zstd::stream::read::Decoder::with_buffer(frame)?;
            let mut block = Vec::new();
            for chunk in dst.chunks_mut(shuffle::BLOCK_ELEMS) {
                block.clear();
                block.resize(chunk.len() * T::WIDTH, 0);
                dec.read_exact(&mut block)?;
                shuffle::decode_block(&block, shuffled, chunk);
            }
            expect_end(&mut dec)
        })?;
        Ok(out)
    }

    /// Decodes a serde section (bincode 2, standard configuration).
    pub fn read_serde<T: DeserializeOwned>(&self, name: &str) -> Result<T, CheckpointError> {
        let raw = self.read_raw(name, &[SectionKind::Serde])?;
        decode_exact(&raw)
            .map_err(|e| self.corrupt(format!("section '{name}' does not decode: {e}")))
    }

    /// Reads a bytes section.
    pub fn read_bytes(&self, name: &str) -> Result<Vec<u8>, CheckpointError> {
        self.read_raw(name, &[SectionKind::Bytes])
    }

    /// Reads an f32 array section.
    pub fn read_f32(&self, name: &str) -> Result<Vec<f32>, CheckpointError> {
        self.read_floats(name, SectionKind::F32)
    }

    /// Reads an f64 array section.
    pub fn read_f64(&self, name: &str) -> Result<Vec<f64>, CheckpointError> {
        self.read_floats(name, SectionKind::F64)
    }
}

/// Fails if a frame holds more than its share of raw bytes.
fn expect_end(dec: &mut impl Read) -> io::Result<()> {
    let mut extra = [0u8; 1];
    match dec.read(&mut extra)? {
        0 => Ok(()),
        _ => Err(io::Error::other("frame is longer than its table entry")),
    }
}

/// bincode-2 decode that insists on consuming every byte.
fn decode_exact<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, String> {
    let (v, used) = bincode::serde::decode_from_slice::<T, _>(bytes, bincode_config())
        .map_err(|e| e.to_string())?;
    if used != bytes.len() {
        return Err(format!("{} trailing bytes", bytes.len() - used));
    }
    Ok(v)
}
