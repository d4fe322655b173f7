//! [`Model`]: everything derived from the scene that does not evolve, in the units each kernel
//! works in: SI from the scene, lattice units for the fluid, SI for the DEM.

use super::state::{State, StateError};
use crate::coupling::CouplingParams;
use crate::dem::{DemDomain, DemParams};
use crate::lbm::{Fluid, FluidParams, Grid, StabilityLimits};
use crate::scene::Scene;
use crate::units::FluidUnits;
use nalgebra::Vector3;

/// The fluid part of a [`Model`]: fixed for the whole job.
#[derive(Clone, Debug)]
pub struct FluidModel {
    /// SI <-> lattice conversion.
    pub units: FluidUnits,
    /// The lattice.
    pub grid: Grid,
    /// Storage precision.
    pub precision: crate::lbm::Precision,
    /// Per-step parameters (lattice units).
    pub params: FluidParams,
    /// Guard limits.
    pub limits: StabilityLimits,
    /// Probe positions in lattice cell units (centres at i + 1/2).
    pub probes_lattice: Vec<[f64; 3]>,
    /// Probe positions (m), for labels.
    pub probes_m: Vec<[f64; 3]>,
    /// The clear-fluid reference probe, lattice cell units.
    pub reference_probe_lattice: [f64; 3],
    /// How far (cells, along each axis) a probe that grains cover looks for its nearest fluid
    /// node: one grain diameter.
    pub probe_search_cells: usize,
    /// IMB parameters (when particles are present).
    pub coupling: CouplingParams,
}

/// The particle part of a [`Model`].
#[derive(Clone, Debug)]
pub struct DemModel {
    /// DEM step parameters.
    pub params: DemParams,
    /// DEM steps per runner step (1 when dry; the sub-steps per fluid step otherwise).
    pub substeps: usize,
    /// Rayleigh time of the smallest grain (s).
    pub rayleigh_time_s: f64,
    /// Mean grain diameter (m).
    pub mean_diameter_m: f64,
}

/// Deposition control, in steps.
#[derive(Clone, Debug)]
pub struct DepositionModel {
    /// Kinetic energy (J) below which the packing counts as settled.
    pub settle_kinetic_energy_j: f64,
    /// Excess pore pressure (Pa) every probe must stay below in magnitude, when given.
    pub settle_pore_pressure_pa: Option<f64>,
    /// Grains above this height (m) are removed after the first settling.
    pub trim_above_m: Option<f64>,
    /// Settling is not declared before this step (grains start at rest: KE = 0 at step 0).
    pub min_settle_steps: u64,
    /// The final settling lasts at most this many steps.
    pub final_settle_steps: u64,
}

/// The insertion of a fresh deposition, kept for its later waves.
#[derive(Clone, Debug)]
pub struct InsertionModel {
    /// Lower corner of the insertion region (m).
    pub min_m: [f64; 3],
    /// Upper corner (m).
    pub max_m: [f64; 3],
    /// Grain diameters.
    pub diameter: crate::scene::insert::Diameter,
    /// Largest diameter (m).
    pub d_max_m: f64,
    /// Mean grain volume (m^3).
    pub mean_volume_m3: f64,
    /// Grain density (kg/m^3).
    pub density_kg_m3: f64,
    /// Seed of the first wave (wave k uses seed + k).
    pub seed: u64,
    /// Grains to insert in all.
    pub count: usize,
    /// Height (m) of the layer each wave is poured into above the grains already there; `None`:
    /// up to the top of the region.
    pub wave_height_m: Option<f64>,
}
impl InsertionModel {
    /// Top (m) of the layer the wave poured above `floor_y_m` fills.
    pub(super) fn wave_top_m(&self, floor_y_m: f64) -> f64 {
        match self.wave_height_m {
            Some(h) => (floor_y_m.max(self.min_m[1]) + h).min(self.max_m[1]),
            None => self.max_m[1],
        }
    }
}

