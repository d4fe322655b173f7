//! The coupling with the fluid kernel: drag on a simple-cubic array of fixed spheres against
//! Sangani & Acrivos (docs/validation.md, "Drag on a simple-cubic array of spheres"), torque on a
//! rotating sphere against 8 pi mu a^3 omega,
//! the sign and mirror symmetry of the force, and exact momentum conservation of fluid plus
//! particle in a periodic box.

use lbdem::coupling::{BWeight, Coupling, CouplingParams, SolidFractionMethod};
use lbdem::lbm::{Collision, Fluid, FluidParams, Grid, PartialSolid, Precision};
use lbdem::testing::packing::unit_lattice;
use lbdem::units::FluidUnits;
use nalgebra::Vector3;
use std::f64::consts::PI;

/// Sangani & Acrivos (1982) eq. 60 coefficients (docs/validation.md, "Drag on a simple-cubic
/// array of spheres").
const SA_Q: [f64; 31] = [
    1.000000, 1.418649, 2.012564, 2.331523, 2.564809, 2.584787, 2.873609, 3.340163, 3.536763,
    3.504092, 3.253622, 2.689757, 2.037769, 1.809341, 1.877347, 1.534685, 0.9034708, 0.2857896,
    -0.5512626, -1.278724, 1.013350, 5.492491, 4.615388, -0.5736023, -2.865924, -4.709215,
    -6.870076, 0.1455304, 12.51891, 9.742811, -5.566269,
];

fn sangani_acrivos(chi: f64) -> f64 {
    SA_Q.iter()
        .enumerate()
        .map(|(s, q)| q * chi.powi(s as i32))
        .sum()
}

/// Mean physical velocity over every cell of the box (the superficial velocity).
fn mean_velocity(fluid: &Fluid, params: &FluidParams) -> [f64; 3] {
    let n = fluid.grid().cells();
    let mut rho = vec![0.0; n];
    let mut u = vec![[0.0; 3]; n];
    fluid.macroscopic(params, &mut rho, &mut u);
    let mut s = [0.0; 3];
    for v in &u {
        for a in 0..3 {
            s[a] += v[a];
        }
    }
    s.map(|x| x / n as f64)
}

struct Drag {
    k: f64,
    force: Vector3<f64>,
    u: [f64; 3],
}

/// Steady Stokes drag on one fixed sphere of diameter `d` cells in a periodic cube of side
/// L = d / chi, driven by a body force along x. K = F / ((1 - phi) 6 pi mu a U): the body force
/// acts on the fluid only, so the sphere's hydrodynamic force is (1 - phi) times the force
/// G L^3 of the pressure-gradient problem that K refers to (Hasimoto 1959: the mean pressure
/// gradient balances the total force per sphere).
fn array_drag(d: f64, chi: f64, collision: Collision, tau: f64, cp: CouplingParams) -> Drag {
    let l = (d / chi).round() as usize;
    let grid = Grid {
        n: [l; 3],
        periodic: [true; 3],
    };
    let mut fluid = Fluid::new(grid, Precision::F64).unwrap();
    let g = 1e-6;
    let params = FluidParams {
        body_force: [g, 0.0, 0.0],
        collision,
        ..FluidParams::bgk(tau)
    };
    let units = unit_lattice(tau);
    let centre = [Vector3::new(l as f64 / 2.0, l as f64 / 2.0, l as f64 / 2.0)];
    let mut c = Coupling::new();
    let mut psm = PartialSolid::new();
    c.build(
        grid.n,
        grid.periodic,
        &units,
        &cp,
        &centre,
        &[Vector3::zeros()],
        &[Vector3::zeros()],
        &[d / 2.0],
        &mut psm,
    );
    let nu = params.nu();
    let mut f = [Vector3::zeros()];
    let mut t = [Vector3::zeros()];
    let mut last = 0.0;
    // Converged when U changes by less than 1e-7 relative over a tenth of a viscous time.
    let check = ((l * l) as f64 / (10.0 * nu)) as usize;
    for it in 0..200 {
        for _ in 0..check {
            fluid.step(&params, &mut psm);
        }
        let u = mean_velocity(&fluid, &params)[0];
        if it > 2 && ((u - last) / u).abs() < 1e-7 {
            break;
        }
        last = u;
    }
    c.forces(&psm, &units, &centre, grid.n, grid.periodic, &mut f, &mut t);
    let u = mean_velocity(&fluid, &params);
    let a = d / 2.0;
    let phi = PI / 6.0 * chi.powi(3);
    let k = f[0].x / ((1.0 - phi) * 6.0 * PI * nu * a * u[0]);
    Drag { k, force: f[0], u }
}

