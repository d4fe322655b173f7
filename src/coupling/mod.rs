//! The immersed moving boundary (IMB) of Noble & Torczynski (1998), as the paper's section 2
//! uses it (eqs. 2.9-2.13): solid fractions per lattice cell, the weight B of eq. 2.10, the
//! solid velocity u_s at each covered cell, and the hydrodynamic force and torque that the
//! solid collision exerts on each particle. (The solid collision itself lives in the fluid
//! kernel: a bounce-back form of the paper's eq. 2.11 that conserves the mass of the fluid a
//! solid encloses; see `lbm::kernel::psm_pair`.)
//!
//! The coupling sits between the fluid ([`crate::lbm`]) and the particles ([`crate::dem`]) and
//! talks to both only through slices and the [`PartialSolid`] contract of `lbm::psm`:
//!
//! 1. [`Coupling::build`] (before a fluid step) lists every cell any particle touches, with one
//!    entry per particle: its B and its u_s = v + omega x (x_cell - x_p) (lattice units).
//! 2. The fluid kernel applies eq. 2.9 to those cells only and writes, per entry, the momentum
//!    the entry's solid collision added to the fluid (`entry_momentum`).
//! 3. [`Coupling::forces`] (after the step) sums minus that momentum per particle into the
//!    hydrodynamic force (eq. 2.12) and torque (eq. 2.13), converted to SI. The caller holds
//!    them fixed during the DEM sub-steps of the fluid step ([`auto_substeps`]).
//!
//! # How `build` works, and why it is deterministic
//! Particles are binned by the lattice rows (a row is the line of cells of fixed y and z) that
//! their sphere, grown by a skin of 0.3 cells, reaches. A row's particle list is in increasing
//! particle index because the binning loops over particles in order. The bins are kept between
//! builds and made afresh only when some particle has moved more than the skin in y and z (or
//! the radii, the lattice or the particle count changed). Every listed particle is tested
//! against its current position in each row, so reused bins give exactly the result of fresh
//! ones: the bins are a list of candidates, never of results (`tests/coupling_build.rs`).
//!
//! Rows are then processed in parallel chunks, in two passes. The first pass computes every
//! row's pieces (one per particle chord, in particle order) and their solid fractions, and
//! counts the chunk's covered cells and entries. Prefix sums over the chunks, in chunk order,
//! place each chunk in the CSR. The second pass writes each chunk straight into the final
//! arrays: a per-cell counter along the row gives each covered cell its entry slots, and the
//! pieces, visited in particle order, fill them. Cells therefore come out strictly increasing
//! (x + nx (y + ny z), rows in increasing y + ny z) with each cell's entries by particle index.
//! That is the canonical CSR order of `PartialSolid` whatever the thread count or chunking, and
//! every value is a pure function of one cell and one particle. Nothing is sorted or copied, and
//! no scratch buffer is reallocated once the largest configuration has been seen. Costs:
//! docs/coupling-performance.md.
//!
//! # Solid fraction
//! * [`SolidFractionMethod::CellDecomposition`]: cells wholly inside (centre distance
//!   r <= R - sqrt(3)/2) get eps = 1, wholly outside (r >= R + sqrt(3)/2) are skipped, and only
//!   cells cut by the surface are sub-sampled on an n x n x n grid of points. The n^3 point
//!   count is evaluated exactly but in O(n^2) operations: for each (y, z) sub-sample line the
//!   chord of the sphere is known analytically, and the number of x sub-samples on it is a
//!   difference of two floors. In `build` the n^2 lines are shared by all cells of a row
//!   (they have the same y, z offset): each line's inside points are one interval of the row's
//!   fine x sub-samples, added to the cells with a difference array, O(1) per line and row
//!   instead of per line and cell (same counts as the per-cell function, checked in
//!   `tests/coupling_geometry.rs`).
//! * [`SolidFractionMethod::Analytic`]: the linear distance-based estimate of Strack & Cook
//!   (2007) / Jones & Williams (2017), eps = clamp(R_eff + 1/2 - r, 0, 1), with the radius
//!   corrected to R_eff = R - 1/(12 R) so that the estimate is unbiased on average: averaged
//!   over positions, sum_cells clamp(R + 1/2 - r) = 4/3 pi (R^3 + R/4), and
//!   R_eff^3 + R_eff/4 = R^3 + O(R^-3). One square root per cell, no sub-sampling.
//!
//! # Several particles in one cell
//! Each particle covering a cell gets its own entry with its own B and u_s (DESIGN §2). When
//! the B of a cell's entries sum to more than 1 (overlapping particles, or the cell decomposition
//! of two touching spheres both reaching a cell), they are scaled down proportionally so that
//! the sum is exactly 1; the split between the particles then follows their own solid fractions.
//!
//! # What it achieves (measured, `tests/coupling_*.rs`)
//! * Volume: sum_cells eps within 0.06% (cell decomposition, n = 8) and 0.4% (linear
//!   estimate) of 4/3 pi R^3 at R = 4-8 cells, for random centres; both unbiased on average.
//!   Per sphere the linear estimate is one to two orders of magnitude cheaper, so it is kept as
//!   [`SolidFractionMethod::Analytic`]; the paper's cell decomposition stays the default.
//! * Drag on a simple cubic array at chi = 0.5 (Sangani & Acrivos K = 2.842), d = 8 cells
//!   (f64, cell decomposition): eq. 2.10 gives K = 2.636 (BGK, tau = 0.8), 2.578 (TRT,
//!   tau = 0.8), 2.479 (BGK, tau = 1, -12.8%); B = eps gives 2.741 (BGK, tau = 1, -3.5%) and
//!   2.776 (TRT, tau = 1). At d = 16 and tau = 1 (f32): eq. 2.10 -3.4% (BGK) / -3.0% (TRT),
//!   B = eps +1.5% / +2.0%. So at tau near 1 use B = eps; the IMB sphere acts a little smaller
//!   than its nominal radius with eq. 2.10, more so at large tau; the error falls with
//!   resolution (docs/accuracy.md).
//! * Torque on a sphere of radius 5 cells spinning in a periodic box of 40: 0.958 of
//!   8 pi mu a^3 omega (BGK, tau = 0.8).
//! * Fluid plus particle momentum conserved to 1.7e-14 relative over 300 coupled steps (f64).
//! * The fluid outside a fixed sphere in a body-force-driven flow keeps its mass (f32:
//!   -4e-10 over the last 2,000 of 4,000 steps; with the paper's eq. 2.11 it fell by 2.8e-6 over
//!   them, into the B = 1 cells, quadratically in the flow speed): see the solid collision in
//!   `lbm::kernel` and `tests/coupling_mass.rs`.
//!
//! # Geometry
//! Positions are in SI with the domain's corner at the origin; cell (i, j, k) has its centre at
//! ((i + 1/2) dx, (j + 1/2) dx, (k + 1/2) dx) and linear index i + nx (j + ny k). On a periodic
//! axis a particle's bounding box wraps and every displacement uses the minimum image (a
//! particle's diameter must then be below the box length minus two cells; a larger one is
//! clipped to one period). On a non-periodic axis the part of a sphere beyond the wall at 0 or
//! L is ignored.

