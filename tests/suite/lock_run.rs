//! Run-folder lock: a second holder (another descriptor or another process) is refused at
//! once with the holder's details; release on drop and on process death.

use lbdem::run::lock::{LockError, RunLock, LOCK_FILE_NAME};
use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};

const CHILD_ENV: &str = "LBDEM_TEST_LOCK_DIR";

/// Run in a child process: takes the lock, prints "LOCKED <pid>", and holds it until
/// its stdin closes. Does nothing in a normal test run.
#[test]
fn lock_holder_child() {
    let Ok(dir) = std::env::var(CHILD_ENV) else {
        return;
    };
    let lock = RunLock::acquire(std::path::Path::new(&dir)).expect("child could not lock");
    println!("LOCKED {}", std::process::id());
    std::io::stdout().flush().unwrap();
    let mut line = String::new();
    let _ = std::io::stdin().read_line(&mut line);
    drop(lock);
}

/// A child holding the lock, with its stdout kept open (the harness writes to it on exit).
struct Holder {
    child: std::process::Child,
    out: BufReader<std::process::ChildStdout>,
}

impl Drop for Holder {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

// The child is waited for by `Holder::drop` (or panics the test if it exits early).
#[allow(clippy::zombie_processes)]
fn spawn_holder(dir: &std::path::Path, slurm: Option<&str>) -> (Holder, u32) {
    let mut cmd = Command::new(std::env::current_exe().unwrap());
    cmd.args([
        "--exact",
        "lock_run::lock_holder_child",
        "--nocapture",
        "--test-threads=1",
    ])
    .env(CHILD_ENV, dir)
    .env_remove("SLURM_JOB_ID")
    .stdin(Stdio::piped())
    .stdout(Stdio::piped());
    if let Some(id) = slurm {
        cmd.env("SLURM_JOB_ID", id);
    }
    let mut child = cmd.spawn().unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    loop {
        line.clear();
        assert!(
            out.read_line(&mut line).unwrap() > 0,
            "child exited before locking"
        );
        if let Some(pid) = line.split("LOCKED ").nth(1) {
            let pid = pid.trim().parse().unwrap();
            return (Holder { child, out }, pid);
        }
    }
}

#[test]
fn second_descriptor_in_same_process_is_busy_until_drop() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("runs/job");
    let first = RunLock::acquire(&run).unwrap();
    assert!(first
        .holder()
        .contains(&format!("pid={}", std::process::id())));
    let e = RunLock::acquire(&run).unwrap_err();
    match &e {
        LockError::Busy { path, holder } => {
            assert_eq!(path, &run.join(LOCK_FILE_NAME));
            assert!(
                holder.contains(&format!("pid={}", std::process::id())),
                "{holder}"
            );
            assert!(holder.contains("host="), "{holder}");
        }
        other => panic!("expected Busy, got {other}"),
    }
    // The refused attempt did not disturb the holder's record.
    let text = std::fs::read_to_string(run.join(LOCK_FILE_NAME)).unwrap();
    assert!(
        text.contains(&format!("pid={}", std::process::id())),
        "{text}"
    );
    drop(first);
    let again = RunLock::acquire(&run).unwrap();
    drop(again);
}

#[test]
fn other_process_holding_the_lock_is_named_and_released_on_exit() {
    let dir = tempfile::tempdir().unwrap();
    let (mut holder, pid) = spawn_holder(dir.path(), Some("4242"));
    let e = RunLock::acquire(dir.path()).unwrap_err();
    let msg = e.to_string();
    match &e {
        LockError::Busy { holder, .. } => {
            assert!(holder.contains(&format!("pid={pid}")), "{holder}");
            assert!(holder.contains("slurm_job_id=4242"), "{holder}");
            // The start as a UTC time a reader can take in (RFC 3339), and a recent one.
            let started = holder
                .split(['\n', ','])
                .find_map(|f| f.trim().strip_prefix("started="))
                .unwrap_or_else(|| panic!("no start time: {holder}"));
            let t = humantime::parse_rfc3339(started.trim()).unwrap();
            let age = std::time::SystemTime::now().duration_since(t).unwrap();
            assert!(age.as_secs() < 600, "{holder}");
        }
        other => panic!("expected Busy, got {other}"),
    }
    assert!(msg.contains("kill -TERM"), "{msg}");
    assert!(
        msg.contains(&dir.path().join("lock").display().to_string()),
        "{msg}"
    );
    // Orderly release: close the child's stdin, it drops the lock and exits.
    drop(holder.child.stdin.take());
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut holder.out, &mut rest).unwrap();
    assert!(holder.child.wait().unwrap().success(), "{rest}");
    let mine = RunLock::acquire(dir.path()).unwrap();
    assert!(mine
        .holder()
        .contains(&format!("pid={}", std::process::id())));
}

#[test]
fn lock_of_a_killed_process_does_not_block() {
    let dir = tempfile::tempdir().unwrap();
    let (mut holder, _pid) = spawn_holder(dir.path(), None);
    assert!(matches!(
        RunLock::acquire(dir.path()),
        Err(LockError::Busy { .. })
    ));
    holder.child.kill().unwrap(); // SIGKILL: no destructor runs
    let _ = holder.child.wait();
    // The stale file is still there, and does not block.
    assert!(dir.path().join(LOCK_FILE_NAME).exists());
    let lock = RunLock::acquire(dir.path()).unwrap();
    let text = std::fs::read_to_string(lock.path()).unwrap();
    assert!(
        text.contains(&format!("pid={}\n", std::process::id())),
        "{text}"
    );
    assert!(!text.contains("slurm_job_id"), "{text}");
}

#[test]
fn unwritable_location_is_an_io_error() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, b"x").unwrap();
    // A run folder below a regular file cannot be created.
    let e = RunLock::acquire(&file.join("run")).unwrap_err();
    assert!(matches!(e, LockError::Io { .. }), "{e}");
}
