//! Derived parameters of jobs against hand-computed values (docs/design.md, "Units";
//! docs/validation.md, "Rayleigh time" and "The paper's column collapse"), the
//! sum types, durations, fork merging and the check warnings.

use std::path::Path;

use lbdem::job::check::{report, report_job, Speeds};
use lbdem::job::resolve::load_merged;
use lbdem::job::spec::{Diameter, JobSpec, Substeps, TimeStep, WallDuration};
use lbdem::scene::description::{Collision, DiameterDistribution};
use lbdem::units::rayleigh_time_s;

fn jobs(p: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("jobs").join(p)
}

fn rel(a: f64, b: f64) -> f64 {
    ((a - b) / b).abs()
}

#[test]
fn durations() {
    for (t, s) in [
        ("90s", 90.0),
        ("30m", 1800.0),
        ("23h50m", 85800.0),
        ("1h", 3600.0),
        ("2d", 172800.0),
        ("1h30m15s", 5415.0),
        ("1.5h", 5400.0),
    ] {
        let d = WallDuration::parse(t).unwrap();
        assert_eq!(d.seconds, s, "{t}");
        assert_eq!(
            WallDuration::parse(&d.to_string()).unwrap().seconds,
            s,
            "{t} -> {d}"
        );
    }
    for bad in ["", "30", "m", "30x", "h1", "1..5h", "-5m"] {
        assert!(WallDuration::parse(bad).is_err(), "{bad:?} accepted");
    }
}

#[test]
fn paper_collapse_derived_parameters() {
    let (spec, _) = load_merged(jobs("paper/collapse-loose.toml")).unwrap();
    let scene = spec.to_scene().unwrap();
    let f = scene.fluid.as_ref().unwrap();
    // dx = d / 20; tau = 0.6 given, dt = (tau - 1/2) dx^2 / (3 nu) (units.rs).
    assert!(rel(f.units.dx_m, 4e-5) < 1e-12);
    let dt = 0.1 * 4e-5 * 4e-5 / (3.0 * 1e-5);
    assert!(rel(f.units.dt_s, dt) < 1e-12);
    assert!(rel(f.units.tau, 0.6) < 1e-12);
    assert_eq!(f.grid, [2000, 750, 200]);
    assert_eq!(f.collision, Collision::Bgk);
    assert_eq!(f.probes_m, vec![[0.004, 0.0038, 0.004]]);
    let dem = scene.dem.unwrap();
    assert_eq!(dem.substeps, 100);
    assert!(rel(dem.dt_s, dt / 100.0) < 1e-12);
    // dt_R = 3.42e-6 s for the paper's grains (docs/validation.md, "Rayleigh time").
    assert!((dem.rayleigh_time_s - 3.42e-6).abs() < 0.01e-6);
    let p = scene.particles.as_ref().unwrap();
    assert_eq!(p.materials[0].friction, 0.4);
    assert!(p.insertion.is_none(), "a fork inserts nothing");
    let gate = scene.walls.iter().find(|w| w.name == "gate").unwrap();
    assert_eq!(gate.remove_at_s, Some(0.0));
    assert_eq!(scene.domain.size_m, [0.080, 0.030, 0.008]);
    assert_eq!(scene.domain.periodic, [false, false, true]);
    assert_eq!(scene.end_time_s, 1.904);
    assert!(scene.forked);
    // check: 19 x 3e8 cells x 4 bytes of distributions.
    let r = report_job(
        jobs("paper/collapse-loose.toml"),
        Speeds {
            mlups: 100.0,
            particle_steps_per_s: 1e7,
            coupling_s_per_entry_step: 1e-8,
            measured: None,
        },
    )
    .unwrap();
    // The kernel pads each direction array by at most a few cache lines.
    let d = r.memory.parts.distributions;
    assert!(
        (19 * 300_000_000 * 4..19 * 300_001_000 * 4).contains(&d),
        "{d}"
    );
    assert_eq!(r.fluid_steps, 357_000);
    assert_eq!(r.dem_steps, 35_700_000);
    // With tau given, the expected speed is the settling estimate sqrt(g d (rho_p/rho_f - 1)).
    let u = (9.81f64 * 0.8e-3 * 1.5).sqrt();
    assert!(rel(r.expected_mach.unwrap(), u * dt / 4e-5 * 3f64.sqrt()) < 1e-9);
    // Fluid, covered cells (a sphere of d + 1 cells per grain at 20 cells per diameter) and DEM.
    let entries = r.particles as f64 * std::f64::consts::PI / 6.0 * 21f64.powi(3);
    let expect =
        3e8 * 357_000.0 / 1e8 + entries * 357_000.0 * 1e-8 + r.particles as f64 * 3.57e7 / 1e7;
    assert!(rel(r.runtime_s, expect) < 1e-9);
}

