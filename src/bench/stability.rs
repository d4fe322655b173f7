//! `lbdem bench stability`: measured stability maps (docs/stability.md).
//!
//! **Fluid** (`lbdem bench stability fluid`): for each relaxation time tau, lattice speed U0 and
//! collision operator (BGK, TRT with Lambda = 3/16) two periodic flows with a known viscous
//! decay are run with the guard [`Fluid::check_stability`] at its default limits
//! ([`StabilityLimits::default`]: density in [0.5, 2], |u| <= 0.3):
//! - a 2-D Taylor-Green vortex on an N x N x 1 lattice, u = U0 (-cos kx sin ky, sin kx cos ky),
//!   with its pressure p = -U0^2/4 (cos 2kx + cos 2ky) in the initial density; its kinetic energy
//!   decays as exp(-4 nu k^2 t) (docs/validation.md, "Decaying shear wave and Taylor-Green vortex": velocity decay exp(-2 nu k^2 t));
//! - a parallel double shear layer on a 2 x 2N x 1 lattice, u_x = U0 tanh((y - L/4)/w) below
//!   L/2 and U0 tanh((3L/4 - y)/w) above (Minion & Brown 1997's profile, without their
//!   perturbation so that the exact solution is 1-D viscous diffusion), w = 2 cells. Its exact
//!   kinetic energy is the sum over the Fourier modes m of the sampled profile of
//!   |a_m|^2 exp(-2 nu k_m^2 t).
//!
//! The decay rate of the kinetic energy is measured between t1 = T/4 and T, T = one e-folding
//! time of the slowest mode (clamped to [`FluidArgs::min_steps`], [`FluidArgs::max_steps`]),
//! and compared with the exact rate over the same interval. A case is **S**table when the
//! rate's relative error is below 5 %, **I**naccurate when the run stayed finite but the error is
//! 5 % or more, and stopped by the **G**uard when `check_stability` failed (its step and message
//! are recorded). The guard runs every `guard_every` steps and before every sample of the kinetic
//! energy, so no sample is taken from a state the guard has not passed; every sample is checked
//! to be finite and a non-finite one that passed the guard is counted in `escaped`, which must
//! be zero.
//!
//! **DEM** (`lbdem bench stability dem`): a packing of paper grains (d = 0.8 mm, rho = 2500,
//! nu = 0.24) with a softened modulus (E = 1e7 Pa by default, so settling takes seconds; the
//! results are in units of the Rayleigh time, which scales out the modulus) is settled with
//! e = 0.65 and mu = 0 under gravity; then every grain gets a random velocity of up to `v0`
//! per component and the packing is run elastic and frictionless (e = 1, mu = 0) for a fixed
//! simulated time at dt = f dt_R. Recorded: drift of the total energy (kinetic + Hertz normal
//! elastic + gravitational) relative to the injected kinetic energy, the largest overlap over
//! the smaller radius, and where the overlap guard at the job default 0.05 stops the run
//! (the [`DemError`] message); a second pass with the guard at 1.0 (off in practice) shows what
//! the guard prevented.
//!
//! The measured maps are in docs/stability.md; `lbdem check` encodes their boundary
//! (src/job/check.rs).

use crate::bench::BenchError;
use std::f64::consts::PI;
use std::io::Write;
use std::path::Path;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};

use crate::dem::{critical_time_step_s, Dem, DemDomain, DemError, DemParams, Material};
use crate::lbm::{
    Collision, Fluid, FluidParams, Grid, PartialSolid, Precision, StabilityLimits,
    TRT_MAGIC_DEFAULT,
};
use crate::scene::insert::{insert_random, Diameter, InsertSpec};

/// Threshold between stable and inaccurate: relative error of the kinetic-energy decay rate.
pub const ACCURACY_THRESHOLD: f64 = 0.05;

/// Arguments of `lbdem bench stability`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Which map.
    #[command(subcommand)]
    pub which: Which,
}

/// The two maps.
#[derive(clap::Subcommand, Debug, Clone)]
pub enum Which {
    /// tau x lattice speed, BGK and TRT, Taylor-Green vortex and double shear layer.
    Fluid(FluidArgs),
    /// DEM time step in Rayleigh times on a settled packing.
    Dem(DemArgs),
}

