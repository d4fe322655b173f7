//! The immersed moving boundary (IMB) of Noble & Torczynski (1998), as the paper's section 2
//! uses it (eqs. 2.9-2.13): solid fractions per lattice cell, the weight B of eq. 2.10, the
//! solid velocity u_s at each covered cell, and the hydrodynamic force and torque that the
//! solid collision exerts on each particle. (The solid collision itself lives in the fluid
//! kernel: a bounce-back form of the paper's eq. 2.11 that conserves the mass of the fluid a
//! solid encloses; see `lbm::kernel::psm_pair` and docs/design.md, "Coupling".)
//!
//! The coupling sits between the fluid ([`crate::lbm`]) and the particles ([`crate::dem`]) and
//! talks to both only through slices and the [`PartialSolid`](crate::lbm::PartialSolid) contract of
//! `lbm::psm`:
//!
//! 1. [`Coupling::build`] (before a fluid step) lists every cell any particle touches, with one
//!    entry per particle: its B and its u_s = v + omega x (x_cell - x_p) (lattice units), and
//!    per cell the sums B_n = sum B_e and V = sum B_e u_e that the fluid kernel takes.
//! 2. The fluid kernel applies eq. 2.9 to those cells only and writes, per cell, the moments
//!    from which each entry's momentum follows (`cell_moments`).
//! 3. [`Coupling::forces`] (after the step) forms the momentum each entry's solid collision
//!    added to the fluid and sums minus that per particle into the
//!    hydrodynamic force (eq. 2.12) and torque (eq. 2.13), converted to SI. The caller holds
//!    them fixed during the DEM sub-steps of the fluid step ([`auto_substeps`]).
//!
//! The parts, one file each:
//! * `solid_fraction`: eps of a cell, by cell decomposition or the linear estimate;
//! * `weight`: B of eq. 2.10 (or B = eps) of a cell's total solid fraction, and its shares;
//! * `bins`: the particles binned by the lattice rows they reach, reused while they move little;
//! * `build` and `rows`: the covered-cell CSR (cells, entries, B, u_s), built row by row in
//!   parallel chunks, in an order that does not depend on the thread count (the direct build);
//! * `layout`: for the linear estimate, a superset of the covered cells kept while the grains
//!   move less than its skin, from which a step's CSR is one sweep, bitwise the direct build's;
//! * `forces`: eqs. 2.12-2.13, reduced in fixed chunks for the same reason;
//! * `grid`: floor, ceil and minimum image without library calls.
//!
//! Reference values and the tests that check them: docs/validation.md, "Coupling"; accuracy
//! against cost: docs/accuracy.md; speed: docs/coupling-performance.md.
//!
//! # Geometry
//! Positions are in SI with the domain's corner at the origin; cell (i, j, k) has its centre at
//! ((i + 1/2) dx, (j + 1/2) dx, (k + 1/2) dx) and linear index i + nx (j + ny k). On a periodic
//! axis a particle's bounding box wraps and every displacement uses the minimum image (a
//! particle's diameter must then be below the box length minus two cells; a larger one is
//! clipped to one period). On a non-periodic axis the part of a sphere beyond the wall at 0 or
//! L is ignored.

mod bins;
mod build;
mod forces;
mod grid;
mod layout;
mod rows;
mod solid_fraction;
mod weight;

pub use solid_fraction::cell_solid_fraction;
pub use weight::b_weight;

use serde::{Deserialize, Serialize};

use build::LatticeParticle;
use layout::CoverLayout;
use rows::RowChunk;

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
    /// The kept superset of covered cells (`layout`).
    layout: CoverLayout,
    /// Build every step directly from the rows, never from a kept layout.
    direct_only: bool,
}

impl Coupling {
    /// Empty scratch.
    pub fn new() -> Self {
        Self::default()
    }

    /// Empty scratch whose builds never keep a layout of covered cells: every build runs the
    /// rows' two passes (the reference the kept layout is checked against, and the bench's
    /// before).
    pub fn direct() -> Self {
        Self {
            direct_only: true,
            ..Self::default()
        }
    }

    /// How many builds binned the particles by rows afresh (the others reused the bins).
    pub fn rebins(&self) -> u64 {
        self.rebins
    }
}
