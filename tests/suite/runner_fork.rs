//! Forks and spring history through the command line:
//! a fork runs its parent first, restarts its time at 0 and records its lineage; two forks share
//! one parent; a fork may not change the domain but may change its gravity; a sliding
//! contact's spring survives a
//! checkpoint bitwise.

use crate::common;
use common::*;

const SLIDER: &str = r#"name = "slider"
# One grain sliding on the floor: its tangential spring is loaded the whole time.
[domain]
size = [0.01, 0.01, 0.01]
periodic = [true, false, true]
gravity = [0.0, -9.81, 0.0]

[particles]
diameter = 1.0e-3
density = 2500.0
youngs_modulus = 1.0e7
poisson_ratio = 0.24
restitution = 0.5
friction = 0.3
time_step = "auto"

[[particles.place]]
position = [0.005, 0.0005, 0.005]
velocity = [0.05, 0.0, 0.0]

[time]
end = 0.02

[checkpoint]
every = 0.005
keep = 10

[output]
series_every = 0.001
"#;

#[test]
fn sliding_contact_spring_survives_a_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let job = write(dir.path(), "slider.toml", SLIDER);
    let runs = dir.path().join("runs");
    let o = run(&job, &runs, &[]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    let reference = state_hash(&runs.join("slider"));

    let dir2 = tempfile::tempdir().unwrap();
    let job2 = write(dir2.path(), "slider.toml", SLIDER);
    let runs2 = dir2.path().join("runs");
    // Sliding lasts 2 v0 / (7 mu g) = 4.9 ms (then it rolls): stop at 3 ms, mid-slide, with the
    // wall spring at the Coulomb limit.
    let o = run(&job2, &runs2, &["--until", "0.003"]);
    assert_eq!(code(&o), 75, "{}", text(&o));
    let o = run(&job2, &runs2, &[]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    assert_eq!(
        state_hash(&runs2.join("slider")),
        reference,
        "the spring history must resume bitwise"
    );
}

fn parent_job(name: &str, friction: f64) -> String {
    dry_job(name, 0.03, 0.01, 80).replace("friction = 0.4", &format!("friction = {friction}"))
}

#[test]
fn fork_runs_parent_first_and_shares_it() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "parent.toml", &parent_job("parent", 0.0));
    let child = |name: &str, mu: f64| fork_job(name, "parent.toml", mu);
    let a = write(dir.path(), "a.toml", &child("child-a", 0.4));
    let b = write(dir.path(), "b.toml", &child("child-b", 0.8));
    let runs = dir.path().join("runs");
    let o = run(&a, &runs, &[]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    assert!(
        runs.join("parent/checkpoints/final.lbdem").exists(),
        "the parent ran first"
    );
    let parent_final = std::fs::metadata(runs.join("parent/checkpoints/final.lbdem"))
        .unwrap()
        .modified()
        .unwrap();
    let o = run(&b, &runs, &[]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    let again = std::fs::metadata(runs.join("parent/checkpoints/final.lbdem"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(parent_final, again, "the shared parent must not run twice");
    for c in ["child-a", "child-b"] {
        let info = inspect_json(&runs.join(c));
        let lin = &info["lineage"];
        assert!(lin.is_object(), "{c}: lineage recorded: {info}");
        assert_eq!(lin["parent_job_name"], "parent");
        let t = info["time_s"].as_f64().unwrap();
        let lt = info["lineage_time_s"].as_f64().unwrap();
        assert!(
            (t - 0.01).abs() < 1e-5,
            "{c}: time restarts at 0 in a fork (within one DEM step): {t}"
        );
        assert!(
            lt > t + 0.029,
            "{c}: lineage time includes the parent's: {lt}"
        );
    }
    assert_ne!(
        state_hash(&runs.join("child-a")),
        state_hash(&runs.join("child-b")),
        "different friction, different state"
    );
}

/// The last value of column `name` of a run folder's series.csv.
fn last_value(run_dir: &std::path::Path, name: &str) -> f64 {
    let text = std::fs::read_to_string(run_dir.join("series.csv")).unwrap();
    let mut lines = text.lines();
    let col = lines
        .next()
        .unwrap()
        .split(',')
        .position(|h| h.trim() == name)
        .unwrap_or_else(|| panic!("no column {name}"));
    let last = lines.last().unwrap();
    last.split(',').nth(col).unwrap().trim().parse().unwrap()
}

#[test]
fn fork_may_change_gravity_only() {
    // Gravity acts on the grains only, so a fork may set its own (a dry column at its buoyant
    // weight). Reversed after the packing has settled, it lifts the grains off the floor in
    // free flight: after 10 ms the fastest moves at g t = 0.098 m/s (plus what it had).
    let dir = tempfile::tempdir().unwrap();
    write(
        dir.path(),
        "parent.toml",
        &parent_job("parent", 0.4).replace("end = 0.03", "end = 0.1"),
    );
    let same = write(
        dir.path(),
        "same.toml",
        &fork_job("same", "parent.toml", 0.4),
    );
    let domain = "[domain]\nsize = [0.010, 0.010, 0.004]\nperiodic = [false, false, true]\n";
    let up = fork_job("up", "parent.toml", 0.4).replacen(
        "[particles]",
        &format!("{domain}gravity = [0.0, 9.81, 0.0]\n\n[particles]"),
        1,
    );
    let up = write(dir.path(), "up.toml", &up);
    let runs = dir.path().join("runs");
    for job in [&same, &up] {
        let o = run(job, &runs, &[]);
        assert_eq!(code(&o), 0, "{}", text(&o));
    }
    let still = last_value(&runs.join("same"), "max_speed");
    let lifted = last_value(&runs.join("up"), "max_speed");
    assert!(still < 0.02, "the settled packing stays put: {still} m/s");
    assert!(
        (lifted - 9.81 * 0.01).abs() < 0.01 + still,
        "free flight under the reversed gravity: {lifted} m/s"
    );
    // Any other change of [domain] is still refused.
    let wider = fork_job("wider", "parent.toml", 0.4).replacen(
        "[particles]",
        "[domain]\nsize = [0.012, 0.010, 0.004]\nperiodic = [false, false, true]\ngravity = [0.0, 9.81, 0.0]\n\n[particles]",
        1,
    );
    let wider = write(dir.path(), "wider.toml", &wider);
    let o = run(&wider, &runs, &[]);
    assert_eq!(code(&o), 2, "{}", text(&o));
    assert!(text(&o).contains("domain.size"), "{}", text(&o));
}

#[test]
fn a_fork_of_a_fork_of_a_run_folder_inherits_the_run() {
    // child.toml -> mid.toml -> the run folder of parent: the domain and grains come from the
    // job stored in the run's checkpoint, two forks down.
    let dir = tempfile::tempdir().unwrap();
    let parent = write(dir.path(), "parent.toml", &parent_job("parent", 0.0));
    let runs = dir.path().join("runs");
    let o = run(&parent, &runs, &[]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    let mid = fork_job("mid", "runs/parent", 0.4);
    write(dir.path(), "mid.toml", &mid);
    let child = write(
        dir.path(),
        "child.toml",
        &fork_job("child", "mid.toml", 0.8),
    );
    let o = run(&child, &runs, &[]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    assert!(
        runs.join("mid/checkpoints/final.lbdem").exists(),
        "mid ran first"
    );
    let info = inspect_json(&runs.join("child"));
    assert_eq!(info["lineage"]["parent_job_name"], "mid", "{info}");
}

#[test]
fn fork_that_changes_the_domain_is_rejected() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "parent.toml", &parent_job("parent", 0.0));
    let bad = write(
        dir.path(),
        "bad.toml",
        r#"name = "bad"
[start]
from = "parent.toml"
[domain]
size = [0.02, 0.010, 0.004]
periodic = [false, false, true]
gravity = [0.0, -9.81, 0.0]
[time]
end = 0.01
"#,
    );
    let runs = dir.path().join("runs");
    let o = run(&bad, &runs, &[]);
    assert_eq!(code(&o), 2, "{}", text(&o));
    assert!(text(&o).contains("domain"), "{}", text(&o));
    assert!(
        !runs.join("bad").exists(),
        "nothing written for an invalid job"
    );
}

#[test]
fn a_resume_takes_the_same_parent_under_another_path_and_refuses_changed_physics() {
    let dir = tempfile::tempdir().unwrap();
    // Absolute `from` paths, as `lbdem bench collapse` writes them into its variants.
    let abs = |d: &std::path::Path, f: &str| d.join(f).display().to_string();
    write(dir.path(), "parent.toml", &parent_job("parent", 0.0));
    let a = write(
        dir.path(),
        "a.toml",
        &fork_job("child", &abs(dir.path(), "parent.toml"), 0.4),
    );
    let runs = dir.path().join("runs");
    let o = run(&a, &runs, &["--until", "0.005"]);
    assert_eq!(code(&o), 75, "{}", text(&o));
    // Copies of the same jobs in another folder (as `lbdem bench collapse` writes its variants
    // under another --out): the child's `from` names the copy, which resolves to the same
    // parent run folder, so the run resumes.
    let other = dir.path().join("copy");
    std::fs::create_dir(&other).unwrap();
    write(&other, "parent.toml", &parent_job("parent", 0.0));
    let b = write(
        &other,
        "a.toml",
        &fork_job("child", &abs(&other, "parent.toml"), 0.4),
    );
    let o = run(&b, &runs, &[]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    assert!(text(&o).contains("resuming from"), "{}", text(&o));
    // The same as running it through from the first copy.
    let ref_dir = tempfile::tempdir().unwrap();
    write(ref_dir.path(), "parent.toml", &parent_job("parent", 0.0));
    let r = write(
        ref_dir.path(),
        "a.toml",
        &fork_job("child", "parent.toml", 0.4),
    );
    let ref_runs = ref_dir.path().join("runs");
    assert_eq!(code(&run(&r, &ref_runs, &[])), 0);
    assert_eq!(
        state_hash(&runs.join("child")),
        state_hash(&ref_runs.join("child"))
    );
    // A changed friction is refused (exit 2), naming the table.
    let c = write(
        &other,
        "c.toml",
        &fork_job("child", &abs(&other, "parent.toml"), 0.5),
    );
    let o = run(&c, &runs, &["--until", "0.02"]);
    assert_eq!(code(&o), 2, "{}", text(&o));
    assert!(text(&o).contains("physics changed"), "{}", text(&o));
    assert!(text(&o).contains("particles"), "{}", text(&o));
    // So is another parent: another run folder, not the checkpoint the run was forked from.
    write(&other, "parent2.toml", &parent_job("parent2", 0.0));
    let d = write(
        &other,
        "d.toml",
        &fork_job("child", &abs(&other, "parent2.toml"), 0.4),
    );
    let o = run(&d, &runs, &["--until", "0.02"]);
    assert_eq!(code(&o), 2, "{}", text(&o));
    assert!(text(&o).contains("start"), "{}", text(&o));
}
