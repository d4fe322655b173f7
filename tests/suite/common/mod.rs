//! Shared by the command-line integration tests: write a job, run the binary, read
//! state hashes and series.
#![allow(dead_code)]

pub mod decay;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// Path of the built `lbdem` binary.
pub fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_lbdem"))
}

/// Write `text` as `dir/name`.
pub fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// `lbdem run JOB --runs RUNS extra...`, waiting for it.
pub fn run(job: &Path, runs: &Path, extra: &[&str]) -> Output {
    Command::new(bin())
        .arg("run")
        .arg(job)
        .arg("--runs")
        .arg(runs)
        .args(extra)
        .stdin(Stdio::null())
        .output()
        .expect("spawn lbdem")
}

/// Spawn `lbdem run` without waiting.
pub fn spawn(job: &Path, runs: &Path, extra: &[&str]) -> std::process::Child {
    Command::new(bin())
        .arg("run")
        .arg(job)
        .arg("--runs")
        .arg(runs)
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn lbdem")
}

/// Exit code of an output (signals count as failures here).
pub fn code(o: &Output) -> i32 {
    o.status.code().unwrap_or(-1)
}

/// Both streams, for assertion messages.
pub fn text(o: &Output) -> String {
    format!(
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// `lbdem inspect PATH --json`, parsed.
pub fn inspect_json(path: &Path) -> serde_json::Value {
    let o = Command::new(bin())
        .arg("inspect")
        .arg(path)
        .arg("--json")
        .output()
        .unwrap();
    assert_eq!(code(&o), 0, "inspect failed: {}", text(&o));
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("inspect json: {e}: {}", text(&o)))
}

/// The `state_hash` of a run folder's newest valid checkpoint (final when finished).
pub fn state_hash(run_dir: &Path) -> String {
    let v = inspect_json(run_dir);
    v["state_hash"]
        .as_str()
        .map(str::to_string)
        .unwrap_or_else(|| v["state_hash"].to_string())
}

/// Send a signal to a child.
pub fn signal(child: &std::process::Child, sig: i32) {
    unsafe {
        libc::kill(child.id() as i32, sig);
    }
}

/// Number of data rows of series.csv whose first column (time) parses, and those times.
pub fn series_times(run_dir: &Path) -> Vec<f64> {
    let text = std::fs::read_to_string(run_dir.join("series.csv")).unwrap_or_default();
    text.lines()
        .skip(1)
        .filter_map(|l| l.split(',').next()?.trim().parse().ok())
        .collect()
}

/// A small dry DEM job: `count` paper-like grains (softened, E = 1e7) settling in a 10 x 10 x 4 mm
/// box, periodic in z, checkpointing every `ckpt_every` s of simulated time.
pub fn dry_job(name: &str, end_s: f64, ckpt_every: f64, count: usize) -> String {
    format!(
        r#"name = "{name}"
[domain]
size = [0.010, 0.010, 0.004]
periodic = [false, false, true]
gravity = [0.0, -9.81, 0.0]

[particles]
diameter = 0.8e-3
density = 2500.0
youngs_modulus = 1.0e7
poisson_ratio = 0.24
restitution = 0.65
friction = 0.4
time_step = "auto"

[particles.insert]
region = {{ min = [0.0, 0.0, 0.0], max = [0.010, 0.010, 0.004] }}
count = {count}
seed = 7

[time]
end = {end_s}

[checkpoint]
every = {ckpt_every}
keep = 3

[output]
series_every = 0.002
"#
    )
}

/// A small fluid-only job: body-force-driven channel flow between walls in y, periodic x and z.
pub fn fluid_job(name: &str, end_s: f64, ckpt_every: f64) -> String {
    format!(
        r#"name = "{name}"
[domain]
size = [0.0016, 0.0024, 0.0016]
periodic = [true, false, true]
gravity = [0.0, 0.0, 0.0]

[fluid]
density = 1000.0
viscosity = 0.01
cell_size = 1.0e-4
tau = 0.8
body_force = [200.0, 0.0, 0.0]
probes = [[0.0008, 0.0012, 0.0008]]

[time]
end = {end_s}

[checkpoint]
every = {ckpt_every}
keep = 2

[output]
series_every = {ckpt_every}
"#
    )
}

/// A dry fork of the job file `parent` (relative to the fork's folder): the parent's grains
/// with friction `mu`, 0.01 s, checkpoints every 0.005 s.
pub fn fork_job(name: &str, parent: &str, mu: f64) -> String {
    format!(
        r#"name = "{name}"
[start]
from = "{parent}"

[particles]
diameter = 0.8e-3
density = 2500.0
youngs_modulus = 1.0e7
poisson_ratio = 0.24
restitution = 0.65
friction = {mu}
time_step = "auto"

[time]
end = 0.01

[checkpoint]
every = 0.005

[output]
series_every = 0.002
"#
    )
}
