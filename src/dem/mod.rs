//! The particles: a discrete element model of spheres (DESIGN §2, issue 3).
//!
//! - State as structure-of-arrays ([`Particles`]), contacts with their tangential springs
//!   ([`Contacts`]), planar walls ([`Wall`]; the domain's non-periodic faces become walls
//!   automatically), a periodic or walled box ([`DemDomain`]).
//! - Contact law: simplified Hertz-Mindlin with tangential history, as LIGGGHTS
//!   `model hertz tangential history` ([`contact`], validation.md §4). The normal force is not
//!   clamped at zero, which realises the input restitution coefficient (see [`contact`]).
//! - Neighbours: cell list -> half Verlet list with a skin, rebuilt when the largest displacement
//!   since the last build exceeds half the skin ([`neighbour`]).
//! - Integration: symplectic Euler (kick then drift) for translation and rotation,
//!   v_{n+1} = v_n + F(x_n, v_n)/m dt, x_{n+1} = x_n + v_{n+1} dt, the same for omega with the
//!   torque, and q_{n+1} = normalise(q_n + dt/2 (0, omega_{n+1}) q_n) for the orientation. Forces are recomputed
//!   from the state at the start of each step, so the state needs no stored forces.
//!
//! **Determinism.** Each pair's force is computed once (in parallel over pairs, each pair reading
//! only its own state); each particle then sums its touching pairs in ascending partner index,
//! then its walls in wall order. Neither the thread count nor the moment the Verlet list was
//! rebuilt changes a single bit of the trajectory (tests/dem_determinism.rs). The list is derived
//! data: it is not serialized, and after a resume it is rebuilt from [`Contacts`].
//!
//! **Step layout (performance).** Pass A evaluates each listed pair once (per-pair R*, m* and
//! (R_i + R_j)^2 are fixed at the list build), one task per chunk of [`PARTICLE_CHUNK`]
//! particles over the pairs whose i lies in it, in two sweeps: `touching_pairs` tests the
//! distances without a data-dependent branch and compacts the touching pairs' indices
//! (clearing the spring and output record of a pair that stopped touching), then
//! `contact_pairs` gathers those pairs 8 at a time into lane-major arrays and runs the contact
//! law across lanes ([`kernel`]), so that the arithmetic vectorises. With AVX2 both sweeps
//! gather their inputs four pairs at a time with vector gathers (and the sweep compacts
//! through a table of lane orders), with the scalar code's arithmetic, so bitwise its
//! results. Pass W evaluates the (particle, wall) candidates the list keeps (particles within
//! R + skin of a plane at the build). Pass B (`integrate_chunk`) forms each particle's pair
//! force in ascending partner order without reading every listed pair: per particle chunk,
//! it first sums the "cross" pairs (i, p) whose i lies in an earlier chunk (their records
//! are zero while they do not touch), then walks the chunk's touching pairs in pair order,
//! adding each to i and, if j is in the chunk, to j; for every particle that is its pairs in
//! ascending partner order, bitwise the sum over all its listed pairs sorted by partner. It
//! then adds the walls and integrates the chunk (each chunk reads only its own state and the
//! pass A/W outputs, so the fusion is exact). The hot loops are functions of their own
//! (their pointers stay in registers) compiled twice, for the baseline x86-64 and for AVX2,
//! and picked at run time; neither uses fused multiply-adds, so both give bitwise the same
//! state (tests in [`kernel`]). Errors of passes A and W are raised before any particle
//! moves.
//! Two round-off level changes against the first version (2026-12-13), both deterministic: the
//! contact normal is d (1/r) rather than d / r, and gamma_t = gamma_n sqrt(S_t / S_n) instead
//! of its own square root. The second session's restructuring (branch-free sweeps, batches,
//! AVX2) changed no bit: the benchmark packing's positions, velocities, spins, orientations,
//! forces and contacts after 300 steps hash the same as before it (`DEM_BENCH_HASH_STEPS`),
//! and neither did the third's (chunked gather and scatter, vector gathers, frictionless
//! batches).

pub mod append;
pub mod contact;
pub mod kernel;
pub mod layout;
pub mod neighbour;

use nalgebra::{UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::simd::SyncPtr;
use contact::{hertz_energy_j, hertz_mindlin, ContactInput, PairCoeffs};
use kernel::{contact_pairs, touching_pairs, PairCtx};
use neighbour::{NeighbourList, PairOut, SpringSource, WallOut};

use neighbour::PARTICLE_CHUNK;
/// (Particle, wall) candidates per rayon task.
const WALL_CHUNK: usize = 1024;

/// A particle material (SI).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Material {
    /// Density (kg/m^3).
    pub density_kg_m3: f64,
    /// Young's modulus (Pa); `f64::INFINITY` makes a rigid material (for walls).
    pub youngs_modulus_pa: f64,
    /// Poisson's ratio.
    pub poisson_ratio: f64,
    /// Coefficient of restitution, 0 < e <= 1.
    pub restitution: f64,
    /// Coulomb friction coefficient (>= 0); 0 skips all tangential work.
    pub friction: f64,
}

/// The evolving particle state, structure-of-arrays; everything here is checkpointed.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Particles {
    /// Stable id (survives removal of other particles).
    pub id: Vec<u64>,
    /// Centre position (m); periodic coordinates are kept in [0, L).
    pub pos: Vec<Vector3<f64>>,
    /// Velocity (m/s).
    pub vel: Vec<Vector3<f64>>,
    /// Angular velocity (rad/s).
    pub omega: Vec<Vector3<f64>>,
    /// Orientation.
    pub orient: Vec<UnitQuaternion<f64>>,
    /// Radius (m).
    pub radius: Vec<f64>,
    /// Mass (kg).
    pub mass: Vec<f64>,
    /// Moment of inertia about the centre (kg m^2), 2/5 m R^2 for a solid sphere.
    pub inertia: Vec<f64>,
    /// Index into [`DemParams::materials`].
    pub material: Vec<u16>,
    /// A fixed particle keeps its prescribed velocity and angular velocity (it still moves with
    /// them, and still records its contact force and torque).
    pub fixed: Vec<bool>,
    /// External (hydrodynamic) force (N), held fixed over the sub-steps of one [`Dem::step`].
    pub force_ext: Vec<Vector3<f64>>,
    /// External (hydrodynamic) torque (N m).
    pub torque_ext: Vec<Vector3<f64>>,
    /// Contact force of the last step (N; output, recomputed every step).
    pub force_contact: Vec<Vector3<f64>>,
    /// Contact torque of the last step (N m; output).
    pub torque_contact: Vec<Vector3<f64>>,
}

