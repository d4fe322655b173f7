//! 16-bit storage (`precision = "f16"`: binary16 of the shifted populations times 2^15,
//! arithmetic in f32; docs/validation.md, "16-bit storage").
//!
//! What is asserted, and why these bounds:
//! - the 16-bit lattice is *exactly* the f32 kernel with every stored population rounded to
//!   binary16 (bitwise, walls, obstacles, body force and partially saturated cells included):
//!   the arithmetic is f32's and the only difference is the storage rounding;
//! - so the errors against exact solutions are the format's. Binary16 keeps 11 significant
//!   bits, and a population that would change by less than half a unit in its last place per
//!   step does not change at all: slow flows stall. The bounds are those measured (Poiseuille
//!   1.8 % of u_max low at u_max = 1.8e-3 and 2.4 % at 1.8e-5, shear-wave decay 2.4 % off at 64
//!   cells per wavelength) with a third of margin or more, so that a change in the storage (a lost bit, a wrong
//!   scale, which gives errors of order one) fails them;
//! - a job in f16 resumes bitwise from its checkpoint (the file holds the 16-bit values).

use crate::common;
use common::*;

use lbdem::lbm::{
    Collision, Fluid, FluidParams, Grid, PartialSolid, Precision, RawDistributions, RawOwned,
};
use std::f64::consts::PI;

/// The f32 lattice `f` with every population rounded to binary16 storage (nearest even, of the
/// value times 2^15).
fn rounded_to_16_bits(f: &Fluid) -> Fluid {
    let RawDistributions::F32(d) = f.raw() else {
        unreachable!()
    };
    let v = d
        .iter()
        .map(|&x| half::f16::from_f32(x * 32768.0).to_f32() / 32768.0)
        .collect();
    let obstacles = f.obstacles().map(<[bool]>::to_vec);
    Fluid::from_raw(
        *f.grid(),
        Precision::F32,
        f.steps_done(),
        obstacles,
        RawOwned::F32(v),
    )
    .unwrap()
}

#[test]
fn sixteen_bit_lattice_is_the_f32_kernel_rounded_at_every_store() {
    for trt in [false, true] {
        let grid = Grid {
            n: [37, 9, 6],
            periodic: [false, true, false],
        };
        let mut p = FluidParams::bgk(0.57);
        if trt {
            p.collision = Collision::Trt { magic: 3.0 / 16.0 };
        }
        p.body_force = [1e-5, 2e-6, 0.0];
        let mut solid = vec![false; grid.cells()];
        for x in 20..23 {
            solid[grid.index(x, 4, 2)] = true;
        }
        let mut psm = PartialSolid::new();
        for c in (0..grid.cells()).filter(|&c| c % 11 == 3 && !solid[c]) {
            for e in 0..1 + c % 2 {
                psm.entry_particle.push(e as u32);
                psm.entry_b.push(0.25 + 0.3 * e as f64);
                psm.entry_us.push([0.01, -0.004 * e as f64, 0.002]);
            }
            psm.cells.push(c as u32);
            psm.entry_start.push(psm.entry_b.len() as u32);
        }
        psm.sum_cells();
        let start = |precision| {
            let mut f = Fluid::new(grid, precision).unwrap();
            f.set_obstacles(&solid).unwrap();
            f.set_equilibrium(|[x, y, z]| {
                let (cx, cy) = ((x as f64 * 0.3).sin(), (y as f64 * 0.7).cos());
                (1.0 + 1e-3 * cx, [0.02 * cy, 0.01 * cx, 0.003 * z as f64])
            });
            f
        };
        let mut a = start(Precision::F16);
        let mut b = rounded_to_16_bits(&start(Precision::F32));
        let mut psm_b = psm.clone();
        for step in 0..12 {
            a.step(&p, &mut psm);
            b.step(&p, &mut psm_b);
            b = rounded_to_16_bits(&b);
            let (RawDistributions::F16(da), RawDistributions::F32(db)) = (a.raw(), b.raw()) else {
                unreachable!()
            };
            let same = da
                .iter()
                .zip(db.iter())
                .all(|(x, y)| x.to_f32().to_bits() == (y * 32768.0).to_bits());
            assert!(same, "TRT {trt}: lattices differ after step {step}");
            assert_eq!(
                psm.cell_moments, psm_b.cell_moments,
                "TRT {trt}: entry momenta differ after step {step}"
            );
        }
    }
}

