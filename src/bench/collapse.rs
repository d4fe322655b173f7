//! `lbdem bench collapse`: the column collapse against resolution and DEM sub-steps.
//!
//! For each collapse job given (typically jobs/quick/collapse-dense.toml and -loose.toml) and
//! each combination of `--cells-per-diameter`, `--dem-substeps`, `--lubrication` and `--seeds`,
//! the study writes a variant job (the original text with `name`, `[fluid] cells_per_diameter`,
//! `[particles] dem_substeps` and `lubrication` and, with `--end`, `[time] end` replaced; `[start] from` made absolute; no VTK)
//! to `OUT/jobs/`, runs it with the ordinary runner into `OUT/runs/` (or `--runs`) and reads its series back:
//! final runout, runout at 0.2 s, time to 95 % of the runout, mean excess pore pressure before
//! and after 0.4 s (the summary's definitions, output/summary.rs), and the wall time per
//! simulated second. Results go to collapse.csv, collapse.md and runout.png / pore_pressure.png
//! (every variant on one figure). Variants that differ only in resolution are extrapolated to
//! zero cell size (Richardson, bench/convergence.rs): convergence.md gives each group's final
//! runout distance per resolution, the observed (or, from two resolutions, assumed) order, the
//! extrapolated value and the resolution within 5 % of it; accuracy_cost.png plots each run's
//! error against that value over its wall time, log-log.
//!
//! The parents are run first, outside the timing. A parent with a fluid (the immersion before
//! release) gets a variant of its own at the variant's resolution and lubrication, since a fork
//! keeps its parent's lattice; the dry deposition at the top of the chain is shared by all
//! variants of one seed. With `--seeds`, the deposition (the job of the chain with a
//! `[particles.insert]` table) is run once per seed with its insertion's `seed` replaced, and
//! every job below it in the chain gets a variant of that seed: the run-to-run scatter of the
//! whole protocol.
//! Variants are ordinary runs: an interrupted study resumes each run from its checkpoints when
//! started again, and the wall time of each run is accumulated in `OUT/runs/<name>/bench-wall-s`
//! across such restarts.

use crate::bench::convergence::{limit_band, richardson, Extrapolation, NoExtrapolation};
use crate::bench::BenchError;
use crate::output::plot::{plot_pore_pressure, plot_runout, plot_xy, Curve, XyPlot};
use crate::output::series::read_series;
use crate::output::summary::{summarize, CollapseSeries};
use crate::run::runner::{run_job, Outcome, RunContext, RunError};
use crate::run::signals::StopSignals;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `lbdem bench collapse`.
#[derive(clap::Args, Debug, Clone)]
pub struct CollapseArgs {
    /// Collapse job files (each forks a deposition).
    #[arg(required = true)]
    pub jobs: Vec<PathBuf>,
    /// Resolutions in cells per grain diameter (default: each job's own).
    #[arg(long, value_delimiter = ',')]
    pub cells_per_diameter: Vec<f64>,
    /// DEM sub-steps per fluid step: whole numbers or `auto` (default: each job's own).
    #[arg(long, value_delimiter = ',')]
    pub dem_substeps: Vec<String>,
    /// Sub-grid lubrication of each variant: `none`, `normal` (default: each job's own).
    #[arg(long, value_delimiter = ',')]
    pub lubrication: Vec<String>,
    /// Insertion seeds of the deposition at the top of each chain (default: the job's own):
    /// one whole chain (deposition, immersion, collapse) per seed.
    #[arg(long, value_delimiter = ',')]
    pub seeds: Vec<u64>,
    /// Run the `--seeds` chains at this resolution only (cells per diameter), besides the job's
    /// own seed at every resolution: the run-to-run scatter at one resolution, as the
    /// extrapolation's band needs (default: every variant at every seed).
    #[arg(long)]
    pub seed_resolution: Option<f64>,
    /// Simulated time of each variant in seconds (default: each job's `[time] end`).
    #[arg(long)]
    pub end: Option<f64>,
    /// Folder of the run folders (default OUT/runs); point it at an existing one to reuse the
    /// depositions already run there.
    #[arg(long)]
    pub runs: Option<PathBuf>,
}

/// A variant's sub-step setting as written into its job file.
#[derive(Clone, Debug, PartialEq)]
enum SubstepsChoice {
    /// The job's own value.
    Job,
    /// `"auto"`.
    Auto,
    /// A fixed count.
    Fixed(i64),
}

impl SubstepsChoice {
    fn parse(s: &str) -> Result<Self, String> {
        let t = s.trim();
        if t.eq_ignore_ascii_case("auto") {
            return Ok(Self::Auto);
        }
        match t.parse::<i64>() {
            Ok(n) if n >= 1 => Ok(Self::Fixed(n)),
            _ => Err(format!(
                "--dem-substeps `{s}`: a whole number of at least 1, or `auto`"
            )),
        }
    }

    fn tag(&self) -> String {
        match self {
            Self::Job => "job".into(),
            Self::Auto => "auto".into(),
            Self::Fixed(n) => n.to_string(),
        }
    }
}

/// A variant's lubrication setting as written into its job file.
#[derive(Clone, Debug, PartialEq)]
enum LubricationChoice {
    /// The job's own value.
    Job,
    /// `"none"` or `"normal"`.
    Set(String),
}

impl LubricationChoice {
    fn parse(s: &str) -> Result<Self, String> {
        match s.trim() {
            t @ ("none" | "normal") => Ok(Self::Set(t.to_string())),
            _ => Err(format!("--lubrication `{s}`: `none` or `normal`")),
        }
    }

    fn tag(&self) -> String {
        match self {
            Self::Job => "job".into(),
            Self::Set(t) => t.clone(),
        }
    }
}

/// What a variant changes in its chain of parents: the resolution and lubrication of every job
/// with a fluid, and the insertion seed of the deposition.
#[derive(Clone, Debug, PartialEq)]
struct ChainChoice {
    cpd: Option<f64>,
    lub: LubricationChoice,
    seed: Option<u64>,
}

impl ChainChoice {
    /// The name suffix of a parent's variant: `-c{cpd}`, `-l{lub}`, `-seed{seed}` where set.
    fn fluid_tag(&self) -> String {
        let mut tag = String::new();
        if let Some(c) = self.cpd {
            tag += &format!("-c{}", format!("{c}").replace('.', "p"));
        }
        if let LubricationChoice::Set(l) = &self.lub {
            tag += &format!("-l{l}");
        }
        tag + &self.seed_tag()
    }

