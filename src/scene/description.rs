//! The `Scene`: pure data that the physics is built from.
//!
//! A job file (`crate::job::spec::JobSpec`) is validated and converted into a [`Scene`], in SI
//! units with every derived quantity resolved (lattice spacing and time step, grid size in
//! cells, DEM time step and sub-steps per fluid step). The scene builders (`crate::scene`) turn
//! it into a `State`. Nothing here does I/O, and `scene` never imports `job` (docs/design.md,
//! "Layers"): the small enums shared by both (collision, precision, ...) live here and the job
//! schema reuses them.

use serde::{Deserialize, Serialize};

use crate::units::FluidUnits;

/// One face of the box domain, named as in the job file (`"x-"`, `"x+"`, ..., `"z+"`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Face {
    /// The face at x = 0.
    #[serde(rename = "x-")]
    XMinus,
    /// The face at x = size\[0\].
    #[serde(rename = "x+")]
    XPlus,
    /// The face at y = 0.
    #[serde(rename = "y-")]
    YMinus,
    /// The face at y = size\[1\].
    #[serde(rename = "y+")]
    YPlus,
    /// The face at z = 0.
    #[serde(rename = "z-")]
    ZMinus,
    /// The face at z = size\[2\].
    #[serde(rename = "z+")]
    ZPlus,
}

impl Face {
    /// All six faces in index order (x-, x+, y-, y+, z-, z+).
    pub const ALL: [Face; 6] = [
        Face::XMinus,
        Face::XPlus,
        Face::YMinus,
        Face::YPlus,
        Face::ZMinus,
        Face::ZPlus,
    ];

    /// Index 0..6 in the order of [`Face::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }
    /// The axis normal to the face (0 = x, 1 = y, 2 = z).
    pub fn axis(self) -> usize {
        self.index() / 2
    }
    /// The job-file name of the face.
    pub fn name(self) -> &'static str {
        ["x-", "x+", "y-", "y+", "z-", "z+"][self.index()]
    }
}

/// The box `[0, size]` with its periodic axes; every non-periodic face is a no-slip wall for the
/// fluid and a contact plane for the particles (docs/design.md, "Fluid" and "Particles").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Domain {
    /// Edge lengths (m).
    pub size_m: [f64; 3],
    /// Periodic axes.
    pub periodic: [bool; 3],
    /// Gravitational acceleration (m/s^2), applied to the particles only (buoyant weight when a
    /// fluid is present, full weight when dry).
    pub gravity_m_s2: [f64; 3],
    /// Tangential velocity of each face (m/s), indexed by [`Face::index`]; zero for a resting wall.
    pub face_velocity_m_s: [[f64; 3]; 6],
}

/// Fluid collision operator.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum CollisionKind {
    /// Single relaxation time, paper eq. 2.1.
    #[default]
    Bgk,
    /// Two relaxation times (Ginzburg); the odd rate follows from the magic parameter.
    Trt,
}

/// `[particles] lubrication`: the sub-grid lubrication model (docs/job-reference.md).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum LubricationKind {
    /// No sub-grid lubrication: the fluid's resolved force only (as the paper).
    #[default]
    None,
    /// The normal squeeze force below a cutoff gap (`crate::dem::lubrication`).
    Normal,
}

impl LubricationKind {
    /// Whether this is the default, `"none"` (left out when a job is written back).
    pub fn is_none(&self) -> bool {
        *self == Self::None
    }
}

/// Normal lubrication with its lengths resolved (the cutoff stays in lattice cells until the
/// model converts it with the fluid's spacing).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LubricationScene {
    /// Cutoff gap h_c in lattice spacings.
    pub cutoff_cells: f64,
    /// Smallest gap h_min, the surface roughness (m).
    pub roughness_m: f64,
}

/// Collision operator with its parameters resolved.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Collision {
    /// BGK with tau = `FluidUnits::tau`.
    Bgk,
    /// TRT with tau+ = `FluidUnits::tau` and tau- from Lambda = (tau+ - 1/2)(tau- - 1/2).
    Trt {
        /// Lambda; 3/16 puts halfway bounce-back walls exactly mid-way (docs/validation.md,
        /// "Poiseuille flow between halfway bounce-back walls").
        magic: f64,
    },
}

/// Storage precision of the distributions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// 4-byte floats (default), distributions stored shifted by their rest weights.
    #[default]
    F32,
    /// 8-byte floats.
    F64,
    /// 2-byte floats (IEEE binary16 of the shifted value times 2^15), computed in f32.
    F16,
}

impl Precision {
    /// Bytes per stored value.
    pub fn bytes(self) -> usize {
        match self {
            Precision::F32 => 4,
            Precision::F64 => 8,
            Precision::F16 => 2,
        }
    }
}

