//! The kernel speeds `lbdem check` estimates a job's run time from, measured in well under a
//! second on this machine with the job's own settings: the plain fluid step at its precision,
//! the covered cells' extra cost (build, the partially saturated collision, forces) per entry
//! at its resolution, solid-fraction method and weight, and the DEM sub-steps of a packing of
//! its grains. The collision model does not enter: BGK is the TRT kernel with omega- = omega+,
//! the same operations.
//!
//! The scene is a paper-like column ([`crate::testing::packing::touching_column_packing`]: a
//! static simple cubic column of grains in contact in a tank of the paper's proportions) of as many
//! grains as keep its lattice near 1e6 cells (at most 10,000), timed phase by phase with
//! [`crate::bench::coupling::time_coupled_step`]. A static column is rebuilt every step like a
//! moving one, so the build's cost is that of a run; the DEM's grains are the softened quick
//! ones (E = 1e7 Pa), whose cost per particle-step is that of any modulus at the same packing.
//! What a static column leaves out (rebinning, neighbour-list rebuilds and contacts that come
//! and go as grains move) makes the estimate low: 5.6-5.8 min for the quick dense collapse at 2
//! threads against 7.4 min of stepping extrapolated from its first 0.1 s (docs/job-reference.md).

use crate::bench::coupling::time_coupled_step;
use crate::coupling::{BWeight, CouplingParams, SolidFractionMethod};
use crate::job::check::{MeasuredSpeeds, Speeds};
use crate::lbm::Precision;
use crate::scene::Scene;
use crate::sim::Model;
use crate::testing::packing::touching_column_packing;

/// Lattice cells the measurement's column aims at: more than the caches hold (a plain step of
/// fewer ran faster than a real run's), some 10 ms per fluid step on one core.
const TARGET_CELLS: f64 = 1e6;

/// Cells per grain of the paper-like column: 4.8 d^3 in cells (its tank is 3.2 x 1.5 column
/// lengths and heights, 10 grains deep).
const CELLS_PER_GRAIN_D3: f64 = 4.8;

/// Timed repeats of each phase (the median is used).
const REPS: usize = 7;

/// Measure the speeds for `scene` on a pool of `threads` threads. `None` when the scene has
/// neither a fluid nor particles, or the measurement fails (then the caller keeps the assumed
/// speeds and says so).
pub fn measure(scene: &Scene, threads: usize) -> Option<Speeds> {
    let model = Model::from_scene(scene).ok()?;
    let fm = model.fluid.as_ref();
    let dm = model.dem.as_ref();
    if fm.is_none() && dm.is_none() {
        return None;
    }
    // Resolution: the job's, or 3 cells per diameter to lay out a dry job's packing.
    let cpd = match (&scene.fluid, &scene.particles) {
        (Some(f), Some(p)) => p.diameter.max_m() / f.units.dx_m,
        _ => 3.0,
    }
    .clamp(1.0, 40.0);
    let grains = (TARGET_CELLS / (CELLS_PER_GRAIN_D3 * cpd.powi(3))).clamp(20.0, 10_000.0) as usize;
    let packing = touching_column_packing(grains, cpd, 1);
    let params = fm.map_or(
        CouplingParams {
            method: SolidFractionMethod::Analytic,
            b_weight: BWeight::NobleTorczynski,
            tau: 0.6,
        },
        |f| f.coupling,
    );
    let precision = fm.map_or(Precision::F32, |f| f.precision);
    let substeps = dm.map_or(1, |d| d.substeps.max(1));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .ok()?;
    let t = pool
        .install(|| time_coupled_step(&packing, &params, precision, substeps, REPS))
        .ok()?;
    let c = &t.coupling;
    let entries = c.entries.max(1) as f64;
    let extra = (c.build_s + c.forces_s + t.psm_step_s - t.plain_step_s).max(0.0);
    Some(Speeds {
        mlups: c.lattice_cells as f64 / t.plain_step_s / 1e6,
        particle_steps_per_s: (c.grains * t.substeps) as f64 / t.dem_substeps_s,
        coupling_s_per_entry_step: extra / entries,
        measured: Some(MeasuredSpeeds {
            threads: threads.max(1),
            grains: c.grains,
            cells_per_diameter: cpd,
            entries_per_grain: entries / c.grains.max(1) as f64,
        }),
    })
}