    fn seed_tag(&self) -> String {
        self.seed.map(|s| format!("-seed{s}")).unwrap_or_default()
    }
}

/// One measured variant.
#[derive(Clone, Debug)]
pub struct CollapseResult {
    /// Variant run name.
    pub name: String,
    /// The original job's name.
    pub job: String,
    /// Cells per diameter.
    pub cells_per_diameter: f64,
    /// Sub-steps as written (`auto`, a number, or the job's own).
    pub substeps: String,
    /// Lubrication as written (`none`, `normal`, or the job's own).
    pub lubrication: String,
    /// The deposition's insertion seed (`job` for the job's own).
    pub seed: String,
    /// Final runout L/L_i.
    pub final_runout: f64,
    /// Final runout distance (x_front - x_front(0)) / L_i, the summary's (and the paper's
    /// Fig. 3a) quantity.
    pub final_distance: f64,
    /// Runout at t = 0.2 s (interpolated), the acceptance's comparison time.
    pub runout_0p2: f64,
    /// Runout at t = 0.08 s, the paper's first snapshot.
    pub runout_0p08: f64,
    /// Final runout distance by the 99th-percentile front and by the gap rule.
    pub distance_p99: Option<f64>,
    /// See `distance_p99`.
    pub distance_gap: Option<f64>,
    /// Smallest and largest excess pore pressure (Pa).
    pub pressure_range_pa: Option<(f64, f64)>,
    /// Share of grains moved <= d at the paper's snapshot times (the Fig. 2 black class).
    pub immobile_share_at_s: Vec<(f64, f64)>,
    /// Lattice cells of the variant (0 for a dry one).
    pub cells: f64,
    /// Time to 95 % of the runout distance (s).
    pub t95_s: Option<f64>,
    /// Mean excess pore pressure over 0-0.4 s (Pa).
    pub pressure_early_pa: Option<f64>,
    /// Mean excess pore pressure over 0.4 s to the end (Pa).
    pub pressure_late_pa: Option<f64>,
    /// Simulated time reached (s).
    pub end_s: f64,
    /// Fluid steps taken.
    pub steps: f64,
    /// Wall time of the run (s), summed over restarts of the study.
    pub wall_s: f64,
    /// How the run ended: `finished`, `stopped` or the error.
    pub status: String,
    time: Vec<f64>,
    runout: Vec<f64>,
    pressure: Option<Vec<f64>>,
}

/// `y(x)` at `at` (x increasing), linearly interpolated; NaN outside the series (a run that
/// ended before `at` has no value there).
fn interpolate(x: &[f64], y: &[f64], at: f64) -> f64 {
    match (x.first(), x.last()) {
        (Some(&x0), Some(&x1)) if at >= x0 && at <= x1 => crate::output::summary::interp(x, y, at),
        _ => f64::NAN,
    }
}

/// The variant of `job` at `cpd` cells per diameter (its own sub-steps and lubrication), with
/// its fluid parents' variants, written into `jobs_dir`; the variant's path. For
/// `lbdem bench coupled --cells-per-diameter`.
pub(crate) fn resolution_variant(job: &Path, jobs_dir: &Path, cpd: f64) -> Result<PathBuf, String> {
    let chain = ChainChoice {
        cpd: Some(cpd),
        lub: LubricationChoice::Job,
        seed: None,
    };
    write_variant(job, jobs_dir, &chain, &SubstepsChoice::Job, None).map(|(path, ..)| path)
}

/// The (resolution, seed) of every chain of a study: each resolution at each seed, or, with a
/// `seed_resolution`, each resolution at the job's own seed and the seeds at that resolution
/// only (after the others, in the order given).
fn resolution_seed_pairs(
    cpds: &[Option<f64>],
    seeds: &[Option<u64>],
    seed_resolution: Option<f64>,
) -> Vec<(Option<f64>, Option<u64>)> {
    match seed_resolution {
        None => cpds
            .iter()
            .flat_map(|c| seeds.iter().map(move |s| (*c, *s)))
            .collect(),
        Some(at) => cpds
            .iter()
            .map(|c| (*c, None))
            .chain(seeds.iter().map(|s| (Some(at), *s)))
            .collect(),
    }
}

/// Write the variant job of `job_path` for (`chain`, `sub`) into `jobs_dir`; returns its path
/// and run name.
fn write_variant(
    job_path: &Path,
    jobs_dir: &Path,
    chain: &ChainChoice,
    sub: &SubstepsChoice,
    end: Option<f64>,
) -> Result<(PathBuf, String, String, f64), String> {
    let (cpd, lub) = (chain.cpd, &chain.lub);
    let text =
        std::fs::read_to_string(job_path).map_err(|e| format!("{}: {e}", job_path.display()))?;
    let mut table: toml::Table = text
        .parse()
        .map_err(|e| format!("{}: {e}", job_path.display()))?;
    let base = table
        .get("name")
        .and_then(|v| v.as_str())
        .ok_or_else(|| format!("{}: no `name`", job_path.display()))?
        .to_string();
    let dir = job_path.parent().unwrap_or(Path::new("."));
    let start = table
        .get_mut("start")
        .and_then(|v| v.as_table_mut())
        .ok_or_else(|| {
            format!(
                "{}: not a collapse job (no [start] from)",
                job_path.display()
            )
        })?;
    fork_from_variant(start, dir, jobs_dir, chain)?;
    let fluid = table
        .get_mut("fluid")
        .and_then(|v| v.as_table_mut())
        .ok_or_else(|| format!("{}: no [fluid] table", job_path.display()))?;
    let job_cpd = fluid
        .get("cells_per_diameter")
        .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)));
    let cpd_used = match cpd {
        Some(c) => {
            set_resolution(fluid, c);
            c
        }
        None => job_cpd.unwrap_or(f64::NAN),
    };
    let particles = table
        .get_mut("particles")
        .and_then(|v| v.as_table_mut())
        .ok_or_else(|| format!("{}: no [particles] table", job_path.display()))?;
    match sub {
        SubstepsChoice::Job => {}
        SubstepsChoice::Auto => {
            particles.insert("dem_substeps".into(), toml::Value::String("auto".into()));
        }
        SubstepsChoice::Fixed(n) => {
            particles.insert("dem_substeps".into(), toml::Value::Integer(*n));
        }
    }
    if let LubricationChoice::Set(l) = lub {
        particles.insert("lubrication".into(), toml::Value::String(l.clone()));
    }
    if let Some(out) = table.get_mut("output").and_then(|v| v.as_table_mut()) {
        out.remove("vtk_every");
    }
    if let Some(t) = end {
        if let Some(time) = table.get_mut("time").and_then(|v| v.as_table_mut()) {
            time.insert("end".into(), toml::Value::Float(t));
        }
    }
    let cpd_tag = if cpd_used.is_finite() {
        format!("{cpd_used}").replace('.', "p")
    } else {
        "job".into()
    };
    // The lubrication tag only where the study sets it, so earlier studies' names still hold.
    let lub_tag = match lub {
        LubricationChoice::Job => String::new(),
        LubricationChoice::Set(l) => format!("-l{l}"),
    };
    let name = format!(
        "{base}-c{cpd_tag}-s{}{lub_tag}{}",
        sub.tag(),
        chain.seed_tag()
    );
    let path = write_job(&mut table, &name, jobs_dir, &job_path.display().to_string())?;
    Ok((path, name, base, cpd_used))
}

