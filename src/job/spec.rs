//! The job file schema (docs/design.md, "Job files"; every key in docs/job-reference.md) as
//! serde types, and its conversion to a [`Scene`].
//!
//! Every table denies unknown keys, so a misspelt key is an error with its line rather than a
//! silently ignored setting. Where the schema allows alternatives the type is a sum type with a
//! hand-written deserializer, so the error says what is allowed: [`Diameter`] (`0.8e-3` or
//! `[min, max]`), [`TimeStep`] (`"auto"` or seconds), [`Substeps`] (a count or `"auto"`),
//! [`WallDuration`] (`"30m"`, `"23h50m"`). Alternatives spread over two keys
//! (`cells_per_diameter` | `cell_size`, `max_velocity` | `tau`) are two options of which
//! validation demands exactly one; [`FluidSpec::resolution`] and [`FluidSpec::time_scale`]
//! return them as enums.
//!
//! [`JobSpec::parse`] parses and validates (`crate::job::validate`), collecting every problem;
//! [`JobSpec::to_scene`] derives the physical and lattice parameters (`crate::units`).

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::de::{self, Deserializer, SeqAccess, Visitor};
use serde::{Deserialize, Serialize, Serializer};

use crate::job::duration::{sum_units, UnitError};
use crate::job::error::{issue_from_toml, Issue, JobError, SourceMap};
use crate::job::validate;
use crate::scene::description::{
    BWeight, Collision, CollisionKind, DemTiming, Deposition, DiameterDistribution, Domain, Face,
    FluidScene, Insertion, LubricationKind, LubricationScene, Material, ParticleScene,
    PlacedParticle, Precision, Scene, SolidFraction, StabilityLimits, Wall,
};
use crate::units::{rayleigh_time_s, FluidUnits, DEFAULT_LATTICE_SPEED};

/// Fraction of the Rayleigh time used by `time_step = "auto"` and `dem_substeps = "auto"`
/// (docs/validation.md, "Rayleigh time": usual DEM practice is 0.1-0.3 dt_R).
pub const AUTO_RAYLEIGH_FRACTION: f64 = 0.2;
/// DEM steps above this fraction of the Rayleigh time get a warning (docs/validation.md,
/// "Rayleigh time").
pub const WARN_RAYLEIGH_FRACTION: f64 = 0.3;
/// Default lubrication cutoff h_c in lattice spacings (docs/job-reference.md,
/// "Lubrication": the gap below which tests/suite/lubrication.rs finds the resolved squeeze force
/// falling short of Brenner's).
pub const DEFAULT_LUBRICATION_CUTOFF_CELLS: f64 = 2.0 / 3.0;
/// Default lubrication roughness h_min as a fraction of the smallest diameter (docs/job-reference.md,
/// "Lubrication": the roughness of the spheres of Joseph et al. 2001 and Gondret et al. 2002
/// is 1e-4 to 1e-3 of their diameter).
pub const DEFAULT_LUBRICATION_ROUGHNESS_DIAMETERS: f64 = 1e-3;
/// Default Verlet skin as a fraction of the largest diameter (the LIGGGHTS comparison of
/// docs/dem-performance.md runs a 0.2 mm skin with 0.8 mm grains).
pub const DEFAULT_SKIN_DIAMETERS: f64 = 0.25;
/// Default TRT magic parameter Lambda = 3/16: halfway bounce-back walls sit exactly halfway
/// (docs/validation.md, "Poiseuille flow between halfway bounce-back walls").
pub const DEFAULT_TRT_MAGIC: f64 = 3.0 / 16.0;
/// Largest grid accepted (cells): 1e12 cells hold 76 TB of f32 distributions.
pub const MAX_CELLS: f64 = 1e12;
/// Largest `dem_substeps = "auto"` accepted.
pub const MAX_AUTO_SUBSTEPS: f64 = 1e6;
/// Default sub-samples per axis for the solid fraction of a boundary cell.
pub const DEFAULT_SUBSAMPLES: u32 = 4;

/// Where a spec was read from: kept for span lookups of later errors.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Origin {
    /// The job file.
    pub path: PathBuf,
    /// Its text.
    pub text: String,
}

/// A job file (docs/job-reference.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobSpec {
    /// Run folder name; defaults to the file stem.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Fork source; absent for a fresh scene.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<StartSpec>,
    /// The box; required in a fresh job, inherited (and, if given, required to be equal) in a fork.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub domain: Option<DomainSpec>,
    /// The fluid; absent for a dry job.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fluid: Option<FluidSpec>,
    /// The grains; absent for a fluid-only job (a fork without it inherits the parent's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub particles: Option<ParticlesSpec>,
    /// Planes acting on particles.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub walls: Vec<WallSpec>,
    /// Simulated time.
    pub time: TimeSpec,
    /// Checkpoint schedule.
    #[serde(default)]
    pub checkpoint: CheckpointSpec,
    /// Outputs.
    #[serde(default)]
    pub output: OutputSpec,
    /// Runner stability limits (optional).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stability: Option<StabilitySpec>,
    /// Where this spec was read from (not part of the file).
    #[serde(skip)]
    pub origin: Option<Origin>,
}

