//! Job files: the schema, validation, fork resolution (`[start] from`), the derived parameters
//! that `lbdem check` prints, and errors that name the file, line and key of every problem.
//!
//! `job` is the only layer that reads job files; it turns a job into a [`crate::scene::Scene`]
//! and hands the physics plain data. The runner (`crate::run`) loads jobs with [`load_job`] and
//! checks a resume with [`check_resume_compatible`].

pub mod check;
pub mod duration;
pub mod error;
pub mod resolve;
pub mod spec;
pub mod validate;

pub use error::JobError;
pub use resolve::StartSource;

use std::path::{Path, PathBuf};

/// A job file loaded, validated and merged with its chain of parents.
#[derive(Clone, Debug)]
pub struct LoadedJob {
    /// The job as given (its own tables only).
    pub own: spec::JobSpec,
    /// The job merged with its parents (the domain and inherited tables filled in).
    pub spec: spec::JobSpec,
    /// The file.
    pub path: PathBuf,
    name: String,
}

impl LoadedJob {
    /// The run folder name.
    pub fn name(&self) -> &str {
        &self.name
    }
    /// What the job starts from (`[start] from`), if it is a fork.
    pub fn start_source(&self) -> Result<Option<StartSource>, JobError> {
        resolve::resolve_start(&self.own)
    }
    /// The scene to build.
    pub fn to_scene(&self) -> Result<crate::scene::Scene, JobError> {
        self.spec.to_scene()
    }
    /// The resolved job (merged with its parents, defaults filled in) as TOML.
    pub fn resolved_text(&self) -> String {
        self.spec.to_toml()
    }
}

/// Load a job file: parse, validate, follow and merge its parents.
pub fn load_job(path: &Path) -> Result<LoadedJob, JobError> {
    let own = spec::JobSpec::load(path)?;
    let (mut merged, _) = resolve::load_merged(path)?;
    // Keep the requested job's identity on the merged spec.
    merged.name = Some(own.name());
    merged.origin = own.origin.clone();
    let name = own.name();
    Ok(LoadedJob {
        own,
        spec: merged,
        path: path.to_path_buf(),
        name,
    })
}

/// Whether a run folder's checkpoint may be resumed by this job: the physics must be the same;
/// `[time]`, `[checkpoint]` and `[output]` may change between runs (e.g. a longer end time),
/// and so may `name` and `[stability]`. `[start]` may name the parent differently (another copy
/// of the parent's job file, as a study written to another `--out` folder has) when it still
/// resolves to the checkpoint the run was forked from: `parent_ckpt`, the checkpoint this job
/// forks from now, against the path its lineage recorded.
pub fn check_resume_compatible(
    job: &LoadedJob,
    ck: &crate::checkpoint::Checkpoint,
    parent_ckpt: Option<&Path>,
) -> Result<(), JobError> {
    fn physics(text: &str) -> Result<toml::Table, toml::de::Error> {
        let mut t: toml::Table = toml::from_str(text)?;
        for k in ["time", "checkpoint", "output", "name", "stability"] {
            t.remove(k);
        }
        Ok(t)
    }
    let mut old = physics(&ck.header().job_text).map_err(|source| JobError::StoredJobNotToml {
        job: job.path.clone(),
        checkpoint: ck.path().to_path_buf(),
        source: Box::new(source),
    })?;
    let mut new = physics(&job.resolved_text()).expect("`JobSpec::to_toml` writes TOML");
    // The same parent under another path: compare the rest.
    if old.get("start") != new.get("start") && same_parent(ck, parent_ckpt) {
        old.remove("start");
        new.remove("start");
    }
    if old != new {
        let mut changed: Vec<String> = old
            .keys()
            .chain(new.keys())
            .filter(|k| old.get(*k) != new.get(*k))
            .cloned()
            .collect();
        changed.sort();
        changed.dedup();
        return Err(JobError::PhysicsChanged {
            job: job.path.clone(),
            checkpoint: ck.path().to_path_buf(),
            changed,
        });
    }
    Ok(())
}

/// Whether `parent_ckpt` is the file the checkpoint's lineage says its run was forked from.
fn same_parent(ck: &crate::checkpoint::Checkpoint, parent_ckpt: Option<&Path>) -> bool {
    let (Some(lineage), Some(now)) = (ck.header().lineage.as_ref(), parent_ckpt) else {
        return false;
    };
    match (
        std::fs::canonicalize(&lineage.parent_path),
        std::fs::canonicalize(now),
    ) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}