/// Steady TRT (Lambda = 3/16) Poiseuille profile in a [4, 12, 2] channel driven by `f`:
/// the largest error against the exact parabola relative to its maximum.
fn poiseuille_error(precision: Precision, f: f64) -> f64 {
    let h = 12usize;
    let grid = Grid {
        n: [4, h, 2],
        periodic: [true, false, true],
    };
    let p = FluidParams {
        body_force: [f, 0.0, 0.0],
        collision: Collision::Trt { magic: 3.0 / 16.0 },
        ..FluidParams::bgk(0.8)
    };
    let nu = p.nu();
    let mut fluid = Fluid::new(grid, precision).unwrap();
    let mut psm = PartialSolid::new();
    let steps = (60.0 * (h * h) as f64 / (nu * PI * PI)) as usize;
    for _ in 0..steps {
        fluid.step(&p, &mut psm);
    }
    let umax = f * (h * h) as f64 / (8.0 * nu);
    (0..h)
        .map(|y| {
            let yc = y as f64 + 0.5;
            let exact = f * yc * (h as f64 - yc) / (2.0 * nu);
            let (_, u) = fluid.density_velocity(grid.index(1, y, 1), &p);
            (u[0] - exact).abs() / umax
        })
        .fold(0.0, f64::max)
}

#[test]
fn poiseuille_profile_in_16_bits() {
    // F = 1e-5 gives u_max = 1.8e-3; F = 1e-7 a hundred times less, where the smallest
    // deviations sit near the bottom of binary16's normal range before scaling.
    for f in [1e-5, 1e-7] {
        let e16 = poiseuille_error(Precision::F16, f);
        let e32 = poiseuille_error(Precision::F32, f);
        println!("Poiseuille F = {f:e}: max error / u_max f16 {e16:.3e}, f32 {e32:.3e}");
        assert!(e32 < 1e-5, "f32 reference {e32:e}");
        // Measured 1.77e-2 at F = 1e-5 and 2.43e-2 at 1e-7 (the profile stalls low); the
        // emulation above shows it is the format's.
        assert!(e16 < 3.5e-2, "F = {f:e}: f16 error {e16:e} of u_max");
    }
}

#[test]
fn couette_profile_in_16_bits() {
    let u_wall = 0.05;
    let grid = Grid {
        n: [3, 8, 2],
        periodic: [true, false, true],
    };
    let mut p = FluidParams::bgk(0.8);
    p.face_velocity[1][1] = [u_wall, 0.0, 0.0];
    let mut fluid = Fluid::new(grid, Precision::F16).unwrap();
    let mut psm = PartialSolid::new();
    let steps = (80.0 * 64.0 / (p.nu() * PI * PI)) as usize;
    for _ in 0..steps {
        fluid.step(&p, &mut psm);
    }
    let mut worst = 0.0f64;
    let mut worst_rho = 0.0f64;
    for y in 0..8 {
        let (rho, u) = fluid.density_velocity(grid.index(1, y, 1), &p);
        let exact = u_wall * (y as f64 + 0.5) / 8.0;
        worst = worst.max((u[0] - exact).abs() / u_wall);
        worst_rho = worst_rho.max((rho - 1.0).abs());
    }
    println!("Couette: max |u - exact| / U = {worst:.3e}, max |rho - 1| = {worst_rho:.3e}");
    // Measured 3.2e-3 of U and 1.3e-4 in density.
    assert!(worst < 5e-3, "{worst:e}");
    assert!(worst_rho < 2e-4, "{worst_rho:e}");
}