#[test]
fn drag_on_simple_cubic_array() {
    // Measured on 2026-12-13 (d = cells per diameter, chi = 0.5, K_ref = 2.8420; f64, cell
    // decomposition n = 8; the solid collision of lbm::kernel::psm_pair):
    //   eq. 2.10, BGK tau = 0.8: d = 8: 2.636 (-7.2%)
    //   eq. 2.10, TRT tau = 0.8: d = 8: 2.578 (-9.3%)
    //   eq. 2.10, BGK tau = 1:   d = 6: 2.247 (-21%), d = 8: 2.479 (-12.8%)
    //   B = eps,  BGK tau = 1:   d = 8: 2.741 (-3.5%); TRT tau = 1: d = 8: 2.776 (-2.3%)
    // At tau near 1 eq. 2.10 misses the 10% target at d = 8 and B = eps meets it (and 5% at
    // d = 16: +1.5% BGK, +2.0% TRT, `lbdem bench accuracy drag --tau 1 --d 16`, f32). The IMB
    // sphere acts slightly smaller than its nominal radius with eq. 2.10, more so at larger
    // tau; the error falls with resolution.
    let chi = 0.5;
    let k_ref = sangani_acrivos(chi);
    assert!((k_ref - 2.8420).abs() < 1e-3, "{k_ref}");
    let cd = SolidFractionMethod::CellDecomposition { subsamples: 8 };
    let trt = Collision::Trt { magic: 3.0 / 16.0 };
    let mut errs = Vec::new();
    for (d, collision, tau, b_weight, tol) in [
        (8.0, Collision::Bgk, 0.8, BWeight::NobleTorczynski, 0.10),
        (8.0, trt, 0.8, BWeight::NobleTorczynski, 0.10),
        (8.0, Collision::Bgk, 1.0, BWeight::Epsilon, 0.05),
        (8.0, trt, 1.0, BWeight::Epsilon, 0.05),
        (6.0, Collision::Bgk, 1.0, BWeight::NobleTorczynski, 0.25),
        (8.0, Collision::Bgk, 1.0, BWeight::NobleTorczynski, 0.15),
    ] {
        let r = array_drag(
            d,
            chi,
            collision,
            tau,
            CouplingParams {
                method: cd,
                b_weight,
                tau,
            },
        );
        let err = r.k / k_ref - 1.0;
        println!(
            "d = {d}, {collision:?}, tau = {tau}, {b_weight:?}: K = {:.4} (ref {k_ref:.4}, {:+.2}%), F = {:?}, U = {:?}",
            r.k,
            err * 100.0,
            r.force,
            r.u
        );
        // Sign: the fluid drags the sphere downstream, no lift or side force in Stokes flow.
        assert!(r.force.x > 0.0);
        assert!(r.force.y.abs() < 1e-8 * r.force.x && r.force.z.abs() < 1e-8 * r.force.x);
        assert!(err.abs() < tol, "d = {d}: K = {} vs {k_ref}", r.k);
        errs.push(err.abs());
    }
    // Refinement reduces the error (eq. 2.10, BGK tau = 1, d = 6 -> 8).
    assert!(errs[5] < errs[4], "{errs:?}");
}