/// Arguments of the fluid map.
#[derive(clap::Args, Debug, Clone)]
pub struct FluidArgs {
    /// Relaxation times.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0.501,0.51,0.55,0.6,0.8,1.0,1.5"
    )]
    pub tau: Vec<f64>,
    /// Peak lattice speeds U0.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0.01,0.05,0.1,0.2,0.3,0.4"
    )]
    pub speed: Vec<f64>,
    /// Cells per wavelength of the vortex (the shear layer's period is twice this).
    #[arg(long, default_value_t = 32)]
    pub n: usize,
    /// Fewest steps per case.
    #[arg(long, default_value_t = 200)]
    pub min_steps: u64,
    /// Most steps per case.
    #[arg(long, default_value_t = 4000)]
    pub max_steps: u64,
    /// Steps between guard checks (the runner's default is 100).
    #[arg(long, default_value_t = 10)]
    pub guard_every: u64,
    /// Storage precision: f32 or f64.
    #[arg(long, default_value = "f32")]
    pub precision: String,
}

/// Arguments of the DEM map.
#[derive(clap::Args, Debug, Clone)]
pub struct DemArgs {
    /// Time steps as fractions of the Rayleigh time.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0.05,0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,1.0"
    )]
    pub fraction: Vec<f64>,
    /// Grains in the packing.
    #[arg(long, default_value_t = 400)]
    pub grains: usize,
    /// Young's modulus of the softened grains (Pa).
    #[arg(long, default_value_t = 1e7)]
    pub youngs_modulus: f64,
    /// Simulated time of each case, in Rayleigh times.
    #[arg(long, default_value_t = 200.0)]
    pub duration_rayleigh: f64,
    /// Largest random velocity component given to each grain (m/s).
    #[arg(long, default_value_t = 0.05)]
    pub v0: f64,
    /// Overlap guard (fraction of the smaller radius); the job default is 0.05.
    #[arg(long, default_value_t = 0.05)]
    pub max_overlap_fraction: f64,
}

/// The two test flows of the fluid map.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flow {
    /// 2-D Taylor-Green vortex.
    TaylorGreen,
    /// Parallel double shear layer.
    ShearLayer,
}

impl Flow {
    /// Short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Flow::TaylorGreen => "taylor-green",
            Flow::ShearLayer => "shear-layer",
        }
    }
}

/// How a case ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Class {
    /// Finite, decay rate within 5 %.
    Stable,
    /// Finite, decay rate off by 5 % or more.
    Inaccurate,
    /// Stopped by the guard at `step` with `message`.
    Guard {
        /// Fluid step at which the guard failed.
        step: u64,
        /// The guard's message.
        message: String,
    },
}

impl Class {
    /// The map letter S, I or G.
    pub fn letter(&self) -> char {
        match self {
            Class::Stable => 'S',
            Class::Inaccurate => 'I',
            Class::Guard { .. } => 'G',
        }
    }
}

/// One fluid case's measurement.
#[derive(Clone, Debug, PartialEq)]
pub struct FluidCase {
    /// Flow.
    pub flow: Flow,
    /// True for TRT.
    pub trt: bool,
    /// Relaxation time.
    pub tau: f64,
    /// Initial peak lattice speed.
    pub speed: f64,
    /// Steps planned.
    pub steps: u64,
    /// Measured decay rate of the kinetic energy (per step); NaN when stopped.
    pub rate: f64,
    /// Exact decay rate over the same interval.
    pub rate_exact: f64,
    /// Relative error of the rate; NaN when stopped.
    pub error: f64,
    /// Largest |u| seen in a sample.
    pub max_speed: f64,
    /// Largest |rho - 1| seen in a sample.
    pub max_density_deviation: f64,
    /// Samples that were non-finite although the guard had passed (must be 0).
    pub escaped: u32,
    /// Result.
    pub class: Class,
}

/// Kinetic energy sum 1/2 |u|^2, largest |u|, largest |rho - 1|, and whether all were finite.
fn sample(
    fluid: &Fluid,
    p: &FluidParams,
    rho: &mut [f64],
    u: &mut [[f64; 3]],
) -> (f64, f64, f64, bool) {
    fluid.macroscopic(p, rho, u);
    let (mut ke, mut umax, mut dmax) = (0.0, 0.0f64, 0.0f64);
    for (r, v) in rho.iter().zip(u.iter()) {
        let s2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
        ke += 0.5 * s2;
        umax = umax.max(s2.sqrt());
        dmax = dmax.max((r - 1.0).abs());
    }
    (ke, umax, dmax, ke.is_finite() && umax.is_finite())
}

