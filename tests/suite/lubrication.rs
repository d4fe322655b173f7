//! Sub-grid normal lubrication (`lbdem::dem::lubrication`) in the coupled solver, against
//! analytic and measured results:
//!
//! - a sphere driven at a slow constant speed towards a plane wall: the hydrodynamic force
//!   (the fluid's coupling force plus the lubrication force) against Brenner's (1961) exact
//!   Stokes result 6 pi mu a U lambda(h / a), at 3 and 6 cells per diameter (12 is ignored:
//!   minutes), with and without the correction;
//! - two equal spheres driven towards each other: the force against the squeeze asymptote of
//!   Jeffrey & Onishi (1984), 3 pi mu a^2 V / (2 h) (V the relative speed), with its
//!   logarithmic correction;
//! - a sphere hitting the floor: the rebound against the measured wet restitution of Gondret,
//!   Lance & Petit (2002) and Joseph et al. (2001) at two Stokes numbers.
//!
//! Everything runs through `Dem::step` with the coupling's force as the external force, as
//! the coupled run does (`State::advance`): the driven spheres are fixed particles, which keep
//! their prescribed velocity.

use lbdem::coupling::{Coupling, CouplingParams};
use lbdem::dem::lubrication::{brenner_lambda, squeeze_force_spheres, Lubrication};
use lbdem::dem::{Dem, DemDomain, DemParams, Material, Particles};
use lbdem::job::spec::{DEFAULT_LUBRICATION_CUTOFF_CELLS, DEFAULT_LUBRICATION_ROUGHNESS_DIAMETERS};
use lbdem::lbm::{Fluid, FluidParams, Grid, PartialSolid, Precision};
use lbdem::units::FluidUnits;
use nalgebra::Vector3;
use std::f64::consts::PI;

const D_M: f64 = 1e-3;
const RHO_F: f64 = 1000.0;

/// A fluid box with a DEM inside, stepped as the coupled run steps.
struct Rig {
    units: FluidUnits,
    grid: Grid,
    fluid: Fluid,
    psm: PartialSolid,
    coupling: Coupling,
    cp: CouplingParams,
    fp: FluidParams,
    dem: Dem,
    params: DemParams,
    substeps: usize,
}

impl Rig {
    /// `cells` per axis of spacing D_M / `cells_per_d`, viscosity `mu`, relaxation `tau`.
    #[allow(clippy::too_many_arguments)]
    fn new(
        cells_per_d: usize,
        box_d: [usize; 3],
        periodic: [bool; 3],
        mu: f64,
        tau: f64,
        particles: Particles,
        material: Material,
        gravity: f64,
        lubrication: Option<(f64, f64)>,
        substeps: usize,
    ) -> Self {
        let dx = D_M / cells_per_d as f64;
        let units = FluidUnits::from_tau(dx, RHO_F, mu, tau);
        let n = box_d.map(|b| b * cells_per_d);
        let grid = Grid { n, periodic };
        let size_m = n.map(|c| c as f64 * dx);
        let dem = Dem::new(DemDomain { size_m, periodic }, particles, Vec::new());
        let params = DemParams {
            dt_s: units.dt_s / substeps as f64,
            gravity_m_s2: Vector3::new(0.0, -gravity, 0.0),
            fluid_density_kg_m3: RHO_F,
            materials: vec![material],
            skin_m: 0.25 * D_M,
            max_overlap_fraction: 0.3,
            lubrication: lubrication.map(|(cutoff_cells, roughness_d)| Lubrication {
                viscosity_pa_s: mu,
                cutoff_m: cutoff_cells * dx,
                min_gap_m: roughness_d * D_M,
            }),
        };
        Self {
            units,
            grid,
            fluid: Fluid::new(grid, Precision::F64).unwrap(),
            psm: PartialSolid::new(),
            coupling: Coupling::new(),
            cp: CouplingParams::paper(tau),
            fp: FluidParams::bgk(tau),
            dem,
            params,
            substeps,
        }
    }

