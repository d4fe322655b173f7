//! [`State`]: everything that evolves, in one place, so that a checkpoint and the state hash
//! cover exactly the same data; and a fresh state built from a scene.

use super::model::{ceil_steps, Model};
use super::protocol::{insert_wave, wave_fall_time_s, PendingInsert, WAVE_SOLID_FRACTION};
use crate::coupling::Coupling;
use crate::dem::{Dem, Particles, Wall};
use crate::lbm::{Fluid, PartialSolid};
use crate::scene::Scene;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Simulated time bookkeeping.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Clock {
    /// Steps done in this job: fluid steps when there is a fluid, DEM steps otherwise.
    pub step: u64,
    /// Length of one step (s). Time is `step * dt_s`, never accumulated, so it does not drift.
    pub dt_s: f64,
    /// Simulated time along the whole lineage before this job started (s): a fork restarts its
    /// own time at 0 but records where its parent ended.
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

/// Where a forked run came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lineage {
    /// [`crate::checkpoint::Checkpoint::file_hash`] of the parent checkpoint.
    pub parent_hash: u64,
    /// Path of the parent checkpoint as it was when the fork started.
    pub parent_path: String,
    /// Job name recorded in the parent's header.
    pub parent_job_name: String,
    /// Step and time of the parent checkpoint.
    pub parent_step: u64,
    /// Simulated time of the parent checkpoint, counted from the parent's own start (s).
    pub parent_time_s: f64,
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
    pub lineage: Option<Lineage>,
    /// Grains still to be poured (depositions).
    pub pending: Option<PendingInsert>,
    /// Settling of a deposition is judged from this step on (after the last wave).
    pub settle_from_step: u64,
    // Derived scratch (not state).
    pub(super) coupling: Coupling,
    pub(super) psm: PartialSolid,
    pub(super) stage_changed: bool,
    pub(super) guard: super::guard::GuardLog,
    /// Whether the next fluid step observes the state it starts from
    /// ([`State::observe_next_step`]), what it saw, and the mass of that state once the guard
    /// has passed it.
    pub(super) observe_next: bool,
    pub(super) survey: Option<crate::lbm::StepSurvey>,
    pub(super) observed_mass: Option<f64>,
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
    /// A particle's position or velocity is not finite.
    #[error("particle {id} has a non-finite position or velocity")]
    NonFiniteParticle {
        /// The particle's id.
        id: u64,
    },
}

pub(super) fn scene_walls(scene: &Scene) -> Vec<Wall> {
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
    pub(crate) fn assemble(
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
            guard: Default::default(),
            observe_next: false,
            survey: None,
            observed_mass: None,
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

    pub(super) fn reset_observers(&mut self) {
        self.observers.reference_pos_m = self.dem.as_ref().map_or(Vec::new(), |d| {
            d.particles.pos.iter().map(|p| [p.x, p.y, p.z]).collect()
        });
        self.observers.initial_fluid_mass = self.fluid.as_ref().map(|f| f.total_mass());
    }

    pub(super) fn apply_wall_removals(&mut self, model: &Model) {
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
    pub fn check_sound(&self, model: &Model) -> Result<(), Unstable> {
        self.check_sound_and_mass(model).map(|_| ())
    }

    /// [`State::check_sound`], and the fluid's total mass ([`crate::lbm::Fluid::total_mass`],
    /// bitwise) from the guard's own pass over the lattice: a series row then reads the
    /// lattice once, not twice. None without a fluid.
    pub fn check_sound_and_mass(&self, model: &Model) -> Result<Option<f64>, Unstable> {
        let mut mass = None;
        if let (Some(f), Some(fm)) = (&self.fluid, &model.fluid) {
            // Before an output the hard band decides (a bounded squeeze is no reason to stop;
            // `guard`).
            mass = Some(
                f.check_stability_and_mass(&fm.params, &super::guard::hard_limits(&fm.limits))?,
            );
        }
        self.check_particles()?;
        Ok(mass)
    }

    /// Every particle's position and velocity finite.
    pub fn check_particles(&self) -> Result<(), Unstable> {
        if let Some(d) = &self.dem {
            let p = &d.particles;
            if let Some(k) = (0..p.len()).find(|&k| {
                !(p.pos[k].iter().all(|v| v.is_finite()) && p.vel[k].iter().all(|v| v.is_finite()))
            }) {
                return Err(Unstable::NonFiniteParticle { id: p.id[k] });
            }
        }
        Ok(())
    }
}
