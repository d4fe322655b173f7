//! Kill -9 during checkpoint writes: whatever the instant, the folder keeps a valid newest
//! checkpoint with the right content, a partial file is never loaded, and prune cleans up.

use lbdem::checkpoint::{
    checkpoint_file_name, is_temp_file_name, list_checkpoints, newest_valid, prune,
    CheckpointWriter, Header, WriteOptions,
};
use rand::{Rng, SeedableRng};
use std::path::Path;
use std::process::Command;
use std::time::Duration;

const CHILD_ENV: &str = "LBDEM_TEST_KILL_DIR";
const N: usize = 400_000; // 1.6 MB of f32 and 3.2 MB of f64 per checkpoint

fn field_f32(step: u64) -> Vec<f32> {
    (0..N)
        .map(|i| ((i as u64 ^ step) as f32 * 1e-3).sin())
        .collect()
}

fn field_f64(step: u64) -> Vec<f64> {
    (0..N)
        .map(|i| (i as f64 + step as f64 * 0.5).sqrt())
        .collect()
}

/// Run in a child process: writes checkpoints 1, 2, 3... forever, pruning to 2.
/// Does nothing in a normal test run.
#[test]
fn checkpoint_writer_child() {
    let Ok(dir) = std::env::var(CHILD_ENV) else {
        return;
    };
    let dir = Path::new(&dir);
    let start = lbdem::checkpoint::newest_valid(dir)
        .unwrap()
        .map_or(0, |(_, c)| c.header().step);
    for step in start + 1.. {
        let (a, b) = (field_f32(step), field_f64(step));
        let mut h = Header::new("kill", step, step as f64);
        h.state_hash = step * 31;
        let mut w = CheckpointWriter::new(h);
        w.add_f32("a", &a);
        w.add_f64("b", &b);
        w.add_serde("step", &step).unwrap();
        w.write_atomic(
            &dir.join(checkpoint_file_name(step)),
            &WriteOptions::default(),
        )
        .unwrap();
        prune(dir, 2).unwrap();
    }
}

#[test]
fn kill_9_at_random_moments_never_loses_or_corrupts_the_newest() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2026);
    let mut last_step = 0;
    let mut saw_temp = 0;
    for trial in 0..12 {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "checkpoint_kill::checkpoint_writer_child",
                "--test-threads=1",
            ])
            .env(CHILD_ENV, dir.path())
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(rng.random_range(30..400)));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();

        let names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        saw_temp += names.iter().filter(|n| is_temp_file_name(n)).count();
        // Every listed checkpoint is complete: a kill can only leave temp files behind.
        for p in list_checkpoints(dir.path()) {
            let c = lbdem::checkpoint::Checkpoint::open(&p).unwrap();
            c.verify().unwrap();
        }
        let Some((_, c)) = newest_valid(dir.path()).unwrap() else {
            assert_eq!(last_step, 0, "trial {trial}: checkpoints vanished");
            continue;
        };
        let step = c.header().step;
        assert!(
            step >= last_step,
            "trial {trial}: went back from {last_step} to {step}"
        );
        last_step = step;
        assert_eq!(c.header().state_hash, step * 31);
        assert_eq!(c.read_serde::<u64>("step").unwrap(), step);
        assert!(c.read_f32("a").unwrap() == field_f32(step));
        assert!(c.read_f64("b").unwrap() == field_f64(step));
    }
    assert!(last_step > 0, "the child never wrote a checkpoint");
    println!("newest step after 12 kills: {last_step}; temp files seen: {saw_temp}");
    let r = prune(dir.path(), 2).unwrap();
    assert!(std::fs::read_dir(dir.path())
        .unwrap()
        .flatten()
        .all(|e| !is_temp_file_name(&e.file_name().to_string_lossy())));
    assert!(list_checkpoints(dir.path()).len() <= 2, "{r:?}");
}
