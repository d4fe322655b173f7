//! `lbdem check`: every derived parameter of a job, memory and run-time estimates, warnings.
//!
//! The report is computed from the validated spec and its [`Scene`]; it does no I/O and
//! allocates nothing of the simulation. Memory is estimated from the storage the fluid uses
//! (one distribution array, streamed in place: docs/design.md, "Fluid"), run time from kernel
//! speeds passed in ([`Speeds`], measured by the command line: `crate::bench::speeds`): fluid
//! cell updates at `mlups`, the covered cells' extra work per entry, and particle steps at
//! `particle_steps_per_s`, summed.

use std::fmt;

use crate::job::spec::{smallest_diameter_m, JobSpec, WARN_RAYLEIGH_FRACTION};
use crate::scene::description::Scene;
use crate::units::CS2;

/// Kernel speeds the run-time estimate assumes, or measured (`crate::bench::speeds`, what
/// `lbdem check` does).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Speeds {
    /// Fluid: million lattice-cell updates per second of a plain step.
    pub mlups: f64,
    /// DEM: particle steps per second (one particle advanced by one DEM step).
    pub particle_steps_per_s: f64,
    /// Coupling: seconds per covered-cell entry and fluid step beyond the plain fluid step (the
    /// build, the partially saturated collision and the forces).
    pub coupling_s_per_entry_step: f64,
    /// Where the speeds were measured, when they were.
    pub measured: Option<MeasuredSpeeds>,
}

/// How [`Speeds`] were measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeasuredSpeeds {
    /// Threads of the measurement's pool.
    pub threads: usize,
    /// Grains of the measured column.
    pub grains: usize,
    /// Its resolution (the job's).
    pub cells_per_diameter: f64,
    /// Covered-cell entries per grain it had (the job's solid-fraction method at that
    /// resolution).
    pub entries_per_grain: f64,
}

impl Default for Speeds {
    /// Assumed speeds, from this project's 2-core AMD EPYC (Zen 3) at one thread: the fluid
    /// 40 MLUPS (the kernel runs 140-150 alone, docs/lbm-performance.md; a coupled run's plain
    /// part is slower), the DEM 5 million particle-steps per second (`lbdem bench dem`: 7 on a
    /// settled packing), and the coupling 74 ns per entry and fluid step (the quick dense
    /// collapse, 2026-12-18: build 6.70 + extra fluid 2.70 + forces 1.37 ms over 145,000
    /// entries, docs/coupling-performance.md).
    fn default() -> Self {
        Self {
            mlups: 40.0,
            particle_steps_per_s: 5.0e6,
            coupling_s_per_entry_step: 74e-9,
            measured: None,
        }
    }
}

/// Covered-cell entries per grain assumed without a measurement: a sphere of d + 1 cells (the
/// cells whose centre lies within R + 1/2 of the grain's, where the linear estimate lists
/// them; the quick collapse at 3 cells per diameter has 30.7 per grain against 33.5).
pub fn assumed_entries_per_grain(cells_per_diameter: f64) -> f64 {
    std::f64::consts::PI / 6.0 * (cells_per_diameter + 1.0).powi(3)
}

/// Smallest ratio of the lattice fluid's bulk modulus to the buoyant stress under a bed as tall
/// as the tank before `check` warns. Measured on the quick dense collapse (docs/accuracy.md, "Artificial
/// compressibility"): the suction at the probe grew from -7 Pa at a ratio of 5 to -18 Pa at 21
/// and -30 Pa at 74, and only the stiffest fluid kept the column standing as in the paper.
pub const COMPRESSIBILITY_RATIO_MIN: f64 = 50.0;

/// Packing fraction assumed when estimating how many grains survive `trim_above`.
pub const ASSUMED_SETTLED_PACKING: f64 = 0.6;

/// Relaxation times (rows) of the measured fluid stability map (docs/stability.md, measured with
/// `lbdem bench stability fluid`: Taylor-Green vortex N = 32 and double shear layer, f32 and
/// f64 alike).
pub const MAP_TAUS: [f64; 7] = [0.501, 0.51, 0.55, 0.6, 0.8, 1.0, 1.5];
/// Peak lattice speeds (columns) of the measured map.
pub const MAP_SPEEDS: [f64; 6] = [0.01, 0.05, 0.1, 0.2, 0.3, 0.4];
/// The measured BGK map, worst of the two flows per cell: S stable (kinetic-energy decay rate
/// within 5 %), I inaccurate, G stopped by the guard (docs/stability.md). At U0 = 0.3 the guard
/// stops the low-tau runs on the speed limit |u| <= 0.3 (compressible overshoot), at 0.4 every run.
pub const MAP_BGK: [&str; 7] = [
    "SSSSGG", "SSSSGG", "SSSSGG", "SSSSGG", "SSSSSG", "SSSSSG", "SSSSSG",
];
/// The measured TRT map (Lambda = 3/16), same layout: at tau = 0.501 the vortex grows and is
/// stopped by the guard from U0 = 0.05 on, at tau = 0.51 U0 = 0.2 is 20 % off.
pub const MAP_TRT: [&str; 7] = [
    "IGGGGG", "SSSIGG", "SSSSGG", "SSSSGG", "SSSSSG", "SSSSSG", "SSSSSG",
];
/// Largest DEM step (fraction of the Rayleigh time) at which the measured elastic, frictionless
/// packing kept its energy within 4 % over 1000 Rayleigh times (docs/stability.md).
pub const MEASURED_DEM_STABLE_FRACTION: f64 = 1.0;
/// Smallest measured DEM step (fraction of the Rayleigh time) at which the packing blew up and
/// the overlap guard stopped the run (docs/stability.md).
pub const MEASURED_DEM_BLOWUP_FRACTION: f64 = 2.0;

