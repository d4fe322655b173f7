//! Semantic validation of a parsed job: every value in its allowed range, positions inside the
//! domain, alternatives given exactly once, fresh-only tables absent from forks.
//!
//! Every rule adds an [`Issue`] with the key path and (through [`SourceMap`]) its line, and
//! validation goes on, so one run reports every problem. Ranges follow the physics: tau > 1/2
//! (nu_lattice = (tau - 1/2)/3 > 0, Krüger et al. 2017 §3.3), 0 < e <= 1, 0 <= nu < 1/2 (a
//! positive bulk modulus), E > 0, friction >= 0. Checks that need the domain are skipped for a
//! fork that inherits its parent's; `crate::job::resolve::merge_fork` validates the merged job.

use crate::job::error::{Issue, SourceMap};
use crate::job::spec::{Diameter, JobSpec, SolidFractionKind, Substeps, TimeStep};
use crate::scene::description::CollisionKind;

/// Densest packing that an insertion without overlap can reach (a simple cubic lattice with
/// spacing d, pi/6); random sequential insertion stalls near 0.38, well below.
pub const MAX_INSERT_VOLUME_FRACTION: f64 = std::f64::consts::PI / 6.0;

struct V<'a, 'b> {
    map: &'a SourceMap<'b>,
    issues: Vec<Issue>,
}

impl V<'_, '_> {
    fn err(&mut self, key: &str, value: Option<String>, msg: impl Into<String>) {
        self.issues.push(self.map.issue(key, value, msg));
    }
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