#[test]
fn paper_deposition_dry_auto_step() {
    let spec = JobSpec::load(jobs("paper/deposition-dense.toml")).unwrap();
    let scene = spec.to_scene().unwrap();
    assert!(scene.fluid.is_none(), "a dry job has no lattice");
    let dem = scene.dem.unwrap();
    let t_r = rayleigh_time_s(0.4e-3, 2500.0, 1e9, 0.24);
    assert!(rel(dem.dt_s, 0.2 * t_r) < 1e-12);
    assert_eq!(dem.substeps, 1);
    let dep = scene.deposition.as_ref().unwrap();
    assert_eq!(dep.trim_above_m, Some(0.020));
    assert_eq!(dep.settle_kinetic_energy_j, Some(1e-9));
    assert_eq!(
        scene
            .particles
            .as_ref()
            .unwrap()
            .insertion
            .as_ref()
            .unwrap()
            .count,
        10_000
    );
    let r = report(&spec, &scene);
    assert_eq!(r.memory.parts.distributions, 0);
    assert_eq!(r.memory.parts.covered_cells, 0);
    assert_eq!(r.cells, 0);
}

#[test]
fn quick_collapse_auto_substeps() {
    // The quick job fixes 5 sub-steps (0.26 dt_R of its fluid dt of 4.44e-5 s); the same job
    // with `auto` gets ceil(fluid dt / (0.2 dt_R)) = ceil(6.5) = 7, and the DEM step is then
    // within 0.2 dt_R.
    let (spec, _) = load_merged(jobs("quick/collapse-dense.toml")).unwrap();
    let scene = spec.to_scene().unwrap();
    let f = scene.fluid.as_ref().unwrap();
    let dem = scene.dem.unwrap();
    let t_r = rayleigh_time_s(0.4e-3, 2500.0, 1e7, 0.24);
    assert_eq!(dem.substeps, 5);
    assert!(dem.fraction_of_rayleigh() < 0.3);
    assert_eq!(f.grid, [300, 99, 15]);

    let dir = tempfile::tempdir().unwrap();
    for parent in ["deposition-dense.toml", "immersion-dense.toml"] {
        std::fs::copy(jobs(&format!("quick/{parent}")), dir.path().join(parent)).unwrap();
    }
    let text = std::fs::read_to_string(jobs("quick/collapse-dense.toml")).unwrap();
    let auto: String = text
        .lines()
        .map(|l| {
            if l.starts_with("dem_substeps") {
                "dem_substeps = \"auto\"".to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let path = dir.path().join("collapse-auto.toml");
    std::fs::write(&path, auto).unwrap();
    let (spec, _) = load_merged(&path).unwrap();
    let scene = spec.to_scene().unwrap();
    let f = scene.fluid.as_ref().unwrap();
    let dem = scene.dem.unwrap();
    let n = (f.units.dt_s / (0.2 * t_r)).ceil() as u32;
    assert_eq!(dem.substeps, n);
    assert_eq!(n, 7);
    assert!(dem.fraction_of_rayleigh() <= 0.2 + 1e-12);
    assert!(rel(dem.dt_s * n as f64, f.units.dt_s) < 1e-12);
}

#[test]
fn poiseuille_lattice_force() {
    let spec = JobSpec::load(jobs("validation/poiseuille.toml")).unwrap();
    let scene = spec.to_scene().unwrap();
    assert!(
        scene.particles.is_none() && scene.dem.is_none(),
        "fluid-only: no DEM"
    );
    let f = scene.fluid.unwrap();
    assert_eq!(f.grid, [4, 12, 4]);
    assert!(rel(f.units.tau, 0.6) < 1e-12);
    // The comment in the job: 0.9 N/m^3 is a lattice force density of 1e-6.
    assert!(rel(f.units.force_density_to_lattice(f.body_force_n_m3[0]), 1e-6) < 1e-9);
}

#[test]
fn bounce_places_one_particle() {
    let spec = JobSpec::load(jobs("validation/bounce.toml")).unwrap();
    let scene = spec.to_scene().unwrap();
    let p = scene.particles.unwrap();
    assert_eq!(p.placed.len(), 1);
    assert_eq!(
        p.placed[0].diameter_m, 0.01,
        "defaults to [particles].diameter"
    );
    assert!(!p.placed[0].fixed);
}

const DRY: &str = r#"
[domain]
size = [0.01, 0.01, 0.01]
gravity = [0.0, -9.81, 0.0]
[particles]
diameter = [0.5e-3, 1.0e-3]
density = 2500.0
youngs_modulus = 1e9
poisson_ratio = 0.24
restitution = 0.5
friction = 0.5
time_step = STEP
[particles.insert]
region = { min = [0.0, 0.0, 0.0], max = [0.01, 0.01, 0.01] }
count = 50
[time]
end = 0.01
"#;

#[test]
fn polydisperse_uses_smallest_grain_and_warns_on_large_steps() {
    let spec = JobSpec::parse(&DRY.replace("STEP", "\"auto\""), "dry.toml").unwrap();
    assert_eq!(
        spec.particles.as_ref().unwrap().diameter,
        Diameter::Range(0.5e-3, 1.0e-3)
    );
    assert_eq!(spec.particles.as_ref().unwrap().time_step, TimeStep::Auto);
    assert_eq!(
        spec.particles.as_ref().unwrap().dem_substeps,
        Substeps::Auto
    );
    assert_eq!(spec.name(), "dry");
    let scene = spec.to_scene().unwrap();
    let t_r = rayleigh_time_s(0.25e-3, 2500.0, 1e9, 0.24);
    assert!(rel(scene.dem.unwrap().dt_s, 0.2 * t_r) < 1e-12);
    assert_eq!(
        scene.particles.as_ref().unwrap().diameter,
        DiameterDistribution::Uniform {
            min: 0.5e-3,
            max: 1.0e-3
        }
    );
    assert!(report(&spec, &scene)
        .warnings
        .iter()
        .all(|w| !w.contains("Rayleigh")));
    // 0.5 dt_R: allowed, with a warning.
    let spec = JobSpec::parse(
        &DRY.replace("STEP", &format!("{:e}", 0.5 * t_r)),
        "dry.toml",
    )
    .unwrap();
    let scene = spec.to_scene().unwrap();
    let r = report(&spec, &scene);
    assert!(rel(r.dem_rayleigh_fraction.unwrap(), 0.5) < 1e-9);
    assert!(
        r.warnings.iter().any(|w| w.contains("Rayleigh")),
        "{:?}",
        r.warnings
    );
}

#[test]
fn time_step_with_fluid_is_rejected() {
    let text = DRY.replace("STEP", "1e-7").replace(
        "[particles]",
        "[fluid]\ndensity = 1000.0\nviscosity = 0.001\ncell_size = 1e-4\ntau = 0.8\n[particles]",
    );
    let spec = JobSpec::parse(&text, "x.toml").unwrap();
    let e = spec.to_scene().unwrap_err();
    assert_eq!(e.issues()[0].key, "particles.time_step");
    assert!(e.issues()[0].line.is_some());
}

#[test]
fn dem_substeps_in_dry_job_is_rejected() {
    let text = DRY.replace("STEP", "\"auto\"\ndem_substeps = 10");
    let e = JobSpec::parse(&text, "x.toml").unwrap_err();
    assert_eq!(e.issues()[0].key, "particles.dem_substeps");
}

#[test]
fn fork_walls_merge_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let parent = DRY.replace("STEP", "\"auto\"").replace("max = [0.01, 0.01, 0.01]", "max = [0.005, 0.01, 0.01]")
        + "[[walls]]\nname = \"gate\"\npoint = [0.005, 0.0, 0.0]\nnormal = [-1.0, 0.0, 0.0]\n[[walls]]\nname = \"lid\"\npoint = [0.0, 0.01, 0.0]\nnormal = [0.0, -1.0, 0.0]\n";
    std::fs::write(dir.path().join("p.toml"), parent).unwrap();
    let child = "[start]\nfrom = \"p.toml\"\n[[walls]]\nname = \"gate\"\npoint = [0.005, 0.0, 0.0]\nnormal = [-2.0, 0.0, 0.0]\nremove_at = 0.0\n[[walls]]\nname = \"ramp\"\npoint = [0.0, 0.0, 0.0]\nnormal = [0.0, 1.0, 1.0]\n[time]\nend = 0.5\n";
    std::fs::write(dir.path().join("c.toml"), child).unwrap();
    let (merged, _) = load_merged(dir.path().join("c.toml")).unwrap();
    let scene = merged.to_scene().unwrap();
    let names: Vec<&str> = scene.walls.iter().map(|w| w.name.as_str()).collect();
    assert_eq!(names, ["gate", "lid", "ramp"]);
    assert_eq!(scene.walls[0].remove_at_s, Some(0.0));
    assert_eq!(
        scene.walls[0].normal,
        [-1.0, 0.0, 0.0],
        "normals are normalised"
    );
    assert!(rel(scene.walls[2].normal[1], 0.5f64.sqrt()) < 1e-12);
    // Materials come from the parent when the fork has no [particles].
    assert_eq!(scene.particles.as_ref().unwrap().materials[0].friction, 0.5);
    assert!(scene.particles.as_ref().unwrap().insertion.is_none());
    assert_eq!(scene.end_time_s, 0.5);
}

#[test]
fn face_velocity_round_trips() {
    let text = DRY.replace("STEP", "\"auto\"").replace(
        "gravity = [0.0, -9.81, 0.0]",
        "gravity = [0.0, -9.81, 0.0]\nface_velocity = { \"y+\" = [0.1, 0.0, 0.0] }",
    );
    let spec = JobSpec::parse(&text, "shear.toml").unwrap();
    let scene = spec.to_scene().unwrap();
    assert_eq!(scene.domain.face_velocity_m_s[3], [0.1, 0.0, 0.0]);
    let again = JobSpec::parse(&spec.to_toml(), "shear.toml").unwrap();
    assert_eq!(again.domain, spec.domain);
}