impl Particles {
    /// Number of particles.
    pub fn len(&self) -> usize {
        self.id.len()
    }

    /// Whether there are no particles.
    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// Appends a solid sphere at rest of `radius_m` and `density_kg_m3` (mass 4/3 pi R^3 rho,
    /// inertia 2/5 m R^2) with identity orientation.
    pub fn push_sphere(
        &mut self,
        id: u64,
        pos: Vector3<f64>,
        radius_m: f64,
        density_kg_m3: f64,
        material: u16,
    ) {
        let mass = 4.0 / 3.0 * std::f64::consts::PI * radius_m.powi(3) * density_kg_m3;
        self.id.push(id);
        self.pos.push(pos);
        self.vel.push(Vector3::zeros());
        self.omega.push(Vector3::zeros());
        self.orient.push(UnitQuaternion::identity());
        self.radius.push(radius_m);
        self.mass.push(mass);
        self.inertia.push(0.4 * mass * radius_m * radius_m);
        self.material.push(material);
        self.fixed.push(false);
        self.force_ext.push(Vector3::zeros());
        self.torque_ext.push(Vector3::zeros());
        self.force_contact.push(Vector3::zeros());
        self.torque_contact.push(Vector3::zeros());
    }

    /// Checks that all arrays have the same length.
    fn check_lengths(&self) -> Result<(), DemError> {
        let n = self.id.len();
        let lens = [
            self.pos.len(),
            self.vel.len(),
            self.omega.len(),
            self.orient.len(),
            self.radius.len(),
            self.mass.len(),
            self.inertia.len(),
            self.material.len(),
            self.fixed.len(),
            self.force_ext.len(),
            self.torque_ext.len(),
            self.force_contact.len(),
            self.torque_contact.len(),
        ];
        if lens.iter().any(|&l| l != n) {
            return Err(DemError::Inconsistent(format!(
                "particle arrays differ in length: id {n}, others {lens:?}"
            )));
        }
        Ok(())
    }

    /// Keeps the particles for which `keep(index)` is true, in order.
    fn retain(&mut self, keep: &[bool]) {
        fn r<T>(v: &mut Vec<T>, keep: &[bool]) {
            let mut k = 0;
            v.retain(|_| {
                k += 1;
                keep[k - 1]
            });
        }
        r(&mut self.id, keep);
        r(&mut self.pos, keep);
        r(&mut self.vel, keep);
        r(&mut self.omega, keep);
        r(&mut self.orient, keep);
        r(&mut self.radius, keep);
        r(&mut self.mass, keep);
        r(&mut self.inertia, keep);
        r(&mut self.material, keep);
        r(&mut self.fixed, keep);
        r(&mut self.force_ext, keep);
        r(&mut self.torque_ext, keep);
        r(&mut self.force_contact, keep);
        r(&mut self.torque_contact, keep);
    }
}

/// A plane acting on particles; they live on the side `normal` points to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Wall {
    /// Name ("x-", "x+", ... for domain faces; user names for `[[walls]]`).
    pub name: String,
    /// A point on the plane (m).
    pub point: Vector3<f64>,
    /// Unit normal towards the particles.
    pub normal: Vector3<f64>,
    /// Velocity of the wall's surface (m/s); tangential motion only, the plane does not move.
    pub velocity: Vector3<f64>,
    /// An inactive wall (a removed gate) exerts no force.
    pub active: bool,
    /// Material index of the wall (R = m = infinity in the contact law).
    pub material: u16,
}

/// A touching particle pair with its tangential spring, i < j (indices into [`Particles`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairContact {
    /// First particle index.
    pub i: u32,
    /// Second particle index (> i).
    pub j: u32,
    /// Tangential spring (m), in the tangent plane of the contact.
    pub spring_m: Vector3<f64>,
}

/// All contact history (checkpointed): written at the end of every [`Dem::step`], read when the
/// neighbour list is rebuilt after a resume.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Contacts {
    /// Touching pairs at the end of the last step, sorted by (i, j).
    pub pairs: Vec<PairContact>,
    /// Particle-wall springs (m), `[particle * wall_stride + wall]`, zero when not touching.
    pub wall_spring: Vec<Vector3<f64>>,
    /// Row length of `wall_spring`: max(number of walls, 1).
    pub wall_stride: usize,
}

/// The box: `size_m` from the origin, periodic axes wrap; the other faces are walls.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DemDomain {
    /// Extent (m) from (0, 0, 0).
    pub size_m: [f64; 3],
    /// Periodicity per axis.
    pub periodic: [bool; 3],
}

/// Parameters of a DEM step (not evolving state).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DemParams {
    /// DEM time step (s).
    pub dt_s: f64,
    /// Gravity (m/s^2).
    pub gravity_m_s2: Vector3<f64>,
    /// Fluid density (kg/m^3) for the buoyant weight (rho_p - rho_f) V g; 0 for a dry run.
    pub fluid_density_kg_m3: f64,
    /// Materials, indexed by [`Particles::material`] and [`Wall::material`].
    pub materials: Vec<Material>,
    /// Verlet skin (m): pairs closer than this (surface to surface) are listed.
    pub skin_m: f64,
    /// Largest overlap allowed, as a fraction of the smaller radius, before [`DemError::Overlap`].
    pub max_overlap_fraction: f64,
}