/// Everything derived from the scene that does not evolve: parameters of every kernel, in the
/// units each kernel works in. Built once per run; never checkpointed (it is re-derived from the
/// job, which the checkpoint carries).
#[derive(Clone, Debug)]
pub struct Model {
    /// Length of one runner step (s): the fluid step, or the DEM step when dry.
    pub dt_s: f64,
    /// The fluid, when the job has one.
    pub fluid: Option<FluidModel>,
    /// The particles, when the job has any.
    pub dem: Option<DemModel>,
    /// The DEM box.
    pub domain: DemDomain,
    /// Named walls to deactivate, with the step at which they go.
    pub wall_removals: Vec<(String, u64)>,
    /// Last step of the job.
    pub end_step: u64,
    /// Deposition stages, if this is a deposition.
    pub deposition: Option<DepositionModel>,
    /// Steps between stability checks of the fluid inside [`State::advance`] (`u64::MAX`:
    /// none; the runner sets that when its guard before every series row comes as often).
    pub guard_every: u64,
    /// Insertion of a fresh scene (None for forks and scenes without insertion).
    pub insertion: Option<InsertionModel>,
}

/// Steps that cover `t_s`: a time that is a whole number of steps up to round-off maps to
/// that step, any other time to the next one.
pub(super) fn ceil_steps(t_s: f64, dt_s: f64) -> u64 {
    let s = t_s / dt_s;
    // A time that is a whole number of steps up to round-off maps to that step.
    let r = s.round();
    if (s - r).abs() < 1e-9 * s.abs().max(1.0) {
        r.max(0.0) as u64
    } else {
        s.ceil().max(0.0) as u64
    }
}

impl Model {
    /// Derive every kernel parameter from the scene.
    pub fn from_scene(scene: &Scene) -> Result<Self, StateError> {
        let dt_s = scene.step_s().ok_or_else(|| {
            StateError::Scene(
                "the job has neither a fluid nor particles: nothing to simulate".into(),
            )
        })?;
        let dom = &scene.domain;
        let fluid = fluid_model(scene);
        let dem = dem_model(scene);
        let wall_removals = scene
            .walls
            .iter()
            .filter_map(|w| w.remove_at_s.map(|t| (w.name.clone(), ceil_steps(t, dt_s))))
            .collect();
        let end_step = ceil_steps(scene.end_time_s, dt_s).max(1);
        let deposition = deposition_model(scene, dt_s, end_step);
        Ok(Model {
            dt_s,
            fluid,
            dem,
            domain: DemDomain {
                size_m: dom.size_m,
                periodic: dom.periodic,
            },
            wall_removals,
            end_step,
            deposition,
            guard_every: 100,
            insertion: insertion_model(scene),
        })
    }

    /// Steps needed to cover `t_s` of simulated time.
    pub fn steps_for(&self, t_s: f64) -> u64 {
        ceil_steps(t_s, self.dt_s)
    }

    /// Steps the runner advances between looks at signals and the clock.
    pub fn chunk_steps(&self) -> u64 {
        if self.fluid.is_some() {
            1
        } else {
            200
        }
    }

    /// Memory the run will need (bytes): [`memory_parts`] of its lattice and grains.
    pub fn memory_estimate_bytes(&self, scene: &Scene) -> u64 {
        let n_particles = scene.particles.as_ref().map_or(0, |p| {
            p.insertion.as_ref().map_or(0, |i| i.count) + p.placed.len()
        }) as u64;
        let cpd = self
            .fluid
            .as_ref()
            .zip(self.dem.as_ref())
            .map(|(f, d)| d.mean_diameter_m / f.units.dx_m);
        memory_parts(
            self.fluid
                .as_ref()
                .map(|f| (f.grid.cells(), f.precision.bytes())),
            cpd,
            n_particles,
        )
        .total()
    }

