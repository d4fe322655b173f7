//! The checkpoint at a stop: a stop signal during a periodic write leaves a valid newest file
//! and no second write; a stop checkpoint that cannot be written within the scheduler's grace
//! period is not attempted and the newest periodic checkpoint is the resume point; a
//! checkpoint of format version 1 still resumes. Every case ends bitwise where an
//! uninterrupted run ends.

use crate::common;
use common::*;
use rand::{Rng, SeedableRng};
use std::path::Path;
use std::time::{Duration, Instant};

/// A fluid-only channel flow of `cells` = (0.0016 / dx) x (0.0024 / dx) x (0.0016 / dx),
/// tau 0.8 (dt = 0.1 dx^2 / nu), `steps` steps, a checkpoint every `every` steps.
fn channel(name: &str, dx: f64, steps: u64, every: u64) -> String {
    // dt = (tau - 1/2) / 3 dx^2 / nu with nu = mu / rho = 1e-5 m^2/s.
    let dt = 0.1 * dx * dx / 1e-5;
    format!(
        r#"name = "{name}"
[domain]
size = [0.0016, 0.0024, 0.0016]
periodic = [true, false, true]
gravity = [0.0, 0.0, 0.0]

[fluid]
density = 1000.0
viscosity = 0.01
cell_size = {dx:e}
tau = 0.8
body_force = [200.0, 0.0, 0.0]

[time]
end = {end:e}

[checkpoint]
every = {every_s:e}
keep = 2

[output]
series_every = {every_s:e}
"#,
        end = dt * steps as f64,
        every_s = dt * every as f64,
    )
}

/// Every checkpoint listed in the folder opens and verifies.
fn all_checkpoints_valid(run_dir: &Path) -> usize {
    let list = lbdem::checkpoint::list_checkpoints(&run_dir.join("checkpoints"));
    for p in &list {
        let c = lbdem::checkpoint::Checkpoint::open(p)
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        c.verify()
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    }
    list.len()
}

/// The paths of the checkpoints a run's log says it wrote.
fn written(log: &str) -> Vec<String> {
    log.lines()
        .filter_map(|l| l.split(" INFO checkpoint ").nth(1))
        .filter_map(|r| r.split(" (").next())
        .map(str::to_string)
        .collect()
}