#[test]
fn torque_on_rotating_sphere() {
    // A sphere of radius a = 5 cells spinning about z in a periodic box of 40 cells (a/L = 1/8:
    // the periodic images change the torque by O((a/L)^3) = 2e-3). Steady Stokes torque
    // -8 pi mu a^3 omega (the fluid resists the spin).
    let l = 40;
    let a = 5.0;
    let tau = 0.8;
    let grid = Grid {
        n: [l; 3],
        periodic: [true; 3],
    };
    let mut fluid = Fluid::new(grid, Precision::F64).unwrap();
    let params = FluidParams::bgk(tau);
    let units = unit_lattice(tau);
    let cp = CouplingParams::paper(tau);
    let x = [Vector3::new(20.0, 20.0, 20.0)];
    let w = [Vector3::new(0.0, 0.0, 2e-4)];
    let mut c = Coupling::new();
    let mut psm = PartialSolid::new();
    c.build(
        grid.n,
        grid.periodic,
        &units,
        &cp,
        &x,
        &[Vector3::zeros()],
        &w,
        &[a],
        &mut psm,
    );
    let mut f = [Vector3::zeros()];
    let mut t = [Vector3::zeros()];
    let mut last = 0.0;
    for it in 0..100 {
        for _ in 0..100 {
            fluid.step(&params, &mut psm);
        }
        c.forces(&psm, &units, &x, grid.n, grid.periodic, &mut f, &mut t);
        if it > 3 && ((t[0].z - last) / t[0].z).abs() < 1e-5 {
            break;
        }
        last = t[0].z;
    }
    let mu = params.nu();
    let stokes = -8.0 * PI * mu * a.powi(3) * w[0].z;
    println!(
        "torque {:?}, Stokes {stokes:.4e}, ratio {:.4}, force {:?}",
        t[0],
        t[0].z / stokes,
        f[0]
    );
    assert!(
        (t[0].z / stokes - 1.0).abs() < 0.05,
        "{} vs {stokes}",
        t[0].z
    );
    assert!(t[0].x.abs() < 1e-6 * stokes.abs() && t[0].y.abs() < 1e-6 * stokes.abs());
    assert!(f[0].norm() < 1e-6 * stokes.abs() / a);
}

#[test]
fn mirror_symmetric_spheres_get_mirror_symmetric_forces() {
    // Two fixed spheres mirror images about the plane x = 16 (a cell face) in a flow along y
    // driven by a body force, walls at x = 0 and 32: F_x mirrors, F_y is equal, no F_z.
    let grid = Grid {
        n: [32, 24, 16],
        periodic: [false, true, true],
    };
    let tau = 0.8;
    let mut fluid = Fluid::new(grid, Precision::F64).unwrap();
    let params = FluidParams {
        body_force: [0.0, 2e-6, 0.0],
        ..FluidParams::bgk(tau)
    };
    let units = unit_lattice(tau);
    let cp = CouplingParams::paper(tau);
    let x = [
        Vector3::new(11.3, 10.2, 8.0),
        Vector3::new(32.0 - 11.3, 10.2, 8.0),
    ];
    let mut c = Coupling::new();
    let mut psm = PartialSolid::new();
    c.build(
        grid.n,
        grid.periodic,
        &units,
        &cp,
        &x,
        &[Vector3::zeros(); 2],
        &[Vector3::zeros(); 2],
        &[3.5, 3.5],
        &mut psm,
    );
    for _ in 0..600 {
        fluid.step(&params, &mut psm);
    }
    let mut f = [Vector3::zeros(); 2];
    let mut t = [Vector3::zeros(); 2];
    c.forces(&psm, &units, &x, grid.n, grid.periodic, &mut f, &mut t);
    println!("F0 {:?}\nF1 {:?}\nT0 {:?}\nT1 {:?}", f[0], f[1], t[0], t[1]);
    let s = f[0].norm();
    assert!(f[0].y > 0.0 && f[0].x != 0.0);
    assert!((f[0].x + f[1].x).abs() < 1e-9 * s, "{} {}", f[0].x, f[1].x);
    assert!((f[0].y - f[1].y).abs() < 1e-9 * s);
    assert!(f[0].z.abs() < 1e-9 * s && f[1].z.abs() < 1e-9 * s);
    // Torques: T_z flips with the mirror, T_x and T_y follow pseudo-vector rules.
    let ts = t[0].norm();
    assert!((t[0].z + t[1].z).abs() < 1e-9 * ts);
    assert!((t[0].x - t[1].x).abs() < 1e-9 * ts && (t[0].y + t[1].y).abs() < 1e-9 * ts);
}