/// How the solid fraction of a cell covered by a sphere is computed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum SolidFraction {
    /// Cell decomposition: each boundary cell is sub-sampled `subsamples`^3 times (cells fully
    /// inside or outside the sphere are 1 or 0 without sampling).
    Cells {
        /// Sub-samples per axis in a boundary cell.
        subsamples: u32,
    },
    /// A closed-form estimate from the signed distance of the cell centre to the surface.
    Analytic,
}

/// The weighting B(eps, tau) of the solid collision.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum BWeight {
    /// Noble & Torczynski (1998): B = eps (tau - 1/2) / ((1 - eps) + (tau - 1/2)), paper eq. 2.10.
    #[default]
    Noble,
    /// B = eps (the simpler linear weighting).
    Eps,
}

/// The fluid of a scene: present only when the job has a `[fluid]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FluidScene {
    /// Lattice spacing, time step, density, viscosity and tau.
    pub units: FluidUnits,
    /// Grid size in cells along x, y, z (domain size / dx).
    pub grid: [usize; 3],
    /// Collision operator.
    pub collision: Collision,
    /// Storage precision.
    pub precision: Precision,
    /// Pore-pressure probe positions (m).
    pub probes_m: Vec<[f64; 3]>,
    /// Where the clear-fluid reference of the excess pore pressure is read (m).
    pub reference_probe_m: [f64; 3],
    /// Body force density on the fluid (N/m^3).
    pub body_force_n_m3: [f64; 3],
    /// Solid-fraction method.
    pub solid_fraction: SolidFraction,
    /// Solid-collision weighting.
    pub b_weight: BWeight,
    /// The largest expected fluid speed (m/s) when the job gave one (sets dt or the Mach estimate).
    pub max_velocity_m_s: Option<f64>,
}

impl FluidScene {
    /// Number of lattice cells.
    pub fn cell_count(&self) -> usize {
        self.grid
            .iter()
            .fold(1usize, |acc, &n| acc.saturating_mul(n))
    }
}

/// Contact material of the grains (simplified Hertz-Mindlin, docs/design.md, "Particles").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Material {
    /// Grain density (kg/m^3).
    pub density_kg_m3: f64,
    /// Young's modulus (Pa).
    pub youngs_modulus_pa: f64,
    /// Poisson's ratio.
    pub poisson_ratio: f64,
    /// Normal coefficient of restitution, 0 < e <= 1.
    pub restitution: f64,
    /// Coulomb friction coefficient.
    pub friction: f64,
}

/// Grain diameters: one value or a uniform range.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum DiameterDistribution {
    /// Every grain has this diameter (m).
    Mono(f64),
    /// Diameters uniformly distributed in `[min, max]` (m).
    Uniform {
        /// Smallest diameter (m).
        min: f64,
        /// Largest diameter (m).
        max: f64,
    },
}

impl DiameterDistribution {
    /// Smallest diameter (m).
    pub fn min_m(&self) -> f64 {
        match *self {
            DiameterDistribution::Mono(d) => d,
            DiameterDistribution::Uniform { min, .. } => min,
        }
    }
    /// Largest diameter (m).
    pub fn max_m(&self) -> f64 {
        match *self {
            DiameterDistribution::Mono(d) => d,
            DiameterDistribution::Uniform { max, .. } => max,
        }
    }
    /// Mean grain volume (m^3): pi/6 E\[d^3\], with E\[d^3\] = (b^4 - a^4) / (4 (b - a)) for a
    /// uniform distribution on \[a, b\].
    pub fn mean_volume_m3(&self) -> f64 {
        let d3 = match *self {
            DiameterDistribution::Mono(d) => d * d * d,
            DiameterDistribution::Uniform { min, max } if max > min => {
                (max.powi(4) - min.powi(4)) / (4.0 * (max - min))
            }
            DiameterDistribution::Uniform { min, .. } => min * min * min,
        };
        std::f64::consts::PI / 6.0 * d3
    }
}

/// Random insertion of grains without overlap in an axis-aligned box.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Insertion {
    /// Lower corner of the region (m).
    pub min_m: [f64; 3],
    /// Upper corner of the region (m).
    pub max_m: [f64; 3],
    /// Number of grains.
    pub count: usize,
    /// Seed of the insertion's random stream.
    pub seed: u64,
    /// Height (m) of the layer each wave is poured into above the grains already there; `None`:
    /// the whole free height of the region.
    #[serde(default)]
    pub wave_height_m: Option<f64>,
}

/// An explicitly placed particle (validation scenes).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlacedParticle {
    /// Centre (m).
    pub position_m: [f64; 3],
    /// Velocity (m/s).
    pub velocity_m_s: [f64; 3],
    /// Angular velocity (rad/s).
    pub angular_velocity_rad_s: [f64; 3],
    /// Diameter (m).
    pub diameter_m: f64,
    /// A fixed particle keeps its prescribed velocity.
    pub fixed: bool,
}

