//! `State`: everything that evolves, in one place, so that a checkpoint and the state hash
//! cover exactly the same data.
//!
//! The fluid (when the job has one), the particles with their contacts and walls (when it has
//! any), the clock, the deposition stage and the observers' reference data. Derived structures
//! (neighbour lists, the partially-saturated cell set, scratch buffers) are not state: they are
//! rebuilt from the state and, by construction of the kernels, never change a result.

use serde::{Deserialize, Serialize};

/// Simulated time bookkeeping.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Clock {
    /// Steps done in this job: fluid steps when there is a fluid, DEM steps otherwise.
    pub step: u64,
    /// Length of one step (s). Time is `step * dt_s`, never accumulated, so it does not drift.
    pub dt_s: f64,
    /// Simulated time along the whole lineage before this job started (s): a fork restarts its
    /// own time at 0 (DESIGN §3) but records where its parent ended.
    pub lineage_offset_s: f64,
}

impl Clock {
    /// Simulated time of this job (s).
    pub fn time_s(&self) -> f64 {
        self.step as f64 * self.dt_s
    }
    /// Simulated time along the whole lineage (s).
    pub fn lineage_time_s(&self) -> f64 {
        self.lineage_offset_s + self.time_s()
    }
}

/// Stage of a job: a deposition settles, trims and settles again; other jobs just run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Stage {
    /// A plain run to the end time.
    Run,
    /// Deposition: first settling, until the kinetic-energy criterion (or the end time).
    Settle,
    /// Deposition: settling again after the grains above `trim_above` were removed.
    FinalSettle {
        /// Step at which the trim happened.
        trimmed_at_step: u64,
    },
    /// Finished.
    Done,
}

/// Reference data of the observers, kept across resumes.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ObserverState {
    /// Particle positions at the start of this job (m), by particle slot, for xy-displacement.
    pub reference_pos_m: Vec<[f64; 3]>,
    /// Fluid mass at the start of this job (lattice units), for the mass drift.
    pub initial_fluid_mass: Option<f64>,
}

use crate::coupling::{Coupling, CouplingParams};
use crate::dem::{Dem, DemDomain, DemParams, Particles, Wall};
use crate::lbm::{Fluid, FluidParams, Grid, PartialSolid, StabilityLimits};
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
    /// Grains above this height (m) are removed after the first settling.
    pub trim_above_m: Option<f64>,
    /// Settling is not declared before this step (grains start at rest: KE = 0 at step 0).
    pub min_settle_steps: u64,
    /// The final settling lasts at most this many steps.
    pub final_settle_steps: u64,
}

/// Grains still to be poured in a deposition (random sequential insertion stalls near a solid
/// fraction of 0.38, so a column denser than that is poured in waves, each into the free space
/// above the grains already there, as LIGGGHTS' `fix pour` does).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PendingInsert {
    /// Grains not yet inserted.
    pub remaining: usize,
    /// Waves inserted so far.
    pub waves: u32,
    /// The next wave is not inserted before this step (the previous one must have fallen).
    pub next_wave_step: u64,
    /// Id of the next grain.
    pub next_id: u64,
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
    fn wave_top_m(&self, floor_y_m: f64) -> f64 {
        match self.wave_height_m {
            Some(h) => (floor_y_m.max(self.min_m[1]) + h).min(self.max_m[1]),
            None => self.max_m[1],
        }
    }
}

/// Solid fraction a wave fills its region to: below the random-sequential-addition stall (0.38)
/// so that insertion always succeeds quickly.
pub const WAVE_SOLID_FRACTION: f64 = 0.30;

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
    /// Steps between stability checks of the fluid.
    pub guard_every: u64,
    /// Insertion of a fresh scene (None for forks and scenes without insertion).
    pub insertion: Option<InsertionModel>,
}

/// Everything that evolves.
pub struct State {
    /// Steps and time.
    pub clock: Clock,
    /// Stage of the job.
    pub stage: Stage,
    /// The particles, contacts and walls (None in a fluid-only job).
    pub dem: Option<Dem>,
    /// The fluid (None in a dry job: no lattice exists).
    pub fluid: Option<Fluid>,
    /// Observers' reference data.
    pub observers: ObserverState,
    /// The checkpoint this job was forked from, if any (written into every checkpoint header).
    pub lineage: Option<crate::checkpoint::Lineage>,
    /// Grains still to be poured (depositions).
    pub pending: Option<PendingInsert>,
    /// Settling of a deposition is judged from this step on (after the last wave).
    pub settle_from_step: u64,
    // Derived scratch (not state).
    coupling: Coupling,
    psm: PartialSolid,
    stage_changed: bool,
}