    /// One fluid step and its DEM sub-steps (`State::advance`'s coupled step).
    fn step(&mut self) {
        let p = &mut self.dem.particles;
        self.coupling.build(
            self.grid.n,
            self.grid.periodic,
            &self.units,
            &self.cp,
            &p.pos,
            &p.vel,
            &p.omega,
            &p.radius,
            &mut self.psm,
        );
        self.fluid.step(&self.fp, &mut self.psm);
        self.coupling.forces(
            &self.psm,
            &self.units,
            &p.pos,
            self.grid.n,
            self.grid.periodic,
            &mut p.force_ext,
            &mut p.torque_ext,
        );
        self.dem.step(&self.params, self.substeps).unwrap();
    }

    /// Fluid force plus lubrication force on particle `k` in the last step (N): the coupling
    /// force of the positions the step started from, and the lubrication of its last sub-step
    /// (with one sub-step per fluid step, the same positions).
    fn hydro_force(&self, k: usize) -> Vector3<f64> {
        let lub = self
            .dem
            .lubrication_force()
            .get(k)
            .copied()
            .unwrap_or_default();
        self.dem.particles.force_ext[k] + lub
    }
}

fn material(density: f64, youngs_modulus_pa: f64, restitution: f64) -> Material {
    Material {
        density_kg_m3: density,
        youngs_modulus_pa,
        poisson_ratio: 0.24,
        restitution,
        friction: 0.0,
    }
}

/// A sphere of diameter D_M driven at constant speed towards the floor (y = 0) of a box
/// periodic in x and z, from a gap of 1.5 d: per requested gap (in diameters), the ratio of
/// the hydrodynamic force to Brenner's 6 pi mu a U lambda at that gap.
fn wall_approach(
    cells_per_d: usize,
    tau: f64,
    lubrication: Option<(f64, f64)>,
    gaps_d: &[f64],
) -> Vec<f64> {
    // The sphere crosses one diameter in 10 viscous times d^2/nu,
    // so the flow is quasi-steady and Re = U d / nu = 0.1.
    let mu = 0.1;
    let (box_d, a) = ([8, 8, 8], 0.5 * D_M);
    let mut parts = Particles::default();
    let x0 = 4.0 * D_M + 0.25 * D_M / cells_per_d as f64;
    parts.push_sphere(0, Vector3::new(x0, a + 1.5 * D_M, x0), a, 2000.0, 0);
    parts.fixed[0] = true;
    let mut rig = Rig::new(
        cells_per_d,
        box_d,
        [true, false, true],
        mu,
        tau,
        parts,
        material(2000.0, 1e6, 0.65),
        0.0,
        lubrication,
        1,
    );
    let nu_l = rig.units.nu_lattice();
    let n = cells_per_d as f64;
    let u_lattice = nu_l / (10.0 * n);
    let u = rig.units.velocity_to_si(u_lattice);
    rig.dem.particles.vel[0] = Vector3::new(0.0, -u, 0.0);
    let mut out = Vec::new();
    let mut next = 0;
    while next < gaps_d.len() {
        let gap = rig.dem.particles.pos[0].y - a;
        rig.step();
        if gap <= gaps_d[next] * D_M {
            let f = rig.hydro_force(0).y;
            let brenner = 6.0 * PI * mu * a * u * brenner_lambda(gap / a);
            out.push(f / brenner);
            next += 1;
        }
    }
    out
}

const GAPS_D: [f64; 7] = [1.0, 0.5, 0.25, 0.1, 0.05, 0.02, 0.01];

fn print_row(label: &str, r: &[f64]) {
    let cells: Vec<String> = r
        .iter()
        .map(|x| format!("{:+6.1}%", 100.0 * (x - 1.0)))
        .collect();
    println!("{label:<28} {}", cells.join(" "));
}

