//! Conservation, precision, the stability guard, determinism and restart of the fluid state.

use lbdem::lbm::{
    Collision, Fluid, FluidParams, Grid, PartialSolid, Precision, RawDistributions, RawOwned,
    StabilityLimits,
};
use std::f64::consts::PI;

fn lid_params() -> FluidParams {
    let mut p = FluidParams::bgk(0.6);
    p.face_velocity[1][1] = [0.05, 0.0, 0.02]; // lid y+, tangential
    p
}

fn mass_drift(precision: Precision) -> f64 {
    let grid = Grid {
        n: [12, 12, 12],
        periodic: [false; 3],
    };
    let mut fluid = Fluid::new(grid, precision).unwrap();
    let p = lid_params();
    let mut psm = PartialSolid::new();
    let m0 = fluid.total_mass();
    for _ in 0..10_000 {
        fluid.step(&p, &mut psm);
    }
    // the lid has driven a real flow
    let (_, u) = fluid.density_velocity(grid.index(6, 11, 6), &p);
    assert!(u[0] > 0.01, "{u:?}");
    (fluid.total_mass() - m0).abs() / m0
}

#[test]
fn mass_drift_closed_box_f32() {
    let d = mass_drift(Precision::F32);
    println!("f32 relative mass drift after 1e4 steps: {d:e}");
    assert!(d < 1e-6, "{d:e}");
}

#[test]
fn mass_drift_closed_box_f64() {
    let d = mass_drift(Precision::F64);
    println!("f64 relative mass drift after 1e4 steps: {d:e}");
    assert!(d < 1e-12, "{d:e}");
}

fn tgv(precision: Precision, steps: usize) -> Vec<[f64; 3]> {
    let n = 32;
    let grid = Grid {
        n: [n, n, 4],
        periodic: [true; 3],
    };
    let mut fluid = Fluid::new(grid, precision).unwrap();
    let k = 2.0 * PI / n as f64;
    let u0 = 0.05;
    fluid.set_equilibrium(|[x, y, _]| {
        let (px, py) = ((x as f64 + 0.5) * k, (y as f64 + 0.5) * k);
        (
            1.0,
            [-u0 * px.cos() * py.sin(), u0 * px.sin() * py.cos(), 0.0],
        )
    });
    let p = FluidParams {
        collision: Collision::Trt { magic: 0.25 },
        ..FluidParams::bgk(0.8)
    };
    let mut psm = PartialSolid::new();
    for _ in 0..steps {
        fluid.step(&p, &mut psm);
    }
    let mut rho = vec![0.0; grid.cells()];
    let mut u = vec![[0.0; 3]; grid.cells()];
    fluid.macroscopic(&p, &mut rho, &mut u);
    u
}

#[test]
fn f32_matches_f64() {
    let a = tgv(Precision::F32, 201);
    let b = tgv(Precision::F64, 201);
    let umax = b.iter().map(|v| v[0].hypot(v[1])).fold(0.0, f64::max);
    let dmax = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x[0] - y[0]).hypot(x[1] - y[1]))
        .fold(0.0, f64::max);
    println!("f32 vs f64: max |du| / max |u| = {:e}", dmax / umax);
    assert!(umax > 5e-3, "{umax}");
    assert!(dmax / umax < 1e-4, "{}", dmax / umax);
}

#[test]
fn guard_stops_unstable_run_before_non_finite() {
    // tau = 0.5001 with lattice speed 0.3: BGK is linearly unstable here. The flow
    // starts just below the speed limit (0.28 plus a small transverse perturbation) so that the
    // guard has to catch the growth, not the initial condition.
    let grid = Grid {
        n: [16, 16, 16],
        periodic: [true; 3],
    };
    let init = |f: &mut Fluid| {
        f.set_equilibrium(|[x, y, z]| {
            let s = ((x * 7 + y * 13 + z * 5) % 17) as f64 / 17.0 - 0.5;
            (1.0, [0.28, 0.02 * s, 0.0])
        })
    };
    let p = FluidParams::bgk(0.5001);
    let limits = StabilityLimits::default();
    let mut psm = PartialSolid::new();

    // Without the guard the run does produce non-finite values (the test is not vacuous).
    let mut free = Fluid::new(grid, Precision::F64).unwrap();
    init(&mut free);
    let mut blew_up = None;
    for s in 0..5000 {
        free.step(&p, &mut psm);
        if !all_finite(&free) {
            blew_up = Some(s);
            break;
        }
    }
    let blew_up = blew_up.expect("the unguarded run never went non-finite");

    // With the guard every step (the runner uses an interval), it stops first.
    let mut fluid = Fluid::new(grid, Precision::F64).unwrap();
    init(&mut fluid);
    let mut stopped = None;
    for _ in 0..5000 {
        assert!(
            all_finite(&fluid),
            "non-finite value before the guard fired"
        );
        if let Err(e) = fluid.check_stability(&p, &limits) {
            stopped = Some(e);
            break;
        }
        fluid.step(&p, &mut psm);
    }
    let e = stopped.expect("guard never fired");
    println!("guard: {e} (unguarded run non-finite after {blew_up} steps)");
    assert!(e.step > 0 && e.step as usize <= blew_up);
    assert!(e.what == "speed" || e.what == "density", "{}", e.what);
    assert!(e.to_string().contains(&format!("step {}", e.step)));
}

