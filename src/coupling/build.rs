//! [`Coupling::build`]: the covered-cell CSR (`PartialSolid`) from the particles.
//!
//! With the linear solid-fraction estimate a step's CSR comes from the kept layout of
//! `layout` (one sweep over a superset of the covered cells); this file's direct build makes
//! that layout, and every step's CSR for the cell decomposition, for a `Coupling::direct`, and
//! where a periodic axis is too short for the layout.
//!
//! The particles are converted to lattice units, binned by the lattice rows they reach
//! (`bins`), and the rows are processed in parallel chunks, in two passes (`rows`): the first
//! measures every chunk (pieces, solid fractions, counts), prefix sums over the chunks in chunk
//! order place each chunk in the CSR, and the second writes each chunk straight into the final
//! arrays. The result is the canonical CSR order whatever the thread count or chunking, and
//! nothing is sorted, copied, or reallocated once the largest configuration has been seen.
//! Costs: docs/coupling-performance.md; the bitwise checks: `tests/suite/coupling_build.rs` and
//! `tests/suite/coupling_geometry.rs`.

use nalgebra::Vector3;
use rayon::prelude::*;

use super::rows::RowChunk;
use super::{Coupling, CouplingParams};
use crate::lbm::PartialSolid;
use crate::units::FluidUnits;

/// A particle in lattice coordinates, as the row processing needs it.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct LatticeParticle {
    /// Centre (lattice; cell centres at i + 1/2).
    pub(super) centre: [f64; 3],
    /// Radius (cells).
    pub(super) radius: f64,
    /// The linear estimate's bias-free radius R - 1/(12 R) (`solid_fraction`), computed once.
    pub(super) r_eff: f64,
    /// Velocity (lattice).
    pub(super) vel: [f64; 3],
    /// Angular velocity (radians per fluid step).
    pub(super) omega: [f64; 3],
}

/// Raw pointers to the CSR arrays of the `PartialSolid` being filled. Each chunk of rows
/// writes only its own cells `cell_base..cell_base + ncells` and entries
/// `entry_base..entry_base + nentries`, disjoint by construction (prefix sums of the counts).
#[derive(Clone, Copy)]
pub(super) struct CsrOut {
    pub(super) cells: *mut u32,
    pub(super) start: *mut u32,
    pub(super) particle: *mut u32,
    pub(super) b: *mut f64,
    pub(super) us: *mut [f64; 3],
    pub(super) cell_b: *mut f64,
    pub(super) cell_v: *mut [f64; 3],
}
// SAFETY: the pointers are only written through at disjoint indices (above).
unsafe impl Send for CsrOut {}
unsafe impl Sync for CsrOut {}

/// Where one writer's cells and entries go in the CSR: its counts, from its first pass, and
/// its first cell and entry, from [`place`].
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct CsrRange {
    pub(super) ncells: usize,
    pub(super) nentries: usize,
    pub(super) cell_base: usize,
    pub(super) entry_base: usize,
}

/// One writer's part of the CSR (its [`CsrRange`] of every array), as slices: cells, entry
/// starts, entry particles, B, u_s, B_n and V.
pub(super) type CsrPart<'a> = (
    &'a mut [u32],
    &'a mut [u32],
    &'a mut [u32],
    &'a mut [f64],
    &'a mut [[f64; 3]],
    &'a mut [f64],
    &'a mut [[f64; 3]],
);

impl CsrOut {
    /// The slices of range `r`.
    ///
    /// # Safety
    /// `r` must be a range that [`place`] placed for these arrays, and no other writer may
    /// touch it while the slices live.
    pub(super) unsafe fn part<'a>(self, r: &CsrRange) -> CsrPart<'a> {
        let (c, nc, e, ne) = (r.cell_base, r.ncells, r.entry_base, r.nentries);
        unsafe {
            (
                std::slice::from_raw_parts_mut(self.cells.add(c), nc),
                std::slice::from_raw_parts_mut(self.start.add(c), nc),
                std::slice::from_raw_parts_mut(self.particle.add(e), ne),
                std::slice::from_raw_parts_mut(self.b.add(e), ne),
                std::slice::from_raw_parts_mut(self.us.add(e), ne),
                std::slice::from_raw_parts_mut(self.cell_b.add(c), nc),
                std::slice::from_raw_parts_mut(self.cell_v.add(c), nc),
            )
        }
    }
}

/// Rows per build chunk are chosen so that there are about this many chunks (load balance for
/// rayon; the result does not depend on it).
const BUILD_CHUNKS: usize = 256;

/// What every row needs besides the particles.
pub(super) struct Geometry {
    /// Lattice size.
    pub(super) n: [usize; 3],
    /// Which axes wrap.
    pub(super) periodic: [bool; 3],
    pub(super) params: CouplingParams,
}