/// Shear-layer profile u_x(y) at cell centre y + 1/2 of a period `ny`, width `w` cells.
fn shear_profile(y: usize, ny: usize, w: f64, u0: f64) -> f64 {
    let yc = y as f64 + 0.5;
    let l = ny as f64;
    if yc <= 0.5 * l {
        u0 * ((yc - 0.25 * l) / w).tanh()
    } else {
        u0 * ((0.75 * l - yc) / w).tanh()
    }
}

/// Exact kinetic energy of the diffusing sampled profile at time t: sum |a_m|^2 exp(-2 nu k_m^2 t)
/// over the discrete Fourier modes (m and -m folded; Nyquist once).
fn shear_energy_exact(coeffs: &[(f64, f64)], nu: f64, t: f64) -> f64 {
    coeffs
        .iter()
        .map(|&(k, a2)| a2 * (-2.0 * nu * k * k * t).exp())
        .sum()
}

/// How a fluid case is run: lattice size, precision, step range and guard interval.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CaseRun {
    /// Cells per vortex wavelength (shear-layer period 2n).
    pub n: usize,
    /// Storage precision.
    pub precision: Precision,
    /// Fewest and most steps.
    pub steps_range: (u64, u64),
    /// Steps between guard checks.
    pub guard_every: u64,
}

/// The lattice of a fluid case, the squared Fourier amplitudes of its initial profile (shear
/// layer only) and the decay rate of its slowest mode.
fn fluid_case_grid(flow: Flow, n: usize, speed: f64, nu: f64) -> (Grid, Vec<(f64, f64)>, f64) {
    match flow {
        Flow::TaylorGreen => {
            let k = 2.0 * PI / n as f64;
            (
                Grid {
                    n: [n, n, 1],
                    periodic: [true; 3],
                },
                Vec::new(),
                4.0 * nu * k * k,
            )
        }
        Flow::ShearLayer => {
            let ny = 2 * n;
            let prof: Vec<f64> = (0..ny).map(|y| shear_profile(y, ny, 2.0, speed)).collect();
            // Discrete Fourier transform of the sampled profile (ny <= a few hundred: O(ny^2)).
            let mut coeffs = Vec::new();
            for m in 0..=ny / 2 {
                let (mut re, mut im) = (0.0, 0.0);
                for (j, v) in prof.iter().enumerate() {
                    let ph = 2.0 * PI * (m * j) as f64 / ny as f64;
                    re += v * ph.cos();
                    im -= v * ph.sin();
                }
                let mut a2 = (re * re + im * im) / (ny * ny) as f64;
                if m != 0 && m != ny / 2 {
                    a2 *= 2.0;
                }
                coeffs.push((2.0 * PI * m as f64 / ny as f64, a2));
            }
            let k1 = 2.0 * PI / ny as f64;
            (
                Grid {
                    n: [2, ny, 1],
                    periodic: [true; 3],
                },
                coeffs,
                2.0 * nu * k1 * k1,
            )
        }
    }
}

/// The initial field of a fluid case: the Taylor-Green vortex with its pressure, or the shear
/// layer's profile, at equilibrium.
fn set_initial_field(fluid: &mut Fluid, flow: Flow, n: usize, speed: f64) {
    let k = 2.0 * PI / n as f64;
    let pos = |i: usize| (i as f64 + 0.5) * k;
    fluid.set_equilibrium(|[x, y, _]| match flow {
        Flow::TaylorGreen => {
            let pr = -speed * speed / 4.0 * ((2.0 * pos(x)).cos() + (2.0 * pos(y)).cos());
            (
                1.0 + 3.0 * pr,
                [
                    -speed * pos(x).cos() * pos(y).sin(),
                    speed * pos(x).sin() * pos(y).cos(),
                    0.0,
                ],
            )
        }
        Flow::ShearLayer => (1.0, [shear_profile(y, 2 * n, 2.0, speed), 0.0, 0.0]),
    });
}