/// Name the job `name` and write it to `jobs_dir/name.toml`, headed by where it came from.
fn write_job(
    table: &mut toml::Table,
    name: &str,
    jobs_dir: &Path,
    from: &str,
) -> Result<PathBuf, String> {
    table.insert("name".into(), toml::Value::String(name.to_string()));
    std::fs::create_dir_all(jobs_dir).map_err(|e| format!("{}: {e}", jobs_dir.display()))?;
    let path = jobs_dir.join(format!("{name}.toml"));
    let body = format!(
        "# Written by `lbdem bench collapse` from {from}\n{}",
        toml::to_string(&*table).map_err(|e| e.to_string())?
    );
    crate::output::write_atomic(&path, body.as_bytes()).map_err(|e| e.to_string())?;
    Ok(path)
}

/// The parent a variant forks from. A fork inherits its parent's lattice (and the grains'
/// model should be the same on both sides of the fork), so a parent that has a fluid (the
/// immersion before release) gets a variant of its own at the same resolution and lubrication,
/// written next to the collapse's (`{name}-c{cpd}{-l...}`), and so on up the chain; the first
/// dry parent (the deposition) is shared by every variant of one seed. With a seed, the dry
/// parent that inserts the grains gets a variant with that insertion seed (`{name}-seed{S}`),
/// and every job below it one of that seed too. Without anything to set, or for a parent that
/// is a checkpoint file, the parent itself.
fn parent_variant(from: &Path, jobs_dir: &Path, chain: &ChainChoice) -> Result<PathBuf, String> {
    if chain.cpd.is_none() && chain.lub == LubricationChoice::Job && chain.seed.is_none() {
        return Ok(from.to_path_buf());
    }
    if from.extension().and_then(|e| e.to_str()) != Some("toml") {
        return match chain.seed {
            Some(_) => Err(format!(
                "{}: a checkpoint has no insertion to seed (--seeds needs the chain's jobs)",
                from.display()
            )),
            None => Ok(from.to_path_buf()),
        };
    }
    let text = std::fs::read_to_string(from).map_err(|e| format!("{}: {e}", from.display()))?;
    let mut table: toml::Table = text
        .parse()
        .map_err(|e| format!("{}: {e}", from.display()))?;
    let base = table
        .get("name")
        .and_then(|v| v.as_str())
        .ok_or_else(|| format!("{}: no `name`", from.display()))?
        .to_string();
    let dir = from.parent().unwrap_or(Path::new("."));
    if !table.contains_key("fluid") {
        // A dry parent: shared by every resolution and lubrication; varied only by seed.
        let Some(seed) = chain.seed else {
            return Ok(from.to_path_buf());
        };
        let insert = table
            .get_mut("particles")
            .and_then(|v| v.as_table_mut())
            .and_then(|p| p.get_mut("insert"))
            .and_then(|v| v.as_table_mut());
        if let Some(insert) = insert {
            insert.insert("seed".into(), toml::Value::Integer(seed as i64));
        } else if let Some(start) = table.get_mut("start").and_then(|v| v.as_table_mut()) {
            let seed_only = ChainChoice {
                cpd: None,
                lub: LubricationChoice::Job,
                seed: chain.seed,
            };
            fork_from_variant(start, dir, jobs_dir, &seed_only)?;
        } else {
            return Err(format!(
                "{}: no [particles.insert] to seed and no [start] to follow (--seeds)",
                from.display()
            ));
        }
        return write_job(
            &mut table,
            &format!("{base}{}", chain.seed_tag()),
            jobs_dir,
            &format!("{} (the parent of a variant)", from.display()),
        );
    }
    if let Some(start) = table.get_mut("start").and_then(|v| v.as_table_mut()) {
        fork_from_variant(start, dir, jobs_dir, chain)?;
    }
    if let Some(c) = chain.cpd {
        let fluid = table
            .get_mut("fluid")
            .and_then(|v| v.as_table_mut())
            .ok_or_else(|| format!("{}: [fluid] is not a table", from.display()))?;
        set_resolution(fluid, c);
    }
    if let LubricationChoice::Set(l) = &chain.lub {
        if let Some(p) = table.get_mut("particles").and_then(|v| v.as_table_mut()) {
            p.insert("lubrication".into(), toml::Value::String(l.clone()));
        }
    }
    write_job(
        &mut table,
        &format!("{base}{}", chain.fluid_tag()),
        jobs_dir,
        &format!("{} (the parent of a variant)", from.display()),
    )
}

/// Point a `[start]` table's `from` (relative to `dir`) at the parent's variant
/// ([`parent_variant`]), as an absolute path.
fn fork_from_variant(
    start: &mut toml::Table,
    dir: &Path,
    jobs_dir: &Path,
    chain: &ChainChoice,
) -> Result<(), String> {
    if let Some(from) = start.get("from").and_then(|v| v.as_str()) {
        let abs = dir.join(from);
        let abs = abs.canonicalize().unwrap_or(abs);
        let parent = parent_variant(&abs, jobs_dir, chain)?;
        // A relative `jobs_dir` would otherwise be read relative to the variant's own folder.
        let parent = parent.canonicalize().unwrap_or(parent);
        start.insert(
            "from".into(),
            toml::Value::String(parent.display().to_string()),
        );
    }
    Ok(())
}

/// Give a `[fluid]` table the resolution `cpd` cells per diameter (in place of a cell size).
fn set_resolution(fluid: &mut toml::Table, cpd: f64) {
    fluid.remove("cell_size");
    fluid.insert("cells_per_diameter".into(), toml::Value::Float(cpd));
}

