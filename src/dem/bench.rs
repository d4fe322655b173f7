//! Speed benchmark: particle-steps per second on a settled packing of the paper's grains
//! (Table 1: d = 0.8 mm, rho 2500, E 1e9, nu 0.24, e 0.65; friction 0.4, dt = 1e-7 s, skin
//! 0.2 mm), including neighbour-list maintenance, with a chosen set of rayon thread counts.
//!
//! The packing is the paper's column: N grains inserted at random in a 25 mm x 8 mm (periodic)
//! footprint, settled under gravity with a softer modulus (1e7 Pa, so that a 0.25 s settling
//! takes ~40k steps instead of ~2.5M), then brought to the paper's stiffness in two stages
//! (1e8 Pa for 20 ms, 1e9 Pa for 20 ms) so that the overlaps relax to the stiff ones without
//! blowing the packing apart. Preparing 9,000 grains costs a few 1e8 particle-steps; the timed
//! part is [`measure`].
//!
//! Reference (issue 3): LIGGGHTS 3.8 runs a settled packing of 9,952 such grains at 3.4-4.0 M
//! particle-steps/s on one core of the development machine and 6.3 M on two MPI ranks.

use std::time::Instant;

use nalgebra::Vector3;

use super::{critical_time_step_s, Dem, DemDomain, DemError, DemParams, Material};
use crate::scene::insert::{insert_random, Diameter, InsertSpec};

/// The paper's grain material with friction `friction` and Young's modulus `youngs_modulus_pa`.
pub fn paper_material(youngs_modulus_pa: f64, friction: f64) -> Material {
    Material {
        density_kg_m3: 2500.0,
        youngs_modulus_pa,
        poisson_ratio: 0.24,
        restitution: 0.65,
        friction,
    }
}

/// Parameters of the timed run: paper grains, friction 0.4, dt = 1e-7 s, skin 0.2 mm.
pub fn paper_params() -> DemParams {
    DemParams {
        dt_s: 1e-7,
        gravity_m_s2: Vector3::new(0.0, -9.81, 0.0),
        fluid_density_kg_m3: 0.0,
        materials: vec![paper_material(1e9, 0.4)],
        skin_m: 0.2e-3,
        max_overlap_fraction: 0.1,
    }
}

/// Builds and settles a column of `n` paper grains (see the module docs). Deterministic for a
/// given `n` and `seed`.
pub fn settled_packing(n: usize, seed: u64) -> Result<Dem, DemError> {
    settled_packing_to(n, seed, 1e9)
}

/// The quick collapses' DEM load (jobs/quick/collapse-*.toml): softened grains (E = 1e7 Pa,
/// friction 0.4), a step of 0.29 of the Rayleigh time (the jobs' 20 sub-steps per fluid step),
/// skin 0.2 mm. Dry: the hydrodynamic forces are not part of the DEM's cost.
pub fn quick_collapse_params(dem: &Dem) -> DemParams {
    let mut p = paper_params();
    p.materials = vec![paper_material(1e7, 0.4)];
    p.dt_s = 0.29 * critical_time_step_s(&dem.particles, &p.materials);
    p
}

/// [`settled_packing`] stopped at the stage of modulus `final_modulus_pa` (1e7 for the quick
/// collapses' grains, 1e9 for the paper's).
pub fn settled_packing_to(n: usize, seed: u64, final_modulus_pa: f64) -> Result<Dem, DemError> {
    let d = 0.8e-3;
    let footprint = [25e-3, 8e-3];
    // Insert at a solid fraction of about 0.25.
    let height =
        n as f64 * std::f64::consts::PI / 6.0 * d * d * d / (0.25 * footprint[0] * footprint[1]);
    let domain = DemDomain {
        size_m: [footprint[0], height + 2.0 * d, footprint[1]],
        periodic: [false, false, true],
    };
    let spec = InsertSpec {
        count: n,
        diameter: Diameter::Mono(d),
        region_min_m: Vector3::zeros(),
        region_max_m: Vector3::new(footprint[0], height, footprint[1]),
        density_kg_m3: 2500.0,
        material: 0,
        seed,
        first_id: 0,
        max_attempts_per_grain: 1_000_000,
    };
    let parts =
        insert_random(&spec, &domain, &[]).map_err(|e| DemError::InvalidParams(e.to_string()))?;
    let mut dem = Dem::new(domain, parts, vec![]);
    let mut p = paper_params();
    for (e_pa, duration_s) in [(1e7, 0.25), (1e8, 0.02), (1e9, 0.02)] {
        if e_pa > final_modulus_pa {
            break;
        }
        p.materials = vec![paper_material(e_pa, 0.4)];
        p.dt_s = 0.2 * critical_time_step_s(&dem.particles, &p.materials);
        p.skin_m = 0.1 * d;
        dem.step(&p, (duration_s / p.dt_s).ceil() as usize)?;
    }
    Ok(dem)
}

