//! `lbdem bench coupled`: a collapse's coupled step against its parts, in one run.
//!
//! The state is the one a collapse run starts from: the job forked from its parent's final
//! checkpoint. For each thread count the bench times, interleaved in one process,
//! - the coupled step (`State::advance`: solid fractions, the fluid step with its covered
//!   cells, forces, the DEM sub-steps);
//! - a plain fluid step of the same grid and precision, at rest, no covered cells
//!   ([`crate::bench::lbm::measure`]);
//! - the DEM sub-steps of the same grains ([`crate::bench::dem::measure_calls`]), one fluid
//!   step's worth at a time,
//!
//! and reports coupled / (fluid + DEM): 1 would mean the coupling costs nothing beyond its two
//! parts.

use crate::bench::BenchError;
use crate::sim::{Model, State, StepPhases};
use std::path::Path;
use std::time::Instant;

/// One thread count's numbers (seconds per fluid step, medians of the repeats).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CoupledRow {
    /// Threads of the pool.
    pub threads: usize,
    /// The coupled step.
    pub coupled_s: f64,
    /// A plain fluid step of the same grid.
    pub fluid_s: f64,
    /// The DEM sub-steps of one fluid step.
    pub dem_s: f64,
    /// Cells of the lattice.
    pub cells: usize,
    /// Grains.
    pub grains: usize,
    /// DEM sub-steps per fluid step.
    pub substeps: usize,
    /// The coupled step's phases (seconds per step; medians of the repeats, each phase on its
    /// own): covered-cell build, fluid step, forces, DEM sub-steps, the rest.
    pub phases_s: [f64; 5],
}

