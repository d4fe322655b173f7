//! Logging: human-readable lines on stderr, and structured (JSON) lines in the current run's
//! `run.log`. The file target is switched per run by [`set_run_log`], per thread: jobs that run
//! side by side (`lbdem run --concurrent`) each drive their run from their own thread, and each
//! thread's lines go to its own run's log. A line from a thread that has no log of its own (a
//! rayon worker) goes to the run log when exactly one is open and jobs do not run side by side
//! ([`set_single_run`]); otherwise it reaches stderr only.

use std::collections::HashMap;
use std::fs::File;
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::ThreadId;
use tracing_subscriber::fmt::MakeWriter;
use tracing_subscriber::prelude::*;
use tracing_subscriber::EnvFilter;

type RunLogs = HashMap<ThreadId, File>;

static RUN_LOG: OnceLock<Arc<Mutex<RunLogs>>> = OnceLock::new();

fn run_log_slot() -> &'static Arc<Mutex<RunLogs>> {
    RUN_LOG.get_or_init(|| Arc::new(Mutex::new(HashMap::new())))
}

/// False while jobs run side by side: a line from a thread without a log of its own may
/// belong to any of them.
static SINGLE_RUN: AtomicBool = AtomicBool::new(true);

/// Whether one job runs at a time (the default) or several side by side.
pub fn set_single_run(single: bool) {
    SINGLE_RUN.store(single, Ordering::Relaxed);
}

/// The log file of the calling thread, or the only open one when one job runs at a time.
fn current(logs: &mut RunLogs) -> Option<&mut File> {
    let id = std::thread::current().id();
    if logs.contains_key(&id) {
        return logs.get_mut(&id);
    }
    if logs.len() == 1 && SINGLE_RUN.load(Ordering::Relaxed) {
        return logs.values_mut().next();
    }
    None
}

/// Writer that appends to the current run's log file, or discards when there is none.
#[derive(Clone)]
pub struct RunLogWriter;

impl Write for RunLogWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if let Ok(mut g) = run_log_slot().lock() {
            if let Some(f) = current(&mut g) {
                return f.write(buf);
            }
        }
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        if let Ok(mut g) = run_log_slot().lock() {
            if let Some(f) = current(&mut g) {
                return f.flush();
            }
        }
        Ok(())
    }
}

impl<'a> MakeWriter<'a> for RunLogWriter {
    type Writer = RunLogWriter;
    fn make_writer(&'a self) -> Self::Writer {
        RunLogWriter
    }
}

/// Install the global subscriber: stderr at `LBDEM_LOG` (default info), run.log in JSON.
pub fn init_stderr() {
    let filter = EnvFilter::try_from_env("LBDEM_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    let stderr = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .compact();
    let file = tracing_subscriber::fmt::layer()
        .json()
        .with_writer(RunLogWriter)
        .with_ansi(false);
    let _ = tracing_subscriber::registry()
        .with(filter)
        .with(stderr)
        .with(file)
        .try_init();
}

/// Direct the calling thread's structured log lines to `path` (appending), or stop writing
/// them with `None`.
pub fn set_run_log(path: Option<&Path>) -> std::io::Result<()> {
    let file = match path {
        Some(p) => Some(
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(p)?,
        ),
        None => None,
    };
    let id = std::thread::current().id();
    if let Ok(mut g) = run_log_slot().lock() {
        match file {
            Some(f) => {
                g.insert(id, f);
            }
            None => {
                g.remove(&id);
            }
        }
    }
    Ok(())
}
