//! Progress on stderr: a bar on a terminal (simulated time, ETA, speeds), plain periodic log
//! lines otherwise (batch logs).

use crate::sim::{Model, State};
use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Set while several jobs run side by side: one terminal bar per job would overwrite each
/// other, so every job reports with plain periodic log lines instead.
static PLAIN_LINES: AtomicBool = AtomicBool::new(false);

/// Report with plain log lines even on a terminal (`lbdem run --concurrent`).
pub fn set_plain_lines(plain: bool) {
    PLAIN_LINES.store(plain, Ordering::Relaxed);
}

/// Progress reporter of one run.
pub struct Progress {
    bar: Option<ProgressBar>,
    name: String,
    end_step: u64,
    start: Instant,
    start_step: u64,
    last_line: Instant,
    every: Duration,
    last_bar: Instant,
}

/// How often the terminal bar's message is formatted anew. Why: the runner reports after
/// every fluid step, and formatting the speeds each time was most of its own time between
/// steps (1.0-1.45 us per step against 0.21 us without, a 16^3 fluid job on the 2-core Zen 3;
/// docs/lbm-performance.md, "Observers"); a terminal shows a few updates a second at most.
const BAR_EVERY: Duration = Duration::from_millis(200);

impl Progress {
    /// Start reporting; `end_step` is the job's last step (an estimate for depositions).
    pub fn new(name: &str, end_step: u64, step: u64, _model: &Model) -> Self {
        let bar =
            (std::io::stderr().is_terminal() && !PLAIN_LINES.load(Ordering::Relaxed)).then(|| {
                let b = ProgressBar::new(end_step.max(1));
                b.set_style(
                    ProgressStyle::with_template(
                        "{prefix} [{bar:30}] {percent:>3}% {msg} ETA {eta}",
                    )
                    .unwrap_or_else(|_| ProgressStyle::default_bar())
                    .progress_chars("=> "),
                );
                b.set_prefix(name.to_string());
                b.set_position(step);
                b
            });
        Self {
            bar,
            name: name.to_string(),
            end_step,
            start: Instant::now(),
            start_step: step,
            last_line: Instant::now(),
            every: Duration::from_secs(30),
            last_bar: Instant::now()
                .checked_sub(BAR_EVERY)
                .unwrap_or_else(Instant::now),
        }
    }

    /// Report the state after a chunk of steps.
    pub fn update(&mut self, state: &State, model: &Model) {
        let step = state.clock.step;
        let due = if self.bar.is_some() {
            self.last_bar.elapsed() >= BAR_EVERY
        } else {
            self.last_line.elapsed() >= self.every
        };
        if let Some(b) = &self.bar {
            b.set_position(step.min(self.end_step));
        }
        if !due {
            return;
        }
        let wall = self.start.elapsed().as_secs_f64().max(1e-9);
        let done = step.saturating_sub(self.start_step);
        let speeds = model.speed_summary(done, wall, state);
        let msg = format!("t = {:.4} s, {speeds}", state.clock.time_s());
        if let Some(b) = &self.bar {
            self.last_bar = Instant::now();
            b.set_message(msg);
        } else {
            self.last_line = Instant::now();
            let frac = step as f64 / self.end_step.max(1) as f64;
            let eta = if done > 0 {
                (self.end_step.saturating_sub(step)) as f64 * wall / done as f64
            } else {
                f64::NAN
            };
            tracing::info!(
                "{}: step {step}/{} ({:.1}%), {msg}, ETA {:.0} s",
                self.name,
                self.end_step,
                100.0 * frac,
                eta
            );
        }
    }

    /// Clear the bar.
    pub fn finish(&mut self) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
    }
}