/// `[start]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartSpec {
    /// A job file (relative to this job's folder), a run folder or a checkpoint file.
    pub from: String,
}

/// `[domain]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DomainSpec {
    /// Edge lengths (m).
    pub size: [f64; 3],
    /// Periodic axes (default none).
    #[serde(default)]
    pub periodic: [bool; 3],
    /// Gravity (m/s^2, default zero).
    #[serde(default)]
    pub gravity: [f64; 3],
    /// Tangential velocity of domain faces (m/s).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub face_velocity: BTreeMap<Face, [f64; 3]>,
}

/// `[fluid]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluidSpec {
    /// Density (kg/m^3).
    pub density: f64,
    /// Dynamic viscosity (Pa s).
    pub viscosity: f64,
    /// Cells per (smallest) grain diameter; or give `cell_size`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cells_per_diameter: Option<f64>,
    /// Lattice spacing (m); or give `cells_per_diameter`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cell_size: Option<f64>,
    /// Largest expected fluid speed (m/s), sets dt; or give `tau`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_velocity: Option<f64>,
    /// BGK relaxation time; or give `max_velocity`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau: Option<f64>,
    /// Lattice speed that `max_velocity` maps to (default 0.1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lattice_speed: Option<f64>,
    /// Collision operator.
    #[serde(default)]
    pub collision: CollisionKind,
    /// TRT magic parameter (default 3/16); TRT only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trt_magic: Option<f64>,
    /// Storage precision.
    #[serde(default)]
    pub precision: Precision,
    /// Pressure probes (m).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub probes: Vec<[f64; 3]>,
    /// Where the clear-fluid reference pressure is read (m); default
    /// [`default_reference_probe_m`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_probe: Option<[f64; 3]>,
    /// Body force density (N/m^3).
    #[serde(default)]
    pub body_force: [f64; 3],
    /// `"cells"` (sub-sampled cell decomposition, default) or `"analytic"`.
    #[serde(default)]
    pub solid_fraction: SolidFractionKind,
    /// Sub-samples per axis of a boundary cell (default 4).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub subsamples: Option<u32>,
    /// `"noble"` (paper eq. 2.10, default) or `"eps"`.
    #[serde(default)]
    pub b_weight: BWeight,
}

/// Solid-fraction method as written in the job file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SolidFractionKind {
    /// Cell decomposition with sub-sampling.
    #[default]
    Cells,
    /// Closed-form estimate.
    Analytic,
}

/// How the lattice spacing is given.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Resolution {
    /// Cells per smallest grain diameter.
    CellsPerDiameter(f64),
    /// Lattice spacing (m).
    CellSize(f64),
}

/// How the fluid time step is given.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TimeScale {
    /// Largest expected speed (m/s) mapped to the lattice speed.
    MaxVelocity(f64),
    /// Relaxation time.
    Tau(f64),
}

impl FluidSpec {
    /// The resolution, when exactly one of `cells_per_diameter`, `cell_size` is given.
    pub fn resolution(&self) -> Option<Resolution> {
        match (self.cells_per_diameter, self.cell_size) {
            (Some(n), None) => Some(Resolution::CellsPerDiameter(n)),
            (None, Some(dx)) => Some(Resolution::CellSize(dx)),
            _ => None,
        }
    }
    /// The time scale, when exactly one of `max_velocity`, `tau` is given.
    pub fn time_scale(&self) -> Option<TimeScale> {
        match (self.max_velocity, self.tau) {
            (Some(u), None) => Some(TimeScale::MaxVelocity(u)),
            (None, Some(t)) => Some(TimeScale::Tau(t)),
            _ => None,
        }
    }
}

/// `[particles]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParticlesSpec {
    /// Diameter (m) or `[min, max]`.
    pub diameter: Diameter,
    /// Density (kg/m^3).
    pub density: f64,
    /// Young's modulus (Pa).
    pub youngs_modulus: f64,
    /// Poisson's ratio.
    pub poisson_ratio: f64,
    /// Coefficient of restitution.
    pub restitution: f64,
    /// Friction coefficient.
    pub friction: f64,
    /// DEM step of a dry job.
    #[serde(default)]
    pub time_step: TimeStep,
    /// DEM steps per fluid step.
    #[serde(default)]
    pub dem_substeps: Substeps,
    /// Verlet skin (m), default 0.25 of the largest diameter.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skin: Option<f64>,
    /// Sub-grid lubrication model, `"none"` (default) or `"normal"`; wet jobs only.
    #[serde(default, skip_serializing_if = "LubricationKind::is_none")]
    pub lubrication: LubricationKind,
    /// Lubrication cutoff gap in lattice spacings, default
    /// [`DEFAULT_LUBRICATION_CUTOFF_CELLS`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lubrication_cutoff_cells: Option<f64>,
    /// Lubrication roughness, the smallest gap (m), default
    /// [`DEFAULT_LUBRICATION_ROUGHNESS_DIAMETERS`] of the smallest diameter.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lubrication_roughness: Option<f64>,
    /// Random insertion (fresh scenes only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub insert: Option<InsertSpec>,
    /// Explicit particles (fresh scenes only).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub place: Vec<PlaceSpec>,
}

