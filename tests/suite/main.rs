//! The integration tests, one module per concern, built into one test binary so that the
//! library's generic code is compiled and linked once, not once per test file (the suite's
//! build time: docs/notes/history.md). Run one module with
//! `cargo test --release --test suite MODULE::` (for example `coupling_build::`).
//! tests/slurm.rs, which prints its own log, stays a binary of its own.

mod common;

mod bench_accuracy;
mod bench_collapse;
mod check_speeds;
mod checkpoint_bench;
mod checkpoint_folder;
mod checkpoint_format;
mod checkpoint_kill;
mod checkpoint_stop;
mod cli_bad_input;
mod coupling_bench;
mod coupling_build;
mod coupling_fluid;
mod coupling_geometry;
mod coupling_mass;
mod coupling_settling;
mod dem_contact;
mod dem_deposition;
mod dem_determinism;
mod dem_dynamics;
mod job_errors;
mod job_files;
mod job_fuzz;
mod job_spec;
mod lbm_channel;
mod lbm_conservation;
mod lbm_decay;
mod lbm_f16;
mod lbm_psm;
mod lock_run;
mod lock_signals;
mod lubrication;
mod observe_probe;
mod output_plot;
mod output_series;
mod output_summary;
mod output_vtk;
mod runner_concurrent;
mod runner_coupled;
mod runner_crash;
mod runner_fork;
mod runner_resume;
mod stability_check;
mod stability_guard;
