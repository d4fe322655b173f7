//! Crash safety: kill -9 at random moments never leaves a loadable partial checkpoint
//! and the resumed run ends bitwise where the uninterrupted one ends; corrupt or truncated
//! checkpoints are detected and skipped; a second runner on a busy folder exits at once.

use crate::common;
use common::*;
use rand::{Rng, SeedableRng};
use std::time::{Duration, Instant};

#[test]
fn kill_nine_at_random_moments() {
    // Checkpoints every 0.004 s of a 0.12 s run (about 30 of them), so kills land during writes too.
    let job_text = dry_job("dry-kill", 0.12, 0.004, 120);
    let ref_dir = tempfile::tempdir().unwrap();
    let ref_job = write(ref_dir.path(), "job.toml", &job_text);
    let t0 = Instant::now();
    let o = run(&ref_job, &ref_dir.path().join("runs"), &[]);
    let straight = t0.elapsed();
    assert_eq!(code(&o), 0, "{}", text(&o));
    let reference = state_hash(&ref_dir.path().join("runs/dry-kill"));

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2026);
    for trial in 0..20 {
        let dir = tempfile::tempdir().unwrap();
        let job = write(dir.path(), "job.toml", &job_text);
        let runs = dir.path().join("runs");
        // One or two kills per trial at random fractions of the uninterrupted wall time.
        for _ in 0..rng.random_range(1..=2) {
            let child = spawn(&job, &runs, &[]);
            let frac: f64 = rng.random_range(0.05..0.9);
            std::thread::sleep(straight.mul_f64(frac).max(Duration::from_millis(5)));
            signal(&child, libc::SIGKILL);
            let _ = child.wait_with_output();
        }
        let o = run(&job, &runs, &[]);
        assert_eq!(code(&o), 0, "trial {trial}: {}", text(&o));
        assert_eq!(
            state_hash(&runs.join("dry-kill")),
            reference,
            "trial {trial}: resumed state differs"
        );
        let times = series_times(&runs.join("dry-kill"));
        for w in times.windows(2) {
            assert!(
                w[1] > w[0],
                "trial {trial}: duplicated or unordered series rows"
            );
        }
    }
}

fn newest_periodic(dir: &std::path::Path) -> std::path::PathBuf {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("ckpt-")
        })
        .collect();
    v.sort();
    v.pop().expect("a periodic checkpoint")
}

#[test]
fn corrupt_and_truncated_checkpoints_are_skipped() {
    let job_text = dry_job("dry-corrupt", 0.05, 0.01, 100);
    let ref_dir = tempfile::tempdir().unwrap();
    let ref_job = write(ref_dir.path(), "job.toml", &job_text);
    assert_eq!(code(&run(&ref_job, &ref_dir.path().join("runs"), &[])), 0);
    let reference = state_hash(&ref_dir.path().join("runs/dry-corrupt"));

    for damage in ["flip", "truncate"] {
        let dir = tempfile::tempdir().unwrap();
        let job = write(dir.path(), "job.toml", &job_text);
        let runs = dir.path().join("runs");
        let o = run(&job, &runs, &["--until", "0.035"]);
        assert_eq!(code(&o), 75, "{}", text(&o));
        let ck = runs.join("dry-corrupt/checkpoints");
        let newest = newest_periodic(&ck);
        let mut bytes = std::fs::read(&newest).unwrap();
        if damage == "flip" {
            let k = bytes.len() * 2 / 3;
            bytes[k] ^= 0x10;
        } else {
            bytes.truncate(bytes.len() / 2);
        }
        std::fs::write(&newest, &bytes).unwrap();
        let o = run(&job, &runs, &[]);
        assert_eq!(code(&o), 0, "{damage}: {}", text(&o));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains(&newest.file_name().unwrap().to_string_lossy().to_string()),
            "{damage}: the skipped checkpoint must be named: {err}"
        );
        assert_eq!(
            state_hash(&runs.join("dry-corrupt")),
            reference,
            "{damage}: resumed from the older checkpoint must match"
        );
    }
}

#[test]
fn no_valid_checkpoint_is_a_clear_error_and_nothing_is_overwritten() {
    let job_text = dry_job("dry-allbad", 0.05, 0.01, 100);
    let dir = tempfile::tempdir().unwrap();
    let job = write(dir.path(), "job.toml", &job_text);
    let runs = dir.path().join("runs");
    assert_eq!(code(&run(&job, &runs, &["--until", "0.025"])), 75);
    let ck = runs.join("dry-allbad/checkpoints");
    let mut before = Vec::new();
    for e in std::fs::read_dir(&ck).unwrap().flatten() {
        let p = e.path();
        let mut b = std::fs::read(&p).unwrap();
        let n = b.len();
        b[n / 2] ^= 0xff;
        std::fs::write(&p, &b).unwrap();
        before.push((p, b));
    }
    let o = run(&job, &runs, &[]);
    assert_eq!(code(&o), 1, "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("none is valid"),
        "{}",
        text(&o)
    );
    for (p, b) in before {
        assert_eq!(
            std::fs::read(&p).unwrap(),
            b,
            "{} was modified",
            p.display()
        );
    }
}

#[test]
fn second_runner_on_a_busy_folder_exits_at_once() {
    let job_text = dry_job("dry-lock", 0.3, 0.05, 150);
    let ref_dir = tempfile::tempdir().unwrap();
    let ref_job = write(ref_dir.path(), "job.toml", &job_text);
    let t0 = Instant::now();
    assert_eq!(code(&run(&ref_job, &ref_dir.path().join("runs"), &[])), 0);
    let straight = t0.elapsed();
    let reference = state_hash(&ref_dir.path().join("runs/dry-lock"));

    let dir = tempfile::tempdir().unwrap();
    let job = write(dir.path(), "job.toml", &job_text);
    let runs = dir.path().join("runs");
    let first = spawn(&job, &runs, &[]);
    // Wait until the first runner holds the lock.
    let lock = runs.join("dry-lock/lock");
    let wait_start = Instant::now();
    while !lock.exists() && wait_start.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(straight.mul_f64(0.1));
    let t1 = Instant::now();
    let second = run(&job, &runs, &[]);
    let second_wall = t1.elapsed();
    let out = first.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "first runner must be unaffected: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_ne!(code(&second), 0);
    assert!(text(&second).contains("lock"), "{}", text(&second));
    assert!(
        second_wall < Duration::from_secs(5),
        "the second runner must exit at once"
    );
    assert_eq!(state_hash(&runs.join("dry-lock")), reference);
}
