//! DEM speed: particle-steps per second on a settled packing of the paper's grains with 1 and
//! 2 threads (docs/dem-performance.md). `cargo bench --bench dem`; environment: `DEM_BENCH_N`
//! (grains, default 9000), `DEM_BENCH_STEPS` (timed steps, default 3000), `DEM_BENCH_THREADS`
//! (default "1,2"), `DEM_BENCH_CACHE` (a file to keep the settled packing in between runs), `DEM_BENCH_QUICK=1`
//! (a quick-collapse-like load instead: E = 1e7 Pa grains, dt = 0.29 dt_R, 20 steps per
//! `Dem::step` call as a coupled run's sub-steps; use `DEM_BENCH_N=5000` and its own cache),
//! `DEM_BENCH_MORTON=1` (reorder the packing's particles in Morton order first).

use lbdem::dem::bench;

fn env<T: std::str::FromStr>(k: &str, default: T) -> T {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() -> anyhow::Result<()> {
    let n: usize = env("DEM_BENCH_N", 9000);
    let steps: usize = env("DEM_BENCH_STEPS", 3000);
    let threads: Vec<usize> = std::env::var("DEM_BENCH_THREADS")
        .unwrap_or_else(|_| "1,2".into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    let cache = std::env::var("DEM_BENCH_CACHE").ok();
    let quick = std::env::var("DEM_BENCH_QUICK").is_ok_and(|v| v == "1");
    let cfg = bincode::config::standard();
    let t = std::time::Instant::now();
    let (mut dem, made) = bench::cached_packing(
        n,
        if quick { 1e7 } else { 1e9 },
        cache.as_deref().map(std::path::Path::new),
    )?;
    if made {
        eprintln!("settled {n} grains in {:.1} s", t.elapsed().as_secs_f64());
    }
    if std::env::var("DEM_BENCH_MORTON").is_ok() {
        let mut order = Vec::new();
        lbdem::dem::layout::morton_order(&dem.particles.pos, 0.8e-3, &mut order);
        dem.permute_particles(&order)?;
    }
    let top = dem.particles.pos.iter().map(|x| x.y).fold(0.0, f64::max);
    eprintln!(
        "packing: {} grains, top at {:.2} mm, KE {:.3e} J",
        dem.particles.len(),
        top * 1e3,
        dem.kinetic_energy_j()
    );
    if let Some(k) = std::env::var("DEM_BENCH_HASH_STEPS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
    {
        // Fingerprints of the state after k steps (to compare builds bit for bit).
        let mut d = dem.clone();
        d.invalidate_neighbours();
        d.step(&bench::paper_params(), k)?;
        let h = |b: Vec<u8>| xxhash_rust::xxh3::xxh3_64(&b);
        println!(
            "hash after {k} steps: pos {:016x} vel {:016x} omega {:016x} orient {:016x} force {:016x} contacts {:016x}",
            h(bincode::serde::encode_to_vec(&d.particles.pos, cfg)?),
            h(bincode::serde::encode_to_vec(&d.particles.vel, cfg)?),
            h(bincode::serde::encode_to_vec(&d.particles.omega, cfg)?),
            h(bincode::serde::encode_to_vec(&d.particles.orient, cfg)?),
            h(bincode::serde::encode_to_vec(&d.particles.force_contact, cfg)?),
            h(bincode::serde::encode_to_vec(&d.contacts, cfg)?),
        );
    }
    let r = if quick {
        let p = bench::quick_collapse_params(&dem);
        eprintln!(
            "quick-collapse load: dt {:.3e} s, 20 steps per call",
            p.dt_s
        );
        bench::measure_calls(&dem, &p, steps, 20, &threads)?
    } else {
        bench::measure(&dem, &bench::paper_params(), steps, &threads)?
    };
    println!(
        "particles {}  coordination {:.2}  listed pairs {}",
        r.particles, r.coordination, r.listed_pairs
    );
    for run in &r.runs {
        println!(
            "threads {}  steps {}  wall {:.2} s  {:.3} M particle-steps/s (wall)  cpu {:.2} s  {:.3} M particle-steps per cpu-s  list builds {}",
            run.threads,
            run.steps,
            run.wall_s,
            run.particle_steps_per_s / 1e6,
            run.cpu_s,
            (r.particles * run.steps) as f64 / run.cpu_s / 1e6,
            run.neighbour_builds
        );
    }
    Ok(())
}
