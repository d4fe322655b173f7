//! Stop requests: SIGTERM, SIGINT and SIGUSR1, and the Slurm end-of-job deadline.
//!
//! Batch schedulers preempt with SIGTERM (then SIGKILL after a grace period), users press
//! Ctrl-C (SIGINT), and `sbatch --signal=B:USR1@300` sends SIGUSR1 five minutes before the
//! wall-clock limit. The first of these signals sets a "stop requested" flag, remembering
//! which signal it was; the runner polls [`StopSignals::stop_requested`] between coupled steps,
//! finishes the current step, writes a checkpoint and exits with [`EXIT_STOPPED`] (75).
//!
//! A second signal exits the process at once with the same code 75, without writing anything:
//! the previous checkpoint is complete (writes are atomic, see `checkpoint`), so running the
//! job again resumes from it, and 75 tells a requeue script to do so. This uses signal-hook's
//! `register_conditional_shutdown`, registered before the flag setter so that the first signal
//! finds the flag unset (signal-hook runs a signal's actions in registration order).
//!
//! The handlers only store to atomics (async-signal-safe). Dropping [`StopSignals`]
//! unregisters them.

use signal_hook::consts::{SIGINT, SIGTERM, SIGUSR1};
use signal_hook::SigId;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Exit code of a run stopped by a signal or a deadline after writing a checkpoint, and of the
/// immediate exit on a second signal (EX_TEMPFAIL of sysexits.h: "try again later").
pub const EXIT_STOPPED: i32 = 75;

/// Why a stop was requested.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// SIGTERM (scheduler preemption, `kill`, `scancel`).
    Sigterm,
    /// SIGINT (Ctrl-C).
    Sigint,
    /// SIGUSR1 (`sbatch --signal=B:USR1@<s>` before the time limit).
    Sigusr1,
    /// A wall-clock deadline (`--max-wall`, SLURM_JOB_END_TIME), set with [`StopSignals::request`].
    Deadline,
}

impl StopReason {
    fn code(self) -> usize {
        match self {
            StopReason::Sigterm => 1,
            StopReason::Sigint => 2,
            StopReason::Sigusr1 => 3,
            StopReason::Deadline => 4,
        }
    }

    fn from_code(c: usize) -> Option<Self> {
        match c {
            1 => Some(StopReason::Sigterm),
            2 => Some(StopReason::Sigint),
            3 => Some(StopReason::Sigusr1),
            4 => Some(StopReason::Deadline),
            _ => None,
        }
    }
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            StopReason::Sigterm => "SIGTERM",
            StopReason::Sigint => "SIGINT",
            StopReason::Sigusr1 => "SIGUSR1",
            StopReason::Deadline => "wall-clock deadline",
        })
    }
}

/// Installed stop-signal handlers and the flag they set.
#[derive(Debug)]
pub struct StopSignals {
    reason: Arc<AtomicUsize>,
    armed: Arc<AtomicBool>,
    ids: Vec<SigId>,
}

impl StopSignals {
    /// Installs handlers for SIGTERM, SIGINT and SIGUSR1. The first sets the stop flag; a
    /// second one exits the process with [`EXIT_STOPPED`] at once.
    pub fn install() -> std::io::Result<StopSignals> {
        let reason = Arc::new(AtomicUsize::new(0));
        let armed = Arc::new(AtomicBool::new(false));
        let mut ids = Vec::new();
        for (sig, why) in [
            (SIGTERM, StopReason::Sigterm),
            (SIGINT, StopReason::Sigint),
            (SIGUSR1, StopReason::Sigusr1),
        ] {
            // Order matters: the shutdown check runs before the flag is set.
            ids.push(signal_hook::flag::register_conditional_shutdown(
                sig,
                EXIT_STOPPED,
                Arc::clone(&armed),
            )?);
            // The first signal's reason wins: set it only if none is recorded yet. A plain
            // compare-exchange on an atomic is async-signal-safe.
            let r = Arc::clone(&reason);
            let code = why.code();
            // SAFETY: the action only performs atomic operations.
            ids.push(unsafe {
                signal_hook::low_level::register(sig, move || {
                    let _ = r.compare_exchange(0, code, Ordering::SeqCst, Ordering::SeqCst);
                })
            }?);
            ids.push(signal_hook::flag::register(sig, Arc::clone(&armed))?);
        }
        Ok(StopSignals { reason, armed, ids })
    }

