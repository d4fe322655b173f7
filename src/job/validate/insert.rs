//! `[particles.insert]`: a count of grains poured into a box, which must hold them: inside the
//! domain, wider and taller than a grain, not overfilled, on the particles' side of every wall.

use super::{axis, dot, Ctx, MAX_INSERT_VOLUME_FRACTION, V};
use crate::job::spec::{InsertSpec, ParticlesSpec};

/// Check `[particles.insert]`; `d_min` and `d_max` are the smallest and largest diameters
/// (possibly invalid, already reported). The checks on the region's size, fill and walls run
/// only on a region whose corners are in order.
pub(super) fn check(
    v: &mut V,
    cx: &Ctx,
    p: &ParticlesSpec,
    ins: &InsertSpec,
    d_min: f64,
    d_max: f64,
) {
    if cx.fork {
        v.err(
            "particles.insert",
            None,
            "fresh scenes only: a fork takes its particles from the parent",
        );
    }
    count(v, ins);
    let mut ok = region(v, cx, ins);
    if ok && d_max.is_finite() && d_max > 0.0 {
        ok = holds_grains(v, ins, d_max);
        wave_height(v, ins, d_max);
    }
    if ok && d_min.is_finite() && d_min > 0.0 {
        fill(v, p, ins);
    }
    if ok {
        clear_of_walls(v, cx, ins);
    }
    trim_above(v, cx, ins);
}

fn count(v: &mut V, ins: &InsertSpec) {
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
}

/// Finite corners inside the domain, `min < max` on every axis; true when the corners are in
/// order.
fn region(v: &mut V, cx: &Ctx, ins: &InsertSpec) -> bool {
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
    if let Some(size) = &cx.size {
        v.inside("particles.insert.region.min", lo, size, "the insert region");
        v.inside("particles.insert.region.max", hi, size, "the insert region");
    }
    ok
}

/// The region is wider than the largest grain on every axis and tall enough for one poured
/// layer; true when it is.
fn holds_grains(v: &mut V, ins: &InsertSpec, d_max: f64) -> bool {
    let (lo, hi) = (&ins.region.min, &ins.region.max);
    let mut ok = true;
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
    // Waves are poured into layers at least 1.5 diameters tall (`insert_wave` in src/sim/protocol.rs):
    // a thinner region would silently receive no grain.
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
    ok
}

/// `wave_height`: from one poured layer (1.5 diameters) to the region's height.
fn wave_height(v: &mut V, ins: &InsertSpec, d_max: f64) {
    let (lo, hi) = (&ins.region.min, &ins.region.max);
    if let Some(h) = ins.wave_height {
        if v.finite("particles.insert.wave_height", h) && (h < 1.5 * d_max || h > hi[1] - lo[1]) {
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

/// The grains' volume must fit the region at the densest packing insertion can reach.
fn fill(v: &mut V, p: &ParticlesSpec, ins: &InsertSpec) {
    let (lo, hi) = (&ins.region.min, &ins.region.max);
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

/// The region must lie on the particles' side of every wall present at t = 0 (a region that
/// straddles the gate would put grains in front of it). Walls with an invalid normal are
/// reported by the `[[walls]]` rules.
fn clear_of_walls(v: &mut V, cx: &Ctx, ins: &InsertSpec) {
    let (lo, hi) = (&ins.region.min, &ins.region.max);
    for (j, w) in cx.spec.walls.iter().enumerate() {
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

/// `trim_above`: a height inside the domain (any positive height when the domain is unknown).
fn trim_above(v: &mut V, cx: &Ctx, ins: &InsertSpec) {
    if let Some(t) = ins.trim_above {
        if v.finite("particles.insert.trim_above", t) {
            let top = cx.size.map(|s| s[1]).unwrap_or(f64::INFINITY);
            if t <= 0.0 || t > top {
                v.err(
                    "particles.insert.trim_above",
                    Some(format!("{t}")),
                    format!("a height (m) inside the domain: allowed 0 < trim_above <= {top}"),
                );
            }
        }
    }
}
