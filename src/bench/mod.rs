//! `lbdem bench`: speed benchmarks of each kernel, measured on this machine, printed as a
//! table and written as CSV under `bench-results/`. Long accuracy-versus-cost studies live here
//! too (not in the test suite).

pub mod accuracy;
pub mod checkpoint;
pub mod collapse;
pub mod convergence;
pub mod coupled;
pub mod coupling;
pub mod dem;
pub mod lbm;
pub mod permeability;
pub mod speeds;
pub mod stability;

use std::path::PathBuf;

/// Arguments of `lbdem bench`.
#[derive(clap::Args, Debug, Clone)]
pub struct BenchArgs {
    /// Which benchmark.
    #[command(subcommand)]
    pub which: BenchWhich,
    /// Folder for the CSV results.
    #[arg(long, default_value = "bench-results", global = true)]
    pub out: PathBuf,
}

/// The benchmarks.
#[derive(clap::Subcommand, Debug, Clone)]
pub enum BenchWhich {
    /// Fluid kernel MLUPS (periodic 128^3, walls 256x128x64; f32, f64) next to the measured
    /// read-modify-write bandwidth roofline.
    Lbm {
        /// Thread counts to measure.
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<usize>,
        /// Timed steps per repeat.
        #[arg(long, default_value_t = 20)]
        steps: u64,
        /// Repeats (the median is reported).
        #[arg(long, default_value_t = 3)]
        reps: usize,
        /// Measure this grid instead (NXxNYxNZ, e.g. 144x127x129), periodic and with walls.
        #[arg(long, value_parser = parse_grid)]
        grid: Option<[usize; 3]>,
        /// Also time the fluid step with the partially saturated cells of a packed column (the
        /// quick collapse's load: 240 x 144 x 20 cells, 5,000 grains of 4 cells) against the
        /// plain step of the same lattice.
        #[arg(long)]
        covered: bool,
    },
    /// Checkpoint write and read MB/s, compression ratio and where the write's time goes
    /// (filter, compression, checksum, write calls, syncs), for each compression setting, on a
    /// real checkpoint's sections and on a synthetic lattice in motion.
    Checkpoint {
        /// Synthetic lattice in motion (NXxNYxNZ, f32, 19 directions); 1000x375x100 is 1/8 of
        /// the paper's cells.
        #[arg(long, value_parser = parse_grid, default_value = "96x96x96")]
        grid: [usize; 3],
        /// Also measure every section of a real checkpoint (e.g. a collapse run's).
        #[arg(long)]
        from: Option<PathBuf>,
        /// Thread counts to measure.
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<usize>,
        /// Repeats (the median is reported).
        #[arg(long, default_value_t = 3)]
        reps: usize,
        /// Skip the synthetic lattice.
        #[arg(long)]
        no_synthetic: bool,
    },
    /// Accuracy against cost: drag on a simple-cubic array against Sangani & Acrivos
    /// for several resolutions, collision operators, precisions and solid-fraction methods; f32
    /// against f64 over long runs.
    Accuracy(crate::bench::accuracy::Args),
    /// Stability maps: fluid (tau x lattice speed, BGK/TRT) and DEM (time step in
    /// Rayleigh times).
    Stability(crate::bench::stability::Args),
    /// The column collapse against resolution and DEM sub-steps: runs variants of
    /// collapse jobs and tabulates final runout, pore pressure and wall time per simulated
    /// second (collapse.csv, collapse.md, runout.png, pore_pressure.png).
    Collapse(crate::bench::collapse::CollapseArgs),
    /// DEM speed: particle-steps per second on a settled packing of the paper's
    /// grains (friction 0.4, dt 1e-7 s, skin 0.2 mm), neighbour-list maintenance included.
    Dem {
        /// Thread counts to measure.
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<usize>,
        /// Timed steps per repeat.
        #[arg(long, default_value_t = 3000)]
        steps: usize,
        /// Repeats (the median is reported).
        #[arg(long, default_value_t = 3)]
        reps: usize,
        /// Number of grains.
        #[arg(long, default_value_t = 9000)]
        grains: usize,
        /// A file to keep the settled packing in between runs (settling 9,000 grains takes a
        /// few minutes).
        #[arg(long)]
        cache: Option<PathBuf>,
        /// Also write the packing as a LIGGGHTS data file (atom_style granular: id, type,
        /// diameter, density, x, y, z; then velocities), so that LIGGGHTS can time the very
        /// same packing (assets/liggghts/same-packing.in reads it with `read_data`).
        #[arg(long, value_name = "FILE")]
        liggghts_data: Option<PathBuf>,
        /// The quick collapses' load instead: grains at E = 1e7 Pa, dt = 0.29 dt_R, 20 steps per
        /// `Dem::step` call as the coupled run's sub-steps (use its own --cache).
        #[arg(long)]
        quick: bool,
        /// Reorder the packing's particles in Morton order first.
        #[arg(long)]
        morton: bool,
        /// Print fingerprints (xxh3) of the state after this many steps, to compare two builds
        /// bit for bit.
        #[arg(long, value_name = "STEPS")]
        hash_steps: Option<usize>,
    },
    /// A collapse's coupled step against its parts (a plain fluid step of the same grid, the
    /// DEM sub-steps of the same grains), from the state the collapse starts in.
    Coupled {
        /// A coupled collapse job (a fork) whose parent's final checkpoint is in --runs.
        job: PathBuf,
        /// Folder of the run folders holding the parent.
        #[arg(long, default_value = "runs")]
        runs: PathBuf,
        /// Thread counts to measure.
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<usize>,
        /// Timed fluid steps per repeat.
        #[arg(long, default_value_t = 20)]
        steps: u64,
        /// Repeats (the median is reported).
        #[arg(long, default_value_t = 3)]
        reps: usize,
        /// Time the job at this resolution instead of its own: the variant chain of
        /// `bench collapse` is written to OUT/jobs, and the state is forked from the newest
        /// finished job up that chain (usually the deposition, the fluid then at rest).
        #[arg(long)]
        cells_per_diameter: Option<f64>,
    },
    /// Coupling cost per fluid step (solid fractions, B, u_s, forces) for a packing of the
    /// paper's grains at a given resolution, relative to a plain fluid step.
    Coupling {
        /// Cells per grain diameter.
        #[arg(long, value_delimiter = ',', default_value = "8,20")]
        cells_per_diameter: Vec<f64>,
        /// Number of grains.
        #[arg(long, default_value_t = crate::testing::packing::PAPER_GRAINS)]
        grains: usize,
    },
}

