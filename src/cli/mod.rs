//! The command line: `run`, `check`, `inspect`, `plot`, `bench` (docs/design.md, "Command line").
//!
//! This layer only parses arguments, sets up logging and threads, and maps results to exit
//! codes; the work is in [`crate::job`].

pub mod commands;

use crate::bench::accuracy::AccuracyError;
use crate::bench::BenchError;
use crate::run::runner::{Outcome, RunError, RunOptions};
use commands::CommandError;

use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// The exit codes (README.md, "Exit codes").
pub mod exit {
    /// Finished.
    pub const OK: i32 = 0;
    /// Anything else (I/O failure, failed checkpoint write, ...).
    pub const FAILURE: i32 = 1;
    /// Invalid job or usage.
    pub const INVALID: i32 = 2;
    /// Numerical instability detected; the last good checkpoint is kept.
    pub const UNSTABLE: i32 = 3;
    /// Stopped by a signal or `--max-wall` after writing a checkpoint: run again to resume.
    pub const STOPPED: i32 = 75;
}

/// lbdem: D3Q19 lattice Boltzmann + Hertz-Mindlin DEM (immersed moving boundary), as batch jobs.
#[derive(Parser, Debug)]
#[command(name = "lbdem", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run one or more jobs (each resumes from its newest valid checkpoint unless --fresh).
    Run(RunArgs),
    /// Validate a job and print every derived parameter and estimate.
    Check {
        /// The job file.
        job: PathBuf,
    },
    /// Describe a checkpoint or run folder: header, lineage, sections, checksums, state_hash.
    Inspect {
        /// A checkpoint file or a run folder (its newest valid checkpoint).
        path: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
        /// Print the particle table as CSV (id, x, y, z, vx, vy, vz, wx, wy, wz, diameter).
        #[arg(long)]
        particles: bool,
    },
    /// Regenerate plots from series.csv and the checkpoints of one or more run folders
    /// (several runs: also a comparison figure).
    Plot {
        /// Run folders.
        #[arg(required = true)]
        run_dirs: Vec<PathBuf>,
    },
    /// Speed and accuracy-versus-cost benchmarks.
    Bench(crate::bench::BenchArgs),
}

/// Arguments of `lbdem run`.
#[derive(clap::Args, Debug, Clone)]
pub struct RunArgs {
    /// Job files, run in order (a collapse runs its deposition first when needed).
    #[arg(required = true)]
    pub jobs: Vec<PathBuf>,
    /// Folder holding the run folders.
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
    /// Most worker threads (default and upper limit: the cores this process may use, from its
    /// CPU affinity, cgroup quota and SLURM_CPUS_PER_TASK).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Start over: delete the named jobs' checkpoints and outputs first.
    #[arg(long)]
    pub fresh: bool,
    /// Stop (with a checkpoint, exit 75) once this much simulated time of the job is done.
    #[arg(long, value_name = "SECONDS")]
    pub until: Option<f64>,
    /// Stop (with a checkpoint, exit 75) after this much wall time, e.g. 23h50m.
    #[arg(long, value_name = "DURATION", value_parser = crate::job::duration::parse_duration_arg)]
    pub max_wall: Option<std::time::Duration>,
    /// Run even if the memory estimate exceeds the available memory.
    #[arg(long)]
    pub force: bool,
    /// Run the named jobs side by side instead of one after the other, each with a share of the
    /// threads: max(1, threads / jobs), the remainder one more each for the first jobs. Their
    /// parents that still need running run first, one at a time with all threads. Each job's
    /// result is bitwise the same as when run alone.
    #[arg(long)]
    pub concurrent: bool,
}

/// Entry point of the binary; returns the process exit code. The only place where an error
/// becomes an exit code (the table in README.md, "Exit codes").
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            // Printing the usage message to a closed terminal is all that can fail here.
            let _ = e.print();
            return match e.kind() {
                clap::error::ErrorKind::DisplayHelp | clap::error::ErrorKind::DisplayVersion => {
                    exit::OK
                }
                _ => exit::INVALID,
            };
        }
    };
    crate::run::logging::init_stderr();
    let result = match cli.command {
        Command::Run(args) => match crate::run::runner::run_jobs(&args.options()) {
            Ok(Outcome::Finished) => return exit::OK,
            Ok(Outcome::Stopped) => return exit::STOPPED,
            Err(e) => Err(Failure::Run(e)),
        },
        Command::Check { job } => commands::check(&job).map_err(Failure::Command),
        Command::Inspect {
            path,
            json,
            particles,
        } => commands::inspect(&path, json, particles).map_err(Failure::Command),
        Command::Plot { run_dirs } => commands::plot(&run_dirs).map_err(Failure::Command),
        Command::Bench(args) => crate::bench::run(&args).map_err(Failure::Bench),
    };
    match result {
        Ok(()) => exit::OK,
        Err(f) => {
            eprintln!("error: {f}");
            f.exit_code()
        }
    }
}

/// A failed command, whatever its kind.
#[derive(Debug, thiserror::Error)]
enum Failure {
    #[error("{0}")]
    Run(RunError),
    #[error("{0}")]
    Command(CommandError),
    #[error("{0}")]
    Bench(BenchError),
}

impl Failure {
    fn exit_code(&self) -> i32 {
        match self {
            Failure::Run(e) => run_exit_code(e),
            Failure::Command(CommandError::Job(_)) => exit::INVALID,
            Failure::Command(_) => exit::FAILURE,
            Failure::Bench(e) => match e {
                BenchError::Invalid(_) => exit::INVALID,
                BenchError::Unstable(_) => exit::UNSTABLE,
                BenchError::Run(r) => run_exit_code(r),
                BenchError::Accuracy(AccuracyError::Invalid(_)) => exit::INVALID,
                BenchError::Accuracy(AccuracyError::Unstable(_)) => exit::UNSTABLE,
                _ => exit::FAILURE,
            },
        }
    }
}

/// A job the runner refuses is invalid input (2); an unstable state is 3; the rest is 1.
fn run_exit_code(e: &RunError) -> i32 {
    match e {
        RunError::Job(_)
        | RunError::Scene { .. }
        | RunError::ParentCycle(_)
        | RunError::Memory { .. } => exit::INVALID,
        RunError::Unstable { .. } | RunError::UnsoundCheckpoint(_) => exit::UNSTABLE,
        _ => exit::FAILURE,
    }
}

impl RunArgs {
    /// The runner's options.
    fn options(&self) -> RunOptions {
        RunOptions {
            jobs: self.jobs.clone(),
            runs_dir: self.runs.clone(),
            threads: self.threads,
            fresh: self.fresh,
            until_s: self.until,
            max_wall: self.max_wall,
            force: self.force,
            concurrent: self.concurrent,
        }
    }
}
