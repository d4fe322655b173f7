//! The partially saturated cells hook (Noble & Torczynski 1998; paper eqs. 2.9-2.12) tested
//! with synthetic `PartialSolid` sets: a solid slab stops a forced channel flow, a box full of
//! moving solid drags the fluid to the solid velocity while the reported momentum transfer
//! equals the fluid's momentum change to round-off, and B = 0 changes nothing.

use lbdem::lbm::{Fluid, FluidParams, Grid, PartialSolid, Precision};

fn fill(psm: &mut PartialSolid, cells: impl Iterator<Item = usize>, entries: &[(f64, [f64; 3])]) {
    psm.clear();
    for c in cells {
        psm.cells.push(c as u32);
        for (p, &(b, us)) in entries.iter().enumerate() {
            psm.entry_particle.push(p as u32);
            psm.entry_b.push(b);
            psm.entry_us.push(us);
        }
        psm.entry_start.push(psm.entry_particle.len() as u32);
    }
    psm.sum_cells();
}

#[test]
fn solid_slab_stops_poiseuille_flow() {
    // Channel between walls at y = 0, H, periodic in x and z, driven by a body force. A slab of
    // cells with B = 1, u_s = 0 across the whole cross-section blocks it: at steady state the
    // force is balanced by a pressure jump and the flow is (nearly) zero everywhere.
    let grid = Grid {
        n: [24, 10, 2],
        periodic: [true, false, true],
    };
    let p = FluidParams {
        body_force: [1e-6, 0.0, 0.0],
        ..FluidParams::bgk(0.8)
    };
    let run = |blocked: bool| {
        let mut f = Fluid::new(grid, Precision::F64).unwrap();
        let mut psm = PartialSolid::new();
        if blocked {
            let cells = (0..grid.cells()).filter(|&c| (10..13).contains(&grid.coords(c)[0]));
            fill(&mut psm, cells, &[(1.0, [0.0; 3])]);
        }
        for _ in 0..6000 {
            f.step(&p, &mut psm);
        }
        let mut rho = vec![0.0; grid.cells()];
        let mut u = vec![[0.0; 3]; grid.cells()];
        f.macroscopic(&p, &mut rho, &mut u);
        // The fluid outside the slab: inside it `macroscopic` reports (j + F/2) / rho = F/2
        // (j = rho u_s = 0 after the solid collision), because it adds the half-force shift of
        // Guo forcing to every cell, also where the partially saturated update scales the
        // force by 1 - B = 0.
        let outside = (0..grid.cells()).filter(|&c| !(10..13).contains(&grid.coords(c)[0]));
        (outside.map(|c| u[c][0].abs()).fold(0.0, f64::max), rho)
    };
    let (open, _) = run(false);
    let (blocked, rho) = run(true);
    println!("max |u_x|: open {open:e}, blocked {blocked:e}");
    assert!(open > 1e-5);
    assert!(
        blocked < 1e-3 * open,
        "blocked {blocked:e} vs open {open:e}"
    );
    // the force is held by a pressure difference across the slab: F L = c_s^2 delta rho
    let up = rho[grid.index(9, 5, 0)];
    let down = rho[grid.index(13, 5, 0)];
    assert!(up > down, "{up} {down}");
}

#[test]
fn moving_solid_drags_fluid_and_conserves_momentum() {
    // Every cell of a periodic box is covered by two "particles" moving at U (B = 0.3 + 0.2):
    // the fluid is accelerated to U, and in every step the sum of the entry momenta equals the
    // change of the total fluid momentum (no other source of momentum in a periodic box).
    let grid = Grid {
        n: [6, 5, 4],
        periodic: [true; 3],
    };
    let us = [0.02, -0.01, 0.005];
    let p = FluidParams::bgk(0.7);
    let mut f = Fluid::new(grid, Precision::F64).unwrap();
    f.set_equilibrium(|[x, y, _]| {
        (
            1.0 + 1e-3 * (x as f64).sin(),
            [0.0, 0.001 * (y as f64).cos(), 0.0],
        )
    });
    let mut psm = PartialSolid::new();
    fill(&mut psm, 0..grid.cells(), &[(0.3, us), (0.2, us)]);
    let mass0 = f.total_mass();
    let mut worst = 0.0f64;
    for _ in 0..400 {
        let m0 = f.total_momentum();
        f.step(&p, &mut psm);
        let m1 = f.total_momentum();
        let mut transfer = [0.0; 3];
        for m in psm.entry_momenta() {
            for a in 0..3 {
                transfer[a] += m[a];
            }
        }
        for a in 0..3 {
            worst = worst.max((m1[a] - m0[a] - transfer[a]).abs());
        }
    }
    println!("worst per-step momentum imbalance: {worst:e}");
    assert!(worst < 1e-14, "{worst:e}");
    for cell in 0..grid.cells() {
        let (_, u) = f.density_velocity(cell, &p);
        for a in 0..3 {
            assert!((u[a] - us[a]).abs() < 1e-10, "cell {cell}: {u:?}");
        }
    }
    assert!((f.total_mass() - mass0).abs() < 1e-12 * mass0);
}

#[test]
fn zero_weight_entries_change_nothing() {
    let grid = Grid {
        n: [7, 6, 5],
        periodic: [true, false, true],
    };
    let mut p = FluidParams::bgk(0.9);
    p.face_velocity[1][0] = [0.03, 0.0, 0.0];
    let mut a = Fluid::new(grid, Precision::F64).unwrap();
    let mut b = a.clone();
    let mut empty = PartialSolid::new();
    let mut zero = PartialSolid::new();
    fill(
        &mut zero,
        (0..grid.cells()).step_by(3),
        &[(0.0, [0.1, 0.0, 0.0])],
    );
    for _ in 0..100 {
        a.step(&p, &mut empty);
        b.step(&p, &mut zero);
        assert!(zero.entry_momenta().all(|m| m == [0.0; 3]));
    }
    for cell in 0..grid.cells() {
        let (ra, ua) = a.density_velocity(cell, &p);
        let (rb, ub) = b.density_velocity(cell, &p);
        assert!((ra - rb).abs() < 1e-14);
        for k in 0..3 {
            assert!((ua[k] - ub[k]).abs() < 1e-14);
        }
    }
}

#[test]
fn solid_fraction_momentum_sign() {
    // Fluid at rest, one half-covered cell moving at +x: the entry's momentum transfer to the
    // fluid is along +x (the particle feels minus this, a drag against its motion).
    let grid = Grid {
        n: [5, 5, 5],
        periodic: [true; 3],
    };
    let mut f = Fluid::new(grid, Precision::F32).unwrap();
    let mut psm = PartialSolid::new();
    fill(
        &mut psm,
        [grid.index(2, 2, 2)].into_iter(),
        &[(0.5, [0.01, 0.0, 0.0])],
    );
    f.step(&FluidParams::bgk(0.8), &mut psm);
    let m = psm.entry_momentum(0, 0);
    // Omega^s for a fluid at rest: f_i^eq(u_s) - f_i^eq(0) summed with c_i gives rho u_s.
    assert!((m[0] - 0.5 * 0.01).abs() < 1e-9, "{m:?}");
    assert!(m[1].abs() < 1e-12 && m[2].abs() < 1e-12);
}