use crate::lbm::PartialSolid;
use crate::units::FluidUnits;
use nalgebra::Vector3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Half the diagonal of a unit cell, sqrt(3)/2: a cell whose centre is farther than this from
/// the sphere surface lies wholly on one side of it.
const HALF_DIAGONAL: f64 = 0.866_025_403_784_438_6;

/// Default sub-samples per axis for the cell decomposition (8^3 = 512 points per cut cell,
/// a volume resolution of 1/512 of a cell).
pub const DEFAULT_SUBSAMPLES: u32 = 8;

/// How the solid fraction eps of a cell is computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SolidFractionMethod {
    /// The paper's cell decomposition: only cells cut by the surface are sub-sampled with
    /// `subsamples`^3 points.
    CellDecomposition {
        /// Points per axis in a cut cell (at least 1).
        subsamples: u32,
    },
    /// Linear estimate from the signed distance of the cell centre to the surface.
    Analytic,
}

impl Default for SolidFractionMethod {
    fn default() -> Self {
        Self::CellDecomposition {
            subsamples: DEFAULT_SUBSAMPLES,
        }
    }
}

/// How the weight B of a covered cell follows from its solid fraction.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BWeight {
    /// Paper eq. 2.10: B = eps (tau - 1/2) / ((1 - eps) + (tau - 1/2)).
    #[default]
    NobleTorczynski,
    /// B = eps (the simpler weight of Holdych et al. 2003).
    Epsilon,
}

/// Parameters of the coupling.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CouplingParams {
    /// Solid-fraction estimate.
    pub method: SolidFractionMethod,
    /// Weighting function B(eps).
    pub b_weight: BWeight,
    /// BGK relaxation time of the fluid (lattice), which eq. 2.10 depends on.
    pub tau: f64,
}

impl CouplingParams {
    /// The paper's choice: cell decomposition with [`DEFAULT_SUBSAMPLES`] and eq. 2.10.
    pub fn paper(tau: f64) -> Self {
        Self {
            method: SolidFractionMethod::default(),
            b_weight: BWeight::NobleTorczynski,
            tau,
        }
    }
}

/// Weight B of a cell with solid fraction `eps` (clamped to [0, 1]), eq. 2.10 or B = eps.
#[inline]
pub fn b_weight(eps: f64, tau: f64, weight: BWeight) -> f64 {
    let eps = eps.clamp(0.0, 1.0);
    match weight {
        // eps = 1 gives t / t = 1 exactly; skipping the division changes no bit.
        BWeight::NobleTorczynski if eps == 1.0 => 1.0,
        BWeight::NobleTorczynski => {
            let t = tau - 0.5;
            eps * t / ((1.0 - eps) + t)
        }
        BWeight::Epsilon => eps,
    }
}

/// Solid fraction of the unit cell centred at `d` (cell centre minus sphere centre, lattice
/// units) in a sphere of radius `r_lattice`. `r2` is `d.norm_squared()`, passed in because the
/// caller has it.
#[inline]
pub fn cell_solid_fraction(d: [f64; 3], r_lattice: f64, method: SolidFractionMethod) -> f64 {
    let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    match method {
        SolidFractionMethod::CellDecomposition { subsamples } => {
            let inner = r_lattice - HALF_DIAGONAL;
            if inner > 0.0 && r2 <= inner * inner {
                return 1.0;
            }
            let outer = r_lattice + HALF_DIAGONAL;
            if r2 >= outer * outer {
                return 0.0;
            }
            subsampled_fraction(d, r_lattice, subsamples.max(1))
        }
        SolidFractionMethod::Analytic => {
            // Strack & Cook (2007) linear estimate with the bias-free radius (module docs).
            let r_eff = r_lattice - 1.0 / (12.0 * r_lattice);
            let inner = r_eff - 0.5;
            if inner > 0.0 && r2 <= inner * inner {
                return 1.0;
            }
            (r_eff + 0.5 - r2.sqrt()).clamp(0.0, 1.0)
        }
    }
}

