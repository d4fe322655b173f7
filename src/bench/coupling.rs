//! Benchmarks of the coupling: accuracy versus cost of the solid-fraction estimates, and the
//! time of one coupling pass (build + forces) per fluid step for a paper-like packing,
//! relative to a plain fluid step on the same lattice (docs/coupling-performance.md).
//!
//! The packing imitates the paper's column (docs/validation.md, "The paper's column collapse"): grains of diameter d on a simple
//! cubic arrangement at spacing d (touching) fill a column whose footprint keeps the paper's
//! proportions (25 x 20 mm of an 80 x 30 mm tank, 8 mm = 10 d periodic depth); for fewer grains
//! than the paper's ~9,000 the column and the tank shrink together in x and y, so the
//! fraction of the lattice the particles cover, which sets the coupling-to-fluid ratio, stays
//! the paper's. All quantities are in lattice units (dx = 1 m, dt = 1 s).

use crate::coupling::{cell_solid_fraction, Coupling, CouplingParams, SolidFractionMethod};
use crate::lbm::{Fluid, FluidParams, Grid, PartialSolid, Precision};
use crate::testing::packing::{unit_lattice, Packing};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

/// Wall-clock time of the coupling pass on one scene.
#[derive(Clone, Copy, Debug)]
pub struct CouplingTiming {
    /// Grains.
    pub grains: usize,
    /// Lattice cells.
    pub lattice_cells: usize,
    /// Covered cells (PSM cells) and entries.
    pub covered_cells: usize,
    /// Entries (cell, particle) pairs.
    pub entries: usize,
    /// Median seconds of one `build`.
    pub build_s: f64,
    /// Median seconds of one `forces`.
    pub forces_s: f64,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Time `build` and `forces` (median of `reps` after one warm-up pass). The psm is returned
/// too so a caller can time a fluid step with it.
pub fn time_coupling(
    scene: &Packing,
    params: &CouplingParams,
    reps: usize,
) -> (CouplingTiming, PartialSolid) {
    let units = unit_lattice(params.tau);
    let mut c = Coupling::new();
    let mut psm = PartialSolid::new();
    let np = scene.pos.len();
    let mut f = vec![Vector3::zeros(); np];
    let mut t = vec![Vector3::zeros(); np];
    let mut tb = Vec::new();
    let mut tf = Vec::new();
    for rep in 0..reps.max(1) + 1 {
        let t0 = Instant::now();
        c.build(
            scene.grid_n,
            scene.periodic,
            &units,
            params,
            &scene.pos,
            &scene.vel,
            &scene.omega,
            &scene.radius,
            &mut psm,
        );
        let t1 = Instant::now();
        c.forces(
            &psm,
            &units,
            &scene.pos,
            scene.grid_n,
            scene.periodic,
            &mut f,
            &mut t,
        );
        let t2 = Instant::now();
        if rep > 0 {
            tb.push((t1 - t0).as_secs_f64());
            tf.push((t2 - t1).as_secs_f64());
        }
    }
    let timing = CouplingTiming {
        grains: np,
        lattice_cells: scene.grid_n.iter().product(),
        covered_cells: psm.len(),
        entries: psm.entry_particle.len(),
        build_s: median(&mut tb),
        forces_s: median(&mut tf),
    };
    (timing, psm)
}

/// Accuracy and cost of a solid-fraction method for one sphere size.
#[derive(Clone, Copy, Debug)]
pub struct FractionCost {
    /// Radius in cells.
    pub radius_cells: f64,
    /// Mean of (sum eps / (4/3 pi R^3) - 1) over random centres.
    pub mean_rel_error: f64,
    /// Root mean square of the same.
    pub rms_rel_error: f64,
    /// Largest |relative error|.
    pub worst_rel_error: f64,
    /// Nanoseconds to evaluate eps over one sphere's bounding box (single thread).
    pub ns_per_sphere: f64,
}

/// Volume sum of eps over the bounding box of a sphere at `samples` random centres (one
/// thread, the bare per-cell function, so the timings compare the estimates themselves).
pub fn solid_fraction_cost(
    method: SolidFractionMethod,
    radius_cells: f64,
    samples: usize,
    seed: u64,
) -> FractionCost {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let exact = 4.0 / 3.0 * std::f64::consts::PI * radius_cells.powi(3);
    let (mut sum, mut sum2, mut worst) = (0.0, 0.0, 0.0f64);
    let t0 = Instant::now();
    let reach = (radius_cells + 1.0).ceil() as i64;
    for _ in 0..samples {
        let c = [
            rng.random::<f64>(),
            rng.random::<f64>(),
            rng.random::<f64>(),
        ];
        let mut v = 0.0;
        for k in -reach..=reach {
            for j in -reach..=reach {
                for i in -reach..=reach {
                    let d = [
                        i as f64 + 0.5 - c[0],
                        j as f64 + 0.5 - c[1],
                        k as f64 + 0.5 - c[2],
                    ];
                    v += cell_solid_fraction(d, radius_cells, method);
                }
            }
        }
        let rel = v / exact - 1.0;
        sum += rel;
        sum2 += rel * rel;
        worst = worst.max(rel.abs());
    }
    let ns = t0.elapsed().as_secs_f64() * 1e9 / samples.max(1) as f64;
    let n = samples.max(1) as f64;
    FractionCost {
        radius_cells,
        mean_rel_error: sum / n,
        rms_rel_error: (sum2 / n).sqrt(),
        worst_rel_error: worst,
        ns_per_sphere: ns,
    }
}

/// One fluid step with and without the coupling, on the same lattice.
#[derive(Clone, Copy, Debug)]
pub struct StepTiming {
    /// The coupling pass alone.
    pub coupling: CouplingTiming,
    /// Median seconds of a plain fluid step (no covered cells).
    pub plain_step_s: f64,
    /// Median seconds of a fluid step with the covered cells (solid collision included).
    pub psm_step_s: f64,
}

impl StepTiming {
    /// (build + forces + extra cost of the solid collision) / plain fluid step.
    pub fn overhead(&self) -> f64 {
        (self.coupling.build_s + self.coupling.forces_s + self.psm_step_s - self.plain_step_s)
            / self.plain_step_s
    }
}

/// Time a plain fluid step, a fluid step with the scene's covered cells, and the coupling pass
/// (median of `reps` each, interleaved so that machine load affects both alike).
pub fn time_step_with_coupling(
    scene: &Packing,
    params: &CouplingParams,
    precision: Precision,
    reps: usize,
) -> StepTiming {
    let (coupling, mut psm) = time_coupling(scene, params, reps);
    let grid = Grid {
        n: scene.grid_n,
        periodic: scene.periodic,
    };
    let mut fluid = Fluid::new(grid, precision).expect("bench grid");
    let fp = FluidParams::bgk(params.tau);
    let mut empty = PartialSolid::new();
    let (mut tp, mut ts) = (Vec::new(), Vec::new());
    for rep in 0..reps.max(1) + 1 {
        let t0 = Instant::now();
        fluid.step(&fp, &mut empty);
        let t1 = Instant::now();
        fluid.step(&fp, &mut psm);
        let t2 = Instant::now();
        if rep > 0 {
            tp.push((t1 - t0).as_secs_f64());
            ts.push((t2 - t1).as_secs_f64());
        }
    }
    StepTiming {
        coupling,
        plain_step_s: median(&mut tp),
        psm_step_s: median(&mut ts),
    }
}

/// One coupled fluid step of a scene, phase by phase (median seconds of interleaved reps).
#[derive(Clone, Copy, Debug)]
pub struct CoupledStepTiming {
    /// Grains, lattice cells, covered cells and entries (as in [`CouplingTiming`]).
    pub coupling: CouplingTiming,
    /// A plain fluid step (no covered cells).
    pub plain_step_s: f64,
    /// A fluid step with the covered cells.
    pub psm_step_s: f64,
    /// The DEM sub-steps of one fluid step.
    pub dem_substeps_s: f64,
    /// DEM sub-steps per fluid step.
    pub substeps: usize,
}

impl CoupledStepTiming {
    /// (build + forces + extra cost of the solid collision) / plain fluid step.
    pub fn overhead(&self) -> f64 {
        (self.coupling.build_s + self.coupling.forces_s + self.psm_step_s - self.plain_step_s)
            / self.plain_step_s
    }
}

/// Time every phase of a coupled step on `scene`, interleaved rep by rep so machine load
/// affects all alike: a plain fluid step, [`Coupling::build`], the fluid step with the covered
/// cells, [`Coupling::forces`], and `substeps` DEM sub-steps of the scene's grains as paper
/// grains (d = 0.8 mm, so dx = 0.8 mm / (2 R / 0.98) with R the scene's lattice radius; density
/// 2500, E = 1e7 Pa as the quick jobs, buoyant weight in water, DEM step 0.2 of the Hertz limit,
/// no overlap guard).
/// The coupling works in lattice units (the scene's), the DEM in SI; the grains do not move
/// between reps of the coupling (only the DEM copy does), so each rep sees the same packing.
pub fn time_coupled_step(
    scene: &Packing,
    params: &CouplingParams,
    precision: Precision,
    substeps: usize,
    reps: usize,
) -> Result<CoupledStepTiming, crate::dem::DemError> {
    use crate::dem::{critical_time_step_s, Dem, DemDomain, Particles};
    use crate::testing::grains::paper_material;
    let units = unit_lattice(params.tau);
    let r_lattice = scene.radius.first().copied().unwrap_or(1.0);
    let dx_m = 0.8e-3 / (2.0 * r_lattice / 0.98);
    let mut parts = Particles::default();
    for (k, (p, r)) in scene.pos.iter().zip(&scene.radius).enumerate() {
        parts.push_sphere(k as u64, p * dx_m, r * dx_m, 2500.0, 0);
    }
    let domain = DemDomain {
        size_m: scene.grid_n.map(|n| n as f64 * dx_m),
        periodic: scene.periodic,
    };
    let mut dem = Dem::new(domain, parts, vec![]);
    let mut dp = crate::testing::grains::paper_params();
    dp.materials = vec![paper_material(1e7, 0.4)];
    dp.fluid_density_kg_m3 = 1000.0;
    dp.dt_s = 0.2 * critical_time_step_s(&dem.particles, &dp.materials);
    dp.skin_m = 0.1 * 0.8e-3;
    // The quick-like packing overlaps its grains by design (its coupling test needs cells with
    // two entries); the overlap guard is a run-time safety check, not part of the cost.
    dp.max_overlap_fraction = 1.0;
    dem.step(&dp, 1)?; // builds the neighbour list, untimed
    let grid = Grid {
        n: scene.grid_n,
        periodic: scene.periodic,
    };
    let mut fluid = Fluid::new(grid, precision).expect("bench grid");
    let fp = FluidParams::bgk(params.tau);
    let mut c = Coupling::new();
    let mut psm = PartialSolid::new();
    let mut empty = PartialSolid::new();
    let np = scene.pos.len();
    let mut f = vec![Vector3::zeros(); np];
    let mut t = vec![Vector3::zeros(); np];
    let mut ts: [Vec<f64>; 5] = Default::default();
    for rep in 0..reps.max(1) + 1 {
        let t0 = Instant::now();
        fluid.step(&fp, &mut empty);
        let t1 = Instant::now();
        c.build(
            scene.grid_n,
            scene.periodic,
            &units,
            params,
            &scene.pos,
            &scene.vel,
            &scene.omega,
            &scene.radius,
            &mut psm,
        );
        let t2 = Instant::now();
        fluid.step(&fp, &mut psm);
        let t3 = Instant::now();
        c.forces(
            &psm,
            &units,
            &scene.pos,
            scene.grid_n,
            scene.periodic,
            &mut f,
            &mut t,
        );
        let t4 = Instant::now();
        dem.step(&dp, substeps)?;
        let t5 = Instant::now();
        if rep > 0 {
            for (v, d) in ts
                .iter_mut()
                .zip([t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4])
            {
                v.push(d.as_secs_f64());
            }
        }
    }
    let [mut tp, mut tb, mut tpsm, mut tf, mut td] = ts;
    Ok(CoupledStepTiming {
        coupling: CouplingTiming {
            grains: np,
            lattice_cells: grid.cells(),
            covered_cells: psm.len(),
            entries: psm.entry_particle.len(),
            build_s: median(&mut tb),
            forces_s: median(&mut tf),
        },
        plain_step_s: median(&mut tp),
        psm_step_s: median(&mut tpsm),
        dem_substeps_s: median(&mut td),
        substeps,
    })
}