    if let Some(name) = &spec.name {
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
    if let Some(s) = &spec.start {
        if s.from.trim().is_empty() {
            v.err(
                "start.from",
                Some("\"\"".into()),
                "names a job file, a run folder or a checkpoint file; it is empty",
            );
        }
    }

    // ---- domain ----
    let size = match &spec.domain {
        None => {
            if !fork {
                v.err(
                    "domain",
                    None,
                    "missing table [domain] with `size` (m): a fresh job needs its box",
                );
            }
            None
        }
        Some(d) => {
            let mut ok = true;
            for (a, s) in d.size.iter().enumerate() {
                let key = format!("domain.size[{a}]");
                if !s.is_finite() || *s <= 0.0 {
                    v.err(
                        &key,
                        Some(format!("{s}")),
                        "domain edge lengths must be finite and > 0 m",
                    );
                    ok = false;
                }
            }
            v.vec_finite("domain.gravity", &d.gravity);
            for (face, vel) in &d.face_velocity {
                let key = format!("domain.face_velocity.{}", face.name());
                v.vec_finite(&key, vel);
                if d.periodic[face.axis()] {
                    v.err(
                        &key,
                        Some(fmt3(vel)),
                        format!("face {} is periodic: only wall faces can move", face.name()),
                    );
                } else if vel[face.axis()] != 0.0 {
                    v.err(
                        &key,
                        Some(fmt3(vel)),
                        format!(
                            "a face moves tangentially only: the {} component must be 0",
                            axis(face.axis())
                        ),
                    );
                }
            }
            ok.then_some(d.size)
        }
    };

    // ---- fluid ----
    if let Some(f) = &spec.fluid {
        v.positive("fluid.density", f.density, " kg/m^3");
        v.positive("fluid.viscosity", f.viscosity, " Pa s (dynamic viscosity)");
        match (f.cells_per_diameter, f.cell_size) {
            (None, None) => v.err(
                "fluid",
                None,
                "needs the resolution: `cells_per_diameter` (cells per grain) or `cell_size` (m)",
            ),
            (Some(_), Some(_)) => v.err(
                "fluid.cell_size",
                None,
                "give either `cells_per_diameter` or `cell_size`, not both",
            ),
            (Some(n), None) => {
                if v.finite("fluid.cells_per_diameter", n) && n < 1.0 {
                    v.err(
                        "fluid.cells_per_diameter",
                        Some(format!("{n}")),
                        "must be >= 1 cell per diameter",
                    );
                }
                if spec.particles.is_none() && !fork {
                    v.err(
                        "fluid.cells_per_diameter",
                        Some(format!("{n}")),
                        "there is no [particles] table to take a diameter from; give `cell_size` (m)",
                    );
                }
            }
            (None, Some(dx)) => v.positive("fluid.cell_size", dx, " m"),
        }
        match (f.max_velocity, f.tau) {
            (None, None) => v.err(
                "fluid",
                None,
                "needs the time scale: `max_velocity` (m/s, sets dt) or `tau` (> 0.5)",
            ),
            (Some(_), Some(_)) => v.err(
                "fluid.tau",
                None,
                "give either `max_velocity` or `tau`, not both",
            ),
            (Some(u), None) => v.positive("fluid.max_velocity", u, " m/s"),
            (None, Some(t)) => {
                if v.finite("fluid.tau", t) && t <= 0.5 {
                    v.err(
                        "fluid.tau",
                        Some(format!("{t}")),
                        "must be > 0.5 (the lattice viscosity (tau - 1/2)/3 must be positive)",
                    );
                }
            }
        }
        if let Some(ls) = f.lattice_speed {
            if !(ls.is_finite() && ls > 0.0 && ls <= 0.4) {
                v.err(
                    "fluid.lattice_speed",
                    Some(format!("{ls}")),
                    "allowed 0 < lattice_speed <= 0.4 (D3Q19 BGK is unstable above ~0.42, validation.md §1.3; 0.1 is usual)",
                );
            }
            if f.max_velocity.is_none() {
                v.err(
                    "fluid.lattice_speed",
                    Some(format!("{ls}")),
                    "only used with `max_velocity`",
                );
            }
        }
        if let Some(m) = f.trt_magic {
            if f.collision != CollisionKind::Trt {
                v.err(
                    "fluid.trt_magic",
                    Some(format!("{m}")),
                    "only used with collision = \"trt\"",
                );
            } else {
                v.positive(
                    "fluid.trt_magic",
                    m,
                    " (Lambda = (tau+ - 1/2)(tau- - 1/2); 3/16 is usual)",
                );
            }
        }
        if let Some(n) = f.subsamples {
            if f.solid_fraction != SolidFractionKind::Cells {
                v.err(
                    "fluid.subsamples",
                    Some(format!("{n}")),
                    "only used with solid_fraction = \"cells\"",
                );
            } else if !(1..=64).contains(&n) {
                v.err(
                    "fluid.subsamples",
                    Some(format!("{n}")),
                    "allowed 1 to 64 sub-samples per axis",
                );
            }
        }
        v.vec_finite("fluid.body_force", &f.body_force);
        for (i, p) in f.probes.iter().enumerate() {
            let key = format!("fluid.probes[{i}]");
            v.vec_finite(&key, p);
            if let Some(size) = &size {
                v.inside(&key, p, size, "the probe");
            }
        }
    }

    // ---- particles ----
    if let Some(p) = &spec.particles {
        match p.diameter {
            Diameter::Mono(d) => v.positive("particles.diameter", d, " m"),
            Diameter::Range(a, b) => {
                v.positive("particles.diameter[0]", a, " m");
                v.positive("particles.diameter[1]", b, " m");
                if a > b {
                    v.err(
                        "particles.diameter",
                        Some(format!("[{a}, {b}]")),
                        "a range is [min, max] with min <= max",
                    );
                }
            }
        }
        v.positive("particles.density", p.density, " kg/m^3");
        v.positive("particles.youngs_modulus", p.youngs_modulus, " Pa");
        if v.finite("particles.poisson_ratio", p.poisson_ratio)
            && !(0.0..0.5).contains(&p.poisson_ratio)
        {
            v.err(
                "particles.poisson_ratio",
                Some(format!("{}", p.poisson_ratio)),
                "allowed 0 <= poisson_ratio < 0.5",
            );
        }
        if v.finite("particles.restitution", p.restitution)
            && !(p.restitution > 0.0 && p.restitution <= 1.0)
        {
            v.err(
                "particles.restitution",
                Some(format!("{}", p.restitution)),
                "allowed 0 < restitution <= 1 (ln e enters the damping, Di Renzo & Di Maio 2004)",
            );
        }
        v.non_negative("particles.friction", p.friction, "");
        if let TimeStep::Seconds(t) = p.time_step {
            v.positive("particles.time_step", t, " s (or \"auto\")");
        }
        if let (Substeps::Count(_), None) = (p.dem_substeps, &spec.fluid) {
            if !fork {
                v.err(
                    "particles.dem_substeps",
                    None,
                    "only used with a [fluid]; a dry job sets `time_step`",
                );
            }
        }
        if let Some(s) = p.skin {
            v.non_negative("particles.skin", s, " m");
        }
        let d_min = match p.diameter {
            Diameter::Mono(d) => d,
            Diameter::Range(a, _) => a,
        };
        let d_max = match p.diameter {
            Diameter::Mono(d) => d,
            Diameter::Range(_, b) => b,
        };
        if !fork && p.insert.is_none() && p.place.is_empty() {
            v.err(
                "particles",
                None,
                "a fresh job with [particles] needs [particles.insert] or [[particles.place]]",
            );
        }
        if let Some(ins) = &p.insert {
            if fork {
                v.err(
                    "particles.insert",
                    None,
                    "fresh scenes only: a fork takes its particles from the parent",
                );
            }
            if ins.count == 0 {
                v.err("particles.insert.count", Some("0".into()), "must be >= 1");
            }
            if ins.count > 1_000_000_000 {
                v.err(
                    "particles.insert.count",
                    Some(format!("{}", ins.count)),
                    "allowed at most 1e9 grains",
                );
            }
            let (lo, hi) = (&ins.region.min, &ins.region.max);
            v.vec_finite("particles.insert.region.min", lo);
            v.vec_finite("particles.insert.region.max", hi);
            let mut ok = true;
            for a in 0..3 {
                if lo[a] >= hi[a] {
                    v.err(
                        &format!("particles.insert.region.max[{a}]"),
                        Some(format!("{}", hi[a])),
                        format!("must exceed region.min[{a}] = {}", lo[a]),
                    );
                    ok = false;
                }
            }
            if let Some(size) = &size {
                v.inside("particles.insert.region.min", lo, size, "the insert region");
                v.inside("particles.insert.region.max", hi, size, "the insert region");
            }
            if ok && d_max.is_finite() && d_max > 0.0 {
                for a in 0..3 {
                    if hi[a] - lo[a] < d_max {
                        v.err(
                            &format!("particles.insert.region.max[{a}]"),
                            Some(format!("{}", hi[a])),
                            format!(
                                "the region is {} m along {}, narrower than a grain ({d_max} m)",
                                hi[a] - lo[a],
                                axis(a)
                            ),
                        );
                        ok = false;
                    }
                }
                // Waves are poured into layers at least 1.5 diameters tall (state.rs,
                // insert_wave): a thinner region would silently receive no grain.
                if ok && hi[1] - lo[1] < 1.5 * d_max {
                    v.err(
                        "particles.insert.region.max[1]",
                        Some(format!("{}", hi[1])),
                        format!(
                            "the region is {} m tall; grains are poured in layers at least 1.5 diameters ({} m) tall",
                            hi[1] - lo[1],
                            1.5 * d_max
                        ),
                    );
                    ok = false;
                }
                if let Some(h) = ins.wave_height {
                    if v.finite("particles.insert.wave_height", h)
                        && (h < 1.5 * d_max || h > hi[1] - lo[1])
                    {
                        v.err(
                            "particles.insert.wave_height",
                            Some(format!("{h}")),
                            format!(
                                "the height (m) of each poured layer: allowed 1.5 diameters ({}) <= wave_height <= the region's height ({})",
                                1.5 * d_max,
                                hi[1] - lo[1]
                            ),
                        );
                    }
                }
            }
            if ok && d_min.is_finite() && d_min > 0.0 {
                let vol = (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2]);
                let phi = ins.count as f64 * p.diameter.distribution().mean_volume_m3() / vol;
                if phi > MAX_INSERT_VOLUME_FRACTION {
                    v.err(
                        "particles.insert.count",
                        Some(format!("{}", ins.count)),
                        format!(
                            "{} grains fill {phi:.3} of the region's volume; insertion without overlap allows at most pi/6 = 0.524: enlarge the region or insert fewer",
                            ins.count
                        ),
                    );
                }
            }
            // The region must lie on the particles' side of every wall present at t = 0 (a
            // region that straddles the gate would put grains in front of it).
            if ok {
                for (j, w) in spec.walls.iter().enumerate() {
                    let n2 = dot(&w.normal, &w.normal);
                    if !(n2 > 0.0 && n2.is_finite()) || w.remove_at.is_some_and(|t| t <= 0.0) {
                        continue;
                    }
                    let n = n2.sqrt();
                    let worst = (0..8)
                        .map(|c| {
                            let corner = [
                                if c & 1 == 0 { lo[0] } else { hi[0] },
                                if c & 2 == 0 { lo[1] } else { hi[1] },
                                if c & 4 == 0 { lo[2] } else { hi[2] },
                            ];
                            let rel = [
                                corner[0] - w.point[0],
                                corner[1] - w.point[1],
                                corner[2] - w.point[2],
                            ];
                            dot(&rel, &w.normal) / n
                        })
                        .fold(f64::INFINITY, f64::min);
                    if worst < -1e-12 {
                        v.err(
                            "particles.insert.region",
                            None,
                            format!(
                                "the region reaches {:.3e} m behind wall `{}` (walls[{j}]): it must lie on the wall's particle side",
                                -worst, w.name
                            ),
                        );
                    }
                }
            }
            if let Some(t) = ins.trim_above {
                if v.finite("particles.insert.trim_above", t) {
                    let top = size.map(|s| s[1]).unwrap_or(f64::INFINITY);
                    if t <= 0.0 || t > top {
                        v.err(
                            "particles.insert.trim_above",
                            Some(format!("{t}")),
                            format!(
                                "a height (m) inside the domain: allowed 0 < trim_above <= {top}"
                            ),
                        );
                    }
                }
            }
        }
        if fork && !p.place.is_empty() {
            v.err(
                "particles.place",
                None,
                "fresh scenes only: a fork takes its particles from the parent",
            );
        }
        for (i, pl) in p.place.iter().enumerate() {
            let key = format!("particles.place[{i}]");
            v.vec_finite(&format!("{key}.position"), &pl.position);
            v.vec_finite(&format!("{key}.velocity"), &pl.velocity);
            v.vec_finite(&format!("{key}.angular_velocity"), &pl.angular_velocity);
            let d = pl.diameter.unwrap_or(d_min);
            if let Some(dd) = pl.diameter {
                v.positive(&format!("{key}.diameter"), dd, " m");
            }
            if let Some(size) = &size {
                v.inside(
                    &format!("{key}.position"),
                    &pl.position,
                    size,
                    "the particle",
                );
                let periodic = spec
                    .domain
                    .as_ref()
                    .map(|d| d.periodic)
                    .unwrap_or([false; 3]);
                let r = 0.5 * d;
                for a in 0..3 {
                    let x = pl.position[a];
                    if !periodic[a]
                        && (0.0..=size[a]).contains(&x)
                        && r.is_finite()
                        && (x < r || x > size[a] - r)
                    {
                        v.err(
                            &format!("{key}.position[{a}]"),
                            Some(format!("{x}")),
                            format!(
                                "the particle (radius {r} m) overlaps the domain wall along {}: allowed {r} to {} m",
                                axis(a),
                                size[a] - r
                            ),
                        );
                    }
                }
            }
            for (j, w) in spec.walls.iter().enumerate() {
                let n2 = dot(&w.normal, &w.normal);
                if n2 > 0.0 && n2.is_finite() && w.remove_at.is_none_or(|t| t > 0.0) {
                    let rel = [
                        pl.position[0] - w.point[0],
                        pl.position[1] - w.point[1],
                        pl.position[2] - w.point[2],
                    ];
                    let dist = dot(&rel, &w.normal) / n2.sqrt();
                    if dist < 0.5 * d {
                        v.err(
                            &format!("{key}.position"),
                            Some(fmt3(&pl.position)),
                            format!(
                                "the particle is {dist:.3e} m from wall `{}` (walls[{j}]) on its particle side, less than its radius {}",
                                w.name,
                                0.5 * d
                            ),
                        );
                    }
                }
            }
            for (j, q) in p.place.iter().enumerate().take(i) {
                let dq = q.diameter.unwrap_or(d_min);
                let rel = [
                    pl.position[0] - q.position[0],
                    pl.position[1] - q.position[1],
                    pl.position[2] - q.position[2],
                ];
                if dot(&rel, &rel).sqrt() < 0.5 * (d + dq) {
                    v.err(
                        &format!("{key}.position"),
                        Some(fmt3(&pl.position)),
                        format!("overlaps particles.place[{j}]"),
                    );
                }
            }
        }
    }