/// Runs one fluid case (see the module docs).
pub fn fluid_case(flow: Flow, trt: bool, tau: f64, speed: f64, run: &CaseRun) -> FluidCase {
    let CaseRun {
        n,
        precision,
        steps_range,
        guard_every,
    } = *run;
    let collision = if trt {
        Collision::Trt {
            magic: TRT_MAGIC_DEFAULT,
        }
    } else {
        Collision::Bgk
    };
    let params = FluidParams {
        collision,
        ..FluidParams::bgk(tau)
    };
    let nu = params.nu();
    let limits = StabilityLimits::default();
    let (grid, coeffs, slow_rate) = fluid_case_grid(flow, n, speed, nu);
    let steps = ((1.0 / slow_rate).ceil() as u64).clamp(steps_range.0, steps_range.1);
    let t1 = steps / 4;
    let rate_exact = match flow {
        Flow::TaylorGreen => slow_rate,
        Flow::ShearLayer => {
            let e1 = shear_energy_exact(&coeffs, nu, t1 as f64);
            let e2 = shear_energy_exact(&coeffs, nu, steps as f64);
            (e1 / e2).ln() / (steps - t1) as f64
        }
    };
    let mut fluid = match Fluid::new(grid, precision) {
        Ok(f) => f,
        Err(e) => {
            return FluidCase {
                flow,
                trt,
                tau,
                speed,
                steps,
                rate: f64::NAN,
                rate_exact,
                error: f64::NAN,
                max_speed: 0.0,
                max_density_deviation: 0.0,
                escaped: 0,
                class: Class::Guard {
                    step: 0,
                    message: e.to_string(),
                },
            }
        }
    };
    set_initial_field(&mut fluid, flow, n, speed);
    let cells = grid.cells();
    let mut rho = vec![0.0; cells];
    let mut u = vec![[0.0; 3]; cells];
    let mut psm = PartialSolid::new();
    let (mut max_speed, mut max_dev, mut escaped) = (0.0f64, 0.0f64, 0u32);
    let mut e1 = f64::NAN;
    let mut class = None;
    let guard_every = guard_every.max(1);
    for s in 0..=steps {
        let sample_now = s == t1 || s == steps;
        if s % guard_every == 0 || sample_now {
            // The guard runs before any sample is taken.
            if let Err(e) = fluid.check_stability(&params, &limits) {
                class = Some(Class::Guard {
                    step: e.step,
                    message: e.to_string(),
                });
                break;
            }
            let (ke, um, dm, finite) = sample(&fluid, &params, &mut rho, &mut u);
            if !finite {
                escaped += 1;
            }
            max_speed = max_speed.max(um);
            max_dev = max_dev.max(dm);
            if s == t1 {
                e1 = ke;
            }
            if s == steps {
                let rate = (e1 / ke).ln() / (steps - t1) as f64;
                let error = (rate - rate_exact).abs() / rate_exact;
                let class = if error < ACCURACY_THRESHOLD {
                    Class::Stable
                } else {
                    Class::Inaccurate
                };
                return FluidCase {
                    flow,
                    trt,
                    tau,
                    speed,
                    steps,
                    rate,
                    rate_exact,
                    error,
                    max_speed,
                    max_density_deviation: max_dev,
                    escaped,
                    class,
                };
            }
        }
        fluid.step(&params, &mut psm);
    }
    FluidCase {
        flow,
        trt,
        tau,
        speed,
        steps,
        rate: f64::NAN,
        rate_exact,
        error: f64::NAN,
        max_speed,
        max_density_deviation: max_dev,
        escaped,
        class: class.unwrap_or(Class::Guard {
            step: 0,
            message: "not reached".into(),
        }),
    }
}

/// One DEM case's measurement.
#[derive(Clone, Debug, PartialEq)]
pub struct DemCase {
    /// dt / dt_R.
    pub fraction: f64,
    /// dt (s).
    pub dt_s: f64,
    /// Steps planned.
    pub steps: u64,
    /// (E_end - E_0) / KE_0 at the end of the run (or where it stopped, unguarded pass).
    pub drift: f64,
    /// Largest |E - E_0| / KE_0 over the run (unguarded pass).
    pub max_abs_drift: f64,
    /// Largest particle-particle or particle-wall overlap over the smaller radius (unguarded).
    pub max_overlap: f64,
    /// First step whose overlap exceeded the guard limit in the unguarded pass.
    pub first_over_limit: Option<u64>,
    /// The guarded pass: `None` when it ran to the end, else the DEM guard's error.
    pub guard: Option<DemError>,
    /// The unguarded pass stopped (non-finite or overlap > 1 radius).
    pub unguarded_error: Option<DemError>,
}

