//! Channel flows between halfway bounce-back walls against their exact solutions
//! (docs/validation.md, "Poiseuille flow between halfway bounce-back walls" and "Couette flow"):
//! body-force Poiseuille flow with the slip F (16 Lambda - 3)/(24 nu), TRT at Lambda = 3/16
//! exact, and Couette flow with a moving wall exact.

use lbdem::lbm::{Collision, Fluid, FluidParams, Grid, PartialSolid, Precision};

const H: usize = 12;
const F: f64 = 1e-6;

/// Steady Poiseuille profile u_x(y_j), j = 0..H, in a [4, H, 2] channel (x, z periodic).
fn poiseuille(params: &FluidParams, precision: Precision, steps: usize) -> Vec<f64> {
    let grid = Grid {
        n: [4, H, 2],
        periodic: [true, false, true],
    };
    let mut fluid = Fluid::new(grid, precision).unwrap();
    let nu = params.nu();
    // Start from the parabola to shorten the transient (the slip has to develop still).
    fluid.set_equilibrium(|[_, y, _]| {
        let yc = y as f64 + 0.5;
        (1.0, [F * yc * (H as f64 - yc) / (2.0 * nu), 0.0, 0.0])
    });
    let mut psm = PartialSolid::new();
    for _ in 0..steps {
        fluid.step(params, &mut psm);
    }
    let mut profile = Vec::new();
    for y in 0..H {
        let mut ux = 0.0;
        for z in 0..2 {
            for x in 0..4 {
                let (_, u) = fluid.density_velocity(grid.index(x, y, z), params);
                // every x and z carries the same value: check the flow is 1-D
                if x > 0 || z > 0 {
                    assert!(
                        (u[0] - ux).abs() <= 1e-12 * ux.abs().max(1e-30) + 1e-18,
                        "not 1-D"
                    );
                }
                ux = u[0];
                assert!(u[1].abs() < 1e-14 && u[2].abs() < 1e-14, "{u:?}");
            }
        }
        profile.push(ux);
    }
    profile
}

fn params(tau: f64, collision: Collision) -> FluidParams {
    FluidParams {
        body_force: [F, 0.0, 0.0],
        collision,
        ..FluidParams::bgk(tau)
    }
}

fn slip_check(p: FluidParams, lambda: f64) {
    let nu = p.nu();
    // Diffusive time H^2/nu; 60 of them bring the transient well below 1e-9 of the slip.
    let steps = (60.0 * (H * H) as f64 / (nu * std::f64::consts::PI.powi(2))) as usize;
    let prof = poiseuille(&p, Precision::F64, steps.max(2000));
    let slip = F * (16.0 * lambda - 3.0) / (24.0 * nu);
    for (j, u) in prof.iter().enumerate() {
        let y = j as f64 + 0.5;
        let exact = F * y * (H as f64 - y) / (2.0 * nu);
        let measured = u - exact;
        let rel = (measured - slip).abs() / slip.abs();
        assert!(
            rel < 1e-3,
            "tau {} y {y}: slip {measured:e}, formula {slip:e}, rel {rel:e}",
            p.tau
        );
    }
}

#[test]
fn poiseuille_bgk_tau_0_6_slip() {
    // The reference example: H = 12, F = 1e-6, tau = 0.6 -> slip -3.550e-6.
    let p = params(0.6, Collision::Bgk);
    let lambda = (0.6f64 - 0.5).powi(2);
    let slip = F * (16.0 * lambda - 3.0) / (24.0 * p.nu());
    assert!((slip + 3.550e-6).abs() < 1e-9);
    slip_check(p, lambda);
}

#[test]
fn poiseuille_bgk_tau_1_0_slip() {
    let p = params(1.0, Collision::Bgk);
    slip_check(p, 0.25);
}

#[test]
fn poiseuille_trt_slip() {
    // TRT with Lambda = 1/12 at tau+ = 0.8: slip from Lambda alone, not from tau.
    let p = params(0.8, Collision::Trt { magic: 1.0 / 12.0 });
    slip_check(p, 1.0 / 12.0);
}

#[test]
fn poiseuille_trt_magic_exact() {
    for tau in [0.55, 0.8, 1.7] {
        let p = params(tau, Collision::Trt { magic: 3.0 / 16.0 });
        let nu = p.nu();
        let steps = (60.0 * (H * H) as f64 / (nu * std::f64::consts::PI.powi(2))) as usize;
        let prof = poiseuille(&p, Precision::F64, steps);
        let umax = F * (H * H) as f64 / (8.0 * nu);
        for (j, u) in prof.iter().enumerate() {
            let y = j as f64 + 0.5;
            let exact = F * y * (H as f64 - y) / (2.0 * nu);
            assert!(
                (u - exact).abs() < 1e-12 * umax,
                "tau {tau} y {y}: {u:e} vs {exact:e}"
            );
        }
    }
}

#[test]
fn couette_moving_wall_exact() {
    // Wall at y = 0 at rest, wall at y = H moving at U in x: u = U y / H (plus a z-velocity on
    // the z faces of a z-periodic box, which must be ignored).
    let u_wall = 0.05;
    for (tau, collision, precision) in [
        (0.8, Collision::Bgk, Precision::F64),
        (0.6, Collision::Trt { magic: 3.0 / 16.0 }, Precision::F64),
    ] {
        let grid = Grid {
            n: [3, 8, 2],
            periodic: [true, false, true],
        };
        let mut p = FluidParams {
            collision,
            ..FluidParams::bgk(tau)
        };
        p.face_velocity[1][1] = [u_wall, 0.0, 0.0];
        p.face_velocity[2][0] = [0.3, 0.0, 0.0]; // periodic face: ignored
        let mut fluid = Fluid::new(grid, precision).unwrap();
        let mut psm = PartialSolid::new();
        let nu = p.nu();
        let steps = (80.0 * 64.0 / (nu * std::f64::consts::PI.powi(2))) as usize;
        for _ in 0..steps {
            fluid.step(&p, &mut psm);
        }
        for y in 0..8 {
            for x in 0..3 {
                let (rho, u) = fluid.density_velocity(grid.index(x, y, 1), &p);
                let exact = u_wall * (y as f64 + 0.5) / 8.0;
                assert!(
                    (u[0] - exact).abs() < 1e-13,
                    "tau {tau} y {y}: {} vs {exact}",
                    u[0]
                );
                assert!(u[1].abs() < 1e-14 && u[2].abs() < 1e-14);
                assert!((rho - 1.0).abs() < 1e-13);
            }
        }
    }
}