/// Run every unfinished job of `job`'s chain of parents, oldest first (a parent counts as done
/// when its final checkpoint exists in the runs folder).
fn ensure_parents(
    loaded: &crate::job::LoadedJob,
    ctx: &RunContext,
    runs_dir: &Path,
) -> Result<(), BenchError> {
    if let Ok(Some(crate::job::StartSource::ParentJob(parent))) = loaded.start_source() {
        let Ok(p) = crate::job::load_job(&parent) else {
            // The runner names the problem when it loads the parent.
            run_job(&parent, ctx, false, None, &mut Vec::new())?;
            return Ok(());
        };
        ensure_parents(&p, ctx, runs_dir)?;
        let done = crate::run::folder::RunFolder::new(runs_dir, p.name())
            .final_checkpoint()
            .exists();
        if !done {
            run_job(&parent, ctx, false, None, &mut Vec::new())?;
        }
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn read_result(
    runs_dir: &Path,
    name: &str,
    job: &str,
    cpd: f64,
    sub: &SubstepsChoice,
    chain: &ChainChoice,
    wall_s: f64,
    status: String,
) -> CollapseResult {
    let mut r = CollapseResult {
        name: name.into(),
        job: job.into(),
        cells_per_diameter: cpd,
        substeps: sub.tag(),
        lubrication: chain.lub.tag(),
        seed: chain.seed.map_or_else(|| "job".into(), |s| s.to_string()),
        final_runout: f64::NAN,
        final_distance: f64::NAN,
        runout_0p2: f64::NAN,
        runout_0p08: f64::NAN,
        distance_p99: None,
        distance_gap: None,
        pressure_range_pa: None,
        immobile_share_at_s: Vec::new(),
        cells: 0.0,
        t95_s: None,
        pressure_early_pa: None,
        pressure_late_pa: None,
        end_s: f64::NAN,
        steps: f64::NAN,
        wall_s,
        status,
        time: Vec::new(),
        runout: Vec::new(),
        pressure: None,
    };
    let Ok(series) = read_series(&runs_dir.join(name).join("series.csv")) else {
        return r;
    };
    let (Some(time), Some(runout)) = (series.column("time"), series.column("runout")) else {
        return r;
    };
    let pressure = series
        .pore_pressure_columns()
        .first()
        .and_then(|c| series.column(c));
    let front = series.column("front_x");
    let other_fronts: Vec<(String, Vec<f64>)> = ["front_p99_x", "front_gap_x"]
        .iter()
        .filter_map(|c| series.column(c).map(|v| (c.to_string(), v)))
        .collect();
    let immobile = series.column("immobile_share");
    let s = summarize(
        &CollapseSeries {
            time_s: &time,
            runout: &runout,
            front_x_m: front.as_deref(),
            pore_pressure_pa: pressure.as_deref(),
            runout_length_m: 0.025,
            other_fronts_m: &other_fronts,
            immobile_share: immobile.as_deref(),
            face_angle_deg: None,
        },
        None,
        0.4,
    );
    r.final_runout = s.final_runout;
    r.final_distance = s.final_runout_distance;
    r.runout_0p2 = interpolate(&time, &runout, 0.2);
    r.runout_0p08 = interpolate(&time, &runout, 0.08);
    let by_front = |name: &str| {
        s.runout_distance_by_front
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| *v)
    };
    r.distance_p99 = by_front("front_p99_x");
    r.distance_gap = by_front("front_gap_x");
    r.pressure_range_pa = s.pressure_range_pa;
    r.immobile_share_at_s = s.immobile_share_at_s.clone();
    r.t95_s = s.t95_s;
    r.pressure_early_pa = s.mean_pressure_early_pa;
    r.pressure_late_pa = s.mean_pressure_late_pa;
    r.end_s = s.end_time_s;
    r.steps = series
        .column("step")
        .and_then(|v| v.last().copied())
        .unwrap_or(f64::NAN);
    r.time = time;
    r.runout = runout;
    r.pressure = pressure;
    r
}

/// A status on one line without commas or table bars (it goes into CSV and Markdown cells).
fn one_line(s: &str) -> String {
    s.lines()
        .map(str::trim)
        .collect::<Vec<_>>()
        .join(" / ")
        .replace(',', ";")
        .replace('|', "/")
}

fn opt(v: Option<f64>, prec: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.prec$}"),
        _ => String::new(),
    }
}

/// CSV header of collapse.csv.
pub const COLLAPSE_CSV_HEADER: &str = "name,job,cells_per_diameter,dem_substeps,status,end_s,steps,final_runout,runout_at_0.2s,t95_s,mean_pressure_0_0.4s_pa,mean_pressure_0.4s_end_pa,wall_s,wall_per_simulated_s,lubrication,seed,runout_at_0.08s,final_distance_p99,final_distance_gap,pressure_min_pa,pressure_max_pa,immobile_share_at_snapshots,cells,final_distance";

fn csv_row(r: &CollapseResult) -> String {
    format!(
        "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
        r.name,
        r.job,
        r.cells_per_diameter,
        r.substeps,
        r.status,
        r.end_s,
        r.steps,
        r.final_runout,
        r.runout_0p2,
        opt(r.t95_s, 6),
        opt(r.pressure_early_pa, 6),
        opt(r.pressure_late_pa, 6),
        r.wall_s,
        r.wall_s / r.end_s,
        r.lubrication,
        r.seed,
        r.runout_0p08,
        opt(r.distance_p99, 6),
        opt(r.distance_gap, 6),
        opt(r.pressure_range_pa.map(|p| p.0), 6),
        opt(r.pressure_range_pa.map(|p| p.1), 6),
        shares(&r.immobile_share_at_s, " "),
        r.cells,
        r.final_distance
    )
}

/// The shares at the snapshot times, `sep`-separated (empty without them).
fn shares(v: &[(f64, f64)], sep: &str) -> String {
    v.iter()
        .map(|(_, x)| format!("{x:.2}"))
        .collect::<Vec<_>>()
        .join(sep)
}

