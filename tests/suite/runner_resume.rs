//! Bitwise resume: a run stopped by SIGTERM or `--until` and resumed ends with the
//! same state_hash as an uninterrupted run; thread count does not change the result; series.csv
//! holds each output time exactly once after any number of resumes.

use crate::common;
use common::*;
use std::time::{Duration, Instant};

fn straight_hash(job_text: &str, extra: &[&str]) -> (String, Vec<f64>) {
    let dir = tempfile::tempdir().unwrap();
    let job = write(dir.path(), "job.toml", job_text);
    let runs = dir.path().join("runs");
    let o = run(&job, &runs, extra);
    assert_eq!(code(&o), 0, "{}", text(&o));
    let name = toml::from_str::<toml::Value>(job_text).unwrap()["name"]
        .as_str()
        .unwrap()
        .to_string();
    (
        state_hash(&runs.join(&name)),
        series_times(&runs.join(&name)),
    )
}

fn assert_unique_sorted(times: &[f64]) {
    for w in times.windows(2) {
        assert!(
            w[1] > w[0],
            "series times not strictly increasing: {} then {}",
            w[0],
            w[1]
        );
    }
}

#[test]
fn dry_until_and_resume_is_bitwise() {
    let job_text = dry_job("dry-until", 0.06, 0.01, 120);
    let (reference, ref_times) = straight_hash(&job_text, &["--threads", "2"]);

    let dir = tempfile::tempdir().unwrap();
    let job = write(dir.path(), "job.toml", &job_text);
    let runs = dir.path().join("runs");
    for until in ["0.02", "0.04"] {
        let o = run(&job, &runs, &["--until", until, "--threads", "2"]);
        assert_eq!(
            code(&o),
            75,
            "--until {until} must stop with 75: {}",
            text(&o)
        );
    }
    let o = run(&job, &runs, &["--threads", "2"]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("resum"),
        "must say it resumes: {}",
        text(&o)
    );
    let run_dir = runs.join("dry-until");
    assert_eq!(
        state_hash(&run_dir),
        reference,
        "resumed run differs from the uninterrupted one"
    );
    let times = series_times(&run_dir);
    assert_unique_sorted(&times);
    assert_eq!(
        times, ref_times,
        "series.csv must hold each time exactly once"
    );
}

#[test]
fn thread_count_does_not_change_the_state() {
    let job_text = dry_job("dry-threads", 0.03, 0.01, 150);
    let (one, _) = straight_hash(&job_text, &["--threads", "1"]);
    let (two, _) = straight_hash(&job_text, &["--threads", "2"]);
    assert_eq!(one, two);
    let fjob = fluid_job("fluid-threads", 0.02, 0.005);
    let (f1, _) = straight_hash(&fjob, &["--threads", "1"]);
    let (f2, _) = straight_hash(&fjob, &["--threads", "2"]);
    assert_eq!(f1, f2);
}

/// series.csv of a fluid job, mass drift included, is byte for byte the same at 1 and 2 threads.
#[test]
fn thread_count_does_not_change_the_series() {
    let series = |threads: &str| {
        let dir = tempfile::tempdir().unwrap();
        let job = write(
            dir.path(),
            "job.toml",
            &fluid_job("fluid-series", 0.02, 0.001),
        );
        let runs = dir.path().join("runs");
        let o = run(&job, &runs, &["--threads", threads]);
        assert_eq!(code(&o), 0, "{}", text(&o));
        std::fs::read_to_string(runs.join("fluid-series").join("series.csv")).unwrap()
    };
    let one = series("1");
    assert_eq!(one, series("2"));
    let mut lines = one.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header.iter().position(|&c| c == "mass_drift").unwrap();
    let drift: Vec<f64> = lines
        .map(|l| l.split(',').nth(col).unwrap().parse().unwrap())
        .collect();
    assert!(drift.len() > 10, "{drift:?}");
    // The f32 channel's drift is round-off, but not zero: the column is a real sum.
    assert!(drift.iter().any(|&d| d != 0.0), "{drift:?}");
}

