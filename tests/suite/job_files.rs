//! Every job file in jobs/ parses, validates and converts to a Scene (forks merged with their
//! parents), and `check` reports finite derived parameters for each.

use std::path::{Path, PathBuf};

use lbdem::job::check::{report, report_job, Speeds};
use lbdem::job::resolve::{load_merged, resolve_start, StartSource};
use lbdem::job::spec::JobSpec;

fn job_files() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("jobs");
    let mut out = Vec::new();
    for sub in ["paper", "quick", "quick-stiff", "validation"] {
        let mut v: Vec<PathBuf> = std::fs::read_dir(root.join(sub))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "toml"))
            .collect();
        v.sort();
        out.extend(v);
    }
    out
}

#[test]
fn every_job_file_parses_validates_and_converts() {
    let files = job_files();
    assert!(
        files.len() >= 10,
        "expected the paper, quick and validation jobs, found {files:?}"
    );
    for f in &files {
        let (merged, lineage) = load_merged(f).unwrap_or_else(|e| panic!("{}:\n{e}", f.display()));
        let scene = merged
            .to_scene()
            .unwrap_or_else(|e| panic!("{}:\n{e}", f.display()));
        let r0 = report(&merged, &scene);
        assert!(r0.runtime_s.is_finite());
        let r = report_job(f, Speeds::default()).unwrap();
        println!("== {}\n{r}", f.display());
        assert!(!r.particles_unknown, "{}", f.display());
        assert!(
            r.runtime_s.is_finite() && r.runtime_s > 0.0,
            "{}",
            f.display()
        );
        // The resolved job (written into the run folder and checkpoints) parses back to the
        // same scene.
        let again = JobSpec::parse(&merged.to_toml(), f)
            .unwrap_or_else(|e| panic!("{}:\n{e}", f.display()));
        assert_eq!(again.to_scene().unwrap(), scene, "{}", f.display());
        if merged.is_fork() {
            // A collapse forks from its immersion, which forks from the deposition.
            let chain = if f.to_string_lossy().contains("collapse-") {
                3
            } else {
                2
            };
            assert_eq!(lineage.jobs.len(), chain, "{}", f.display());
            assert!(matches!(
                resolve_start(lineage.jobs.last().unwrap()).unwrap(),
                Some(StartSource::ParentJob(_))
            ));
            assert!(scene.forked);
        }
    }
}