/// The Markdown table of the study.
pub fn markdown(results: &[CollapseResult]) -> String {
    let mut m = String::new();
    let _ = writeln!(
        m,
        "| job | cells/d | DEM sub-steps | lubrication | seed | status | end (s) | final runout | final distance: thickness front / p99 / gap rule | runout at 0.08 / 0.2 s | t95 (s) | p 0-0.4 s (Pa) | p 0.4 s-end (Pa) | p extremes (Pa) | moved <= d at 0.08 / 0.224 / 0.384 / 0.624 / 1.904 s | cells x steps | wall (s) | wall per simulated s |"
    );
    let _ = writeln!(
        m,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for r in results {
        let _ = writeln!(
            m,
            "| {} | {} | {} | {} | {} | {} | {:.3} | {:.3} | {:.3} / {} / {} | {:.3} / {:.3} | {} | {} | {} | {} | {} | {:.3e} | {:.0} | {:.0} |",
            r.job,
            r.cells_per_diameter,
            r.substeps,
            r.lubrication,
            r.seed,
            r.status,
            r.end_s,
            r.final_runout,
            r.final_distance,
            opt(r.distance_p99, 3),
            opt(r.distance_gap, 3),
            r.runout_0p08,
            r.runout_0p2,
            opt(r.t95_s, 3),
            opt(r.pressure_early_pa, 2),
            opt(r.pressure_late_pa, 2),
            r.pressure_range_pa
                .map_or_else(String::new, |(a, b)| format!("{a:.1} / {b:.1}")),
            shares(&r.immobile_share_at_s, " / "),
            r.cells * r.steps,
            r.wall_s,
            r.wall_s / r.end_s
        );
    }
    let _ = writeln!(
        m,
        "\nRunouts are L/L_i; final distances are (x_front - x_front(0)) / L_i, by the thickness front and the other two. Paper (20 cells/d, 100 sub-steps): final runout distance (L - L_i)/L_i \
         1.45 (loose), 1.19 (dense), i.e. L/L_i 2.45 and 2.19; late pore pressure positive \
         (loose), negative (dense)."
    );
    m
}

/// Relative accuracy the convergence table asks of a resolution: within 5 % of the
/// extrapolated runout distance.
pub const CONVERGED_WITHIN: f64 = 0.05;

/// Finished variants that differ only in resolution, coarsest first.
struct ResolutionGroup<'a> {
    label: String,
    rows: Vec<&'a CollapseResult>,
}

fn resolution_groups(results: &[CollapseResult]) -> Vec<ResolutionGroup<'_>> {
    let mut groups: Vec<ResolutionGroup<'_>> = Vec::new();
    for r in results.iter().filter(|r| r.status == "finished") {
        let label = format!(
            "{}, {} sub-steps, lubrication {}, seed {}",
            r.job, r.substeps, r.lubrication, r.seed
        );
        match groups.iter_mut().find(|g| g.label == label) {
            Some(g) => g.rows.push(r),
            None => groups.push(ResolutionGroup {
                label,
                rows: vec![r],
            }),
        }
    }
    for g in &mut groups {
        g.rows
            .sort_by(|a, b| a.cells_per_diameter.total_cmp(&b.cells_per_diameter));
    }
    groups
}

/// The final runout distance of each row against cell size in diameters.
fn runout_points(rows: &[&CollapseResult]) -> Vec<(f64, f64)> {
    rows.iter()
        .map(|r| (1.0 / r.cells_per_diameter, r.final_distance))
        .collect()
}

/// The extrapolation of a group: observed from three resolutions, else first order assumed
/// (the immersed boundary's order for a moving, staircased surface; the table adds the
/// second-order alternative).
fn group_extrapolation(rows: &[&CollapseResult]) -> Result<Extrapolation, NoExtrapolation> {
    richardson(&runout_points(rows), 1.0)
}

/// The run-to-run scatter of a group's runout distance, from the study's seed variants.
#[derive(Clone, Copy, Debug, PartialEq)]
struct SeedScatter {
    /// Half the range of the final runout distance over the seeds.
    half_range: f64,
    /// Seeds it comes from (the job's own counts as one).
    seeds: usize,
    /// The resolution they ran at.
    cells_per_diameter: f64,
}

/// The scatter over insertion seeds of the variants that share `row`'s job, sub-steps and
/// lubrication: at the resolution with the most finished seeds (the coarsest of a tie), half
/// the range of their final runout distances. `None` without two seeds at one resolution.
fn seed_scatter(results: &[CollapseResult], row: &CollapseResult) -> Option<SeedScatter> {
    let same = |r: &&CollapseResult| {
        r.status == "finished"
            && r.job == row.job
            && r.substeps == row.substeps
            && r.lubrication == row.lubrication
    };
    let mut best: Option<SeedScatter> = None;
    let mut cpds: Vec<f64> = results
        .iter()
        .filter(same)
        .map(|r| r.cells_per_diameter)
        .collect();
    cpds.sort_by(f64::total_cmp);
    cpds.dedup();
    for cpd in cpds {
        let mut seen: Vec<&str> = Vec::new();
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for r in results
            .iter()
            .filter(same)
            .filter(|r| r.cells_per_diameter == cpd)
        {
            if !seen.contains(&r.seed.as_str()) {
                seen.push(&r.seed);
                lo = lo.min(r.final_distance);
                hi = hi.max(r.final_distance);
            }
        }
        if seen.len() >= 2 && best.is_none_or(|b| seen.len() > b.seeds) {
            best = Some(SeedScatter {
                half_range: 0.5 * (hi - lo),
                seeds: seen.len(),
                cells_per_diameter: cpd,
            });
        }
    }
    best
}