/// The settled packing of `n` grains (seed 1) read from `cache` when it holds one of that
/// size, else made with [`settled_packing_to`] (`final_modulus_pa`: 1e9 for the paper load,
/// 1e7 for the quick collapses') and written there. Returns the packing and whether it was
/// made now. A cache that cannot be read or written is ignored (it is only a cache).
pub fn cached_packing(
    n: usize,
    final_modulus_pa: f64,
    cache: Option<&std::path::Path>,
) -> Result<(Dem, bool), DemError> {
    let cfg = bincode::config::standard();
    let cached = cache
        .and_then(|c| std::fs::read(c).ok())
        .and_then(|b| bincode::serde::decode_from_slice::<Dem, _>(&b, cfg).ok())
        .map(|x| x.0)
        .filter(|d| d.particles.len() == n);
    if let Some(d) = cached {
        return Ok((d, false));
    }
    let d = settled_packing_to(n, 1, final_modulus_pa)?;
    if let Some(c) = cache {
        if let Ok(b) = bincode::serde::encode_to_vec(&d, cfg) {
            let _ = std::fs::write(c, b);
        }
    }
    Ok((d, true))
}

/// One timed run.
#[derive(Clone, Debug, PartialEq)]
pub struct BenchRun {
    /// Rayon threads.
    pub threads: usize,
    /// Steps timed.
    pub steps: usize,
    /// Wall-clock seconds.
    pub wall_s: f64,
    /// Particle-steps per second.
    pub particle_steps_per_s: f64,
    /// CPU seconds of the process (user + system) during the run: on a shared machine,
    /// particle-steps per CPU second x threads is a fairer speed than the wall clock.
    pub cpu_s: f64,
    /// Verlet-list builds during the run.
    pub neighbour_builds: u64,
}

/// Result of [`measure`].
#[derive(Clone, Debug, PartialEq)]
pub struct BenchResult {
    /// Particles.
    pub particles: usize,
    /// Mean coordination number at the start.
    pub coordination: f64,
    /// Listed pairs at the start.
    pub listed_pairs: usize,
    /// One entry per thread count.
    pub runs: Vec<BenchRun>,
}

/// Times `steps` steps of `params` from a copy of `dem` for each thread count (each run starts
/// from the same state and rebuilds its list first, untimed, like a resumed run), in one
/// [`Dem::step`] call.
pub fn measure(
    dem: &Dem,
    params: &DemParams,
    steps: usize,
    threads: &[usize],
) -> Result<BenchResult, DemError> {
    measure_calls(dem, params, steps, steps.max(1), threads)
}

/// [`measure`] with the steps taken `steps_per_call` per [`Dem::step`] call, as a coupled run
/// takes its sub-steps (so the per-call work, validation and contact export, is counted).
pub fn measure_calls(
    dem: &Dem,
    params: &DemParams,
    steps: usize,
    steps_per_call: usize,
    threads: &[usize],
) -> Result<BenchResult, DemError> {
    let per_call = steps_per_call.max(1);
    let mut runs = Vec::new();
    let mut listed_pairs = 0;
    for &t in threads {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build()
            .map_err(|e| DemError::InvalidParams(format!("thread pool: {e}")))?;
        let run = pool.install(|| -> Result<BenchRun, DemError> {
            let mut d = dem.clone();
            d.invalidate_neighbours();
            d.step(params, 1)?; // builds the list
            listed_pairs = d.neighbour_pairs();
            let b0 = d.neighbour_builds();
            let start = Instant::now();
            let cpu0 = process_cpu_s();
            let mut left = steps;
            while left > 0 {
                let k = left.min(per_call);
                d.step(params, k)?;
                left -= k;
            }
            let wall_s = start.elapsed().as_secs_f64();
            let cpu_s = process_cpu_s() - cpu0;
            Ok(BenchRun {
                threads: t,
                steps,
                wall_s,
                particle_steps_per_s: (d.particles.len() * steps) as f64 / wall_s,
                cpu_s,
                neighbour_builds: d.neighbour_builds() - b0,
            })
        })?;
        runs.push(run);
    }
    Ok(BenchResult {
        particles: dem.particles.len(),
        coordination: dem.coordination_number(),
        listed_pairs,
        runs,
    })
}

/// User plus system CPU time of this process (s), from getrusage.
fn process_cpu_s() -> f64 {
    // SAFETY: getrusage writes into the zeroed struct we own.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}
