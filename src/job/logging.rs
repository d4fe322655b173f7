//! Logging: human-readable lines on stderr, and structured (JSON) lines in the current run's
//! `run.log`. The file target is switched per run by [`set_run_log`].

use std::fs::File;
use std::io::Write;
use std::path::Path;
use std::sync::{Arc, Mutex, OnceLock};
use tracing_subscriber::fmt::MakeWriter;
use tracing_subscriber::prelude::*;
use tracing_subscriber::EnvFilter;

static RUN_LOG: OnceLock<Arc<Mutex<Option<File>>>> = OnceLock::new();

fn run_log_slot() -> &'static Arc<Mutex<Option<File>>> {
    RUN_LOG.get_or_init(|| Arc::new(Mutex::new(None)))
}

/// Writer that appends to the current run's log file, or discards when there is none.
#[derive(Clone)]
pub struct RunLogWriter;

impl Write for RunLogWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if let Ok(mut g) = run_log_slot().lock() {
            if let Some(f) = g.as_mut() {
                return f.write(buf);
            }
        }
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        if let Ok(mut g) = run_log_slot().lock() {
            if let Some(f) = g.as_mut() {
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

/// Direct structured log lines to `path` (appending), or stop writing them with `None`.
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
    if let Ok(mut g) = run_log_slot().lock() {
        *g = file;
    }
    Ok(())
}
