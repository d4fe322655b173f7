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

pub mod filter;
mod folder;
mod hash;
mod read;
pub mod shuffle;
pub mod state;
mod write;

pub use filter::Filter;
pub use read::Checkpoint;
pub use write::{CheckpointWriter, Setting, StageTimes, WriteOptions, WriteStats};

pub use folder::{
    checkpoint_file_name, is_temp_file_name, list_checkpoints, newest_valid, newest_valid_report,
    parse_checkpoint_file_name, prune, CheckpointSlot, NewestValid, PruneReport, FINAL_FILE_NAME,
};
pub use hash::StateHasher;

use serde::{Deserialize, Serialize};
use std::io;
use std::path::PathBuf;
use xxhash_rust::xxh3::{xxh3_64, Xxh3};

/// Version of the layout and of the header written by this build. Bump it when either changes.
/// Version 2 added the section filter (the lattice predictor) and each frame's raw size.
pub const FORMAT_VERSION: u32 = 2;
/// The oldest version this build still reads (version 1: no filter field, the byte shuffle as
/// a flag, frames of exactly [`FRAME_RAW_BYTES`]).
pub const OLDEST_READABLE_VERSION: u32 = 1;
/// First eight bytes of every checkpoint.
pub const MAGIC: [u8; 8] = *b"LBDEMCKP";
/// Last eight bytes of every complete checkpoint.
pub const END_MAGIC: [u8; 8] = *b"LBDEMEND";

const PREFIX_LEN: u64 = 8 + 4 + 4 + 8;
const TRAILER_LEN: u64 = 8 + 8 + 8 + 8;
/// Sanity bound on the header and the table (they hold names, metadata and the job text).
const MAX_META_LEN: u64 = 256 << 20;
/// Raw bytes per zstd frame (at most). Sections are cut into frames of this size (a whole
/// number of shuffle blocks; a lattice section into whole xy planes of one field, up to this
/// size) that are compressed and decompressed independently, in parallel, so the file is
/// identical for any thread count and reads scale with cores too.
pub const FRAME_RAW_BYTES: u64 = 16 << 20;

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
    /// A little-endian array of IEEE binary16 values (listed last: the index is stored).
    F16,
}

impl SectionKind {
    /// Element width in bytes (1 for byte-oriented kinds).
    pub fn width(self) -> usize {
        match self {
            SectionKind::Serde | SectionKind::Bytes => 1,
            SectionKind::F32 => 4,
            SectionKind::F64 => 8,
            SectionKind::F16 => 2,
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
    /// What the raw bytes went through before compression.
    pub filter: Filter,
    /// Size before compression.
    pub raw_bytes: u64,
    /// Size in the file (all its zstd frames).
    pub stored_bytes: u64,
    /// Offset of the stored bytes from the start of the file.
    pub offset: u64,
    /// xxh3-64 of the stored bytes.
    pub checksum: u64,
    /// Stored size of each zstd frame, in order.
    pub frame_bytes: Vec<u64>,
    /// Raw size of each frame; the frames' raw bytes tile the section in order.
    pub frame_raw: Vec<u64>,
}

/// The section table entry of format version 1, read only.
#[derive(Debug, Clone, Deserialize)]
struct SectionInfoV1 {
    name: String,
    kind: SectionKind,
    shuffled: bool,
    raw_bytes: u64,
    stored_bytes: u64,
    offset: u64,
    checksum: u64,
    frame_bytes: Vec<u64>,
}

impl From<SectionInfoV1> for SectionInfo {
    fn from(s: SectionInfoV1) -> Self {
        let frames = s.frame_bytes.len() as u64;
        let frame_raw = (0..frames)
            .map(|k| {
                s.raw_bytes
                    .saturating_sub(k * FRAME_RAW_BYTES)
                    .min(FRAME_RAW_BYTES)
            })
            .collect();
        SectionInfo {
            name: s.name,
            filter: if s.shuffled {
                Filter::Shuffle
            } else {
                Filter::None
            },
            kind: s.kind,
            raw_bytes: s.raw_bytes,
            stored_bytes: s.stored_bytes,
            offset: s.offset,
            checksum: s.checksum,
            frame_bytes: s.frame_bytes,
            frame_raw,
        }
    }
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