/// Errors of the DEM.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DemError {
    /// Two particles overlap beyond the guard.
    #[error(
        "DEM step {step}: particles {id_a} and {id_b} overlap by {overlap_m:.3e} m, {fraction:.3} of the smaller radius (limit {limit})"
    )]
    Overlap {
        /// Step at which it happened.
        step: u64,
        /// First particle id.
        id_a: u64,
        /// Second particle id.
        id_b: u64,
        /// Overlap (m).
        overlap_m: f64,
        /// Overlap over the smaller radius.
        fraction: f64,
        /// The limit.
        limit: f64,
    },
    /// A particle overlaps a wall beyond the guard.
    #[error("DEM step {step}: particle {id} overlaps wall '{wall}' by {overlap_m:.3e} m, {fraction:.3} of its radius (limit {limit})")]
    WallOverlap {
        /// Step.
        step: u64,
        /// Particle id.
        id: u64,
        /// Wall name.
        wall: String,
        /// Overlap (m).
        overlap_m: f64,
        /// Overlap over the radius.
        fraction: f64,
        /// The limit.
        limit: f64,
    },
    /// A particle's position or velocity became non-finite.
    #[error("DEM step {step}: particle {id} has a non-finite position or velocity")]
    NonFinite {
        /// Step.
        step: u64,
        /// Particle id.
        id: u64,
    },
    /// Invalid parameters.
    #[error("invalid DEM parameters: {0}")]
    InvalidParams(String),
    /// Inconsistent state (array lengths, indices).
    #[error("inconsistent DEM state: {0}")]
    Inconsistent(String),
}

/// Minimum-image separation along periodic axes.
#[inline(always)]
pub fn min_image(mut d: Vector3<f64>, size_m: [f64; 3], periodic: [bool; 3]) -> Vector3<f64> {
    for a in 0..3 {
        if periodic[a] {
            let l = size_m[a];
            if d[a] > 0.5 * l {
                d[a] -= l;
            } else if d[a] < -0.5 * l {
                d[a] += l;
            }
        }
    }
    d
}

/// [`min_image`] without branches, for the hot loops: per axis, `d + s` with s = -L, +L or 0
/// chosen by selects; a non-periodic axis has an infinite half-length, so s = 0 there. Bitwise
/// [`min_image`] (d - L is d + (-L), and d + 0 is d for every d but -0, which a difference
/// x_j - x_i of positions in [0, L) never is).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Wrap {
    half: [f64; 3],
    len: [f64; 3],
}

impl Wrap {
    pub(crate) fn new(size_m: [f64; 3], periodic: [bool; 3]) -> Self {
        let mut w = Self {
            half: [f64::INFINITY; 3],
            len: [0.0; 3],
        };
        for a in 0..3 {
            if periodic[a] {
                w.half[a] = 0.5 * size_m[a];
                w.len[a] = size_m[a];
            }
        }
        w
    }

    #[inline(always)]
    pub(crate) fn apply(&self, d: Vector3<f64>) -> Vector3<f64> {
        let f = |x: f64, a: usize| {
            let (h, l) = (self.half[a], self.len[a]);
            let s = if x > h {
                -l
            } else if x < -h {
                l
            } else {
                0.0
            };
            x + s
        };
        Vector3::new(f(d.x, 0), f(d.y, 1), f(d.z, 2))
    }
}

/// Rayleigh critical time step of the smallest grain of any material present (s); the usual
/// DEM practice runs at 0.1-0.3 of it (validation.md §4).
pub fn critical_time_step_s(particles: &Particles, materials: &[Material]) -> f64 {
    let mut t = f64::INFINITY;
    for k in 0..particles.len() {
        if let Some(m) = materials.get(particles.material[k] as usize) {
            t = t.min(crate::units::rayleigh_time_s(
                particles.radius[k],
                m.density_kg_m3,
                m.youngs_modulus_pa,
                m.poisson_ratio,
            ));
        }
    }
    t
}

/// The DEM: state plus derived neighbour structure.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Dem {
    /// Particle state.
    pub particles: Particles,
    /// Contact history.
    pub contacts: Contacts,
    /// Walls: the domain's non-periodic faces first (x-, x+, y-, y+, z-, z+), then user walls.
    pub walls: Vec<Wall>,
    /// The box.
    pub domain: DemDomain,
    /// DEM steps taken so far.
    pub step_count: u64,
    /// Derived Verlet list (rebuilt on demand; not serialized).
    #[serde(skip)]
    nlist: Option<NeighbourList>,
    /// Per-material-pair coefficients, `[a * n + b]`; the last `n` rows... see `prepare`.
    #[serde(skip)]
    coeffs: Vec<PairCoeffs>,
    /// Per-material gravity factor (1 - rho_f / rho_p).
    #[serde(skip)]
    buoyancy: Vec<f64>,
    /// Largest squared displacement since the last build (m^2).
    #[serde(skip)]
    max_disp2: f64,
}

impl Dem {
    /// A DEM over `domain` with `particles` and the user `walls`; each non-periodic face of the
    /// domain becomes a wall (material 0, named "x-", "x+", ...) ahead of the user walls.
    pub fn new(domain: DemDomain, particles: Particles, walls: Vec<Wall>) -> Self {
        let mut all = Vec::new();
        let names = [["x-", "x+"], ["y-", "y+"], ["z-", "z+"]];
        for a in 0..3 {
            if domain.periodic[a] {
                continue;
            }
            for (s, name) in names[a].iter().enumerate() {
                let mut point = Vector3::zeros();
                let mut normal = Vector3::zeros();
                if s == 0 {
                    normal[a] = 1.0;
                } else {
                    point[a] = domain.size_m[a];
                    normal[a] = -1.0;
                }
                all.push(Wall {
                    name: name.to_string(),
                    point,
                    normal,
                    velocity: Vector3::zeros(),
                    active: true,
                    material: 0,
                });
            }
        }
        all.extend(walls);
        let stride = all.len().max(1);
        let n = particles.len();
        Self {
            particles,
            contacts: Contacts {
                pairs: Vec::new(),
                wall_spring: vec![Vector3::zeros(); n * stride],
                wall_stride: stride,
            },
            walls: all,
            domain,
            step_count: 0,
            nlist: None,
            coeffs: Vec::new(),
            buoyancy: Vec::new(),
            max_disp2: 0.0,
        }
    }

    /// Index of the wall called `name`.
    pub fn wall_index(&self, name: &str) -> Option<usize> {
        self.walls.iter().position(|w| w.name == name)
    }

