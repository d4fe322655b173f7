//! The batch runner: turns job files into runs, with resume, fork, schedules, signals and
//! exit codes (DESIGN §4-7).
//!
//! The runner never touches a distribution function: it drives [`crate::state::State`]
//! through `advance`, asks it for observations and checkpoint sections, and decides *when*
//! things happen. All schedules are in integer steps (time = step x dt), so a resumed run hits
//! exactly the same output and checkpoint steps as an uninterrupted one.

use crate::checkpoint;
use crate::cli::{exit, RunArgs};
use crate::run::folder::RunFolder;
use crate::run::progress::Progress;
use crate::run::signals::StopSignals;
use crate::state::{Model, State};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use tracing::{error, info, warn};

/// Why a run did not finish.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Bad job file or usage (exit 2).
    #[error("{0}")]
    Invalid(String),
    /// Numerical instability (exit 3).
    #[error("numerical instability: {0}")]
    Unstable(String),
    /// Anything else (exit 1).
    #[error("{0}")]
    Failed(String),
}

impl RunError {
    /// The process exit code of DESIGN §4.
    pub fn exit_code(&self) -> i32 {
        match self {
            RunError::Invalid(_) => exit::INVALID,
            RunError::Unstable(_) => exit::UNSTABLE,
            RunError::Failed(_) => exit::FAILURE,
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

/// `lbdem run JOB...`: run each job in order; returns the exit code.
pub fn run_jobs(args: &RunArgs) -> i32 {
    let signals = match StopSignals::install() {
        Ok(s) => s,
        Err(e) => {
            error!("cannot install signal handlers: {e}");
            return exit::FAILURE;
        }
    };
    let start = Instant::now();
    let mut deadline = args.max_wall.map(|d| start + d);
    match crate::run::signals::slurm_deadline(Duration::from_secs(120)) {
        Ok(Some(end)) => {
            let left = end
                .duration_since(std::time::SystemTime::now())
                .unwrap_or(Duration::ZERO);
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
        runs_dir: args.runs.clone(),
        signals,
        deadline,
        force: args.force,
    };
    // The jobs run inside the pool (`install`), not beside it: the calling thread is then one
    // of the pool's workers, so a fork-join of the time step wakes no other thread when the
    // pool has one, and with more there is no idle main thread waiting on the workers
    // (futex wake-ups were ~5 % of a 1-thread collapse step when the main thread drove the
    // global pool).
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = args.threads {
        builder = builder.num_threads(n.max(1));
    }
    let pool = match builder.build() {
        Ok(p) => p,
        Err(e) => {
            error!("thread pool: {e}");
            return exit::FAILURE;
        }
    };
    if args.concurrent && args.jobs.len() > 1 {
        return run_concurrent(args, &ctx, &pool);
    }
    let mut finished_runs = Vec::new();
    for job in &args.jobs {
        match pool.install(|| run_job(job, &ctx, args.fresh, args.until, &mut Vec::new())) {
            Ok((Outcome::Finished, dir)) => finished_runs.push(dir),
            Ok((Outcome::Stopped, dir)) => {
                info!("stopped; run `lbdem run` again to resume {}", dir.display());
                return exit::STOPPED;
            }
            Err(e) => {
                error!("{}: {e}", job.display());
                eprintln!("error: {e}");
                return e.exit_code();
            }
        }
    }
    if finished_runs.len() >= 2 {
        if let Err(e) = crate::cli::commands::comparison_plots(&ctx.runs_dir, &finished_runs) {
            warn!("comparison plots: {e}");
        }
    }
    exit::OK
}

/// `lbdem run --concurrent JOB...`: the named jobs side by side, each on its own thread with
/// its own rayon pool of all the threads (`--threads`, or one per core); the operating system
/// shares the cores between the pools, and when one job ends the others get its cores. Each
/// job runs its own parents first in its pool. Where two jobs' chains of parents meet (a
/// shared parent, or one named job the parent of another), the parents that still need running
/// run first instead, one at a time, since a run folder admits one process.
///
/// Why full pools (measured on the 2-core machine, session 5): two 0.1 s windows of the quick
/// collapses side by side took 34.9 / 32.8 s with 2 threads each against 35.9 / 32.3 s with 1
/// each, so the oversubscription costs nothing while both run; the two quick depositions took
/// 36.4 / 14.4 s against 44.5 / 14.7 s, the dense one finishing on both cores. Splitting the
/// threads (session 4) left a core idle for the last 108 s of the pipeline. One pool shared
/// by the jobs was slower still (851 s against 807 s in session 4): the dense deposition's
/// small DEM tasks queued behind the loose collapse's. Measured only on 2 cores: on a large
/// machine `--threads` caps every job's pool. Each job is deterministic for any
/// thread count, so its result is bitwise that of a run alone. The exit code is that of the
/// first job, in command-line order, that failed, else 75 if any stopped, else 0.
fn run_concurrent(args: &RunArgs, ctx: &RunContext, pool: &rayon::ThreadPool) -> i32 {
    // Parents go first, one at a time, only when two chains meet (a shared parent, or a named
    // job that is another's parent): otherwise each job runs its own parents on its own
    // threads, side by side with the others.
    let chains: Vec<Vec<PathBuf>> = args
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
    for job in args.jobs.iter().filter(|_| chains_meet) {
        match pool.install(|| run_parents_first(job, ctx)) {
            Ok(Outcome::Finished) => {}
            Ok(Outcome::Stopped) => {
                info!("stopped; run `lbdem run` again to resume");
                return exit::STOPPED;
            }
            Err(e) => {
                error!("{}: {e}", job.display());
                eprintln!("error: {e}");
                return e.exit_code();
            }
        }
    }
    let total = pool.current_num_threads();
    let n_jobs = args.jobs.len();
    info!("running {n_jobs} jobs side by side, each with a pool of {total} threads");
    crate::run::progress::set_plain_lines(true);
    crate::run::logging::set_single_run(false);
    let results: Vec<Result<(Outcome, PathBuf), RunError>> = std::thread::scope(|scope| {
        let handles: Vec<_> = args
            .jobs
            .iter()
            .map(|job| {
                scope.spawn(move || {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(total)
                        .build()
                        .map_err(|e| RunError::Failed(format!("thread pool: {e}")))?;
                    pool.install(|| run_job(job, ctx, args.fresh, args.until, &mut Vec::new()))
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(RunError::Failed("a job's thread panicked".into())))
            })
            .collect()
    });
    crate::run::progress::set_plain_lines(false);
    crate::run::logging::set_single_run(true);
    let mut code = exit::OK;
    let mut finished_runs = Vec::new();
    for (job, r) in args.jobs.iter().zip(results) {
        match r {
            Ok((Outcome::Finished, dir)) => finished_runs.push(dir),
            Ok((Outcome::Stopped, dir)) => {
                info!("stopped; run `lbdem run` again to resume {}", dir.display());
                if code == exit::OK {
                    code = exit::STOPPED;
                }
            }
            Err(e) => {
                error!("{}: {e}", job.display());
                eprintln!("error: {e}");
                if code == exit::OK || code == exit::STOPPED {
                    code = e.exit_code();
                }
            }
        }
    }
    if code == exit::OK && finished_runs.len() >= 2 {
        if let Err(e) = crate::cli::commands::comparison_plots(&ctx.runs_dir, &finished_runs) {
            warn!("comparison plots: {e}");
        }
    }
    code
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
    let job = crate::job::load_job(job_path).map_err(|e| RunError::Invalid(e.to_string()))?;
    if let Some(crate::job::StartSource::ParentJob(parent)) = job
        .start_source()
        .map_err(|e| RunError::Invalid(e.to_string()))?
    {
        let parent_job =
            crate::job::load_job(&parent).map_err(|e| RunError::Invalid(e.to_string()))?;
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
    let job = crate::job::load_job(job_path).map_err(|e| RunError::Invalid(e.to_string()))?;
    let name = job.name().to_string();
    let folder = RunFolder::new(&ctx.runs_dir, &name);

    // The parent, when this is a fork: a checkpoint to start from.
    let parent_ckpt = match job
        .start_source()
        .map_err(|e| RunError::Invalid(e.to_string()))?
    {
        None => None,
        Some(crate::job::StartSource::ParentJob(parent)) => {
            let canon = parent.canonicalize().unwrap_or(parent.clone());
            if chain.contains(&canon) {
                return Err(RunError::Invalid(format!(
                    "cycle of parent jobs through {}",
                    canon.display()
                )));
            }
            let parent_job =
                crate::job::load_job(&parent).map_err(|e| RunError::Invalid(e.to_string()))?;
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

    let scene = job
        .to_scene()
        .map_err(|e| RunError::Invalid(e.to_string()))?;
    let model = Model::from_scene(&scene).map_err(|e| RunError::Invalid(e.to_string()))?;

    // Memory: refuse before allocating anything if it cannot fit.
    let need = model.memory_estimate_bytes(&scene);
    if let Some(avail) = crate::run::folder::available_memory_bytes() {
        if need > avail && !ctx.force {
            return Err(RunError::Invalid(format!(
                "{name}: the memory estimate is {:.2} GB but only {:.2} GB are available; reduce the job or pass --force",
                need as f64 / 1e9,
                avail as f64 / 1e9
            )));
        }
    }

    folder
        .create()
        .map_err(|e| RunError::Failed(format!("{}: {e}", folder.dir().display())))?;
    let _lock = crate::run::lock::RunLock::acquire(folder.dir())
        .map_err(|e| RunError::Failed(e.to_string()))?;
    crate::run::logging::set_run_log(Some(&folder.run_log()))
        .map_err(|e| RunError::Failed(format!("run.log: {e}")))?;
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
    let _ = crate::run::logging::set_run_log(None);
    result.map(|o| (o, folder.dir().to_path_buf()))
}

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
        folder
            .clear_outputs()
            .map_err(|e| RunError::Failed(format!("--fresh: {e}")))?;
        info!("{name}: --fresh: previous checkpoints and outputs removed");
    }

    // Resume from the newest valid checkpoint, or start (fresh scene or fork of the parent).
    let newest = checkpoint::newest_valid(&folder.checkpoints())
        .map_err(|e| RunError::Failed(e.to_string()))?;
    let (mut state, resumed) = match newest {
        Some((path, ck)) => {
            crate::job::check_resume_compatible(job, &ck)
                .map_err(|e| RunError::Invalid(e.to_string()))?;
            let state = State::from_checkpoint(&ck, model)
                .map_err(|e| RunError::Failed(format!("{}: {e}", path.display())))?;
            info!(
                "{name}: resuming from {} (step {}, t = {:.6} s)",
                path.display(),
                state.clock.step,
                state.clock.time_s()
            );
            (state, true)
        }
        None => {
            if folder.has_checkpoint_files() {
                return Err(RunError::Failed(format!(
                    "{name}: {} holds checkpoint files but none is valid; refusing to overwrite them (inspect them with `lbdem inspect`, or pass --fresh to start over)",
                    folder.checkpoints().display()
                )));
            }
            let state = match parent_ckpt {
                None => State::from_scene(scene, model)
                    .map_err(|e| RunError::Invalid(format!("{name}: {e}")))?,
                Some(p) => {
                    let ck = checkpoint::Checkpoint::open(p)
                        .and_then(|c| c.verify().map(|_| c))
                        .map_err(|e| {
                            RunError::Failed(format!(
                                "{name}: parent checkpoint {}: {e}",
                                p.display()
                            ))
                        })?;
                    let parent = State::from_checkpoint_any(&ck)
                        .map_err(|e| RunError::Failed(format!("{}: {e}", p.display())))?;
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
                    let mut st = State::fork(parent, scene, model)
                        .map_err(|e| RunError::Invalid(format!("{name}: {e}")))?;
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
                .map_err(|e| RunError::Failed(e.to_string()))?;
            (state, false)
        }
    };
    let mut writer =
        crate::run::outputs::Outputs::open(folder, &job.spec, scene, model, &state, resumed)
            .map_err(|e| RunError::Failed(e.to_string()))?;
    let sched = crate::run::schedule::Schedule::from_job(&job.spec, model);
    let until_step = until_s.map(|t| model.steps_for(t));
    let wall_start = Instant::now();
    let mut last_ckpt_wall = Instant::now();
    let mut progress = Progress::new(name, sched.end_step, state.clock.step, model);
    let first_step = state.clock.step;

    // Outputs at the very start (fresh runs only: a resume already has them).
    if !resumed {
        writer
            .observe(&state, model)
            .map_err(|e| RunError::Failed(e.to_string()))?;
        if sched.vtk_every.is_some() {
            writer
                .vtk(&state, model)
                .map_err(|e| RunError::Failed(e.to_string()))?;
        }
    }

    loop {
        if state.is_done() {
            break;
        }
        // Where the next event is, in steps.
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
        if let Some(u) = until_step {
            if now >= u {
                write_checkpoint(&state, model, folder, job, &sched, false)?;
                info!(
                    "{name}: reached --until at t = {:.6} s",
                    state.clock.time_s()
                );
                return Ok(Outcome::Stopped);
            }
            next = next.min(u);
        }
        // Advance in chunks so signals and the wall clock are checked often.
        let chunk = model.chunk_steps().max(1);
        let target = next.min(now + chunk);
        state.advance(model, target - now).map_err(|e| {
            let msg = format!(
                "{name}: {e}; the last good checkpoint in {} is kept",
                folder.checkpoints().display()
            );
            error!("{msg}");
            RunError::Unstable(msg)
        })?;
        state.apply_stage_transitions(model, sched.settle_check_every);
        progress.update(&state, model);

        let step = state.clock.step;
        let series_due = sched.is_series_step(step) || state.stage_just_changed();
        if series_due || sched.is_vtk_step(step) {
            // The guard runs before every output, not only every `guard_every` steps, so no
            // non-finite or out-of-limit value reaches series.csv or a VTK file (issue 7).
            state.check_sound(model).map_err(|e| {
                let msg = format!(
                    "{name}: {e}; the last good checkpoint in {} is kept",
                    folder.checkpoints().display()
                );
                error!("{msg}");
                RunError::Unstable(msg)
            })?;
        }
        if series_due {
            writer
                .observe(&state, model)
                .map_err(|e| RunError::Failed(e.to_string()))?;
        }
        if sched.is_vtk_step(step) {
            writer
                .vtk(&state, model)
                .map_err(|e| RunError::Failed(e.to_string()))?;
        }
        writer
            .snapshot_if_due(&state, model)
            .map_err(|e| RunError::Failed(e.to_string()))?;
        let wall_due = sched
            .every_wall
            .is_some_and(|w| last_ckpt_wall.elapsed() >= w);
        if sched.is_checkpoint_step(step) || wall_due {
            write_checkpoint(&state, model, folder, job, &sched, false)?;
            last_ckpt_wall = Instant::now();
        }
        // Stop requests: signals, --max-wall, SLURM end time.
        let reason = ctx
            .signals
            .stop_requested()
            .map(|r| r.to_string())
            .or_else(|| {
                ctx.deadline
                    .filter(|d| Instant::now() >= *d)
                    .map(|_| "the wall-clock limit".to_string())
            });
        if let Some(reason) = reason {
            if !state.is_done() {
                write_checkpoint(&state, model, folder, job, &sched, false)?;
                info!("{name}: stopped by {reason} at step {step} (t = {:.6} s) after writing a checkpoint; run again to resume", state.clock.time_s());
                progress.finish();
                return Ok(Outcome::Stopped);
            }
        }
    }
    progress.finish();
    write_checkpoint(&state, model, folder, job, &sched, true)?;
    writer
        .finish(&state, model)
        .map_err(|e| RunError::Failed(e.to_string()))?;
    let wall = wall_start.elapsed().as_secs_f64();
    let steps = state.clock.step - first_step;
    info!(
        "{name}: finished at t = {:.6} s ({} steps this session) in {:.1} s wall; {}",
        state.clock.time_s(),
        steps,
        wall,
        model.speed_summary(steps, wall, &state)
    );
    Ok(Outcome::Finished)
}

/// Write a checkpoint (periodic or final) after checking the state is sound.
fn write_checkpoint(
    state: &State,
    model: &Model,
    folder: &RunFolder,
    job: &crate::job::LoadedJob,
    sched: &crate::run::schedule::Schedule,
    final_: bool,
) -> Result<(), RunError> {
    state
        .check_sound(model)
        .map_err(|e| RunError::Unstable(format!("{e}; no checkpoint written from this state")))?;
    let path = if final_ {
        folder.final_checkpoint()
    } else {
        folder
            .checkpoints()
            .join(checkpoint::checkpoint_file_name(state.clock.step))
    };
    let t0 = Instant::now();
    let stats = state
        .write_checkpoint(&path, job.name(), &job.resolved_text())
        .map_err(|e| RunError::Failed(format!("checkpoint {}: {e}", path.display())))?;
    info!(
        "checkpoint {} ({:.1} MB raw -> {:.1} MB, {:.2} s)",
        path.display(),
        stats.raw_bytes as f64 / 1e6,
        stats.stored_bytes as f64 / 1e6,
        t0.elapsed().as_secs_f64()
    );
    checkpoint::prune(&folder.checkpoints(), sched.keep)
        .map_err(|e| RunError::Failed(e.to_string()))?;
    Ok(())
}
