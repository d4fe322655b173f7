//! `[particles]`: the grain sizes, the material, the DEM timing and the Verlet skin; then the
//! two ways of creating grains, `[particles.insert]` and `[[particles.place]]`.

use super::{insert, place, Ctx, V};
use crate::job::spec::{Diameter, ParticlesSpec, Substeps, TimeStep};
use crate::scene::description::LubricationKind;

/// Check `[particles]` and its sub-tables.
pub(super) fn check(v: &mut V, cx: &Ctx, p: &ParticlesSpec) {
    diameter(v, p.diameter);
    material(v, p);
    timing(v, cx, p);
    if let Some(s) = p.skin {
        v.non_negative("particles.skin", s, " m");
    }
    lubrication(v, cx, p);
    let sizes = p.diameter.distribution();
    let (d_min, d_max) = (sizes.min_m(), sizes.max_m());
    if !cx.fork && p.insert.is_none() && p.place.is_empty() {
        v.err(
            "particles",
            None,
            "a fresh job with [particles] needs [particles.insert] or [[particles.place]]",
        );
    }
    if let Some(ins) = &p.insert {
        insert::check(v, cx, p, ins, d_min, d_max);
    }
    place::check(v, cx, p, d_min);
}

/// `diameter`: one positive size, or a `[min, max]` range.
fn diameter(v: &mut V, d: Diameter) {
    match d {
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
}

/// Density, Young's modulus, Poisson's ratio, restitution and friction.
fn material(v: &mut V, p: &ParticlesSpec) {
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
}

/// `time_step` (a dry job's DEM step) and `dem_substeps` (DEM steps per fluid step).
fn timing(v: &mut V, cx: &Ctx, p: &ParticlesSpec) {
    if let TimeStep::Seconds(t) = p.time_step {
        v.positive("particles.time_step", t, " s (or \"auto\")");
    }
    // A fork may take its fluid from the parent.
    if let (Substeps::Count(_), None) = (p.dem_substeps, &cx.spec.fluid) {
        if !cx.fork {
            v.err(
                "particles.dem_substeps",
                None,
                "only used with a [fluid]; a dry job sets `time_step`",
            );
        }
    }
}

/// `lubrication` and its two lengths: the model needs a fluid (its viscosity and spacing), and
/// the lengths are used only by `lubrication = "normal"`.
fn lubrication(v: &mut V, cx: &Ctx, p: &ParticlesSpec) {
    let normal = p.lubrication == LubricationKind::Normal;
    if normal && cx.spec.fluid.is_none() && !cx.fork {
        v.err(
            "particles.lubrication",
            Some("\"normal\"".into()),
            "lubrication needs a [fluid] (its viscosity and lattice spacing); a dry job allows only \"none\"",
        );
    }
    for (key, value, unit) in [
        (
            "particles.lubrication_cutoff_cells",
            p.lubrication_cutoff_cells,
            " lattice spacings",
        ),
        (
            "particles.lubrication_roughness",
            p.lubrication_roughness,
            " m",
        ),
    ] {
        let Some(x) = value else { continue };
        if normal {
            v.positive(key, x, unit);
        } else {
            v.err(
                key,
                Some(format!("{x}")),
                "only used with `lubrication = \"normal\"`",
            );
        }
    }
}