/// The measured map's letter for (tau, peak lattice speed), read conservatively: the row of the
/// largest measured tau at or below `tau`, the column of the smallest measured speed at or above
/// `speed`. `None` below the smallest measured tau; speeds above 0.4 read as 'G'.
pub fn measured_class(trt: bool, tau: f64, speed: f64) -> Option<char> {
    let row = MAP_TAUS.iter().rposition(|&t| t <= tau)?;
    let Some(col) = MAP_SPEEDS.iter().position(|&u| u >= speed) else {
        return Some('G');
    };
    let map = if trt { &MAP_TRT } else { &MAP_BGK };
    map[row].as_bytes().get(col).map(|&b| b as char)
}

/// Memory estimate in bytes ([`crate::sim::memory_parts`], the estimate `lbdem run`
/// refuses a job by), and the memory the machine has available.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct MemoryEstimate {
    /// The parts.
    pub parts: crate::sim::MemoryParts,
    /// MemAvailable of /proc/meminfo when `lbdem check` ran.
    pub available: Option<u64>,
}

impl MemoryEstimate {
    /// Sum of all parts.
    pub fn total(&self) -> u64 {
        self.parts.total()
    }
}
/// The derived parameters of a job (`lbdem check`).
#[derive(Clone, Debug, PartialEq)]
pub struct CheckReport {
    /// Job name.
    pub name: String,
    /// Pore-pressure probes and the reference probe (m).
    pub probes_m: Vec<[f64; 3]>,
    /// The clear-fluid reference of the excess pore pressure (m).
    pub reference_probe_m: Option<[f64; 3]>,
    /// Pore pressure (Pa) below which an immersed packing counts as settled.
    pub settle_pore_pressure_pa: Option<f64>,
    /// Estimated lattice density deviation of the squeeze film under a grain one cell from a
    /// wall or another grain at the expected speed ([`squeeze_density_deviation`]).
    pub squeeze_density: Option<f64>,
    /// The bed's consolidation time against its fall time, for a job whose grains make a bed
    /// in a fluid ([`consolidation`]).
    pub consolidation: Option<Consolidation>,
    /// True for a fork.
    pub forked: bool,
    /// Lattice spacing (m).
    pub dx_m: Option<f64>,
    /// Cells per smallest diameter, when both exist.
    pub cells_per_diameter: Option<f64>,
    /// Fluid time step (s).
    pub fluid_dt_s: Option<f64>,
    /// Relaxation time.
    pub tau: Option<f64>,
    /// Lattice kinematic viscosity (tau - 1/2)/3.
    pub nu_lattice: Option<f64>,
    /// Expected largest fluid speed (m/s) and where it came from.
    pub expected_velocity_m_s: Option<(f64, &'static str)>,
    /// Expected lattice Mach number u dt/dx / c_s.
    pub expected_mach: Option<f64>,
    /// Grid (cells).
    pub grid: Option<[usize; 3]>,
    /// Cell count.
    pub cells: usize,
    /// DEM step (s).
    pub dem_dt_s: Option<f64>,
    /// Rayleigh time of the smallest grain (s).
    pub rayleigh_time_s: Option<f64>,
    /// DEM step / Rayleigh time.
    pub dem_rayleigh_fraction: Option<f64>,
    /// DEM steps per fluid step.
    pub substeps: Option<u32>,
    /// Sub-grid lubrication lengths, when `lubrication = "normal"` with a fluid: the cutoff
    /// and the roughness, each in metres and in lattice spacings.
    pub lubrication: Option<LubricationLengths>,
    /// Particle count (inserted + placed, or the hint for a fork).
    pub particles: usize,
    /// Particles left after trimming, estimated at a packing fraction of 0.6.
    pub particles_after_trim: Option<usize>,
    /// True when `particles` is an estimate (fork without a hint).
    pub particles_unknown: bool,
    /// Fluid steps to `end`.
    pub fluid_steps: u64,
    /// DEM steps to `end`.
    pub dem_steps: u64,
    /// Memory estimate.
    pub memory: MemoryEstimate,
    /// Run-time estimate (s) at `speeds`.
    pub runtime_s: f64,
    /// The speeds assumed.
    pub speeds: Speeds,
    /// Simulated time (s).
    pub end_s: f64,
    /// Warnings: values allowed but likely wrong or inaccurate.
    pub warnings: Vec<String>,
}

/// The two lengths of the lubrication model, in SI and in lattice units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LubricationLengths {
    /// Cutoff gap h_c (m).
    pub cutoff_m: f64,
    /// Cutoff gap in lattice spacings.
    pub cutoff_cells: f64,
    /// Roughness, the smallest gap h_min (m).
    pub roughness_m: f64,
    /// Roughness in lattice spacings.
    pub roughness_cells: f64,
}

/// The report at the default [`Speeds`], with the particle count taken from the job.
pub fn report(spec: &JobSpec, scene: &Scene) -> CheckReport {
    report_with(spec, scene, Speeds::default(), None)
}

