//! The run-folder lock: one runner per run folder (docs/design.md, "Run folder").
//!
//! [`RunLock::acquire`] takes an exclusive, non-blocking `flock(2)` on `<run_dir>/lock` and
//! writes who holds it (host, pid, SLURM_JOB_ID, start time) into the file. A second runner
//! gets [`LockError::Busy`] at once, with the holder's description. The kernel releases a
//! flock when its file descriptor closes, including when the process dies (even by SIGKILL),
//! so a `lock` file left behind by a dead runner never blocks a new one; the file itself is
//! left in place. Locks are per open file description, so two acquires in one process conflict
//! too. The descriptor is opened close-on-exec, so child processes do not inherit the lock.
//!
//! flock on NFS is emulated with POSIX byte-range locks by Linux (since 2.6.12), which works
//! across clients when the server supports locking; on filesystems without lock support the
//! acquire fails with [`LockError::Io`].

use std::fs::File;
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::os::unix::io::AsRawFd;
use std::path::{Path, PathBuf};

/// File name of the lock inside a run folder.
pub const LOCK_FILE_NAME: &str = "lock";

/// Errors of taking the run lock.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another process holds the lock.
    #[error(
        "run folder is busy: {path} is held by {holder}. Another lbdem run is using this folder; \
         wait for it to finish, stop it (kill -TERM <pid> on that host, or scancel the Slurm job), \
         or run with a different --runs folder or job name"
    )]
    Busy {
        /// The lock file.
        path: PathBuf,
        /// What the holder wrote into it (host, pid, Slurm job, start time).
        holder: String,
    },
    /// The lock file could not be created, locked or written.
    #[error("cannot lock {path}: {source}")]
    Io {
        /// The lock file.
        path: PathBuf,
        #[source]
        source: io::Error,
    },
}

/// An exclusive lock on a run folder, released on drop.
#[derive(Debug)]
pub struct RunLock {
    file: File,
    path: PathBuf,
    holder: String,
}

impl RunLock {
    /// Takes the lock on `run_dir/lock` (creating `run_dir` if needed), without waiting.
    pub fn acquire(run_dir: &Path) -> Result<RunLock, LockError> {
        let path = run_dir.join(LOCK_FILE_NAME);
        let io_err = |source| LockError::Io {
            path: path.clone(),
            source,
        };
        std::fs::create_dir_all(run_dir).map_err(io_err)?;
        // No truncation on open: the current holder's description must survive until we own it.
        let mut file = File::options()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io_err)?;
        // SAFETY: flock on a valid, owned descriptor.
        let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
        if rc != 0 {
            let e = io::Error::last_os_error();
            if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim().replace('\n', ", ");
                let holder = if holder.is_empty() {
                    "another process (it has not written its details yet)".to_string()
                } else {
                    holder
                };
                return Err(LockError::Busy { path, holder });
            }
            return Err(io_err(e));
        }
        let holder = holder_description();
        file.set_len(0).map_err(io_err)?;
        file.seek(SeekFrom::Start(0)).map_err(io_err)?;
        file.write_all(holder.as_bytes()).map_err(io_err)?;
        file.flush().map_err(io_err)?;
        Ok(RunLock {
            file,
            path,
            holder: holder.trim().replace('\n', ", "),
        })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What this process wrote into the lock file, one line.
    pub fn holder(&self) -> &str {
        &self.holder
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        // Closing the descriptor releases the lock anyway; unlock explicitly for clarity.
        // SAFETY: flock on a valid, owned descriptor.
        unsafe {
            libc::flock(self.file.as_raw_fd(), libc::LOCK_UN);
        }
    }
}

/// `host=..\npid=..\nslurm_job_id=..\nstarted=<UTC, RFC 3339>\n`.
fn holder_description() -> String {
    let started = humantime::format_rfc3339_seconds(std::time::SystemTime::now());
    let mut s = format!("host={}\npid={}\n", hostname(), std::process::id());
    if let Ok(job) = std::env::var("SLURM_JOB_ID") {
        s += &format!("slurm_job_id={job}\n");
    }
    s += &format!("started={started}\n");
    s
}

/// The machine's host name (`gethostname(2)`), or "unknown-host".
pub fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is valid for its length; gethostname NUL-terminates unless truncated.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    if rc != 0 {
        return "unknown-host".into();
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}
