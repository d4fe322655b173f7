//! `lbdem run --concurrent`: the named jobs run side by side, their shared parent first and
//! once, each job's result bitwise that of a run alone, each run's log holding its own lines.

use crate::common;
use common::*;

/// The thread budget of `--threads 2`: 2, or the machine's cores if fewer.
fn two_or_fewer() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get().min(2))
}

fn child(name: &str, mu: f64) -> String {
    fork_job(name, "parent.toml", mu)
}

/// Writes the parent, two forks of it and a fluid job into `dir`; returns the three job paths.
fn jobs(dir: &std::path::Path) -> [std::path::PathBuf; 3] {
    write(
        dir,
        "parent.toml",
        &dry_job("parent", 0.03, 0.01, 80).replace("friction = 0.4", "friction = 0.0"),
    );
    [
        write(dir, "a.toml", &child("child-a", 0.4)),
        write(dir, "b.toml", &child("child-b", 0.8)),
        write(dir, "fluid.toml", &fluid_job("channel", 0.002, 0.001)),
    ]
}

#[test]
fn concurrent_jobs_match_runs_alone() {
    // Alone, one after the other, one command each.
    let alone = tempfile::tempdir().unwrap();
    let [a, b, f] = jobs(alone.path());
    let runs_alone = alone.path().join("runs");
    for j in [&a, &b, &f] {
        let o = run(j, &runs_alone, &["--threads", "2"]);
        assert_eq!(code(&o), 0, "{}", text(&o));
    }

    // Side by side: three jobs on two threads, the shared parent not yet run.
    let side = tempfile::tempdir().unwrap();
    let [a2, b2, f2] = jobs(side.path());
    let runs = side.path().join("runs");
    let o = run(
        &a2,
        &runs,
        &[
            b2.to_str().unwrap(),
            f2.to_str().unwrap(),
            "--concurrent",
            "--threads",
            "2",
        ],
    );
    assert_eq!(code(&o), 0, "{}", text(&o));
    let t = text(&o);
    // Three jobs share two threads (fewer where the machine has fewer cores: `--threads`
    // caps, it does not add): one each, the fewest a job runs on.
    let budget = two_or_fewer();
    assert!(
        t.contains(&format!(
            "running 3 jobs side by side on {budget} threads: pools of 1, 1, 1 threads"
        )),
        "{t}"
    );
    for name in ["parent", "child-a", "child-b", "channel"] {
        assert_eq!(
            state_hash(&runs.join(name)),
            state_hash(&runs_alone.join(name)),
            "{name}: side by side must give bitwise the result of a run alone"
        );
    }
    // The parent ran once: one fresh start in its log.
    let parent_log = std::fs::read_to_string(runs.join("parent/run.log")).unwrap();
    assert_eq!(
        parent_log.matches("starting fresh").count(),
        1,
        "{parent_log}"
    );
    // Each job's log states its own pool: the parent ran alone with both threads, the
    // children side by side with one each.
    assert!(
        parent_log.contains(&format!(
            "parent: pool of {budget} worker thread{}",
            if budget == 1 { "\"" } else { "s" }
        )),
        "{parent_log}"
    );
    // Each child's log holds its own progress and not the other's.
    for (own, other) in [("child-a", "child-b"), ("child-b", "child-a")] {
        let log = std::fs::read_to_string(runs.join(own).join("run.log")).unwrap();
        assert!(log.contains(own), "{own}: {log}");
        assert!(
            log.contains(&format!("{own}: pool of 1 worker thread\"")),
            "{own}: {log}"
        );
        assert!(
            !log.contains(other),
            "{own}'s run.log holds lines of {other}: {log}"
        );
    }
    // Comparison plots are written as after a sequential run of several jobs.
    assert!(runs.join("compare").exists(), "{t}");
}

#[test]
fn independent_chains_run_side_by_side_with_their_parents() {
    // Two chains (parent-1 -> child-1, parent-2 -> child-2) meet nowhere: each job runs its
    // own parent on its own thread, as the quick pipeline's two depositions and collapses do.
    let write_all = |dir: &std::path::Path| {
        for (k, mu) in [(1, 0.0), (2, 1.0)] {
            write(
                dir,
                &format!("parent-{k}.toml"),
                &dry_job(&format!("parent-{k}"), 0.03, 0.01, 80)
                    .replace("friction = 0.4", &format!("friction = {mu}")),
            );
        }
        [
            write(dir, "c1.toml", &fork_job("child-1", "parent-1.toml", 0.4)),
            write(dir, "c2.toml", &fork_job("child-2", "parent-2.toml", 0.4)),
        ]
    };
    let alone = tempfile::tempdir().unwrap();
    let [c1, c2] = write_all(alone.path());
    let runs_alone = alone.path().join("runs");
    for j in [&c1, &c2] {
        let o = run(j, &runs_alone, &["--threads", "1"]);
        assert_eq!(code(&o), 0, "{}", text(&o));
    }
    let side = tempfile::tempdir().unwrap();
    let [d1, d2] = write_all(side.path());
    let runs = side.path().join("runs");
    let o = run(
        &d1,
        &runs,
        &[d2.to_str().unwrap(), "--concurrent", "--threads", "2"],
    );
    assert_eq!(code(&o), 0, "{}", text(&o));
    assert!(
        text(&o).contains(&format!(
            "running 2 jobs side by side on {} threads: pools of 1, 1 threads",
            two_or_fewer()
        )),
        "{}",
        text(&o)
    );
    for name in ["parent-1", "parent-2", "child-1", "child-2"] {
        assert_eq!(
            state_hash(&runs.join(name)),
            state_hash(&runs_alone.join(name)),
            "{name}"
        );
    }
    // Each parent's log has its own fresh start and none of the other's lines.
    for (own, other) in [("parent-1", "parent-2"), ("parent-2", "parent-1")] {
        let log = std::fs::read_to_string(runs.join(own).join("run.log")).unwrap();
        assert_eq!(log.matches("starting fresh").count(), 1, "{own}: {log}");
        assert!(!log.contains(other), "{own}: {log}");
    }
}