/// Waits (up to a minute) until the run folder lists other checkpoints than `before`.
fn wait_for_a_new_checkpoint(run_dir: &Path, before: &[std::path::PathBuf]) {
    let t = Instant::now();
    while lbdem::checkpoint::list_checkpoints(&run_dir.join("checkpoints")) == before
        && t.elapsed() < Duration::from_secs(60)
    {
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn reference_hash(dir: &Path, job_text: &str) -> String {
    let job = write(dir, "reference.toml", job_text);
    let runs = dir.join("reference-runs");
    let o = run(&job, &runs, &["--threads", "2"]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    let name = job_text
        .lines()
        .next()
        .and_then(|l| l.split('"').nth(1))
        .unwrap();
    state_hash(&runs.join(name))
}

/// 393,216 cells: a checkpoint (30 MB raw) takes far longer than the two steps between
/// checkpoints, so a signal at a random moment most likely arrives during a periodic write.
/// The runner must then stop with that checkpoint as the resume point (not write the same step
/// again), every file in the folder must be complete, and the resumed runs must end bitwise
/// where an uninterrupted run ends.
#[test]
fn a_stop_during_a_periodic_write_leaves_a_valid_newest_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let text_job = channel("busy", 2.5e-5, 240, 2);
    let reference = reference_hash(dir.path(), &text_job);
    let job = write(dir.path(), "busy.toml", &text_job);
    let runs = dir.path().join("runs");
    let run_dir = runs.join("busy");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2026);
    let (mut stops, mut during_write) = (0, 0);
    for round in 0..8 {
        let before = lbdem::checkpoint::list_checkpoints(&run_dir.join("checkpoints"));
        let child = spawn(&job, &runs, &["--threads", "2"]);
        // Once this run has written a checkpoint, at a random moment within the next few.
        wait_for_a_new_checkpoint(&run_dir, &before);
        std::thread::sleep(Duration::from_millis(rng.random_range(10..300)));
        signal(&child, libc::SIGTERM);
        let o = child.wait_with_output().unwrap();
        let log = text(&o);
        match code(&o) {
            0 => break,
            75 => {}
            c => panic!("round {round}: exit {c}: {log}"),
        }
        stops += 1;
        if log.contains("the checkpoint of this step") {
            during_write += 1;
        }
        // The stop did not write the same step twice.
        let mut paths = written(&log);
        let n = paths.len();
        paths.dedup();
        assert_eq!(paths.len(), n, "round {round}: a step written twice: {log}");
        assert!(all_checkpoints_valid(&run_dir) >= 1, "round {round}");
    }
    assert!(stops >= 2, "only {stops} stops");
    assert!(
        during_write >= 1,
        "no signal of {stops} arrived during or right after a periodic write"
    );
    let o = run(&job, &runs, &["--threads", "2"]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    assert_eq!(state_hash(&run_dir), reference);
    println!("{stops} stops, {during_write} during or right after a periodic write");
}

/// With a grace period shorter than the measured write time (SLURM_KILL_WAIT = 0.1 ms), the
/// runner warns at the start, and on SIGTERM it exits 75 without writing: the newest
/// periodic checkpoint is the resume point and the run still ends bitwise.
#[test]
fn a_stop_checkpoint_that_cannot_meet_the_grace_period_is_not_attempted() {
    let dir = tempfile::tempdir().unwrap();
    let text_job = channel("graced", 5e-5, 2000, 100);
    let reference = reference_hash(dir.path(), &text_job);
    let job = write(dir.path(), "graced.toml", &text_job);
    let runs = dir.path().join("runs");
    let run_dir = runs.join("graced");
    let mut skipped = 0;
    for round in 0..6 {
        let before: Vec<_> = lbdem::checkpoint::list_checkpoints(&run_dir.join("checkpoints"));
        let child = std::process::Command::new(bin())
            .arg("run")
            .arg(&job)
            .arg("--runs")
            .arg(&runs)
            .args(["--threads", "2"])
            .env("SLURM_KILL_WAIT", "0.0001")
            .env("RUST_LOG", "info")
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // Wait for a new periodic checkpoint, then signal between checkpoints.
        wait_for_a_new_checkpoint(&run_dir, &before);
        std::thread::sleep(Duration::from_millis(15));
        signal(&child, libc::SIGTERM);
        let o = child.wait_with_output().unwrap();
        let log = text(&o);
        match code(&o) {
            0 => break,
            75 => {}
            c => panic!("round {round}: exit {c}: {log}"),
        }
        assert!(
            log.contains("more than the grace period"),
            "round {round}: no warning at the start: {log}"
        );
        if log.contains("without writing a checkpoint") {
            skipped += 1;
            // The resume point is the newest periodic checkpoint, named in the log.
            let newest = &lbdem::checkpoint::list_checkpoints(&run_dir.join("checkpoints"))[0];
            let name = newest.file_name().unwrap().to_string_lossy().into_owned();
            assert!(log.contains(&name), "round {round}: {name} not in {log}");
        }
        all_checkpoints_valid(&run_dir);
    }
    assert!(skipped >= 1, "no stop fell between checkpoints");
    let o = run(&job, &runs, &["--threads", "2"]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    assert_eq!(state_hash(&run_dir), reference);
}

/// A run folder whose newest checkpoint was written in format version 1 (before the lattice
/// filter) resumes and ends bitwise where an uninterrupted run of today's build ends.
#[test]
fn a_run_resumes_from_a_version_1_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let text_job = std::fs::read_to_string(fixtures.join("format-v1.toml")).unwrap();
    let reference = reference_hash(dir.path(), &text_job);
    let job = write(dir.path(), "format-v1.toml", &text_job);
    let runs = dir.path().join("runs");
    let ck = runs.join("format-v1/checkpoints");
    std::fs::create_dir_all(&ck).unwrap();
    std::fs::copy(
        fixtures.join("format-v1-step10.lbdem"),
        ck.join("ckpt-0000000010.lbdem"),
    )
    .unwrap();
    let o = run(&job, &runs, &["--threads", "2"]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    assert!(text(&o).contains("resuming from"), "{}", text(&o));
    assert_eq!(state_hash(&runs.join("format-v1")), reference);
    let v = inspect_json(&runs.join("format-v1"));
    assert_eq!(v["format_version"], lbdem::checkpoint::FORMAT_VERSION);
}