/// Errors while building or restoring a state.
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    /// The scene cannot be built (insertion does not fit, bad sizes).
    #[error("{0}")]
    Scene(String),
    /// A checkpoint does not hold what this job needs.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
}

/// A run stopped by the guards.
#[derive(Debug, thiserror::Error)]
pub enum Unstable {
    /// Fluid guard.
    #[error("{0}")]
    Fluid(#[from] crate::lbm::Instability),
    /// DEM guard.
    #[error("{0}")]
    Dem(#[from] crate::dem::DemError),
}

/// Fluid state metadata stored next to the raw distributions in a checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct FluidMeta {
    grid: Grid,
    precision: crate::lbm::Precision,
    steps_done: u64,
    obstacles: Option<Vec<bool>>,
}

/// Checkpoint section names (one per state component).
mod section {
    pub const CLOCK: &str = "clock";
    pub const STAGE: &str = "stage";
    pub const OBSERVERS: &str = "observers";
    pub const LINEAGE: &str = "lineage";
    pub const DEPOSITION: &str = "deposition";
    pub const DEM: &str = "dem";
    pub const FLUID_META: &str = "fluid_meta";
    pub const FLUID_F32: &str = "fluid_f32";
    pub const FLUID_F64: &str = "fluid_f64";
}

fn ceil_steps(t_s: f64, dt_s: f64) -> u64 {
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
        use crate::scene::description as sd;
        let dt_s = scene.step_s().ok_or_else(|| {
            StateError::Scene(
                "the job has neither a fluid nor particles: nothing to simulate".into(),
            )
        })?;
        let dom = &scene.domain;
        let fluid = scene.fluid.as_ref().map(|f| {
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
                coupling: CouplingParams {
                    method,
                    b_weight,
                    tau: u.tau,
                },
            }
        });
        let dem = match (&scene.particles, &scene.dem) {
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
                        fluid_density_kg_m3: scene
                            .fluid
                            .as_ref()
                            .map_or(0.0, |f| f.units.rho_kg_m3),
                        materials,
                        skin_m: p.skin_m,
                        max_overlap_fraction: scene.stability.max_overlap_fraction,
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
        };
        let wall_removals = scene
            .walls
            .iter()
            .filter_map(|w| w.remove_at_s.map(|t| (w.name.clone(), ceil_steps(t, dt_s))))
            .collect();
        let end_step = ceil_steps(scene.end_time_s, dt_s).max(1);
        let deposition = scene.deposition.as_ref().map(|dep| {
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
                settle_kinetic_energy_j: dep.settle_kinetic_energy_j.unwrap_or(0.0),
                trim_above_m: dep.trim_above_m,
                min_settle_steps: ceil_steps(fall_s, dt_s).min(end_step),
                final_settle_steps: (end_step / 4).max(1),
            }
        });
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
            insertion: (!scene.forked)
                .then(|| {
                    scene.particles.as_ref().and_then(|p| {
                        p.insertion.as_ref().map(|i| {
                            use crate::scene::description::DiameterDistribution as DD;
                            InsertionModel {
                                min_m: i.min_m,
                                max_m: i.max_m,
                                diameter: match p.diameter {
                                    DD::Mono(d) => crate::scene::insert::Diameter::Mono(d),
                                    DD::Uniform { min, max } => {
                                        crate::scene::insert::Diameter::Uniform {
                                            min_m: min,
                                            max_m: max,
                                        }
                                    }
                                },
                                d_max_m: p.diameter.max_m(),
                                mean_volume_m3: p.diameter.mean_volume_m3(),
                                density_kg_m3: p
                                    .materials
                                    .first()
                                    .map_or(2500.0, |m| m.density_kg_m3),
                                seed: i.seed,
                                count: i.count,
                                wave_height_m: i.wave_height_m,
                            }
                        })
                    })
                })
                .flatten(),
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

    /// Memory the run will need (bytes): lattice, particles, contacts and buffers.
    pub fn memory_estimate_bytes(&self, scene: &Scene) -> u64 {
        let fluid = self
            .fluid
            .as_ref()
            .map_or(0, |f| Fluid::memory_bytes(&f.grid, f.precision));
        let n_particles = scene.particles.as_ref().map_or(0, |p| {
            p.insertion.as_ref().map_or(0, |i| i.count) + p.placed.len()
        }) as u64;
        // ~30 f64 per particle in the SoA, ~8 neighbour pairs of ~40 bytes, wall springs.
        let dem = n_particles * (30 * 8 + 8 * 40 + 6 * 24);
        // Partially saturated cells: about (d + 2)^3 cells per particle, ~64 bytes per entry.
        let psm = self
            .fluid
            .as_ref()
            .zip(self.dem.as_ref())
            .map_or(0, |(f, d)| {
                let c = d.mean_diameter_m / f.units.dx_m + 2.0;
                (n_particles as f64 * c * c * c * 64.0) as u64
            });
        fluid + dem + psm + (64 << 20)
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

/// Insert one wave of at most `count` grains into the insertion region above `floor_y_m`,
/// filled to [`WAVE_SOLID_FRACTION`]. Returns the grains and how many are left for later waves.
fn insert_wave(
    im: &InsertionModel,
    floor_y_m: f64,
    count: usize,
    wave: u32,
    first_id: u64,
    model: &Model,
    walls: &[Wall],
) -> Result<(Particles, usize), StateError> {
    let mut min = im.min_m;
    min[1] = floor_y_m.max(im.min_m[1]);
    let mut max = im.max_m;
    max[1] = im.wave_top_m(floor_y_m);
    let vol: f64 = (0..3).map(|a| (max[a] - min[a]).max(0.0)).product();
    let cap = (WAVE_SOLID_FRACTION * vol / im.mean_volume_m3).floor() as usize;
    let n = count.min(cap);
    if n == 0 || max[1] - min[1] < 1.5 * im.d_max_m {
        return Ok((Particles::default(), count));
    }
    let spec = crate::scene::insert::InsertSpec {
        count: n,
        diameter: im.diameter,
        region_min_m: Vector3::from(min),
        region_max_m: Vector3::from(max),
        density_kg_m3: im.density_kg_m3,
        material: 0,
        seed: im.seed.wrapping_add(wave as u64),
        first_id,
        max_attempts_per_grain: 10_000,
    };
    let p = crate::scene::insert::insert_random(&spec, &model.domain, walls)
        .map_err(|e| StateError::Scene(e.to_string()))?;
    Ok((p, count - n))
}

/// Time for a wave to fall through the region above `floor_y_m` under gravity, sqrt(2 h / g).
fn wave_fall_time_s(im: &InsertionModel, floor_y_m: f64, model: &Model) -> f64 {
    let g = model
        .dem
        .as_ref()
        .map_or(9.81, |d| d.params.gravity_m_s2.norm())
        .max(1e-9);
    let h = (im.wave_top_m(floor_y_m) - floor_y_m.max(im.min_m[1])).max(0.0);
    (2.0 * h / g).sqrt()
}

fn scene_walls(scene: &Scene) -> Vec<Wall> {
    scene
        .walls
        .iter()
        .map(|w| Wall {
            name: w.name.clone(),
            point: Vector3::from(w.point_m),
            normal: Vector3::from(w.normal).normalize(),
            velocity: Vector3::from(w.velocity_m_s),
            active: true,
            material: 0,
        })
        .collect()
}

impl State {
    fn assemble(
        clock: Clock,
        stage: Stage,
        dem: Option<Dem>,
        fluid: Option<Fluid>,
        observers: ObserverState,
    ) -> Self {
        Self {
            clock,
            stage,
            dem,
            fluid,
            observers,
            lineage: None,
            pending: None,
            settle_from_step: 0,
            coupling: Coupling::new(),
            psm: PartialSolid::new(),
            stage_changed: false,
        }
    }

    /// A fresh state from the scene: grains inserted and placed, fluid at rest.
    pub fn from_scene(scene: &Scene, model: &Model) -> Result<Self, StateError> {
        let dem = match (&scene.particles, &model.dem) {
            (Some(p), Some(_)) => {
                let walls = scene_walls(scene);
                let mut particles = Particles::default();
                let density = p.materials.first().map_or(2500.0, |m| m.density_kg_m3);
                let probe_dem = Dem::new(model.domain, Particles::default(), walls.clone());
                let mut pending = None;
                if let Some(im) = &model.insertion {
                    let (wave, left) =
                        insert_wave(im, im.min_m[1], im.count, 0, 0, model, &probe_dem.walls)?;
                    if wave.is_empty() && im.count > 0 {
                        return Err(StateError::Scene(format!(
                            "particles.insert: the region (y {:.4e} to {:.4e} m) has no room for one wave of grains of diameter {:.3e} m: its free height must be at least 1.5 diameters and its volume must hold a grain at a solid fraction of {WAVE_SOLID_FRACTION}",
                            im.min_m[1], im.wave_top_m(im.min_m[1]), im.d_max_m
                        )));
                    }
                    if left > 0 && model.deposition.is_none() {
                        return Err(StateError::Scene(format!(
                            "particles.insert: {} grains need several waves (the first holds {}); later waves are poured only by a deposition: set `time.settle_kinetic_energy` or `particles.insert.trim_above`, or enlarge the region",
                            im.count,
                            wave.len()
                        )));
                    }
                    if left > 0 {
                        pending = Some(PendingInsert {
                            remaining: left,
                            waves: 1,
                            next_wave_step: ceil_steps(
                                wave_fall_time_s(im, im.min_m[1], model),
                                model.dt_s,
                            ),
                            next_id: wave.len() as u64,
                        });
                    }
                    particles = wave;
                }
                let _ = density;
                let first_id = particles.id.iter().max().map_or(0, |m| m + 1);
                for (next_id, pl) in (first_id..).zip(p.placed.iter()) {
                    particles.push_sphere(
                        next_id,
                        Vector3::from(pl.position_m),
                        0.5 * pl.diameter_m,
                        density,
                        0,
                    );
                    let k = particles.len() - 1;
                    particles.vel[k] = Vector3::from(pl.velocity_m_s);
                    particles.omega[k] = Vector3::from(pl.angular_velocity_rad_s);
                    particles.fixed[k] = pl.fixed;
                }
                Some((Dem::new(model.domain, particles, walls), pending))
            }
            _ => None,
        };
        let (dem, pending) = match dem {
            Some((d, p)) => (Some(d), p),
            None => (None, None),
        };
        let fluid = match &model.fluid {
            Some(f) => Some(
                Fluid::new(f.grid, f.precision).map_err(|e| StateError::Scene(e.to_string()))?,
            ),
            None => None,
        };
        let clock = Clock {
            step: 0,
            dt_s: model.dt_s,
            lineage_offset_s: 0.0,
        };
        let stage = if model.deposition.is_some() {
            Stage::Settle
        } else {
            Stage::Run
        };
        let mut s = Self::assemble(clock, stage, dem, fluid, ObserverState::default());
        s.pending = pending;
        s.reset_observers();
        s.apply_wall_removals(model);
        Ok(s)
    }

    /// Fork a parent's state into this job (DESIGN §3, issue 2 item 7): time restarts at 0,
    /// materials come from this job, named walls are replaced by this job's, a fluid at rest fills
    /// the tank around the particles when this job adds one.
    pub fn fork(parent: State, scene: &Scene, model: &Model) -> Result<Self, StateError> {
        let lineage_offset_s = parent.clock.lineage_time_s();
        let mut dem = parent.dem;
        if let (Some(d), Some(_)) = (dem.as_mut(), &model.dem) {
            if d.domain != model.domain {
                return Err(StateError::Scene(format!(
                    "the fork's domain {:?} differs from the parent's {:?}; a fork may not change the domain",
                    model.domain, d.domain
                )));
            }
            // This job's [[walls]] are the user walls: update those named alike, add new ones,
            // deactivate parent user walls this job does not name.
            let faces = ["x-", "x+", "y-", "y+", "z-", "z+"];
            let new_walls = scene_walls(scene);
            for w in d
                .walls
                .iter_mut()
                .filter(|w| !faces.contains(&w.name.as_str()))
            {
                if !new_walls.iter().any(|n| n.name == w.name) {
                    w.active = false;
                }
            }
            for nw in new_walls {
                match d.wall_index(&nw.name) {
                    Some(k) => d.walls[k] = nw,
                    None => d.add_wall(nw),
                }
            }
            d.invalidate_neighbours();
        } else if model.dem.is_some() {
            return Err(StateError::Scene(
                "the job has particles but its parent has none".into(),
            ));
        }
        let fluid = match (&model.fluid, parent.fluid) {
            (Some(fm), Some(pf)) => {
                if *pf.grid() != fm.grid || pf.precision() != fm.precision {
                    return Err(StateError::Scene(format!(
                        "the fork's lattice {:?} ({:?}) differs from the parent's {:?} ({:?}); a fork may not change the lattice",
                        fm.grid.n,
                        fm.precision,
                        pf.grid().n,
                        pf.precision()
                    )));
                }
                Some(pf)
            }
            (Some(fm), None) => Some(
                Fluid::new(fm.grid, fm.precision).map_err(|e| StateError::Scene(e.to_string()))?,
            ),
            (None, _) => None,
        };
        let clock = Clock {
            step: 0,
            dt_s: model.dt_s,
            lineage_offset_s,
        };
        let stage = if model.deposition.is_some() {
            Stage::Settle
        } else {
            Stage::Run
        };
        let mut s = Self::assemble(clock, stage, dem, fluid, ObserverState::default());
        s.reset_observers();
        s.apply_wall_removals(model);
        Ok(s)
    }

    fn reset_observers(&mut self) {
        self.observers.reference_pos_m = self.dem.as_ref().map_or(Vec::new(), |d| {
            d.particles.pos.iter().map(|p| [p.x, p.y, p.z]).collect()
        });
        self.observers.initial_fluid_mass = self.fluid.as_ref().map(|f| f.total_mass());
    }

    fn apply_wall_removals(&mut self, model: &Model) {
        let Some(d) = self.dem.as_mut() else { return };
        for (name, at) in &model.wall_removals {
            if self.clock.step >= *at {
                if let Some(k) = d.wall_index(name) {
                    if d.walls[k].active {
                        d.walls[k].active = false;
                        d.invalidate_neighbours();
                        tracing::info!(
                            "wall '{name}' removed at step {} (t = {:.6} s)",
                            self.clock.step,
                            self.clock.time_s()
                        );
                    }
                }
            }
        }
    }

    /// The next step at which a wall is removed (the runner stops there in dry runs).
    pub fn next_wall_removal(&self, model: &Model) -> Option<u64> {
        model
            .wall_removals
            .iter()
            .map(|(_, s)| *s)
            .filter(|s| *s > self.clock.step)
            .min()
    }

    /// Advance `n` runner steps: coupled (IMB, fluid, DEM sub-steps), fluid-only or dry.
    pub fn advance(&mut self, model: &Model, n: u64) -> Result<(), Unstable> {
        match (&model.fluid, &model.dem) {
            (Some(fm), Some(dm)) => {
                for _ in 0..n {
                    self.apply_wall_removals(model);
                    let (Some(fluid), Some(dem)) = (self.fluid.as_mut(), self.dem.as_mut()) else {
                        break;
                    };
                    let p = &mut dem.particles;
                    self.coupling.build(
                        fm.grid.n,
                        fm.grid.periodic,
                        &fm.units,
                        &fm.coupling,
                        &p.pos,
                        &p.vel,
                        &p.omega,
                        &p.radius,
                        &mut self.psm,
                    );
                    fluid.step(&fm.params, &mut self.psm);
                    self.coupling.forces(
                        &self.psm,
                        &fm.units,
                        &p.pos,
                        fm.grid.n,
                        fm.grid.periodic,
                        &mut p.force_ext,
                        &mut p.torque_ext,
                    );
                    dem.step(&dm.params, dm.substeps)?;
                    self.clock.step += 1;
                    if self.clock.step.is_multiple_of(model.guard_every) {
                        fluid.check_stability(&fm.params, &fm.limits)?;
                    }
                }
            }
            (Some(fm), None) => {
                let fluid = self
                    .fluid
                    .as_mut()
                    .expect("fluid model without fluid state");
                for _ in 0..n {
                    fluid.step(&fm.params, &mut self.psm);
                    self.clock.step += 1;
                    if self.clock.step.is_multiple_of(model.guard_every) {
                        fluid.check_stability(&fm.params, &fm.limits)?;
                    }
                }
            }
            (None, Some(dm)) => {
                let mut left = n;
                while left > 0 {
                    self.apply_wall_removals(model);
                    let until = self
                        .next_wall_removal(model)
                        .map_or(left, |s| (s - self.clock.step).min(left));
                    let dem = self.dem.as_mut().expect("DEM model without particles");
                    dem.step(&dm.params, until as usize)?;
                    self.clock.step += until;
                    left -= until;
                }
            }
            (None, None) => {}
        }
        Ok(())
    }

    /// Deposition stages: after the first settling trim the grains above `trim_above`, then
    /// settle again; a plain run is done at its end step.
    pub fn apply_stage_transitions(&mut self, model: &Model, check_every: u64) {
        self.stage_changed = false;
        let step = self.clock.step;
        match (self.stage, &model.deposition) {
            (Stage::Run, _) => {
                if step >= model.end_step {
                    self.stage = Stage::Done;
                }
            }
            (Stage::Settle, Some(_)) if self.pending.is_some() => {
                let pend = self.pending.clone().expect("checked");
                if step >= pend.next_wave_step && step.is_multiple_of(check_every) {
                    if let (Some(im), Some(d)) = (&model.insertion, self.dem.as_mut()) {
                        // Pour the next wave into the free space above the grains already there.
                        let top = d
                            .particles
                            .pos
                            .iter()
                            .zip(&d.particles.radius)
                            .map(|(p, r)| p.y + r)
                            .fold(im.min_m[1], f64::max);
                        let floor = top + 0.5 * im.d_max_m;
                        let walls = d.walls.clone();
                        match insert_wave(
                            im,
                            floor,
                            pend.remaining,
                            pend.waves,
                            pend.next_id,
                            model,
                            &walls,
                        ) {
                            Ok((_, left)) if left == pend.remaining => {
                                // Nothing fitted above the grains already there: the region is
                                // full. Stop pouring and say so (never a silently short column).
                                tracing::warn!(
                                    "deposition: no room left in the insertion region above y = {:.2} mm: {left} grains not poured",
                                    floor * 1e3
                                );
                                self.pending = None;
                                self.settle_from_step = step;
                            }
                            Ok((wave, left)) => {
                                let n = wave.len();
                                if n > 0 {
                                    d.append_particles(wave);
                                }
                                tracing::info!(
                                    "deposition: wave {} poured {n} grains above y = {:.2} mm at t = {:.4} s; {left} to go",
                                    pend.waves + 1,
                                    floor * 1e3,
                                    self.clock.time_s()
                                );
                                let next_wave_step = step
                                    + ceil_steps(wave_fall_time_s(im, floor, model), model.dt_s)
                                        .max(check_every);
                                self.pending = (left > 0).then_some(PendingInsert {
                                    remaining: left,
                                    waves: pend.waves + 1,
                                    next_wave_step,
                                    next_id: pend.next_id + n as u64,
                                });
                                if left == 0 {
                                    // Settling is judged from here on.
                                    self.settle_from_step = step;
                                }
                                self.reset_observers();
                            }
                            Err(e) => {
                                tracing::warn!("deposition: pouring stopped: {e}");
                                self.pending = None;
                            }
                        }
                    }
                }
                if step >= model.end_step {
                    tracing::warn!(
                        "deposition: end time reached with {} grains not poured",
                        pend.remaining
                    );
                    self.pending = None;
                }
            }
            (Stage::Settle, Some(dep)) => {
                let settled = step
                    >= dep
                        .min_settle_steps
                        .max(self.settle_from_step + dep.min_settle_steps)
                    && step.is_multiple_of(check_every)
                    && self.kinetic_energy_j() < dep.settle_kinetic_energy_j;
                if settled || step >= model.end_step {
                    let mut removed = 0;
                    if let (Some(h), Some(d)) = (dep.trim_above_m, self.dem.as_mut()) {
                        let before = d.particles.len();
                        let ys: Vec<f64> = d.particles.pos.iter().map(|p| p.y).collect();
                        d.remove_particles(|k| ys[k] <= h);
                        removed = before - d.particles.len();
                        self.reset_observers();
                    }
                    tracing::info!(
                        "deposition: {} at t = {:.4} s (KE = {:.3e} J); trimmed {removed} grains above the trim height",
                        if settled { "settled" } else { "end time reached" },
                        self.clock.time_s(),
                        self.kinetic_energy_j()
                    );
                    self.stage = Stage::FinalSettle {
                        trimmed_at_step: step,
                    };
                    self.stage_changed = true;
                }
            }
            (Stage::FinalSettle { trimmed_at_step }, Some(dep)) => {
                let since = step - trimmed_at_step;
                let min = (dep.min_settle_steps / 4).max(1);
                let settled = since >= min
                    && step.is_multiple_of(check_every)
                    && self.kinetic_energy_j() < dep.settle_kinetic_energy_j;
                if settled || since >= dep.final_settle_steps {
                    tracing::info!(
                        "deposition: final settling done at t = {:.4} s (KE = {:.3e} J)",
                        self.clock.time_s(),
                        self.kinetic_energy_j()
                    );
                    self.stage = Stage::Done;
                    self.stage_changed = true;
                }
            }
            (Stage::Settle | Stage::FinalSettle { .. }, None) => self.stage = Stage::Run,
            (Stage::Done, _) => {}
        }
    }

    /// The step at which the current stage must be looked at at the latest.
    pub fn stage_end_step(&self, model: &Model) -> u64 {
        match (self.stage, &model.deposition) {
            (Stage::FinalSettle { trimmed_at_step }, Some(dep)) => {
                trimmed_at_step + dep.final_settle_steps
            }
            _ => model.end_step,
        }
    }

    /// The partially saturated cells of the last coupled step (derived; for output).
    pub fn partial_solid(&self) -> &PartialSolid {
        &self.psm
    }

    /// Whether the job is finished.
    pub fn is_done(&self) -> bool {
        self.stage == Stage::Done
    }

    /// Whether the last stage transition happened in the last call.
    pub fn stage_just_changed(&self) -> bool {
        self.stage_changed
    }

    /// Total kinetic energy of the grains (J).
    pub fn kinetic_energy_j(&self) -> f64 {
        self.dem.as_ref().map_or(0.0, |d| d.kinetic_energy_j())
    }

    /// Full soundness check before anything is written: fluid guard and finite particles.
    pub fn check_sound(&self, model: &Model) -> Result<(), String> {
        if let (Some(f), Some(fm)) = (&self.fluid, &model.fluid) {
            f.check_stability(&fm.params, &fm.limits)
                .map_err(|e| e.to_string())?;
        }
        if let Some(d) = &self.dem {
            let p = &d.particles;
            if let Some(k) = (0..p.len()).find(|&k| {
                !(p.pos[k].iter().all(|v| v.is_finite()) && p.vel[k].iter().all(|v| v.is_finite()))
            }) {
                return Err(format!(
                    "particle {} has a non-finite position or velocity",
                    p.id[k]
                ));
            }
        }
        Ok(())
    }

    /// Hash of all evolving state in a fixed order (xxh3-64): clock, stage, observers, DEM
    /// (particles, contacts with springs, walls), fluid metadata and every distribution.
    pub fn state_hash(&self) -> u64 {
        let mut h = crate::checkpoint::StateHasher::new();
        // Encoding these plain-data types cannot fail; an error would only drop a piece.
        let _ = h.serde(&self.clock);
        let _ = h.serde(&self.stage);
        let _ = h.serde(&self.observers);
        let _ = h.serde(&(&self.pending, self.settle_from_step));
        if let Some(d) = &self.dem {
            let _ = h.serde(d);
        }
        if let Some(f) = &self.fluid {
            let _ = h.serde(&Self::fluid_meta(f));
            match f.raw() {
                crate::lbm::RawDistributions::F32(d) => h.f32_parts(&d.parts()),
                crate::lbm::RawDistributions::F64(d) => h.f64_parts(&d.parts()),
            }
        }
        h.finish()
    }

    fn fluid_meta(f: &Fluid) -> FluidMeta {
        FluidMeta {
            grid: *f.grid(),
            precision: f.precision(),
            steps_done: f.steps_done(),
            obstacles: f.obstacles().map(|o| o.to_vec()),
        }
    }

    /// Write the whole state as a checkpoint (atomically).
    pub fn write_checkpoint(
        &self,
        path: &std::path::Path,
        job_name: &str,
        job_text: &str,
    ) -> Result<crate::checkpoint::WriteStats, crate::checkpoint::CheckpointError> {
        use crate::checkpoint::{CheckpointWriter, Header, WriteOptions};
        let mut header = Header::new(job_name, self.clock.step, self.clock.time_s());
        header.lineage_time_s = self.clock.lineage_time_s();
        header.lineage = self.lineage.clone();
        header.job_text = job_text.to_string();
        header.state_hash = self.state_hash();
        if let Some(f) = &self.fluid {
            header.extra.push((
                "grid".into(),
                format!("{} x {} x {}", f.grid().n[0], f.grid().n[1], f.grid().n[2]),
            ));
            header.extra.push((
                "precision".into(),
                format!("{:?}", f.precision()).to_lowercase(),
            ));
        }
        if let Some(d) = &self.dem {
            header
                .extra
                .push(("particles".into(), d.particles.len().to_string()));
            header
                .extra
                .push(("contacts".into(), d.contacts.pairs.len().to_string()));
        }
        header
            .extra
            .push(("stage".into(), format!("{:?}", self.stage)));
        let mut w = CheckpointWriter::new(header);
        w.add_serde(section::CLOCK, &self.clock)?;
        w.add_serde(section::STAGE, &self.stage)?;
        w.add_serde(section::OBSERVERS, &self.observers)?;
        w.add_serde(section::LINEAGE, &self.lineage)?;
        w.add_serde(section::DEPOSITION, &(&self.pending, self.settle_from_step))?;
        if let Some(d) = &self.dem {
            w.add_serde(section::DEM, d)?;
        }
        if let Some(f) = &self.fluid {
            w.add_serde(section::FLUID_META, &Self::fluid_meta(f))?;
            match f.raw() {
                crate::lbm::RawDistributions::F32(d) => {
                    w.add_f32_parts(section::FLUID_F32, d.parts().to_vec())
                }
                crate::lbm::RawDistributions::F64(d) => {
                    w.add_f64_parts(section::FLUID_F64, d.parts().to_vec())
                }
            }
        }
        w.write_atomic(path, &WriteOptions::default())
    }

    /// Restore a state from a verified checkpoint, for any job (used for fork parents and
    /// `inspect`).
    pub fn from_checkpoint_any(ck: &crate::checkpoint::Checkpoint) -> Result<Self, StateError> {
        let err = |e: crate::checkpoint::CheckpointError| StateError::Checkpoint(e.to_string());
        let clock: Clock = ck.read_serde(section::CLOCK).map_err(err)?;
        let stage: Stage = ck.read_serde(section::STAGE).map_err(err)?;
        let observers: ObserverState = ck.read_serde(section::OBSERVERS).map_err(err)?;
        let lineage: Option<crate::checkpoint::Lineage> =
            ck.read_serde(section::LINEAGE).map_err(err)?;
        let dem: Option<Dem> = match ck.section(section::DEM) {
            Some(_) => Some(ck.read_serde(section::DEM).map_err(err)?),
            None => None,
        };
        let fluid = match ck.section(section::FLUID_META) {
            Some(_) => {
                let meta: FluidMeta = ck.read_serde(section::FLUID_META).map_err(err)?;
                let raw = match meta.precision {
                    crate::lbm::Precision::F32 => {
                        crate::lbm::RawOwned::F32(ck.read_f32(section::FLUID_F32).map_err(err)?)
                    }
                    crate::lbm::Precision::F64 => {
                        crate::lbm::RawOwned::F64(ck.read_f64(section::FLUID_F64).map_err(err)?)
                    }
                };
                Some(
                    Fluid::from_raw(
                        meta.grid,
                        meta.precision,
                        meta.steps_done,
                        meta.obstacles,
                        raw,
                    )
                    .map_err(|e| StateError::Checkpoint(e.to_string()))?,
                )
            }
            None => None,
        };
        let (pending, settle_from_step): (Option<PendingInsert>, u64) =
            ck.read_serde(section::DEPOSITION).map_err(err)?;
        let mut s = Self::assemble(clock, stage, dem, fluid, observers);
        s.lineage = lineage;
        s.pending = pending;
        s.settle_from_step = settle_from_step;
        Ok(s)
    }

    /// Restore a state for this job's model, checking that it fits (same lattice, same step).
    pub fn from_checkpoint(
        ck: &crate::checkpoint::Checkpoint,
        model: &Model,
    ) -> Result<Self, StateError> {
        let mut s = Self::from_checkpoint_any(ck)?;
        if (s.clock.dt_s - model.dt_s).abs() > 1e-12 * model.dt_s {
            return Err(StateError::Checkpoint(format!(
                "the checkpoint's step is {} s but the job's is {} s; the job changed since it was written (use --fresh or a new name)",
                s.clock.dt_s, model.dt_s
            )));
        }
        s.clock.dt_s = model.dt_s;
        match (&s.fluid, &model.fluid) {
            (Some(f), Some(fm)) if *f.grid() == fm.grid && f.precision() == fm.precision => {}
            (None, None) => {}
            _ => {
                return Err(StateError::Checkpoint(
                    "the checkpoint's fluid does not match the job's".into(),
                ))
            }
        }
        if s.dem.is_some() != model.dem.is_some() {
            return Err(StateError::Checkpoint(
                "the checkpoint's particles do not match the job's".into(),
            ));
        }
        Ok(s)
    }
}