impl Coupling {
    /// Fill `psm` with every cell any particle touches (eps > 0): eps by `params.method`,
    /// B by `params.b_weight` (eq. 2.10 of a cell's total solid fraction, shared among its
    /// entries in proportion to their fractions), and u_s = v + omega x (x_cell - x_p) in lattice units. Inputs in SI,
    /// converted with `units`; `grid_n` is the lattice size, `periodic` which axes wrap.
    /// `cell_b` and `cell_v` hold each cell's sums of B_e and B_e u_e (entry order);
    /// `cell_moments` is left to the fluid step that follows. The result is the canonical CSR
    /// whether it came from the kept layout or the direct build, bit for bit.
    #[allow(clippy::too_many_arguments)]
    pub fn build(
        &mut self,
        grid_n: [usize; 3],
        periodic: [bool; 3],
        units: &FluidUnits,
        params: &CouplingParams,
        pos_m: &[Vector3<f64>],
        vel_m_s: &[Vector3<f64>],
        omega_rad_s: &[Vector3<f64>],
        radius_m: &[f64],
        psm: &mut PartialSolid,
    ) {
        let np = pos_m
            .len()
            .min(vel_m_s.len())
            .min(omega_rad_s.len())
            .min(radius_m.len());
        let [nx, ny, nz] = grid_n;
        if np == 0 || nx == 0 || ny * nz == 0 {
            psm.clear();
            return;
        }
        self.load_particles(units, pos_m, vel_m_s, omega_rad_s, &radius_m[..np]);
        if !self.direct_only && self.layout_applies(grid_n, periodic, params) {
            self.build_from_layout(grid_n, periodic, params, psm);
        } else {
            self.build_direct(grid_n, periodic, params, psm);
        }
    }

    /// The direct build of `self.particles` into `psm`: the rows' two passes (module docs).
    pub(super) fn build_direct(
        &mut self,
        grid_n: [usize; 3],
        periodic: [bool; 3],
        params: &CouplingParams,
        psm: &mut PartialSolid,
    ) {
        let nrows = grid_n[1] * grid_n[2];
        self.refresh_bins(grid_n, periodic);

        // First pass, rows in parallel chunks: every row's pieces and solid fractions, and the
        // chunk's counts of covered cells and entries.
        let rows_per_chunk = nrows.div_ceil(BUILD_CHUNKS).max(1);
        let nchunks = nrows.div_ceil(rows_per_chunk);
        if self.chunks.len() < nchunks {
            self.chunks.resize_with(nchunks, RowChunk::default);
        }
        let particles = &self.particles;
        let row_start = &self.row_start;
        let row_particles = &self.row_particles;
        let geo = Geometry {
            n: grid_n,
            periodic,
            params: *params,
        };
        let chunks = &mut self.chunks[..nchunks];
        chunks.par_iter_mut().enumerate().for_each(|(c, ch)| {
            let r0 = c * rows_per_chunk;
            let r1 = (r0 + rows_per_chunk).min(nrows);
            ch.measure(r0..r1, row_start, row_particles, particles, &geo);
        });

        // Each chunk's place in the CSR, then the second pass writes every chunk's cells and
        // entries straight into the final arrays.
        let out = place(chunks.iter_mut().map(|ch| &mut ch.range), psm);
        chunks.par_iter_mut().enumerate().for_each(|(c, ch)| {
            let r0 = c * rows_per_chunk;
            // SAFETY: `out` holds every chunk's cells and entries (`place`), and this
            // chunk writes only its own ranges (`CsrOut`).
            unsafe { ch.write(r0, particles, &geo, out) };
        });
    }

    /// The first `radius_m.len()` particles in lattice units (cell centres at i + 1/2, so
    /// x_lattice = x / dx), into `self.particles`.
    fn load_particles(
        &mut self,
        units: &FluidUnits,
        pos_m: &[Vector3<f64>],
        vel_m_s: &[Vector3<f64>],
        omega_rad_s: &[Vector3<f64>],
        radius_m: &[f64],
    ) {
        let inv_dx = 1.0 / units.dx_m;
        let vscale = units.dt_s / units.dx_m;
        self.particles.clear();
        self.particles.extend((0..radius_m.len()).map(|p| {
            let radius = radius_m[p] * inv_dx;
            LatticeParticle {
                centre: [
                    pos_m[p].x * inv_dx,
                    pos_m[p].y * inv_dx,
                    pos_m[p].z * inv_dx,
                ],
                radius,
                r_eff: radius - 1.0 / (12.0 * radius),
                vel: [
                    vel_m_s[p].x * vscale,
                    vel_m_s[p].y * vscale,
                    vel_m_s[p].z * vscale,
                ],
                omega: [
                    omega_rad_s[p].x * units.dt_s,
                    omega_rad_s[p].y * units.dt_s,
                    omega_rad_s[p].z * units.dt_s,
                ],
            }
        }));
    }
}

/// Give each writer its first cell and entry in the CSR (prefix sums of the measured counts,
/// in the writers' order, which is the CSR's), size the arrays of `psm` to the totals, and
/// return where the writers write.
pub(super) fn place<'a>(
    ranges: impl Iterator<Item = &'a mut CsrRange>,
    psm: &mut PartialSolid,
) -> CsrOut {
    let (mut ncells, mut nentries) = (0usize, 0usize);
    for r in ranges {
        r.cell_base = ncells;
        r.entry_base = nentries;
        ncells += r.ncells;
        nentries += r.nentries;
    }
    // Resize without clearing first: every element below the new lengths is overwritten by
    // the writers, so only a growing tail is written twice.
    psm.cells.resize(ncells, 0);
    psm.entry_start.resize(ncells + 1, 0);
    psm.entry_particle.resize(nentries, 0);
    psm.entry_b.resize(nentries, 0.0);
    psm.entry_us.resize(nentries, [0.0; 3]);
    psm.cell_b.resize(ncells, 0.0);
    psm.cell_v.resize(ncells, [0.0; 3]);
    psm.entry_start[ncells] = nentries as u32;
    CsrOut {
        cells: psm.cells.as_mut_ptr(),
        start: psm.entry_start.as_mut_ptr(),
        particle: psm.entry_particle.as_mut_ptr(),
        b: psm.entry_b.as_mut_ptr(),
        us: psm.entry_us.as_mut_ptr(),
        cell_b: psm.cell_b.as_mut_ptr(),
        cell_v: psm.cell_v.as_mut_ptr(),
    }
}