/// Two equal spheres of diameter D_M driven towards each other along x at relative speed V in
/// a periodic box, from a gap of 1 d: per requested gap (in diameters), the ratio of the force
/// on the first sphere (against its motion) to the two-term squeeze asymptote.
fn sphere_pair(
    cells_per_d: usize,
    tau: f64,
    lubrication: Option<(f64, f64)>,
    gaps_d: &[f64],
) -> Vec<f64> {
    let mu = 0.1;
    let a = 0.5 * D_M;
    let box_d = [10, 6, 6];
    let off = 0.25 * D_M / cells_per_d as f64;
    let c = Vector3::new(5.0 * D_M, 3.0 * D_M + off, 3.0 * D_M + off);
    let half = a + 0.5 * D_M;
    let mut parts = Particles::default();
    parts.push_sphere(0, c - Vector3::new(half, 0.0, 0.0), a, 2000.0, 0);
    parts.push_sphere(1, c + Vector3::new(half, 0.0, 0.0), a, 2000.0, 0);
    parts.fixed = vec![true, true];
    let mut rig = Rig::new(
        cells_per_d,
        box_d,
        [true; 3],
        mu,
        tau,
        parts,
        material(2000.0, 1e6, 0.65),
        0.0,
        lubrication,
        1,
    );
    // As at the wall: one diameter of relative approach in 10 viscous times.
    let v = rig
        .units
        .velocity_to_si(rig.units.nu_lattice() / (10.0 * cells_per_d as f64));
    rig.dem.particles.vel[0] = Vector3::new(0.5 * v, 0.0, 0.0);
    rig.dem.particles.vel[1] = Vector3::new(-0.5 * v, 0.0, 0.0);
    let mut out = Vec::new();
    let mut next = 0;
    while next < gaps_d.len() {
        let p = &rig.dem.particles;
        let gap = (p.pos[1].x - p.pos[0].x) - 2.0 * a;
        rig.step();
        if gap <= gaps_d[next] * D_M {
            let f = -rig.hydro_force(0).x;
            // Jeffrey & Onishi (1984): F = 6 pi mu a (V/2) (X11 - X12), X11 - X12 =
            // 1/(2 xi) + 9/20 ln(1/xi) + O(1), xi = h/a; the first term is
            // `squeeze_force_spheres`.
            let xi = gap / a;
            let reference = squeeze_force_spheres(mu, a, a, gap, v)
                + 6.0 * PI * mu * a * 0.5 * v * 0.45 * (1.0 / xi).ln();
            out.push(f / reference);
            next += 1;
        }
    }
    out
}

/// A sphere of diameter D_M and density 20 rho_f released towards the floor of a box periodic
/// in x and z: `start_gap_d` above it, at rest under `gravity` or launched at `launch_m_s`.
/// Returns the Stokes number of the impact St = rho_p v d / (9 mu) and the restitution
/// e = (largest rebound speed) / (largest approach speed) of the first collision, the
/// definition of Gondret et al. (2002) and Joseph et al. (2001), both from the trajectory.
#[allow(clippy::too_many_arguments)]
fn bounce(
    tau: f64,
    gravity: f64,
    launch_m_s: f64,
    start_gap_d: f64,
    height_d: usize,
    lubrication: Option<(f64, f64)>,
    restitution_dry: f64,
) -> (f64, f64) {
    let cells_per_d = 6;
    let mu = 1e-3;
    let rho_p = 20.0 * RHO_F;
    let a = 0.5 * D_M;
    let off = 0.25 * D_M / cells_per_d as f64;
    let mut parts = Particles::default();
    parts.push_sphere(
        0,
        Vector3::new(3.0 * D_M + off, a + start_gap_d * D_M, 3.0 * D_M + off),
        a,
        rho_p,
        0,
    );
    parts.vel[0] = Vector3::new(0.0, -launch_m_s, 0.0);
    let mut rig = Rig::new(
        cells_per_d,
        [6, height_d, 6],
        [true, false, true],
        mu,
        tau,
        parts,
        // Soft enough for ten sub-steps per fluid step to resolve the contact (about 15 of
        // them), stiff enough for overlaps of a few per cent of the radius.
        material(rho_p, 1e6, restitution_dry),
        gravity,
        lubrication,
        10,
    );
    // Approach: until the sphere touches the floor, or comes to rest on the film above it.
    let mut v_in = 0.0f64;
    let mut steps = 0;
    loop {
        rig.step();
        steps += 1;
        assert!(steps < 100_000, "never reached the floor");
        let p = &rig.dem.particles;
        let (vy, gap) = (p.vel[0].y, p.pos[0].y - a);
        v_in = v_in.max(-vy);
        let stopped = v_in > 0.0 && -vy < 0.02 * v_in && gap < 0.05 * D_M;
        if gap < 0.0 || stopped {
            break;
        }
    }
    // Rebound: the largest upward speed while the sphere could rise half a diameter at the
    // impact speed.
    let window = (0.5 * D_M / (v_in * rig.units.dt_s)).ceil() as usize;
    let mut v_out = 0.0f64;
    for _ in 0..window {
        rig.step();
        v_out = v_out.max(rig.dem.particles.vel[0].y);
    }
    let st = rho_p * v_in * D_M / (9.0 * mu);
    (st, v_out / v_in)
}

