//! Outputs of a run: the time series (`series.csv`), VTK files for ParaView, PNG plots and
//! the one-page collapse summary.
//!
//! Everything here takes plain data (slices and the small structs defined in these modules),
//! never the simulation `State`, so that output does not depend on the physics modules and can
//! be tested on synthetic data; the runner adapts its state to these inputs (docs/design.md,
//! "Layers" and "Run folder"). There is no physics here.
//!
//! - [`series`]: `series.csv` writer that survives any number of resumes with each output
//!   time present exactly once, and a reader for plots.
//! - [`vtk`]: XML VTK (`.vtp` particles, `.vti` fluid with stride or sub-box, `.pvd` collection).
//! - [`plot`]: PNG figures with an embedded DejaVu Sans font (a fresh machine has no fonts).
//! - [`summary`]: Markdown summary of a collapse next to the paper's values.
//!
//! Files that are rewritten as a whole (the `.pvd`, a trimmed `series.csv`, the summary) are
//! written atomically through [`write_atomic`]: temporary file, fsync, rename, fsync of the
//! folder, so a kill at any instant leaves either the old or the new file.

pub mod plot;
pub mod series;
pub mod summary;
pub mod vtk;

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Errors of the output writers and readers.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// An operating-system error on a file.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder concerned.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// An existing `series.csv` was written with other columns than this run expects.
    #[error("{path}: header is `{found}`, expected `{expected}` (the series was written by a different scene; move it away or start with --fresh)")]
    HeaderMismatch {
        /// The series file.
        path: PathBuf,
        /// Header found in the file.
        found: String,
        /// Header this run would write.
        expected: String,
    },
    /// A file could not be parsed.
    #[error("{path}:{line}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number (0 when not applicable).
        line: usize,
        /// What was wrong.
        message: String,
    },
    /// Inputs are inconsistent (lengths differ, empty column set, bad stride...).
    #[error("invalid output input: {0}")]
    Invalid(String),
    /// The plotting backend failed.
    #[error("plot {path}: {message}")]
    Plot {
        /// The PNG being drawn.
        path: PathBuf,
        /// The backend's message.
        message: String,
    },
}

/// Result type of this module.
pub type Result<T> = std::result::Result<T, OutputError>;

pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> OutputError + '_ {
    move |source| OutputError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// A file written through a temporary next to its final path and renamed over it on
/// [`AtomicFile::commit`] (after fsync; the folder is fsynced after the rename). Dropped without
/// commit, the temporary is removed and the old file stays.
#[derive(Debug)]
pub struct AtomicFile {
    path: PathBuf,
    tmp: PathBuf,
    writer: Option<BufWriter<File>>,
}

impl AtomicFile {
    /// Open the temporary file for `path`.
    pub fn create(path: &Path) -> Result<Self> {
        let file_name = path
            .file_name()
            .ok_or_else(|| OutputError::Invalid(format!("{} has no file name", path.display())))?;
        let mut tmp_name = std::ffi::OsString::from(".");
        tmp_name.push(file_name);
        tmp_name.push(format!(".tmp-{}", std::process::id()));
        let tmp = parent_dir(path).join(tmp_name);
        let f = File::create(&tmp).map_err(io_err(&tmp))?;
        Ok(Self {
            path: path.to_path_buf(),
            tmp,
            writer: Some(BufWriter::with_capacity(1 << 20, f)),
        })
    }

    /// The buffered writer of the temporary file.
    pub fn writer(&mut self) -> &mut BufWriter<File> {
        self.writer.as_mut().expect("writer present until commit")
    }

    /// The final path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Flush, fsync, rename over the final path, fsync the folder. On an error (a full disk
    /// fails the flush or the fsync) the temporary is removed and the old file stays.
    pub fn commit(mut self) -> Result<()> {
        let w = self.writer.take().expect("writer present until commit");
        let done = (|| {
            let f = w.into_inner().map_err(|e| OutputError::Io {
                path: self.tmp.clone(),
                source: e.into_error(),
            })?;
            f.sync_all().map_err(io_err(&self.tmp))?;
            drop(f);
            fs::rename(&self.tmp, &self.path).map_err(io_err(&self.path))
        })();
        if done.is_err() {
            let _ = fs::remove_file(&self.tmp);
            return done;
        }
        // fsync of the folder makes the rename durable. Deliberately best-effort: some
        // filesystems refuse to open or fsync a folder, and the file itself is already durable
        // and in place, so failing the write here would only lose a good file.
        if let Ok(d) = File::open(parent_dir(&self.path)) {
            let _ = d.sync_all();
        }
        Ok(())
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.writer.take().is_some() {
            // Best-effort cleanup on an error path (drop cannot report): a leftover temporary
            // is harmless, the final file is untouched.
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Write `bytes` to `path` atomically: a temporary file next to it, fsync, rename over
/// `path`, fsync of the folder. A crash at any instant leaves the old or the new content.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    f.writer().write_all(bytes).map_err(io_err(path))?;
    f.commit()
}

/// `fluid_<step, 10 digits>.vti` (docs/design.md, "Run folder").
pub fn fluid_vti_name(step: u64) -> String {
    format!("fluid_{step:010}.vti")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_commit_leaves_the_old_file_and_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        // A final path that a file cannot be renamed over: a folder that holds a file (the
        // same path a full disk takes through a failed flush or fsync).
        let target = dir.path().join("series.csv");
        fs::create_dir(&target).unwrap();
        fs::write(target.join("kept"), b"old").unwrap();
        let mut f = AtomicFile::create(&target).unwrap();
        f.writer().write_all(b"new").unwrap();
        assert!(f.commit().is_err());
        let names: Vec<_> = fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert_eq!(names, ["series.csv"], "a temporary was left: {names:?}");
        assert_eq!(fs::read(target.join("kept")).unwrap(), b"old");
        // And a commit that succeeds replaces the file.
        let plain = dir.path().join("a.txt");
        write_atomic(&plain, b"one").unwrap();
        write_atomic(&plain, b"two").unwrap();
        assert_eq!(fs::read(&plain).unwrap(), b"two");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 2);
    }
}