    // ---- walls ----
    for (i, w) in spec.walls.iter().enumerate() {
        let key = format!("walls[{i}]");
        if w.name.trim().is_empty() {
            v.err(
                &format!("{key}.name"),
                Some("\"\"".into()),
                "a wall needs a non-empty name",
            );
        }
        if spec.walls[..i].iter().any(|o| o.name == w.name) {
            v.err(
                &format!("{key}.name"),
                Some(format!("{:?}", w.name)),
                "wall names must be unique",
            );
        }
        v.vec_finite(&format!("{key}.point"), &w.point);
        v.vec_finite(&format!("{key}.normal"), &w.normal);
        v.vec_finite(&format!("{key}.velocity"), &w.velocity);
        let n2 = dot(&w.normal, &w.normal);
        if n2.is_finite() && n2 == 0.0 {
            v.err(
                &format!("{key}.normal"),
                Some(fmt3(&w.normal)),
                "must be a non-zero vector (towards the particles)",
            );
        }
        if n2 > 0.0 && n2.is_finite() {
            let vn = dot(&w.velocity, &w.normal) / n2.sqrt();
            if vn.abs() > 1e-12 * (1.0 + dot(&w.velocity, &w.velocity).sqrt()) {
                v.err(
                    &format!("{key}.velocity"),
                    Some(fmt3(&w.velocity)),
                    "a wall moves tangentially only: velocity . normal must be 0",
                );
            }
        }
        if let Some(size) = &size {
            v.inside(&format!("{key}.point"), &w.point, size, "the wall's point");
        }
        if let Some(t) = w.remove_at {
            v.non_negative(&format!("{key}.remove_at"), t, " s");
        }
    }

