//! bench_accuracy (to be written).

/// Arguments (to be defined).
#[derive(clap::Args, Debug, Clone)]
pub struct Args {}

/// Run it; returns the exit code.
pub fn run(_args: &Args, _out: &std::path::Path) -> i32 {
    eprintln!("not built yet");
    crate::cli::exit::FAILURE
}
