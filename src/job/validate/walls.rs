//! `[[walls]]`: named planes acting on particles, each with a non-zero normal towards the
//! particles and a tangential velocity.

use super::{dot, fmt3, Ctx, V};

/// Check every `[[walls]]` entry.
pub(super) fn check(v: &mut V, cx: &Ctx) {
    let walls = &cx.spec.walls;
    for (i, w) in walls.iter().enumerate() {
        let key = format!("walls[{i}]");
        if w.name.trim().is_empty() {
            v.err(
                &format!("{key}.name"),
                Some("\"\"".into()),
                "a wall needs a non-empty name",
            );
        }
        // Forks merge walls by name (`crate::job::resolve::merge_fork`).
        if walls[..i].iter().any(|o| o.name == w.name) {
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
        if let Some(size) = &cx.size {
            v.inside(&format!("{key}.point"), &w.point, size, "the wall's point");
        }
        if let Some(t) = w.remove_at {
            v.non_negative(&format!("{key}.remove_at"), t, " s");
        }
    }
}