    /// Speeds over `steps` runner steps in `wall_s` seconds, for progress and the summary.
    pub fn speed_summary(&self, steps: u64, wall_s: f64, state: &State) -> String {
        let wall_s = wall_s.max(1e-9);
        let mut parts = Vec::new();
        if let Some(f) = &self.fluid {
            parts.push(format!(
                "{:.1} MLUPS",
                steps as f64 * f.grid.cells() as f64 / wall_s / 1e6
            ));
        }
        if let (Some(d), Some(dem)) = (&self.dem, &state.dem) {
            let ps = steps as f64 * d.substeps as f64 * dem.particles.len() as f64 / wall_s;
            parts.push(format!("{:.2} M particle-steps/s", ps / 1e6));
        }
        parts.push(format!(
            "{:.3e} s simulated per wall second",
            steps as f64 * self.dt_s / wall_s
        ));
        parts.join(", ")
    }
}

/// The fluid's model: lattice, units, collision, guard limits, probes and IMB parameters.
fn fluid_model(scene: &Scene) -> Option<FluidModel> {
    use crate::scene::description as sd;
    let dom = &scene.domain;
    scene.fluid.as_ref().map(|f| {
        let u = f.units;
        let mut face_velocity = [[[0.0; 3]; 2]; 3];
        for (k, v) in dom.face_velocity_m_s.iter().enumerate() {
            for c in 0..3 {
                face_velocity[k / 2][k % 2][c] = u.velocity_to_lattice(v[c]);
            }
        }
        let collision = match f.collision {
            sd::Collision::Bgk => crate::lbm::Collision::Bgk,
            sd::Collision::Trt { magic } => crate::lbm::Collision::Trt { magic },
        };
        let params = FluidParams {
            tau: u.tau,
            collision,
            body_force: f.body_force_n_m3.map(|b| u.force_density_to_lattice(b)),
            face_velocity,
        };
        let st = &scene.stability;
        let limits = StabilityLimits {
            min_density: 1.0 - st.max_density_deviation,
            max_density: 1.0 + st.max_density_deviation,
            max_speed: st.max_lattice_mach * crate::units::CS2.sqrt(),
        };
        let precision = match f.precision {
            sd::Precision::F32 => crate::lbm::Precision::F32,
            sd::Precision::F64 => crate::lbm::Precision::F64,
            sd::Precision::F16 => crate::lbm::Precision::F16,
        };
        let method = match f.solid_fraction {
            sd::SolidFraction::Cells { subsamples } => {
                crate::coupling::SolidFractionMethod::CellDecomposition { subsamples }
            }
            sd::SolidFraction::Analytic => crate::coupling::SolidFractionMethod::Analytic,
        };
        let b_weight = match f.b_weight {
            sd::BWeight::Noble => crate::coupling::BWeight::NobleTorczynski,
            sd::BWeight::Eps => crate::coupling::BWeight::Epsilon,
        };
        FluidModel {
            units: u,
            grid: Grid {
                n: f.grid,
                periodic: dom.periodic,
            },
            precision,
            params,
            limits,
            probes_lattice: f.probes_m.iter().map(|p| p.map(|x| x / u.dx_m)).collect(),
            probes_m: f.probes_m.clone(),
            reference_probe_lattice: f.reference_probe_m.map(|x| x / u.dx_m),
            probe_search_cells: scene.particles.as_ref().map_or(1, |p| {
                (p.diameter.max_m() / u.dx_m).ceil().max(1.0) as usize
            }),
            coupling: CouplingParams {
                method,
                b_weight,
                tau: u.tau,
            },
        }
    })
}

