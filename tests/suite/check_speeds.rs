//! `lbdem check` estimates the run time from speeds it measures now with the job's own settings
//! (`lbdem::bench::speeds`), and says so.

use crate::common;
use common::*;
use lbdem::job::check::{assumed_entries_per_grain, report_job};
use std::path::PathBuf;
use std::process::Command;

fn jobs(p: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("jobs")
        .join(p)
}

fn merged_scene(p: &str) -> lbdem::scene::Scene {
    let (merged, _) = lbdem::job::resolve::load_merged(jobs(p)).unwrap();
    merged.to_scene().unwrap()
}

#[test]
fn the_coupled_speeds_are_measured_at_the_jobs_resolution() {
    let s = lbdem::bench::speeds::measure(&merged_scene("quick/collapse-dense.toml"), 1)
        .expect("a coupled job is measured");
    let m = s.measured.expect("measured, not assumed");
    assert_eq!(m.threads, 1);
    assert!((m.cells_per_diameter - 3.0).abs() < 1e-9, "{m:?}");
    // Entries per grain of the linear estimate: the cells whose centre lies within about R + 1/2
    // of the grain's, a sphere of d + 1 cells less what neighbours share (the quick collapse
    // itself: 30.7 against 33.5).
    let assumed = assumed_entries_per_grain(3.0);
    assert!(
        m.entries_per_grain > 0.75 * assumed && m.entries_per_grain < 1.05 * assumed,
        "{} entries per grain against {assumed}",
        m.entries_per_grain
    );
    // Speeds any machine that runs the suite reaches and none exceeds by far (one core of the
    // 2-core Zen 3: about 150 MLUPS, 7e6 particle-steps/s, 70 ns per entry).
    assert!(s.mlups > 2.0 && s.mlups < 5e3, "{s:?}");
    assert!(
        s.particle_steps_per_s > 1e5 && s.particle_steps_per_s < 1e9,
        "{s:?}"
    );
    assert!(
        s.coupling_s_per_entry_step > 1e-10 && s.coupling_s_per_entry_step < 1e-5,
        "{s:?}"
    );
    // The estimate adds the covered cells' work to the plain fluid's and the DEM's.
    let r = report_job(jobs("quick/collapse-dense.toml"), s).unwrap();
    let fluid = r.cells as f64 * r.fluid_steps as f64 / (s.mlups * 1e6);
    let dem = r.particles as f64 * r.dem_steps as f64 / s.particle_steps_per_s;
    let coupling = r.particles as f64
        * m.entries_per_grain
        * r.fluid_steps as f64
        * s.coupling_s_per_entry_step;
    assert!((r.runtime_s - (fluid + dem + coupling)).abs() < 1e-9 * r.runtime_s);
}

#[test]
fn dry_and_fluid_only_jobs_are_measured_too() {
    let dry = lbdem::bench::speeds::measure(&merged_scene("quick/deposition-dense.toml"), 1)
        .expect("a dry job is measured");
    assert!(dry.particle_steps_per_s > 1e5, "{dry:?}");
    let fluid = lbdem::bench::speeds::measure(&merged_scene("validation/poiseuille.toml"), 1)
        .expect("a fluid-only job is measured");
    assert!(fluid.mlups > 2.0, "{fluid:?}");
}

#[test]
fn check_says_the_estimate_was_measured_here() {
    let o = Command::new(bin())
        .arg("check")
        .arg(jobs("quick/collapse-dense.toml"))
        .output()
        .unwrap();
    assert_eq!(code(&o), 0, "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    let line = out
        .lines()
        .find(|l| l.contains("run time estimate"))
        .unwrap_or_else(|| panic!("{out}"));
    assert!(line.contains("measured here now on"), "{line}");
    assert!(line.contains("at 3.000 cells per diameter"), "{line}");
}
