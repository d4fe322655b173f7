//! The batch runner: turns job files into runs, with resume, fork, schedules, signals and
//! stop requests (docs/design.md, "Command line", "Run folder" and "Guarantees").
//!
//! The runner never touches a distribution function: it drives [`crate::sim::State`]
//! through `advance`, asks it for observations and checkpoint sections, and decides *when*
//! things happen. All schedules are in integer steps (time = step x dt), so a resumed run hits
//! exactly the same output and checkpoint steps as an uninterrupted one.

use crate::checkpoint::{self, CheckpointError};
use crate::job::JobError;
use crate::run::folder::RunFolder;
use crate::run::progress::Progress;
use crate::run::signals::StopSignals;
use crate::run::threads::{pool_sizes, CoreLimits};
use crate::sim::{Model, State, StateError, Unstable};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

/// Why a run did not finish. The command line maps each kind to its exit code: a job the
/// runner refuses (invalid, too large, incompatible with its checkpoints) to 2, an unstable
/// state to 3, everything else to 1.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The job file is invalid.
    #[error("{0}")]
    Job(#[from] JobError),
    /// The job's scene cannot become a simulation (nothing to simulate, insertion cannot fit,
    /// a fork that changes the domain or lattice).
    #[error("{job}: {source}")]
    Scene {
        /// Job name.
        job: String,
        /// What is wrong.
        source: StateError,
    },
    /// The job's parents form a cycle.
    #[error("cycle of parent jobs through {}", .0.display())]
    ParentCycle(PathBuf),
    /// The memory estimate exceeds the available memory.
    #[error("{job}: the memory estimate is {:.2} GB but only {:.2} GB are available; reduce the job or pass --force", *.need_bytes as f64 / 1e9, *.available_bytes as f64 / 1e9)]
    Memory {
        /// Job name.
        job: String,
        /// Estimated need (bytes).
        need_bytes: u64,
        /// Available (bytes).
        available_bytes: u64,
    },
    /// The guard stopped the run; the last good checkpoint is kept.
    #[error("numerical instability: {job}: {source}; the last good checkpoint in {} is kept", .checkpoints.display())]
    Unstable {
        /// Job name.
        job: String,
        /// What the guard saw.
        source: Unstable,
        /// The run's checkpoint folder.
        checkpoints: PathBuf,
    },
    /// A checkpoint would have been written from an unsound state; none was.
    #[error("numerical instability: {0}; no checkpoint written from this state")]
    UnsoundCheckpoint(Unstable),
    /// A checkpoint could not be read, verified or written.
    #[error("{}: {source}", .path.display())]
    Checkpoint {
        /// The file (or folder).
        path: PathBuf,
        /// What failed.
        source: CheckpointError,
    },
    /// A checkpoint holds a state that does not fit this job.
    #[error("{}: {source}", .path.display())]
    Restore {
        /// The checkpoint.
        path: PathBuf,
        /// What does not fit.
        source: StateError,
    },
    /// A run folder holds checkpoint files but none is valid.
    #[error("{job}: {} holds checkpoint files but none is valid; refusing to overwrite them (inspect them with `lbdem inspect`, or pass --fresh to start over)", .checkpoints.display())]
    NoValidCheckpoint {
        /// Job name.
        job: String,
        /// The checkpoint folder.
        checkpoints: PathBuf,
    },
    /// The run folder is held by another runner, or its lock cannot be taken.
    #[error("{0}")]
    Lock(#[from] crate::run::lock::LockError),
    /// An output (series, VTK, plots, summary) could not be written.
    #[error("{0}")]
    Output(#[from] crate::output::OutputError),
    /// Any other I/O failure, with what was being done.
    #[error("{context}: {source}")]
    Io {
        /// What was being done.
        context: String,
        /// The failure.
        source: std::io::Error,
    },
    /// The thread pool could not be built.
    #[error("thread pool: {0}")]
    ThreadPool(#[from] rayon::ThreadPoolBuildError),
    /// A job's thread panicked.
    #[error("a job's thread panicked")]
    Panicked,
}

impl RunError {
    fn io(context: impl Into<String>) -> impl FnOnce(std::io::Error) -> RunError {
        let context = context.into();
        move |source| RunError::Io { context, source }
    }
    fn checkpoint(path: &Path) -> impl FnOnce(CheckpointError) -> RunError + '_ {
        move |source| RunError::Checkpoint {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// How a job ended without error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Reached its end (final checkpoint written).
    Finished,
    /// Stopped by a signal, `--until` or the wall-clock limit, after a checkpoint (exit 75).
    Stopped,
}

/// What `lbdem run` was asked to do.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Job files, run in order.
    pub jobs: Vec<PathBuf>,
    /// Folder holding the run folders.
    pub runs_dir: PathBuf,
    /// Most worker threads (None: the cores this process may use, [`CoreLimits::cores`]).
    pub threads: Option<usize>,
    /// Delete the named jobs' checkpoints and outputs first.
    pub fresh: bool,
    /// Stop with a checkpoint once this much simulated time of the job is done (s).
    pub until_s: Option<f64>,
    /// Stop with a checkpoint after this much wall time.
    pub max_wall: Option<Duration>,
    /// Run even if the memory estimate exceeds the available memory.
    pub force: bool,
    /// Run the named jobs side by side.
    pub concurrent: bool,
}

/// What every job of one `lbdem run` shares.
pub struct RunContext {
    /// Folder of run folders.
    pub runs_dir: PathBuf,
    /// Installed signal flags.
    pub signals: StopSignals,
    /// Wall-clock deadline (from --max-wall or SLURM_JOB_END_TIME), if any.
    pub deadline: Option<Instant>,
    /// Run even if the memory estimate is too large.
    pub force: bool,
}

/// `lbdem run JOB...`: run each job in order, or side by side with `concurrent`. `Stopped` when
/// a job stopped with a checkpoint before its end; the first error otherwise.
pub fn run_jobs(opts: &RunOptions) -> Result<Outcome, RunError> {
    let signals = StopSignals::install().map_err(RunError::io("cannot install signal handlers"))?;
    let start = Instant::now();
    let mut deadline = opts.max_wall.map(|d| start + d);
    match crate::run::signals::slurm_deadline(Duration::ZERO) {
        Ok(Some(end)) => {
            let to_end = end
                .duration_since(std::time::SystemTime::now())
                .unwrap_or(Duration::ZERO);
            let left = to_end - crate::run::signals::end_time_margin(to_end);
            let slurm = start + left;
            info!(
                "SLURM_JOB_END_TIME: stopping with a checkpoint {:.0} s from now",
                left.as_secs_f64()
            );
            deadline = Some(deadline.map_or(slurm, |d| d.min(slurm)));
        }
        Ok(None) => {}
        Err(e) => warn!("ignoring SLURM_JOB_END_TIME: {e}"),
    }
    let ctx = RunContext {
        runs_dir: opts.runs_dir.clone(),
        signals,
        deadline,
        force: opts.force,
    };
    // The jobs run inside the pool (`install`), not beside it: the calling thread is then one
    // of the pool's workers, so a fork-join of the time step wakes no other thread when the
    // pool has one, and with more there is no idle main thread waiting on the workers.
    let limits = CoreLimits::of_this_process();
    let budget = limits.budget(opts.threads);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(budget)
        .build()?;
    let cap = opts
        .threads
        .map_or(String::new(), |t| format!(", --threads {t}"));
    let plural = if budget == 1 { "" } else { "s" };
    info!(
        "{budget} worker thread{plural} ({} cores usable{cap})",
        limits.cores()
    );
    if opts.concurrent && opts.jobs.len() > 1 {
        return run_concurrent(opts, &ctx, &pool);
    }
    let mut finished_runs = Vec::new();
    for job in &opts.jobs {
        let (outcome, dir) = pool
            .install(|| run_job(job, &ctx, opts.fresh, opts.until_s, &mut Vec::new()))
            .inspect_err(|e| error!("{}: {e}", job.display()))?;
        if outcome == Outcome::Stopped {
            info!("stopped; run `lbdem run` again to resume {}", dir.display());
            return Ok(Outcome::Stopped);
        }
        finished_runs.push(dir);
    }
    comparison_plots(&ctx.runs_dir, &finished_runs);
    Ok(Outcome::Finished)
}

/// The comparison figure of two or more finished runs; a failure is logged, not fatal (the
/// runs themselves are complete).
fn comparison_plots(runs_dir: &Path, finished_runs: &[PathBuf]) {
    if finished_runs.len() >= 2 {
        match crate::run::outputs::comparison_plots(runs_dir, finished_runs) {
            Ok(out) => println!("comparison plots written to {}", out.display()),
            Err(e) => warn!("comparison plots: {e}"),
        }
    }
}

/// `lbdem run --concurrent JOB...`: the named jobs side by side, each on its own thread with
/// its own rayon pool of a share of `pool`'s threads ([`pool_sizes`]), so that the jobs
/// together use the thread budget and do not oversubscribe the cores. Each job runs its own
/// parents first in its pool. Where two jobs' chains of parents meet (a shared parent, or one
/// named job the parent of another), the parents that still need running run first instead,
/// one at a time with all of `pool`'s threads, since a run folder admits one process.
///
/// A pool's size is fixed when its job starts: a job that ends early leaves its cores idle
/// (docs/architecture.md, "Concurrent jobs"). Each job is deterministic for any thread count,
/// so its result is bitwise that of a run alone. The error is that of the first job, in
/// command-line order, that failed, else `Stopped` if any stopped.
fn run_concurrent(
    opts: &RunOptions,
    ctx: &RunContext,
    pool: &rayon::ThreadPool,
) -> Result<Outcome, RunError> {
    // Parents go first, one at a time, only when two chains meet (a shared parent, or a named
    // job that is another's parent): otherwise each job runs its own parents on its own
    // threads, side by side with the others.
    let chains: Vec<Vec<PathBuf>> = opts
        .jobs
        .iter()
        .map(|j| {
            let mut c = vec![j.canonicalize().unwrap_or(j.clone())];
            c.extend(ancestors(j));
            c
        })
        .collect();
    let mut seen = std::collections::HashSet::new();
    let chains_meet = chains.iter().flatten().any(|p| !seen.insert(p.clone()));
    for job in opts.jobs.iter().filter(|_| chains_meet) {
        let outcome = pool
            .install(|| run_parents_first(job, ctx))
            .inspect_err(|e| error!("{}: {e}", job.display()))?;
        if outcome == Outcome::Stopped {
            info!("stopped; run `lbdem run` again to resume");
            return Ok(Outcome::Stopped);
        }
    }
    let total = pool.current_num_threads();
    let n_jobs = opts.jobs.len();
    let sizes = pool_sizes(total, n_jobs);
    info!(
        "running {n_jobs} jobs side by side on {total} threads: pools of {} threads",
        sizes
            .iter()
            .map(|n| n.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    crate::run::progress::set_plain_lines(true);
    crate::run::logging::set_single_run(false);
    let results: Vec<Result<(Outcome, PathBuf), RunError>> = std::thread::scope(|scope| {
        let handles: Vec<_> = opts
            .jobs
            .iter()
            .zip(sizes)
            .map(|(job, size)| {
                scope.spawn(move || {
                    let pool = rayon::ThreadPoolBuilder::new().num_threads(size).build()?;
                    pool.install(|| run_job(job, ctx, opts.fresh, opts.until_s, &mut Vec::new()))
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or(Err(RunError::Panicked)))
            .collect()
    });
    crate::run::progress::set_plain_lines(false);
    crate::run::logging::set_single_run(true);
    let mut first_error = None;
    let mut stopped = false;
    let mut finished_runs = Vec::new();
    for (job, r) in opts.jobs.iter().zip(results) {
        match r {
            Ok((Outcome::Finished, dir)) => finished_runs.push(dir),
            Ok((Outcome::Stopped, dir)) => {
                info!("stopped; run `lbdem run` again to resume {}", dir.display());
                stopped = true;
            }
            Err(e) => {
                error!("{}: {e}", job.display());
                first_error.get_or_insert(e);
            }
        }
    }
    if let Some(e) = first_error {
        return Err(e);
    }
    if stopped {
        return Ok(Outcome::Stopped);
    }
    comparison_plots(&ctx.runs_dir, &finished_runs);
    Ok(Outcome::Finished)
}

/// The parent job files of `job_path`, nearest first, canonicalised (only `[start] from` a job
/// file; stops at a file that does not load, at a cycle, or after 64 generations).
fn ancestors(job_path: &Path) -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = Vec::new();
    let mut cur = job_path.to_path_buf();
    while out.len() < 64 {
        let Ok(job) = crate::job::load_job(&cur) else {
            break;
        };
        let Ok(Some(crate::job::StartSource::ParentJob(parent))) = job.start_source() else {
            break;
        };
        let canon = parent.canonicalize().unwrap_or(parent.clone());
        if out.contains(&canon) {
            break;
        }
        out.push(canon);
        cur = parent;
    }
    out
}

/// Run the parent of `job_path`, when it is a job that has no final checkpoint yet (which runs
/// its own parents first); nothing for a job that starts fresh or from a checkpoint.
/// `Stopped` when a parent was stopped (signal, deadline) before its end.
fn run_parents_first(job_path: &Path, ctx: &RunContext) -> Result<Outcome, RunError> {
    let job = crate::job::load_job(job_path)?;
    if let Some(crate::job::StartSource::ParentJob(parent)) = job.start_source()? {
        let parent_job = crate::job::load_job(&parent)?;
        if !RunFolder::new(&ctx.runs_dir, parent_job.name())
            .final_checkpoint()
            .exists()
        {
            let canon = job_path.canonicalize().unwrap_or(job_path.to_path_buf());
            let (outcome, _) = run_job(&parent, ctx, false, None, &mut vec![canon])?;
            return Ok(outcome);
        }
    }
    Ok(Outcome::Finished)
}

/// Run one job (and, first, its parent job if that has no final checkpoint yet).
/// `chain` holds the job files above this one, to report a cycle of parents.
pub fn run_job(
    job_path: &Path,
    ctx: &RunContext,
    fresh: bool,
    until_s: Option<f64>,
    chain: &mut Vec<PathBuf>,
) -> Result<(Outcome, PathBuf), RunError> {
    let job = crate::job::load_job(job_path)?;
    let name = job.name().to_string();
    let folder = RunFolder::new(&ctx.runs_dir, &name);

    // The parent, when this is a fork: a checkpoint to start from.
    let parent_ckpt = match job.start_source()? {
        None => None,
        Some(crate::job::StartSource::ParentJob(parent)) => {
            let canon = parent.canonicalize().unwrap_or(parent.clone());
            if chain.contains(&canon) {
                return Err(RunError::ParentCycle(canon));
            }
            let parent_job = crate::job::load_job(&parent)?;
            let parent_folder = RunFolder::new(&ctx.runs_dir, parent_job.name());
            let final_ckpt = parent_folder.final_checkpoint();
            if !final_ckpt.exists() {
                info!(
                    "{name}: parent job {} has no final checkpoint yet; running it first",
                    parent.display()
                );
                chain.push(canon);
                let (outcome, _) = run_job(&parent, ctx, false, None, chain)?;
                chain.pop();
                if outcome == Outcome::Stopped {
                    return Ok((Outcome::Stopped, parent_folder.dir().to_path_buf()));
                }
            }
            Some(final_ckpt)
        }
        Some(crate::job::StartSource::RunFolder(dir)) => {
            Some(RunFolder::at(&dir).final_checkpoint())
        }
        Some(crate::job::StartSource::Checkpoint(file)) => Some(file),
    };

    let scene = job.to_scene()?;
    let model = Model::from_scene(&scene).map_err(|source| RunError::Scene {
        job: name.clone(),
        source,
    })?;

    // Memory: refuse before allocating anything if it cannot fit.
    let need = model.memory_estimate_bytes(&scene);
    if let Some(avail) = crate::run::folder::available_memory_bytes() {
        if need > avail && !ctx.force {
            return Err(RunError::Memory {
                job: name,
                need_bytes: need,
                available_bytes: avail,
            });
        }
    }

    folder
        .create()
        .map_err(RunError::io(folder.dir().display().to_string()))?;
    let _lock = crate::run::lock::RunLock::acquire(folder.dir())?;
    crate::run::logging::set_run_log(Some(&folder.run_log())).map_err(RunError::io("run.log"))?;
    let result = run_locked(
        &job,
        &scene,
        &model,
        &folder,
        parent_ckpt.as_deref(),
        ctx,
        fresh,
        until_s,
    );
    if let Err(e) = crate::run::logging::set_run_log(None) {
        warn!("run.log: {e}");
    }
    result.map(|o| (o, folder.dir().to_path_buf()))
}

/// Where a run starts: the newest valid checkpoint, a fork of the parent's, or the scene.
/// Returns the state and whether it was resumed.
fn starting_state(
    job: &crate::job::LoadedJob,
    scene: &crate::scene::Scene,
    model: &Model,
    folder: &RunFolder,
    parent_ckpt: Option<&Path>,
) -> Result<(State, bool), RunError> {
    let name = job.name();
    let newest = checkpoint::newest_valid(&folder.checkpoints())
        .map_err(RunError::checkpoint(&folder.checkpoints()))?;
    if let Some((path, ck)) = newest {
        crate::job::check_resume_compatible(job, &ck, parent_ckpt)?;
        let state = State::from_checkpoint(&ck, model).map_err(|source| RunError::Restore {
            path: path.clone(),
            source,
        })?;
        info!(
            "{name}: resuming from {} (step {}, t = {:.6} s)",
            path.display(),
            state.clock.step,
            state.clock.time_s()
        );
        return Ok((state, true));
    }
    if folder.has_checkpoint_files() {
        return Err(RunError::NoValidCheckpoint {
            job: name.to_string(),
            checkpoints: folder.checkpoints(),
        });
    }
    let scene_err = |source| RunError::Scene {
        job: name.to_string(),
        source,
    };
    let state = match parent_ckpt {
        None => State::from_scene(scene, model).map_err(scene_err)?,
        Some(p) => {
            let ck = checkpoint::Checkpoint::open(p)
                .and_then(|c| c.verify().map(|_| c))
                .map_err(RunError::checkpoint(p))?;
            let parent = State::from_checkpoint_any(&ck).map_err(|source| RunError::Restore {
                path: p.to_path_buf(),
                source,
            })?;
            info!(
                "{name}: forking {} (parent step {}, lineage t = {:.6} s)",
                p.display(),
                parent.clock.step,
                parent.clock.lineage_time_s()
            );
            let lineage = checkpoint::Lineage {
                parent_hash: ck.file_hash(),
                parent_path: p.display().to_string(),
                parent_job_name: ck.header().job_name.clone(),
                parent_step: ck.header().step,
                parent_time_s: ck.header().time_s,
            };
            let mut st = State::fork(parent, scene, model).map_err(scene_err)?;
            st.lineage = Some(lineage);
            st
        }
    };
    info!(
        "{name}: starting fresh ({})",
        if parent_ckpt.is_some() {
            "fork"
        } else {
            "new scene"
        }
    );
    folder
        .write_job_toml(&job.resolved_text())
        .map_err(RunError::io(folder.job_toml().display().to_string()))?;
    Ok((state, false))
}

/// Why the runner must stop now, if it must: a signal (`true`: the scheduler's grace period
/// applies) or the wall-clock deadline (`false`: the runner stops itself, in its own time).
fn stop_reason(ctx: &RunContext) -> Option<(String, bool)> {
    ctx.signals
        .stop_requested()
        .map(|r| {
            (
                r.to_string(),
                r != crate::run::signals::StopReason::Deadline,
            )
        })
        .or_else(|| {
            ctx.deadline
                .filter(|d| Instant::now() >= *d)
                .map(|_| ("the wall-clock limit".to_string(), false))
        })
}

/// What the runner knows of its stop checkpoint: the estimated write time, the grace period,
/// and the newest checkpoint written so far (the resume point if the stop checkpoint is not
/// written).
struct StopPlan {
    estimate_s: f64,
    grace: Option<Duration>,
    newest: Option<(u64, PathBuf)>,
}

impl StopPlan {
    /// Measures the stop checkpoint's write time on a sample written into the checkpoint
    /// folder, and says at the start whether it fits the grace period.
    fn new(
        name: &str,
        state: &State,
        folder: &RunFolder,
        sched: &crate::run::schedule::Schedule,
    ) -> Self {
        let newest = checkpoint::list_checkpoints(&folder.checkpoints())
            .into_iter()
            .find_map(|p| {
                match p
                    .file_name()
                    .and_then(|f| checkpoint::parse_checkpoint_file_name(&f.to_string_lossy()))
                {
                    Some(checkpoint::CheckpointSlot::Periodic(step)) => Some((step, p)),
                    _ => None,
                }
            });
        let setting = sched.on_stop_level;
        let estimate_s = match state.estimate_checkpoint_write(&folder.checkpoints(), setting) {
            Ok(e) => {
                let fits = sched.grace_period.map(|g| e.seconds() <= g.as_secs_f64());
                let msg = format!(
                    "{name}: a stop checkpoint ({}) of {:.1} MB takes about {:.2} s here ({:.0} MB/s on a {:.1} MB sample written now)",
                    setting.name(),
                    e.state_bytes as f64 / 1e6,
                    e.seconds(),
                    e.bytes_per_s() / 1e6,
                    e.sample_bytes as f64 / 1e6
                );
                match (fits, sched.grace_period) {
                    (Some(false), Some(g)) => warn!(
                        "{msg}: more than the grace period of {:.0} s, so on a stop signal the runner writes nothing and the newest periodic checkpoint is the resume point; checkpoint more often, or raise [checkpoint] grace_period (or {}) to the scheduler's",
                        g.as_secs_f64(),
                        crate::run::schedule::GRACE_PERIOD_ENV
                    ),
                    (_, Some(g)) => info!("{msg}, within the grace period of {:.0} s", g.as_secs_f64()),
                    _ => info!("{msg}"),
                }
                e.seconds()
            }
            Err(e) => {
                warn!("{name}: the stop checkpoint's write time could not be measured ({e}); a stop signal will write one regardless");
                0.0
            }
        };
        StopPlan {
            estimate_s,
            grace: sched.grace_period,
            newest,
        }
    }

    /// After a checkpoint: it is the newest, and its write time bounds the stop checkpoint's
    /// (which uses the faster setting or the same).
    fn wrote(&mut self, step: u64, path: PathBuf, seconds: f64, same_or_slower: bool) {
        if same_or_slower {
            self.estimate_s = self.estimate_s.min(seconds);
        }
        self.newest = Some((step, path));
    }

    /// Whether a stop checkpoint would finish within the grace period (always, without one
    /// or when there is no checkpoint to fall back on).
    fn fits(&self) -> bool {
        self.newest.is_none()
            || self
                .grace
                .is_none_or(|g| self.estimate_s <= g.as_secs_f64())
    }
}

/// The next step at which the runner must look at the state: an output, a checkpoint, a
/// stage's end, a settle check, a snapshot or `--until`.
fn next_event_step(
    state: &State,
    model: &Model,
    sched: &crate::run::schedule::Schedule,
    writer: &crate::run::outputs::Outputs,
    until_step: Option<u64>,
) -> u64 {
    let now = state.clock.step;
    let mut next = sched.next_event(now, state.stage_end_step(model));
    if model.deposition.is_some() {
        next = next.min((now / sched.settle_check_every + 1) * sched.settle_check_every);
    }
    if let Some(s) = writer
        .snapshot_steps
        .iter()
        .copied()
        .filter(|&s| s > now)
        .min()
    {
        next = next.min(s);
    }
    until_step.map_or(next, |u| next.min(u))
}

/// The run loop of one job whose run folder this process holds.
#[allow(clippy::too_many_arguments)]
fn run_locked(
    job: &crate::job::LoadedJob,
    scene: &crate::scene::Scene,
    model: &Model,
    folder: &RunFolder,
    parent_ckpt: Option<&Path>,
    ctx: &RunContext,
    fresh: bool,
    until_s: Option<f64>,
) -> Result<Outcome, RunError> {
    let name = job.name();
    if fresh {
        folder.clear_outputs().map_err(RunError::io("--fresh"))?;
        info!("{name}: --fresh: previous checkpoints and outputs removed");
    }
    let (mut state, resumed) = starting_state(job, scene, model, folder, parent_ckpt)?;
    // In the job's own log, since side by side each job has its own share of the threads.
    let threads = rayon::current_num_threads();
    info!(
        "{name}: pool of {threads} worker thread{}",
        if threads == 1 { "" } else { "s" }
    );
    info!("{name}: machine: {}", crate::host::describe());
    let mut writer =
        crate::run::outputs::Outputs::open(folder, &job.spec, scene, model, &state, resumed)?;
    let sched = crate::run::schedule::Schedule::from_job(&job.spec, model);
    // The guard runs before every series row (below); with rows at least as often as the
    // periodic guard of `State::advance`, that guard would only read the lattice a second
    // time at the steps both fall on.
    let rows_guard;
    let model = if sched.series_every <= model.guard_every {
        rows_guard = Model {
            guard_every: u64::MAX,
            ..model.clone()
        };
        &rows_guard
    } else {
        model
    };
    let until_step = until_s.map(|t| model.steps_for(t));
    let wall_start = Instant::now();
    let mut last_ckpt_wall = Instant::now();
    let mut progress = Progress::new(name, sched.end_step, state.clock.step, model);
    let first_step = state.clock.step;
    let unstable = |source| RunError::Unstable {
        job: name.to_string(),
        source,
        checkpoints: folder.checkpoints(),
    };

    let mut times = LoopTimes::default();
    let t = Instant::now();
    let mut stop_plan = StopPlan::new(name, &state, folder, &sched);
    times.startup += t.elapsed();
    let level = sched.level;
    let slower_or_same = level == sched.on_stop_level || level == checkpoint::Setting::Small;

    // Outputs at the very start (fresh runs only: a resume already has them).
    if !resumed {
        let t = Instant::now();
        state.refresh_covered_cells(model);
        times.startup += t.elapsed();
        let t = Instant::now();
        writer.observe(&state, model, None)?;
        times.rows += t.elapsed();
        times.row_count += 1;
        if sched.vtk_every.is_some() {
            let t = Instant::now();
            writer.vtk(&state, model)?;
            times.vtk += t.elapsed();
        }
    }

    // The step of a series row formed but not yet written: its fluid mass and guard come from
    // the next fluid step, which observes the state it starts from (`State::observe_next_step`)
    // instead of a read pass over the lattice of their own.
    let mut pending_row: Option<u64> = None;
    while !state.is_done() {
        let now = state.clock.step;
        if until_step.is_some_and(|u| now >= u) {
            if stop_plan.newest.as_ref().is_none_or(|(s, _)| *s != now) {
                write_checkpoint(&state, model, folder, job, &sched, false, level)?;
            }
            info!(
                "{name}: reached --until at t = {:.6} s",
                state.clock.time_s()
            );
            return Ok(Outcome::Stopped);
        }
        // Advance in chunks so signals and the wall clock are checked often.
        let next = next_event_step(&state, model, &sched, &writer, until_step);
        let target = if pending_row.is_some() {
            now + 1
        } else {
            next.min(now + model.chunk_steps().max(1))
        };
        let t = Instant::now();
        let advanced = state.advance(model, target - now);
        times.stepping += t.elapsed();
        if pending_row.take().is_some() {
            // The step decided the row's state first (a state unsound at the row's step
            // stops the run there, as the read pass before the row would have) and kept its
            // mass; a step that failed before its fluid step leaves none, and no row.
            let t = Instant::now();
            let mass = state.take_observed_mass();
            debug_assert!(mass.is_some() || advanced.is_err());
            if let Some(m) = mass {
                writer.finish_row(Some(m))?;
            }
            times.rows += t.elapsed();
        }
        advanced.map_err(|e| {
            let e = unstable(e);
            error!("{e}");
            e
        })?;
        state.apply_stage_transitions(model, sched.settle_check_every);
        progress.update(&state, model);

        let step = state.clock.step;
        let series_due = sched.is_series_step(step) || state.stage_just_changed();
        let vtk_due = sched.is_vtk_step(step);
        let t = Instant::now();
        let wall_due = sched
            .every_wall
            .is_some_and(|w| last_ckpt_wall.elapsed() >= w);
        let checkpoint_due = sched.is_checkpoint_step(step) || wall_due;
        // A row defers its mass and guard to the next step only where nothing else is written
        // at its step and a next step follows (otherwise the read pass decides, as before).
        let defer = series_due
            && !vtk_due
            && !checkpoint_due
            && !state.is_done()
            && !state.stage_just_changed()
            && until_step.is_none_or(|u| step < u)
            && !writer.snapshot_steps.contains(&step)
            && state.can_observe_in_step(model);
        let mut fluid_mass = None;
        if defer {
            state.check_particles().map_err(|e| {
                let e = unstable(e);
                error!("{e}");
                e
            })?;
            writer.begin_row(&state, model);
            state.observe_next_step();
            pending_row = Some(step);
            times.rows += t.elapsed();
            times.row_count += 1;
        } else if series_due || vtk_due {
            // The guard runs before every output, not only every `guard_every` steps, so no
            // non-finite or out-of-limit value reaches series.csv or a VTK file. Its pass
            // over the lattice also gives the series row's fluid mass.
            fluid_mass = state.guard_before_output(model).map_err(|e| {
                let e = unstable(e);
                error!("{e}");
                e
            })?;
        }
        if series_due && !defer {
            writer.observe(&state, model, fluid_mass)?;
            times.rows += t.elapsed();
            times.row_count += 1;
        }
        if vtk_due {
            // The guard's time goes with the VTK frame when no row shares it.
            let t = if series_due { Instant::now() } else { t };
            writer.vtk(&state, model)?;
            times.vtk += t.elapsed();
        }
        let t = Instant::now();
        writer.snapshot_if_due(&state, model)?;
        times.snapshots += t.elapsed();
        if checkpoint_due {
            let t = Instant::now();
            let (path, stats) = write_checkpoint(&state, model, folder, job, &sched, false, level)?;
            stop_plan.wrote(step, path, stats.seconds, slower_or_same);
            times.checkpoints += t.elapsed();
            last_ckpt_wall = Instant::now();
        }
        if let Some((reason, graced)) = stop_reason(ctx) {
            if let Some(row_step) = pending_row.take() {
                // The row waits for a step that will not come in this process: the read pass
                // gives its mass and guard now, before anything is written for the stop.
                debug_assert_eq!(row_step, step);
                state.cancel_observation();
                let t = Instant::now();
                let mass = state.guard_before_output(model).map_err(|e| {
                    let e = unstable(e);
                    error!("{e}");
                    e
                })?;
                writer.finish_row(mass)?;
                times.rows += t.elapsed();
            }
            if !state.is_done() {
                let t = state.clock.time_s();
                match &stop_plan.newest {
                    // A stop that arrives during (or right after) a checkpoint of this very
                    // step: that checkpoint is the resume point.
                    Some((s, p)) if *s == step => info!(
                        "{name}: stopped by {reason} at step {step} (t = {t:.6} s); the checkpoint of this step, {}, is the resume point; run again to resume",
                        p.display()
                    ),
                    Some((s, p)) if graced && !stop_plan.fits() => warn!(
                        "{name}: stopped by {reason} at step {step} (t = {t:.6} s) without writing a checkpoint: it would take about {:.1} s, more than the grace period; the resume point is {} (step {s}); run again to resume",
                        stop_plan.estimate_s,
                        p.display()
                    ),
                    _ => {
                        write_checkpoint(&state, model, folder, job, &sched, false, sched.on_stop_level)?;
                        info!("{name}: stopped by {reason} at step {step} (t = {t:.6} s) after writing a checkpoint; run again to resume");
                    }
                }
                progress.finish();
                return Ok(Outcome::Stopped);
            }
        }
    }
    progress.finish();
    let loop_wall = wall_start.elapsed();
    let t = Instant::now();
    write_checkpoint(&state, model, folder, job, &sched, true, level)?;
    writer.finish(&state, model)?;
    times.end = t.elapsed();
    let wall = wall_start.elapsed().as_secs_f64();
    let steps = state.clock.step - first_step;
    info!(
        "{name}: finished at t = {:.6} s ({} steps in this process) in {:.1} s wall; {}",
        state.clock.time_s(),
        steps,
        wall,
        model.speed_summary(steps, wall, &state)
    );
    let g = state.guard_log();
    if g.count > 0 {
        info!(
            "{name}: {} density excursions beyond max_density_deviation inside the hard band in this process, largest |rho - 1| {:.3}",
            g.count, g.peak
        );
    }
    info!("{name}: {}", times.summary(loop_wall, steps));
    Ok(Outcome::Finished)
}

/// Where the run loop's wall time went, for the summary at the end of a run: the time steps,
/// the guard and series rows, VTK frames, Fig. 2 snapshots, checkpoints, the final checkpoint
/// and plots, the start-up (the write-time sample of the grace-period estimate, the first
/// covered-cell build), and the rest, the runner's own work between steps (schedule, progress,
/// signals, clock).
#[derive(Default)]
struct LoopTimes {
    startup: Duration,
    stepping: Duration,
    rows: Duration,
    row_count: u64,
    vtk: Duration,
    snapshots: Duration,
    checkpoints: Duration,
    end: Duration,
}

impl LoopTimes {
    fn summary(&self, loop_wall: Duration, steps: u64) -> String {
        let s = |d: Duration| d.as_secs_f64();
        let rest = loop_wall
            .saturating_sub(
                self.startup
                    + self.stepping
                    + self.rows
                    + self.vtk
                    + self.snapshots
                    + self.checkpoints,
            )
            .as_secs_f64();
        format!(
            "wall time: start-up {:.2} s, steps {:.2} s, guard and series rows {:.3} s ({} rows, {:.2} ms each), VTK {:.2} s, snapshots {:.2} s, checkpoints {:.2} s, final checkpoint and plots {:.2} s, runner {:.2} us per step",
            s(self.startup),
            s(self.stepping),
            s(self.rows),
            self.row_count,
            1e3 * s(self.rows) / self.row_count.max(1) as f64,
            s(self.vtk),
            s(self.snapshots),
            s(self.checkpoints),
            s(self.end),
            1e6 * rest / steps.max(1) as f64,
        )
    }
}

/// Write a checkpoint (periodic or final) after checking the state is sound; returns its path
/// and what the write did.
fn write_checkpoint(
    state: &State,
    model: &Model,
    folder: &RunFolder,
    job: &crate::job::LoadedJob,
    sched: &crate::run::schedule::Schedule,
    final_: bool,
    setting: checkpoint::Setting,
) -> Result<(PathBuf, checkpoint::WriteStats), RunError> {
    state
        .check_sound(model)
        .map_err(RunError::UnsoundCheckpoint)?;
    let path = if final_ {
        folder.final_checkpoint()
    } else {
        folder
            .checkpoints()
            .join(checkpoint::checkpoint_file_name(state.clock.step))
    };
    let t0 = Instant::now();
    let stats = state
        .write_checkpoint(&path, job.name(), &job.resolved_text(), setting)
        .map_err(RunError::checkpoint(&path))?;
    info!(
        "checkpoint {} ({:.1} MB raw -> {:.1} MB, ratio {:.2}, {}, {:.2} s, {:.0} MB/s)",
        path.display(),
        stats.raw_bytes as f64 / 1e6,
        stats.stored_bytes as f64 / 1e6,
        stats.raw_bytes as f64 / stats.stored_bytes.max(1) as f64,
        setting.name(),
        t0.elapsed().as_secs_f64(),
        stats.raw_bytes as f64 / 1e6 / stats.seconds.max(1e-9)
    );
    checkpoint::prune(&folder.checkpoints(), sched.keep)
        .map_err(RunError::checkpoint(&folder.checkpoints()))?;
    Ok((path, stats))
}