/// Largest overlap over the smaller radius, from the contact list and the active walls.
fn max_overlap_fraction(dem: &Dem) -> f64 {
    let p = &dem.particles;
    let mut m = 0.0f64;
    for c in &dem.contacts.pairs {
        let (i, j) = (c.i as usize, c.j as usize);
        let d = crate::dem::min_image(p.pos[j] - p.pos[i], dem.domain.size_m, dem.domain.periodic)
            .norm();
        let delta = p.radius[i] + p.radius[j] - d;
        m = m.max(delta / p.radius[i].min(p.radius[j]));
    }
    for k in 0..p.len() {
        for w in dem.walls.iter().filter(|w| w.active) {
            let delta = p.radius[k] - (p.pos[k] - w.point).dot(&w.normal);
            m = m.max(delta / p.radius[k]);
        }
    }
    m
}

/// Total energy: kinetic + Hertz normal elastic + gravitational (J).
fn total_energy_j(dem: &Dem, params: &DemParams) -> f64 {
    let p = &dem.particles;
    let mut pot = 0.0;
    for k in 0..p.len() {
        pot -= p.mass[k] * params.gravity_m_s2.dot(&p.pos[k]);
    }
    dem.kinetic_energy_j() + dem.normal_elastic_energy_j(params) + pot
}

/// The paper's grain (Table 1) with the given modulus, restitution and friction.
fn grain(youngs_modulus_pa: f64, restitution: f64, friction: f64) -> Material {
    Material {
        density_kg_m3: 2500.0,
        youngs_modulus_pa,
        poisson_ratio: 0.24,
        restitution,
        friction,
    }
}

/// A frictionless packing of `n` paper grains settled under gravity in an 8 x 8 mm footprint
/// (periodic x and z, floor and ceiling walls), with modulus `youngs_modulus_pa`, e = 0.65,
/// dt = 0.2 dt_R, for 0.2 s. Deterministic.
pub fn settled_frictionless_packing(n: usize, youngs_modulus_pa: f64) -> Result<Dem, DemError> {
    let d = 0.8e-3;
    let foot = [8e-3, 8e-3];
    let height = n as f64 * PI / 6.0 * d * d * d / (0.25 * foot[0] * foot[1]);
    let domain = DemDomain {
        size_m: [foot[0], height + 2.0 * d, foot[1]],
        periodic: [true, false, true],
    };
    let spec = InsertSpec {
        count: n,
        diameter: Diameter::Mono(d),
        region_min_m: Vector3::zeros(),
        region_max_m: Vector3::new(foot[0], height, foot[1]),
        density_kg_m3: 2500.0,
        material: 0,
        seed: 11,
        first_id: 0,
        max_attempts_per_grain: 1_000_000,
    };
    let parts =
        insert_random(&spec, &domain, &[]).map_err(|e| DemError::InvalidParams(e.to_string()))?;
    let mut dem = Dem::new(domain, parts, vec![]);
    let mut p = DemParams {
        dt_s: 0.0,
        gravity_m_s2: Vector3::new(0.0, -9.81, 0.0),
        fluid_density_kg_m3: 0.0,
        materials: vec![grain(youngs_modulus_pa, 0.65, 0.0)],
        skin_m: 0.1 * d,
        max_overlap_fraction: 0.2,
        lubrication: None,
    };
    p.dt_s = 0.2 * critical_time_step_s(&dem.particles, &p.materials);
    dem.step(&p, (0.2 / p.dt_s).ceil() as usize)?;
    Ok(dem)
}

