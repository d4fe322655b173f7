//! `lbdem check`, `inspect` and `plot`: each prints its report on standard output and returns
//! a typed error; [`super::main`] maps it to the exit code.

use crate::checkpoint::{Checkpoint, CheckpointError};
use crate::job::JobError;
use crate::run::folder::RunFolder;
use std::path::{Path, PathBuf};

/// Why `check`, `inspect` or `plot` failed.
#[derive(Debug, thiserror::Error)]
pub enum CommandError {
    /// The job file is invalid (exit 2).
    #[error("{0}")]
    Job(#[from] JobError),
    /// A folder holds no valid checkpoint.
    #[error("{}: no valid checkpoint", .0.display())]
    NoCheckpoint(PathBuf),
    /// A checkpoint cannot be opened, read or verified.
    #[error("{}: {source}", .path.display())]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: CheckpointError,
    },
    /// The checkpoint's sections do not decode into a state.
    #[error("{}: {source}", .path.display())]
    State {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: crate::sim::StateError,
    },
    /// The state hash recomputed from the sections differs from the header's.
    #[error("{}: the state hash recomputed from the sections does not match the header", .0.display())]
    HashMismatch(PathBuf),
    /// Plots could not be written.
    #[error("{}: {source}", .path.display())]
    Plot {
        /// The run folder (or the comparison folder).
        path: PathBuf,
        /// What failed.
        source: crate::output::OutputError,
    },
}

/// `lbdem check JOB`: validate and print every derived parameter and estimate.
pub fn check(path: &Path) -> Result<(), CommandError> {
    // Loading the job alone first gives its own errors with its own file and keys.
    crate::job::load_job(path)?.to_scene()?;
    // The report of the job merged with its parents: a fork's grains are its root's.
    // The run-time estimate from this machine's speeds with the job's settings, measured now.
    let (merged, _) = crate::job::resolve::load_merged(path)?;
    let threads = crate::run::threads::CoreLimits::of_this_process().cores();
    let speeds = crate::bench::speeds::measure(&merged.to_scene()?, threads).unwrap_or_default();
    let report = crate::job::check::report_job(path, speeds)?;
    println!("{report}");
    Ok(())
}

/// Resolve PATH to a checkpoint file: itself, or a run folder's newest valid checkpoint.
fn checkpoint_of(path: &Path) -> Result<PathBuf, CommandError> {
    if !path.is_dir() {
        return Ok(path.to_path_buf());
    }
    let dir = if path.join("checkpoints").is_dir() {
        path.join("checkpoints")
    } else {
        path.to_path_buf()
    };
    match crate::checkpoint::newest_valid(&dir) {
        Ok(Some((p, _))) => Ok(p),
        Ok(None) => Err(CommandError::NoCheckpoint(dir)),
        Err(source) => Err(CommandError::Checkpoint { path: dir, source }),
    }
}

/// `lbdem inspect PATH --particles`: the particle table as CSV.
fn print_particles(file: &Path, ck: &Checkpoint) -> Result<(), CommandError> {
    let state =
        crate::sim::State::from_checkpoint_any(ck).map_err(|source| CommandError::State {
            path: file.to_path_buf(),
            source,
        })?;
    println!("id,x,y,z,vx,vy,vz,wx,wy,wz,diameter");
    if let Some(d) = &state.dem {
        let p = &d.particles;
        for k in 0..p.len() {
            let (x, v, w) = (p.pos[k], p.vel[k], p.omega[k]);
            println!(
                "{},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e}",
                p.id[k],
                x.x,
                x.y,
                x.z,
                v.x,
                v.y,
                v.z,
                w.x,
                w.y,
                w.z,
                2.0 * p.radius[k]
            );
        }
    }
    Ok(())
}

