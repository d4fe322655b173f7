//! Pore-pressure probes that read fluid nodes only, against a reference in clear fluid.
//!
//! The paper's probe "keeps as a fluid node during the collapse". A lattice cell that a grain
//! covers (solid fraction above 0) holds, besides pore fluid, the fluid that the solid collision
//! carries with the grain, so its density is not the pore pressure. A probe therefore
//! interpolates trilinearly over the corner cells that no grain covers (weights renormalised);
//! when grains cover all eight it reads the nearest uncovered cell within one grain diameter
//! (ties to the lower cell index); when there is none it reports no value (NaN) and says so
//! (`covered_share` = 1), never a silent average with solid.
//!
//! The fluid carries no hydrostatic gradient (gravity acts on the grains as their buoyant
//! weight), so the excess pore pressure is the pressure at the probe less that at the reference
//! probe, which sits in clear fluid away from the grains: the mean density of the closed box,
//! which grains moving through it change, no longer enters.

use super::model::Model;
use super::state::State;
use crate::lbm::{Fluid, PartialSolid};

/// One probe's reading.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProbeReading {
    /// Lattice density at the probe from fluid nodes only; NaN when none was found.
    pub density: f64,
    /// Share of the trilinear weight that fell on covered cells: 0 among fluid nodes, 1 when
    /// the nearest fluid node was read instead (or none was found).
    pub covered_share: f64,
}

/// Whether grains cover `cell` (it has entries in the covered-cell set; `cells` is sorted).
fn covered(psm: &PartialSolid, cell: usize) -> bool {
    psm.cells.binary_search(&(cell as u32)).is_ok()
}

/// Read the fluid at `pos_lattice` (cell units, centres at i + 1/2) from fluid nodes only,
/// looking up to `search` cells along each axis when grains cover every corner.
pub fn read_probe(
    fluid: &Fluid,
    psm: &PartialSolid,
    pos_lattice: [f64; 3],
    search: usize,
) -> ProbeReading {
    if let Some((rho, share)) = fluid.density_trilinear_where(pos_lattice, |c| !covered(psm, c)) {
        return ProbeReading {
            density: rho,
            covered_share: 1.0 - share,
        };
    }
    let grid = fluid.grid();
    let h = search as i64;
    let mut best: Option<(f64, usize)> = None;
    // The cell that contains the probe, then a cube of half-width `search` around it.
    let centre: [i64; 3] = std::array::from_fn(|a| (pos_lattice[a] - 0.5).round() as i64);
    for dz in -h..=h {
        for dy in -h..=h {
            for dx in -h..=h {
                let d = [dx, dy, dz];
                let mut idx = [0usize; 3];
                let mut dist2 = 0.0;
                let mut inside = true;
                for a in 0..3 {
                    let n = grid.n[a] as i64;
                    let mut i = centre[a] + d[a];
                    if grid.periodic[a] {
                        i = i.rem_euclid(n);
                    } else if i < 0 || i >= n {
                        inside = false;
                        break;
                    }
                    idx[a] = i as usize;
                    let off = (centre[a] + d[a]) as f64 + 0.5 - pos_lattice[a];
                    dist2 += off * off;
                }
                if !inside {
                    continue;
                }
                let cell = grid.index(idx[0], idx[1], idx[2]);
                if fluid.is_solid(cell) || covered(psm, cell) {
                    continue;
                }
                if best.is_none_or(|(b, c)| dist2 < b || (dist2 == b && cell < c)) {
                    best = Some((dist2, cell));
                }
            }
        }
    }
    ProbeReading {
        density: best.map_or(f64::NAN, |(_, c)| fluid.density(c)),
        covered_share: 1.0,
    }
}

impl State {
    /// Excess pore pressure (Pa) at every probe of the job, each against the reference probe,
    /// and each probe's covered share, into `out` (empty without a fluid). Returns the reference
    /// probe's own pressure (Pa) against the lattice's rest density 1 (NaN without a fluid).
    pub fn probe_pressures(&self, model: &Model, out: &mut Vec<(f64, f64)>) -> f64 {
        out.clear();
        let (Some(f), Some(fm)) = (&self.fluid, &model.fluid) else {
            return f64::NAN;
        };
        let psm = &self.psm;
        let reference = read_probe(f, psm, fm.reference_probe_lattice, fm.probe_search_cells);
        let p_ref = crate::lbm::excess_pressure_pa(reference.density, &fm.units);
        for pr in &fm.probes_lattice {
            let r = read_probe(f, psm, *pr, fm.probe_search_cells);
            let p = crate::lbm::excess_pressure_pa(r.density, &fm.units);
            out.push((p - p_ref, r.covered_share));
        }
        p_ref
    }
}