/// Runs one DEM case from `packing` (see the module docs).
pub fn dem_case(packing: &Dem, args: &DemArgs, fraction: f64) -> DemCase {
    let mat = grain(args.youngs_modulus, 1.0, 0.0);
    let dt_r = critical_time_step_s(&packing.particles, std::slice::from_ref(&mat));
    let dt_s = fraction * dt_r;
    let steps = (args.duration_rayleigh / fraction).ceil() as u64;
    let mut start = packing.clone();
    // Count steps from the start of the case, so the guard's step is the case's step.
    start.step_count = 0;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    for v in start.particles.vel.iter_mut() {
        *v = Vector3::new(
            rng.random_range(-args.v0..=args.v0),
            rng.random_range(-args.v0..=args.v0),
            rng.random_range(-args.v0..=args.v0),
        );
    }
    let params = |limit: f64| DemParams {
        dt_s,
        gravity_m_s2: Vector3::new(0.0, -9.81, 0.0),
        fluid_density_kg_m3: 0.0,
        materials: vec![mat.clone()],
        skin_m: 0.08e-3,
        max_overlap_fraction: limit,
        lubrication: None,
    };
    // Guarded pass: where does the job's guard stop it?
    let guarded = params(args.max_overlap_fraction);
    let mut g = start.clone();
    let guard = g.step(&guarded, steps as usize).err();
    // Unguarded pass, step by step: energy and overlap.
    let free = params(1.0);
    let mut f = start;
    let ke0 = f.kinetic_energy_j();
    let e0 = total_energy_j(&f, &free);
    let (mut drift, mut max_abs, mut max_ov, mut first_over) = (0.0, 0.0f64, 0.0f64, None);
    let mut unguarded_error = None;
    for s in 0..steps {
        if let Err(e) = f.step(&free, 1) {
            unguarded_error = Some(e);
            break;
        }
        let e = total_energy_j(&f, &free);
        if !e.is_finite() {
            break;
        }
        drift = (e - e0) / ke0;
        max_abs = max_abs.max(drift.abs());
        let ov = max_overlap_fraction(&f);
        max_ov = max_ov.max(ov);
        if first_over.is_none() && ov > args.max_overlap_fraction {
            first_over = Some(s + 1);
        }
    }
    DemCase {
        fraction,
        dt_s,
        steps,
        drift,
        max_abs_drift: max_abs,
        max_overlap: max_ov,
        first_over_limit: first_over,
        guard,
        unguarded_error,
    }
}

fn write_file(out: &Path, name: &str, text: &str) -> Result<(), BenchError> {
    let path = out.join(name);
    std::fs::create_dir_all(out)
        .and_then(|_| std::fs::File::create(&path))
        .and_then(|mut f| f.write_all(text.as_bytes()))
        .map_err(BenchError::io(path.display().to_string()))?;
    println!("(written to {})", path.display());
    Ok(())
}

fn csv_escape(s: &str) -> String {
    format!("\"{}\"", s.replace('"', "'"))
}

/// The fluid map as a Markdown table per flow and operator (rows tau, columns speed).
pub fn fluid_markdown(cases: &[FluidCase], taus: &[f64], speeds: &[f64]) -> String {
    let mut s = String::from(
        "S = stable (KE decay rate within 5 %), I = inaccurate (finite, error >= 5 %), G = stopped by the guard.\n",
    );
    for flow in [Flow::TaylorGreen, Flow::ShearLayer] {
        for trt in [false, true] {
            s += &format!(
                "\n### {} {}\n\n| tau \\ U0 |",
                flow.name(),
                if trt { "TRT" } else { "BGK" }
            );
            for u in speeds {
                s += &format!(" {u} |");
            }
            s += "\n|---|";
            for _ in speeds {
                s += "---|";
            }
            s += "\n";
            for &tau in taus {
                s += &format!("| {tau} |");
                for &u in speeds {
                    let c = cases
                        .iter()
                        .find(|c| c.flow == flow && c.trt == trt && c.tau == tau && c.speed == u);
                    match c {
                        Some(c) if c.error.is_finite() => {
                            s += &format!(" {} {:.1}% |", c.class.letter(), 100.0 * c.error)
                        }
                        Some(c) => s += &format!(" {} |", c.class.letter()),
                        None => s += " - |",
                    }
                }
                s += "\n";
            }
        }
    }
    s
}

