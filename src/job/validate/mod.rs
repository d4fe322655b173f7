//! Semantic validation of a parsed job: every value in its allowed range, positions inside the
//! domain, alternatives given exactly once, fresh-only tables absent from forks.
//!
//! Every rule adds an [`Issue`] with the key path and (through [`SourceMap`]) its line, and
//! validation goes on, so one run reports every problem. Ranges follow the physics: tau > 1/2
//! (nu_lattice = (tau - 1/2)/3 > 0, Krüger et al. 2017 §3.3), 0 < e <= 1, 0 <= nu < 1/2 (a
//! positive bulk modulus), E > 0, friction >= 0. Checks that need the domain are skipped for a
//! fork that inherits its parent's; `crate::job::resolve::merge_fork` validates the merged job.
//!
//! One function per job-file table, called by [`validate`] in the order of the file's sections,
//! so that issues come out in that order: the top-level keys and `[start]` (here), `[domain]`,
//! `[fluid]`, `[particles]` with `[particles.insert]` and `[[particles.place]]`, `[[walls]]`,
//! then `[time]`, `[checkpoint]`, `[output]` and `[stability]`.

mod control;
mod domain;
mod fluid;
mod insert;
mod particles;
mod place;
mod walls;

use crate::job::error::{Issue, SourceMap};
use crate::job::spec::JobSpec;

/// Densest packing that an insertion without overlap can reach (a simple cubic lattice with
/// spacing d, pi/6); random sequential insertion stalls near 0.38, well below.
pub const MAX_INSERT_VOLUME_FRACTION: f64 = std::f64::consts::PI / 6.0;

/// The issues found so far, and the source their lines come from.
struct V<'a, 'b> {
    map: &'a SourceMap<'b>,
    issues: Vec<Issue>,
}

impl V<'_, '_> {
    fn err(&mut self, key: &str, value: Option<String>, msg: impl Into<String>) {
        self.issues.push(self.map.issue(key, value, msg));
    }
    /// Reports a non-finite `v`; true when it is finite, so that range checks can follow.
    fn finite(&mut self, key: &str, v: f64) -> bool {
        if !v.is_finite() {
            self.err(key, Some(format!("{v}")), "must be a finite number");
            return false;
        }
        true
    }
    /// v > 0 and finite.
    fn positive(&mut self, key: &str, v: f64, unit: &str) {
        if self.finite(key, v) && v <= 0.0 {
            self.err(key, Some(format!("{v}")), format!("must be > 0{unit}"));
        }
    }
    /// v >= 0 and finite.
    fn non_negative(&mut self, key: &str, v: f64, unit: &str) {
        if self.finite(key, v) && v < 0.0 {
            self.err(key, Some(format!("{v}")), format!("must be >= 0{unit}"));
        }
    }
    fn vec_finite(&mut self, key: &str, v: &[f64; 3]) {
        for (i, x) in v.iter().enumerate() {
            self.finite(&format!("{key}[{i}]"), *x);
        }
    }
    /// Each finite component of `p` within 0 to `size` (non-finite ones are reported by
    /// [`V::vec_finite`]).
    fn inside(&mut self, key: &str, p: &[f64; 3], size: &[f64; 3], what: &str) {
        for a in 0..3 {
            if p[a].is_finite() && !(0.0..=size[a]).contains(&p[a]) {
                self.err(
                    &format!("{key}[{a}]"),
                    Some(format!("{}", p[a])),
                    format!(
                        "{what} lies outside the domain: allowed 0 to {} m along {}",
                        size[a],
                        axis(a)
                    ),
                );
            }
        }
    }
}

/// What the rules of one table may need besides the table itself.
struct Ctx<'s> {
    spec: &'s JobSpec,
    /// The job is a fork (`[start] from`): its domain, and thus positions, come from the parent.
    fork: bool,
    /// The domain's edge lengths, when `[domain]` is given and valid.
    size: Option<[f64; 3]>,
}

fn axis(a: usize) -> char {
    ['x', 'y', 'z'][a]
}

fn fmt3(v: &[f64; 3]) -> String {
    format!("[{}, {}, {}]", v[0], v[1], v[2])
}

fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Validate a parsed spec; `map` is the source it came from (for lines). Returns every issue.
pub fn validate(spec: &JobSpec, map: &SourceMap<'_>) -> Vec<Issue> {
    let mut v = V {
        map,
        issues: Vec::new(),
    };
    let fork = spec.is_fork();
    name(&mut v, spec);
    start(&mut v, spec);
    let size = domain::check(&mut v, spec, fork);
    let cx = Ctx { spec, fork, size };
    if let Some(f) = &spec.fluid {
        fluid::check(&mut v, &cx, f);
    }
    if let Some(p) = &spec.particles {
        particles::check(&mut v, &cx, p);
    }
    walls::check(&mut v, &cx);
    control::time(&mut v, &cx);
    control::settle_pressure(&mut v, spec);
    control::checkpoint(&mut v, spec);
    control::output(&mut v, spec);
    control::stability(&mut v, spec);
    v.issues
}

/// `name`: it becomes a folder name under the runs directory, so nothing that could leave it.
fn name(v: &mut V, spec: &JobSpec) {
    let Some(name) = &spec.name else {
        return;
    };
    let ok = !name.is_empty()
        && name != "."
        && name != ".."
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    if !ok {
        v.err(
            "name",
            Some(format!("{name:?}")),
            "a run folder name: non-empty, letters, digits, '-', '_' and '.' only",
        );
    }
}

/// `[start]`: `from` must name something; whether it exists is checked when it is resolved
/// (`crate::job::resolve::resolve_start`).
fn start(v: &mut V, spec: &JobSpec) {
    if let Some(s) = &spec.start {
        if s.from.trim().is_empty() {
            v.err(
                "start.from",
                Some("\"\"".into()),
                "names a job file, a run folder or a checkpoint file; it is empty",
            );
        }
    }
}
