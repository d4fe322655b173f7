//! Bad input through the command line: exit 2, a message naming the key and line, nothing
//! written. The full catalogue of malformed jobs is in tests/suite/job_spec.rs at library
//! level; these check the end-to-end contract.

use crate::common;
use common::*;

fn check_bad(job_text: &str, key: &str) {
    let dir = tempfile::tempdir().unwrap();
    let job = write(dir.path(), "bad.toml", job_text);
    let runs = dir.path().join("runs");
    let o = run(&job, &runs, &[]);
    assert_eq!(code(&o), 2, "{key}: {}", text(&o));
    let t = text(&o);
    assert!(t.contains(key), "message must name `{key}`: {t}");
    assert!(t.contains("bad.toml"), "message must name the file: {t}");
    assert!(!t.contains("panicked"), "{t}");
    assert!(
        !runs.exists(),
        "{key}: nothing may be written for an invalid job"
    );
    let o = std::process::Command::new(bin())
        .arg("check")
        .arg(&job)
        .output()
        .unwrap();
    assert_eq!(code(&o), 2, "check {key}: {}", text(&o));
}

#[test]
fn malformed_jobs_exit_2_naming_the_key() {
    let good = dry_job("good", 0.01, 0.005, 50);
    check_bad(
        &good.replace("restitution = 0.65", "restitution = 0.0"),
        "restitution",
    );
    check_bad(
        &good.replace("poisson_ratio = 0.24", "poisson_ratio = 0.5"),
        "poisson_ratio",
    );
    check_bad(
        &good.replace("density = 2500.0", "density = -1.0"),
        "density",
    );
    check_bad(&good.replace("count = 50", "count = \"many\""), "count");
    check_bad(&good.replace("[time]", "[time]\nbogus = 1"), "bogus");
    // Lubrication needs the fluid's viscosity and spacing: refused in a dry job.
    check_bad(
        &good.replace("[particles]", "[particles]\nlubrication = \"normal\""),
        "lubrication",
    );
    check_bad(&good.replace("end = 0.01", "end = 0.0"), "end");
    let fluid = fluid_job("f", 0.01, 0.005);
    check_bad(&fluid.replace("tau = 0.8", "tau = 0.5"), "tau");
    check_bad(
        &fluid.replace(
            "probes = [[0.0008, 0.0012, 0.0008]]",
            "probes = [[0.0008, 0.0112, 0.0008]]",
        ),
        "probes",
    );
    check_bad(
        &good.replace("[time]", "[start]\nfrom = \"missing.toml\"\n[time]"),
        "from",
    );
}

#[test]
fn usage_errors_exit_2() {
    let o = std::process::Command::new(bin())
        .arg("run")
        .output()
        .unwrap();
    assert_eq!(code(&o), 2);
    let o = std::process::Command::new(bin())
        .arg("frobnicate")
        .output()
        .unwrap();
    assert_eq!(code(&o), 2);
    let o = std::process::Command::new(bin())
        .args(["run", "nonexistent.toml"])
        .output()
        .unwrap();
    assert_eq!(code(&o), 2, "{}", text(&o));
}

#[test]
fn grains_needing_several_waves_without_a_deposition_exit_2() {
    // 600 grains in a 10 x 10 x 4 mm region need two waves (one holds 447 at a solid fraction of
    // 0.30), and only a deposition pours later waves: without `settle_kinetic_energy` or
    // `trim_above` the run used to go on silently with 447 grains.
    let dir = tempfile::tempdir().unwrap();
    let job = write(
        dir.path(),
        "waves.toml",
        &dry_job("waves", 0.01, 0.005, 600),
    );
    let o = run(&job, &dir.path().join("runs"), &[]);
    assert_eq!(code(&o), 2, "{}", text(&o));
    let t = text(&o);
    assert!(
        t.contains("several waves") && t.contains("settle_kinetic_energy"),
        "{t}"
    );
    assert!(!t.contains("panicked"), "{t}");
}