fn fluid_png(path: &Path, cases: &[FluidCase], taus: &[f64], speeds: &[f64]) -> Result<(), String> {
    use plotters::prelude::*;
    crate::output::plot::ensure_font().map_err(|e| e.to_string())?;
    let root = BitMapBackend::new(path, (1200, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let panels = root.split_evenly((2, 2));
    let combos = [
        (Flow::TaylorGreen, false),
        (Flow::TaylorGreen, true),
        (Flow::ShearLayer, false),
        (Flow::ShearLayer, true),
    ];
    for (area, (flow, trt)) in panels.iter().zip(combos) {
        let title = format!(
            "{} {}  (green S, orange I, red G)",
            flow.name(),
            if trt { "TRT" } else { "BGK" }
        );
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 20))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(50)
            .build_cartesian_2d(
                -0.5..speeds.len() as f64 - 0.5,
                -0.5..taus.len() as f64 - 0.5,
            )
            .map_err(|e| e.to_string())?;
        let sp = speeds.to_vec();
        let ta = taus.to_vec();
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(speeds.len())
            .y_labels(taus.len())
            .x_label_formatter(&move |x| {
                sp.get(x.round().max(0.0) as usize)
                    .filter(|_| (x - x.round()).abs() < 1e-6)
                    .map(|v| format!("{v}"))
                    .unwrap_or_default()
            })
            .y_label_formatter(&move |y| {
                ta.get(y.round().max(0.0) as usize)
                    .filter(|_| (y - y.round()).abs() < 1e-6)
                    .map(|v| format!("{v}"))
                    .unwrap_or_default()
            })
            .x_desc("lattice speed U0")
            .y_desc("tau")
            .draw()
            .map_err(|e| e.to_string())?;
        for (iy, &tau) in taus.iter().enumerate() {
            for (ix, &u) in speeds.iter().enumerate() {
                let Some(c) = cases
                    .iter()
                    .find(|c| c.flow == flow && c.trt == trt && c.tau == tau && c.speed == u)
                else {
                    continue;
                };
                let col = match c.class {
                    Class::Stable => RGBColor(90, 180, 90),
                    Class::Inaccurate => RGBColor(240, 170, 60),
                    Class::Guard { .. } => RGBColor(210, 60, 60),
                };
                let (x0, y0) = (ix as f64 - 0.47, iy as f64 - 0.47);
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(x0, y0), (x0 + 0.94, y0 + 0.94)],
                        col.filled(),
                    )))
                    .map_err(|e| e.to_string())?;
                chart
                    .draw_series(std::iter::once(Text::new(
                        c.class.letter().to_string(),
                        (ix as f64 - 0.08, iy as f64 + 0.15),
                        ("sans-serif", 18),
                    )))
                    .map_err(|e| e.to_string())?;
            }
        }
    }
    root.present().map_err(|e| e.to_string())
}

fn run_fluid(a: &FluidArgs, out: &Path) -> Result<(), BenchError> {
    let precision = match a.precision.as_str() {
        "f32" => Precision::F32,
        "f64" => Precision::F64,
        other => {
            return Err(BenchError::Invalid(vec![format!(
                "--precision must be f32 or f64, got {other:?}"
            )]))
        }
    };
    let run = CaseRun {
        n: a.n,
        precision,
        steps_range: (a.min_steps, a.max_steps),
        guard_every: a.guard_every,
    };
    let mut cases = Vec::new();
    println!(
        "{:<13} {:>4} {:>6} {:>5} {:>6} {:>11} {:>11} {:>8} {:>6} {:>6}  class",
        "flow", "op", "tau", "U0", "steps", "rate", "exact", "error", "|u|max", "drho"
    );
    for flow in [Flow::TaylorGreen, Flow::ShearLayer] {
        for trt in [false, true] {
            for &tau in &a.tau {
                for &u0 in &a.speed {
                    let c = fluid_case(flow, trt, tau, u0, &run);
                    let detail = match &c.class {
                        Class::Guard { message, .. } => format!(" ({message})"),
                        _ => String::new(),
                    };
                    println!(
                        "{:<13} {:>4} {:>6} {:>5} {:>6} {:>11.4e} {:>11.4e} {:>7.2}% {:>6.3} {:>6.3}  {}{}",
                        flow.name(),
                        if trt { "trt" } else { "bgk" },
                        tau,
                        u0,
                        c.steps,
                        c.rate,
                        c.rate_exact,
                        100.0 * c.error,
                        c.max_speed,
                        c.max_density_deviation,
                        c.class.letter(),
                        detail
                    );
                    cases.push(c);
                }
            }
        }
    }
    let escaped: u32 = cases.iter().map(|c| c.escaped).sum();
    let mut csv = String::from("flow,collision,precision,tau,speed,steps,rate,rate_exact,error,max_speed,max_density_deviation,escaped,class,guard_step,guard_message\n");
    for c in &cases {
        let (gs, gm) = match &c.class {
            Class::Guard { step, message } => (step.to_string(), csv_escape(message)),
            _ => (String::new(), String::new()),
        };
        csv += &format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            c.flow.name(),
            if c.trt { "trt" } else { "bgk" },
            a.precision,
            c.tau,
            c.speed,
            c.steps,
            c.rate,
            c.rate_exact,
            c.error,
            c.max_speed,
            c.max_density_deviation,
            c.escaped,
            c.class.letter(),
            gs,
            gm
        );
    }
    let stem = format!("stability-fluid-{}", a.precision);
    write_file(out, &format!("{stem}.csv"), &csv)?;
    let md = format!(
        "# Fluid stability map ({}, N = {}, guard every {} steps, limits: density [0.5, 2], |u| <= 0.3)\n\n{}\nNon-finite samples that escaped the guard: {escaped}\n",
        a.precision,
        a.n,
        a.guard_every,
        fluid_markdown(&cases, &a.tau, &a.speed)
    );
    write_file(out, &format!("{stem}.md"), &md)?;
    println!("{md}");
    let png = out.join(format!("{stem}.png"));
    fluid_png(&png, &cases, &a.tau, &a.speed).map_err(|e| BenchError::Io {
        context: png.display().to_string(),
        source: std::io::Error::other(e),
    })?;
    println!("(written to {})", png.display());
    if escaped > 0 {
        return Err(BenchError::Failed(format!(
            "{escaped} non-finite samples escaped the guard"
        )));
    }
    Ok(())
}