/// The report at the given speeds; `particle_hint` is the particle count of a fork's parent
/// (a fork's own job does not say how many grains it inherits).
pub fn report_with(
    spec: &JobSpec,
    scene: &Scene,
    speeds: Speeds,
    particle_hint: Option<usize>,
) -> CheckReport {
    let fluid = scene.fluid.as_ref();
    let units = fluid.map(|f| f.units);
    let cells = fluid.map(|f| f.cell_count()).unwrap_or(0);
    let d_min = scene.particles.as_ref().map(smallest_diameter_m);
    let expected = expected_speed(spec, scene, d_min);
    let expected_mach = match (expected, units) {
        (Some((u, _)), Some(un)) => Some(un.velocity_to_lattice(u) / CS2.sqrt()),
        _ => None,
    };
    let cpd = match (units, d_min) {
        (Some(un), Some(d)) if d.is_finite() => Some(d / un.dx_m),
        _ => None,
    };
    let mut warnings = Vec::new();
    lattice_warnings(scene, expected_mach, &mut warnings);
    body_force_warning(scene, &mut warnings);
    if let Some(n) = cpd {
        if n < 5.0 {
            warnings.push(format!(
                "{n:.1} cells per diameter: IMB drag errors exceed ~10 % below about 5-8 cells"
            ));
        }
    }
    dem_warnings(scene, &mut warnings);
    grain_warnings(scene, &mut warnings);
    let (particles, after_trim) = particle_counts(scene, particle_hint);
    let known =
        (!scene.forked || particle_hint.is_some()).then_some(after_trim.unwrap_or(particles));
    compressibility_warning(scene, known, &mut warnings);
    let consolidation = consolidation(scene, known);
    if let Some(c) = &consolidation {
        consolidation_warning(c, &mut warnings);
    }
    deposition_warnings(scene, &mut warnings);
    let squeeze = match (expected, units, scene.particles.as_ref()) {
        (Some((u, _)), Some(un), Some(p)) => Some(squeeze_density_deviation(
            un.velocity_to_lattice(u),
            un.nu_lattice(),
            0.5 * p.diameter.max_m() / un.dx_m,
        )),
        _ => None,
    };
    if let Some(sq) = squeeze {
        let limit = scene.stability.max_density_deviation;
        if sq > limit {
            warnings.push(format!(
                "a grain meeting a wall or another grain at the expected speed squeezes the fluid in the last cell of the gap to a density deviation of about {sq:.2} (9 nu u R / h^2 in lattice units, h = 1 cell), above the guard's max_density_deviation {limit}: the guard tells such a bounded squeeze from a blow-up only within its hard band [0.5, 2]; it scales as nu U R dt^2 / dx^4: a shorter dt (a lower tau, or a higher max_velocity) lowers it quadratically"
            ));
        }
    }

    let memory = memory_estimate(scene, particles);
    if let Some(avail) = memory.available.filter(|&a| memory.total() > a) {
        warnings.push(format!(
            "the job needs about {} and this machine has {} available: `lbdem run` refuses it (--force runs it anyway); coarsen the lattice or run where the memory is",
            bytes(memory.total()),
            bytes(avail)
        ));
    }

    let end = scene.end_time_s;
    let fluid_steps = units.map(|u| (end / u.dt_s).ceil() as u64).unwrap_or(0);
    let dem_steps = match (&scene.dem, units) {
        (Some(d), Some(_)) => fluid_steps.saturating_mul(d.substeps as u64),
        (Some(d), None) => (end / d.dt_s).ceil() as u64,
        _ => 0,
    };
    let fluid_time = cells as f64 * fluid_steps as f64 / (speeds.mlups * 1e6);
    // The covered cells' extra work per fluid step scales with the grains' entries.
    let coupling_time = match (fluid, cpd) {
        (Some(_), Some(c)) if scene.particles.is_some() => {
            let per_grain = speeds
                .measured
                .map_or_else(|| assumed_entries_per_grain(c), |m| m.entries_per_grain);
            particles as f64 * per_grain * fluid_steps as f64 * speeds.coupling_s_per_entry_step
        }
        _ => 0.0,
    };
    // A deposition runs mostly before trimming: its full count; a fork: the hint (post-trim).
    let dem_time = if scene.particles.is_some() {
        particles as f64 * dem_steps as f64 / speeds.particle_steps_per_s
    } else {
        0.0
    };

    CheckReport {
        name: scene.name.clone(),
        probes_m: fluid.map_or(Vec::new(), |f| f.probes_m.clone()),
        reference_probe_m: fluid
            .filter(|f| !f.probes_m.is_empty())
            .map(|f| f.reference_probe_m),
        settle_pore_pressure_pa: scene
            .deposition
            .as_ref()
            .and_then(|d| d.settle_pore_pressure_pa),
        squeeze_density: squeeze,
        consolidation,
        forked: scene.forked,
        dx_m: units.map(|u| u.dx_m),
        cells_per_diameter: cpd,
        fluid_dt_s: units.map(|u| u.dt_s),
        tau: units.map(|u| u.tau),
        nu_lattice: units.map(|u| u.nu_lattice()),
        expected_velocity_m_s: expected,
        expected_mach,
        grid: fluid.map(|f| f.grid),
        cells,
        dem_dt_s: scene.dem.map(|d| d.dt_s),
        rayleigh_time_s: scene.dem.map(|d| d.rayleigh_time_s),
        dem_rayleigh_fraction: scene.dem.map(|d| d.fraction_of_rayleigh()),
        substeps: scene.dem.filter(|_| fluid.is_some()).map(|d| d.substeps),
        lubrication: match (scene.particles.as_ref().and_then(|p| p.lubrication), units) {
            (Some(l), Some(u)) => Some(LubricationLengths {
                cutoff_m: l.cutoff_cells * u.dx_m,
                cutoff_cells: l.cutoff_cells,
                roughness_m: l.roughness_m,
                roughness_cells: l.roughness_m / u.dx_m,
            }),
            _ => None,
        },
        particles,
        particles_after_trim: after_trim,
        particles_unknown: scene.forked && particle_hint.is_none(),
        fluid_steps,
        dem_steps,
        memory,
        runtime_s: fluid_time + coupling_time + dem_time,
        speeds,
        end_s: end,
        warnings,
    }
}