/// The DEM's model: materials, step, gravity (buoyant with a fluid), sub-steps per fluid step.
fn dem_model(scene: &Scene) -> Option<DemModel> {
    let dom = &scene.domain;
    match (&scene.particles, &scene.dem) {
        (Some(p), Some(t)) => {
            let materials = p
                .materials
                .iter()
                .map(|m| crate::dem::Material {
                    density_kg_m3: m.density_kg_m3,
                    youngs_modulus_pa: m.youngs_modulus_pa,
                    poisson_ratio: m.poisson_ratio,
                    restitution: m.restitution,
                    friction: m.friction,
                })
                .collect();
            let d = &p.diameter;
            Some(DemModel {
                params: DemParams {
                    dt_s: t.dt_s,
                    gravity_m_s2: Vector3::from(dom.gravity_m_s2),
                    fluid_density_kg_m3: scene.fluid.as_ref().map_or(0.0, |f| f.units.rho_kg_m3),
                    materials,
                    skin_m: p.skin_m,
                    max_overlap_fraction: scene.stability.max_overlap_fraction,
                    lubrication: lubrication(scene),
                },
                substeps: if scene.fluid.is_some() {
                    t.substeps.max(1) as usize
                } else {
                    1
                },
                rayleigh_time_s: t.rayleigh_time_s,
                mean_diameter_m: 0.5 * (d.min_m() + d.max_m()),
            })
        }
        _ => None,
    }
}

/// The lubrication model in SI: the fluid's dynamic viscosity, the cutoff converted from
/// lattice spacings with the fluid's dx; `None` when off or dry (validation refuses it dry).
pub fn lubrication(scene: &Scene) -> Option<crate::dem::lubrication::Lubrication> {
    let l = scene.particles.as_ref()?.lubrication?;
    let u = scene.fluid.as_ref()?.units;
    Some(crate::dem::lubrication::Lubrication {
        viscosity_pa_s: u.dynamic_viscosity_pa_s(),
        cutoff_m: l.cutoff_cells * u.dx_m,
        min_gap_m: l.roughness_m,
    })
}

/// The deposition's settle criterion and stage lengths, in steps.
fn deposition_model(scene: &Scene, dt_s: f64, end_step: u64) -> Option<DepositionModel> {
    let dom = &scene.domain;
    scene.deposition.as_ref().map(|dep| {
        // Grains are inserted at rest, so KE = 0 at the start: settling cannot be declared
        // before they had time to fall through the insertion region, sqrt(2 h / g).
        let g = Vector3::from(dom.gravity_m_s2).norm().max(1e-12);
        let h = scene
            .particles
            .as_ref()
            .and_then(|p| p.insertion.as_ref())
            .map_or(dom.size_m[1], |i| i.max_m[1] - i.min_m[1] + i.min_m[1]);
        let fall_s = (2.0 * h / g).sqrt();
        DepositionModel {
            // Without a kinetic-energy threshold a trim waits for the end time, unless the
            // pore pressure is the criterion.
            settle_kinetic_energy_j: dep.settle_kinetic_energy_j.unwrap_or(
                if dep.settle_pore_pressure_pa.is_some() {
                    f64::INFINITY
                } else {
                    0.0
                },
            ),
            settle_pore_pressure_pa: dep.settle_pore_pressure_pa,
            trim_above_m: dep.trim_above_m,
            min_settle_steps: ceil_steps(fall_s, dt_s).min(end_step),
            final_settle_steps: (end_step / 4).max(1),
        }
    })
}

/// The insertion of a fresh scene, kept for a deposition's later waves (none for a fork).
fn insertion_model(scene: &Scene) -> Option<InsertionModel> {
    (!scene.forked)
        .then(|| {
            scene.particles.as_ref().and_then(|p| {
                p.insertion.as_ref().map(|i| {
                    use crate::scene::description::DiameterDistribution as DD;
                    InsertionModel {
                        min_m: i.min_m,
                        max_m: i.max_m,
                        diameter: match p.diameter {
                            DD::Mono(d) => crate::scene::insert::Diameter::Mono(d),
                            DD::Uniform { min, max } => crate::scene::insert::Diameter::Uniform {
                                min_m: min,
                                max_m: max,
                            },
                        },
                        d_max_m: p.diameter.max_m(),
                        mean_volume_m3: p.diameter.mean_volume_m3(),
                        density_kg_m3: p.materials.first().map_or(2500.0, |m| m.density_kg_m3),
                        seed: i.seed,
                        count: i.count,
                        wave_height_m: i.wave_height_m,
                    }
                })
            })
        })
        .flatten()
}