impl CoupledRow {
    /// coupled / (fluid + DEM).
    pub fn ratio(&self) -> f64 {
        self.coupled_s / (self.fluid_s + self.dem_s)
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// A job's scene and model.
fn job_model(
    job: &Path,
) -> Result<(crate::job::LoadedJob, crate::scene::Scene, Model), BenchError> {
    let invalid = |m: String| BenchError::Invalid(vec![m]);
    let loaded = crate::job::load_job(job).map_err(|e| invalid(e.to_string()))?;
    let scene = loaded.to_scene().map_err(|e| invalid(e.to_string()))?;
    let model = Model::from_scene(&scene).map_err(|e| invalid(e.to_string()))?;
    Ok((loaded, scene, model))
}

/// The collapse job's starting state: the newest final checkpoint in `runs` up its chain of
/// parents, forked down the chain to the job. With the job's parent run, that is the state a
/// collapse run starts in. A resolution variant's immersion (`--cells-per-diameter`) is usually
/// not run: then the chain starts at the deposition, and the fork into the immersion fills the
/// tank with a fluid at rest around the deposited grains (the same grains and cells, so the
/// same work per step, without the immersion's settling).
fn starting_state(job: &Path, runs: &Path) -> Result<(State, Model), BenchError> {
    let invalid = |m: String| BenchError::Invalid(vec![m]);
    let (loaded, scene, model) = job_model(job)?;
    if model.fluid.is_none() || model.dem.is_none() {
        return Err(invalid(format!(
            "{}: a coupled job (fluid and particles) is needed",
            job.display()
        )));
    }
    // Up the chain until a job whose final checkpoint is in `runs` (or a checkpoint file).
    let mut below = vec![(scene, model.clone())];
    let mut cur = loaded;
    let parent = loop {
        match cur.start_source() {
            Ok(Some(crate::job::StartSource::ParentJob(p))) => {
                let (pl, ps, pm) = job_model(&p)?;
                let fin = crate::run::folder::RunFolder::new(runs, pl.name()).final_checkpoint();
                if fin.exists() {
                    break fin;
                }
                below.push((ps, pm));
                cur = pl;
            }
            Ok(Some(crate::job::StartSource::Checkpoint(file))) => break file,
            _ => {
                return Err(invalid(format!(
                    "{}: no final checkpoint of its parents in {} (run the parent job first, e.g. with `lbdem run`)",
                    job.display(),
                    runs.display()
                )))
            }
        }
    };
    let ck =
        crate::checkpoint::Checkpoint::open(&parent).map_err(|source| BenchError::Checkpoint {
            path: parent.clone(),
            source,
        })?;
    let mut state = State::from_checkpoint_any(&ck)
        .map_err(|e| invalid(format!("{}: {e}", parent.display())))?;
    for (scene, model) in below.iter().rev() {
        state = State::fork(state, scene, model).map_err(|e| invalid(e.to_string()))?;
    }
    Ok((state, model))
}

/// Times `steps` fluid steps `reps` times at each thread count.
pub fn run(
    job: &Path,
    runs: &Path,
    threads: &[usize],
    steps: u64,
    reps: usize,
) -> Result<Vec<CoupledRow>, BenchError> {
    let mut rows = Vec::new();
    for &t in threads {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(t.max(1))
            .build()
            .map_err(|e| BenchError::Invalid(vec![format!("thread pool: {e}")]))?;
        let row = pool.install(|| -> Result<CoupledRow, BenchError> {
            let (mut state, model) = starting_state(job, runs)?;
            let fm = model.fluid.as_ref().expect("checked coupled");
            let dm = model.dem.as_ref().expect("checked coupled");
            let unstable = |e: crate::sim::Unstable| BenchError::Unstable(e.to_string());
            // Warm-up: the first steps build the neighbour list and the covered cells.
            state.advance(&model, 2).map_err(unstable)?;
            let (mut coupled, mut fluid, mut dem) = (Vec::new(), Vec::new(), Vec::new());
            let mut phases: [Vec<f64>; 5] = Default::default();
            let grains = state.dem.as_ref().map_or(0, |d| d.particles.len());
            for _ in 0..reps.max(1) {
                let t0 = Instant::now();
                state.advance(&model, steps).map_err(unstable)?;
                coupled.push(t0.elapsed().as_secs_f64() / steps as f64);
                // The same number of steps again, phase by phase (the clock's own cost, a few
                // reads of the time per step, stays out of the coupled figure above).
                let mut ph = StepPhases::default();
                state
                    .advance_timed(&model, steps, &mut ph)
                    .map_err(unstable)?;
                let per = [ph.build, ph.fluid, ph.forces, ph.dem, ph.other];
                for (v, d) in phases.iter_mut().zip(per) {
                    v.push(d.as_secs_f64() / steps as f64);
                }
                let f = crate::bench::lbm::measure(fm.grid, fm.precision, t, steps, 1);
                fluid.push(f.seconds / f.steps as f64);
                let d = state.dem.as_ref().expect("checked coupled");
                let r = crate::bench::dem::measure_calls(
                    d,
                    &dm.params,
                    steps as usize * dm.substeps,
                    dm.substeps,
                    &[t],
                )
                .map_err(|e| BenchError::Unstable(e.to_string()))?;
                dem.push((d.particles.len() * dm.substeps) as f64 / r.runs[0].particle_steps_per_s);
            }
            Ok(CoupledRow {
                threads: t,
                coupled_s: median(coupled),
                fluid_s: median(fluid),
                dem_s: median(dem),
                cells: fm.grid.cells(),
                grains,
                substeps: dm.substeps,
                phases_s: phases.map(median),
            })
        })?;
        rows.push(row);
    }
    Ok(rows)
}

/// The table of [`run`].
pub fn format_rows(rows: &[CoupledRow]) -> String {
    let mut s = String::from(
        "threads     cells  grains  substeps  coupled_ms  fluid_ms  dem_ms  coupled/(fluid+dem)\n",
    );
    for r in rows {
        s += &format!(
            "{:>7}  {:>8}  {:>6}  {:>8}  {:>10.2}  {:>8.2}  {:>6.2}  {:>19.2}\n",
            r.threads,
            r.cells,
            r.grains,
            r.substeps,
            1e3 * r.coupled_s,
            1e3 * r.fluid_s,
            1e3 * r.dem_s,
            r.ratio()
        );
    }
    s += "\nthe coupled step by phase (ms per step, share of their sum):\n";
    s += "threads       build       fluid      forces         dem       other\n";
    for r in rows {
        let sum: f64 = r.phases_s.iter().sum();
        s += &format!("{:>7}", r.threads);
        for p in r.phases_s {
            s += &format!("  {:>5.2} {:>3.0}%", 1e3 * p, 100.0 * p / sum);
        }
        s += "\n";
    }
    s
}