/// The largest fluid speed to expect (m/s) and where the figure comes from: the job's
/// `max_velocity`, else a Poiseuille estimate from the body force u_max = F H^2 / (8 mu) over
/// the narrowest wall-bounded extent, else a settling estimate sqrt(g d |rho_p/rho_f - 1|) for
/// grains in the fluid.
fn expected_speed(
    spec: &JobSpec,
    scene: &Scene,
    d_min: Option<f64>,
) -> Option<(f64, &'static str)> {
    let (Some(f), Some(fs)) = (scene.fluid.as_ref(), spec.fluid.as_ref()) else {
        return None;
    };
    if let Some(u) = fs.max_velocity {
        return Some((u, "max_velocity"));
    }
    let fmag = norm(&f.body_force_n_m3);
    let h = (0..3)
        .filter(|&a| !scene.domain.periodic[a])
        .map(|a| scene.domain.size_m[a])
        .fold(f64::INFINITY, f64::min);
    let mu = f.units.nu_m2_s * f.units.rho_kg_m3;
    if fmag > 0.0 && h.is_finite() {
        return Some((
            fmag * h * h / (8.0 * mu),
            "Poiseuille estimate F H^2/(8 mu)",
        ));
    }
    let (Some(d), Some(p)) = (d_min, scene.particles.as_ref()) else {
        return None;
    };
    let g = gravity_magnitude(scene);
    let r = (p.materials[0].density_kg_m3 / f.units.rho_kg_m3 - 1.0).abs();
    (g > 0.0).then(|| {
        (
            (g * d * r).sqrt(),
            "settling estimate sqrt(g d |rho_p/rho_f - 1|)",
        )
    })
}