/// Why a benchmark failed. The command line maps [`BenchError::Invalid`] (and an invalid job of
/// a collapse study) to exit 2, an unstable case to 3, everything else to 1.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// The arguments (or a study's job variants) are invalid; one problem per line.
    #[error("{}", .0.join("\nerror: "))]
    Invalid(Vec<String>),
    /// A measured case became unstable where it must not.
    #[error("{0}")]
    Unstable(String),
    /// A run of the study failed.
    #[error("{0}")]
    Run(#[from] crate::run::runner::RunError),
    /// An accuracy study failed.
    #[error("{0}")]
    Accuracy(#[from] accuracy::AccuracyError),
    /// The DEM failed (settling a packing, a timed run).
    #[error("{0}")]
    Dem(#[from] crate::dem::DemError),
    /// A checkpoint could not be read or written.
    #[error("{}: {source}", .path.display())]
    Checkpoint {
        /// The file or folder.
        path: PathBuf,
        /// What failed.
        source: crate::checkpoint::CheckpointError,
    },
    /// A plot or result file could not be written.
    #[error("{0}")]
    Output(#[from] crate::output::OutputError),
    /// A result file could not be written.
    #[error("{context}: {source}")]
    Io {
        /// What was being written.
        context: String,
        /// The failure.
        source: std::io::Error,
    },
    /// A measured result contradicts what the benchmark guarantees.
    #[error("{0}")]
    Failed(String),
}

impl BenchError {
    pub(crate) fn io(context: impl Into<String>) -> impl FnOnce(std::io::Error) -> BenchError {
        let context = context.into();
        move |source| BenchError::Io { context, source }
    }
}

/// Write `rows` under `header` as `out/name`, and the machine that measured them
/// ([`crate::host::describe`]) as `out/name.machine.txt`.
pub(crate) fn write_csv(
    out: &std::path::Path,
    name: &str,
    header: &str,
    rows: &[String],
) -> Result<(), BenchError> {
    let path = out.join(name);
    let mut text = format!("{header}\n");
    for r in rows {
        text.push_str(r);
        text.push('\n');
    }
    let machine = out.join(format!("{name}.machine.txt"));
    std::fs::create_dir_all(out)
        .and_then(|_| std::fs::write(&path, text))
        .and_then(|_| std::fs::write(&machine, format!("{}\n", crate::host::describe())))
        .map_err(BenchError::io(path.display().to_string()))?;
    println!("(written to {})", path.display());
    Ok(())
}

/// `NXxNYxNZ`, every axis at least one cell.
fn parse_grid(v: &str) -> Result<[usize; 3], String> {
    let n: Vec<usize> = v
        .split('x')
        .map(|a| a.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("'{v}': {e}; expected NXxNYxNZ, e.g. 144x127x129"))?;
    match n[..] {
        [x, y, z] if x > 0 && y > 0 && z > 0 => Ok([x, y, z]),
        _ => Err(format!(
            "'{v}': expected three positive cell counts NXxNYxNZ, e.g. 144x127x129"
        )),
    }
}

/// Run a benchmark.
pub fn run(args: &BenchArgs) -> Result<(), BenchError> {
    let out = args.out.as_path();
    println!("machine: {}", crate::host::describe());
    match &args.which {
        BenchWhich::Lbm {
            threads,
            steps,
            reps,
            grid,
            covered,
        } => {
            if *covered {
                covered_cells_table(threads, *reps);
            }
            lbm_table(threads, steps, reps, grid, out)
        }
        BenchWhich::Checkpoint {
            grid,
            from,
            threads,
            reps,
            no_synthetic,
        } => checkpoint_table(*grid, from.as_deref(), threads, *reps, *no_synthetic, out),
        BenchWhich::Coupled {
            job,
            runs,
            threads,
            steps,
            reps,
            cells_per_diameter,
        } => {
            let job = match cells_per_diameter {
                Some(c) => crate::bench::collapse::resolution_variant(job, &out.join("jobs"), *c)
                    .map_err(|e| BenchError::Invalid(vec![e]))?,
                None => job.clone(),
            };
            let job = &job;
            let rows = crate::bench::coupled::run(job, runs, threads, *steps, *reps)?;
            println!("{} ({} steps x {} repeats):", job.display(), steps, reps);
            print!("{}", crate::bench::coupled::format_rows(&rows));
            let csv: Vec<String> = rows
                .iter()
                .map(|r| {
                    let [b, f, fo, d, o] = r.phases_s;
                    format!(
                        "{},{},{},{},{},{},{},{},{b},{f},{fo},{d},{o}",
                        r.threads,
                        r.cells,
                        r.grains,
                        r.substeps,
                        r.coupled_s,
                        r.fluid_s,
                        r.dem_s,
                        r.ratio()
                    )
                })
                .collect();
            write_csv(
                out,
                "coupled.csv",
                "threads,cells,grains,substeps,coupled_s,fluid_s,dem_s,ratio,build_s,fluid_psm_s,forces_s,dem_coupled_s,other_s",
                &csv,
            )
        }
        BenchWhich::Accuracy(a) => Ok(crate::bench::accuracy::run(a, out)?),
        BenchWhich::Stability(a) => crate::bench::stability::run(a, out),
        BenchWhich::Collapse(a) => crate::bench::collapse::run(a, out),
        BenchWhich::Dem {
            threads,
            steps,
            reps,
            grains,
            cache,
            liggghts_data,
            quick,
            morton,
            hash_steps,
        } => dem_table(
            &DemTable {
                threads,
                steps: *steps,
                reps: *reps,
                grains: *grains,
                cache: cache.as_deref(),
                liggghts_data: liggghts_data.as_deref(),
                quick: *quick,
                morton: *morton,
                hash_steps: *hash_steps,
            },
            out,
        ),
        BenchWhich::Coupling {
            cells_per_diameter,
            grains,
        } => coupling_table(cells_per_diameter, *grains, out),
    }
}

/// `lbdem bench lbm`: MLUPS of each case next to the roofline measured at each thread count.
fn lbm_table(
    threads: &[usize],
    steps: &u64,
    reps: &usize,
    grid: &Option<[usize; 3]>,
    out: &std::path::Path,
) -> Result<(), BenchError> {
    let grids = match grid {
        Some(n) => crate::bench::lbm::both_ways(*n),
        None => crate::bench::lbm::standard_grids(),
    };
    let mut rows = Vec::new();
    println!(
        "{:<22} {:>5} {:>7} {:>9} {:>8} {:>10} {:>9} {:>10}",
        "case", "prec", "threads", "MLUPS", "GB/s", "roofline", "fraction", "efficiency"
    );
    // Parallel efficiency against the fewest threads measured of the same case.
    let mut base: Vec<(String, crate::lbm::Precision, usize, f64)> = Vec::new();
    for &t in threads {
        let bw = crate::bench::lbm::update_bandwidth_gbs(t, 1 << 28, 9);
        for r in crate::bench::lbm::cases(&grids, &[t], *steps, *reps) {
            let bytes = 2.0 * 19.0 * r.precision.bytes() as f64;
            let roof = bw * 1e9 / bytes / 1e6;
            let eff = match base
                .iter()
                .find(|(c, p, _, _)| *c == r.case && *p == r.precision)
            {
                Some(&(_, _, t0, m0)) => parallel_efficiency(t0, m0, r.threads, r.mlups),
                None => {
                    base.push((r.case.clone(), r.precision, r.threads, r.mlups));
                    1.0
                }
            };
            println!(
                "{:<22} {:>5} {:>7} {:>9.1} {:>8.1} {:>10.1} {:>8.0}% {:>9.0}%",
                r.case,
                format!("{:?}", r.precision).to_lowercase(),
                r.threads,
                r.mlups,
                r.gbytes_s,
                roof,
                100.0 * r.mlups / roof,
                100.0 * eff
            );
            rows.push(format!(
                "{},{:?},{},{},{},{},{},{}",
                r.case, r.precision, r.threads, r.mlups, r.gbytes_s, bw, roof, eff
            ));
        }
    }
    write_csv(
        out,
        "lbm.csv",
        "case,precision,threads,mlups,gbytes_s,update_bandwidth_gbs,roofline_mlups,parallel_efficiency",
        &rows,
    )
}

/// Parallel efficiency of `rate` on `threads` threads against `base_rate` on `base_threads`:
/// (rate / base_rate) / (threads / base_threads); 1 is perfect scaling.
pub fn parallel_efficiency(base_threads: usize, base_rate: f64, threads: usize, rate: f64) -> f64 {
    (rate / base_rate) * (base_threads as f64 / threads.max(1) as f64)
}

/// `lbdem bench lbm --covered`: the fluid step with and without the covered cells of a packed
/// column, interleaved, best of `reps`.
fn covered_cells_table(threads: &[usize], reps: usize) {
    let grid = crate::lbm::Grid {
        n: [240, 144, 20],
        periodic: [false, false, true],
    };
    for &t in threads {
        let r = crate::bench::lbm::measure_psm(
            grid,
            crate::lbm::Precision::F32,
            t,
            5000,
            4.0,
            10,
            reps,
        );
        println!(
            "covered cells, f32, {t} threads: {} covered cells ({} entries) of {}; step {:.2} ms plain, {:.2} ms with the covered cells ({:.2}x)",
            r.covered_cells,
            r.entries,
            grid.cells(),
            1e3 * r.plain_step_s,
            1e3 * r.psm_step_s,
            r.psm_step_s / r.plain_step_s
        );
    }
}

/// `lbdem bench checkpoint`: write and read throughput, ratio and stage times per setting,
/// for a real checkpoint's sections and a synthetic lattice. The files are written in a scratch
/// folder under `out` (the disk the results go to, as a run folder would be).
fn checkpoint_table(
    grid: [usize; 3],
    from: Option<&std::path::Path>,
    threads: &[usize],
    reps: usize,
    no_synthetic: bool,
    out: &std::path::Path,
) -> Result<(), BenchError> {
    use crate::bench::checkpoint::{self as ck, BenchArray};
    let dir = out.join(format!("checkpoint-scratch-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(BenchError::io("scratch folder"))?;
    let ck_err = |path: &std::path::Path| {
        let path = path.to_path_buf();
        move |source| BenchError::Checkpoint { path, source }
    };
    let mut rows = Vec::new();
    if let Some(path) = from {
        let c = crate::checkpoint::Checkpoint::open(path).map_err(ck_err(path))?;
        let n = crate::sim::State::from_checkpoint_any(&c)
            .ok()
            .and_then(|s| s.fluid.as_ref().map(|f| f.grid().n));
        let mut floats = Vec::new();
        let mut halves = Vec::new();
        let mut bytes = Vec::new();
        for s in c.sections() {
            match s.kind {
                crate::checkpoint::SectionKind::F32 => {
                    floats.push((s.name.clone(), c.read_f32(&s.name).map_err(ck_err(path))?))
                }
                crate::checkpoint::SectionKind::F16 => {
                    halves.push((s.name.clone(), c.read_f16(&s.name).map_err(ck_err(path))?))
                }
                crate::checkpoint::SectionKind::F64 => {
                    return Err(BenchError::Invalid(vec![format!(
                        "{}: section '{}' is f64; the bench measures f32 states",
                        path.display(),
                        s.name
                    )]))
                }
                _ => bytes.push((
                    s.name.clone(),
                    c.read_section_bytes(&s.name).map_err(ck_err(path))?,
                )),
            }
        }
        let mut arrays: Vec<(&str, BenchArray<'_>)> = Vec::new();
        for (name, b) in &bytes {
            arrays.push((name, BenchArray::Bytes(b)));
        }
        for (name, v) in &floats {
            arrays.push((
                name,
                match n {
                    Some(n) => BenchArray::F32Lattice(v, n),
                    None => BenchArray::F32(v),
                },
            ));
        }
        for (name, v) in &halves {
            let Some(n) = n else {
                return Err(BenchError::Invalid(vec![format!(
                    "{}: a 16-bit section '{name}' without a lattice",
                    path.display()
                )]));
            };
            arrays.push((name, BenchArray::F16Lattice(v, n)));
        }
        let res = ck::run(&dir, &arrays, &ck::SETTINGS, threads, reps).map_err(ck_err(&dir))?;
        println!("{} (every section):", path.display());
        println!("{}", ck::format_results(&res));
        println!("compression ratio per section (sections of 1 kB or more):");
        println!("{}", ck::format_sections(&res, 1000));
        rows.extend(
            res.iter()
                .map(|r| ck::csv_row(&path.display().to_string(), r)),
        );
    }
    if !no_synthetic {
        let f = crate::testing::fluid::fluid_in_motion_f32(grid, 1);
        let arrays = [("fluid_f32", BenchArray::F32Lattice(&f, grid))];
        let res = ck::run(&dir, &arrays, &ck::SETTINGS, threads, reps).map_err(ck_err(&dir))?;
        let label = format!(
            "synthetic fluid in motion {}x{}x{}",
            grid[0], grid[1], grid[2]
        );
        println!("{label} (f32):");
        println!("{}", ck::format_results(&res));
        rows.extend(res.iter().map(|r| ck::csv_row(&label, r)));
    }
    // The scratch folder only held the benchmark's own files.
    if let Err(e) = std::fs::remove_dir_all(&dir) {
        tracing::warn!("{}: {e}", dir.display());
    }
    write_csv(out, "checkpoint.csv", ck::CSV_HEADER, &rows)
}

/// What `lbdem bench dem` measures.
struct DemTable<'a> {
    threads: &'a [usize],
    steps: usize,
    reps: usize,
    grains: usize,
    cache: Option<&'a std::path::Path>,
    liggghts_data: Option<&'a std::path::Path>,
    quick: bool,
    morton: bool,
    hash_steps: Option<usize>,
}

/// Fingerprints (xxh3 of the bincode encoding) of a packing after `k` steps.
fn dem_fingerprints(
    dem: &crate::dem::Dem,
    params: &crate::dem::DemParams,
    k: usize,
) -> Result<String, BenchError> {
    let mut d = dem.clone();
    d.invalidate_neighbours();
    d.step(params, k)?;
    let cfg = bincode::config::standard();
    let h = |v: Result<Vec<u8>, bincode::error::EncodeError>| {
        v.map(|b| format!("{:016x}", xxhash_rust::xxh3::xxh3_64(&b)))
            .map_err(|e| BenchError::Failed(format!("encoding the packing: {e}")))
    };
    Ok(format!(
        "hash after {k} steps: pos {} vel {} omega {} orient {} force {} contacts {}",
        h(bincode::serde::encode_to_vec(&d.particles.pos, cfg))?,
        h(bincode::serde::encode_to_vec(&d.particles.vel, cfg))?,
        h(bincode::serde::encode_to_vec(&d.particles.omega, cfg))?,
        h(bincode::serde::encode_to_vec(&d.particles.orient, cfg))?,
        h(bincode::serde::encode_to_vec(
            &d.particles.force_contact,
            cfg
        ))?,
        h(bincode::serde::encode_to_vec(&d.contacts, cfg))?,
    ))
}

/// `lbdem bench dem`: particle-steps per second on a settled packing.
fn dem_table(t: &DemTable<'_>, out: &std::path::Path) -> Result<(), BenchError> {
    let modulus = if t.quick { 1e7 } else { 1e9 };
    let (mut dem, _) = crate::testing::grains::cached_packing(t.grains, modulus, t.cache)?;
    if t.morton {
        let mut order = Vec::new();
        crate::dem::layout::morton_order(&dem.particles.pos, 0.8e-3, &mut order);
        dem.permute_particles(&order)?;
    }
    let (params, calls) = if t.quick {
        (crate::testing::grains::quick_collapse_params(&dem), 20)
    } else {
        (crate::testing::grains::paper_params(), t.steps.max(1))
    };
    if let Some(k) = t.hash_steps {
        println!("{}", dem_fingerprints(&dem, &params, k)?);
    }
    let (threads, steps, reps) = (t.threads, t.steps, t.reps);
    println!(
        "packing: {} grains, mean contacts per grain {:.3}",
        dem.particles.len(),
        dem.coordination_number()
    );
    if let Some(path) = t.liggghts_data {
        std::fs::write(path, liggghts_data_file(&dem))
            .map_err(BenchError::io(path.display().to_string()))?;
        println!("LIGGGHTS data file written to {}", path.display());
    }
    let mut rows = Vec::new();
    println!(
        "{:>7} {:>7} {:>6} {:>14} {:>12} {:>10}",
        "threads", "grains", "steps", "M p-steps/s", "list builds", "efficiency"
    );
    let mut base: Option<(usize, f64)> = None;
    for &t in threads {
        let mut rates = Vec::new();
        let mut builds = 0;
        for _ in 0..reps.max(1) {
            let r = crate::bench::dem::measure_calls(&dem, &params, steps, calls, &[t])?;
            rates.push(r.runs[0].particle_steps_per_s);
            builds = r.runs[0].neighbour_builds;
        }
        rates.sort_by(|a, b| a.total_cmp(b));
        let median = rates[rates.len() / 2];
        let (t0, m0) = *base.get_or_insert((t, median));
        let eff = parallel_efficiency(t0, m0, t, median);
        println!(
            "{t:>7} {:>7} {steps:>6} {:>14.3} {builds:>12} {:>9.0}%",
            dem.particles.len(),
            median / 1e6,
            100.0 * eff
        );
        rows.push(format!(
            "{t},{},{steps},{median},{builds},{eff}",
            dem.particles.len()
        ));
    }
    write_csv(
        out,
        "dem.csv",
        "threads,grains,steps,particle_steps_per_s,list_builds,parallel_efficiency",
        &rows,
    )
}

/// `lbdem bench coupling`: the coupling pass against a plain fluid step of the same lattice.
fn coupling_table(
    cells_per_diameter: &[f64],
    grains: usize,
    out: &std::path::Path,
) -> Result<(), BenchError> {
    let mut rows = Vec::new();
    for &c in cells_per_diameter {
        let scene = crate::testing::packing::paper_like_packing(grains, c, 1);
        let params = crate::coupling::CouplingParams::paper(1.0);
        let (t, _) = crate::bench::coupling::time_coupling(&scene, &params, 3);
        let grid = crate::lbm::Grid {
            n: scene.grid_n,
            periodic: scene.periodic,
        };
        let fluid = crate::bench::lbm::measure(
            grid,
            crate::lbm::Precision::F32,
            rayon::current_num_threads(),
            3,
            1,
        );
        let fluid_step_s = t.lattice_cells as f64 / (fluid.mlups * 1e6);
        let ratio = (t.build_s + t.forces_s) / fluid_step_s;
        println!(
            "{c} cells/d: {} grains, {} cells, {} covered, build {:.4} s + forces {:.4} s per step; plain fluid step {:.4} s; coupling / fluid = {:.2}",
            t.grains, t.lattice_cells, t.covered_cells, t.build_s, t.forces_s, fluid_step_s, ratio
        );
        rows.push(format!(
            "{c},{},{},{},{},{},{},{}",
            t.grains, t.lattice_cells, t.covered_cells, t.build_s, t.forces_s, fluid_step_s, ratio
        ));
    }
    write_csv(
        out,
        "coupling.csv",
        "cells_per_diameter,grains,cells,covered_cells,build_s,forces_s,fluid_step_s,ratio",
        &rows,
    )
}

/// The packing of `dem` as a LIGGGHTS (LAMMPS) data file for `atom_style granular`: the box is
/// the DEM domain, atoms are "id type diameter density x y z", velocities "id vx vy vz wx wy
/// wz". Tangential springs are not carried (LIGGGHTS starts its contacts afresh).
fn liggghts_data_file(dem: &crate::dem::Dem) -> String {
    use std::fmt::Write as _;
    let p = &dem.particles;
    let s = dem.domain.size_m;
    let mut t = String::new();
    let _ = writeln!(t, "LIGGGHTS data file: lbdem bench dem packing\n");
    let _ = writeln!(t, "{} atoms\n1 atom types\n", p.len());
    for (a, name) in ["x", "y", "z"].iter().enumerate() {
        let _ = writeln!(t, "0.0 {:.9e} {name}lo {name}hi", s[a]);
    }
    let _ = writeln!(t, "\nAtoms\n");
    for k in 0..p.len() {
        let d = 2.0 * p.radius[k];
        let rho = p.mass[k] / (std::f64::consts::PI / 6.0 * d * d * d);
        let x = p.pos[k];
        let _ = writeln!(
            t,
            "{} 1 {d:.9e} {rho:.6} {:.9e} {:.9e} {:.9e}",
            k + 1,
            x.x,
            x.y,
            x.z
        );
    }
    let _ = writeln!(t, "\nVelocities\n");
    for k in 0..p.len() {
        let (v, w) = (p.vel[k], p.omega[k]);
        let _ = writeln!(
            t,
            "{} {:.9e} {:.9e} {:.9e} {:.9e} {:.9e} {:.9e}",
            k + 1,
            v.x,
            v.y,
            v.z,
            w.x,
            w.y,
            w.z
        );
    }
    t
}

#[cfg(test)]
mod tests {
    #[test]
    fn parallel_efficiency_is_speedup_over_threads() {
        assert!((super::parallel_efficiency(1, 100.0, 2, 180.0) - 0.9).abs() < 1e-12);
        assert!((super::parallel_efficiency(2, 180.0, 4, 360.0) - 1.0).abs() < 1e-12);
    }
}