/// Fraction of the n^3 sub-sample points of the cell centred at `d` that lie in the sphere
/// (|p| <= R). Points sit at d + ((a + 1/2)/n - 1/2) per axis. The x count on each (y, z) line
/// is computed from the chord half-length h: points with -h <= x_a <= h. On each z plane of
/// sub-samples the lines that are wholly inside or wholly outside form intervals in y, found
/// with one square root each; only the lines at their edges (with one line of margin, so
/// round-off cannot misclassify a line) are counted one by one.
fn subsampled_fraction(d: [f64; 3], r: f64, n: u32) -> f64 {
    let nf = n as f64;
    let inv_n = 1.0 / nf;
    let ni = n as i64;
    let r2 = r * r;
    // The first and last x sub-sample of a line, and the squares that decide a whole line.
    let x_first = d[0] - 0.5 + 0.5 * inv_n;
    let x_last = d[0] + 0.5 - 0.5 * inv_n;
    let far2 = x_first.abs().max(x_last.abs()).powi(2);
    let near2 = if x_first <= 0.0 && x_last >= 0.0 {
        0.0
    } else {
        x_first.abs().min(x_last.abs()).powi(2)
    };
    // Sub-sample indices a with |py_a| <= s, py_a = d1 - 1/2 + (a + 1/2)/n, clamped to 0..n.
    let y_range = |s: f64| -> (i64, i64) {
        let lo = ceil_i64((-s - d[1] + 0.5) * nf - 0.5).max(0);
        let hi = floor_i64((s - d[1] + 0.5) * nf - 0.5).min(ni - 1);
        (lo, hi)
    };
    let line = |a: i64, rz: f64| -> i64 {
        let py = d[1] - 0.5 + (a as f64 + 0.5) * inv_n;
        let h2 = rz - py * py;
        if h2 < near2 {
            return 0; // no point of the line inside
        }
        if h2 >= far2 {
            return ni; // every point inside
        }
        let h = h2.sqrt();
        // x_k = d0 - 1/2 + (k + 1/2)/n; -h <= x_k <= h  <=>  lo <= k <= hi.
        let lo = ceil_i64((-h - d[0] + 0.5) * nf - 0.5).max(0);
        let hi = floor_i64((h - d[0] + 0.5) * nf - 0.5).min(ni - 1);
        (hi - lo + 1).max(0)
    };
    let mut count: i64 = 0;
    for b in 0..n {
        let pz = d[2] - 0.5 + (b as f64 + 0.5) * inv_n;
        let rz = r2 - pz * pz;
        if rz < near2 {
            continue;
        }
        // Lines that may hold a point: |py| <= sqrt(rz - near2), widened by one line.
        let (a0, a1) = y_range((rz - near2).sqrt());
        let (a0, a1) = ((a0 - 1).max(0), (a1 + 1).min(ni - 1));
        // Lines wholly inside: |py| <= sqrt(rz - far2), narrowed by one line.
        let (f0, f1) = if rz > far2 {
            let (f0, f1) = y_range((rz - far2).sqrt());
            (f0 + 1, f1 - 1)
        } else {
            (a1 + 1, a1) // empty
        };
        if f0 <= f1 {
            count += ni * (f1 - f0 + 1);
            for a in a0..f0.min(a1 + 1) {
                count += line(a, rz);
            }
            for a in (f1 + 1).max(a0)..=a1 {
                count += line(a, rz);
            }
        } else {
            for a in a0..=a1 {
                count += line(a, rz);
            }
        }
    }
    count as f64 / (nf * nf * nf)
}

/// floor(v) for |v| well inside the i64 range, without the libm call that `f64::floor` is on
/// baseline x86-64 (truncation, then one correction).
#[inline]
fn floor_i64(v: f64) -> i64 {
    let t = v as i64;
    t - ((t as f64) > v) as i64
}

/// ceil(v), as [`floor_i64`].
#[inline]
fn ceil_i64(v: f64) -> i64 {
    let t = v as i64;
    t + ((t as f64) < v) as i64
}

/// DEM sub-steps per fluid step for `auto`: the smallest count whose DEM step
/// fluid_dt / count does not exceed `dem_dt_limit_s` (at least 1). Non-finite or non-positive
/// inputs give 1; the job validation is where such values are rejected.
pub fn auto_substeps(fluid_dt_s: f64, dem_dt_limit_s: f64) -> usize {
    if !(fluid_dt_s.is_finite() && dem_dt_limit_s.is_finite())
        || fluid_dt_s <= 0.0
        || dem_dt_limit_s <= 0.0
    {
        return 1;
    }
    let n = (fluid_dt_s / dem_dt_limit_s).ceil();
    // Guard the division's round-off: n - 1 may already satisfy the limit.
    let mut n = n.max(1.0) as usize;
    while n > 1 && fluid_dt_s / ((n - 1) as f64) <= dem_dt_limit_s {
        n -= 1;
    }
    while fluid_dt_s / (n as f64) > dem_dt_limit_s {
        n += 1;
    }
    n
}

/// A particle in lattice coordinates, as the row processing needs it.
#[derive(Clone, Copy, Debug, Default)]
struct LatticeParticle {
    centre: [f64; 3],
    radius: f64,
    /// The linear estimate's bias-free radius R - 1/(12 R) (module docs), computed once.
    r_eff: f64,
    vel: [f64; 3],
    omega: [f64; 3],
}

/// One particle's chord in one row: cells `x0..x0+len` (already wrapped into the box), and the
/// x of the particle's centre image that this piece uses.
#[derive(Clone, Copy, Debug)]
struct Piece {
    x0: u32,
    len: u32,
    particle: u32,
    xc: f64,
    dy: f64,
    dz: f64,
    /// Where the piece's `len` solid fractions start in `RowChunk::eps`.
    eps_off: u32,
}