    /// Adds a wall after construction (resizes the wall springs).
    pub fn add_wall(&mut self, wall: Wall) {
        let old = self.contacts.wall_stride;
        self.walls.push(wall);
        let stride = self.walls.len().max(1);
        let n = self.particles.len();
        let mut s = vec![Vector3::zeros(); n * stride];
        for p in 0..n {
            for w in 0..self.walls.len() - 1 {
                s[p * stride + w] = self.contacts.wall_spring[p * old + w];
            }
        }
        self.contacts.wall_spring = s;
        self.contacts.wall_stride = stride;
    }

    /// Drops the neighbour list, so that the next step rebuilds it from [`Contacts`] (what a
    /// resumed run does). The trajectory does not change. Call it after editing particle
    /// positions or radii by hand (a change of the particle count is detected).
    pub fn invalidate_neighbours(&mut self) {
        self.nlist = None;
    }

    /// Number of Verlet-list builds since the list was last (re)created (diagnostic).
    pub fn neighbour_builds(&self) -> u64 {
        self.nlist.as_ref().map_or(0, |l| l.builds)
    }

    /// Number of listed pairs (diagnostic).
    pub fn neighbour_pairs(&self) -> usize {
        self.nlist.as_ref().map_or(0, |l| l.pi.len())
    }

    fn validate(&self, params: &DemParams) -> Result<(), DemError> {
        self.particles.check_lengths()?;
        let bad = |s: String| Err(DemError::InvalidParams(s));
        if !(params.dt_s > 0.0 && params.dt_s.is_finite()) {
            return bad(format!(
                "dt_s must be positive and finite, got {}",
                params.dt_s
            ));
        }
        if !(params.skin_m > 0.0 && params.skin_m.is_finite()) {
            return bad(format!("skin_m must be positive, got {}", params.skin_m));
        }
        if !positive(params.max_overlap_fraction) {
            return bad(format!(
                "max_overlap_fraction must be positive, got {}",
                params.max_overlap_fraction
            ));
        }
        if params.fluid_density_kg_m3.is_nan() || params.fluid_density_kg_m3 < 0.0 {
            return bad(format!(
                "fluid density must be >= 0, got {}",
                params.fluid_density_kg_m3
            ));
        }
        if params.materials.is_empty() || params.materials.len() > u16::MAX as usize {
            return bad("need at least one material".into());
        }
        for (k, m) in params.materials.iter().enumerate() {
            let ok = m.density_kg_m3 > 0.0
                && m.youngs_modulus_pa > 0.0
                && (-1.0..0.5).contains(&m.poisson_ratio)
                && m.restitution > 0.0
                && m.restitution <= 1.0
                && m.friction >= 0.0
                && m.friction.is_finite();
            if !ok {
                return bad(format!("material {k} out of range: {m:?}"));
            }
        }
        let nm = params.materials.len();
        if let Some(k) = self
            .particles
            .material
            .iter()
            .position(|&m| m as usize >= nm)
        {
            return bad(format!(
                "particle {} has material {} but only {nm} exist",
                self.particles.id[k], self.particles.material[k]
            ));
        }
        if let Some(w) = self.walls.iter().find(|w| w.material as usize >= nm) {
            return bad(format!(
                "wall '{}' has material {} but only {nm} exist",
                w.name, w.material
            ));
        }
        let stride = self.walls.len().max(1);
        if self.contacts.wall_stride != stride
            || self.contacts.wall_spring.len() != self.particles.len() * stride
        {
            return Err(DemError::Inconsistent(format!(
                "wall springs sized {} (stride {}) for {} particles and {} walls; add walls with Dem::add_wall",
                self.contacts.wall_spring.len(),
                self.contacts.wall_stride,
                self.particles.len(),
                self.walls.len()
            )));
        }
        for a in 0..3 {
            if !positive(self.domain.size_m[a]) {
                return bad(format!(
                    "domain size must be positive, got {:?}",
                    self.domain.size_m
                ));
            }
        }
        Ok(())
    }

    /// Fills the material tables (no allocation once sized).
    fn prepare(&mut self, params: &DemParams) {
        let nm = params.materials.len();
        self.coeffs.clear();
        for a in &params.materials {
            for b in &params.materials {
                self.coeffs.push(PairCoeffs::new(a, b));
            }
        }
        self.buoyancy.clear();
        for m in &params.materials {
            self.buoyancy.push(if params.fluid_density_kg_m3 > 0.0 {
                1.0 - params.fluid_density_kg_m3 / m.density_kg_m3
            } else {
                1.0
            });
        }
        debug_assert_eq!(self.coeffs.len(), nm * nm);
    }

    /// Advances `n_steps` DEM steps of `params.dt_s`, with [`Particles::force_ext`] and
    /// [`Particles::torque_ext`] held fixed. On an error (overlap guard, non-finite state) the
    /// step that failed has not moved any particle but its springs may have advanced: keep the
    /// last good checkpoint rather than continuing.
    pub fn step(&mut self, params: &DemParams, n_steps: usize) -> Result<(), DemError> {
        self.validate(params)?;
        if n_steps == 0 {
            return Ok(());
        }
        self.prepare(params);
        let stale = self.nlist.as_ref().is_some_and(|l| {
            l.pos_at_build.len() != self.particles.len() || l.walls_changed(&self.walls)
        });
        if self.nlist.is_none() || stale {
            let mut l = NeighbourList::default();
            l.build(
                &self.particles.pos,
                &self.particles.radius,
                &self.particles.mass,
                &self.walls,
                self.domain.size_m,
                self.domain.periodic,
                params.skin_m,
                SpringSource::Contacts(
                    &self.contacts.pairs,
                    &self.contacts.wall_spring,
                    self.contacts.wall_stride,
                ),
            );
            self.nlist = Some(l);
            self.max_disp2 = 0.0;
        }
        for _ in 0..n_steps {
            let half_skin = 0.5 * params.skin_m;
            if self.max_disp2 > half_skin * half_skin {
                let l = self.nlist.as_mut().expect("list exists");
                l.build(
                    &self.particles.pos,
                    &self.particles.radius,
                    &self.particles.mass,
                    &self.walls,
                    self.domain.size_m,
                    self.domain.periodic,
                    params.skin_m,
                    SpringSource::Previous,
                );
                self.max_disp2 = 0.0;
            }
            self.one_step(params)?;
        }
        let l = self.nlist.as_ref().expect("list exists");
        l.export(&mut self.contacts.pairs);
        l.export_walls(&mut self.contacts.wall_spring, self.contacts.wall_stride);
        Ok(())
    }

