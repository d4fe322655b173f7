//! The run folder (docs/design.md, "Run folder"): `runs/<name>/` with job.toml, checkpoints/, series.csv, vtk/,
//! plots/, run.log and lock.

use std::io;
use std::path::{Path, PathBuf};

/// Paths of one run folder.
#[derive(Clone, Debug)]
pub struct RunFolder {
    dir: PathBuf,
}

impl RunFolder {
    /// `runs_dir/name`.
    pub fn new(runs_dir: &Path, name: &str) -> Self {
        Self {
            dir: runs_dir.join(name),
        }
    }
    /// An existing run folder given by path.
    pub fn at(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
        }
    }
    /// The folder itself.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
    /// The run's name: the folder's last component (empty for a path that has none).
    pub fn name(&self) -> String {
        self.dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    }
    /// checkpoints/
    pub fn checkpoints(&self) -> PathBuf {
        self.dir.join("checkpoints")
    }
    /// checkpoints/final.lbdem
    pub fn final_checkpoint(&self) -> PathBuf {
        self.checkpoints().join("final.lbdem")
    }
    /// series.csv
    pub fn series(&self) -> PathBuf {
        self.dir.join("series.csv")
    }
    /// vtk/
    pub fn vtk(&self) -> PathBuf {
        self.dir.join("vtk")
    }
    /// plots/
    pub fn plots(&self) -> PathBuf {
        self.dir.join("plots")
    }
    /// run.log
    pub fn run_log(&self) -> PathBuf {
        self.dir.join("run.log")
    }
    /// job.toml (the job as resolved)
    pub fn job_toml(&self) -> PathBuf {
        self.dir.join("job.toml")
    }
    /// summary.md (collapse runs)
    pub fn summary(&self) -> PathBuf {
        self.dir.join("summary.md")
    }

    /// Create the folder and its sub-folders.
    pub fn create(&self) -> io::Result<()> {
        std::fs::create_dir_all(self.checkpoints())?;
        std::fs::create_dir_all(self.plots())?;
        Ok(())
    }

    /// Whether checkpoints/ holds any `.lbdem` file (valid or not).
    pub fn has_checkpoint_files(&self) -> bool {
        std::fs::read_dir(self.checkpoints())
            .map(|rd| {
                rd.flatten()
                    .any(|e| e.path().extension().is_some_and(|x| x == "lbdem"))
            })
            .unwrap_or(false)
    }

    /// `--fresh`: remove checkpoints, series, VTK and plots (the lock and run.log stay).
    pub fn clear_outputs(&self) -> io::Result<()> {
        for d in [self.checkpoints(), self.vtk(), self.plots()] {
            if d.exists() {
                std::fs::remove_dir_all(&d)?;
            }
        }
        for f in [self.series(), self.summary(), self.job_toml()] {
            if f.exists() {
                std::fs::remove_file(&f)?;
            }
        }
        self.create()
    }

    /// Write job.toml atomically.
    pub fn write_job_toml(&self, text: &str) -> io::Result<()> {
        crate::output::write_atomic(&self.job_toml(), text.as_bytes()).map_err(io::Error::other)
    }
}

/// MemAvailable from /proc/meminfo (Linux), in bytes.
pub fn available_memory_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}