/// |v| of a vector given by components.
fn norm(v: &[f64; 3]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn gravity_magnitude(scene: &Scene) -> f64 {
    norm(&scene.domain.gravity_m_s2)
}

/// The fluid's tau and expected lattice speed against the theory's limits, the measured
/// stability map and the run's Mach limit.
fn lattice_warnings(scene: &Scene, expected_mach: Option<f64>, warnings: &mut Vec<String>) {
    let Some(f) = scene.fluid.as_ref() else {
        return;
    };
    let un = f.units;
    if f.precision == crate::scene::description::Precision::F16 {
        // Measured in tests/suite/lbm_f16.rs and docs/validation.md, "16-bit storage".
        warnings.push(
            "precision = \"f16\" keeps 11 significant bits per population: one that changes by less than half a unit in its last place per step does not change, so slow steady flows come out percents off (a Poiseuille profile at u_max = 1.8e-3 lattice units 1.8 % low, a shear wave of 64 cells decays 2.4 % off); the quick collapses' probe pressures over their first 50 ms agree with f32 to 0.01 Pa (docs/validation.md, \"16-bit storage\"); use f32 for steady flows, drag and permeability"
                .to_string(),
        );
    }
    if un.tau < 0.51 {
        warnings.push(format!(
            "tau = {:.4} is close to 1/2: BGK is marginally stable there (docs/stability.md)",
            un.tau
        ));
    }
    if un.tau > 2.0 {
        warnings.push(format!(
            "tau = {:.3} is large: halfway bounce-back walls slip by O((tau-1/2)^2/H^2) (docs/validation.md, Poiseuille flow); consider TRT or a smaller dt",
            un.tau
        ));
    }
    let Some(m) = expected_mach else {
        return;
    };
    let speed = m * CS2.sqrt();
    let trt = matches!(
        f.collision,
        crate::scene::description::Collision::Trt { .. }
    );
    let op = if trt { "TRT" } else { "BGK" };
    match measured_class(trt, un.tau, speed) {
        None => warnings.push(format!(
            "tau = {:.4} is below the measured stability map (tau >= 0.501, docs/stability.md): raise tau",
            un.tau
        )),
        Some('G') => warnings.push(format!(
            "tau = {:.4} at an expected lattice speed {speed:.3} with {op} lies where the measured stability map stops the run (docs/stability.md): lower max_velocity (smaller dt) or raise tau{}",
            un.tau,
            if trt && un.tau < 0.51 { ", or use BGK (TRT with Lambda = 3/16 grows at tau = 0.501)" } else { "" }
        )),
        Some('I') => warnings.push(format!(
            "tau = {:.4} at an expected lattice speed {speed:.3} with {op} lies where the measured stability map finds errors above 5 % in the viscous decay (docs/stability.md): raise tau or lower max_velocity{}",
            un.tau,
            if trt { ", or use BGK" } else { ", or use TRT" }
        )),
        _ => {}
    }
    if m > scene.stability.max_lattice_mach {
        warnings.push(format!(
            "expected lattice Mach {m:.3} exceeds the stability limit {} (the run will stop): raise resolution or lower dt",
            scene.stability.max_lattice_mach
        ));
    } else if m > 0.1 / CS2.sqrt() {
        warnings.push(format!(
            "expected lattice speed {:.3} exceeds 0.1 (accuracy practice, docs/stability.md)",
            m * CS2.sqrt()
        ));
    }
}

/// A body force that nothing resists: every axis periodic (no wall), no grains of the job's
/// own and no parent to inherit them from. The fluid then accelerates uniformly, u = f t / rho,
/// until the guard's Mach limit stops the run; say when that is.
fn body_force_warning(scene: &Scene, warnings: &mut Vec<String>) {
    let Some(f) = scene.fluid.as_ref() else {
        return;
    };
    let fmag = norm(&f.body_force_n_m3);
    if fmag == 0.0
        || scene.particles.is_some()
        || scene.forked
        || scene.domain.periodic != [true; 3]
    {
        return;
    }
    let accel = fmag / f.units.rho_kg_m3;
    let u_stop = f
        .units
        .velocity_to_si(scene.stability.max_lattice_mach * CS2.sqrt());
    let t_stop = u_stop / accel;
    let when = if t_stop < scene.end_time_s {
        format!(
            "the guard's Mach limit {} stops the run at about t = {} s of the {} s",
            scene.stability.max_lattice_mach,
            sig(t_stop),
            sig(scene.end_time_s)
        )
    } else {
        format!(
            "at the end time it moves at {} m/s",
            sig(accel * scene.end_time_s)
        )
    };
    warnings.push(format!(
        "a body force of {} N/m^3 in a domain periodic on every axis, with no walls and no grains: nothing resists it, so the whole fluid accelerates uniformly at f / rho = {} m/s^2 and never reaches a steady flow; {when} (make an axis a wall, or add grains)",
        sig(fmag),
        sig(accel)
    ));
}

/// `v` rounded to four decimals, or with four digits in e-notation below 1e-3 and from 1e5.
fn sig(v: f64) -> String {
    if v != 0.0 && (v.abs() < 1e-3 || v.abs() >= 1e5) {
        format!("{v:.3e}")
    } else {
        format!("{}", (v * 1e4).round() / 1e4)
    }
}

/// The DEM step against the measured map of docs/stability.md and usual practice.
fn dem_warnings(scene: &Scene, warnings: &mut Vec<String>) {
    let Some(dem) = &scene.dem else {
        return;
    };
    let fr = dem.fraction_of_rayleigh();
    if fr >= MEASURED_DEM_BLOWUP_FRACTION {
        warnings.push(format!(
            "DEM step is {fr:.2} of the Rayleigh time: the measured packing blows up from {MEASURED_DEM_BLOWUP_FRACTION} and the overlap guard stops the run (docs/stability.md): lower time_step (or raise dem_substeps) to 0.1-0.3 of it"
        ));
    } else if fr > MEASURED_DEM_STABLE_FRACTION {
        warnings.push(format!(
            "DEM step is {fr:.2} of the Rayleigh time, beyond the measured stable {MEASURED_DEM_STABLE_FRACTION} (energy drift 46 % at 1.5, docs/stability.md): lower time_step (or raise dem_substeps) to 0.1-0.3 of it"
        ));
    } else if fr > WARN_RAYLEIGH_FRACTION {
        warnings.push(format!(
            "DEM step is {fr:.2} of the Rayleigh time, above the usual 0.1-0.3 (docs/validation.md, Rayleigh time)"
        ));
    }
}

/// Grains that will not settle, not sink, or not fit their insertion region at random.
fn grain_warnings(scene: &Scene, warnings: &mut Vec<String>) {
    let Some(p) = &scene.particles else {
        return;
    };
    let g2: f64 = scene.domain.gravity_m_s2.iter().map(|x| x * x).sum();
    if g2 == 0.0 && p.insertion.is_some() {
        warnings.push("gravity is zero: inserted grains will not settle".to_string());
    }
    if let Some(f) = &scene.fluid {
        if p.materials[0].density_kg_m3 <= f.units.rho_kg_m3 {
            warnings.push(
                "grains are not denser than the fluid: they will float or stay suspended"
                    .to_string(),
            );
        }
    }
    if let Some(ins) = &p.insertion {
        let vol: f64 = (0..3).map(|a| ins.max_m[a] - ins.min_m[a]).product();
        let phi = ins.count as f64 * p.diameter.mean_volume_m3() / vol;
        if phi > 0.38 {
            warnings.push(format!(
                "insertion fills {phi:.3} of its region: above ~0.38 random sequential insertion stalls; the inserter must use a lattice with jitter"
            ));
        }
    }
}

/// Artificial compressibility (Krüger et al. 2017 §4.5; docs/accuracy.md, "Artificial
/// compressibility"): the lattice fluid's bulk modulus is K_f = rho_f c_s^2 (dx/dt)^2, a few
/// hundred Pa at coarse time steps, while the stress at the base of a grain bed as tall as the
/// tank is phi (rho_p - rho_f) g H. A dilating (contracting) bed must suck in (expel) pore
/// fluid; when K_f is not large against that stress the lattice fluid expands or compresses
/// instead and the excess pore pressure that controls the collapse (the paper's dense/loose
/// contrast) is damped. The measured threshold is [`COMPRESSIBILITY_RATIO_MIN`]; the paper's own
/// parameters (dt = 2e-5 s at dx = 40 um) give a ratio of 5.0 over its 30 mm tank.
/// The viscous squeeze film under a sphere of radius R approaching a plane at speed U through a
/// gap h carries a pressure of order 3 mu U R / h^2 (Reynolds lubrication); in lattice units,
/// with p = c_s^2 delta rho and mu = nu rho, that is a density deviation 9 nu u R / h^2. At h = 1
/// cell it is what the lattice must carry as a grain lands.
pub fn squeeze_density_deviation(u_lattice: f64, nu_lattice: f64, radius_cells: f64) -> f64 {
    9.0 * nu_lattice * u_lattice * radius_cells
}

/// How fast a grain bed's excess pore pressure diffuses away through the lattice fluid, against
/// how fast the bed moves.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Consolidation {
    /// t_c = H^2 n mu / (k K_f) (s), Terzaghi's consolidation time of a bed of height H,
    /// porosity n and permeability k in a fluid of viscosity mu and bulk modulus K_f (the
    /// skeleton taken rigid beside the lattice fluid).
    pub time_s: f64,
    /// sqrt(H / g) (s), the time scale of a column's collapse.
    pub fall_time_s: f64,
    /// H: the tank's height along gravity (m), an upper bound of the bed's.
    pub height_m: f64,
    /// k: Kozeny-Carman, d^2 n^3 / (180 (1 - n)^2) at n = 0.4 (m^2).
    pub permeability_m2: f64,
    /// K_f = rho c_s^2 (dx/dt)^2 of the lattice fluid (Pa).
    pub bulk_modulus_pa: f64,
}