/// The job defaults: (cutoff in lattice spacings, roughness in diameters).
const DEFAULT: Option<(f64, f64)> = Some((
    DEFAULT_LUBRICATION_CUTOFF_CELLS,
    DEFAULT_LUBRICATION_ROUGHNESS_DIAMETERS,
));

/// tau of the paper's jobs (docs/design.md, "Departures from the paper").
const TAU: f64 = 0.6;

/// Brenner's test at one resolution: (without, with) the correction, per gap of [`GAPS_D`].
fn brenner_table(cells_per_d: usize) -> (Vec<f64>, Vec<f64>) {
    let none = wall_approach(cells_per_d, TAU, None, &GAPS_D);
    let with = wall_approach(cells_per_d, TAU, DEFAULT, &GAPS_D);
    println!("{:<28} {:?}", "gap / d", GAPS_D);
    print_row(&format!("{cells_per_d} cells/d, none"), &none);
    print_row(&format!("{cells_per_d} cells/d, normal"), &with);
    // Beyond the cutoff the model adds nothing: the same bits.
    assert_eq!(none[0], with[0], "far field changed");
    (none, with)
}

#[test]
fn sphere_approaching_a_wall_follows_brenner_at_3_cells_per_diameter() {
    let (none, with) = brenner_table(3);
    // The far field (gap 1 d): the 3-cell sphere's hydrodynamic radius is smaller than its
    // geometric one (docs/validation.md, "Drag on a simple-cubic array"), here by about 20 %.
    assert!((none[0] - 1.0).abs() < 0.3, "far field {:?}", none[0]);
    // Gaps of a third of a lattice spacing and below (<= 0.1 d): the lattice alone falls far
    // short, the correction brings the force within 10 % of Brenner's.
    for (k, &g) in GAPS_D.iter().enumerate().filter(|(_, &g)| g <= 0.1) {
        assert!((with[k] - 1.0).abs() < 0.10, "gap {g} d: {:?}", with[k]);
        assert!(with[k] > none[k], "gap {g} d");
    }
    assert!(none[6] < 0.5, "the lattice resolves d/100: {:?}", none[6]);
}

#[test]
fn sphere_approaching_a_wall_follows_brenner_at_6_cells_per_diameter() {
    let (none, with) = brenner_table(6);
    assert!((none[0] - 1.0).abs() < 0.1, "far field {:?}", none[0]);
    // At 6 cells the lattice already resolves part of the film that the correction adds
    // (docs/validation.md, "Lubrication"), so no error bound is claimed there; what must hold
    // is that below 0.1 d the corrected force is never further from Brenner's than the
    // lattice's alone, and that its excess shrinks toward contact, where the 1/h term rules.
    for (k, &g) in GAPS_D.iter().enumerate().filter(|(_, &g)| g <= 0.1) {
        assert!(
            (with[k] - 1.0).abs() < (none[k] - 1.0).abs(),
            "gap {g} d: {:?} vs {:?} without",
            with[k],
            none[k]
        );
    }
    assert!((with[6] - 1.0).abs() < (with[4] - 1.0).abs());
    assert!(none[6] < 0.5, "the lattice resolves d/100: {:?}", none[6]);
    assert!((with[6] - 1.0).abs() < (none[6] - 1.0).abs() / 3.0);
}