#[test]
fn shear_wave_decays_at_second_order_in_16_bits() {
    let e16: Vec<f64> = [16, 32, 64]
        .iter()
        .map(|&n| common::decay::viscosity_error(n, 0.8, false, Precision::F16))
        .collect();
    let e32: Vec<f64> = [16, 32, 64]
        .iter()
        .map(|&n| common::decay::viscosity_error(n, 0.8, false, Precision::F32))
        .collect();
    let order = |e: &[f64]| [(e[0] / e[1]).log2(), (e[1] / e[2]).log2()];
    println!(
        "shear wave: f16 errors {e16:?} orders {:?}; f32 errors {e32:?} orders {:?}",
        order(&e16),
        order(&e32)
    );
    // From 16 to 32 cells the decay converges at second order as in f32 (measured 2.07); at 64
    // cells a population changes by less than two units in its last place per step and the
    // decay rate stalls 2.4 % off (f32: 0.05 %).
    let o = order(&e16)[0];
    assert!((o - 2.0).abs() < 0.2, "f16 order {o}");
    assert!(e16[2] < 0.035, "f16 error at 64 cells {}", e16[2]);
    assert!(e32[2] < 1e-3, "f32 error at 64 cells {}", e32[2]);
}

#[test]
fn mass_over_a_long_driven_run_in_16_bits() {
    // A body-force channel past a fixed obstacle block, 2e4 steps: rounding to nearest even is
    // unbiased, so the total mass wanders by round-off of single populations rather than
    // drifting.
    let grid = Grid {
        n: [32, 18, 16],
        periodic: [true, false, true],
    };
    let mut solid = vec![false; grid.cells()];
    for z in 6..10 {
        for y in 7..11 {
            for x in 10..14 {
                solid[grid.index(x, y, z)] = true;
            }
        }
    }
    let p = FluidParams {
        body_force: [1e-5, 0.0, 0.0],
        ..FluidParams::bgk(0.8)
    };
    let mut drift = Vec::new();
    for precision in [Precision::F16, Precision::F32] {
        let mut fluid = Fluid::new(grid, precision).unwrap();
        fluid.set_obstacles(&solid).unwrap();
        let m0 = fluid.total_mass();
        let mut psm = PartialSolid::new();
        let mut worst = 0.0f64;
        for step in 0..20_000 {
            fluid.step(&p, &mut psm);
            if step % 1000 == 999 {
                worst = worst.max(((fluid.total_mass() - m0) / m0).abs());
            }
        }
        drift.push(worst);
    }
    println!(
        "mass drift over 2e4 steps: f16 {:.3e}, f32 {:.3e}",
        drift[0], drift[1]
    );
    // Measured 2.1e-6 (f32: 1.1e-10).
    assert!(drift[0] < 5e-6, "f16 drift {:e}", drift[0]);
}

#[test]
fn a_16_bit_job_resumes_bitwise() {
    let text =
        fluid_job("fluid-f16", 0.03, 0.005).replace("tau = 0.8", "tau = 0.8\nprecision = \"f16\"");
    let straight = {
        let dir = tempfile::tempdir().unwrap();
        let job = write(dir.path(), "job.toml", &text);
        let runs = dir.path().join("runs");
        let o = run(&job, &runs, &[]);
        assert_eq!(code(&o), 0, "{}", common::text(&o));
        state_hash(&runs.join("fluid-f16"))
    };
    let dir = tempfile::tempdir().unwrap();
    let job = write(dir.path(), "job.toml", &text);
    let runs = dir.path().join("runs");
    let o = run(&job, &runs, &["--until", "0.0123"]);
    assert_eq!(code(&o), 75, "{}", common::text(&o));
    let info = inspect_json(&runs.join("fluid-f16"));
    assert!(
        info.to_string().contains("f16"),
        "the checkpoint holds 16-bit values: {info}"
    );
    let o = run(&job, &runs, &[]);
    assert_eq!(code(&o), 0, "{}", common::text(&o));
    assert_eq!(state_hash(&runs.join("fluid-f16")), straight);
}

#[test]
fn check_says_what_16_bits_cost() {
    let dir = tempfile::tempdir().unwrap();
    let f16 = fluid_job("f16", 0.01, 0.005).replace("tau = 0.8", "tau = 0.8\nprecision = \"f16\"");
    let check = |text: &str| {
        let job = write(dir.path(), "job.toml", text);
        let o = std::process::Command::new(bin())
            .arg("check")
            .arg(&job)
            .output()
            .unwrap();
        assert_eq!(code(&o), 0, "{}", common::text(&o));
        common::text(&o)
    };
    let out = check(&f16);
    assert!(
        out.contains("11 significant bits") && out.contains("1.8 % low"),
        "{out}"
    );
    assert!(!check(&fluid_job("f32", 0.01, 0.005)).contains("significant bits"));
}
