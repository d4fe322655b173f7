//! Checkpoint folder policy: file names, listing newest first, picking the newest valid one,
//! and pruning old ones (docs/design.md, "Checkpoints").
//!
//! Periodic checkpoints are `ckpt-<step, 10 digits>.lbdem`; the one written when a job ends is
//! `final.lbdem`. Temporary files of an interrupted write (`.<name>.tmp-<pid>-<n>`) are never
//! listed and are removed by [`prune`].

use super::{Checkpoint, CheckpointError};
use std::path::{Path, PathBuf};

/// File name of the checkpoint written when a job ends.
pub const FINAL_FILE_NAME: &str = "final.lbdem";

/// File name of the periodic checkpoint at `step`: `ckpt-0000000042.lbdem`.
pub fn checkpoint_file_name(step: u64) -> String {
    format!("ckpt-{step:010}.lbdem")
}

/// What a checkpoint file name denotes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CheckpointSlot {
    /// `final.lbdem`.
    Final,
    /// `ckpt-<step>.lbdem`.
    Periodic(u64),
}

/// Parses a checkpoint file name; `None` for anything else (temporary files included).
pub fn parse_checkpoint_file_name(name: &str) -> Option<CheckpointSlot> {
    if name == FINAL_FILE_NAME {
        return Some(CheckpointSlot::Final);
    }
    let digits = name.strip_prefix("ckpt-")?.strip_suffix(".lbdem")?;
    if digits.len() < 10 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok().map(CheckpointSlot::Periodic)
}

/// Whether `name` is a temporary file left by [`super::CheckpointWriter::write_atomic`].
pub fn is_temp_file_name(name: &str) -> bool {
    name.starts_with('.') && name.contains(".lbdem.tmp-")
}

fn slots(dir: &Path) -> Result<Vec<(CheckpointSlot, PathBuf)>, CheckpointError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => {
            return Err(CheckpointError::ListDir {
                path: dir.to_path_buf(),
                source,
            })
        }
    };
    let mut out = Vec::new();
    for entry in entries.flatten() {
        let name = entry.file_name();
        if let Some(slot) = name.to_str().and_then(parse_checkpoint_file_name) {
            out.push((slot, entry.path()));
        }
    }
    // Newest first: final, then periodic by descending step.
    out.sort_by_key(|(slot, _)| match slot {
        CheckpointSlot::Final => (0, 0),
        CheckpointSlot::Periodic(step) => (1, u64::MAX - step),
    });
    Ok(out)
}

/// Checkpoint files in `dir`, newest first (`final.lbdem` first, then by descending step).
/// A missing or unreadable folder gives an empty list.
pub fn list_checkpoints(dir: &Path) -> Vec<PathBuf> {
    slots(dir)
        .unwrap_or_default()
        .into_iter()
        .map(|(_, p)| p)
        .collect()
}

/// The result of [`newest_valid_report`].
#[derive(Debug)]
pub struct NewestValid {
    /// The newest checkpoint that opened and verified.
    pub found: Option<(PathBuf, Checkpoint)>,
    /// Newer files that were skipped, with the reason.
    pub skipped: Vec<(PathBuf, CheckpointError)>,
}

/// Opens and verifies checkpoints newest first and returns the first valid one together with
/// every newer file that was skipped and why (each also logged with `tracing::warn!`).
pub fn newest_valid_report(dir: &Path) -> Result<NewestValid, CheckpointError> {
    let mut skipped = Vec::new();
    for (_, path) in slots(dir)? {
        let result = Checkpoint::open(&path).and_then(|c| c.verify().map(|()| c));
        match result {
            Ok(c) => {
                return Ok(NewestValid {
                    found: Some((path, c)),
                    skipped,
                })
            }
            Err(e) => {
                tracing::warn!(file = %path.display(), reason = %e, "skipping invalid checkpoint");
                skipped.push((path, e));
            }
        }
    }
    Ok(NewestValid {
        found: None,
        skipped,
    })
}

/// The newest checkpoint in `dir` that opens and verifies; corrupt or truncated ones are
/// skipped with a `tracing::warn!` naming the file and the reason. `Ok(None)` when there is
/// none (or the folder does not exist).
pub fn newest_valid(dir: &Path) -> Result<Option<(PathBuf, Checkpoint)>, CheckpointError> {
    newest_valid_report(dir).map(|r| r.found)
}

/// What [`prune`] removed.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct PruneReport {
    /// Periodic checkpoints removed.
    pub removed: Vec<PathBuf>,
    /// Temporary files of interrupted writes removed.
    pub temp_removed: Vec<PathBuf>,
}

/// Keeps the newest `keep` periodic checkpoints (at least 1, so the newest is never removed)
/// and `final.lbdem`; removes older periodic ones and any temporary files. Selection is by
/// step in the file name, not validity. Call it only while holding the run lock (a temporary
/// file of a concurrent writer would be removed).
pub fn prune(dir: &Path, keep: usize) -> Result<PruneReport, CheckpointError> {
    let keep = keep.max(1);
    let mut report = PruneReport::default();
    let remove = |path: &Path| {
        std::fs::remove_file(path).map_err(|source| CheckpointError::Write {
            path: path.to_path_buf(),
            stage: "removing an old checkpoint",
            source,
        })
    };
    let periodic: Vec<PathBuf> = slots(dir)?
        .into_iter()
        .filter(|(s, _)| matches!(s, CheckpointSlot::Periodic(_)))
        .map(|(_, p)| p)
        .collect();
    for path in periodic.into_iter().skip(keep) {
        remove(&path)?;
        report.removed.push(path);
    }
    if let Ok(entries) = std::fs::read_dir(dir) {
        for entry in entries.flatten() {
            if entry.file_name().to_str().is_some_and(is_temp_file_name) {
                let path = entry.path();
                remove(&path)?;
                report.temp_removed.push(path);
            }
        }
    }
    Ok(report)
}
