//! The guards stop a run cleanly: `lbdem run` exits 3 with the guard's
//! message naming the step and the cell (fluid) or the particles (DEM), the last good
//! checkpoint is kept, and no checkpoint or series.csv value is non-finite.
//!
//! - Fluid: tau = 0.5001 (nu = 3.3e-5 lattice), a body force of 5.8e-4 lattice units in a
//!   16 x 24 x 8 channel: the nearly inviscid plug accelerates as u = F t and passes the runner's
//!   speed limit (Mach 0.3, |u| = 0.173) near step 300, after checkpoints at steps 50..250.
//! - Fluid with the limits set out of reach (only the non-finite check left): a lid at lattice
//!   speed 0.3 over a 16 x 16 x 4 cavity at tau = 0.5001 blows up to NaN within ~170 steps;
//!   series are sampled every 10 steps while the periodic guard runs every 100, so the guard
//!   must also run before every output.
//! - DEM: paper grains softened to E = 1e7 Pa, time_step = 1.7e-4 s = 5 Rayleigh times: the
//!   first collisions overshoot and the overlap guard (0.05 of the radius) stops the run.

use crate::common;

use lbdem::checkpoint::Checkpoint;
use lbdem::lbm::RawDistributions;
use lbdem::sim::State;
use std::path::Path;

const CHANNEL: &str = r#"name = "channel"
[domain]
size = [0.0016, 0.0024, 0.0008]
periodic = [true, false, true]
gravity = [0.0, 0.0, 0.0]

[fluid]
density = 1000.0
viscosity = 0.01
cell_size = 1.0e-4
tau = 0.5001
body_force = [5.2e10, 0.0, 0.0]
probes = [[0.0008, 0.0012, 0.0004]]

[time]
end = 3.3e-5

[checkpoint]
every = 1.6666666e-6
keep = 2

[output]
series_every = 3.333333e-7
"#;

const LID: &str = r#"name = "lid"
[domain]
size = [0.0016, 0.0016, 0.0004]
periodic = [false, false, true]
gravity = [0.0, 0.0, 0.0]
face_velocity = { "y+" = [900.0, 0.0, 0.0] }

[fluid]
density = 1000.0
viscosity = 0.01
cell_size = 1.0e-4
tau = 0.5001
probes = [[0.0008, 0.0008, 0.0002]]

[stability]
max_lattice_mach = 1e30
max_density_deviation = 1e30

[time]
end = 3.3e-5

[checkpoint]
every = 1.6666666e-6
keep = 3

[output]
series_every = 3.3e-7
"#;

