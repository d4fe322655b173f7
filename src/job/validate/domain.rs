//! `[domain]`: the box every position is checked against.

use super::{axis, fmt3, V};
use crate::job::spec::JobSpec;

/// Check `[domain]`; returns its edge lengths when they are all valid, for the position checks
/// of the other tables. A fresh job must give the table; a fork inherits its parent's.
pub(super) fn check(v: &mut V, spec: &JobSpec, fork: bool) -> Option<[f64; 3]> {
    let Some(d) = &spec.domain else {
        if !fork {
            v.err(
                "domain",
                None,
                "missing table [domain] with `size` (m): a fresh job needs its box",
            );
        }
        return None;
    };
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