    fn one_step(&mut self, params: &DemParams) -> Result<(), DemError> {
        let dt = params.dt_s;
        let nm = params.materials.len();
        let size = self.domain.size_m;
        let periodic = self.domain.periodic;
        let limit = params.max_overlap_fraction;
        let step = self.step_count;
        let stride = self.contacts.wall_stride;
        let walls = &self.walls[..];
        let p = &mut self.particles;
        let l = self.nlist.as_mut().expect("list exists");
        let coeffs = &self.coeffs[..];
        let wrap = Wrap::new(size, periodic);

        // Pass A: pair forces, once per pair, in two sweeps per chunk: a branch-free distance
        // test that compacts the touching pairs' indices (and clears the record of a pair that
        // stopped touching), then the contact law over the touching pairs only, so that the
        // unpredictable touching/not branch is not taken per listed pair.
        {
            let (pos, vel, omega, radius, material) =
                (&p.pos, &p.vel, &p.omega, &p.radius, &p.material);
            let (pi_all, pj_all, stat_all, cut2_all) =
                (&l.pi[..], &l.pj[..], &l.stat[..], &l.cut2[..]);
            let cps = &l.chunk_pair_start[..];
            let n_pairs = pi_all.len();
            assert!(
                l.spring.len() == n_pairs
                    && l.active.len() == n_pairs
                    && l.out.len() == n_pairs
                    && l.touching.len() == n_pairs
                    && cps.len() == l.touch_count.len() + 1
                    && cps.last().is_some_and(|&e| e as usize == n_pairs)
            );
            let (spring_p, active_p, out_p, touching_p) = (
                SyncPtr::new(&mut l.spring),
                SyncPtr::new(&mut l.active),
                SyncPtr::new(&mut l.out),
                SyncPtr::new(&mut l.touching),
            );
            // One task per particle chunk: the pairs whose i lies in it.
            let worst = l
                .touch_count
                .par_iter_mut()
                .enumerate()
                .map(|(c, count)| {
                    let (a, b) = (cps[c] as usize, cps[c + 1] as usize);
                    // SAFETY: the chunk ranges a..b are ascending, disjoint and within
                    // n_pairs (asserted above), one per task.
                    let (spring, active, out, touching) = unsafe {
                        (
                            spring_p.slice(a, b),
                            active_p.slice(a, b),
                            out_p.slice(a, b),
                            touching_p.slice(a, b),
                        )
                    };
                    let (pi, pj, stat, cut2) = (
                        &pi_all[a..b],
                        &pj_all[a..b],
                        &stat_all[a..b],
                        &cut2_all[a..b],
                    );
                    let m = touching_pairs(pi, pj, cut2, pos, wrap, active, spring, out, touching);
                    *count = m as u32;
                    let ctx = PairCtx {
                        pi,
                        pj,
                        stat,
                        pos,
                        vel,
                        omega,
                        radius,
                        material,
                        coeffs,
                        nm,
                        wrap,
                        dt,
                        limit,
                    };
                    let worst = contact_pairs(&ctx, &touching[..m], spring, out);
                    worst.map(|(frac, k, delta)| (frac, a + k, delta))
                })
                .reduce(|| None, pick_worst);
            if let Some((frac, k, delta)) = worst {
                return Err(DemError::Overlap {
                    step,
                    id_a: p.id[l.pi[k] as usize],
                    id_b: p.id[l.pj[k] as usize],
                    overlap_m: delta,
                    fraction: frac,
                    limit,
                });
            }
        }

        // Pass W: the (particle, wall) candidates of the list, each once.
        {
            let (pos, vel, omega, radius, mass, material) =
                (&p.pos, &p.vel, &p.omega, &p.radius, &p.mass, &p.material);
            let worst = (
                l.wall_particle.par_chunks(WALL_CHUNK),
                l.wall_index.par_chunks(WALL_CHUNK),
                l.wall_spring.par_chunks_mut(WALL_CHUNK),
                l.wall_out.par_chunks_mut(WALL_CHUNK),
            )
                .into_par_iter()
                .map(|(wp, wi, ws, wo)| {
                    let mut worst: Option<(f64, usize, f64)> = None;
                    for k in 0..wp.len() {
                        let (i, w) = (wp[k] as usize, wi[k] as usize);
                        let wall = &walls[w];
                        let ri = radius[i];
                        let dist = (pos[i] - wall.point).dot(&wall.normal);
                        let delta = ri - dist;
                        if !wall.active || delta <= 0.0 {
                            ws[k] = Vector3::zeros();
                            wo[k].touching = false;
                            continue;
                        }
                        let frac = delta / ri;
                        if frac > limit && worst.is_none_or(|x| frac > x.0) {
                            worst = Some((frac, i * stride + w, delta));
                        }
                        let n = -wall.normal;
                        let u = vel[i] - wall.velocity + (omega[i] * dist).cross(&n);
                        let input = ContactInput {
                            normal: n,
                            delta_m: delta,
                            r_eff_m: ri,
                            m_eff_kg: mass[i],
                            arm_i_m: dist,
                            arm_j_m: 0.0,
                            rel_vel_m_s: u,
                        };
                        let kc = &coeffs[material[i] as usize * nm + wall.material as usize];
                        let o = hertz_mindlin(&input, kc, dt, &mut ws[k]);
                        wo[k] = WallOut {
                            force: o.force,
                            torque: o.torque_i,
                            touching: true,
                        };
                    }
                    worst
                })
                .reduce(|| None, pick_worst);
            if let Some((frac, k, delta)) = worst {
                return Err(DemError::WallOverlap {
                    step,
                    id: p.id[k / stride],
                    wall: walls[k % stride].name.clone(),
                    overlap_m: delta,
                    fraction: frac,
                    limit,
                });
            }
        }

        // Pass B: per particle, gather pairs (ascending partner) then walls (in order), and
        // integrate at once (symplectic Euler, wrap, displacement since the last build). Each
        // particle reads only its own state and the pass-A/W outputs, so fusing is exact.
        let g = params.gravity_m_s2;
        let buoyancy = &self.buoyancy[..];
        let (mass, inertia, material, fixed) = (&p.mass, &p.inertia, &p.material, &p.fixed);
        let (fe, te) = (&p.force_ext, &p.torque_ext);
        let (cross_start, cross_pair, pout, wrow, wout, pos_at_build) = (
            &l.cross_start,
            &l.cross_pair,
            &l.out,
            &l.wall_row,
            &l.wall_out,
            &l.pos_at_build,
        );
        let ctx = IntegrateCtx {
            cross_start,
            cross_pair,
            chunk_pair_start: &l.chunk_pair_start,
            touch_count: &l.touch_count,
            touching: &l.touching,
            pi: &l.pi,
            pj: &l.pj,
            pout,
            wrow,
            wout,
            pos_at_build,
            mass,
            inertia,
            material,
            fixed,
            fe,
            te,
            buoyancy,
            g,
            dt,
            wrap,
            size,
            periodic,
        };
        let (max_disp2, bad) = (
            p.pos.par_chunks_mut(PARTICLE_CHUNK),
            p.vel.par_chunks_mut(PARTICLE_CHUNK),
            p.omega.par_chunks_mut(PARTICLE_CHUNK),
            p.orient.par_chunks_mut(PARTICLE_CHUNK),
            p.force_contact.par_chunks_mut(PARTICLE_CHUNK),
            p.torque_contact.par_chunks_mut(PARTICLE_CHUNK),
        )
            .into_par_iter()
            .enumerate()
            .map(|(c, (x, v, w, q, fc, tc))| {
                integrate_chunk(&ctx, c * PARTICLE_CHUNK, x, v, w, q, fc, tc)
            })
            .reduce(|| (0.0, usize::MAX), |a, b| (a.0.max(b.0), a.1.min(b.1)));
        self.step_count += 1;
        if bad != usize::MAX {
            return Err(DemError::NonFinite {
                step,
                id: p.id[bad],
            });
        }
        self.max_disp2 = max_disp2;
        Ok(())
    }