#[test]
fn fluid_until_and_resume_is_bitwise() {
    let job_text = fluid_job("fluid-until", 0.03, 0.005);
    let (reference, ref_times) = straight_hash(&job_text, &[]);
    let dir = tempfile::tempdir().unwrap();
    let job = write(dir.path(), "job.toml", &job_text);
    let runs = dir.path().join("runs");
    let o = run(&job, &runs, &["--until", "0.0123"]);
    assert_eq!(code(&o), 75, "{}", text(&o));
    let o = run(&job, &runs, &[]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    let run_dir = runs.join("fluid-until");
    assert_eq!(state_hash(&run_dir), reference);
    assert_eq!(series_times(&run_dir), ref_times);
}

/// SIGTERM at about 1/3 and 2/3 of the run: each stop exits 75 after a checkpoint, the resumed run
/// ends bitwise where the uninterrupted one ends.
#[test]
fn sigterm_twice_then_resume_is_bitwise() {
    let job_text = dry_job("dry-term", 0.4, 0.05, 150);
    let t0 = Instant::now();
    let (reference, ref_times) = straight_hash(&job_text, &[]);
    let straight = t0.elapsed();

    let dir = tempfile::tempdir().unwrap();
    let job = write(dir.path(), "job.toml", &job_text);
    let runs = dir.path().join("runs");
    let mut stops = 0;
    for _ in 0..2 {
        let child = spawn(&job, &runs, &[]);
        std::thread::sleep(straight.mul_f64(0.33).max(Duration::from_millis(200)));
        signal(&child, libc::SIGTERM);
        let o = child.wait_with_output().unwrap();
        match code(&o) {
            75 => stops += 1,
            0 => break, // finished before the signal arrived (a fast machine): still must match
            c => panic!("unexpected exit {c}: {}", text(&o)),
        }
    }
    assert!(stops >= 1, "the signal never interrupted the run");
    let o = run(&job, &runs, &[]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    let run_dir = runs.join("dry-term");
    assert_eq!(state_hash(&run_dir), reference);
    assert_eq!(series_times(&run_dir), ref_times);
}

/// A series row takes its fluid mass and guard from the next step's observation of its state
/// where nothing else is written at its step, and from the read pass where a VTK frame, a
/// checkpoint or a stop is: series.csv is byte for byte the same either way, and across a stop
/// with `--until` at a row and a resume.
#[test]
fn series_rows_are_the_same_from_the_observing_step_and_from_the_read_pass() {
    // 200 steps of 1e-4 s: a row every 5 steps, checkpoints at steps 100 and 200.
    let observed =
        fluid_job("fluid-rows", 0.02, 0.01).replace("series_every = 0.01", "series_every = 0.0005");
    let passed = observed.replace(
        "series_every = 0.0005",
        "series_every = 0.0005\nvtk_every = 0.0005",
    );
    assert_ne!(observed, passed);
    let series = |job_text: &str, stops: &[&str]| {
        let dir = tempfile::tempdir().unwrap();
        let job = write(dir.path(), "job.toml", job_text);
        let runs = dir.path().join("runs");
        for until in stops {
            let o = run(&job, &runs, &["--until", until]);
            assert_eq!(code(&o), 75, "{}", text(&o));
        }
        let o = run(&job, &runs, &[]);
        assert_eq!(code(&o), 0, "{}", text(&o));
        std::fs::read_to_string(runs.join("fluid-rows").join("series.csv")).unwrap()
    };
    let a = series(&observed, &[]);
    assert_eq!(a.lines().count(), 1 + 41, "{a}");
    assert_eq!(a, series(&passed, &[]), "observing step against read pass");
    assert_eq!(a, series(&observed, &["0.0125", "0.0151"]), "with stops");
}