fn all_finite(f: &Fluid) -> bool {
    match f.raw() {
        RawDistributions::F16(d) => d.iter().all(|v| v.is_finite()),
        RawDistributions::F32(d) => d.iter().all(|v| v.is_finite()),
        RawDistributions::F64(d) => d.iter().all(|v| v.is_finite()),
    }
}

/// A box with walls, a moving lid, a body force, an obstacle and partially saturated cells.
fn busy_case(precision: Precision) -> (Fluid, FluidParams, PartialSolid) {
    let grid = Grid {
        n: [100, 10, 9],
        periodic: [true, false, false],
    };
    let mut fluid = Fluid::new(grid, precision).unwrap();
    let mut solid = vec![false; grid.cells()];
    for z in 3..6 {
        for y in 2..5 {
            solid[grid.index(50, y, z)] = true;
        }
    }
    fluid.set_obstacles(&solid).unwrap();
    let mut p = lid_params();
    p.body_force = [1e-5, 0.0, 0.0];
    let mut psm = PartialSolid::new();
    for (n, cell) in [
        grid.index(70, 3, 3),
        grid.index(5, 5, 5),
        grid.index(6, 5, 5),
        grid.index(36, 9, 8),
    ]
    .into_iter()
    .enumerate()
    {
        psm.cells.push(cell as u32);
        psm.entry_particle.extend([0, 1]);
        psm.entry_b.extend([0.3, 0.2 * n as f64]);
        psm.entry_us.extend([[0.01, 0.0, 0.0], [0.0, -0.02, 0.01]]);
        psm.entry_start.push(psm.entry_particle.len() as u32);
    }
    psm.sum_cells();
    (fluid, p, psm)
}

#[test]
fn deterministic_across_thread_counts() {
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let (mut f, p, mut psm) = busy_case(Precision::F32);
            for _ in 0..51 {
                f.step(&p, &mut psm);
            }
            let RawDistributions::F32(d) = f.raw() else {
                unreachable!()
            };
            (
                d.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                psm.cell_moments.clone(),
            )
        })
    };
    let (a, ma) = run(1);
    let (b, mb) = run(2);
    let (c, mc) = run(3);
    assert!(a == b && a == c, "lattice differs between thread counts");
    assert!(ma == mb && ma == mc);
}

#[test]
fn raw_round_trip_resumes_bitwise() {
    for precision in [Precision::F32, Precision::F64, Precision::F16] {
        let (mut a, p, mut psm) = busy_case(precision);
        for _ in 0..33 {
            a.step(&p, &mut psm);
        }
        // odd parity: the restored state must continue exactly
        assert_eq!(a.steps_done() % 2, 1);
        let raw = match a.raw() {
            RawDistributions::F16(d) => RawOwned::F16(d.to_vec()),
            RawDistributions::F32(d) => RawOwned::F32(d.to_vec()),
            RawDistributions::F64(d) => RawOwned::F64(d.to_vec()),
        };
        let mut b = Fluid::from_raw(
            *a.grid(),
            precision,
            a.steps_done(),
            a.obstacles().map(|s| s.to_vec()),
            raw,
        )
        .unwrap();
        let mut psm_b = psm.clone();
        for _ in 0..20 {
            a.step(&p, &mut psm);
            b.step(&p, &mut psm_b);
        }
        let same = match (a.raw(), b.raw()) {
            (RawDistributions::F32(x), RawDistributions::F32(y)) => x == y,
            (RawDistributions::F64(x), RawDistributions::F64(y)) => x == y,
            (RawDistributions::F16(x), RawDistributions::F16(y)) => x
                .iter()
                .zip(y.iter())
                .all(|(u, v)| u.to_bits() == v.to_bits()),
            _ => false,
        };
        assert!(same);
        assert_eq!(a.total_mass(), b.total_mass());
    }
    // bad input is an error, not a panic
    let grid = Grid {
        n: [4, 4, 4],
        periodic: [true; 3],
    };
    assert!(Fluid::from_raw(grid, Precision::F32, 0, None, RawOwned::F32(vec![0.0; 5])).is_err());
    assert!(Fluid::from_raw(
        grid,
        Precision::F64,
        0,
        None,
        RawOwned::F32(vec![0.0; 19 * 64])
    )
    .is_err());
    assert!(Fluid::new(
        Grid {
            n: [0, 4, 4],
            periodic: [true; 3]
        },
        Precision::F32
    )
    .is_err());
}

