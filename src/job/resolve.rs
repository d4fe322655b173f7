//! `[start] from`: what a fork starts from, the chain of parent jobs, and the fork rules.
//!
//! `from` is resolved relative to the folder of the job that names it (an absolute path is used
//! as is): an existing directory is a run folder (its final checkpoint), a `.toml` file a parent
//! job (run first when it has no final checkpoint), any other file a checkpoint. The chain of
//! parent jobs is followed to its root; a job met twice is a cycle, reported with the chain.
//!
//! Fork semantics (docs/design.md, "Job files"; every rule in docs/job-reference.md, `[start]`):
//! a fork inherits its parent's `[domain]`, `[fluid]` and `[particles]` tables when it omits
//! them, and replaces a table it gives as a whole; `[[walls]]` merge by name (a wall named like a
//! parent wall replaces it, others are added); `[time]`, `[checkpoint]`, `[output]`,
//! `[stability]` are the fork's own. A fork may change materials, walls, add a fluid, outputs and
//! end time; it may not change `[domain]` (but its gravity), nor the lattice (dx, precision) of a parent that has a
//! fluid, nor the grain diameters, nor insert or place particles.

use std::path::{Path, PathBuf};

use crate::job::error::{JobError, SourceMap};
use crate::job::spec::{Diameter, JobSpec, Resolution};
use crate::job::validate;

/// What a fork starts from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum StartSource {
    /// A job file: its run's final checkpoint (the runner runs the parent first when missing).
    ParentJob(PathBuf),
    /// A run folder: its final checkpoint.
    RunFolder(PathBuf),
    /// A checkpoint file.
    Checkpoint(PathBuf),
}

impl StartSource {
    /// The path.
    pub fn path(&self) -> &Path {
        match self {
            StartSource::ParentJob(p) | StartSource::RunFolder(p) | StartSource::Checkpoint(p) => p,
        }
    }
}

/// Resolve `[start] from` of `spec` (None for a fresh job). The target must exist.
pub fn resolve_start(spec: &JobSpec) -> Result<Option<StartSource>, JobError> {
    let Some(start) = &spec.start else {
        return Ok(None);
    };
    let file = spec.file();
    let base = file.parent().map(Path::to_path_buf).unwrap_or_default();
    let from = Path::new(start.from.trim());
    let target = if from.is_absolute() {
        from.to_path_buf()
    } else {
        base.join(from)
    };
    let text = spec.origin.as_ref().map(|o| o.text.as_str()).unwrap_or("");
    let map = SourceMap::new(text);
    let value = Some(format!("{:?}", start.from));
    if target.is_dir() {
        return Ok(Some(StartSource::RunFolder(target)));
    }
    if target.is_file() {
        let is_toml = target
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("toml"));
        return Ok(Some(if is_toml {
            StartSource::ParentJob(target)
        } else {
            StartSource::Checkpoint(target)
        }));
    }
    Err(JobError::single(
        file,
        map.issue(
            "start.from",
            value,
            format!(
                "parent not found: {} does not exist (allowed: a job file relative to this job's folder, a run folder, or a checkpoint file)",
                target.display()
            ),
        ),
    ))
}

/// A job and its parent jobs, root first.
#[derive(Clone, Debug)]
pub struct Lineage {
    /// The jobs from the root (a fresh job, or one starting from a run folder or checkpoint) to
    /// the requested job, last.
    pub jobs: Vec<JobSpec>,
    /// Where the root starts when it is itself a fork of a run folder or checkpoint.
    pub root_start: Option<StartSource>,
}

/// Load a job and follow `[start] from` through parent job files; detects cycles.
pub fn load_lineage(path: impl AsRef<Path>) -> Result<Lineage, JobError> {
    let mut chain: Vec<PathBuf> = Vec::new();
    let mut jobs = Vec::new();
    let mut next = path.as_ref().to_path_buf();
    loop {
        let canon = std::fs::canonicalize(&next).unwrap_or_else(|_| next.clone());
        if let Some(first) = chain.iter().position(|c| *c == canon) {
            let mut cycle: Vec<PathBuf> = chain[first..].to_vec();
            cycle.push(canon);
            return Err(JobError::Cycle { chain: cycle });
        }
        chain.push(canon);
        let spec = JobSpec::load(&next)?;
        let start = resolve_start(&spec)?;
        jobs.push(spec);
        match start {
            Some(StartSource::ParentJob(p)) => next = p,
            other => {
                jobs.reverse();
                return Ok(Lineage {
                    jobs,
                    root_start: other,
                });
            }
        }
    }
}