    /// Which stop was requested first, if any.
    pub fn stop_requested(&self) -> Option<StopReason> {
        StopReason::from_code(self.reason.load(Ordering::SeqCst))
    }

    /// Requests a stop from inside the program (a deadline passed). Like a first signal, it
    /// arms the immediate exit for any signal that follows.
    pub fn request(&self, why: StopReason) {
        let _ = self
            .reason
            .compare_exchange(0, why.code(), Ordering::SeqCst, Ordering::SeqCst);
        self.armed.store(true, Ordering::SeqCst);
    }
}

impl Drop for StopSignals {
    fn drop(&mut self) {
        for id in self.ids.drain(..) {
            signal_hook::low_level::unregister(id);
        }
    }
}

/// Errors of reading a deadline.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DeadlineError {
    /// SLURM_JOB_END_TIME is not a unix time in seconds.
    #[error("SLURM_JOB_END_TIME={value:?} is not a unix time in seconds")]
    BadSlurmEndTime {
        /// The variable's value.
        value: String,
    },
}

/// The wall-clock instant to stop at: `end_unix_s - margin`, from a SLURM_JOB_END_TIME value.
pub fn deadline_from_end_time(value: &str, margin: Duration) -> Result<SystemTime, DeadlineError> {
    let secs: u64 = value
        .trim()
        .parse()
        .map_err(|_| DeadlineError::BadSlurmEndTime {
            value: value.to_string(),
        })?;
    // Clamp at the epoch: SystemTime can represent earlier instants, which would be nonsense here.
    let end = Duration::from_secs(secs);
    Ok(UNIX_EPOCH + end.saturating_sub(margin))
}

/// The deadline from the environment's SLURM_JOB_END_TIME (set by Slurm for batch jobs),
/// `margin` before the job's end: time to finish a step and write a checkpoint. `Ok(None)`
/// outside Slurm.
pub fn slurm_deadline(margin: Duration) -> Result<Option<SystemTime>, DeadlineError> {
    match std::env::var("SLURM_JOB_END_TIME") {
        Ok(v) => deadline_from_end_time(&v, margin).map(Some),
        Err(_) => Ok(None),
    }
}

/// How long before SLURM_JOB_END_TIME to stop, given the time `left` until it when lbdem
/// starts: two minutes (to finish a step and write a checkpoint), or a quarter of `left` when
/// that is shorter, so that a short job (a test's one-minute limit, a run requeued close to
/// its end) still does some work before it stops instead of stopping at once.
pub fn end_time_margin(left: Duration) -> Duration {
    Duration::from_secs(120).min(left / 4)
}

/// The earlier of two optional deadlines (`--max-wall` from the start, and Slurm's).
pub fn earliest(a: Option<SystemTime>, b: Option<SystemTime>) -> Option<SystemTime> {
    match (a, b) {
        (Some(x), Some(y)) => Some(x.min(y)),
        (x, None) => x,
        (None, y) => y,
    }
}

/// Whether `deadline` has passed at `now`.
pub fn deadline_passed(deadline: Option<SystemTime>, now: SystemTime) -> bool {
    deadline.is_some_and(|d| now >= d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn end_time_margin_is_two_minutes_or_a_quarter_of_a_short_job() {
        assert_eq!(
            end_time_margin(Duration::from_secs(86_400)),
            Duration::from_secs(120)
        );
        assert_eq!(
            end_time_margin(Duration::from_secs(480)),
            Duration::from_secs(120)
        );
        assert_eq!(
            end_time_margin(Duration::from_secs(60)),
            Duration::from_secs(15)
        );
        assert_eq!(end_time_margin(Duration::ZERO), Duration::ZERO);
    }
}
