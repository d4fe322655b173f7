//! `lbdem bench collapse`: variants of a collapse job against resolution and DEM
//! sub-steps run through the ordinary runner, share one parent, and are tabulated.

use crate::common;
use common::*;
use std::path::{Path, PathBuf};
use std::process::Command;

fn child_job() -> String {
    r#"name = "tiny-collapse"
[start]
from = "parent.toml"

[fluid]
density = 1000.0
viscosity = 0.01
cells_per_diameter = 4
max_velocity = 0.1
probes = [[0.002, 0.001, 0.002]]

[particles]
diameter = 0.8e-3
density = 2500.0
youngs_modulus = 1.0e7
poisson_ratio = 0.24
restitution = 0.65
friction = 0.4
dem_substeps = 20

[time]
end = 0.5

[checkpoint]
every = 0.005

[output]
series_every = 0.002
runout_length = 0.005
"#
    .into()
}

fn csv_rows(path: &std::path::Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

#[test]
fn variants_share_the_parent_and_are_tabulated() {
    let dir = tempfile::tempdir().unwrap();
    write(
        dir.path(),
        "parent.toml",
        &dry_job("parent", 0.01, 0.01, 40),
    );
    let child = write(dir.path(), "child.toml", &child_job());
    let out = dir.path().join("study");
    let study = || {
        Command::new(bin())
            .arg("bench")
            .arg("collapse")
            .arg(&child)
            .args(["--cells-per-diameter", "2,4", "--dem-substeps", "10,auto"])
            .args(["--end", "0.01", "--out"])
            .arg(&out)
            .output()
            .unwrap()
    };
    let o = study();
    assert_eq!(code(&o), 0, "{}", text(&o));
    let rows = csv_rows(&out.join("collapse.csv"));
    assert_eq!(rows.len(), 4, "2 resolutions x 2 sub-step choices");
    for r in &rows {
        assert_eq!(r[4], "finished", "{r:?}");
        let end: f64 = r[5].parse().unwrap();
        assert!(
            (end - 0.01).abs() < 1e-3,
            "--end replaces [time] end: {r:?}"
        );
        let runout: f64 = r[7].parse().unwrap();
        assert!(runout.is_finite() && runout > 0.0, "{r:?}");
    }
    // The finer lattice takes more fluid steps for the same simulated time (dt ~ dx at a fixed
    // max_velocity).
    let steps = |cpd: &str| -> f64 {
        rows.iter().find(|r| r[2] == cpd).unwrap()[6]
            .parse()
            .unwrap()
    };
    assert!(steps("4") > steps("2"), "{rows:?}");
    // One parent for all variants.
    let runs = out.join("runs");
    assert!(runs.join("parent/checkpoints/final.lbdem").exists());
    let parent_final = std::fs::metadata(runs.join("parent/checkpoints/final.lbdem"))
        .unwrap()
        .modified()
        .unwrap();
    // The variant files are valid jobs in their own right.
    for f in std::fs::read_dir(out.join("jobs")).unwrap() {
        let o = Command::new(bin())
            .arg("check")
            .arg(f.unwrap().path())
            .output()
            .unwrap();
        assert_eq!(code(&o), 0, "{}", text(&o));
    }
    assert!(out.join("collapse.md").exists() && out.join("runout.png").exists());
    // Running the study again reuses the finished runs (nothing reruns, the table is the same).
    let o = study();
    assert_eq!(code(&o), 0, "{}", text(&o));
    let again = csv_rows(&out.join("collapse.csv"));
    for (a, b) in rows.iter().zip(&again) {
        assert_eq!(a[7], b[7], "same runout from the finished run");
    }
    let parent_again = std::fs::metadata(runs.join("parent/checkpoints/final.lbdem"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(parent_final, parent_again, "the parent must not rerun");

    // `bench coupled` times the same collapse's coupled step against its parts, from the
    // parent's final checkpoint (medians of three repeats: with the other tests sharing the
    // cores a single 2-step repeat once timed its fluid phase at four times the plain step).
    let o = Command::new(bin())
        .arg("bench")
        .arg("coupled")
        .arg(&child)
        .arg("--runs")
        .arg(&runs)
        .args(["--threads", "1,2", "--steps", "4", "--reps", "3", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(code(&o), 0, "{}", text(&o));
    let rows = csv_rows(&out.join("coupled.csv"));
    assert_eq!(rows.len(), 2, "{rows:?}");
    for r in &rows {
        let (grains, substeps): (usize, usize) = (r[2].parse().unwrap(), r[3].parse().unwrap());
        assert_eq!((grains, substeps), (40, 20), "{r:?}");
        let v: Vec<f64> = r[4..8].iter().map(|x| x.parse().unwrap()).collect();
        assert!(v.iter().all(|x| x.is_finite() && *x > 0.0), "{r:?}");
        // The coupled step does at least the work of its fluid part.
        assert!(v[0] > 0.5 * v[1], "{r:?}");
        // Its phases (build, fluid, forces, DEM, other), timed over as many steps again, add up
        // to about the coupled step.
        let ph: Vec<f64> = r[8..13].iter().map(|x| x.parse().unwrap()).collect();
        assert!(ph.iter().all(|x| x.is_finite() && *x >= 0.0), "{r:?}");
        assert!(ph[1] > 0.0 && ph[3] > 0.0, "fluid and DEM take time: {r:?}");
        let sum: f64 = ph.iter().sum();
        assert!(sum > 0.3 * v[0] && sum < 3.0 * v[0], "{r:?}");
    }
}

/// A dry deposition, an immersion forked from it and a collapse forked from that, studied with
/// `args` over 4 ms; the study's folder (inside `dir`) once its two variants have finished.
fn chain_study(dir: &Path, args: &[&str]) -> PathBuf {
    write(dir, "parent.toml", &dry_job("parent", 0.01, 0.01, 40));
    let soak = child_job()
        .replace("tiny-collapse", "tiny-soak")
        .replace("end = 0.5", "end = 0.004");
    write(dir, "soak.toml", &soak);
    let child = write(
        dir,
        "child.toml",
        &child_job().replace("parent.toml", "soak.toml"),
    );
    let out = dir.join("study");
    let o = Command::new(bin())
        .arg("bench")
        .arg("collapse")
        .arg(&child)
        .args(args)
        .args(["--end", "0.004", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(code(&o), 0, "{}", text(&o));
    let rows = csv_rows(&out.join("collapse.csv"));
    assert_eq!(rows.len(), 2, "{rows:?}");
    assert!(rows.iter().all(|r| r[4] == "finished"), "{rows:?}");
    out
}

#[test]
fn a_variant_at_another_resolution_gets_its_fluid_parent_at_that_resolution() {
    // dry deposition -> immersion (a fluid, so a lattice) -> collapse: a fork keeps its parent's
    // lattice, so each resolution needs its own immersion; the dry parent is shared.
    let dir = tempfile::tempdir().unwrap();
    let out = chain_study(dir.path(), &["--cells-per-diameter", "2,4"]);
    let runs = out.join("runs");
    for c in ["2", "4"] {
        let soak_job = out.join("jobs").join(format!("tiny-soak-c{c}.toml"));
        let text = std::fs::read_to_string(&soak_job).unwrap();
        assert!(
            text.contains(&format!("cells_per_diameter = {c}")),
            "{text}"
        );
        assert!(
            runs.join(format!("tiny-soak-c{c}/checkpoints/final.lbdem"))
                .exists(),
            "the immersion variant at {c} cells ran"
        );
        let variant = std::fs::read_to_string(
            out.join("jobs")
                .join(format!("tiny-collapse-c{c}-sjob.toml")),
        )
        .unwrap();
        assert!(
            variant.contains(&format!("tiny-soak-c{c}.toml")),
            "{variant}"
        );
    }
    assert!(runs.join("parent/checkpoints/final.lbdem").exists());
    assert!(
        !runs.join("tiny-soak").exists(),
        "the job's own immersion is not needed"
    );
}

#[test]
fn seeds_vary_the_deposition_and_every_job_below_it() {
    // dry deposition (seed 7) -> immersion -> collapse, at two other seeds: each seed gets its
    // own deposition, immersion and collapse; the job's own chain is not run.
    let dir = tempfile::tempdir().unwrap();
    let out = chain_study(dir.path(), &["--seeds", "3,4"]);
    let rows = csv_rows(&out.join("collapse.csv"));
    assert_eq!(
        rows.iter().map(|r| r[15].as_str()).collect::<Vec<_>>(),
        ["3", "4"]
    );
    let runs = out.join("runs");
    let jobs = out.join("jobs");
    let mut depositions = Vec::new();
    for s in ["3", "4"] {
        let dep = std::fs::read_to_string(jobs.join(format!("parent-seed{s}.toml"))).unwrap();
        assert!(dep.contains(&format!("seed = {s}")), "{dep}");
        let soak = std::fs::read_to_string(jobs.join(format!("tiny-soak-seed{s}.toml"))).unwrap();
        assert!(soak.contains(&format!("parent-seed{s}.toml")), "{soak}");
        let collapse =
            std::fs::read_to_string(jobs.join(format!("tiny-collapse-c4-sjob-seed{s}.toml")))
                .unwrap();
        assert!(
            collapse.contains(&format!("tiny-soak-seed{s}.toml")),
            "{collapse}"
        );
        assert!(runs
            .join(format!("tiny-soak-seed{s}/checkpoints/final.lbdem"))
            .exists());
        depositions.push(
            std::fs::read_to_string(runs.join(format!("parent-seed{s}/series.csv"))).unwrap(),
        );
    }
    assert_ne!(depositions[0], depositions[1], "the seeds pack differently");
    assert!(
        !runs.join("parent").exists(),
        "the job's own seed is not run"
    );
    assert!(!runs.join("tiny-soak").exists());
}

#[test]
fn bad_arguments_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    write(
        dir.path(),
        "parent.toml",
        &dry_job("parent", 0.01, 0.01, 10),
    );
    let child = write(dir.path(), "child.toml", &child_job());
    for args in [
        vec!["--dem-substeps", "0"],
        vec!["--dem-substeps", "many"],
        vec!["--cells-per-diameter", "1"],
        vec!["--end", "-1"],
        // 10 mm is 37.5 cells of 0.27 mm: refused before anything runs.
        vec!["--cells-per-diameter", "4,3"],
    ] {
        let o = Command::new(bin())
            .arg("bench")
            .arg("collapse")
            .arg(&child)
            .args(&args)
            .arg("--out")
            .arg(dir.path().join("o"))
            .output()
            .unwrap();
        assert_eq!(code(&o), 2, "{args:?}: {}", text(&o));
        assert!(
            !dir.path().join("o/runs/parent").exists(),
            "{args:?}: nothing runs"
        );
    }
    // A job that is not a fork.
    let o = Command::new(bin())
        .arg("bench")
        .arg("collapse")
        .arg(dir.path().join("parent.toml"))
        .arg("--out")
        .arg(dir.path().join("o"))
        .output()
        .unwrap();
    assert_eq!(code(&o), 2, "{}", text(&o));
}