/// `[particles.insert]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InsertSpec {
    /// Box to insert in.
    pub region: RegionSpec,
    /// Number of grains.
    pub count: u64,
    /// Random seed (default 1).
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Trim height (m) applied once settled.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trim_above: Option<f64>,
    /// Height (m) of the layer each wave of a deposition is poured into, just above the grains
    /// already there (default: the whole free height of the region). Lower waves land slower
    /// and pack looser: impacts at sqrt(2 g h) compact a frictional packing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wave_height: Option<f64>,
}

fn default_seed() -> u64 {
    1
}

/// An axis-aligned box.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegionSpec {
    /// Lower corner (m).
    pub min: [f64; 3],
    /// Upper corner (m).
    pub max: [f64; 3],
}

/// `[[particles.place]]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaceSpec {
    /// Centre (m).
    pub position: [f64; 3],
    /// Velocity (m/s).
    #[serde(default)]
    pub velocity: [f64; 3],
    /// Angular velocity (rad/s).
    #[serde(default)]
    pub angular_velocity: [f64; 3],
    /// Diameter (m); defaults to the (smallest) `[particles].diameter`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diameter: Option<f64>,
    /// Keeps its prescribed velocity.
    #[serde(default)]
    pub fixed: bool,
}

/// `[[walls]]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallSpec {
    /// Unique name.
    pub name: String,
    /// A point on the plane (m).
    pub point: [f64; 3],
    /// Normal pointing to the particles' side (normalised on conversion).
    pub normal: [f64; 3],
    /// Removal time (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remove_at: Option<f64>,
    /// Tangential velocity (m/s).
    #[serde(default)]
    pub velocity: [f64; 3],
}

/// `[time]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeSpec {
    /// Simulated time to run (s).
    pub end: f64,
    /// Kinetic energy (J) below which a deposition counts as settled.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub settle_kinetic_energy: Option<f64>,
    /// Excess pore pressure (Pa) that every probe must stay below, in magnitude, for an
    /// immersed packing to count as settled.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub settle_pore_pressure: Option<f64>,
}

/// `[checkpoint]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointSpec {
    /// Simulated-time interval (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub every: Option<f64>,
    /// Wall-clock interval (default 30m).
    #[serde(
        default = "default_every_wall",
        skip_serializing_if = "Option::is_none"
    )]
    pub every_wall: Option<WallDuration>,
    /// Newest checkpoints kept besides the final one (default 3).
    #[serde(default = "default_keep")]
    pub keep: u32,
    /// Compression of the periodic and final checkpoints: "small" (default) or "fast".
    #[serde(default)]
    pub level: crate::checkpoint::Setting,
    /// Compression of the checkpoint written on a stop signal: "fast" (default) or "small".
    #[serde(default = "default_on_stop_level")]
    pub on_stop_level: crate::checkpoint::Setting,
    /// Time the scheduler leaves between its stop signal and SIGKILL (default 30s, Slurm's
    /// KillWait). When the stop checkpoint cannot be written in it, the runner says so at the
    /// start and, on the signal, keeps the newest periodic checkpoint instead.
    #[serde(
        default = "default_grace_period",
        skip_serializing_if = "Option::is_none"
    )]
    pub grace_period: Option<WallDuration>,
}

fn default_on_stop_level() -> crate::checkpoint::Setting {
    crate::checkpoint::Setting::Fast
}
fn default_grace_period() -> Option<WallDuration> {
    Some(WallDuration { seconds: 30.0 })
}

fn default_every_wall() -> Option<WallDuration> {
    Some(WallDuration { seconds: 1800.0 })
}
fn default_keep() -> u32 {
    3
}

impl Default for CheckpointSpec {
    fn default() -> Self {
        Self {
            every: None,
            every_wall: default_every_wall(),
            keep: default_keep(),
            level: Default::default(),
            on_stop_level: default_on_stop_level(),
            grace_period: default_grace_period(),
        }
    }
}