/// The convergence table: per group of resolutions, the runout distances, the order, the
/// extrapolated value and the resolution within [`CONVERGED_WITHIN`] of it.
pub fn convergence_markdown(results: &[CollapseResult]) -> String {
    let mut m = String::new();
    let groups = resolution_groups(results);
    let _ = writeln!(
        m,
        "| variants | cells/d: final runout distance | order | extrapolated | cells/d within {:.0} % | error of the finest | extrapolated within the seed scatter |",
        100.0 * CONVERGED_WITHIN
    );
    let _ = writeln!(m, "|---|---|---|---|---|---|---|");
    for g in groups.iter().filter(|g| g.rows.len() >= 2) {
        let values = g
            .rows
            .iter()
            .map(|r| format!("{}: {:.3}", r.cells_per_diameter, r.final_distance))
            .collect::<Vec<_>>()
            .join(", ");
        let pts = runout_points(&g.rows);
        let fits: Vec<Result<Extrapolation, NoExtrapolation>> = match group_extrapolation(&g.rows) {
            Ok(e) if !e.observed => vec![Ok(e), richardson(&pts, 2.0)],
            other => vec![other],
        };
        let scatter = seed_scatter(results, g.rows[0]);
        for fit in fits {
            let band = match scatter {
                None => "no seed variants".to_string(),
                Some(sc) => {
                    // The order only matters where it is assumed (two resolutions).
                    let order = fit.as_ref().map_or(1.0, |e| e.order);
                    match limit_band(&pts, sc.half_range, order) {
                        Some(b) => format!(
                            "{:.3} to {:.3} (+-{:.3}: {} seeds at {} cells/d{})",
                            b.low,
                            b.high,
                            sc.half_range,
                            sc.seeds,
                            sc.cells_per_diameter,
                            if b.refused > 0 {
                                format!("; {} of {} corners do not converge", b.refused, b.tried)
                            } else {
                                String::new()
                            }
                        ),
                        None => format!(
                            "none converges within +-{:.3} ({} seeds at {} cells/d)",
                            sc.half_range, sc.seeds, sc.cells_per_diameter
                        ),
                    }
                }
            };
            match fit {
                Ok(e) => {
                    let finest = pts.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
                    let _ = writeln!(
                        m,
                        "| {} | {values} | {:.2} ({}) | {:.3} | {} | {:+.1} % | {band} |",
                        g.label,
                        e.order,
                        if e.observed { "observed" } else { "assumed" },
                        e.limit,
                        match e.cell_size_within(CONVERGED_WITHIN) {
                            h if h.is_finite() => format!("{:.1}", 1.0 / h),
                            // No error left in the model: every resolution is within it.
                            _ => "any".to_string(),
                        },
                        100.0 * e.error_at(finest) / e.limit
                    );
                }
                Err(why) => {
                    let _ = writeln!(m, "| {} | {values} | {why} | | | | {band} |", g.label);
                }
            }
        }
    }
    let _ = writeln!(
        m,
        "\nRunout distance (x_front - x_front(0)) / L_i, as the run summaries; f(h) = f_0 + C h^p in the cell size h = d / (cells/d). \
         From two resolutions the order is assumed (1 and 2); from three or more it is observed \
         from the three finest. The last column repeats the fit with every point that enters it \
         moved by plus and minus half the range over the study's insertion seeds (`--seeds`), at \
         the resolution with the most seeds: the band the run-to-run scatter allows. \
         Paper (20 cells/d): 1.19 (dense), 1.45 (loose)."
    );
    m
}

/// The accuracy-cost curves: per group, each finished run's wall time and the relative error
/// of its runout distance against the group's extrapolation.
fn accuracy_cost_curves(results: &[CollapseResult]) -> Vec<(String, Vec<f64>, Vec<f64>)> {
    let mut curves = Vec::new();
    for g in resolution_groups(results) {
        let Ok(e) = group_extrapolation(&g.rows) else {
            continue;
        };
        // A log-log plot: runs on the extrapolated value (error 0) have no point on it.
        let (wall, err): (Vec<f64>, Vec<f64>) = g
            .rows
            .iter()
            .map(|r| (r.wall_s, ((r.final_distance - e.limit) / e.limit).abs()))
            .filter(|&(w, x)| w > 0.0 && x > 0.0 && x.is_finite())
            .unzip();
        if wall.is_empty() {
            continue;
        }
        let how = if e.observed {
            format!("p = {:.2}", e.order)
        } else {
            "p = 1 assumed".to_string()
        };
        curves.push((format!("{} ({how})", g.label), wall, err));
    }
    curves
}

fn wall_file(runs_dir: &Path, name: &str) -> PathBuf {
    runs_dir.join(name).join("bench-wall-s")
}

/// Run the study; returns the exit code.
pub fn run(args: &CollapseArgs, out: &Path) -> Result<(), BenchError> {
    let subs: Vec<SubstepsChoice> = if args.dem_substeps.is_empty() {
        vec![SubstepsChoice::Job]
    } else {
        args.dem_substeps
            .iter()
            .map(|s| SubstepsChoice::parse(s))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| BenchError::Invalid(vec![e]))?
    };
    if let Some(c) = args
        .cells_per_diameter
        .iter()
        .find(|c| !(c.is_finite() && **c >= 2.0))
    {
        return Err(BenchError::Invalid(vec![format!(
            "--cells-per-diameter {c}: at least 2"
        )]));
    }
    if let Some(c) = args.seed_resolution {
        if !(c.is_finite() && c >= 2.0) || args.seeds.is_empty() {
            return Err(BenchError::Invalid(vec![format!(
                "--seed-resolution {c}: at least 2 cells per diameter, with --seeds"
            )]));
        }
    }
    if let Some(e) = args.end.filter(|e| !(e.is_finite() && *e > 0.0)) {
        return Err(BenchError::Invalid(vec![format!(
            "--end {e}: a positive time in seconds"
        )]));
    }
    let lubs: Vec<LubricationChoice> = if args.lubrication.is_empty() {
        vec![LubricationChoice::Job]
    } else {
        args.lubrication
            .iter()
            .map(|s| LubricationChoice::parse(s))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| BenchError::Invalid(vec![e]))?
    };
    let cpds: Vec<Option<f64>> = if args.cells_per_diameter.is_empty() {
        vec![None]
    } else {
        args.cells_per_diameter.iter().map(|&c| Some(c)).collect()
    };
    let seeds: Vec<Option<u64>> = if args.seeds.is_empty() {
        vec![None]
    } else {
        args.seeds.iter().map(|&s| Some(s)).collect()
    };
    let signals =
        StopSignals::install().map_err(BenchError::io("cannot install signal handlers"))?;
    let runs_dir = args.runs.clone().unwrap_or_else(|| out.join("runs"));
    let jobs_dir = out.join("jobs");
    let ctx = RunContext {
        runs_dir: runs_dir.clone(),
        signals,
        deadline: None,
        force: false,
    };
    // Write and validate every variant before running any: a study that would fail at its
    // third variant after hours must be refused at once (exit 2), naming the problem.
    let mut variants = Vec::new();
    let mut problems = Vec::new();
    for job in &args.jobs {
        for (cpd, seed) in resolution_seed_pairs(&cpds, &seeds, args.seed_resolution) {
            for sub in &subs {
                for lub in &lubs {
                    let chain = ChainChoice {
                        cpd,
                        lub: lub.clone(),
                        seed,
                    };
                    match write_variant(job, &jobs_dir, &chain, sub, args.end) {
                        Ok((path, name, base, cpd_used)) => {
                            // to_scene resolves the parent's domain: a resolution that does not
                            // divide the tank is caught here. Its grid gives the variant's cells.
                            match crate::job::load_job(&path).and_then(|l| {
                                l.to_scene().map(|sc| {
                                    let cells = sc
                                        .fluid
                                        .map_or(0.0, |f| f.grid.iter().product::<usize>() as f64);
                                    (l, cells)
                                })
                            }) {
                                Ok((loaded, cells)) => variants.push((
                                    path,
                                    name,
                                    base,
                                    cpd_used,
                                    sub.clone(),
                                    chain,
                                    loaded,
                                    cells,
                                )),
                                Err(e) => problems.push(e.to_string()),
                            }
                        }
                        Err(e) => problems.push(e),
                    }
                }
            }
        }
    }
    if !problems.is_empty() {
        return Err(BenchError::Invalid(problems));
    }
    let mut results = Vec::new();
    for (path, name, base, cpd_used, sub, chain, loaded, cells) in &variants {
        // The parents first, outside the timing (each runs once for all the variants that
        // share it, or was run by an earlier study).
        ensure_parents(loaded, &ctx, &runs_dir)?;
        println!(
            "{name}: running ({cpd_used} cells/d, sub-steps {})",
            sub.tag()
        );
        let t0 = Instant::now();
        let outcome = run_job(path, &ctx, false, None, &mut Vec::new());
        let elapsed = t0.elapsed().as_secs_f64();
        let wf = wall_file(&runs_dir, name);
        let before: f64 = std::fs::read_to_string(&wf)
            .ok()
            .and_then(|s| s.trim().parse().ok())
            .unwrap_or(0.0);
        let wall = before + elapsed;
        // The wall time so far, kept so that a study resumed later adds to it.
        std::fs::write(&wf, format!("{wall}\n"))
            .map_err(BenchError::io(wf.display().to_string()))?;
        let status = match &outcome {
            Ok((Outcome::Finished, _)) => "finished".to_string(),
            Ok((Outcome::Stopped, _)) => "stopped".to_string(),
            Err(e @ RunError::Unstable { .. }) => format!("unstable: {e}"),
            Err(e) => format!("failed: {e}"),
        };
        let mut r = read_result(
            &runs_dir,
            name,
            base,
            *cpd_used,
            sub,
            chain,
            wall,
            one_line(&status),
        );
        r.cells = *cells;
        println!(
            "{name}: {} at t = {:.3} s, final runout {:.3}, at 0.2 s {:.3}, pore pressure {} / {} Pa, {:.0} s wall",
            r.status,
            r.end_s,
            r.final_runout,
            r.runout_0p2,
            opt(r.pressure_early_pa, 2),
            opt(r.pressure_late_pa, 2),
            r.wall_s
        );
        let stopped = matches!(outcome, Ok((Outcome::Stopped, _)));
        results.push(r);
        if stopped {
            // A signal or the wall-clock limit: leave the rest for the next invocation.
            break;
        }
    }
    write_results(out, &results)?;
    print!("{}", markdown(&results));
    if resolution_groups(&results)
        .iter()
        .any(|g| g.rows.len() >= 2)
    {
        print!("\n{}", convergence_markdown(&results));
    }
    Ok(())
}