#[test]
fn momentum_of_fluid_plus_particle_is_conserved() {
    // A free sphere launched through fluid at rest in a periodic box, no gravity, f64. Each
    // fluid step: build, fluid step, forces, then the particle's momentum takes the impulse
    // F dt and it moves (explicit Euler). Fluid plus particle momentum stays at its initial
    // value to round-off, in SI.
    let units = FluidUnits::from_tau(1e-4, 1000.0, 1e-3, 0.9);
    let n = [24, 20, 20];
    let grid = Grid {
        n,
        periodic: [true; 3],
    };
    let mut fluid = Fluid::new(grid, Precision::F64).unwrap();
    let params = FluidParams::bgk(units.tau);
    let cp = CouplingParams::paper(units.tau);
    let r_m = 3.5 * units.dx_m;
    let mass_kg = 2500.0 * 4.0 / 3.0 * PI * r_m.powi(3);
    let inertia = 0.4 * mass_kg * r_m * r_m;
    let mut x = [Vector3::new(7.3, 10.1, 9.6) * units.dx_m];
    let mut v = [Vector3::new(0.04, 0.01, -0.005) * units.dx_m / units.dt_s];
    let mut w = [Vector3::new(0.0, 0.0, 0.01) / units.dt_s];
    let p0 = v[0] * mass_kg;
    let mut c = Coupling::new();
    let mut psm = PartialSolid::new();
    let mut f = [Vector3::zeros()];
    let mut t = [Vector3::zeros()];
    let fluid_momentum = |fl: &Fluid| {
        let p = fl.total_momentum();
        Vector3::new(p[0], p[1], p[2]) * units.rho_kg_m3 * units.dx_m.powi(4) / units.dt_s
    };
    let mut worst = 0.0f64;
    let box_m = [
        n[0] as f64 * units.dx_m,
        n[1] as f64 * units.dx_m,
        n[2] as f64 * units.dx_m,
    ];
    for _ in 0..300 {
        c.build(n, [true; 3], &units, &cp, &x, &v, &w, &[r_m], &mut psm);
        fluid.step(&params, &mut psm);
        c.forces(&psm, &units, &x, n, [true; 3], &mut f, &mut t);
        v[0] += f[0] * units.dt_s / mass_kg;
        w[0] += t[0] * units.dt_s / inertia;
        x[0] += v[0] * units.dt_s;
        for a in 0..3 {
            x[0][a] = x[0][a].rem_euclid(box_m[a]);
        }
        let total = fluid_momentum(&fluid) + v[0] * mass_kg;
        worst = worst.max((total - p0).norm() / p0.norm());
    }
    let moved = (v[0] - p0 / mass_kg).norm() / (p0.norm() / mass_kg);
    println!(
        "relative momentum drift {worst:.2e}; particle velocity changed by {:.1}%",
        moved * 100.0
    );
    assert!(
        moved > 0.05,
        "the fluid should have slowed the particle: {moved}"
    );
    assert!(worst < 1e-10, "{worst}");
}

#[test]
#[ignore]
fn drag_table() {
    // The full resolution table (minutes): `cargo test --release --test suite
    // coupling_fluid::drag_table -- --ignored --nocapture`. DRAG_D selects the diameters (default 6,8,12,16).
    let k_ref = sangani_acrivos(0.5);
    let ds: Vec<f64> = std::env::var("DRAG_D")
        .ok()
        .map(|s| s.split(',').filter_map(|x| x.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![6.0, 8.0, 12.0, 16.0]);
    let cd = SolidFractionMethod::CellDecomposition { subsamples: 8 };
    for &d in &ds {
        for (collision, tau, b_weight) in [
            (Collision::Bgk, 0.8, BWeight::NobleTorczynski),
            (
                Collision::Trt { magic: 3.0 / 16.0 },
                0.8,
                BWeight::NobleTorczynski,
            ),
        ] {
            let r = array_drag(
                d,
                0.5,
                collision,
                tau,
                CouplingParams {
                    method: cd,
                    b_weight,
                    tau,
                },
            );
            println!(
                "d = {d}, {collision:?}, tau = {tau}, {b_weight:?}: K = {:.4} ({:+.2}%)",
                r.k,
                (r.k / k_ref - 1.0) * 100.0
            );
        }
    }
}