/// `[output]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    /// series.csv interval (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub series_every: Option<f64>,
    /// VTK interval (s); absent for none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vtk_every: Option<f64>,
    /// L_i (m): runout is x_front / L_i.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub runout_length: Option<f64>,
    /// Write PNG plots at the end (default true).
    #[serde(default = "default_true")]
    pub plots: bool,
}

fn default_true() -> bool {
    true
}

impl Default for OutputSpec {
    fn default() -> Self {
        Self {
            series_every: None,
            vtk_every: None,
            runout_length: None,
            plots: true,
        }
    }
}

/// `[stability]`: runner limits (docs/design.md, "Guarantees"), all optional.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StabilitySpec {
    /// Largest lattice Mach number (default 0.3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_lattice_mach: Option<f64>,
    /// Largest |rho - 1| in lattice units (default 0.1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_density_deviation: Option<f64>,
    /// Largest overlap / smaller radius (default 0.05).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_overlap_fraction: Option<f64>,
}

// ----- sum types with their own (de)serializers -----

/// `diameter = 0.8e-3` or `diameter = [min, max]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Diameter {
    /// One diameter (m).
    Mono(f64),
    /// Uniform range (m).
    Range(f64, f64),
}

impl Diameter {
    /// As a scene distribution.
    pub fn distribution(&self) -> DiameterDistribution {
        match *self {
            Diameter::Mono(d) => DiameterDistribution::Mono(d),
            Diameter::Range(min, max) => DiameterDistribution::Uniform { min, max },
        }
    }
}

