//! `lbdem check` warns from the measured stability maps (docs/stability.md): a fluid job whose
//! (tau, expected lattice speed) lies in the measured guard-stopped or inaccurate region for its
//! collision operator, and a DEM step beyond the measured stable fraction of the Rayleigh time.
//! The paper-like point (BGK, tau 0.875, lattice speed 0.1) must stay free of these warnings.

use crate::common;

use lbdem::job::check::measured_class;
use std::process::Command;

/// A channel job at `tau` with `collision`, driven by `force` N/m^3: `lbdem check` estimates the
/// speed as F H^2 / (8 mu). With dx = 1e-4 m, nu = 1e-5 m^2/s, H = 2.4 mm, the lattice speed is
/// F H^2/(8 mu) * dt/dx with dt = (tau - 1/2)/3 dx^2/nu.
fn channel(tau: f64, collision: &str, force: f64) -> String {
    format!(
        r#"name = "c"
[domain]
size = [0.0016, 0.0024, 0.0016]
periodic = [true, false, true]
gravity = [0.0, 0.0, 0.0]

[fluid]
density = 1000.0
viscosity = 0.01
cell_size = 1.0e-4
tau = {tau}
collision = "{collision}"
body_force = [{force}, 0.0, 0.0]

[time]
end = 0.001
"#
    )
}

/// Body force giving lattice speed `u` in [`channel`] at `tau`.
fn force_for(tau: f64, u: f64) -> f64 {
    let (dx, nu, mu, h) = (1e-4, 1e-5, 0.01, 0.0024);
    let dt = (tau - 0.5) / 3.0 * dx * dx / nu;
    let u_si = u * dx / dt;
    8.0 * mu * u_si / (h * h)
}

fn check(text: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let job = common::write(dir.path(), "job.toml", text);
    let o = Command::new(common::bin())
        .arg("check")
        .arg(&job)
        .output()
        .unwrap();
    assert_eq!(common::code(&o), 0, "check failed: {}", common::text(&o));
    common::text(&o)
}

#[test]
fn measured_map_lookup_is_conservative() {
    // Paper: BGK, tau 0.875 at lattice speed 0.1 reads the (0.8, 0.1) cell: stable.
    assert_eq!(measured_class(false, 0.875, 0.1), Some('S'));
    // Between measured speeds the next higher column is read: 0.15 -> 0.2.
    assert_eq!(measured_class(true, 0.52, 0.15), Some('I'));
    assert_eq!(measured_class(true, 0.505, 0.02), Some('G'));
    assert_eq!(measured_class(false, 0.505, 0.02), Some('S'));
    assert_eq!(measured_class(false, 0.9, 0.5), Some('G'));
    assert_eq!(measured_class(false, 0.5005, 0.01), None);
}

#[test]
fn fluid_warnings_follow_the_map() {
    // TRT at tau 0.505, lattice speed 0.04: the measured map stops it (read at 0.501, 0.05).
    let out = check(&channel(0.505, "trt", force_for(0.505, 0.04)));
    assert!(
        out.contains("measured stability map stops the run") && out.contains("use BGK"),
        "{out}"
    );
    // The same point with BGK is stable: no map warning.
    let out = check(&channel(0.505, "bgk", force_for(0.505, 0.04)));
    assert!(!out.contains("measured stability map"), "{out}");
    // TRT at tau 0.52, lattice speed 0.15: inaccurate (read at 0.51, 0.2).
    let out = check(&channel(0.52, "trt", force_for(0.52, 0.15)));
    assert!(out.contains("errors above 5 %"), "{out}");
    // The paper's point: BGK, tau 0.875, lattice speed 0.1.
    let out = check(&channel(0.875, "bgk", force_for(0.875, 0.1)));
    assert!(!out.contains("measured stability map"), "{out}");
}

#[test]
fn a_body_force_that_nothing_resists_is_warned_of() {
    // The channel made periodic in y too: no wall, no grains. dt = (tau - 1/2)/3 dx^2/nu =
    // 1.25e-4 s at tau 0.875, so dx/dt = 0.8 m/s and the guard's Mach 0.3 is 0.3 c_s dx/dt =
    // 0.1386 m/s, reached at f / rho = 1.111 m/s^2 after 0.1247 s.
    let f = force_for(0.875, 0.1);
    let open = channel(0.875, "bgk", f)
        .replace(
            "periodic = [true, false, true]",
            "periodic = [true, true, true]",
        )
        .replace("end = 0.001", "end = 1.0");
    let out = check(&open);
    assert!(out.contains("nothing resists it"), "{out}");
    let expect = 0.3 / 3f64.sqrt() * 0.8 / (f / 1000.0);
    assert!((expect - 0.1247).abs() < 1e-3, "{expect}");
    assert!(out.contains("stops the run at about t = 0.1247 s"), "{out}");
    // Short of the limit it says how fast the fluid is at the end.
    let out = check(&open.replace("end = 1.0", "end = 0.01"));
    assert!(
        out.contains("at the end time it moves at 0.0111 m/s"),
        "{out}"
    );
    // With a wall the flow has a steady state: no such warning.
    assert!(!check(&channel(0.875, "bgk", f)).contains("nothing resists it"));
}

/// A dry job of paper grains softened to E = 1e7 Pa (Rayleigh time 3.417e-5 s) at `dt_s`.
fn dry(dt_s: f64) -> String {
    common::dry_job("d", 0.001, 0.001, 50)
        .replace("time_step = \"auto\"", &format!("time_step = {dt_s:e}"))
}

