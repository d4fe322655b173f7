//! The particles: a discrete element model of spheres (docs/design.md, "Particles").
//!
//! - State as structure-of-arrays ([`Particles`]), contacts with their tangential springs
//!   ([`Contacts`]), planar walls ([`Wall`]; the domain's non-periodic faces become walls
//!   automatically), a periodic or walled box ([`DemDomain`]).
//! - Contact law: simplified Hertz-Mindlin with tangential history, as LIGGGHTS
//!   `model hertz tangential history` ([`contact`], docs/validation.md). The normal force is not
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
//! rebuilt changes a single bit of the trajectory (tests/suite/dem_determinism.rs). The list is derived
//! data: it is not serialized, and after a resume it is rebuilt from [`Contacts`].
//!
//! **Step layout (performance).** Pass A evaluates each listed pair once (per-pair R*, m* and
//! (R_i + R_j)^2 are fixed at the list build), one task per chunk of [`neighbour::PARTICLE_CHUNK`]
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
//! The contact normal is d (1/r) rather than d / r, and gamma_t = gamma_n sqrt(S_t / S_n)
//! rather than its own square root: one division and one square root fewer per pair, at
//! round-off level. `lbdem bench dem --hash-steps N` fingerprints the state after N steps, so
//! that two builds can be compared bit for bit.

pub mod append;
pub mod contact;
pub mod kernel;
pub mod layout;
pub mod lubrication;
pub mod neighbour;
mod step;

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use contact::{hertz_energy_j, PairCoeffs};
use neighbour::{NeighbourList, SpringSource};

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
    /// Sub-grid normal lubrication ([`lubrication`]); `None` leaves it out (dry runs, and the
    /// default of wet ones). With it the Verlet list also holds the pairs and walls within
    /// `skin_m + cutoff_m`, so that no gap below the cutoff goes unlisted between builds.
    #[serde(default)]
    pub lubrication: Option<lubrication::Lubrication>,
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
/// DEM practice runs at 0.1-0.3 of it (docs/validation.md, "Rayleigh time").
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
    /// Reach of the current list beyond contact (m): the skin, plus the lubrication cutoff.
    #[serde(skip)]
    list_reach_m: f64,
    /// Lubrication force on each particle in the last step (N); empty without lubrication.
    #[serde(skip)]
    lub_force: Vec<Vector3<f64>>,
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
            list_reach_m: 0.0,
            lub_force: Vec::new(),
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

    /// The lubrication force on each particle in the last DEM step (N), empty when the step had
    /// no lubrication. Not part of [`Particles::force_contact`]; held for output and tests.
    pub fn lubrication_force(&self) -> &[Vector3<f64>] {
        &self.lub_force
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
        if let Some(l) = &params.lubrication {
            if !l.is_valid() {
                return bad(format!(
                    "lubrication needs viscosity > 0 and 0 < min gap < cutoff, got {l:?}"
                ));
            }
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
        if params.lubrication.is_some() {
            self.lub_force
                .resize(self.particles.len(), Vector3::zeros());
        } else {
            self.lub_force.clear();
        }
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
        // Pairs within the lubrication cutoff must be listed as well as those that may touch:
        // the list reaches skin + h_c beyond contact, and is still rebuilt after skin / 2 of
        // motion, so that an unlisted pair keeps a gap above h_c. Without lubrication the reach
        // is the skin itself.
        let reach = params.skin_m + params.lubrication.map_or(0.0, |l| l.cutoff_m);
        let stale = self.nlist.as_ref().is_some_and(|l| {
            l.pos_at_build.len() != self.particles.len()
                || l.walls_changed(&self.walls)
                || self.list_reach_m != reach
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
                reach,
                SpringSource::Contacts(
                    &self.contacts.pairs,
                    &self.contacts.wall_spring,
                    self.contacts.wall_stride,
                ),
            );
            self.nlist = Some(l);
            self.max_disp2 = 0.0;
            self.list_reach_m = reach;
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
                    reach,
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

/// `x > 0` (false for NaN).
pub(crate) fn positive(x: f64) -> bool {
    x > 0.0
}

/// `s[i]` without the bounds check, for the hot loops.
///
/// # Safety
/// `i < s.len()`.
#[inline(always)]
pub(crate) unsafe fn at<T: Copy>(s: &[T], i: usize) -> T {
    debug_assert!(i < s.len());
    // SAFETY: the caller guarantees i < s.len().
    unsafe { *s.get_unchecked(i) }
}