/// One chunk of rows of the build: its scratch (kept between steps, so no allocation once the
/// largest configuration has been seen) and where its output goes in the CSR.
#[derive(Clone, Debug, Default)]
struct RowChunk {
    /// The pieces of every row of the chunk, row after row, in particle order within a row.
    pieces: Vec<Piece>,
    /// Per row of the chunk: the end of its pieces in `pieces`.
    row_end: Vec<u32>,
    /// Per row of the chunk: the end of its covered cells in `covered`.
    row_cover_end: Vec<u32>,
    /// The chunk's covered cells, row after row, x increasing: (x, entry count).
    covered: Vec<[u32; 2]>,
    /// Solid fraction of every cell of every piece (from `Piece::eps_off`).
    eps: Vec<f64>,
    /// Covered cells and entries of the chunk (counted in the first pass).
    ncells: usize,
    nentries: usize,
    /// The chunk's first cell and first entry in the CSR (prefix sums over the chunks).
    cell_base: usize,
    entry_base: usize,
    /// Per cell of a row (length nx): entries counted, then the next entry slot; all zero
    /// between rows.
    slot: Vec<u32>,
    /// The cells of the row being written that hold several entries: (first entry, count).
    multi: Vec<(u32, u32)>,
    /// Piece scratch: the cut cells of one piece (indices into `eps`).
    cut: Vec<u32>,
    /// Piece scratch: sub-sample counts per cell of a piece, and their difference array.
    part: Vec<i64>,
    diff: Vec<i64>,
}

/// Raw pointers to the CSR arrays of the `PartialSolid` being filled. Each chunk of rows
/// writes only its own cells `cell_base..cell_base + ncells` and entries
/// `entry_base..entry_base + nentries`, disjoint by construction (prefix sums of the counts).
#[derive(Clone, Copy)]
struct CsrOut {
    cells: *mut u32,
    start: *mut u32,
    particle: *mut u32,
    b: *mut f64,
    us: *mut [f64; 3],
}
// SAFETY: the pointers are only written through at disjoint indices (above).
unsafe impl Send for CsrOut {}
unsafe impl Sync for CsrOut {}

/// The coupling's scratch: buffers reused every fluid step (no allocation in steady state).
#[derive(Clone, Debug, Default)]
pub struct Coupling {
    particles: Vec<LatticeParticle>,
    /// Row -> particles CSR (rows y + ny z), particle indices increasing within a row.
    row_start: Vec<u32>,
    row_particles: Vec<u32>,
    /// Centre (y, z) and radius of every particle when the rows were last binned.
    binned: Vec<[f64; 3]>,
    /// Lattice size and periodicity the bins were made for.
    binned_grid: Option<([usize; 3], [bool; 3])>,
    /// How many times the rows were binned (diagnostics: [`Coupling::rebins`]).
    rebins: u64,
    chunks: Vec<RowChunk>,
    /// Per entry-chunk partial force and torque (lattice), `FORCE_CHUNKS x particles`.
    partial: Vec<[f64; 6]>,
    /// Particle centres in lattice units (forces).
    centre: Vec<[f64; 3]>,
}

/// Rows per build chunk are chosen so that there are about this many chunks (load balance for
/// rayon; the result does not depend on it).
const BUILD_CHUNKS: usize = 256;
/// Maximum number of fixed entry chunks of the force reduction; the count depends only on the
/// number of entries, never on the thread count (determinism).
const FORCE_CHUNKS: usize = 32;
/// How far (cells, in y and z) a particle may move before the row bins are made afresh; the
/// bins list every particle within this distance of a row (see `Coupling::build`).
const BIN_SKIN: f64 = 0.3;
/// Entries per force chunk below which fewer chunks are used.
const FORCE_CHUNK_MIN: usize = 1 << 15;

/// Minimum-image displacement on an axis of length n. Displacements within one period of the
/// box (every one the coupling makes for particles inside it) take one compare and one add;
/// others fall back to rounding (`f64::round` is a library call on baseline x86-64, and this
/// is evaluated per entry in [`Coupling::forces`]).
#[inline]
fn min_image(d: f64, n: f64, periodic: bool) -> f64 {
    if !periodic {
        return d;
    }
    let half = 0.5 * n;
    if (-half..=half).contains(&d) {
        return d;
    }
    let r = if d > half { d - n } else { d + n };
    if (-half..=half).contains(&r) {
        r
    } else {
        d - n * (d / n).round()
    }
}

/// Distance from 0 to the interval [d - 1/2, d + 1/2].
#[inline]
fn interval_distance(d: f64) -> f64 {
    (d.abs() - 0.5).max(0.0)
}

impl Coupling {
    /// Empty scratch.
    pub fn new() -> Self {
        Self::default()
    }

    /// Fill `psm` with every cell any particle touches (eps > 0): eps by `params.method`,
    /// B by `params.b_weight` (a cell's B summed over its entries capped at 1, scaled down
    /// proportionally), and u_s = v + omega x (x_cell - x_p) in lattice units. Inputs in SI,
    /// converted with `units`; `grid_n` is the lattice size, `periodic` which axes wrap.
    /// `entry_momentum` is sized to the new entry count; its values are those of the fluid step
    /// that follows (until then, stale).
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
        let nrows = ny * nz;
        if np == 0 || nx == 0 || nrows == 0 {
            psm.clear();
            return;
        }

