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
//! The same packing can be timed in LIGGGHTS (`--liggghts-data`, assets/liggghts/); the
//! comparison is in docs/dem-performance.md.

use std::time::Instant;

use crate::dem::{Dem, DemError, DemParams};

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
