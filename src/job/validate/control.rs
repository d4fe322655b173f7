//! The run-control tables: `[time]` (required), `[checkpoint]`, `[output]` and `[stability]`
//! (optional, with defaults). A fork gives its own; they are never inherited.

use super::{Ctx, V};
use crate::job::spec::JobSpec;

/// `[time]`: a positive end time; a settling threshold only for a job with grains.
pub(super) fn time(v: &mut V, cx: &Ctx) {
    let spec = cx.spec;
    v.positive("time.end", spec.time.end, " s");
    if let Some(ke) = spec.time.settle_kinetic_energy {
        v.positive("time.settle_kinetic_energy", ke, " J");
        if spec.particles.is_none() && !cx.fork {
            v.err(
                "time.settle_kinetic_energy",
                Some(format!("{ke}")),
                "needs [particles]",
            );
        }
    }
}

/// `settle_pore_pressure`: positive, and read at the job's probes.
pub(super) fn settle_pressure(v: &mut V, spec: &JobSpec) {
    let Some(pa) = spec.time.settle_pore_pressure else {
        return;
    };
    v.positive("time.settle_pore_pressure", pa, " Pa");
    let probes = spec.fluid.as_ref().map_or(0, |f| f.probes.len());
    if probes == 0 || spec.particles.is_none() {
        v.err(
            "time.settle_pore_pressure",
            Some(format!("{pa}")),
            "needs [fluid] with `probes` and [particles]: it is the excess pore pressure at the probes of an immersed packing",
        );
    }
}

/// `[checkpoint]`: positive intervals, at least one periodic checkpoint kept.
pub(super) fn checkpoint(v: &mut V, spec: &JobSpec) {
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
    if let Some(w) = spec.checkpoint.grace_period {
        if !(w.seconds.is_finite() && w.seconds > 0.0) {
            v.err(
                "checkpoint.grace_period",
                Some(format!("{}", w.seconds)),
                "must be a positive duration such as \"30s\" (the scheduler's time between its stop signal and SIGKILL)",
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
}

/// `[output]`: positive intervals and runout length.
pub(super) fn output(v: &mut V, spec: &JobSpec) {
    if let Some(x) = spec.output.series_every {
        v.positive("output.series_every", x, " s");
    }
    if let Some(x) = spec.output.vtk_every {
        v.positive("output.vtk_every", x, " s");
    }
    if let Some(x) = spec.output.runout_length {
        v.positive("output.runout_length", x, " m");
    }
}

/// `[stability]`: positive limits.
pub(super) fn stability(v: &mut V, spec: &JobSpec) {
    let Some(s) = &spec.stability else {
        return;
    };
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
