//! `lbdem check`, `inspect` and `plot`.

use crate::cli::exit;
use crate::run::folder::RunFolder;
use std::path::{Path, PathBuf};

/// `lbdem check JOB`: validate and print every derived parameter and estimate.
pub fn check(path: &Path) -> i32 {
    let job = match crate::job::load_job(path) {
        Ok(j) => j,
        Err(e) => {
            eprintln!("error: {e}");
            return exit::INVALID;
        }
    };
    let scene = match job.to_scene() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return exit::INVALID;
        }
    };
    let report = crate::job::check::report(&job.spec, &scene);
    println!("{report}");
    exit::OK
}

/// Resolve PATH to a checkpoint file: itself, or a run folder's newest valid checkpoint.
fn checkpoint_of(path: &Path) -> Result<PathBuf, String> {
    if path.is_dir() {
        let dir = if path.join("checkpoints").is_dir() {
            path.join("checkpoints")
        } else {
            path.to_path_buf()
        };
        match crate::checkpoint::newest_valid(&dir) {
            Ok(Some((p, _))) => Ok(p),
            Ok(None) => Err(format!("{}: no valid checkpoint", dir.display())),
            Err(e) => Err(e.to_string()),
        }
    } else {
        Ok(path.to_path_buf())
    }
}

/// `lbdem inspect PATH [--json] [--particles]`.
pub fn inspect(path: &Path, json: bool, particles: bool) -> i32 {
    let file = match checkpoint_of(path) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("error: {e}");
            return exit::FAILURE;
        }
    };
    let ck = match crate::checkpoint::Checkpoint::open(&file) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {}: {e}", file.display());
            return exit::FAILURE;
        }
    };
    let verify = ck.verify();
    if particles {
        if let Err(e) = &verify {
            eprintln!("error: {}: {e}", file.display());
            return exit::FAILURE;
        }
        let state = match crate::sim::State::from_checkpoint_any(&ck) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("error: {e}");
                return exit::FAILURE;
            }
        };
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
        return exit::OK;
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
                    "name": s.name, "kind": format!("{:?}", s.kind), "shuffled": s.shuffled,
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
                if s.shuffled { "  (byte-shuffled)" } else { "" }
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
    if verify.is_ok() && recomputed.is_some_and(|r| r == h.state_hash) {
        exit::OK
    } else {
        exit::FAILURE
    }
}

/// `lbdem plot RUN_DIR...`.
pub fn plot(run_dirs: &[PathBuf]) -> i32 {
    let mut code = exit::OK;
    for d in run_dirs {
        let folder = RunFolder::at(d);
        let name = d
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if let Err(e) = crate::run::outputs::plots_for_run(&folder, &name) {
            eprintln!("error: {}: {e}", d.display());
            code = exit::FAILURE;
        } else {
            println!("plots written to {}", folder.plots().display());
        }
    }
    if run_dirs.len() >= 2 {
        let runs_dir = run_dirs[0].parent().unwrap_or(Path::new("."));
        if let Err(e) = comparison_plots(runs_dir, run_dirs) {
            eprintln!("error: comparison: {e}");
            code = exit::FAILURE;
        }
    }
    code
}

/// The comparison figures of several runs in `runs_dir/compare/`.
pub fn comparison_plots(runs_dir: &Path, run_dirs: &[PathBuf]) -> Result<(), String> {
    let runs: Vec<(String, RunFolder)> = run_dirs
        .iter()
        .map(|d| {
            (
                d.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                RunFolder::at(d),
            )
        })
        .collect();
    let out = runs_dir.join("compare");
    crate::run::outputs::comparison(&out, &runs).map_err(|e| e.to_string())?;
    println!("comparison plots written to {}", out.display());
    Ok(())
}