impl Serialize for Diameter {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match *self {
            Diameter::Mono(d) => s.serialize_f64(d),
            Diameter::Range(a, b) => [a, b].serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for Diameter {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Diameter;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a diameter in m (a number such as 0.8e-3) or a [min, max] range")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Diameter, E> {
                Ok(Diameter::Mono(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Diameter, E> {
                Ok(Diameter::Mono(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Diameter, E> {
                Ok(Diameter::Mono(v as f64))
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Diameter, A::Error> {
                let a: f64 = seq
                    .next_element()?
                    .ok_or_else(|| de::Error::invalid_length(0, &self))?;
                let b: f64 = seq
                    .next_element()?
                    .ok_or_else(|| de::Error::invalid_length(1, &self))?;
                if seq.next_element::<f64>()?.is_some() {
                    return Err(de::Error::invalid_length(3, &self));
                }
                Ok(Diameter::Range(a, b))
            }
        }
        d.deserialize_any(V)
    }
}

/// `time_step = "auto"` (0.2 of the Rayleigh time) or seconds.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum TimeStep {
    /// 0.2 dt_R of the smallest grain.
    #[default]
    Auto,
    /// Seconds.
    Seconds(f64),
}

impl Serialize for TimeStep {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match *self {
            TimeStep::Auto => s.serialize_str("auto"),
            TimeStep::Seconds(t) => s.serialize_f64(t),
        }
    }
}

impl<'de> Deserialize<'de> for TimeStep {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = TimeStep;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("\"auto\" or a time step in s (a number such as 5e-7)")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<TimeStep, E> {
                Ok(TimeStep::Seconds(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<TimeStep, E> {
                Ok(TimeStep::Seconds(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<TimeStep, E> {
                Ok(TimeStep::Seconds(v as f64))
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<TimeStep, E> {
                if v == "auto" {
                    Ok(TimeStep::Auto)
                } else {
                    Err(E::invalid_value(de::Unexpected::Str(v), &self))
                }
            }
        }
        d.deserialize_any(V)
    }
}

/// `dem_substeps = 100` or `"auto"` (ceil(fluid dt / (0.2 dt_R))).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum Substeps {
    /// Derived from the Rayleigh time.
    #[default]
    Auto,
    /// A fixed count.
    Count(u32),
}

impl Serialize for Substeps {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match *self {
            Substeps::Auto => s.serialize_str("auto"),
            Substeps::Count(n) => s.serialize_u32(n),
        }
    }
}

impl<'de> Deserialize<'de> for Substeps {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = Substeps;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("\"auto\" or a whole number of DEM steps per fluid step, 1 to 1000000")
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Substeps, E> {
                if (1..=1_000_000).contains(&v) {
                    Ok(Substeps::Count(v as u32))
                } else {
                    Err(E::invalid_value(de::Unexpected::Signed(v), &self))
                }
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Substeps, E> {
                self.visit_i64(v.min(i64::MAX as u64) as i64)
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<Substeps, E> {
                if v == "auto" {
                    Ok(Substeps::Auto)
                } else {
                    Err(E::invalid_value(de::Unexpected::Str(v), &self))
                }
            }
        }
        d.deserialize_any(V)
    }
}

/// A wall-clock duration written as `"90s"`, `"30m"`, `"23h50m"`, `"1h"`, `"2d"` (or a number of
/// seconds).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WallDuration {
    /// Seconds.
    pub seconds: f64,
}

/// What `checkpoint.every_wall` may be, as its error message says it.
const WALL_DURATION_EXPECTED: &str =
    "a duration such as \"90s\", \"30m\", \"1h\" or \"23h50m\" (units d, h, m, s)";

/// Why [`WallDuration::parse`] refuses a text; the job-file error adds the text and what is
/// allowed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum WallDurationError {
    /// Nothing but white space.
    #[error("empty duration")]
    Empty,
    /// A character that is neither a digit, a '.' nor one of the units d, h, m, s.
    #[error("unknown unit `{0}`")]
    UnknownUnit(char),
    /// A unit with no number (or a malformed one) before it.
    #[error("no number before `{0}`")]
    MissingNumber(char),
    /// Digits at the end without a unit, or no unit at all.
    #[error("a number without a unit (d, h, m or s)")]
    NoUnit,
}

impl WallDuration {
    /// Parse `"23h50m"`-style text: one or more `<number><unit>` with units d, h, m, s (a bare
    /// number is accepted only as a TOML number, not as a string).
    pub fn parse(text: &str) -> Result<Self, WallDurationError> {
        let t = text.trim();
        if t.is_empty() {
            return Err(WallDurationError::Empty);
        }
        let seconds = sum_units(t).map_err(|e| match e {
            UnitError::UnknownUnit(c) => WallDurationError::UnknownUnit(c),
            UnitError::MissingNumber(c) => WallDurationError::MissingNumber(c),
            UnitError::NoUnit => WallDurationError::NoUnit,
        })?;
        Ok(Self { seconds })
    }
}

impl fmt::Display for WallDuration {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut s = self.seconds.round() as u64;
        if (self.seconds - s as f64).abs() > 1e-9 {
            return write!(f, "{}s", self.seconds);
        }
        if s == 0 {
            return write!(f, "0s");
        }
        for (unit, len) in [("d", 86400u64), ("h", 3600), ("m", 60), ("s", 1)] {
            if s >= len {
                write!(f, "{}{unit}", s / len)?;
                s %= len;
            }
        }
        Ok(())
    }
}

impl Serialize for WallDuration {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> Deserialize<'de> for WallDuration {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = WallDuration;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str(WALL_DURATION_EXPECTED)
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<WallDuration, E> {
                Ok(WallDuration { seconds: v })
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<WallDuration, E> {
                Ok(WallDuration { seconds: v as f64 })
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<WallDuration, E> {
                Ok(WallDuration { seconds: v as f64 })
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<WallDuration, E> {
                WallDuration::parse(v).map_err(|why| {
                    E::custom(format!(
                        "invalid duration \"{v}\": {why}; expected {WALL_DURATION_EXPECTED}"
                    ))
                })
            }
        }
        d.deserialize_any(V)
    }
}

// ----- parsing and conversion -----

impl JobSpec {
    /// Parse and validate a job's text; `file` names it in errors (and resolves `[start] from`).
    /// Every problem found is reported in one [`JobError::Invalid`].
    pub fn parse(text: &str, file: impl AsRef<Path>) -> Result<JobSpec, JobError> {
        let file = file.as_ref();
        let map = SourceMap::new(text);
        let mut spec: JobSpec = toml::from_str(text).map_err(|e| JobError::Invalid {
            file: file.to_path_buf(),
            issues: vec![issue_from_toml(&map, &e)],
        })?;
        spec.origin = Some(Origin {
            path: file.to_path_buf(),
            text: text.to_string(),
        });
        let issues = validate::validate(&spec, &map);
        if issues.is_empty() {
            Ok(spec)
        } else {
            Err(JobError::Invalid {
                file: file.to_path_buf(),
                issues,
            })
        }
    }

    /// Read, parse and validate a job file.
    pub fn load(path: impl AsRef<Path>) -> Result<JobSpec, JobError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| JobError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// The job's name: `name`, else the file stem, else `"job"`.
    pub fn name(&self) -> String {
        if let Some(n) = &self.name {
            return n.clone();
        }
        self.origin
            .as_ref()
            .and_then(|o| o.path.file_stem())
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "job".to_string())
    }

    /// The file this spec came from (`<input>` when unknown).
    pub fn file(&self) -> PathBuf {
        self.origin
            .as_ref()
            .map(|o| o.path.clone())
            .unwrap_or_else(|| PathBuf::from("<input>"))
    }

    /// True for a fork (`[start] from` present).
    pub fn is_fork(&self) -> bool {
        self.start.is_some()
    }

    /// The job as TOML (the resolved job written into the run folder and checkpoints).
    ///
    /// # Panics
    ///
    /// On a spec TOML cannot hold: an integer above `i64::MAX` (`count`, `seed`), which no
    /// parsed job has. An empty text instead would be written as the job of a run and make
    /// every resume of it fail the physics check.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a job spec with TOML-sized integers serializes to TOML")
    }

    /// Convert to a [`Scene`], deriving dx, dt, tau, grid and DEM timing (docs/design.md,
    /// "Units"). A fork must have been merged with its parent first
    /// (`crate::job::resolve::merge_fork`) so that its domain is known. Every problem found in
    /// the derived values is reported in one [`JobError::Invalid`].
    pub fn to_scene(&self) -> Result<Scene, JobError> {
        let text = self.origin.as_ref().map(|o| o.text.as_str()).unwrap_or("");
        let map = SourceMap::new(text);
        let mut issues = Vec::new();
        let Some(dom) = &self.domain else {
            return Err(JobError::single(
                self.file(),
                map.issue("domain", None, "missing table [domain]: a fresh job needs `size`; a fork takes its parent's (merge it first)"),
            ));
        };
        let particles = self.particles.as_ref().map(particle_scene);
        let d_min = particles.as_ref().map(smallest_diameter_m);
        let fluid = self
            .fluid
            .as_ref()
            .and_then(|f| fluid_scene(f, dom, d_min, &map, &mut issues));
        lubrication_lengths(particles.as_ref(), fluid.as_ref(), &map, &mut issues);
        let dem = match (&self.particles, d_min) {
            (Some(p), Some(d)) if d.is_finite() => {
                Some(dem_timing(p, d, fluid.as_ref(), &map, &mut issues))
            }
            _ => None,
        };
        if !issues.is_empty() {
            return Err(JobError::Invalid {
                file: self.file(),
                issues,
            });
        }
        Ok(Scene {
            name: self.name(),
            domain: domain_scene(dom),
            fluid,
            particles,
            dem,
            walls: self.walls.iter().map(wall_scene).collect(),
            deposition: self.deposition(),
            end_time_s: self.time.end,
            stability: self.stability_limits(),
            forked: self.is_fork(),
        })
    }

    /// Settling and trimming, when the job asks for either.
    fn deposition(&self) -> Option<Deposition> {
        let trim = self
            .particles
            .as_ref()
            .and_then(|p| p.insert.as_ref())
            .and_then(|i| i.trim_above);
        if self.time.settle_kinetic_energy.is_some()
            || self.time.settle_pore_pressure.is_some()
            || trim.is_some()
        {
            Some(Deposition {
                settle_kinetic_energy_j: self.time.settle_kinetic_energy,
                settle_pore_pressure_pa: self.time.settle_pore_pressure,
                trim_above_m: trim,
            })
        } else {
            None
        }
    }

    /// `[stability]` over the defaults.
    fn stability_limits(&self) -> StabilityLimits {
        let mut stability = StabilityLimits::default();
        if let Some(s) = &self.stability {
            stability.max_lattice_mach = s.max_lattice_mach.unwrap_or(stability.max_lattice_mach);
            stability.max_density_deviation = s
                .max_density_deviation
                .unwrap_or(stability.max_density_deviation);
            stability.max_overlap_fraction = s
                .max_overlap_fraction
                .unwrap_or(stability.max_overlap_fraction);
        }
        stability
    }
}

// ----- the steps of `to_scene` -----

fn domain_scene(dom: &DomainSpec) -> Domain {
    let mut face_velocity_m_s = [[0.0; 3]; 6];
    for (face, v) in &dom.face_velocity {
        face_velocity_m_s[face.index()] = *v;
    }
    Domain {
        size_m: dom.size,
        periodic: dom.periodic,
        gravity_m_s2: dom.gravity,
        face_velocity_m_s,
    }
}

/// `[particles]` as one material, its diameters, the insertion and the placed grains (a placed
/// grain without a diameter takes the smallest).
fn particle_scene(p: &ParticlesSpec) -> ParticleScene {
    let diameter = p.diameter.distribution();
    let material = Material {
        density_kg_m3: p.density,
        youngs_modulus_pa: p.youngs_modulus,
        poisson_ratio: p.poisson_ratio,
        restitution: p.restitution,
        friction: p.friction,
    };
    let insertion = p.insert.as_ref().map(|ins| Insertion {
        min_m: ins.region.min,
        max_m: ins.region.max,
        count: ins.count as usize,
        seed: ins.seed,
        wave_height_m: ins.wave_height,
    });
    let placed = p
        .place
        .iter()
        .map(|pl| PlacedParticle {
            position_m: pl.position,
            velocity_m_s: pl.velocity,
            angular_velocity_rad_s: pl.angular_velocity,
            diameter_m: pl.diameter.unwrap_or(diameter.min_m()),
            fixed: pl.fixed,
        })
        .collect();
    let mut scene = ParticleScene {
        materials: vec![material],
        diameter,
        insertion,
        placed,
        skin_m: p.skin.unwrap_or(DEFAULT_SKIN_DIAMETERS * diameter.max_m()),
        lubrication: None,
    };
    if p.lubrication == LubricationKind::Normal {
        let d_min = smallest_diameter_m(&scene);
        scene.lubrication = Some(LubricationScene {
            cutoff_cells: p
                .lubrication_cutoff_cells
                .unwrap_or(DEFAULT_LUBRICATION_CUTOFF_CELLS),
            roughness_m: p
                .lubrication_roughness
                .unwrap_or(DEFAULT_LUBRICATION_ROUGHNESS_DIAMETERS * d_min),
        });
    }
    scene
}

/// The lubrication roughness must lie below the cutoff, which needs the lattice spacing.
fn lubrication_lengths(
    p: Option<&ParticleScene>,
    fluid: Option<&FluidScene>,
    map: &SourceMap<'_>,
    issues: &mut Vec<Issue>,
) {
    let (Some(l), Some(f)) = (p.and_then(|p| p.lubrication), fluid) else {
        return;
    };
    let cutoff_m = l.cutoff_cells * f.units.dx_m;
    if l.roughness_m >= cutoff_m {
        issues.push(map.issue(
            "particles.lubrication_roughness",
            Some(format!("{}", l.roughness_m)),
            format!(
                "must be below the cutoff, {} cells = {cutoff_m:.3e} m (allowed 0 < roughness < cutoff)",
                l.cutoff_cells
            ),
        ));
    }
}

/// The smallest grain of a scene (m): it sets both the Rayleigh time and `cells_per_diameter`.
/// The table's diameters count when grains are inserted or none is placed (a fork's grains are
/// its parent's); otherwise only the placed grains exist.
pub(crate) fn smallest_diameter_m(p: &ParticleScene) -> f64 {
    let placed_min = p
        .placed
        .iter()
        .map(|q| q.diameter_m)
        .fold(f64::INFINITY, f64::min);
    if p.insertion.is_some() || p.placed.is_empty() {
        p.diameter.min_m().min(placed_min)
    } else {
        placed_min
    }
}

/// The default reference probe: in clear fluid above a bed or a column, away from the walls:
/// the domain's centre moved 0.4 of the domain's extent against gravity along gravity's main
/// axis (10 % of the height below the top of a tank with gravity along -y); the centre without
/// gravity.
pub fn default_reference_probe_m(size_m: [f64; 3], gravity_m_s2: [f64; 3]) -> [f64; 3] {
    let mut p = size_m.map(|l| 0.5 * l);
    let axis = (0..3)
        .max_by(|&a, &b| gravity_m_s2[a].abs().total_cmp(&gravity_m_s2[b].abs()))
        .unwrap_or(1);
    let g = gravity_m_s2[axis];
    if g != 0.0 {
        p[axis] -= 0.4 * size_m[axis] * g.signum();
    }
    p
}

/// `[fluid]` with its units and grid; None when the resolution or the time scale is missing
/// (reported by validation) or `cells_per_diameter` has no grain to refer to.
fn fluid_scene(
    f: &FluidSpec,
    dom: &DomainSpec,
    d_min: Option<f64>,
    map: &SourceMap<'_>,
    issues: &mut Vec<Issue>,
) -> Option<FluidScene> {
    let dx_m = lattice_spacing(f, d_min, map, issues)?;
    let units = match f.time_scale()? {
        TimeScale::Tau(tau) => FluidUnits::from_tau(dx_m, f.density, f.viscosity, tau),
        TimeScale::MaxVelocity(u) => FluidUnits::from_max_velocity(
            dx_m,
            f.density,
            f.viscosity,
            u,
            f.lattice_speed.unwrap_or(DEFAULT_LATTICE_SPEED),
        ),
    };
    let grid = grid(dom, &units, map, issues);
    if units.tau <= 0.5 {
        issues.push(map.issue(
            "fluid",
            None,
            format!("derived tau = {} must exceed 0.5", units.tau),
        ));
    }
    Some(FluidScene {
        units,
        grid,
        collision: match f.collision {
            CollisionKind::Bgk => Collision::Bgk,
            CollisionKind::Trt => Collision::Trt {
                magic: f.trt_magic.unwrap_or(DEFAULT_TRT_MAGIC),
            },
        },
        precision: f.precision,
        probes_m: f.probes.clone(),
        reference_probe_m: f
            .reference_probe
            .unwrap_or_else(|| default_reference_probe_m(dom.size, dom.gravity)),
        body_force_n_m3: f.body_force,
        solid_fraction: match f.solid_fraction {
            SolidFractionKind::Cells => SolidFraction::Cells {
                subsamples: f.subsamples.unwrap_or(DEFAULT_SUBSAMPLES),
            },
            SolidFractionKind::Analytic => SolidFraction::Analytic,
        },
        b_weight: f.b_weight,
        max_velocity_m_s: f.max_velocity,
    })
}

/// dx (m): `cell_size`, or the smallest grain over `cells_per_diameter`.
fn lattice_spacing(
    f: &FluidSpec,
    d_min: Option<f64>,
    map: &SourceMap<'_>,
    issues: &mut Vec<Issue>,
) -> Option<f64> {
    match f.resolution()? {
        Resolution::CellSize(dx) => Some(dx),
        Resolution::CellsPerDiameter(n) => match d_min {
            Some(d) => Some(d / n),
            None => {
                issues.push(map.issue(
                    "fluid.cells_per_diameter",
                    None,
                    "needs a [particles] table to take the diameter from; give `cell_size` (m) instead",
                ));
                None
            }
        },
    }
}

/// Cells per axis: each edge must be a whole number of cells, and the grid at most
/// [`MAX_CELLS`].
fn grid(
    dom: &DomainSpec,
    units: &FluidUnits,
    map: &SourceMap<'_>,
    issues: &mut Vec<Issue>,
) -> [usize; 3] {
    let mut grid = [0usize; 3];
    for (a, cells) in grid.iter_mut().enumerate() {
        let n = dom.size[a] / units.dx_m;
        let r = n.round();
        if r < 1.0 || (n - r).abs() > 1e-6 * n.max(1.0) {
            issues.push(map.issue(
                &format!("domain.size[{a}]"),
                Some(format!("{}", dom.size[a])),
                format!(
                    "is {n:.4} cells of dx = {:.6e} m; it must be a whole number of cells (change the size or the resolution)",
                    units.dx_m
                ),
            ));
        }
        *cells = r.max(1.0) as usize;
    }
    let total = grid.iter().fold(1.0f64, |acc, &n| acc * n as f64);
    if total > MAX_CELLS {
        issues.push(map.issue(
            "fluid",
            None,
            format!("the grid {grid:?} has {total:.3e} cells; at most {MAX_CELLS:e} are allowed (coarsen the resolution)"),
        ));
    }
    grid
}

/// The DEM step for grains whose smallest diameter is `d_min`: with a fluid, the fluid step
/// over `dem_substeps` (`"auto"`: the fewest sub-steps that keep the DEM step within
/// [`AUTO_RAYLEIGH_FRACTION`] of the Rayleigh time); dry, `time_step`.
fn dem_timing(
    p: &ParticlesSpec,
    d_min: f64,
    fluid: Option<&FluidScene>,
    map: &SourceMap<'_>,
    issues: &mut Vec<Issue>,
) -> DemTiming {
    let t_r = rayleigh_time_s(0.5 * d_min, p.density, p.youngs_modulus, p.poisson_ratio);
    let Some(fl) = fluid else {
        let dt = match p.time_step {
            TimeStep::Auto => AUTO_RAYLEIGH_FRACTION * t_r,
            TimeStep::Seconds(t) => t,
        };
        return DemTiming {
            dt_s: dt,
            substeps: 1,
            rayleigh_time_s: t_r,
        };
    };
    let dt_f = fl.units.dt_s;
    if let TimeStep::Seconds(_) = p.time_step {
        issues.push(map.issue(
            "particles.time_step",
            None,
            "with a [fluid] the DEM step is the fluid step / `dem_substeps`; set `time_step = \"auto\"` or remove it",
        ));
    }
    let n = match p.dem_substeps {
        Substeps::Count(n) => n,
        Substeps::Auto => {
            let n = (dt_f / (AUTO_RAYLEIGH_FRACTION * t_r)).ceil().max(1.0);
            if n.is_nan() || n > MAX_AUTO_SUBSTEPS {
                issues.push(map.issue(
                    "particles.dem_substeps",
                    None,
                    format!("\"auto\" needs {n:.3e} DEM steps per fluid step (fluid dt {dt_f:.3e} s, Rayleigh time {t_r:.3e} s); at most {MAX_AUTO_SUBSTEPS:e}: shorten the fluid step"),
                ));
            }
            n.min(MAX_AUTO_SUBSTEPS) as u32
        }
    };
    DemTiming {
        dt_s: dt_f / n as f64,
        substeps: n,
        rayleigh_time_s: t_r,
    }
}

/// A wall with its normal made a unit vector (validation demands a non-zero one).
fn wall_scene(w: &WallSpec) -> Wall {
    let n =
        (w.normal[0] * w.normal[0] + w.normal[1] * w.normal[1] + w.normal[2] * w.normal[2]).sqrt();
    Wall {
        name: w.name.clone(),
        point_m: w.point,
        normal: [w.normal[0] / n, w.normal[1] / n, w.normal[2] / n],
        remove_at_s: w.remove_at,
        velocity_m_s: w.velocity,
    }
}