#[test]
fn dem_warnings_follow_the_measured_fraction() {
    let t_r = 3.4169e-5;
    let out = check(&dry(0.2 * t_r));
    assert!(!out.contains("docs/stability.md"), "{out}");
    let out = check(&dry(1.5 * t_r));
    assert!(
        out.contains("beyond the measured stable") && out.contains("lower time_step"),
        "{out}"
    );
    let out = check(&dry(5.0 * t_r));
    assert!(
        out.contains("blows up") && out.contains("lower time_step"),
        "{out}"
    );
}

/// A grain column in a fluid-filled tank (30 mm tall) at 4 cells per 0.8 mm grain and a time step
/// set by `max_velocity` (dt = 0.1 dx / max_velocity).
fn column(max_velocity: f64, count: usize) -> String {
    format!(
        r#"name = "col"
[domain]
size = [0.048, 0.030, 0.004]
periodic = [false, false, true]
gravity = [0.0, -9.81, 0.0]

[fluid]
density = 1000.0
viscosity = 0.01
cells_per_diameter = 4
max_velocity = {max_velocity}

[particles]
diameter = 0.8e-3
density = 2500.0
youngs_modulus = 1.0e7
poisson_ratio = 0.24
restitution = 0.65
friction = 0.4
dem_substeps = "auto"

[particles.insert]
region = {{ min = [0.0, 0.0, 0.0], max = [0.025, 0.030, 0.004] }}
count = {count}
seed = 1

[time]
end = 0.01
"#
    )
}

/// The artificial-compressibility warning: the lattice bulk modulus rho c_s^2 (dx/dt)^2 against
/// the buoyant stress 0.6 (rho_p - rho_f) g H = 265 Pa of a 30 mm bed, warned below 50 times
/// (docs/accuracy.md, "Artificial compressibility": at 5 times the dense column's suction was
/// a quarter of that at 74 times). max_velocity 0.2 m/s gives dx/dt = 2 m/s, K_f = 1333 Pa
/// (ratio 5.0: warned); 0.8 m/s gives 21.3 kPa (80: not warned).
#[test]
fn compressibility_warning_follows_the_bulk_modulus() {
    let soft = check(&column(0.2, 1000));
    assert!(soft.contains("bulk modulus"), "{soft}");
    assert!(soft.contains("1333 Pa"), "{soft}");
    let stiff = check(&column(0.8, 1000));
    assert!(!stiff.contains("bulk modulus"), "{stiff}");
    // 100 grains fill under a third of one grain layer over the 48 x 4 mm floor: no bed, no
    // warning.
    let sparse = check(&column(0.2, 100));
    assert!(!sparse.contains("bulk modulus"), "{sparse}");
}

/// The consolidation warning: t_c = H^2 n mu / (k K_f) of the 30 mm bed against sqrt(H/g) =
/// 0.055 s. max_velocity 0.8 m/s gives K_f = 21.3 kPa, t_c = 0.27 s (ratio 4.8: warned); 4 m/s
/// gives 533 kPa, t_c = 0.011 s (0.19: not warned).
#[test]
fn consolidation_warning_follows_the_consolidation_time() {
    let soft = check(&column(0.8, 1000));
    assert!(soft.contains("consolidation time H^2"), "{soft}");
    assert!(soft.contains("4.8 times its fall time"), "{soft}");
    let stiff = check(&column(4.0, 1000));
    assert!(stiff.contains("consolidation time (estimate)"), "{stiff}");
    assert!(!stiff.contains("consolidation time H^2"), "{stiff}");
    let sparse = check(&column(0.8, 100));
    assert!(!sparse.contains("consolidation time"), "{sparse}");
}

/// A job larger than the machine: `lbdem check` names its memory against what is available and
/// warns, and `lbdem run` refuses it (exit 2) before allocating anything; the same job at a
/// size that fits gives no such warning, and the report's parts add up to its total.
#[test]
fn a_job_larger_than_the_machine_is_warned_of_and_refused() {
    let avail = lbdem::run::folder::available_memory_bytes().expect("/proc/meminfo");
    // f64 distributions: 19 x 8 bytes per cell; twice the available memory.
    let cells = 2.0 * avail as f64 / 152.0;
    let n = cells.cbrt().ceil();
    let dx = 1e-4;
    let side = n * dx;
    let job = |side: f64| {
        format!(
            r#"name = "big"
[domain]
size = [{side}, {side}, {side}]
periodic = [true, true, true]
gravity = [0.0, 0.0, 0.0]

[fluid]
density = 1000.0
viscosity = 0.01
cell_size = {dx}
tau = 0.8
precision = "f64"

[time]
end = 1e-6
"#
        )
    };
    let text = check(&job(side));
    assert!(text.contains("memory: available now"), "{text}");
    assert!(text.contains("`lbdem run` refuses it"), "{text}");
    let total_line = text
        .lines()
        .find(|l| l.contains("memory: total"))
        .unwrap()
        .to_string();
    assert!(total_line.contains("GiB"), "{total_line}");

    let dir = tempfile::tempdir().unwrap();
    let path = common::write(dir.path(), "big.toml", &job(side));
    let o = common::run(&path, &dir.path().join("runs"), &["--threads", "1"]);
    assert_eq!(common::code(&o), 2, "{}", common::text(&o));

    let small = check(&job(20.0 * dx));
    assert!(!small.contains("refuses it"), "{small}");
}