fn write_results(out: &Path, results: &[CollapseResult]) -> Result<(), BenchError> {
    std::fs::create_dir_all(out).map_err(BenchError::io(out.display().to_string()))?;
    let mut csv = String::new();
    let _ = writeln!(csv, "{COLLAPSE_CSV_HEADER}");
    for r in results {
        let _ = writeln!(csv, "{}", csv_row(r));
    }
    let w = |name: &str, body: &str| crate::output::write_atomic(&out.join(name), body.as_bytes());
    w("collapse.csv", &csv)?;
    w("collapse.md", &markdown(results))?;
    w("convergence.md", &convergence_markdown(results))?;
    let cost = accuracy_cost_curves(results);
    if !cost.is_empty() {
        let curves: Vec<Curve<'_>> = cost
            .iter()
            .map(|(label, x, y)| Curve { label, x, y })
            .collect();
        plot_xy(
            &out.join("accuracy_cost.png"),
            &XyPlot {
                title: "Collapse: runout error against its extrapolation, over wall time",
                x_label: "wall time (s)",
                y_label: "|runout distance - extrapolated| / extrapolated",
                log_x: true,
                log_y: true,
                markers: true,
                lines: true,
                ..XyPlot::default()
            },
            &curves,
        )?;
    }
    let labels: Vec<String> = results
        .iter()
        .map(|r| {
            let lub = match r.lubrication.as_str() {
                "job" => String::new(),
                l => format!(", lub. {l}"),
            };
            let seed = match r.seed.as_str() {
                "job" => String::new(),
                s => format!(", seed {s}"),
            };
            format!(
                "{} {} c/d, {} sub{lub}{seed}",
                r.job, r.cells_per_diameter, r.substeps
            )
        })
        .collect();
    let runout: Vec<Curve<'_>> = results
        .iter()
        .zip(&labels)
        .filter(|(r, _)| !r.time.is_empty())
        .map(|(r, l)| Curve {
            label: l,
            x: &r.time,
            y: &r.runout,
        })
        .collect();
    if !runout.is_empty() {
        plot_runout(&out.join("runout.png"), &runout, &[])?;
    }
    let pressure: Vec<Curve<'_>> = results
        .iter()
        .zip(&labels)
        .filter_map(|(r, l)| {
            r.pressure.as_ref().map(|p| Curve {
                label: l,
                x: &r.time,
                y: p,
            })
        })
        .collect();
    if !pressure.is_empty() {
        plot_pore_pressure(&out.join("pore_pressure.png"), &pressure, "at probe 0")?;
    }
    println!("(written to {})", out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn substeps_parse() {
        assert_eq!(SubstepsChoice::parse("auto"), Ok(SubstepsChoice::Auto));
        assert_eq!(SubstepsChoice::parse(" 20 "), Ok(SubstepsChoice::Fixed(20)));
        assert!(SubstepsChoice::parse("0").is_err());
        assert!(SubstepsChoice::parse("x").is_err());
    }

    #[test]
    fn a_variant_in_a_relative_folder_names_a_parent_that_loads() {
        // The jobs folder as a user gives it (`--out study`): relative to the working directory,
        // while a variant's `from` is read relative to the variant's own folder.
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let rel = Path::new("target").join(format!("variant-rel-{}", std::process::id()));
        let cwd = std::env::current_dir().unwrap();
        assert_eq!(cwd.canonicalize().unwrap(), root.canonicalize().unwrap());
        let job = root.join("jobs/quick/collapse-dense.toml");
        let variant = resolution_variant(&job, &rel.join("jobs"), 5.0).unwrap();
        let loaded = crate::job::load_job(&variant).unwrap();
        match loaded.start_source() {
            Ok(Some(crate::job::StartSource::ParentJob(p))) => {
                assert!(p.is_absolute() && p.exists(), "{}", p.display());
                assert!(crate::job::load_job(&p).is_ok());
            }
            other => panic!("{other:?}"),
        }
        std::fs::remove_dir_all(root.join(&rel)).unwrap();
    }

    #[test]
    fn seeds_run_at_every_resolution_or_at_the_one_named() {
        let cpds = [Some(3.0), Some(4.0), Some(5.0)];
        let seeds = [Some(2), Some(3)];
        let all = resolution_seed_pairs(&cpds, &seeds, None);
        assert_eq!(all.len(), 6);
        assert!(all.contains(&(Some(5.0), Some(3))));
        let at3 = resolution_seed_pairs(&cpds, &seeds, Some(3.0));
        assert_eq!(
            at3,
            vec![
                (Some(3.0), None),
                (Some(4.0), None),
                (Some(5.0), None),
                (Some(3.0), Some(2)),
                (Some(3.0), Some(3)),
            ]
        );
        // Without --seeds the list is the resolutions at the job's own seed.
        assert_eq!(resolution_seed_pairs(&cpds, &[None], None).len(), 3);
    }

    #[test]
    fn lubrication_parse() {
        assert_eq!(
            LubricationChoice::parse(" normal"),
            Ok(LubricationChoice::Set("normal".into()))
        );
        assert_eq!(LubricationChoice::parse("none").unwrap().tag(), "none");
        assert!(LubricationChoice::parse("tangential").is_err());
    }

    #[test]
    fn interpolation() {
        let x = [0.0, 0.1, 0.3];
        let y = [1.0, 2.0, 4.0];
        assert!((interpolate(&x, &y, 0.2) - 3.0).abs() < 1e-12);
        assert!(interpolate(&x, &y, 0.5).is_nan());
    }

    fn synthetic(job: &str, cpd: f64, distance: f64, wall_s: f64) -> CollapseResult {
        CollapseResult {
            name: format!("{job}-c{cpd}"),
            job: job.into(),
            cells_per_diameter: cpd,
            substeps: "job".into(),
            lubrication: "job".into(),
            seed: "job".into(),
            final_runout: 1.0 + distance,
            final_distance: distance,
            runout_0p2: 1.2,
            runout_0p08: 1.05,
            distance_p99: Some(distance - 0.1),
            distance_gap: Some(distance + 0.05),
            pressure_range_pa: Some((-30.0, 1.0)),
            immobile_share_at_s: vec![(0.08, 0.8), (0.224, 0.6)],
            cells: 4.5e5,
            t95_s: Some(0.8),
            pressure_early_pa: Some(-20.0),
            pressure_late_pa: Some(-2.0),
            end_s: 1.904,
            steps: 1000.0,
            wall_s,
            status: "finished".into(),
            time: vec![0.0, 1.904],
            runout: vec![1.0, 1.0 + distance],
            pressure: Some(vec![0.0, -2.0]),
        }
    }

    #[test]
    fn resolutions_of_one_variant_are_extrapolated_and_plotted() {
        // f = 1.19 + 2 h^1.5 at 3, 4 and 5 cells per diameter; a second group at two
        // resolutions, and an unfinished run that must not count.
        let f = |cpd: f64| 1.19 + 2.0 * (1.0 / cpd).powf(1.5);
        let mut results = vec![
            synthetic("dense", 3.0, f(3.0), 700.0),
            synthetic("dense", 4.0, f(4.0), 3500.0),
            synthetic("dense", 5.0, f(5.0), 9000.0),
            synthetic("loose", 3.0, 1.562, 700.0),
            synthetic("loose", 4.0, 1.521, 3500.0),
        ];
        let mut stopped = synthetic("loose", 5.0, 0.1, 10.0);
        stopped.status = "stopped".into();
        results.push(stopped);
        let md = convergence_markdown(&results);
        let dense = md.lines().find(|l| l.starts_with("| dense")).unwrap();
        assert!(dense.contains("1.50 (observed)"), "{dense}");
        assert!(dense.contains("| 1.190 |"), "{dense}");
        // 2 h^1.5 = 0.05 * 1.19 at h = 0.0960: 10.4 cells per diameter.
        assert!(dense.contains("| 10.4 |"), "{dense}");
        let loose: Vec<&str> = md.lines().filter(|l| l.starts_with("| loose")).collect();
        assert_eq!(loose.len(), 2, "{md}");
        assert!(loose[0].contains("1.00 (assumed)") && loose[1].contains("2.00 (assumed)"));
        assert!(
            !loose[0].contains("5: "),
            "the stopped run is left out: {md}"
        );
        assert!(dense.contains("no seed variants"), "{dense}");
        // Two more seeds of the dense chain at 3 cells: distances 0.02 apart, so +-0.01.
        let mut seeded = results.clone();
        for (seed, d) in [("2", f(3.0) + 0.01), ("3", f(3.0) - 0.01)] {
            let mut r = synthetic("dense", 3.0, d, 700.0);
            r.seed = seed.into();
            seeded.push(r);
        }
        let md = convergence_markdown(&seeded);
        let dense = md
            .lines()
            .find(|l| l.starts_with("| dense") && l.contains("seed job"))
            .unwrap();
        let band = limit_band(
            &runout_points(&resolution_groups(&seeded)[0].rows),
            0.01,
            1.0,
        )
        .unwrap();
        assert!(
            dense.contains(&format!(
                "{:.3} to {:.3} (+-0.010: 3 seeds at 3 cells/d",
                band.low, band.high
            )),
            "{dense}"
        );
        assert!(band.low < 1.19 && band.high > 1.19);
        let flat = [
            synthetic("flat", 3.0, 1.2, 700.0),
            synthetic("flat", 4.0, 1.2, 3500.0),
        ];
        let flat_md = convergence_markdown(&flat);
        assert!(flat_md.contains("| 1.200 | any |"), "{flat_md}");
        let curves = accuracy_cost_curves(&results);
        assert_eq!(curves.len(), 2);
        let (_, wall, err) = &curves[0];
        assert_eq!(wall, &vec![700.0, 3500.0, 9000.0]);
        assert!((err[2] - 2.0 * 0.2f64.powf(1.5) / 1.19).abs() < 1e-9);
        let dir = tempfile::tempdir().unwrap();
        write_results(dir.path(), &results).unwrap();
        for f in ["collapse.csv", "convergence.md", "accuracy_cost.png"] {
            assert!(dir.path().join(f).is_file(), "{f}");
        }
    }
}