fn run_dem(a: &DemArgs, out: &Path) -> Result<(), BenchError> {
    let t0 = std::time::Instant::now();
    let packing = settled_frictionless_packing(a.grains, a.youngs_modulus)?;
    println!(
        "packing: {} grains, E = {:.1e} Pa, coordination {:.2}, KE {:.2e} J, settled in {:.1} s",
        packing.particles.len(),
        a.youngs_modulus,
        packing.coordination_number(),
        packing.kinetic_energy_j(),
        t0.elapsed().as_secs_f64()
    );
    let mut csv = String::from("dt_over_rayleigh,dt_s,steps,energy_drift,max_abs_energy_drift,max_overlap_fraction,first_step_over_guard,guard_stopped,guard_message,unguarded_error\n");
    let mut md = format!(
        "# DEM stability ({} grains, E = {:.1e} Pa, e = 1, mu = 0, v0 = {} m/s, {} Rayleigh times, guard {})\n\n| dt/dt_R | steps | energy drift / KE0 | max abs drift | max overlap / R | first step over guard | guard (limit {}) |\n|---|---|---|---|---|---|---|\n",
        packing.particles.len(),
        a.youngs_modulus,
        a.v0,
        a.duration_rayleigh,
        a.max_overlap_fraction,
        a.max_overlap_fraction
    );
    for &f in &a.fraction {
        let c = dem_case(&packing, a, f);
        let gmsg = c.guard.as_ref().map(|e| e.to_string()).unwrap_or_default();
        let umsg = c
            .unguarded_error
            .as_ref()
            .map(|e| e.to_string())
            .unwrap_or_default();
        println!(
            "dt = {f:.2} dt_R ({:.3e} s, {} steps): drift {:+.3e}, max |drift| {:.3e}, max overlap {:.4} R, first over guard {:?}; guard: {}{}",
            c.dt_s,
            c.steps,
            c.drift,
            c.max_abs_drift,
            c.max_overlap,
            c.first_over_limit,
            if gmsg.is_empty() { "ran to the end" } else { &gmsg },
            if umsg.is_empty() { String::new() } else { format!("; unguarded: {umsg}") }
        );
        csv += &format!(
            "{f},{},{},{},{},{},{},{},{},{}\n",
            c.dt_s,
            c.steps,
            c.drift,
            c.max_abs_drift,
            c.max_overlap,
            c.first_over_limit
                .map(|s| s.to_string())
                .unwrap_or_default(),
            c.guard.is_some(),
            csv_escape(&gmsg),
            csv_escape(&umsg)
        );
        md += &format!(
            "| {f} | {} | {:+.2e} | {:.2e} | {:.4} | {} | {} |\n",
            c.steps,
            c.drift,
            c.max_abs_drift,
            c.max_overlap,
            c.first_over_limit
                .map(|s| s.to_string())
                .unwrap_or("-".into()),
            if gmsg.is_empty() {
                "ran to the end".to_string()
            } else {
                gmsg
            }
        );
    }
    write_file(out, "stability-dem.csv", &csv)?;
    write_file(out, "stability-dem.md", &md)?;
    println!("{md}");
    Ok(())
}

/// Run it.
pub fn run(args: &Args, out: &Path) -> Result<(), BenchError> {
    match &args.which {
        Which::Fluid(a) => run_fluid(a, out),
        Which::Dem(a) => run_dem(a, out),
    }
}