        // 1. Particles in lattice units (cell centres at i + 1/2, so x_lattice = x / dx).
        let inv_dx = 1.0 / units.dx_m;
        let vscale = units.dt_s / units.dx_m;
        self.particles.clear();
        self.particles.extend((0..np).map(|p| {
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

        // 2. Bin particles by the rows their sphere, grown by BIN_SKIN, reaches (counting sort,
        //    particle order kept). The bins are reused while no particle has moved more than
        //    BIN_SKIN in y, z since they were made: every row a particle reaches now is still
        //    listed, and the row pass tests each listed particle against its current position,
        //    so the result is that of binning afresh (only the work is saved).
        let grid_key = (grid_n, periodic);
        let stale = self.binned_grid != Some(grid_key)
            || self.binned.len() != np
            || self.binned.iter().zip(&self.particles).any(|(b, lp)| {
                let (dy, dz) = (lp.centre[1] - b[0], lp.centre[2] - b[1]);
                let moved2 = dy * dy + dz * dz;
                // A non-finite centre or radius always rebins.
                moved2.is_nan() || moved2 > BIN_SKIN * BIN_SKIN || lp.radius != b[2]
            });
        if stale {
            self.rebin([ny, nz], [periodic[1], periodic[2]]);
            self.binned_grid = Some(grid_key);
            self.rebins += 1;
        }

        // 3. Rows in parallel chunks, first pass: every row's pieces and solid fractions, and
        //    the chunk's counts of covered cells and entries.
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

        // 4. Each chunk's place in the CSR (prefix sums in chunk order), then the second pass
        //    writes every chunk's cells and entries straight into the final arrays.
        let (mut ncells, mut nentries) = (0usize, 0usize);
        for ch in chunks.iter_mut() {
            ch.cell_base = ncells;
            ch.entry_base = nentries;
            ncells += ch.ncells;
            nentries += ch.nentries;
        }
        // Resize without clearing first: every element below the new lengths is overwritten by
        // the second pass, so only a growing tail is written twice.
        psm.cells.resize(ncells, 0);
        psm.entry_start.resize(ncells + 1, 0);
        psm.entry_particle.resize(nentries, 0);
        psm.entry_b.resize(nentries, 0.0);
        psm.entry_us.resize(nentries, [0.0; 3]);
        // Only sized: the fluid step writes every entry's momentum before anyone reads it.
        psm.entry_momentum.resize(nentries, [0.0; 3]);
        psm.entry_start[ncells] = nentries as u32;
        let out = CsrOut {
            cells: psm.cells.as_mut_ptr(),
            start: psm.entry_start.as_mut_ptr(),
            particle: psm.entry_particle.as_mut_ptr(),
            b: psm.entry_b.as_mut_ptr(),
            us: psm.entry_us.as_mut_ptr(),
        };
        chunks.par_iter_mut().enumerate().for_each(|(c, ch)| {
            let r0 = c * rows_per_chunk;
            // SAFETY: `out` holds ncells cells and nentries entries, and this chunk writes only
            // its own ranges (`CsrOut`).
            unsafe { ch.write(r0, particles, &geo, out) };
        });
    }

    /// How many builds binned the particles by rows afresh (the others reused the bins).
    pub fn rebins(&self) -> u64 {
        self.rebins
    }

    /// Bin the particles by the rows (y + ny z) within BIN_SKIN of their sphere.
    #[inline(never)]
    fn rebin(&mut self, n: [usize; 2], periodic: [bool; 2]) {
        let nrows = n[0] * n[1];
        self.row_start.clear();
        self.row_start.resize(nrows + 1, 0);
        for pass in 0..2 {
            if pass == 1 {
                // Inclusive prefix: row_start[r] becomes the start of row r.
                for r in 0..nrows {
                    self.row_start[r + 1] += self.row_start[r];
                }
                self.row_particles.clear();
                self.row_particles.resize(self.row_start[nrows] as usize, 0);
            }
            for (p, lp) in self.particles.iter().enumerate() {
                for_each_row(lp, BIN_SKIN, n, periodic, |row| {
                    if pass == 0 {
                        self.row_start[row + 1] += 1;
                    } else {
                        let slot = &mut self.row_start[row];
                        self.row_particles[*slot as usize] = p as u32;
                        *slot += 1;
                    }
                });
            }
        }
        // After the fill, row_start[r] points at the end of row r; shift back.
        for r in (1..=nrows).rev() {
            self.row_start[r] = self.row_start[r - 1];
        }
        self.row_start[0] = 0;
        self.binned.clear();
        self.binned.extend(
            self.particles
                .iter()
                .map(|lp| [lp.centre[1], lp.centre[2], lp.radius]),
        );
    }

    /// After the fluid step: hydrodynamic force (N) and torque (N m) on every particle,
    /// F = -sum over its entries of `entry_momentum` (eq. 2.12, with the sign of the momentum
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
        let nentries = psm.entry_particle.len().min(psm.entry_momentum.len());
        if np == 0 || psm.cells.is_empty() || nentries == 0 {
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
        // Particle centres in lattice units, once (the same product as per entry before).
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
    let momentum = &psm.entry_momentum;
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
        for (&p, m) in particle[e0..e1].iter().zip(&momentum[e0..e1]) {
            let p = p as usize;
            if p >= np {
                continue;
            }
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

/// What every row needs besides the particles.
struct Geometry {
    n: [usize; 3],
    periodic: [bool; 3],
    params: CouplingParams,
}

/// Call `f(row)` for every row (y + ny z) whose cell squares the sphere, grown by `skin`
/// (plus a hair for round-off), reaches.
fn for_each_row(
    lp: &LatticeParticle,
    skin: f64,
    n: [usize; 2],
    periodic: [bool; 2],
    mut f: impl FnMut(usize),
) {
    if !lp.radius.is_finite() || lp.radius <= 0.0 || !lp.centre.iter().all(|c| c.is_finite()) {
        return;
    }
    let r = lp.radius * (1.0 + 1e-12) + skin + 1e-12;
    let range = |c: f64, n: usize, per: bool| -> (i64, i64) {
        // Cells [j, j+1] that intersect (c - r, c + r).
        let mut lo = floor_i64(c - r);
        let mut hi = ceil_i64(c + r) - 1;
        if per {
            if hi - lo + 1 > n as i64 {
                hi = lo + n as i64 - 1;
            }
        } else {
            lo = lo.max(0);
            hi = hi.min(n as i64 - 1);
        }
        (lo, hi)
    };
    let (y0, y1) = range(lp.centre[1], n[0], periodic[0]);
    let (z0, z1) = range(lp.centre[2], n[1], periodic[1]);
    let r2 = r * r;
    for z in z0..=z1 {
        let dz = interval_distance(z as f64 + 0.5 - lp.centre[2]);
        let rz = r2 - dz * dz;
        if rz <= 0.0 {
            continue;
        }
        let zw = z.rem_euclid(n[1] as i64) as usize;
        for y in y0..=y1 {
            let dy = interval_distance(y as f64 + 0.5 - lp.centre[1]);
            if dy * dy >= rz {
                continue;
            }
            let yw = y.rem_euclid(n[0] as i64) as usize;
            f(yw + n[0] * zw);
        }
    }
}

impl RowChunk {
    /// First pass over rows `rows`: the pieces of each row (particle order), their solid
    /// fractions, and the counts of covered cells and entries of the chunk.
    #[inline(never)]
    fn measure(
        &mut self,
        rows: std::ops::Range<usize>,
        row_start: &[u32],
        row_particles: &[u32],
        particles: &[LatticeParticle],
        geo: &Geometry,
    ) {
        let nx = geo.n[0];
        self.pieces.clear();
        self.row_end.clear();
        self.row_cover_end.clear();
        self.covered.clear();
        self.eps.clear();
        self.ncells = 0;
        self.nentries = 0;
        if self.slot.len() != nx {
            self.slot.clear();
            self.slot.resize(nx, 0);
        }
        for row in rows {
            let list = &row_particles[row_start[row] as usize..row_start[row + 1] as usize];
            let p0 = self.pieces.len();
            if !list.is_empty() {
                self.push_pieces(row, list, particles, geo);
            }
            let (mut lo, mut hi) = (u32::MAX, 0u32);
            for qi in p0..self.pieces.len() {
                let off = self.eps.len() as u32;
                let q = &mut self.pieces[qi];
                q.eps_off = off;
                lo = lo.min(q.x0);
                hi = hi.max(q.x0 + q.len);
                let q = *q;
                let lp = &particles[q.particle as usize];
                piece_fractions(
                    &q,
                    lp,
                    geo.params.method,
                    &mut self.eps,
                    &mut self.cut,
                    &mut self.part,
                    &mut self.diff,
                );
                let eps = &self.eps[off as usize..];
                let slot = &mut self.slot[q.x0 as usize..(q.x0 + q.len) as usize];
                for (s, &e) in slot.iter_mut().zip(eps) {
                    let hit = (e > 0.0) as u32;
                    *s += hit;
                    self.nentries += hit as usize;
                }
            }
            for x in lo..hi {
                let n = self.slot[x as usize];
                if n > 0 {
                    self.covered.push([x, n]);
                    self.slot[x as usize] = 0;
                }
            }
            self.row_end.push(self.pieces.len() as u32);
            self.row_cover_end.push(self.covered.len() as u32);
        }
        self.ncells = self.covered.len();
    }

    /// Second pass: write the chunk's cells (increasing) and entries (by particle index within
    /// a cell) into `out` at `cell_base` and `entry_base`, rows from `r0` on as measured. Every
    /// value is the same function of one cell and one particle as before; a cell whose B sum
    /// exceeds 1 is scaled down proportionally (summed in entry order).
    ///
    /// # Safety
    /// `out` must be valid for the chunk's ranges, which no other writer touches.
    #[inline(never)]
    unsafe fn write(
        &mut self,
        r0: usize,
        particles: &[LatticeParticle],
        geo: &Geometry,
        out: CsrOut,
    ) {
        let nx = geo.n[0];
        // The chunk's own parts of the CSR, as slices (no other writer, no aliasing).
        let (cells, start, particle, bw, us) = unsafe {
            (
                std::slice::from_raw_parts_mut(out.cells.add(self.cell_base), self.ncells),
                std::slice::from_raw_parts_mut(out.start.add(self.cell_base), self.ncells),
                std::slice::from_raw_parts_mut(out.particle.add(self.entry_base), self.nentries),
                std::slice::from_raw_parts_mut(out.b.add(self.entry_base), self.nentries),
                std::slice::from_raw_parts_mut(out.us.add(self.entry_base), self.nentries),
            )
        };
        let (tau, weight) = (geo.params.tau, geo.params.b_weight);
        let entry_base = self.entry_base as u32;
        // Next cell and entry of the chunk (local indices).
        let mut c = 0usize;
        let mut e = 0u32;
        let (mut p0, mut k0) = (0usize, 0usize);
        let slot = &mut self.slot;
        for (ri, (&end, &kend)) in self.row_end.iter().zip(&self.row_cover_end).enumerate() {
            let pieces = &self.pieces[p0..end as usize];
            let cover = &self.covered[k0..kend as usize];
            p0 = end as usize;
            k0 = kend as usize;
            if cover.is_empty() {
                continue;
            }
            // The row's covered cells (increasing, counted by the first pass); each cell's
            // counter becomes its next entry slot.
            let base = ((r0 + ri) * nx) as u32;
            self.multi.clear();
            for &[x, n] in cover {
                cells[c] = base + x;
                start[c] = entry_base + e;
                if n > 1 {
                    self.multi.push((e, n));
                }
                slot[x as usize] = e;
                e += n;
                c += 1;
            }
            // Entries: pieces in particle order, so each cell's entries come out by particle.
            for q in pieces {
                let lp = &particles[q.particle as usize];
                let (v0, w) = (lp.vel, lp.omega);
                let (xc, dy, dz) = (q.xc, q.dy, q.dz);
                let eps = &self.eps[q.eps_off as usize..(q.eps_off + q.len) as usize];
                let s = &mut slot[q.x0 as usize..(q.x0 + q.len) as usize];
                for (i, (&v, s)) in eps.iter().zip(s.iter_mut()).enumerate() {
                    if v <= 0.0 {
                        continue;
                    }
                    let k = *s as usize;
                    *s += 1;
                    let d = [(q.x0 + i as u32) as f64 + 0.5 - xc, dy, dz];
                    particle[k] = q.particle;
                    bw[k] = b_weight(v, tau, weight);
                    us[k] = [
                        v0[0] + w[1] * d[2] - w[2] * d[1],
                        v0[1] + w[2] * d[0] - w[0] * d[2],
                        v0[2] + w[0] * d[1] - w[1] * d[0],
                    ];
                }
            }
            // Cells shared by several particles: cap the B sum at 1 (module docs).
            for &(first, n) in &self.multi {
                let b = &mut bw[first as usize..(first + n) as usize];
                let mut bsum = 0.0;
                for &v in b.iter() {
                    bsum += v;
                }
                if bsum > 1.0 {
                    let s = 1.0 / bsum;
                    for v in b.iter_mut() {
                        *v *= s;
                    }
                }
            }
            for &[x, _] in cover {
                slot[x as usize] = 0;
            }
        }
        debug_assert!(c == self.ncells && e as usize == self.nentries);
    }

    /// The pieces of one row: every listed particle's chord, split at the box edges on a
    /// periodic x axis, in particle order.
    #[inline(never)]
    fn push_pieces(
        &mut self,
        row: usize,
        list: &[u32],
        particles: &[LatticeParticle],
        geo: &Geometry,
    ) {
        let [nx, ny, nz] = geo.n;
        let j = row % ny;
        let k = row / ny;
        for &p in list {
            let lp = &particles[p as usize];
            let dy = min_image(j as f64 + 0.5 - lp.centre[1], ny as f64, geo.periodic[1]);
            let dz = min_image(k as f64 + 0.5 - lp.centre[2], nz as f64, geo.periodic[2]);
            let dyz = interval_distance(dy).powi(2) + interval_distance(dz).powi(2);
            let r2 = lp.radius * lp.radius;
            if dyz >= r2 {
                continue;
            }
            let hw = (r2 - dyz).sqrt();
            let xc = lp.centre[0];
            let mut lo = floor_i64(xc - hw);
            let mut hi = ceil_i64(xc + hw) - 1;
            let n = nx as i64;
            if geo.periodic[0] && hi - lo + 1 > n {
                hi = lo + n - 1;
            }
            if let SolidFractionMethod::Analytic = geo.params.method {
                // Only cells with centre distance below R_eff + 1/2 get eps > 0 (the linear
                // estimate); a relative margin of 1e-9, far above round-off, keeps every cell
                // whose computed eps could be positive, so only cells of eps 0 are dropped.
                let top = lp.r_eff + 0.5;
                let t2 = top * top * (1.0 + 1e-9) + 1e-9 - (dy * dy + dz * dz);
                if t2.is_nan() || t2 <= 0.0 {
                    continue;
                }
                let h = t2.sqrt();
                lo = lo.max(floor_i64(xc - 0.5 - h));
                hi = hi.min(ceil_i64(xc - 0.5 + h));
                if hi < lo {
                    continue;
                }
            }
            if geo.periodic[0] {
                // Split at the box edges into wrapped pieces; each keeps its centre image.
                let mut a = lo;
                while a <= hi {
                    let shift = a.div_euclid(n);
                    let end = hi.min((shift + 1) * n - 1);
                    self.pieces.push(Piece {
                        x0: (a - shift * n) as u32,
                        len: (end - a + 1) as u32,
                        particle: p,
                        xc: xc - (shift * n) as f64,
                        dy,
                        dz,
                        eps_off: 0,
                    });
                    a = end + 1;
                }
            } else {
                lo = lo.max(0);
                hi = hi.min(n - 1);
                if hi >= lo {
                    self.pieces.push(Piece {
                        x0: lo as u32,
                        len: (hi - lo + 1) as u32,
                        particle: p,
                        xc,
                        dy,
                        dz,
                        eps_off: 0,
                    });
                }
            }
        }
    }
}

/// The solid fractions of the cells of one row-piece (`q.len` values pushed to `eps`), the
/// same values as [`cell_solid_fraction`] (up to round-off at a sub-sample on the surface).
/// For the cell decomposition the work of the sub-sampling is shared along the row: every
/// cell of the piece has the same (y, z) offset, so the n^2 sub-sample lines (their chord
/// half-lengths h, one square root each) are the same for all of them, and each line's inside
/// points are one interval of the piece's fine row of x sub-samples. Cells wholly inside or outside are decided by
/// the distance test, as in [`cell_solid_fraction`].
#[inline(never)]
fn piece_fractions(
    q: &Piece,
    lp: &LatticeParticle,
    method: SolidFractionMethod,
    eps: &mut Vec<f64>,
    cut: &mut Vec<u32>,
    part: &mut Vec<i64>,
    diff: &mut Vec<i64>,
) {
    let (r, r_eff) = (lp.radius, lp.r_eff);
    let n = match method {
        SolidFractionMethod::CellDecomposition { subsamples } => subsamples.max(1),
        SolidFractionMethod::Analytic => {
            // `cell_solid_fraction`'s linear estimate with the piece's constants hoisted: the
            // same operations in the same order, so bitwise the same values.
            let inner = r_eff - 0.5;
            // r2 >= 0 (or NaN) never passes a negative bound: "inner > 0 && r2 <= inner^2".
            let inner2 = if inner > 0.0 { inner * inner } else { -1.0 };
            let top = r_eff + 0.5;
            let (dy2, dz2) = (q.dy * q.dy, q.dz * q.dz);
            eps.extend((q.x0..q.x0 + q.len).map(|x| {
                let d0 = x as f64 + 0.5 - q.xc;
                let r2 = d0 * d0 + dy2 + dz2;
                if r2 <= inner2 {
                    1.0
                } else {
                    (top - r2.sqrt()).clamp(0.0, 1.0)
                }
            }));
            return;
        }
    };
    let inner = r - HALF_DIAGONAL;
    let outer = r + HALF_DIAGONAL;
    let dyz2 = q.dy * q.dy + q.dz * q.dz;
    cut.clear();
    let first = eps.len();
    for x in q.x0..q.x0 + q.len {
        let d0 = x as f64 + 0.5 - q.xc;
        let r2 = d0 * d0 + dyz2;
        if inner > 0.0 && r2 <= inner * inner {
            eps.push(1.0);
        } else if r2 >= outer * outer {
            eps.push(0.0);
        } else {
            cut.push(eps.len() as u32);
            eps.push(0.0);
        }
    }
    if cut.is_empty() {
        return;
    }
    // As `subsampled_fraction`: points at d + ((a + 1/2)/n - 1/2) per axis. Along the piece
    // the x sub-samples form one fine row, point m = c n + k at c + (k + 1/2)/n (c the cell
    // within the piece); on the line of sub-samples (a, b) with chord half-length h the points
    // inside are the fine interval m in [ceil((t - h) n - 1/2), floor((t + h) n - 1/2)], t the
    // centre's x from the piece start. Each line adds its interval to the end cells and, via a
    // difference array, n to every cell in between: O(1) per line.
    let len = q.len as usize;
    let nf = n as f64;
    let inv_n = 1.0 / nf;
    let ni = n as i64;
    let fine_last = len as i64 * ni - 1;
    let pow2_shift = n.is_power_of_two().then(|| n.trailing_zeros());
    let t = q.xc - q.x0 as f64;
    let r2 = r * r;
    part.clear();
    part.resize(len + 1, 0);
    diff.clear();
    diff.resize(len + 1, 0);
    for b in 0..n {
        let pz = q.dz - 0.5 + (b as f64 + 0.5) * inv_n;
        let rz = r2 - pz * pz;
        if rz < 0.0 {
            continue;
        }
        for a in 0..n {
            let py = q.dy - 0.5 + (a as f64 + 0.5) * inv_n;
            let h2 = rz - py * py;
            if h2 < 0.0 {
                continue;
            }
            let h = h2.sqrt();
            let lo = ceil_i64((t - h) * nf - 0.5).max(0);
            let hi = floor_i64((t + h) * nf - 0.5).min(fine_last);
            if lo > hi {
                continue;
            }
            // The cells of the end points (a shift for the usual power-of-two n: the integer
            // division dominated this loop).
            let (cl, ch) = match pow2_shift {
                Some(sh) => ((lo >> sh) as usize, (hi >> sh) as usize),
                None => ((lo / ni) as usize, (hi / ni) as usize),
            };
            if cl == ch {
                part[cl] += hi - lo + 1;
            } else {
                part[cl] += (cl as i64 + 1) * ni - lo;
                part[ch] += hi - ch as i64 * ni + 1;
                diff[cl + 1] += ni;
                diff[ch] -= ni;
            }
        }
    }
    let mut run = 0i64;
    for c in 0..len {
        run += diff[c];
        part[c] += run;
    }
    let total = nf * nf * nf;
    for &k in cut.iter() {
        let c = k as usize - first;
        eps[k as usize] = part[c] as f64 / total;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The n^3 points counted one by one.
    fn brute_force(d: [f64; 3], r: f64, n: u32) -> f64 {
        let inv = 1.0 / n as f64;
        let mut c = 0;
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let p = [i, j, k].map(|m| (m as f64 + 0.5) * inv - 0.5);
                    let q = [d[0] + p[0], d[1] + p[1], d[2] + p[2]];
                    if q[0] * q[0] + q[1] * q[1] + q[2] * q[2] <= r * r {
                        c += 1;
                    }
                }
            }
        }
        c as f64 / (n as f64).powi(3)
    }

    #[test]
    fn subsampling_matches_point_counting() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..20_000 {
            let r = 0.3 + 9.0 * rng.random::<f64>();
            let n = 1 + (rng.random::<u32>() % 12);
            // Centres near the surface (where the cell is cut), in every octant.
            let dir = [0; 3].map(|_| rng.random::<f64>() * 2.0 - 1.0);
            let norm = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2])
                .sqrt()
                .max(1e-9);
            let dist = r + (rng.random::<f64>() * 2.0 - 1.0) * HALF_DIAGONAL;
            let d = dir.map(|x| x / norm * dist);
            assert_eq!(
                subsampled_fraction(d, r, n),
                brute_force(d, r, n),
                "d {d:?} r {r} n {n}"
            );
        }
    }
}
