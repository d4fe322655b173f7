//! `State`: everything that evolves, in one place, so that a checkpoint and the state hash
//! cover exactly the same data.
//!
//! The fluid (when the job has one), the particles with their contacts and walls (when it has
//! any), the clock, the deposition stage and the observers' reference data. Derived structures
//! (neighbour lists, the partially-saturated cell set, scratch buffers) are not state: they are
//! rebuilt from the state and, by construction of the kernels, never change a result.

use serde::{Deserialize, Serialize};

/// Simulated time bookkeeping.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Clock {
    /// Steps done in this job: fluid steps when there is a fluid, DEM steps otherwise.
    pub step: u64,
    /// Length of one step (s). Time is `step * dt_s`, never accumulated, so it does not drift.
    pub dt_s: f64,
    /// Simulated time along the whole lineage before this job started (s): a fork restarts its
    /// own time at 0 (DESIGN §3) but records where its parent ended.
    pub lineage_offset_s: f64,
}

impl Clock {
    /// Simulated time of this job (s).
    pub fn time_s(&self) -> f64 {
        self.step as f64 * self.dt_s
    }
    /// Simulated time along the whole lineage (s).
    pub fn lineage_time_s(&self) -> f64 {
        self.lineage_offset_s + self.time_s()
    }
}

/// Stage of a job: a deposition settles, trims and settles again; other jobs just run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Stage {
    /// A plain run to the end time.
    Run,
    /// Deposition: first settling, until the kinetic-energy criterion (or the end time).
    Settle,
    /// Deposition: settling again after the grains above `trim_above` were removed.
    FinalSettle {
        /// Step at which the trim happened.
        trimmed_at_step: u64,
    },
    /// Finished.
    Done,
}

/// Reference data of the observers, kept across resumes.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ObserverState {
    /// Particle positions at the start of this job (m), by particle slot, for xy-displacement.
    pub reference_pos_m: Vec<[f64; 3]>,
    /// Fluid mass at the start of this job (lattice units), for the mass drift.
    pub initial_fluid_mass: Option<f64>,
}
