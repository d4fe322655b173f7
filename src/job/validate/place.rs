//! `[[particles.place]]`: explicit grains, each finite, inside the domain, clear of the domain's
//! wall faces, of every `[[walls]]` plane present at t = 0 and of the grains placed before it.

use super::{axis, dot, fmt3, Ctx, V};
use crate::job::spec::{ParticlesSpec, PlaceSpec};

/// Check every `[[particles.place]]` entry; `d_min` is the diameter of an entry without its own.
pub(super) fn check(v: &mut V, cx: &Ctx, p: &ParticlesSpec, d_min: f64) {
    if cx.fork && !p.place.is_empty() {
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
        if let Some(size) = &cx.size {
            in_domain(v, cx, &key, pl, d, size);
        }
        clear_of_walls(v, cx, &key, pl, d);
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

/// The centre inside the domain, and the grain clear of every non-periodic face.
fn in_domain(v: &mut V, cx: &Ctx, key: &str, pl: &PlaceSpec, d: f64, size: &[f64; 3]) {
    v.inside(
        &format!("{key}.position"),
        &pl.position,
        size,
        "the particle",
    );
    let periodic = cx
        .spec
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

/// At least a radius on the particle side of every wall present at t = 0 (walls with an invalid
/// normal are reported by the `[[walls]]` rules).
fn clear_of_walls(v: &mut V, cx: &Ctx, key: &str, pl: &PlaceSpec, d: f64) {
    for (j, w) in cx.spec.walls.iter().enumerate() {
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
}
