//! A sphere settling under its buoyant weight in a closed box reaches a steady speed, and that
//! speed converges as the resolution grows. The particle is advanced by a small
//! explicit integrator, one step per fluid step, with the hydrodynamic force of eq. 2.12.

use lbdem::coupling::{Coupling, CouplingParams};
use lbdem::lbm::{Fluid, FluidParams, Grid, PartialSolid, Precision};
use lbdem::units::FluidUnits;
use nalgebra::Vector3;
use std::f64::consts::PI;

const D_M: f64 = 1e-3;
const RHO_F: f64 = 1000.0;
const RHO_P: f64 = 2000.0;
const MU: f64 = 0.1;
const G: f64 = 9.81;
/// Simulated time: several viscous times of the sphere-wall gap (1.5 d)^2 / nu = 0.0225 s.
const T_END_S: f64 = 0.09;

/// Settling speed (m/s, positive downwards) at the end and at 80% of the run.
fn settle(cells_per_d: usize) -> (f64, f64) {
    let dx = D_M / cells_per_d as f64;
    let units = FluidUnits::from_tau(dx, RHO_F, MU, 1.0);
    // Box 4 d x 4 d x 6 d, walls on every face; the sphere starts centred, 2 d below the top.
    let n = [4 * cells_per_d, 4 * cells_per_d, 6 * cells_per_d];
    let grid = Grid {
        n,
        periodic: [false; 3],
    };
    let mut fluid = Fluid::new(grid, Precision::F64).unwrap();
    let params = FluidParams::bgk(units.tau);
    let cp = CouplingParams::paper(units.tau);
    let r = D_M / 2.0;
    let vol = 4.0 / 3.0 * PI * r.powi(3);
    let mass = RHO_P * vol;
    let buoyant = Vector3::new(0.0, 0.0, -(RHO_P - RHO_F) * vol * G);
    let mut x = [Vector3::new(2.0 * D_M, 2.0 * D_M, 4.0 * D_M)];
    let mut v = [Vector3::zeros()];
    let w = [Vector3::zeros()];
    let mut c = Coupling::new();
    let mut psm = PartialSolid::new();
    let mut f = [Vector3::zeros()];
    let mut t = [Vector3::zeros()];
    let steps = (T_END_S / units.dt_s).round() as usize;
    let mut v80 = 0.0;
    for s in 0..steps {
        c.build(n, grid.periodic, &units, &cp, &x, &v, &w, &[r], &mut psm);
        fluid.step(&params, &mut psm);
        c.forces(&psm, &units, &x, n, grid.periodic, &mut f, &mut t);
        v[0] += (f[0] + buoyant) * units.dt_s / mass;
        x[0] += v[0] * units.dt_s;
        if s == steps * 4 / 5 {
            v80 = -v[0].z;
        }
    }
    assert!(x[0].z > 1.5 * D_M, "hit the bottom: {}", x[0].z);
    assert!(v[0].x.abs() < 1e-6 * v[0].z.abs() && v[0].y.abs() < 1e-6 * v[0].z.abs());
    (-v[0].z, v80)
}

#[test]
fn settling_speed_converges_with_resolution() {
    let stokes = (RHO_P - RHO_F) * G * D_M * D_M / (18.0 * MU);
    let mut speeds = Vec::new();
    for n in [4, 6, 8] {
        let (v, v80) = settle(n);
        println!(
            "d = {n} cells: settling speed {v:.5e} m/s ({:.3} of unbounded Stokes {stokes:.4e}), change over the last 20%: {:+.2e}",
            v / stokes,
            v / v80 - 1.0
        );
        assert!(v > 0.0 && v < stokes, "{v}");
        // Steady: the speed changes by under 1% over the last fifth of the run.
        assert!((v / v80 - 1.0).abs() < 0.01, "not steady: {v} vs {v80}");
        speeds.push(v);
    }
    let (d1, d2) = ((speeds[1] - speeds[0]).abs(), (speeds[2] - speeds[1]).abs());
    println!("differences: 4->6 {d1:.3e}, 6->8 {d2:.3e}");
    assert!(d2 < d1, "not converging: {speeds:?}");
}
