//! When things happen, in integer steps: series rows, VTK frames, checkpoints, the end.
//!
//! Intervals given in simulated seconds are turned into step counts once (`round(every/dt)`,
//! at least 1), so the output times of a resumed run are exactly those of an uninterrupted run.

use std::time::Duration;

/// The schedule of one job.
#[derive(Clone, Debug)]
pub struct Schedule {
    /// Steps between series rows.
    pub series_every: u64,
    /// Steps between VTK frames (None: no VTK).
    pub vtk_every: Option<u64>,
    /// Steps between periodic checkpoints (None: simulated-time checkpoints off).
    pub checkpoint_every: Option<u64>,
    /// Wall time between checkpoints.
    pub every_wall: Option<Duration>,
    /// Periodic checkpoints kept.
    pub keep: usize,
    /// Compression of periodic and final checkpoints.
    pub level: crate::checkpoint::Setting,
    /// Compression of the checkpoint written on a stop signal.
    pub on_stop_level: crate::checkpoint::Setting,
    /// Time between the scheduler's stop signal and its SIGKILL, if known.
    pub grace_period: Option<Duration>,
    /// Last step of the job (for a deposition: of its first settling stage).
    pub end_step: u64,
    /// For depositions: the longest final settling after the trim, in steps.
    pub final_settle_steps: u64,
    /// Steps between kinetic-energy checks of a deposition.
    pub settle_check_every: u64,
}

/// The fewest steps between series rows when the job does not set `series_every`.
///
/// Why: with a fluid a row costs about one step (the guard and mass pass reads the whole
/// lattice; docs/lbm-performance.md, "Observers"), so the default of end / 500 would put a
/// row at every step or two of a job shorter than a few thousand steps and make the rows
/// most of its run time. Ten steps keep them near a tenth at most.
pub const DEFAULT_MIN_SERIES_STEPS: u64 = 10;

/// The environment variable that overrides `[checkpoint] grace_period`, in seconds. Slurm
/// does not put its KillWait into a job's environment; a batch script (or a site's prolog)
/// may export it from `scontrol show config`.
pub const GRACE_PERIOD_ENV: &str = "SLURM_KILL_WAIT";

/// The grace period: [`GRACE_PERIOD_ENV`] when it holds a positive number of seconds, else the
/// job's `[checkpoint] grace_period`.
fn grace_period(spec: &crate::job::spec::JobSpec) -> Option<Duration> {
    grace_from(
        std::env::var(GRACE_PERIOD_ENV).ok().as_deref(),
        spec.checkpoint.grace_period.map(|w| w.seconds),
    )
}

fn grace_from(env: Option<&str>, job_s: Option<f64>) -> Option<Duration> {
    env.and_then(|v| v.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s > 0.0)
        .or(job_s)
        .map(Duration::from_secs_f64)
}

/// Interval in seconds -> steps (at least 1).
pub fn steps_of(every_s: f64, dt_s: f64) -> u64 {
    ((every_s / dt_s).round() as u64).max(1)
}

fn next_multiple(after: u64, every: u64) -> u64 {
    (after / every + 1) * every
}

impl Schedule {
    /// The first step after `now` at which something must happen (the runner advances to it).
    pub fn next_event(&self, now: u64, stage_end: u64) -> u64 {
        let mut next = stage_end.max(now + 1);
        next = next.min(next_multiple(now, self.series_every));
        if let Some(v) = self.vtk_every {
            next = next.min(next_multiple(now, v));
        }
        if let Some(c) = self.checkpoint_every {
            next = next.min(next_multiple(now, c));
        }
        next
    }
    /// Whether a series row is due at `step`.
    pub fn is_series_step(&self, step: u64) -> bool {
        step.is_multiple_of(self.series_every)
    }
    /// Whether a VTK frame is due at `step`.
    pub fn is_vtk_step(&self, step: u64) -> bool {
        self.vtk_every.is_some_and(|v| step.is_multiple_of(v))
    }
    /// Whether a periodic checkpoint is due at `step`.
    pub fn is_checkpoint_step(&self, step: u64) -> bool {
        self.checkpoint_every
            .is_some_and(|c| step.is_multiple_of(c))
    }
}

impl Schedule {
    /// The schedule of a job: its `[checkpoint]` and `[output]` tables over the model's step.
    pub fn from_job(spec: &crate::job::spec::JobSpec, model: &crate::sim::Model) -> Self {
        let dt = model.dt_s;
        let end_s = model.end_step as f64 * dt;
        // Without `series_every`, at most about 500 rows over the run, and no closer than
        // DEFAULT_MIN_SERIES_STEPS (or the whole run, if shorter).
        let series_every = match spec.output.series_every {
            Some(every) => steps_of(every, dt),
            None => {
                steps_of(end_s / 500.0, dt).max(DEFAULT_MIN_SERIES_STEPS.min(model.end_step.max(1)))
            }
        };
        Schedule {
            series_every,
            vtk_every: spec.output.vtk_every.map(|v| steps_of(v, dt)),
            checkpoint_every: spec.checkpoint.every.map(|v| steps_of(v, dt)),
            every_wall: spec
                .checkpoint
                .every_wall
                .as_ref()
                .map(|w| Duration::from_secs_f64(w.seconds)),
            keep: spec.checkpoint.keep.max(1) as usize,
            level: spec.checkpoint.level,
            on_stop_level: spec.checkpoint.on_stop_level,
            grace_period: grace_period(spec),
            end_step: model.end_step,
            final_settle_steps: model
                .deposition
                .as_ref()
                .map_or(0, |d| d.final_settle_steps),
            settle_check_every: series_every,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_environment_overrides_the_grace_period_when_it_is_a_number() {
        let d = Duration::from_secs_f64;
        assert_eq!(grace_from(Some("12"), Some(30.0)), Some(d(12.0)));
        assert_eq!(grace_from(Some(" 7.5 "), None), Some(d(7.5)));
        assert_eq!(grace_from(Some("soon"), Some(30.0)), Some(d(30.0)));
        assert_eq!(grace_from(Some("0"), Some(30.0)), Some(d(30.0)));
        assert_eq!(grace_from(None, None), None);
    }
    #[test]
    fn events_in_steps() {
        let s = Schedule {
            series_every: 10,
            vtk_every: Some(25),
            checkpoint_every: Some(40),
            every_wall: None,
            keep: 3,
            level: Default::default(),
            on_stop_level: crate::checkpoint::Setting::Fast,
            grace_period: None,
            end_step: 100,
            final_settle_steps: 0,
            settle_check_every: 10,
        };
        assert_eq!(s.next_event(0, 100), 10);
        assert_eq!(s.next_event(20, 100), 25);
        assert_eq!(s.next_event(38, 100), 40);
        assert_eq!(s.next_event(99, 100), 100);
        assert_eq!(steps_of(0.004, 2e-5), 200);
        assert_eq!(steps_of(1e-9, 1.0), 1);
    }
}