/// [`Consolidation`] for a job whose grains make a bed (as [`compressibility_warning`]) in a
/// fluid under gravity; None otherwise.
fn consolidation(scene: &Scene, particles: Option<usize>) -> Option<Consolidation> {
    let (f, p) = (scene.fluid.as_ref()?, scene.particles.as_ref()?);
    let g = gravity_magnitude(scene);
    let axis = bed_axis(scene, particles)?;
    let d = p.diameter.max_m();
    let n = 1.0 - ASSUMED_SETTLED_PACKING;
    let h = scene.domain.size_m[axis];
    let k = d * d * n.powi(3) / (180.0 * (1.0 - n).powi(2));
    let k_f = f.units.bulk_modulus_pa();
    let mu = f.units.rho_kg_m3 * f.units.nu_m2_s;
    Some(Consolidation {
        time_s: h * h * n * mu / (k * k_f),
        fall_time_s: (h / g).sqrt(),
        height_m: h,
        permeability_m2: k,
        bulk_modulus_pa: k_f,
    })
}

/// Consolidation time over fall time above which `check` warns. Every ratio measured, 7.1, 3.2
/// and 1.8 on the quick collapses (docs/accuracy.md, "The lattice fluid's stiffness"), still
/// moved the pore pressure with K_f; below 1 the pressure diffuses faster than the column falls,
/// as in water (about 1e-5 for the paper's grains).
pub const CONSOLIDATION_RATIO_MAX: f64 = 1.0;

/// The warning of a bed whose excess pore pressure the lattice fluid's compressibility sets.
fn consolidation_warning(c: &Consolidation, warnings: &mut Vec<String>) {
    let ratio = c.time_s / c.fall_time_s;
    if ratio > CONSOLIDATION_RATIO_MAX {
        warnings.push(format!(
            "the bed's consolidation time H^2 n mu / (k K_f) = {:.3} s is {ratio:.1} times its fall time sqrt(H/g): pore pressure diffuses slower than the column moves, so the lattice fluid's compressibility (K_f = {:.0} Pa) sets it; measured on the quick collapses (docs/accuracy.md, \"The lattice fluid's stiffness\"), from K_f = 12 to 48 kPa (ratio 7.1 to 1.8) the dense column's mean suction over 0-0.4 s grew from -24.7 to -30.6 Pa (over 0-20 ms from -23 to -50 Pa) and its front at 0.2 s moved back 3.7 %; K_f grows as (dx/dt)^2 (a lower tau or a higher max_velocity)",
            c.time_s, c.bulk_modulus_pa
        ));
    }
}

/// The axis gravity mostly acts along, when the job's grains make a bed on a wall across it
/// (gravity non-zero, the axis not periodic, at least one grain layer over the floor at a
/// packing fraction of 0.6; `particles`: the count, when known).
fn bed_axis(scene: &Scene, particles: Option<usize>) -> Option<usize> {
    let p = scene.particles.as_ref()?;
    let axis = (0..3)
        .max_by(|&a, &b| {
            scene.domain.gravity_m_s2[a]
                .abs()
                .total_cmp(&scene.domain.gravity_m_s2[b].abs())
        })
        .unwrap_or(1);
    let d = p.diameter.max_m();
    let floor: f64 = (0..3)
        .filter(|&a| a != axis)
        .map(|a| scene.domain.size_m[a])
        .product();
    let grain = std::f64::consts::PI / 6.0 * d * d * d;
    let bed = particles.is_none_or(|n| n as f64 * grain >= 0.6 * floor * d);
    (gravity_magnitude(scene) > 0.0 && !scene.domain.periodic[axis] && bed).then_some(axis)
}

/// The bed-compressibility warning: only for a job whose grains make a bed, at least one grain
/// layer over the floor at a packing fraction of 0.6 (`particles`: the count, when known).
fn compressibility_warning(scene: &Scene, particles: Option<usize>, warnings: &mut Vec<String>) {
    let (Some(f), Some(p)) = (scene.fluid.as_ref(), scene.particles.as_ref()) else {
        return;
    };
    let g = gravity_magnitude(scene);
    let drho = p.materials[0].density_kg_m3 - f.units.rho_kg_m3;
    if let (Some(axis), true) = (bed_axis(scene, particles), drho > 0.0) {
        // A settled bed, phi = 0.6.
        let sigma = 0.6 * drho * g * scene.domain.size_m[axis];
        let k_f = f.units.bulk_modulus_pa();
        if k_f < COMPRESSIBILITY_RATIO_MIN * sigma {
            warnings.push(format!(
                "the lattice fluid's bulk modulus rho c_s^2 (dx/dt)^2 = {k_f:.0} Pa is only {:.1} times the buoyant stress under a bed as tall as the tank ({sigma:.0} Pa): dilation and contraction will compress the fluid instead of driving pore pressure, damping the pore-pressure feedback; shorten dt to {:.2e} s or less (raise max_velocity, or lower tau) for {COMPRESSIBILITY_RATIO_MIN}x",
                k_f / sigma,
                f.units.dx_m / (COMPRESSIBILITY_RATIO_MIN * sigma / (f.units.rho_kg_m3 * CS2)).sqrt()
            ));
        }
    }
}