/// The particles of a scene (present when the job has a `[particles]` table).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParticleScene {
    /// Materials; particles carry an index into this list. A job defines one material (index 0),
    /// used for grains and walls alike.
    pub materials: Vec<Material>,
    /// Diameters of inserted grains.
    pub diameter: DiameterDistribution,
    /// Random insertion (fresh scenes only).
    pub insertion: Option<Insertion>,
    /// Explicit particles (fresh scenes only).
    pub placed: Vec<PlacedParticle>,
    /// Verlet-list skin (m).
    pub skin_m: f64,
    /// Sub-grid normal lubrication (wet jobs only); `None`: off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lubrication: Option<LubricationScene>,
}

/// A plane acting on particles only (the gate; `[[walls]]` in docs/job-reference.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Wall {
    /// Name, unique in the job.
    pub name: String,
    /// A point on the plane (m).
    pub point_m: [f64; 3],
    /// Unit normal pointing to the side where the particles are.
    pub normal: [f64; 3],
    /// Simulated time (s, from this job's start) at which the wall is removed.
    pub remove_at_s: Option<f64>,
    /// Tangential velocity of the wall (m/s).
    pub velocity_m_s: [f64; 3],
}

/// DEM time stepping, resolved.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DemTiming {
    /// DEM time step (s).
    pub dt_s: f64,
    /// DEM steps per fluid step (1 in a dry job).
    pub substeps: u32,
    /// Rayleigh time of the smallest grain (s), docs/validation.md, "Rayleigh time".
    pub rayleigh_time_s: f64,
}

impl DemTiming {
    /// dt / dt_R.
    pub fn fraction_of_rayleigh(&self) -> f64 {
        self.dt_s / self.rayleigh_time_s
    }
}

/// The stages of a gravitational deposition: settle until the kinetic energy falls below the
/// threshold (or the end time), trim the grains above `trim_above_m`, settle again.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Deposition {
    /// Total kinetic energy (J) below which the packing counts as settled.
    pub settle_kinetic_energy_j: Option<f64>,
    /// Largest excess pore pressure (Pa, in magnitude, at every probe) of a settled immersed
    /// packing.
    #[serde(default)]
    pub settle_pore_pressure_pa: Option<f64>,
    /// Grains whose centre lies above this height (m, the y coordinate: the tank's vertical) are
    /// removed once settled.
    pub trim_above_m: Option<f64>,
}

/// Limits of the fluid and DEM guards that stop a run (docs/design.md, "Guard" under "Fluid"
/// and "Particles"; docs/stability.md).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StabilityLimits {
    /// Largest lattice Mach number |u| / c_s before the run is stopped.
    pub max_lattice_mach: f64,
    /// Largest relative density deviation |rho - 1| (lattice) before the run is stopped.
    pub max_density_deviation: f64,
    /// Largest particle overlap as a fraction of the smaller radius before the run is stopped.
    pub max_overlap_fraction: f64,
}

impl Default for StabilityLimits {
    fn default() -> Self {
        // Mach 0.3 (|u| ~ 0.17 lattice) is past the usual accuracy practice (|u| <= 0.1) but
        // below the linear-stability bound (docs/stability.md); 10 % density swings mean
        // compressibility errors dominate; a 5 % Hertz overlap means the DEM step is far too
        // large for the stiffness.
        Self {
            max_lattice_mach: 0.3,
            max_density_deviation: 0.1,
            max_overlap_fraction: 0.05,
        }
    }
}

/// Everything the physics is built from, in SI units with all derived parameters resolved.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// Job (and run folder) name.
    pub name: String,
    /// The box.
    pub domain: Domain,
    /// The fluid; `None` for a dry job (no lattice is allocated).
    pub fluid: Option<FluidScene>,
    /// The particles; `None` for a fluid-only job (no DEM runs).
    pub particles: Option<ParticleScene>,
    /// DEM timing; present whenever particles are.
    pub dem: Option<DemTiming>,
    /// Planes inside the domain acting on particles.
    pub walls: Vec<Wall>,
    /// Deposition stages, present when the job sets a settle threshold or a trim height.
    pub deposition: Option<Deposition>,
    /// Simulated time to run (s, from this job's start).
    pub end_time_s: f64,
    /// Runner stability limits.
    pub stability: StabilityLimits,
    /// True when the scene continues a parent run (`[start] from`): particles come from the
    /// parent's checkpoint, not from insertion.
    pub forked: bool,
}

impl Scene {
    /// The coupled step (s): the fluid step when there is a fluid, else the DEM step.
    pub fn step_s(&self) -> Option<f64> {
        match (&self.fluid, &self.dem) {
            (Some(f), _) => Some(f.units.dt_s),
            (None, Some(d)) => Some(d.dt_s),
            (None, None) => None,
        }
    }
}