    /// Kinetic energy, translational plus rotational, of all particles (J).
    pub fn kinetic_energy_j(&self) -> f64 {
        let p = &self.particles;
        let mut e = 0.0;
        for k in 0..p.len() {
            e += 0.5 * p.mass[k] * p.vel[k].norm_squared()
                + 0.5 * p.inertia[k] * p.omega[k].norm_squared();
        }
        e
    }

    /// Elastic energy stored in the Hertz normal overlaps (J), 8/15 E* sqrt(R*) delta^(5/2) per
    /// contact, from the current positions (tangential springs not included).
    pub fn normal_elastic_energy_j(&self, params: &DemParams) -> f64 {
        let p = &self.particles;
        let nm = params.materials.len();
        let coeff = |a: u16, b: u16| {
            PairCoeffs::new(
                &params.materials[a as usize % nm],
                &params.materials[b as usize % nm],
            )
        };
        let mut e = 0.0;
        for c in &self.contacts.pairs {
            let (i, j) = (c.i as usize, c.j as usize);
            let d = min_image(
                p.pos[j] - p.pos[i],
                self.domain.size_m,
                self.domain.periodic,
            )
            .norm();
            let delta = p.radius[i] + p.radius[j] - d;
            if delta > 0.0 {
                let r = p.radius[i] * p.radius[j] / (p.radius[i] + p.radius[j]);
                e += hertz_energy_j(coeff(p.material[i], p.material[j]).e_star_pa, r, delta);
            }
        }
        for k in 0..p.len() {
            for wall in self.walls.iter().filter(|w| w.active) {
                let delta = p.radius[k] - (p.pos[k] - wall.point).dot(&wall.normal);
                if delta > 0.0 {
                    e += hertz_energy_j(
                        coeff(p.material[k], wall.material).e_star_pa,
                        p.radius[k],
                        delta,
                    );
                }
            }
        }
        e
    }

    /// Mean particle-particle coordination number 2 N_c / N_p (walls not counted), from the
    /// contacts of the last step.
    pub fn coordination_number(&self) -> f64 {
        if self.particles.is_empty() {
            return 0.0;
        }
        2.0 * self.contacts.pairs.len() as f64 / self.particles.len() as f64
    }

    /// Reorders the particles: place k takes the particle at `order[k]` (a permutation of
    /// 0..n). Contacts follow their particles (a pair whose order flips keeps i < j and negates
    /// its spring, which is oriented from i to j), and so do the wall springs; the neighbour
    /// list is rebuilt on the next step. The trajectory is the same up to round-off (forces
    /// are summed in index order).
    pub fn permute_particles(&mut self, order: &[u32]) -> Result<(), DemError> {
        let n = self.particles.len();
        self.particles.check_lengths()?;
        let mut seen = vec![false; n];
        for &o in order {
            match seen.get_mut(o as usize) {
                Some(s) if !*s => *s = true,
                _ => {
                    return Err(DemError::Inconsistent(format!(
                        "not a permutation of 0..{n}: index {o} out of range or repeated"
                    )))
                }
            }
        }
        if order.len() != n {
            return Err(DemError::Inconsistent(format!(
                "permutation of length {} for {n} particles",
                order.len()
            )));
        }
        let p = &mut self.particles;
        fn g<T: Clone>(v: &mut Vec<T>, order: &[u32]) {
            let old = std::mem::take(v);
            v.extend(order.iter().map(|&k| old[k as usize].clone()));
        }
        g(&mut p.id, order);
        g(&mut p.pos, order);
        g(&mut p.vel, order);
        g(&mut p.omega, order);
        g(&mut p.orient, order);
        g(&mut p.radius, order);
        g(&mut p.mass, order);
        g(&mut p.inertia, order);
        g(&mut p.material, order);
        g(&mut p.fixed, order);
        g(&mut p.force_ext, order);
        g(&mut p.torque_ext, order);
        g(&mut p.force_contact, order);
        g(&mut p.torque_contact, order);
        let mut new_index = vec![0u32; n];
        for (k, &o) in order.iter().enumerate() {
            new_index[o as usize] = k as u32;
        }
        for c in &mut self.contacts.pairs {
            let (a, b) = (new_index[c.i as usize], new_index[c.j as usize]);
            if a < b {
                (c.i, c.j) = (a, b);
            } else {
                (c.i, c.j) = (b, a);
                c.spring_m = -c.spring_m;
            }
        }
        self.contacts.pairs.sort_by_key(|c| (c.i, c.j));
        let stride = self.contacts.wall_stride;
        let ws = std::mem::take(&mut self.contacts.wall_spring);
        for &o in order {
            let o = o as usize;
            self.contacts
                .wall_spring
                .extend_from_slice(&ws[o * stride..(o + 1) * stride]);
        }
        self.nlist = None;
        Ok(())
    }