/// Trimming without a settling criterion, and probes a grain may cover.
fn deposition_warnings(scene: &Scene, warnings: &mut Vec<String>) {
    if let Some(dep) = &scene.deposition {
        if dep.trim_above_m.is_some() && dep.settle_kinetic_energy_j.is_none() {
            warnings.push("trim_above without time.settle_kinetic_energy: trimming happens only at the end time".to_string());
        }
    }
    let (Some(f), Some(ins)) = (
        scene.fluid.as_ref(),
        scene.particles.as_ref().and_then(|p| p.insertion.as_ref()),
    ) else {
        return;
    };
    for (i, p) in f.probes_m.iter().enumerate() {
        if (0..3).all(|a| p[a] >= ins.min_m[a] && p[a] <= ins.max_m[a]) {
            warnings.push(format!(
                "probe {i} lies in the insertion region: it may be covered by a grain"
            ));
        }
    }
}

/// The particles the run advances (inserted and placed, or `hint` for a fork) and, when the
/// job trims, an estimate of those left after trimming at [`ASSUMED_SETTLED_PACKING`].
fn particle_counts(scene: &Scene, hint: Option<usize>) -> (usize, Option<usize>) {
    let (mut particles, mut after_trim) = (0usize, None);
    if let Some(p) = &scene.particles {
        particles = p.placed.len() + p.insertion.as_ref().map(|i| i.count).unwrap_or(0);
        if let (Some(ins), Some(t)) = (
            &p.insertion,
            scene.deposition.as_ref().and_then(|d| d.trim_above_m),
        ) {
            let area = (ins.max_m[0] - ins.min_m[0]) * (ins.max_m[2] - ins.min_m[2]);
            let keep = ASSUMED_SETTLED_PACKING * area * (t - ins.min_m[1]).max(0.0)
                / p.diameter.mean_volume_m3();
            after_trim = Some((keep as usize).min(ins.count) + p.placed.len());
        }
    }
    (hint.unwrap_or(particles), after_trim)
}

/// Memory of the lattice and of `particles` grains.
fn memory_estimate(scene: &Scene, particles: usize) -> MemoryEstimate {
    let cpd = scene
        .fluid
        .as_ref()
        .zip(scene.particles.as_ref())
        .map(|(f, p)| p.diameter.max_m() / f.units.dx_m);
    MemoryEstimate {
        parts: crate::sim::memory_parts(
            scene
                .fluid
                .as_ref()
                .map(|f| (f.cell_count(), f.precision.bytes())),
            cpd,
            particles as u64,
        ),
        available: crate::run::folder::available_memory_bytes(),
    }
}

fn bytes(b: u64) -> String {
    let b = b as f64;
    if b >= 1024.0 * 1024.0 * 1024.0 {
        format!("{:.2} GiB", b / (1024.0 * 1024.0 * 1024.0))
    } else if b >= 1024.0 * 1024.0 {
        format!("{:.1} MiB", b / (1024.0 * 1024.0))
    } else {
        format!("{:.1} KiB", b / 1024.0)
    }
}

fn duration(s: f64) -> String {
    if s < 120.0 {
        format!("{s:.0} s")
    } else if s < 7200.0 {
        format!("{:.1} min", s / 60.0)
    } else if s < 3.0 * 86400.0 {
        format!("{:.1} h", s / 3600.0)
    } else {
        format!("{:.1} days", s / 86400.0)
    }
}

