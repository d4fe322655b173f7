//! Decaying flows shared by the viscosity tests (tests/suite/lbm_decay.rs in f64, tests/suite/lbm_f16.rs in
//! 16 bits): a shear wave u_x = U sin(k y) and a 2-D Taylor-Green vortex.

use lbdem::lbm::{Fluid, FluidParams, Grid, PartialSolid, Precision};
use std::f64::consts::PI;

const U: f64 = 0.01;

/// Relative error of the viscosity measured from the decay of the mode amplitude between t1
/// and t2 = T (T one e-folding time), in an N x N periodic box. The shear wave is measured from
/// t1 = T/4 (after the initial layer of the equilibrium start); the Taylor-Green vortex from
/// t1 = 0, as the reference errors are (its late-time error has a near-cancelling
/// 1/N^2 term at tau = 0.6 that falls to the compressibility floor by N = 64).
pub fn viscosity_error(n: usize, tau: f64, tgv: bool, precision: Precision) -> f64 {
    let grid = if tgv {
        Grid {
            n: [n, n, 1],
            periodic: [true; 3],
        }
    } else {
        Grid {
            n: [2, n, 2],
            periodic: [true; 3],
        }
    };
    let p = FluidParams::bgk(tau);
    let nu = p.nu();
    let k = 2.0 * PI / n as f64;
    let rate = if tgv { 2.0 * nu * k * k } else { nu * k * k };
    let mut fluid = Fluid::new(grid, precision).unwrap();
    let pos = |i: usize| (i as f64 + 0.5) * k;
    fluid.set_equilibrium(|[x, y, _]| {
        if tgv {
            let (cx, sx, cy, sy) = (pos(x).cos(), pos(x).sin(), pos(y).cos(), pos(y).sin());
            // pressure of the vortex, p = -U^2/4 (cos 2kx + cos 2ky), rho = 1 + 3 p
            let pr = -U * U / 4.0 * ((2.0 * pos(x)).cos() + (2.0 * pos(y)).cos());
            (1.0 + 3.0 * pr, [-U * cx * sy, U * sx * cy, 0.0])
        } else {
            (1.0, [U * pos(y).sin(), 0.0, 0.0])
        }
    });
    let amplitude = |f: &Fluid| {
        let (mut num, mut den) = (0.0, 0.0);
        for cell in 0..grid.cells() {
            let [x, y, _] = grid.coords(cell);
            let (_, u) = f.density_velocity(cell, &p);
            let mode = if tgv {
                [-pos(x).cos() * pos(y).sin(), pos(x).sin() * pos(y).cos()]
            } else {
                [pos(y).sin(), 0.0]
            };
            num += u[0] * mode[0] + u[1] * mode[1];
            den += mode[0] * mode[0] + mode[1] * mode[1];
        }
        num / den
    };
    let t_end = (1.0 / rate).round() as usize;
    let t1 = if tgv { 0 } else { t_end / 4 };
    let mut psm = PartialSolid::new();
    let mut a1 = 0.0;
    for t in 0..t_end {
        if t == t1 {
            a1 = amplitude(&fluid);
        }
        fluid.step(&p, &mut psm);
    }
    let a2 = amplitude(&fluid);
    let measured_rate = (a1 / a2).ln() / (t_end - t1) as f64;
    (measured_rate / rate - 1.0).abs()
}