/// Load a job and merge it with its chain of parent job files (root first), so that the result
/// has the domain and every inherited table. When the root forks a run folder or checkpoint,
/// the resolved job stored in that checkpoint is merged in front of the root (so a fork of a
/// fork of a run folder inherits the run's domain too); a checkpoint without job text leaves
/// the root's own tables as all that is known.
pub fn load_merged(path: impl AsRef<Path>) -> Result<(JobSpec, Lineage), JobError> {
    let lineage = load_lineage(path)?;
    let stored = match &lineage.root_start {
        Some(src) => stored_parent_job(&lineage.jobs[0], src)?,
        None => None,
    };
    let mut merged = match stored {
        Some(parent) => merge_fork(&parent, &lineage.jobs[0])?,
        None => lineage.jobs[0].clone(),
    };
    for child in &lineage.jobs[1..] {
        merged = merge_fork(&merged, child)?;
    }
    Ok((merged, lineage))
}

/// The resolved job stored in the checkpoint that `root` forks (a run folder's final checkpoint
/// or a checkpoint file). None when the checkpoint holds no job text: the fork's own tables are
/// then all there is.
fn stored_parent_job(root: &JobSpec, src: &StartSource) -> Result<Option<JobSpec>, JobError> {
    let file = match src {
        StartSource::RunFolder(d) => d
            .join("checkpoints")
            .join(crate::checkpoint::FINAL_FILE_NAME),
        StartSource::Checkpoint(f) => f.clone(),
        // The root of a lineage never starts from a parent job: those are followed to theirs.
        StartSource::ParentJob(_) => return Ok(None),
    };
    let ck = crate::checkpoint::Checkpoint::open(&file).map_err(|source| {
        JobError::ParentCheckpoint {
            job: root.file(),
            source: Box::new(source),
        }
    })?;
    let text = &ck.header().job_text;
    if text.trim().is_empty() {
        return Ok(None);
    }
    JobSpec::parse(text, src.path()).map(Some)
}

/// The lattice spacing a spec's fluid implies (None without a fluid or a resolvable resolution).
fn lattice_dx(spec: &JobSpec) -> Option<f64> {
    let f = spec.fluid.as_ref()?;
    match f.resolution()? {
        Resolution::CellSize(dx) => Some(dx),
        Resolution::CellsPerDiameter(n) => {
            let p = spec.particles.as_ref()?;
            let d = match p.diameter {
                Diameter::Mono(d) => d,
                Diameter::Range(a, _) => a,
            };
            let placed = p
                .place
                .iter()
                .filter_map(|q| q.diameter)
                .fold(f64::INFINITY, f64::min);
            Some(d.min(placed) / n)
        }
    }
}

