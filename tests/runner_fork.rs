//! Forks and spring history through the command line:
//! a fork runs its parent first, restarts its time at 0 and records its lineage; two forks share
//! one parent; a fork may not change the domain; a sliding contact's spring survives a
//! checkpoint bitwise.

mod common;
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