impl fmt::Display for CheckReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut rows: Vec<(String, String)> = Vec::new();
        let mut row = |k: &str, v: String| rows.push((k.to_string(), v));
        row(
            "job",
            format!("{}{}", self.name, if self.forked { " (fork)" } else { "" }),
        );
        row("simulated time", format!("{} s", self.end_s));
        match (self.dx_m, self.fluid_dt_s, self.tau) {
            (Some(dx), Some(dt), Some(tau)) => {
                row("dx", format!("{dx:.4e} m"));
                if let Some(n) = self.cells_per_diameter {
                    row("cells per diameter", format!("{n:.2}"));
                }
                row("fluid dt", format!("{dt:.4e} s"));
                row("tau", format!("{tau:.5}"));
                row(
                    "lattice viscosity",
                    format!("{:.5}", self.nu_lattice.unwrap_or(0.0)),
                );
                match (self.expected_velocity_m_s, self.expected_mach) {
                    (Some((u, src)), Some(m)) => {
                        row("expected max speed", format!("{u:.4} m/s ({src})"));
                        row(
                            "expected lattice Mach",
                            format!("{m:.4} (lattice speed {:.4})", m * CS2.sqrt()),
                        );
                    }
                    _ => row(
                        "expected lattice Mach",
                        "n/a (give fluid.max_velocity)".to_string(),
                    ),
                }
                if let Some(g) = self.grid {
                    row("grid", format!("{} x {} x {}", g[0], g[1], g[2]));
                }
                row(
                    "cells",
                    format!("{} ({:.3e})", self.cells, self.cells as f64),
                );
                row("fluid steps", format!("{}", self.fluid_steps));
            }
            _ => row("fluid", "none (dry job: no lattice)".to_string()),
        }
        match (self.dem_dt_s, self.rayleigh_time_s) {
            (Some(dt), Some(tr)) => {
                row("DEM dt", format!("{dt:.4e} s"));
                row("Rayleigh time", format!("{tr:.4e} s"));
                row(
                    "DEM dt / Rayleigh time",
                    format!("{:.3}", self.dem_rayleigh_fraction.unwrap_or(0.0)),
                );
                if let Some(n) = self.substeps {
                    row("DEM sub-steps per fluid step", format!("{n}"));
                }
                row("DEM steps", format!("{}", self.dem_steps));
                if let Some(l) = self.lubrication {
                    row(
                        "lubrication cutoff",
                        format!(
                            "{:.4e} m ({:.3} lattice spacings)",
                            l.cutoff_m, l.cutoff_cells
                        ),
                    );
                    row(
                        "lubrication roughness",
                        format!(
                            "{:.4e} m ({:.4} lattice spacings)",
                            l.roughness_m, l.roughness_cells
                        ),
                    );
                }
                let p = if self.particles_unknown {
                    "from the parent run (count unknown here)".to_string()
                } else {
                    format!("{}", self.particles)
                };
                row("particles", p);
                if let Some(n) = self.particles_after_trim {
                    row(
                        "particles after trim",
                        format!("~{n} (at packing {ASSUMED_SETTLED_PACKING})"),
                    );
                }
            }
            _ => row("particles", "none (fluid-only job: no DEM)".to_string()),
        }
        for (i, p) in self.probes_m.iter().enumerate() {
            row(
                &format!("probe {i}"),
                format!(
                    "({:.2}, {:.2}, {:.2}) mm, fluid nodes only",
                    p[0] * 1e3,
                    p[1] * 1e3,
                    p[2] * 1e3
                ),
            );
        }
        if let Some(p) = self.reference_probe_m {
            row(
                "reference probe",
                format!(
                    "({:.2}, {:.2}, {:.2}) mm (excess pore pressure is against it)",
                    p[0] * 1e3,
                    p[1] * 1e3,
                    p[2] * 1e3
                ),
            );
        }
        if let Some(pa) = self.settle_pore_pressure_pa {
            row(
                "settled when",
                format!("|excess pore pressure| < {pa} Pa at every probe, and the kinetic energy"),
            );
        }
        if let Some(c) = &self.consolidation {
            row(
                "consolidation time (estimate)",
                format!(
                    "{:.3} s = H^2 n mu / (k K_f) (H {:.1} mm the tank, n 0.4, Kozeny-Carman k {:.2e} m^2, K_f {:.0} Pa) against the fall time sqrt(H/g) {:.3} s: ratio {:.1}",
                    c.time_s,
                    c.height_m * 1e3,
                    c.permeability_m2,
                    c.bulk_modulus_pa,
                    c.fall_time_s,
                    c.time_s / c.fall_time_s
                ),
            );
        }
        if let Some(sq) = self.squeeze_density {
            row(
                "squeeze-film density (estimate)",
                format!("{sq:.3} (lattice density deviation, grain one cell from a wall at the expected speed)"),
            );
        }
        let m = &self.memory.parts;
        row("memory: distributions", bytes(m.distributions));
        row(
            "memory: covered cells",
            format!(
                "{} (estimate: a sphere of d + 2 cells per grain)",
                bytes(m.covered_cells)
            ),
        );
        row("memory: particles, contacts", bytes(m.particles));
        row("memory: buffers", bytes(m.buffers));
        row("memory: total", bytes(m.total()));
        if let Some(a) = self.memory.available {
            row("memory: available now", bytes(a));
        }
        let sp = &self.speeds;
        let at = format!(
            "{:.0} MLUPS plain, {:.2e} particle-steps/s, {:.0} ns per covered-cell entry and fluid step",
            sp.mlups,
            sp.particle_steps_per_s,
            1e9 * sp.coupling_s_per_entry_step
        );
        row(
            "run time estimate",
            match sp.measured {
                Some(m) => format!(
                    "{} (measured here now on {} thread{}: {at}, {:.1} entries per grain; a column of {} grains at {:.3} cells per diameter)",
                    duration(self.runtime_s),
                    m.threads,
                    if m.threads == 1 { "" } else { "s" },
                    m.entries_per_grain,
                    m.grains,
                    m.cells_per_diameter
                ),
                None => format!("{} (assumed, not measured: {at})", duration(self.runtime_s)),
            },
        );
        let w = rows.iter().map(|(k, _)| k.len()).max().unwrap_or(0);
        for (k, v) in &rows {
            writeln!(f, "  {k:<w$}  {v}")?;
        }
        if self.warnings.is_empty() {
            writeln!(f, "  no warnings")?;
        } else {
            for wmsg in &self.warnings {
                writeln!(f, "  warning: {wmsg}")?;
            }
        }
        Ok(())
    }
}

/// Particles a scene starts the run with: after trimming when it trims, else inserted + placed.
pub fn estimated_particles(spec: &JobSpec, scene: &Scene) -> usize {
    let r = report_with(spec, scene, Speeds::default(), None);
    r.particles_after_trim.unwrap_or(r.particles)
}

/// `lbdem check JOB`: load the job, merge it with its parent jobs, build the scene and report.
/// For a fork whose lineage is all job files, the particle count is the root's estimate.
pub fn report_job(
    path: impl AsRef<std::path::Path>,
    speeds: Speeds,
) -> Result<CheckReport, crate::job::error::JobError> {
    let (merged, lineage) = crate::job::resolve::load_merged(path)?;
    let scene = merged.to_scene()?;
    let hint = if merged.is_fork() && lineage.root_start.is_none() {
        let root = &lineage.jobs[0];
        Some(estimated_particles(root, &root.to_scene()?))
    } else {
        None
    };
    Ok(report_with(&merged, &scene, speeds, hint))
}