/// The fork rules: `child` may not change the parent's `[domain]` (its gravity excepted), nor the lattice (dx,
/// precision) of a parent with a fluid. `parent` must be complete (merged with its own parents).
pub fn check_fork(parent: &JobSpec, child: &JobSpec) -> Result<(), JobError> {
    let text = child.origin.as_ref().map(|o| o.text.as_str()).unwrap_or("");
    let map = SourceMap::new(text);
    let mut issues = Vec::new();
    let parent_name = parent.file().display().to_string();
    match (&parent.domain, &child.domain) {
        (None, _) => issues.push(map.issue(
            "start.from",
            None,
            format!("the parent {parent_name} has no [domain] (merge its own parents first)"),
        )),
        // Gravity acts on the grains only (the fluid carries no hydrostatic gradient), so a
        // fork may set its own: a dry column at its buoyant weight, a tilted tank. The
        // lattice's extent, periodicity and face velocities are the parent's state.
        (Some(pd), Some(cd))
            if pd.size != cd.size
                || pd.periodic != cd.periodic
                || pd.face_velocity != cd.face_velocity =>
        {
            let key = if pd.size != cd.size {
                "domain.size"
            } else if pd.periodic != cd.periodic {
                "domain.periodic"
            } else {
                "domain.face_velocity"
            };
            issues.push(map.issue(
                key,
                None,
                format!(
                    "a fork may not change [domain] except its gravity: the parent {parent_name} has size {:?}, periodic {:?}; give those exactly or omit [domain] to inherit it",
                    pd.size, pd.periodic
                ),
            ));
        }
        _ => {}
    }
    if let (Some(pp), Some(cp)) = (&parent.particles, &child.particles) {
        // Diameters are state carried by the checkpoint, not a material: a fork cannot resize.
        if pp.diameter != cp.diameter {
            issues.push(map.issue(
                "particles.diameter",
                None,
                format!(
                    "a fork may not change the grain diameters (they come from the parent's checkpoint): the parent {parent_name} has {:?}",
                    pp.diameter
                ),
            ));
        }
    }
    if let (Some(pf), Some(cf)) = (&parent.fluid, &child.fluid) {
        // The child's particles, if it gives none, are the parent's (for cells_per_diameter).
        let mut child_full = child.clone();
        if child_full.particles.is_none() {
            child_full.particles = parent.particles.clone();
        }
        if let (Some(a), Some(b)) = (lattice_dx(parent), lattice_dx(&child_full)) {
            if (a - b).abs() > 1e-9 * a.abs() {
                let key = if cf.cell_size.is_some() {
                    "fluid.cell_size"
                } else {
                    "fluid.cells_per_diameter"
                };
                issues.push(map.issue(
                    key,
                    None,
                    format!("a fork may not change the lattice: the parent {parent_name} has dx = {a:e} m, this job gives {b:e} m"),
                ));
            }
        }
        if pf.precision != cf.precision {
            issues.push(map.issue(
                "fluid.precision",
                None,
                format!("a fork may not change the lattice precision: the parent {parent_name} stores {:?}", pf.precision),
            ));
        }
    }
    // Walls merge by name. A new wall on the very plane of a parent wall is almost always a
    // renamed gate: both would exist, and removing the new one would leave the parent's in place.
    for (i, w) in child.walls.iter().enumerate() {
        if parent.walls.iter().any(|p| p.name == w.name) {
            continue;
        }
        if let Some(p) = parent.walls.iter().find(|p| same_plane(p, w)) {
            issues.push(map.issue(
                &format!("walls[{i}].name"),
                Some(format!("\"{}\"", w.name)),
                format!(
                    "this wall lies on the plane of the parent {parent_name}'s wall `{}`, under another name: walls merge by name, so both would exist (and `{}` would stay); name it \"{}\" to replace it",
                    p.name, p.name, p.name
                ),
            ));
        }
    }
    if issues.is_empty() {
        Ok(())
    } else {
        Err(JobError::Invalid {
            file: child.file(),
            issues,
        })
    }
}

/// Whether two walls are the same plane (same unit normal and a point of one on the other).
fn same_plane(a: &super::spec::WallSpec, b: &super::spec::WallSpec) -> bool {
    let unit = |n: [f64; 3]| {
        let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        [n[0] / l, n[1] / l, n[2] / l]
    };
    let (na, nb) = (unit(a.normal), unit(b.normal));
    let d: f64 = (0..3).map(|k| (b.point[k] - a.point[k]) * na[k]).sum();
    (0..3).all(|k| (na[k] - nb[k]).abs() < 1e-12) && d.abs() < 1e-12
}

/// Check the fork rules and build the job the fork runs: inherited tables filled in from the
/// (complete) parent, walls merged by name, then validated as a whole.
pub fn merge_fork(parent: &JobSpec, child: &JobSpec) -> Result<JobSpec, JobError> {
    check_fork(parent, child)?;
    let mut merged = child.clone();
    if merged.domain.is_none() {
        merged.domain = parent.domain.clone();
    }
    if merged.fluid.is_none() {
        merged.fluid = parent.fluid.clone();
    }
    if merged.particles.is_none() {
        merged.particles = parent.particles.clone().map(|mut p| {
            p.insert = None;
            p.place.clear();
            p
        });
    }
    let mut walls = parent.walls.clone();
    for w in &child.walls {
        match walls.iter_mut().find(|p| p.name == w.name) {
            Some(slot) => *slot = w.clone(),
            None => walls.push(w.clone()),
        }
    }
    merged.walls = walls;
    let text = child
        .origin
        .as_ref()
        .map(|o| o.text.clone())
        .unwrap_or_default();
    let map = SourceMap::new(&text);
    let issues = validate::validate(&merged, &map);
    if issues.is_empty() {
        Ok(merged)
    } else {
        Err(JobError::Invalid {
            file: child.file(),
            issues,
        })
    }
}