#[test]
fn obstacle_channel_matches_wall_channel() {
    // A channel bounded by solid rows reproduces the channel bounded by domain walls: both are
    // halfway bounce-back at the same place (the first solid cell's face).
    let h = 8;
    let steps = 3001;
    let p = FluidParams {
        body_force: [1e-6, 0.0, 0.0],
        ..FluidParams::bgk(0.8)
    };
    let mut psm = PartialSolid::new();
    // nx = 100: the wall channel runs interior chunks on the direct path, the solid one the
    // per-cell path.
    let walls = Grid {
        n: [100, h, 3],
        periodic: [true, false, true],
    };
    let mut a = Fluid::new(walls, Precision::F64).unwrap();
    let solids = Grid {
        n: [100, h + 2, 3],
        periodic: [true; 3],
    };
    let mut b = Fluid::new(solids, Precision::F64).unwrap();
    let mask: Vec<bool> = (0..solids.cells())
        .map(|c| {
            let y = solids.coords(c)[1];
            y == 0 || y == h + 1
        })
        .collect();
    b.set_obstacles(&mask).unwrap();
    let m0 = b.total_mass();
    for _ in 0..steps {
        a.step(&p, &mut psm);
        b.step(&p, &mut psm);
    }
    for y in 0..h {
        for x in 0..100 {
            let (_, ua) = a.density_velocity(walls.index(x, y, 1), &p);
            let (_, ub) = b.density_velocity(solids.index(x, y + 1, 1), &p);
            assert!(ua[0] > 1e-6);
            assert!(
                (ua[0] - ub[0]).abs() < 1e-13 * ua[0].abs().max(1e-3),
                "x {x} y {y}: {} vs {}",
                ua[0],
                ub[0]
            );
        }
    }
    assert!((b.total_mass() - m0).abs() < 1e-11 * m0);
}

#[test]
fn trilinear_density_is_exact_for_linear_fields() {
    let grid = Grid {
        n: [8, 6, 5],
        periodic: [false, false, true],
    };
    let mut f = Fluid::new(grid, Precision::F64).unwrap();
    f.set_equilibrium(|[x, y, _]| {
        (
            1.0 + 1e-3 * (x as f64 + 0.5) - 2e-3 * (y as f64 + 0.5),
            [0.0; 3],
        )
    });
    for pos in [
        [2.3, 1.7, 2.2],
        [0.5, 0.5, 0.5],
        [7.5, 5.5, 4.9],
        [4.0, 3.0, 0.1],
    ] {
        let want = 1.0 + 1e-3 * pos[0] - 2e-3 * pos[1];
        let got = f.density_trilinear(pos);
        assert!((got - want).abs() < 1e-13, "{pos:?}: {got} vs {want}");
    }
    // clamped at walls: outside the outermost centre the value is the outermost one
    let edge = f.density_trilinear([0.1, 3.0, 2.0]);
    assert!((edge - (1.0 + 0.5e-3 - 6e-3)).abs() < 1e-13);
    // The distributions, each direction padded by at most 1024 values (lbm::kernel,
    // `direction_stride`).
    let bytes = Fluid::memory_bytes(&grid, Precision::F32);
    assert!((8 * 6 * 5 * 19 * 4..=(8 * 6 * 5 + 1024) * 19 * 4).contains(&bytes));
}