    /// Keeps the particles for which `keep(index)` is true; contacts and wall springs are
    /// remapped, the neighbour list is rebuilt on the next step.
    pub fn remove_particles(&mut self, keep: impl Fn(usize) -> bool) {
        let n = self.particles.len();
        let mask: Vec<bool> = (0..n).map(&keep).collect();
        let mut new_index = vec![u32::MAX; n];
        let mut m = 0u32;
        for k in 0..n {
            if mask[k] {
                new_index[k] = m;
                m += 1;
            }
        }
        self.particles.retain(&mask);
        let pairs = std::mem::take(&mut self.contacts.pairs);
        self.contacts.pairs = pairs
            .into_iter()
            .filter(|c| mask[c.i as usize] && mask[c.j as usize])
            .map(|c| PairContact {
                i: new_index[c.i as usize],
                j: new_index[c.j as usize],
                spring_m: c.spring_m,
            })
            .collect();
        let stride = self.contacts.wall_stride;
        let ws = std::mem::take(&mut self.contacts.wall_spring);
        self.contacts.wall_spring = ws
            .chunks(stride)
            .zip(&mask)
            .filter(|(_, &k)| k)
            .flat_map(|(c, _)| c.iter().copied())
            .collect();
        self.nlist = None;
    }
}

/// Solid fraction in the axis-aligned box [`min_m`, `max_m`): the volume of the spheres whose
/// centres lie in the box over the box volume. Unbiased on average for a homogeneous packing
/// (spheres cut by a face count wholly or not at all, in balance); use boxes several
/// diameters wide, away from walls and the free surface.
pub fn solid_fraction_in_box(
    particles: &Particles,
    min_m: Vector3<f64>,
    max_m: Vector3<f64>,
) -> f64 {
    let inside = |x: &Vector3<f64>| (0..3).all(|a| x[a] >= min_m[a] && x[a] < max_m[a]);
    let solid: f64 = (0..particles.len())
        .filter(|&k| inside(&particles.pos[k]))
        .map(|k| 4.0 / 3.0 * std::f64::consts::PI * particles.radius[k].powi(3))
        .sum();
    let d = max_m - min_m;
    solid / (d.x * d.y * d.z)
}

/// What pass B reads besides the chunk it integrates.
struct IntegrateCtx<'a> {
    cross_start: &'a [u32],
    cross_pair: &'a [u32],
    chunk_pair_start: &'a [u32],
    touch_count: &'a [u32],
    touching: &'a [u32],
    pi: &'a [u32],
    pj: &'a [u32],
    pout: &'a [PairOut],
    wrow: &'a [u32],
    wout: &'a [WallOut],
    pos_at_build: &'a [Vector3<f64>],
    mass: &'a [f64],
    inertia: &'a [f64],
    material: &'a [u16],
    fixed: &'a [bool],
    fe: &'a [Vector3<f64>],
    te: &'a [Vector3<f64>],
    buoyancy: &'a [f64],
    g: Vector3<f64>,
    dt: f64,
    wrap: Wrap,
    size: [f64; 3],
    periodic: [bool; 3],
}

#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn integrate_chunk(
    ctx: &IntegrateCtx<'_>,
    first: usize,
    x: &mut [Vector3<f64>],
    v: &mut [Vector3<f64>],
    w: &mut [Vector3<f64>],
    q: &mut [UnitQuaternion<f64>],
    fc: &mut [Vector3<f64>],
    tc: &mut [Vector3<f64>],
) -> (f64, usize) {
    #[cfg(target_arch = "x86_64")]
    {
        if crate::simd::level().avx2() {
            // SAFETY: AVX2 is present (detected).
            return unsafe { integrate_chunk_avx2(ctx, first, x, v, w, q, fc, tc) };
        }
    }
    integrate_chunk_body(ctx, first, x, v, w, q, fc, tc)
}

/// [`integrate_chunk`] compiled for AVX2 (no FMA: bitwise the baseline's results).
#[allow(clippy::too_many_arguments)]
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn integrate_chunk_avx2(
    ctx: &IntegrateCtx<'_>,
    first: usize,
    x: &mut [Vector3<f64>],
    v: &mut [Vector3<f64>],
    w: &mut [Vector3<f64>],
    q: &mut [UnitQuaternion<f64>],
    fc: &mut [Vector3<f64>],
    tc: &mut [Vector3<f64>],
) -> (f64, usize) {
    integrate_chunk_body(ctx, first, x, v, w, q, fc, tc)
}

