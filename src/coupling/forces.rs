//! [`Coupling::forces`]: the hydrodynamic force and torque on each particle (Noble &
//! Torczynski 1998, eqs. 2.12-2.13) from the momentum the fluid step's solid collisions gave
//! the fluid, entry by entry (`PartialSolid::entry_momentum`, formed here from each cell's
//! moments and the entry's B and u_s).
//!
//! The reduction is split into a number of entry chunks that depends only on the entry count,
//! each summed in entry order and added in chunk order, so the result has the same bits for
//! any thread count (`tests/suite/coupling_geometry.rs`, `tests/suite/runner_coupled.rs`).

use nalgebra::Vector3;
use rayon::prelude::*;

use super::grid::min_image;
use super::Coupling;
use crate::lbm::PartialSolid;
use crate::units::FluidUnits;

/// Maximum number of fixed entry chunks of the force reduction; the count depends only on the
/// number of entries, never on the thread count (determinism).
const FORCE_CHUNKS: usize = 32;
/// Entries per force chunk below which fewer chunks are used.
const FORCE_CHUNK_MIN: usize = 1 << 15;

impl Coupling {
    /// After the fluid step: hydrodynamic force (N) and torque (N m) on every particle,
    /// F = -sum over its entries of the entry momentum (eq. 2.12, with the sign of the momentum
    /// the fluid lost) and T = sum (x_cell - x_p) x F_entry (eq. 2.13), minimum image on
    /// periodic axes. The entries are split into a fixed number of chunks that depends only on
    /// the entry count; each chunk sums in entry order and the chunks are added in order, so
    /// the result is bitwise the same for any thread count. Particles no cell lists get zero.
    /// Takes `&mut self` because the per-chunk partial sums live in the scratch buffers.
    #[allow(clippy::too_many_arguments)]
    pub fn forces(
        &mut self,
        psm: &PartialSolid,
        units: &FluidUnits,
        pos_m: &[Vector3<f64>],
        grid_n: [usize; 3],
        periodic: [bool; 3],
        force_n: &mut [Vector3<f64>],
        torque_nm: &mut [Vector3<f64>],
    ) {
        let np = pos_m.len().min(force_n.len()).min(torque_nm.len());
        force_n.iter_mut().for_each(|f| *f = Vector3::zeros());
        torque_nm.iter_mut().for_each(|t| *t = Vector3::zeros());
        let nentries = psm.entry_particle.len();
        if np == 0 || psm.cells.is_empty() || nentries == 0 || psm.cell_moments.len() < psm.len() {
            return;
        }
        let [nx, ny, _] = grid_n;
        let nf = [grid_n[0] as f64, grid_n[1] as f64, grid_n[2] as f64];
        let inv_dx = 1.0 / units.dx_m;
        let ncells = psm.cells.len();
        // Chunks are ranges of cells with about equal entry counts, fixed by the entry count.
        let nchunks = (nentries / FORCE_CHUNK_MIN).clamp(1, FORCE_CHUNKS);
        self.partial.clear();
        self.partial.resize(nchunks * np, [0.0; 6]);
        let per_chunk = nentries.div_ceil(nchunks);
        let entry_start = &psm.entry_start;
        let cell_bound = |c: usize| -> usize {
            // First cell whose entries start at or after c * per_chunk.
            let target = (c * per_chunk).min(nentries) as u32;
            entry_start[..ncells].partition_point(|&s| s < target)
        };
        // Particle centres in lattice units, once per call rather than once per entry.
        self.centre.clear();
        self.centre.extend(
            pos_m[..np]
                .iter()
                .map(|p| [p.x * inv_dx, p.y * inv_dx, p.z * inv_dx]),
        );
        let centre = &self.centre;
        self.partial
            .par_chunks_mut(np)
            .enumerate()
            .for_each(|(c, part)| {
                let k0 = if c == 0 { 0 } else { cell_bound(c) };
                let k1 = if c + 1 == nchunks {
                    ncells
                } else {
                    cell_bound(c + 1)
                };
                force_chunk(psm, k0..k1, centre, [nx, ny], nf, periodic, part);
            });
        let fs = units.force_scale_n();
        let ts = units.torque_scale_nm();
        let partial = &self.partial;
        force_n[..np]
            .par_iter_mut()
            .zip(torque_nm[..np].par_iter_mut())
            .enumerate()
            .for_each(|(p, (f, t))| {
                let mut s = [0.0; 6];
                for c in 0..nchunks {
                    let q = &partial[c * np + p];
                    for a in 0..6 {
                        s[a] += q[a];
                    }
                }
                *f = Vector3::new(s[0], s[1], s[2]) * fs;
                *t = Vector3::new(s[3], s[4], s[5]) * ts;
            });
    }
}

/// Sum minus the momentum of the entries of cells `cells` into per-particle force and torque
/// (lattice units), in entry order: `part[p]` = (F, T) of particle p from these cells.
#[inline(never)]
fn force_chunk(
    psm: &PartialSolid,
    cells: std::ops::Range<usize>,
    centre: &[[f64; 3]],
    [nx, ny]: [usize; 2],
    nf: [f64; 3],
    periodic: [bool; 3],
    part: &mut [[f64; 6]],
) {
    let np = centre.len().min(part.len());
    let (k0, k1) = (cells.start, cells.end);
    if k0 >= k1 {
        return;
    }
    let starts = &psm.entry_start[k0..=k1];
    let particle = &psm.entry_particle;
    let (b, us) = (&psm.entry_b, &psm.entry_us);
    // Cells increase, so the row (and its y, z) changes rarely: divide only then.
    let mut row_base = usize::MAX / 2;
    let mut yz = [0.0; 2];
    for (k, &cell) in psm.cells[k0..k1].iter().enumerate() {
        let cell = cell as usize;
        if cell < row_base || cell >= row_base + nx {
            let row = cell / nx;
            row_base = row * nx;
            yz = [(row % ny) as f64 + 0.5, (row / ny) as f64 + 0.5];
        }
        let x = [(cell - row_base) as f64 + 0.5, yz[0], yz[1]];
        let (e0, e1) = (starts[k] as usize, starts[k + 1] as usize);
        // The cell's moments; each entry's momentum is B_e (m + rho u_e)
        // (`PartialSolid::entry_momentum`, the same operations).
        let [m0, m1, m2, rho] = psm.cell_moments[k0 + k];
        for ((&p, &b), u) in particle[e0..e1].iter().zip(&b[e0..e1]).zip(&us[e0..e1]) {
            let p = p as usize;
            if p >= np {
                continue;
            }
            let m = [
                b * (m0 + rho * u[0]),
                b * (m1 + rho * u[1]),
                b * (m2 + rho * u[2]),
            ];
            let f = [-m[0], -m[1], -m[2]];
            let c = &centre[p];
            let mut r = [0.0; 3];
            for a in 0..3 {
                r[a] = min_image(x[a] - c[a], nf[a], periodic[a]);
            }
            let acc = &mut part[p];
            acc[0] += f[0];
            acc[1] += f[1];
            acc[2] += f[2];
            acc[3] += r[1] * f[2] - r[2] * f[1];
            acc[4] += r[2] * f[0] - r[0] * f[2];
            acc[5] += r[0] * f[1] - r[1] * f[0];
        }
    }
}