/// Every field of every data row of series.csv parses as a finite number, except where the
/// quantity is undefined by definition (`face_angle` of a deposit without a sloping face,
/// `packing_fraction` without a measuring box; docs/observables.md); returns the rows.
fn assert_series_finite(run: &Path) -> usize {
    let text = std::fs::read_to_string(run.join("series.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let mut rows = 0;
    for line in text.lines().skip(1) {
        for (field, name) in line.split(',').zip(&header) {
            let v: f64 = field
                .trim()
                .parse()
                .unwrap_or_else(|_| panic!("unparsable {field:?} in {line}"));
            assert!(
                v.is_finite() || *name == "face_angle" || *name == "packing_fraction",
                "non-finite series value {name} in {line}"
            );
        }
        rows += 1;
    }
    rows
}

/// Every checkpoint in the run folder opens (checksums verified) and holds finite
/// distributions and particles; returns their steps.
fn assert_checkpoints_finite(run: &Path) -> Vec<u64> {
    let mut steps = Vec::new();
    for e in std::fs::read_dir(run.join("checkpoints")).unwrap() {
        let path = e.unwrap().path();
        if path.extension().and_then(|s| s.to_str()) != Some("lbdem") {
            continue;
        }
        let ck = Checkpoint::open(&path).unwrap();
        let s = State::from_checkpoint_any(&ck).unwrap();
        if let Some(f) = &s.fluid {
            match f.raw() {
                RawDistributions::F16(d) => assert!(d.iter().all(|v| v.is_finite())),
                RawDistributions::F32(d) => assert!(d.iter().all(|v| v.is_finite())),
                RawDistributions::F64(d) => assert!(d.iter().all(|v| v.is_finite())),
            }
        }
        if let Some(d) = &s.dem {
            assert!(d
                .particles
                .pos
                .iter()
                .all(|p| p.iter().all(|v| v.is_finite())));
            assert!(d
                .particles
                .vel
                .iter()
                .all(|p| p.iter().all(|v| v.is_finite())));
        }
        steps.push(s.clock.step);
    }
    steps.sort();
    steps
}

/// The step number after `"at step "` or `"DEM step "` in the message.
fn step_in(msg: &str, key: &str) -> u64 {
    let i = msg
        .find(key)
        .unwrap_or_else(|| panic!("no {key:?} in {msg}"))
        + key.len();
    msg[i..]
        .chars()
        .take_while(|c| c.is_ascii_digit())
        .collect::<String>()
        .parse()
        .unwrap()
}

#[test]
fn fluid_guard_exits_3_and_keeps_the_last_good_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let job = common::write(dir.path(), "channel.toml", CHANNEL);
    let runs = dir.path().join("runs");
    let o = common::run(&job, &runs, &[]);
    let out = common::text(&o);
    assert_eq!(common::code(&o), 3, "{out}");
    assert!(
        out.contains("fluid unstable at step") && out.contains("in cell ("),
        "{out}"
    );
    assert!(out.contains("last good checkpoint"), "{out}");
    let failed = step_in(&out, "at step ");
    let run = runs.join("channel");
    let steps = assert_checkpoints_finite(&run);
    assert!(!steps.is_empty(), "no checkpoint kept: {out}");
    assert!(*steps.last().unwrap() < failed, "{steps:?} vs {failed}");
    assert!(assert_series_finite(&run) > 10);
}

#[test]
fn no_non_finite_value_reaches_the_series() {
    let dir = tempfile::tempdir().unwrap();
    let job = common::write(dir.path(), "lid.toml", LID);
    let runs = dir.path().join("runs");
    let o = common::run(&job, &runs, &[]);
    let out = common::text(&o);
    assert_eq!(common::code(&o), 3, "{out}");
    assert!(
        out.contains("fluid unstable at step") && out.contains("in cell ("),
        "{out}"
    );
    let run = runs.join("lid");
    assert_checkpoints_finite(&run);
    assert_series_finite(&run);
}

#[test]
fn dem_guard_exits_3_with_the_overlap_message() {
    let dir = tempfile::tempdir().unwrap();
    let text = common::dry_job("dry", 0.05, 0.005, 150)
        .replace("time_step = \"auto\"", "time_step = 1.7e-4");
    let job = common::write(dir.path(), "dry.toml", &text);
    let runs = dir.path().join("runs");
    let o = common::run(&job, &runs, &[]);
    let out = common::text(&o);
    assert_eq!(common::code(&o), 3, "{out}");
    assert!(
        out.contains("overlap by") && out.contains("of the smaller radius (limit 0.05)")
            || out.contains("overlaps wall"),
        "{out}"
    );
    let failed = step_in(&out, "DEM step ");
    let steps = assert_checkpoints_finite(&runs.join("dry"));
    assert!(steps.iter().all(|&s| s < failed), "{steps:?} vs {failed}");
    assert_series_finite(&runs.join("dry"));
}

/// A 10 mm sphere (density 1500) released at 70 mm in a closed 60 x 100 x 60 mm box of fluid
/// (1000 kg/m^3, 0.1 Pa s), 10 cells per diameter, max_velocity 0.1 m/s: it lands at about
/// 0.13 m/s near t = 0.6 s. The squeeze film under it, 9 nu u R / h^2 = 0.58 in lattice density
/// at one cell of gap (nu = 0.1, u = 0.13, R = 5 cells), passes the default
/// max_density_deviation 0.1 (the single limit of before stopped it at step 580 with 1.106 under
/// the grain): a bounded excursion inside the hard band, logged, not a stop. The run finishes.
const LANDING: &str = r#"name = "landing"
[domain]
size = [0.06, 0.1, 0.06]
periodic = [false, false, false]
gravity = [0.0, -9.81, 0.0]

[fluid]
density = 1000.0
viscosity = 0.1
cells_per_diameter = 10
max_velocity = 0.1

[particles]
diameter = 0.01
density = 1500.0
youngs_modulus = 1.0e7
poisson_ratio = 0.3
restitution = 0.5
friction = 0.3

[[particles.place]]
position = [0.03, 0.07, 0.03]

[time]
end = 0.8

[checkpoint]
every = 0.4

[output]
series_every = 0.01
"#;

#[test]
fn a_landing_grain_is_a_bounded_excursion_not_a_stop() {
    let dir = tempfile::tempdir().unwrap();
    let job = common::write(dir.path(), "landing.toml", LANDING);
    let runs = dir.path().join("runs");
    let o = common::run(&job, &runs, &["--threads", "2"]);
    let log = common::text(&o);
    assert_eq!(common::code(&o), 0, "{log}");
    assert!(
        log.contains("inside the hard band") && log.contains("density excursions"),
        "{log}"
    );
    // It landed: at rest on the floor at the end.
    let series = lbdem::output::series::read_series(&runs.join("landing/series.csv")).unwrap();
    let speed = series.column("max_speed").unwrap();
    assert!(*speed.last().unwrap() < 1e-3, "{speed:?}");
    assert!(speed.iter().any(|&v| v > 0.1), "never fell fast: {speed:?}");
    assert_series_finite(&runs.join("landing"));
}