/// `lbdem inspect PATH [--json] [--particles]`: the report is printed even for a damaged
/// file; the error then says what is wrong with it.
pub fn inspect(path: &Path, json: bool, particles: bool) -> Result<(), CommandError> {
    let file = checkpoint_of(path)?;
    let ck = Checkpoint::open(&file).map_err(|source| CommandError::Checkpoint {
        path: file.clone(),
        source,
    })?;
    let verify = ck.verify();
    if particles {
        verify.map_err(|source| CommandError::Checkpoint {
            path: file.clone(),
            source,
        })?;
        return print_particles(&file, &ck);
    }
    // Recompute the state hash from the sections, as an end-to-end check of the content.
    let recomputed = verify
        .as_ref()
        .ok()
        .and_then(|_| crate::sim::State::from_checkpoint_any(&ck).ok())
        .map(|s| s.state_hash());
    let h = ck.header();
    if json {
        let sections: Vec<_> = ck
            .sections()
            .iter()
            .map(|s| {
                serde_json::json!({
                    "name": s.name, "kind": format!("{:?}", s.kind), "filter": s.filter.label(),
                    "raw_bytes": s.raw_bytes, "stored_bytes": s.stored_bytes,
                    "compression_ratio": s.compression_ratio(), "checksum": format!("{:016x}", s.checksum),
                })
            })
            .collect();
        let v = serde_json::json!({
            "file": file.display().to_string(),
            "format_version": h.format_version,
            "software_version": h.software_version,
            "job_name": h.job_name,
            "step": h.step,
            "time_s": h.time_s,
            "lineage_time_s": h.lineage_time_s,
            "created_unix_s": h.created_unix_s,
            "lineage": h.lineage.as_ref().map(|l| serde_json::json!({
                "parent_hash": format!("{:016x}", l.parent_hash), "parent_path": l.parent_path,
                "parent_job_name": l.parent_job_name, "parent_step": l.parent_step, "parent_time_s": l.parent_time_s,
            })),
            "extra": h.extra.iter().map(|(k, v)| (k.clone(), serde_json::Value::String(v.clone()))).collect::<serde_json::Map<_, _>>(),
            "sections": sections,
            "checksums_ok": verify.is_ok(),
            "checksum_error": verify.as_ref().err().map(|e| e.to_string()),
            "state_hash": format!("{:016x}", h.state_hash),
            "state_hash_recomputed": recomputed.map(|r| format!("{r:016x}")),
            "file_hash": format!("{:016x}", ck.file_hash()),
        });
        println!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else {
        println!("file            {}", file.display());
        println!(
            "format version  {} (lbdem {})",
            h.format_version, h.software_version
        );
        println!("job             {}", h.job_name);
        println!("step            {}", h.step);
        println!(
            "time            {:.9} s (lineage {:.9} s)",
            h.time_s, h.lineage_time_s
        );
        for (k, v) in &h.extra {
            println!("{k:<15} {v}");
        }
        match &h.lineage {
            Some(l) => println!(
                "lineage         forked from {} ({}, step {}, hash {:016x})",
                l.parent_path, l.parent_job_name, l.parent_step, l.parent_hash
            ),
            None => println!("lineage         (fresh scene)"),
        }
        println!("sections:");
        let mut raw = 0u64;
        let mut stored = 0u64;
        for s in ck.sections() {
            raw += s.raw_bytes;
            stored += s.stored_bytes;
            println!(
                "  {:<12} {:>12} B raw {:>12} B stored  ratio {:>6.2}{}",
                s.name,
                s.raw_bytes,
                s.stored_bytes,
                s.compression_ratio(),
                if s.filter == crate::checkpoint::Filter::None {
                    String::new()
                } else {
                    format!("  ({})", s.filter.label())
                }
            );
        }
        println!(
            "  total        {raw:>12} B raw {stored:>12} B stored  ratio {:>6.2}",
            raw as f64 / stored.max(1) as f64
        );
        match &verify {
            Ok(()) => println!("checksums       ok"),
            Err(e) => println!("checksums       FAILED: {e}"),
        }
        println!("state_hash      {:016x}", h.state_hash);
        if let Some(r) = recomputed {
            println!(
                "recomputed      {r:016x} ({})",
                if r == h.state_hash {
                    "matches"
                } else {
                    "MISMATCH"
                }
            );
        }
    }
    match verify {
        Err(source) => Err(CommandError::Checkpoint { path: file, source }),
        Ok(()) if recomputed != Some(h.state_hash) => Err(CommandError::HashMismatch(file)),
        Ok(()) => Ok(()),
    }
}

/// `lbdem plot RUN_DIR...`: every run's plots, then the comparison of several runs. A run
/// that fails does not stop the others; the first failure is returned.
pub fn plot(run_dirs: &[PathBuf]) -> Result<(), CommandError> {
    let mut first_error = None;
    for d in run_dirs {
        let folder = RunFolder::at(d);
        match crate::run::outputs::plots_for_run(&folder, &folder.name()) {
            Ok(()) => println!("plots written to {}", folder.plots().display()),
            Err(source) => {
                let e = CommandError::Plot {
                    path: d.clone(),
                    source,
                };
                // The first failure is the command's error; later ones are only reported.
                if first_error.is_some() {
                    eprintln!("error: {e}");
                } else {
                    first_error = Some(e);
                }
            }
        }
    }
    if run_dirs.len() >= 2 {
        let runs_dir = run_dirs[0].parent().unwrap_or(Path::new("."));
        match crate::run::outputs::comparison_plots(runs_dir, run_dirs) {
            Ok(out) => println!("comparison plots written to {}", out.display()),
            Err(source) => {
                let e = CommandError::Plot {
                    path: runs_dir.join("compare"),
                    source,
                };
                // The first failure is the command's error; later ones are only reported.
                if first_error.is_some() {
                    eprintln!("error: {e}");
                } else {
                    first_error = Some(e);
                }
            }
        }
    }
    first_error.map_or(Ok(()), Err)
}
