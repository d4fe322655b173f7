//! The fluid: a D3Q19 lattice Boltzmann solver (BGK, the paper's eq. 2.1, or TRT) with Guo
//! forcing, halfway bounce-back walls (optionally moving), periodic faces, fixed solid cells and
//! the partially saturated cells of the immersed moving boundary (paper eqs. 2.9-2.12).
//!
//! Why it looks the way it does: the fluid is most of the cost of a coupled run, so the kernel
//! is built to run at memory bandwidth. Distributions live in one structure-of-arrays lattice
//! (direction-major), stored in f32, f64 or 16 bits (binary16 of the value times 2^15,
//! computed in f32), shifted by their rest weights (`g_i = f_i - w_i`,
//! so round-off scales with the deviation from rest, not with 1). Streaming is in place with the
//! AA pattern (Bailey et al. 2009; Wittmann et al. 2013): even steps collide locally and write
//! each population to its opposite slot, odd steps gather from the neighbours, collide, and
//! scatter back to the neighbours, so each step is one fused pass over one lattice and the step
//! parity (part of the checkpointed state) says how to read it. Conventions shared with the
//! other layers: cell index `x + nx*(y + ny*z)`, cell centres at `i + 1/2` (lattice units),
//! walls exactly on the domain faces, rho_0 = 1, excess pressure c_s^2 (rho - 1), no gravity.
//!
//! [`Fluid`] holds state only; the physical parameters come in a [`FluidParams`] on every
//! step, so a checkpoint needs only [`Fluid::raw`], [`Fluid::steps_done`] and the obstacles.
//!
//! Choices made here (the contract is silent on them):
//! - Every precision stores g_i = f_i - w_i (not only f32), so the code is one generic kernel;
//!   arithmetic runs in the storage precision (f32 for 16 bits, whose kernel works in storage
//!   units and scales the weights instead of every population), the partially saturated cells included (they
//!   go through the same vectorised chunk loop as the bulk, each entry's weight and solid
//!   velocity reduced to B_tot and V = sum B u per cell by the coupling's build; with f32
//!   storage this is f32 arithmetic). The kernel writes each covered cell's j and rho; the
//!   per-entry momentum transfer is the closed form B_e (rho u_e - j), evaluated in f64 from
//!   them where it is used (`PartialSolid::entry_momentum`).
//! - The solid collision of a partially saturated cell is not literally the paper's eq. 2.11
//!   (f_{-i} - f_{-i}^eq(rho, u) + f_i^eq(rho, u_s) - f_i) but its odd part: the bounce-back
//!   f_{-i} - f_i plus 3 w_i c_i . (j + rho u_s), which has the same mass and momentum
//!   (the cell's momentum relaxes to rho u_s when B = 1) and leaves the even part alone. The
//!   even part of eq. 2.11 moved mass between directions and so, in a fixed sphere in a driven
//!   flow, into the wholly covered cells without bound (kernel::psm_pair, tests/suite/coupling_mass.rs).
//! - BGK is run as TRT with omega- = omega+. Guo forcing is split into its even and odd parts,
//!   relaxed with omega+ and omega- respectively (Seta 2013), which gives the Poiseuille slip
//!   F (16 Lambda - 3) / (24 nu) of docs/validation.md ("Poiseuille flow between halfway bounce-back walls") exactly.
//! - Moving walls use rho_w = 1 in the bounce-back term 6 w_i c_i . u_w (exact mass
//!   conservation for tangential motion); a link crossing two walls (an edge) adds both faces'
//!   terms. Only the tangential part of a face velocity is used.
//! - In a partially saturated cell the whole plain-fluid update, forcing included, is scaled by
//!   1 - B_tot (paper eq. 2.9 with the Guo term inside Omega^fluid); the cells must be fluid
//!   cells (not obstacles).
//! - The kernel is compiled three times (baseline, AVX2, AVX-512F) and picked at run time; no
//!   FMA contraction, so every level gives bitwise the same result.
//!
//! ```
//! use lbdem::lbm::{Fluid, FluidParams, Grid, PartialSolid, Precision};
//! let grid = Grid { n: [8, 6, 4], periodic: [true, false, true] };
//! let mut fluid = Fluid::new(grid, Precision::F32).unwrap();
//! let params = FluidParams { body_force: [1e-6, 0.0, 0.0], ..FluidParams::bgk(0.8) };
//! let mut psm = PartialSolid::new();
//! for _ in 0..10 {
//!     fluid.step(&params, &mut psm);
//! }
//! let (rho, u) = fluid.density_velocity(grid.index(3, 2, 1), &params);
//! assert!(u[0] > 0.0 && (rho - 1.0).abs() < 1e-6);
//! ```

mod fluid;
mod kernel;
pub mod lattice;
pub mod psm;

pub use fluid::Fluid;
pub use psm::PartialSolid;

use serde::{Deserialize, Serialize};

