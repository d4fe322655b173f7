//! Settled packings of the paper's grains (Table 1: d = 0.8 mm, rho 2500, E 1e9, nu 0.24,
//! e 0.65), for the DEM's tests and benchmarks.
//!
//! N grains are inserted at random in a 25 mm x 8 mm (periodic) footprint and settled under
//! gravity with a softer modulus (1e7 Pa, so that a 0.25 s settling takes ~40k steps instead of
//! ~2.5M), then brought to the paper's stiffness in two stages (1e8 Pa for 20 ms, 1e9 Pa for
//! 20 ms) so that the overlaps relax to the stiff ones without blowing the packing apart.

use crate::dem::{critical_time_step_s, Dem, DemDomain, DemError, DemParams, Material};
use crate::scene::insert::{insert_random, Diameter, InsertSpec};
use nalgebra::Vector3;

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
        lubrication: None,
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