/// Pass B over the particles `first..first + x.len()`: gathers each one's pair and wall
/// forces and integrates it. Returns the largest squared displacement since the list build and
/// the first particle with a non-finite state (`usize::MAX` if none). A function of its own so
/// that its loop keeps its pointers in registers.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn integrate_chunk_body(
    ctx: &IntegrateCtx<'_>,
    first: usize,
    x: &mut [Vector3<f64>],
    v: &mut [Vector3<f64>],
    w: &mut [Vector3<f64>],
    q: &mut [UnitQuaternion<f64>],
    fc: &mut [Vector3<f64>],
    tc: &mut [Vector3<f64>],
) -> (f64, usize) {
    let IntegrateCtx {
        cross_start,
        cross_pair,
        chunk_pair_start,
        touch_count,
        touching,
        pi,
        pj,
        pout,
        wrow,
        wout,
        pos_at_build,
        mass,
        inertia,
        material,
        fixed,
        fe,
        te,
        buoyancy,
        g,
        dt,
        wrap,
        size,
        periodic,
    } = *ctx;
    let len = x.len();
    assert!(
        v.len() == len && w.len() == len && q.len() == len && fc.len() == len && tc.len() == len
    );
    // The gather, in ascending partner order for every particle p of the chunk (so bitwise
    // the order of a gather over p's pairs sorted by partner): first the cross pairs (i, p)
    // with i in an earlier chunk, ascending i, then the touching pairs of this chunk in pair
    // order (sorted by (i, j)): for p, the (i, p) with i < p come before the (p, j). Pairs not
    // touching have zero records (see `PairOut`) or are not in the touching list; adding a
    // zero to a sum that starts at +0 changes no bit. A j side in a later chunk is one of that
    // chunk's cross pairs, so it is skipped here.
    // f + x (-1) is f - x bitwise, so the sign of the j side is a multiplication.
    for k in 0..len {
        let i = first + k;
        let mut f = Vector3::zeros();
        let mut t = Vector3::zeros();
        // SAFETY: the cross CSR was built for these n particles; its entries name pairs of
        // the list (< n_pairs = pout.len()).
        let (c0, c1) = unsafe { (at(cross_start, i) as usize, at(cross_start, i + 1) as usize) };
        for &pq in &cross_pair[c0..c1] {
            // SAFETY: as above.
            let o = unsafe { &*pout.as_ptr().add(pq as usize) };
            f += o.force * -1.0;
            t += o.n_cross_ft * o.arm_m[1];
        }
        fc[k] = f;
        tc[k] = t;
    }
    {
        let c = first / PARTICLE_CHUNK;
        let base = chunk_pair_start[c] as usize;
        let own = &touching[base..base + touch_count[c] as usize];
        let fcs = &mut fc[..];
        let tcs = &mut tc[..];
        for &kl in own {
            let kp = base + kl as usize;
            // SAFETY: kp < n_pairs (a touching pair of this chunk); i lies in this chunk,
            // so i - first < len; j > i.
            unsafe {
                let o = &*pout.as_ptr().add(kp);
                let li = at(pi, kp) as usize - first;
                let lj = at(pj, kp) as usize - first;
                debug_assert!(li < len);
                let fi = fcs.get_unchecked_mut(li);
                *fi += o.force * 1.0;
                let ti = tcs.get_unchecked_mut(li);
                *ti += o.n_cross_ft * o.arm_m[0];
                if lj < len {
                    let fj = fcs.get_unchecked_mut(lj);
                    *fj += o.force * -1.0;
                    let tj = tcs.get_unchecked_mut(lj);
                    *tj += o.n_cross_ft * o.arm_m[1];
                }
            }
        }
    }
    let mut md2 = 0.0f64;
    let mut bad = usize::MAX;
    for k in 0..x.len() {
        let i = first + k;
        // SAFETY: the wall CSR was built for these n particles.
        let (w0, w1) = unsafe { (at(wrow, i) as usize, at(wrow, i + 1) as usize) };
        let mut f = fc[k];
        let mut t = tc[k];
        for o in &wout[w0..w1] {
            if o.touching {
                f += o.force;
                t += o.torque;
            }
        }
        fc[k] = f;
        tc[k] = t;
        // SAFETY: i < n and all per-particle arrays have length n; materials were
        // checked against the buoyancy table's length in `validate`.
        let (fixed_i, m_i, mat_i, fe_i, te_i, inertia_i, x0) = unsafe {
            (
                at(fixed, i),
                at(mass, i),
                at(material, i) as usize,
                at(fe, i),
                at(te, i),
                at(inertia, i),
                at(pos_at_build, i),
            )
        };
        if !fixed_i {
            // SAFETY: as above.
            let weight = g * (m_i * unsafe { at(buoyancy, mat_i) });
            v[k] += (f + fe_i + weight) * (dt / m_i);
            w[k] += (t + te_i) * (dt / inertia_i);
        }
        let mut xn = x[k] + v[k] * dt;
        for a in 0..3 {
            if periodic[a] {
                let len = size[a];
                if xn[a] >= len {
                    xn[a] -= len;
                }
                if xn[a] < 0.0 {
                    xn[a] += len;
                    if xn[a] >= len {
                        xn[a] = 0.0;
                    }
                }
            }
        }
        x[k] = xn;
        // q <- normalise(q + dt/2 (0, omega) q): first-order exponential map, no
        // trigonometry; orientation does not feed back into sphere dynamics.
        let wq = nalgebra::Quaternion::from_parts(0.0, w[k] * (0.5 * dt));
        let qq = q[k].into_inner();
        q[k] = UnitQuaternion::new_normalize(qq + wq * qq);
        let d2 = wrap.apply(xn - x0).norm_squared();
        if !(d2.is_finite() && v[k].iter().all(|c| c.is_finite())) && bad == usize::MAX {
            bad = i;
        }
        md2 = md2.max(d2);
    }
    (md2, bad)
}

/// `s[i]` without the bounds check, for the hot loops.
///
/// # Safety
/// `i < s.len()`.
#[inline(always)]
unsafe fn at<T: Copy>(s: &[T], i: usize) -> T {
    debug_assert!(i < s.len());
    // SAFETY: the caller guarantees i < s.len().
    unsafe { *s.get_unchecked(i) }
}

/// `x > 0` (false for NaN).
pub(crate) fn positive(x: f64) -> bool {
    x > 0.0
}

/// Deterministic reduction of overlap-guard violations: largest fraction, then lowest index.
fn pick_worst(
    a: Option<(f64, usize, f64)>,
    b: Option<(f64, usize, f64)>,
) -> Option<(f64, usize, f64)> {
    match (a, b) {
        (None, x) | (x, None) => x,
        (Some(x), Some(y)) => {
            if y.0 > x.0 || (y.0 == x.0 && y.1 < x.1) {
                Some(y)
            } else {
                Some(x)
            }
        }
    }
}