/// The lattice: cell counts per axis and which axes wrap around. Non-periodic faces are walls.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Grid {
    /// Cells along x, y, z.
    pub n: [usize; 3],
    /// True where the axis is periodic; false puts a halfway bounce-back wall on both faces.
    pub periodic: [bool; 3],
}

impl Grid {
    /// Total number of cells.
    pub fn cells(&self) -> usize {
        self.n[0] * self.n[1] * self.n[2]
    }

    /// Linear cell index `x + nx*(y + ny*z)`.
    #[inline]
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        x + self.n[0] * (y + self.n[1] * z)
    }

    /// Cell coordinates of a linear index.
    #[inline]
    pub fn coords(&self, cell: usize) -> [usize; 3] {
        let x = cell % self.n[0];
        let r = cell / self.n[0];
        [x, r % self.n[1], r / self.n[1]]
    }
}

/// Storage precision of the distributions. Arithmetic runs in the same precision, f32 for
/// 16-bit storage.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// 4 bytes per population (default).
    #[default]
    F32,
    /// 8 bytes per population.
    F64,
    /// 2 bytes per population: IEEE binary16 of the shifted population times 2^15, computed
    /// in f32 (`simd::F16_SCALE`). Listed last: checkpoints store the variant's index.
    F16,
}

impl Precision {
    /// Bytes per stored population.
    pub fn bytes(self) -> usize {
        match self {
            Precision::F16 => 2,
            Precision::F32 => 4,
            Precision::F64 => 8,
        }
    }
}

/// Default TRT magic parameter Lambda = 3/16: halfway bounce-back walls sit exactly halfway
/// between nodes for Poiseuille flow (Ginzburg & Adler 1994; docs/validation.md).
pub const TRT_MAGIC_DEFAULT: f64 = 3.0 / 16.0;

fn default_magic() -> f64 {
    TRT_MAGIC_DEFAULT
}

/// Collision operator.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Collision {
    /// Single relaxation time (the paper's eq. 2.1).
    #[default]
    Bgk,
    /// Two relaxation times: tau+ = tau sets the viscosity, tau- follows from
    /// Lambda = (tau+ - 1/2)(tau- - 1/2) (Ginzburg, Verhaeghe & d'Humières 2008).
    Trt {
        /// Lambda; 3/16 by default.
        #[serde(default = "default_magic")]
        magic: f64,
    },
}

/// Per-step physical parameters, all in lattice units. Not part of the fluid state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FluidParams {
    /// BGK relaxation time (TRT: tau+), > 1/2.
    pub tau: f64,
    /// Collision operator.
    pub collision: Collision,
    /// Body-force density (lattice units), applied with Guo, Zheng & Shi (2002) forcing.
    pub body_force: [f64; 3],
    /// Velocity of each domain face, `[axis][0 = minus face, 1 = plus face]`, lattice units.
    /// Only the tangential components are used (the normal one is ignored: walls do not move
    /// through the fluid); faces of periodic axes ignore it.
    pub face_velocity: [[[f64; 3]; 2]; 3],
}

impl FluidParams {
    /// BGK at `tau`, no force, walls at rest.
    pub fn bgk(tau: f64) -> Self {
        Self {
            tau,
            collision: Collision::Bgk,
            body_force: [0.0; 3],
            face_velocity: [[[0.0; 3]; 2]; 3],
        }
    }

    /// Relaxation rates (omega+, omega-) of the symmetric and antisymmetric parts.
    pub fn omegas(&self) -> (f64, f64) {
        let wp = 1.0 / self.tau;
        match self.collision {
            Collision::Bgk => (wp, wp),
            Collision::Trt { magic } => {
                let tau_minus = 0.5 + magic / (self.tau - 0.5);
                (wp, 1.0 / tau_minus)
            }
        }
    }

    /// Lattice kinematic viscosity c_s^2 (tau - 1/2).
    pub fn nu(&self) -> f64 {
        (self.tau - 0.5) / 3.0
    }
}

/// Limits checked by [`Fluid::check_stability`] (by default density in [0.5, 2], speed <= 0.3).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StabilityLimits {
    /// Smallest allowed lattice density.
    pub min_density: f64,
    /// Largest allowed lattice density.
    pub max_density: f64,
    /// Largest allowed lattice speed |u|.
    pub max_speed: f64,
}

impl Default for StabilityLimits {
    fn default() -> Self {
        Self {
            min_density: 0.5,
            max_density: 2.0,
            max_speed: 0.3,
        }
    }
}

/// What [`Fluid::step_observed`] saw of the state it started from.
#[derive(Clone, Debug, PartialEq)]
pub struct StepSurvey {
    /// The fluid's total mass (lattice units), bitwise [`Fluid::total_mass`] of that state.
    pub mass: f64,
    /// The first cell (in index order) failing the limits asked for.
    pub soft: Option<Instability>,
    /// The first cell failing the hard limits.
    pub hard: Option<Instability>,
}