    // ---- time, checkpoint, output, stability ----
    v.positive("time.end", spec.time.end, " s");
    if let Some(ke) = spec.time.settle_kinetic_energy {
        v.positive("time.settle_kinetic_energy", ke, " J");
        if spec.particles.is_none() && !fork {
            v.err(
                "time.settle_kinetic_energy",
                Some(format!("{ke}")),
                "needs [particles]",
            );
        }
    }
    if let Some(e) = spec.checkpoint.every {
        v.positive("checkpoint.every", e, " s of simulated time");
    }
    if let Some(w) = spec.checkpoint.every_wall {
        if !(w.seconds.is_finite() && w.seconds > 0.0) {
            v.err(
                "checkpoint.every_wall",
                Some(format!("{}", w.seconds)),
                "must be a positive duration such as \"30m\"",
            );
        }
    }
    if spec.checkpoint.keep == 0 {
        v.err(
            "checkpoint.keep",
            Some("0".into()),
            "must be >= 1 (the newest checkpoints kept besides the final one)",
        );
    }
    if let Some(x) = spec.output.series_every {
        v.positive("output.series_every", x, " s");
    }
    if let Some(x) = spec.output.vtk_every {
        v.positive("output.vtk_every", x, " s");
    }
    if let Some(x) = spec.output.runout_length {
        v.positive("output.runout_length", x, " m");
    }
    if let Some(s) = &spec.stability {
        if let Some(m) = s.max_lattice_mach {
            v.positive("stability.max_lattice_mach", m, "");
        }
        if let Some(m) = s.max_density_deviation {
            v.positive("stability.max_density_deviation", m, "");
        }
        if let Some(m) = s.max_overlap_fraction {
            v.positive("stability.max_overlap_fraction", m, "");
        }
    }
    v.issues
}
