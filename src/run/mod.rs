//! The runner: the run loop that drives a [`crate::sim::State`] through a job, and everything
//! around it that a long unattended run needs: the run folder, its lock, stop signals,
//! schedules in integer steps, progress, logging and the output writers.
//!
//! The runner never touches a distribution: it asks the state to advance, to observe itself
//! and to encode itself into a checkpoint, and decides when each happens.

pub mod folder;
pub mod lock;
pub mod logging;
pub mod outputs;
pub mod progress;
pub mod runner;
pub mod schedule;
pub mod signals;
pub mod threads;