/// A failed stability check: where and what.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Instability {
    /// `steps_done` when the check ran.
    pub step: u64,
    /// Cell coordinates (x, y, z).
    pub cell: [usize; 3],
    /// Which quantity failed ("non-finite distribution", "density", "speed").
    pub what: String,
    /// The offending value.
    pub value: f64,
}

impl std::fmt::Display for Instability {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "fluid unstable at step {}: {} = {} in cell ({}, {}, {})",
            self.step, self.what, self.value, self.cell[0], self.cell[1], self.cell[2]
        )
    }
}

impl std::error::Error for Instability {}

/// Errors of the fluid layer (bad sizes when restoring or configuring).
#[derive(Debug, thiserror::Error)]
pub enum LbmError {
    /// A grid axis has no cells, or the lattice would not be addressable.
    #[error("invalid grid {n:?}: {why}")]
    InvalidGrid {
        /// The cell counts.
        n: [usize; 3],
        /// Why it is invalid.
        why: &'static str,
    },
    /// An array does not have the length the grid needs.
    #[error("{what}: expected {expected} values, got {got}")]
    Length {
        /// Which array.
        what: &'static str,
        /// The length the grid needs.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// Raw data of the other precision.
    #[error("raw distributions are {got:?}, the fluid is {expected:?}")]
    Precision {
        /// The fluid's precision.
        expected: Precision,
        /// The data's precision.
        got: Precision,
    },
}

/// Borrowed raw distributions (shifted by the weights, AA layout of the current parity).
#[derive(Clone, Copy, Debug)]
pub enum RawDistributions<'a> {
    /// 16-bit storage (binary16 of the value times 2^15).
    F16(Directions<'a, half::f16>),
    /// f32 storage.
    F32(Directions<'a, f32>),
    /// f64 storage.
    F64(Directions<'a, f64>),
}

/// The 19 direction arrays of a lattice, `cells` values each, direction-major: the packed
/// layout checkpoints and state hashes use, read from the padded storage of the kernel
/// (direction i starts at `i * stride`, see `kernel::direction_stride`) without a copy.
#[derive(Clone, Copy, Debug)]
pub struct Directions<'a, T> {
    data: &'a [T],
    cells: usize,
    stride: usize,
}

impl<'a, T: Copy> Directions<'a, T> {
    pub(crate) fn new(data: &'a [T], cells: usize, stride: usize) -> Self {
        assert!(stride >= cells && data.len() >= (lattice::Q - 1) * stride + cells);
        Self {
            data,
            cells,
            stride,
        }
    }

    /// Values in all directions together (19 x cells).
    pub fn len(&self) -> usize {
        lattice::Q * self.cells
    }

    /// Whether the lattice has no cells.
    pub fn is_empty(&self) -> bool {
        self.cells == 0
    }

    /// Direction i's array, one value per cell.
    pub fn direction(&self, i: usize) -> &'a [T] {
        &self.data[i * self.stride..i * self.stride + self.cells]
    }

    /// The 19 direction arrays in order; their concatenation is the packed layout.
    pub fn parts(&self) -> [&'a [T]; lattice::Q] {
        std::array::from_fn(|i| self.direction(i))
    }

    /// Every value in packed order.
    pub fn iter(&self) -> impl Iterator<Item = &'a T> + 'a {
        let d = *self;
        (0..lattice::Q).flat_map(move |i| d.direction(i).iter())
    }

    /// The packed layout as one vector (what [`Fluid::from_raw`] takes back).
    pub fn to_vec(&self) -> Vec<T> {
        self.parts().concat()
    }
}

impl<T: Copy + PartialEq> PartialEq for Directions<'_, T> {
    fn eq(&self, other: &Self) -> bool {
        self.cells == other.cells && self.parts() == other.parts()
    }
}

/// Owned raw distributions, as read back from a checkpoint.
#[derive(Clone, Debug, PartialEq)]
pub enum RawOwned {
    /// 16-bit storage (binary16 of the value times 2^15).
    F16(Vec<half::f16>),
    /// f32 storage.
    F32(Vec<f32>),
    /// f64 storage.
    F64(Vec<f64>),
}

impl RawOwned {
    /// The storage precision of the values.
    pub fn precision(&self) -> Precision {
        match self {
            RawOwned::F16(_) => Precision::F16,
            RawOwned::F32(_) => Precision::F32,
            RawOwned::F64(_) => Precision::F64,
        }
    }
}

/// Excess pressure in Pa from a lattice density: c_s^2 (rho - 1) times rho_f dx^2/dt^2.
pub fn excess_pressure_pa(rho_lattice: f64, units: &crate::units::FluidUnits) -> f64 {
    lattice::CS2 * (rho_lattice - 1.0) * units.pressure_scale_pa()
}
