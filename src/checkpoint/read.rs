//! Reading a checkpoint: the header, table and layout are checked when it is opened; each
//! section's checksum before it is decoded; frames decode in parallel.

use super::filter::{self, Filter, Predictable};
use super::shuffle;
use super::{
    bincode_config, combine_file_hash, table_checksum, CheckpointError, Header, SectionInfo,
    SectionInfoV1, SectionKind, END_MAGIC, FORMAT_VERSION, FRAME_RAW_BYTES, MAGIC, MAX_META_LEN,
    OLDEST_READABLE_VERSION, PREFIX_LEN, TRAILER_LEN,
};
use serde::de::DeserializeOwned;
use std::fs::File;
use std::io::{self, Read};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use xxhash_rust::xxh3::{xxh3_64, Xxh3};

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
        if !(OLDEST_READABLE_VERSION..=FORMAT_VERSION).contains(&version) {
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
        let sections = if version == 1 {
            decode_exact::<Vec<SectionInfoV1>>(&table_bytes)
                .map(|v| v.into_iter().map(SectionInfo::from).collect())
        } else {
            decode_exact::<Vec<SectionInfo>>(&table_bytes)
        }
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
            if !frames_consistent(s) {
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
        self.decode_frames(s, &stored, &mut out, |_, frame, dst| {
            let mut dec = zstd::stream::read::Decoder::with_buffer(frame)?;
            dec.read_exact(dst)?;
            expect_end(&mut dec)
        })?;
        Ok(out)
    }

    /// Splits `stored` and `out` into the section's frames and decodes frame `k` into its part
    /// of `out` with `f(k, frame, dst)`, in parallel on the current rayon pool.
    fn decode_frames<T: Send>(
        &self,
        s: &SectionInfo,
        stored: &[u8],
        out: &mut [T],
        f: impl Fn(usize, &[u8], &mut [T]) -> io::Result<()> + Sync,
    ) -> Result<(), CheckpointError> {
        use rayon::prelude::*;
        let width = std::mem::size_of::<T>() as u64;
        let mut jobs = Vec::with_capacity(s.frame_bytes.len());
        let (mut at, mut rest) = (0usize, out);
        for (k, (&len, &raw)) in s.frame_bytes.iter().zip(&s.frame_raw).enumerate() {
            let (dst, tail) = rest.split_at_mut((raw / width) as usize);
            jobs.push((k, &stored[at..at + len as usize], dst));
            rest = tail;
            at += len as usize;
        }
        jobs.into_par_iter()
            .try_for_each(|(k, frame, dst)| f(k, frame, dst))
            .map_err(|e| self.corrupt(format!("section '{}' does not decompress: {e}", s.name)))
    }

    fn read_floats<T: Predictable + Send + Sync>(
        &self,
        name: &str,
        kind: SectionKind,
    ) -> Result<Vec<T>, CheckpointError> {
        let (s, stored) = self.stored(name, &[kind])?;
        let len = (s.raw_bytes / T::WIDTH as u64) as usize;
        let mut out = vec![T::default(); len];
        let filter = s.filter;
        self.decode_frames(s, &stored, &mut out, |_, frame, dst| {
            let raw = dst.len() * T::WIDTH;
            let bytes = zstd::bulk::decompress(frame, raw)?;
            if bytes.len() != raw {
                return Err(io::Error::other("frame is shorter than its table entry"));
            }
            match filter {
                Filter::None | Filter::Shuffle => {
                    let shuffled = filter == Filter::Shuffle;
                    for (chunk, block) in dst
                        .chunks_mut(shuffle::BLOCK_ELEMS)
                        .zip(bytes.chunks(shuffle::BLOCK_ELEMS * T::WIDTH))
                    {
                        shuffle::decode_block(block, shuffled, chunk);
                    }
                }
                Filter::Lattice { n } => {
                    T::decode_frame(&bytes, n[0] as usize, n[1] as usize, dst);
                }
            }
            Ok(())
        })?;
        Ok(out)
    }

    /// Decodes a serde section (bincode 2, standard configuration).
    pub fn read_serde<T: DeserializeOwned>(&self, name: &str) -> Result<T, CheckpointError> {
        let raw = self.read_raw(name, &[SectionKind::Serde])?;
        decode_exact(&raw)
            .map_err(|e| self.corrupt(format!("section '{name}' does not decode: {e}")))
    }

    /// The decompressed bytes of a byte-oriented section (serde or bytes), as stored.
    pub fn read_section_bytes(&self, name: &str) -> Result<Vec<u8>, CheckpointError> {
        self.read_raw(name, &[SectionKind::Serde, SectionKind::Bytes])
    }

    /// Reads a bytes section.
    pub fn read_bytes(&self, name: &str) -> Result<Vec<u8>, CheckpointError> {
        self.read_raw(name, &[SectionKind::Bytes])
    }

    /// Reads an f32 array section.
    pub fn read_f32(&self, name: &str) -> Result<Vec<f32>, CheckpointError> {
        self.read_floats(name, SectionKind::F32)
    }

    /// Reads a binary16 array section.
    pub fn read_f16(&self, name: &str) -> Result<Vec<half::f16>, CheckpointError> {
        self.read_floats(name, SectionKind::F16)
    }

    /// Reads an f64 array section.
    pub fn read_f64(&self, name: &str) -> Result<Vec<f64>, CheckpointError> {
        self.read_floats(name, SectionKind::F64)
    }
}

/// Whether a section's frame list tiles its raw bytes: as many raw sizes as stored sizes,
/// stored sizes summing to the section's, raw sizes of whole elements summing to its raw size,
/// and, for a lattice section, exactly the frames the writer cuts.
fn frames_consistent(s: &SectionInfo) -> bool {
    let width = s.kind.width() as u64;
    let sum = |v: &[u64]| v.iter().try_fold(0u64, |a, &b| a.checked_add(b));
    if s.frame_raw.len() != s.frame_bytes.len()
        || sum(&s.frame_bytes) != Some(s.stored_bytes)
        || sum(&s.frame_raw) != Some(s.raw_bytes)
        || s.frame_raw.iter().any(|&r| r % width != 0)
    {
        return false;
    }
    match s.filter {
        Filter::None | Filter::Shuffle => {
            // Frames of FRAME_RAW_BYTES, the last one shorter.
            let expect = s.raw_bytes.div_ceil(FRAME_RAW_BYTES);
            s.frame_raw.len() as u64 == expect
                && s.frame_raw
                    .iter()
                    .rev()
                    .skip(1)
                    .all(|&r| r == FRAME_RAW_BYTES)
        }
        Filter::Lattice { n } => {
            let Some(cells) = n[0].checked_mul(n[1]).and_then(|c| c.checked_mul(n[2])) else {
                return false;
            };
            if !matches!(
                s.kind,
                SectionKind::F32 | SectionKind::F64 | SectionKind::F16
            ) || cells == 0
                || !s.raw_bytes.is_multiple_of(cells * width)
            {
                return false;
            }
            let fields = (s.raw_bytes / (cells * width)) as usize;
            let plane = n[0] * n[1] * width;
            let per = (FRAME_RAW_BYTES / plane).max(1);
            if fields as u64 * n[2].div_ceil(per) != s.frame_raw.len() as u64 {
                return false;
            }
            let frames = filter::lattice_frames(
                n.map(|v| v as usize),
                fields,
                width as usize,
                FRAME_RAW_BYTES as usize,
            );
            frames.len() == s.frame_raw.len()
                && frames
                    .iter()
                    .zip(&s.frame_raw)
                    .all(|(&(_, _, planes), &r)| r == planes as u64 * plane)
        }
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