#[test]
#[ignore = "12 cells per diameter: minutes"]
fn sphere_approaching_a_wall_follows_brenner_at_12_cells_per_diameter() {
    let (_, with) = brenner_table(12);
    for (k, &g) in GAPS_D.iter().enumerate().filter(|(_, &g)| g <= 0.02) {
        assert!((with[k] - 1.0).abs() < 0.25, "gap {g} d: {:?}", with[k]);
    }
}

#[test]
fn two_spheres_approaching_follow_the_squeeze_asymptote() {
    let gaps = [0.2, 0.1, 0.05, 0.02, 0.01];
    let none = sphere_pair(3, TAU, None, &gaps);
    let with = sphere_pair(3, TAU, DEFAULT, &gaps);
    println!("{:<28} {:?}", "gap / d", gaps);
    print_row("pair, 3 cells/d, none", &none);
    print_row("pair, 3 cells/d, normal", &with);
    // The two-term asymptote omits an O(1) term of X^A, a few per cent of it at h <= d/20;
    // the test allows 10 %.
    for (k, &g) in gaps.iter().enumerate().filter(|(_, &g)| g <= 0.05) {
        assert!((with[k] - 1.0).abs() < 0.10, "gap {g} d: {:?}", with[k]);
    }
    assert!(none[4] < 0.5, "the lattice resolves d/100: {:?}", none[4]);
}

/// Wet restitution correlation of Legendre et al. (2006, Chem. Eng. Sci. 61, 3543) through the
/// data of Gondret et al. (2002) and Joseph et al. (2001): e / e_dry = exp(-35 / St).
fn measured_restitution_ratio(st: f64) -> f64 {
    (-35.0 / st).exp()
}

#[test]
fn wet_rebound_follows_the_measured_restitution() {
    let e_dry = 0.65;
    // Settling at St ~ 5 (density 20, tau 0.6, released 6 d above the floor): no rebound in the
    // experiments below St ~ 10.
    let slow = |lub| bounce(0.6, 3.05e-3, 0.0, 6.0, 10, lub, e_dry);
    // Launched at St ~ 100 (tau 0.53, 2 d above the floor).
    let fast = |lub| bounce(0.53, 0.0, 0.045, 2.0, 6, lub, e_dry);
    let (s_none, s_with, f_none, f_with) = (slow(None), slow(DEFAULT), fast(None), fast(DEFAULT));
    for (label, (st, e)) in [
        ("settling, none", s_none),
        ("settling, normal", s_with),
        ("launched, none", f_none),
        ("launched, normal", f_with),
    ] {
        println!(
            "{label:<18} St {st:6.1}  e {e:.3}  e/e_dry {:.3}  measured e/e_dry {:.3}",
            e / e_dry,
            measured_restitution_ratio(st)
        );
    }
    assert!((3.0..8.0).contains(&s_with.0), "St {:?}", s_with.0);
    assert!((60.0..150.0).contains(&f_with.0), "St {:?}", f_with.0);
    // Below St ~ 10 the grain stops on the film; the lattice alone lets it bounce back.
    assert!(
        s_with.1 < 0.05,
        "rebound at St {:.1}: {:.3}",
        s_with.0,
        s_with.1
    );
    assert!(s_none.1 > s_with.1 + 0.1, "{s_none:?} vs {s_with:?}");
    // At St ~ 100 the measured e / e_dry scatters by about +-0.15 around the correlation.
    let r = f_with.1 / e_dry;
    assert!(
        (r - measured_restitution_ratio(f_with.0)).abs() < 0.15 && r < 1.0,
        "e/e_dry {r:.3} at St {:.1}",
        f_with.0
    );
}
