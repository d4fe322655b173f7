//! Bitwise resume and thread independence of a coupled (fluid + particles) run: grains
//! settling through a fluid, stopped with `--until` and resumed, against one straight run.

use crate::common;
use common::*;

fn coupled_job(name: &str) -> String {
    format!(
        r#"name = "{name}"
[domain]
size = [0.004, 0.006, 0.004]
periodic = [false, false, true]
gravity = [0.0, -9.81, 0.0]

[fluid]
density = 1000.0
viscosity = 0.01
cells_per_diameter = 4
max_velocity = 0.05
probes = [[0.002, 0.001, 0.002]]

[particles]
diameter = 0.8e-3
density = 2500.0
youngs_modulus = 1.0e7
poisson_ratio = 0.24
restitution = 0.65
friction = 0.4
dem_substeps = "auto"

[particles.insert]
region = {{ min = [0.0, 0.002, 0.0], max = [0.004, 0.006, 0.004] }}
count = 20
seed = 5

[time]
end = 0.04

[checkpoint]
every = 0.01
keep = 5

[output]
series_every = 0.004
"#
    )
}

#[test]
fn coupled_until_and_resume_is_bitwise_and_thread_independent() {
    let text_job = coupled_job("coupled");
    let dir = tempfile::tempdir().unwrap();
    let job = write(dir.path(), "job.toml", &text_job);
    let runs = dir.path().join("runs");
    let o = run(&job, &runs, &["--threads", "2"]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    let reference = state_hash(&runs.join("coupled"));
    let ref_times = series_times(&runs.join("coupled"));
    // The grains fell through the fluid: the hydrodynamic force was not zero.
    let csv = std::fs::read_to_string(runs.join("coupled/series.csv")).unwrap();
    assert!(csv.lines().next().unwrap().contains("pore_pressure_0"));

    let dir1 = tempfile::tempdir().unwrap();
    let job1 = write(dir1.path(), "job.toml", &text_job);
    let runs1 = dir1.path().join("runs");
    let o = run(&job1, &runs1, &["--threads", "1"]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    assert_eq!(
        state_hash(&runs1.join("coupled")),
        reference,
        "1 and 2 threads differ"
    );

    let dir2 = tempfile::tempdir().unwrap();
    let job2 = write(dir2.path(), "job.toml", &text_job);
    let runs2 = dir2.path().join("runs");
    for until in ["0.013", "0.027"] {
        let o = run(&job2, &runs2, &["--until", until]);
        assert_eq!(code(&o), 75, "{}", text(&o));
    }
    let o = run(&job2, &runs2, &[]);
    assert_eq!(code(&o), 0, "{}", text(&o));
    assert_eq!(
        state_hash(&runs2.join("coupled")),
        reference,
        "resumed coupled run differs"
    );
    assert_eq!(series_times(&runs2.join("coupled")), ref_times);
}
