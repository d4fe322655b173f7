//! `[fluid]`: the material, the two pairs of alternatives that set the lattice (resolution and
//! time scale), the options that belong to one choice only, forcing and probes.

use super::{Ctx, V};
use crate::job::spec::{FluidSpec, SolidFractionKind};
use crate::scene::description::CollisionKind;

/// Check `[fluid]`.
pub(super) fn check(v: &mut V, cx: &Ctx, f: &FluidSpec) {
    v.positive("fluid.density", f.density, " kg/m^3");
    v.positive("fluid.viscosity", f.viscosity, " Pa s (dynamic viscosity)");
    resolution(v, cx, f);
    time_scale(v, f);
    options(v, f);
    v.vec_finite("fluid.body_force", &f.body_force);
    for (i, p) in f.probes.iter().enumerate() {
        let key = format!("fluid.probes[{i}]");
        v.vec_finite(&key, p);
        if let Some(size) = &cx.size {
            v.inside(&key, p, size, "the probe");
        }
    }
    if let Some(p) = &f.reference_probe {
        v.vec_finite("fluid.reference_probe", p);
        if let Some(size) = &cx.size {
            v.inside("fluid.reference_probe", p, size, "the reference probe");
        }
    }
}

/// Exactly one of `cells_per_diameter` and `cell_size`.
fn resolution(v: &mut V, cx: &Ctx, f: &FluidSpec) {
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
            // A fork may take its grains from the parent.
            if cx.spec.particles.is_none() && !cx.fork {
                v.err(
                    "fluid.cells_per_diameter",
                    Some(format!("{n}")),
                    "there is no [particles] table to take a diameter from; give `cell_size` (m)",
                );
            }
        }
        (None, Some(dx)) => v.positive("fluid.cell_size", dx, " m"),
    }
}

/// Exactly one of `max_velocity` and `tau`.
fn time_scale(v: &mut V, f: &FluidSpec) {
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
}

/// `lattice_speed`, `trt_magic` and `subsamples`: each only with the choice it refines, so that
/// a setting that would be ignored is an error.
fn options(v: &mut V, f: &FluidSpec) {
    if let Some(ls) = f.lattice_speed {
        if !(ls.is_finite() && ls > 0.0 && ls <= 0.4) {
            v.err(
                "fluid.lattice_speed",
                Some(format!("{ls}")),
                "allowed 0 < lattice_speed <= 0.4 (D3Q19 BGK is unstable above ~0.42, docs/stability.md; 0.1 is usual)",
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
}
