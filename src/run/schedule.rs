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
    fn events_in_steps() {
        let s = Schedule {
            series_every: 10,
            vtk_every: Some(25),
            checkpoint_every: Some(40),
            every_wall: None,
            keep: 3,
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