/// Bytes per particle: ~40 f64 of state (position, velocity, angular velocity, orientation,
/// force, torque, hydrodynamic force and torque held over sub-steps, radius, mass, inertia,
/// displacement since the fork) plus id and material.
pub const BYTES_PER_PARTICLE: u64 = 40 * 8 + 16;
/// Bytes per contact: two ids, a tangential spring (3 f64), a flag, padding.
pub const BYTES_PER_CONTACT: u64 = 48;
/// Contacts per particle held in the list, coordination ~6 doubled for the Verlet skin.
pub const CONTACTS_PER_PARTICLE: u64 = 12;
/// Verlet neighbour list entries per particle (u32 each).
pub const NEIGHBOURS_PER_PARTICLE: u64 = 24;
/// Bytes per covered-cell entry of the coupling (`lbm::PartialSolid`), counting one covered
/// cell per entry (a bound: a cell holds at least one entry): per entry the particle (u32), B
/// (f64), u_s (3 f64) and the build's solid fraction (f64); per cell its index and entry start
/// (u32 each), B_n and V (4 f64) and the step's moments (4 f64). Then the kept layout of the
/// linear estimate (`coupling::layout`), counted at one layout entry per entry (its skin adds
/// ((R_eff + 1/2 + s) / (R_eff + 1/2))^3 - 1 of them, 7 % at 20 cells per diameter): per entry
/// the grown build's particle, B and u_s, the x shift (a periodic x only) and the sweep's kept
/// entry (its index and solid fraction, 16 bytes aligned); per cell the grown build's index,
/// start, B_n and V, the cell's centre (3 f64) and the sweep's covered cell (2 u32).
pub const BYTES_PER_COVERED_ENTRY: u64 =
    (4 + 8 + 24 + 8) + (2 * 4 + 32 + 32) + (4 + 8 + 24 + 8 + 16) + (2 * 4 + 32 + 24 + 8);
/// Working buffers of the runner, the outputs and the thread pools, beyond the state.
pub const BUFFER_BYTES: u64 = 64 << 20;

/// What a run holds in memory, by part (bytes). The lattice holds only its distributions
/// (density and velocity are computed where they are needed, never stored per cell); the
/// fields that only covered cells need (B, u_s, the momentum exchange) are stored for the
/// covered cells alone.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct MemoryParts {
    /// 19 distributions per cell, with the kernel's padding between directions.
    pub distributions: u64,
    /// The coupling's covered-cell entries: about a sphere of diameter d + 2 cells per grain.
    pub covered_cells: u64,
    /// Particle state, neighbour list and contacts with their springs.
    pub particles: u64,
    /// [`BUFFER_BYTES`].
    pub buffers: u64,
}

impl MemoryParts {
    /// Sum of the parts.
    pub fn total(&self) -> u64 {
        self.distributions
            .saturating_add(self.covered_cells)
            .saturating_add(self.particles)
            .saturating_add(self.buffers)
    }
}

/// The memory of a run with this lattice (cells and bytes per value), grains of
/// `cells_per_diameter` cells (coupled runs) and `particles` grains.
pub fn memory_parts(
    lattice: Option<(usize, usize)>,
    cells_per_diameter: Option<f64>,
    particles: u64,
) -> MemoryParts {
    let distributions = lattice.map_or(0, |(cells, bytes)| Fluid::memory_bytes_for(cells, bytes));
    let covered_cells = cells_per_diameter.map_or(0, |c| {
        // The cells a sphere of c cells in diameter touches: a sphere of c + 2 cells.
        let per_grain = std::f64::consts::PI / 6.0 * (c + 2.0).powi(3);
        (particles as f64 * per_grain * BYTES_PER_COVERED_ENTRY as f64) as u64
    });
    let per_particle = BYTES_PER_PARTICLE
        + 4 * NEIGHBOURS_PER_PARTICLE
        + CONTACTS_PER_PARTICLE * BYTES_PER_CONTACT;
    MemoryParts {
        distributions,
        covered_cells,
        particles: particles.saturating_mul(per_particle),
        buffers: BUFFER_BYTES,
    }
}
