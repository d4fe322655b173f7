//! Coupling geometry without a fluid: solid fractions, B weights, solid velocity, CSR layout,
//! capping of shared cells, periodic wrap, determinism and the force reduction.

use lbdem::coupling::{
    auto_substeps, b_weight, BWeight, Coupling, CouplingParams, SolidFractionMethod,
};
use lbdem::lbm::PartialSolid;
use lbdem::units::FluidUnits;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

/// Unit lattice: dx = 1 m and dt = 1 s, so SI and lattice numbers coincide.
fn unit_lattice() -> FluidUnits {
    FluidUnits {
        dx_m: 1.0,
        dt_s: 1.0,
        rho_kg_m3: 1.0,
        nu_m2_s: 1.0 / 6.0,
        tau: 1.0,
    }
}

fn params(method: SolidFractionMethod, b: BWeight) -> CouplingParams {
    CouplingParams {
        method,
        b_weight: b,
        tau: 1.0,
    }
}

/// Build for one static sphere and return the psm.
fn build_one(
    n: [usize; 3],
    periodic: [bool; 3],
    p: CouplingParams,
    x: Vector3<f64>,
    r: f64,
) -> PartialSolid {
    let mut c = Coupling::new();
    let mut psm = PartialSolid::new();
    c.build(
        n,
        periodic,
        &unit_lattice(),
        &p,
        &[x],
        &[Vector3::zeros()],
        &[Vector3::zeros()],
        &[r],
        &mut psm,
    );
    psm
}

fn check_csr(psm: &PartialSolid, ncells_total: usize) {
    assert_eq!(psm.entry_start.len(), psm.cells.len() + 1);
    assert_eq!(psm.entry_start[0], 0);
    let ne = *psm.entry_start.last().unwrap() as usize;
    assert_eq!(psm.entry_particle.len(), ne);
    assert_eq!(psm.entry_b.len(), ne);
    assert_eq!(psm.entry_us.len(), ne);
    assert_eq!(psm.cell_b.len(), psm.cells.len());
    assert_eq!(psm.cell_v.len(), psm.cells.len());
    for w in psm.cells.windows(2) {
        assert!(w[0] < w[1], "cells not strictly increasing");
    }
    for k in 0..psm.len() {
        assert!((psm.cells[k] as usize) < ncells_total);
        let r = psm.entries(k);
        assert!(r.end > r.start, "cell without entries");
        for e in r.start + 1..r.end {
            assert!(
                psm.entry_particle[e - 1] < psm.entry_particle[e],
                "entries not by particle"
            );
        }
        let s: f64 = psm.entry_b[r.clone()].iter().sum();
        assert!(s <= 1.0 + 1e-12, "B sum {s}");
        assert!(psm.entry_b[r].iter().all(|&b| b > 0.0 && b <= 1.0));
    }
}

#[test]
fn volume_sum_within_one_percent() {
    // Sum of eps over the cells vs 4/3 pi R^3, 40 random centres per radius. The sub-sampled
    // cell decomposition with n = 8 resolves 1/512 of a cell; the linear estimate is unbiased
    // on average by construction (module docs) and its per-position scatter is what is bounded.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let n = [24, 24, 24];
    for method in [
        SolidFractionMethod::CellDecomposition { subsamples: 8 },
        SolidFractionMethod::Analytic,
    ] {
        for r in [4.0, 5.5, 8.0] {
            let mut worst = 0.0f64;
            let mut mean = 0.0;
            let trials = 40;
            for _ in 0..trials {
                let x = Vector3::new(
                    12.0 + rng.random::<f64>(),
                    12.0 + rng.random::<f64>(),
                    12.0 + rng.random::<f64>(),
                );
                let psm = build_one(n, [false; 3], params(method, BWeight::Epsilon), x, r);
                check_csr(&psm, n.iter().product());
                let v: f64 = psm.entry_b.iter().sum();
                let rel = v / (4.0 / 3.0 * PI * r * r * r) - 1.0;
                worst = worst.max(rel.abs());
                mean += rel / trials as f64;
            }
            println!("{method:?} R = {r}: mean rel. volume error {mean:+.2e}, worst {worst:.2e}");
            assert!(worst < 0.01, "{method:?} R = {r}: worst {worst}");
            assert!(mean.abs() < 0.003, "{method:?} R = {r}: mean {mean}");
        }
    }
}

#[test]
fn cell_decomposition_converges_with_subsamples() {
    // The volume error at fixed position falls as the sub-sampling is refined.
    let x = Vector3::new(12.31, 11.77, 12.05);
    let exact = 4.0 / 3.0 * PI * 125.0;
    let err = |s: u32| {
        let psm = build_one(
            [24; 3],
            [false; 3],
            params(
                SolidFractionMethod::CellDecomposition { subsamples: s },
                BWeight::Epsilon,
            ),
            x,
            5.0,
        );
        (psm.entry_b.iter().sum::<f64>() / exact - 1.0).abs()
    };
    let (e2, e16) = (err(2), err(16));
    println!("subsamples 2: {e2:.2e}, 16: {e16:.2e}");
    assert!(e16 < e2 && e16 < 1e-3, "{e2} {e16}");
}

#[test]
fn b_weight_limits() {
    for tau in [0.51, 0.8, 1.0, 2.0] {
        assert_eq!(b_weight(0.0, tau, BWeight::NobleTorczynski), 0.0);
        assert!((b_weight(1.0, tau, BWeight::NobleTorczynski) - 1.0).abs() < 1e-15);
        // Monotone in eps and below eps (B/eps = t / (1 - eps + t) <= 1).
        let mut last = 0.0;
        for i in 1..=100 {
            let e = i as f64 / 100.0;
            let b = b_weight(e, tau, BWeight::NobleTorczynski);
            assert!(b > last && b <= e + 1e-15);
            last = b;
        }
    }
    // Eq. 2.10 at tau = 1, eps = 1/2: 0.5 * 0.5 / (0.5 + 0.5) = 0.25 (not eps: B = eps only
    // at eps = 0 or 1, and in the limit tau -> infinity).
    assert!((b_weight(0.5, 1.0, BWeight::NobleTorczynski) - 0.25).abs() < 1e-15);
    assert!((b_weight(0.5, 1e9, BWeight::NobleTorczynski) - 0.5).abs() < 1e-9);
    assert_eq!(b_weight(0.3, 1.0, BWeight::Epsilon), 0.3);
    // Out-of-range eps is clamped.
    assert_eq!(b_weight(1.5, 1.0, BWeight::NobleTorczynski), 1.0);
    assert_eq!(b_weight(-0.5, 1.0, BWeight::NobleTorczynski), 0.0);
}

#[test]
fn solid_velocity_of_a_rotating_translating_sphere() {
    // u_s = v + omega x (x_cell - x_p), in lattice units: dx = 2e-4 m, dt = 1e-4 s.
    let units = FluidUnits {
        dx_m: 2e-4,
        dt_s: 1e-4,
        rho_kg_m3: 1000.0,
        nu_m2_s: 1e-6,
        tau: 0.8,
    };
    let x = Vector3::new(10.3, 9.6, 10.1) * units.dx_m;
    let v = Vector3::new(0.1, -0.2, 0.05); // m/s
    let w = Vector3::new(30.0, -50.0, 100.0); // rad/s
    let mut c = Coupling::new();
    let mut psm = PartialSolid::new();
    let p = CouplingParams::paper(units.tau);
    c.build(
        [20; 3],
        [false; 3],
        &units,
        &p,
        &[x],
        &[v],
        &[w],
        &[5.0 * units.dx_m],
        &mut psm,
    );
    check_csr(&psm, 8000);
    assert!(psm.len() > 400);
    let xl = x / units.dx_m;
    for k in 0..psm.len() {
        let cell = psm.cells[k] as usize;
        let centre = Vector3::new(
            (cell % 20) as f64 + 0.5,
            ((cell / 20) % 20) as f64 + 0.5,
            (cell / 400) as f64 + 0.5,
        );
        let us_si = v + w.cross(&((centre - xl) * units.dx_m));
        let expect = us_si * units.dt_s / units.dx_m;
        for e in psm.entries(k) {
            let got = Vector3::from(psm.entry_us[e]);
            assert!((got - expect).norm() < 1e-14, "{got} vs {expect}");
        }
    }
}

#[test]
fn shared_cells_take_the_weight_of_their_total_solid_fraction() {
    // Two overlapping spheres: a cell covered by both gets two entries whose B sum to eq. 2.10
    // of the cell's total solid fraction min(eps_a + eps_b, 1), split in the ratio eps_a : eps_b
    // (the eps of each sphere alone, from the same build with B = eps); a cell covered by one
    // sphere keeps B(eps) of that sphere.
    let n = [24, 16, 16];
    let method = SolidFractionMethod::CellDecomposition { subsamples: 6 };
    let p = params(method, BWeight::NobleTorczynski);
    let a = Vector3::new(9.2, 8.1, 7.9);
    let b = Vector3::new(14.7, 8.3, 8.05);
    let r = 3.6;
    let mut c = Coupling::new();
    let mut psm = PartialSolid::new();
    c.build(
        n,
        [false; 3],
        &unit_lattice(),
        &p,
        &[a, b],
        &[Vector3::zeros(); 2],
        &[Vector3::zeros(); 2],
        &[r, r],
        &mut psm,
    );
    check_csr(&psm, n.iter().product());
    let eps_a = build_one(n, [false; 3], params(method, BWeight::Epsilon), a, r);
    let eps_b = build_one(n, [false; 3], params(method, BWeight::Epsilon), b, r);
    let lookup = |s: &PartialSolid, cell: u32| -> f64 {
        match s.cells.binary_search(&cell) {
            Ok(k) => s.entry_b[s.entries(k).start],
            Err(_) => 0.0,
        }
    };
    let weight = |eps: f64| b_weight(eps, p.tau, BWeight::NobleTorczynski);
    let mut shared = 0;
    let mut full = 0;
    for k in 0..psm.len() {
        let cell = psm.cells[k];
        let (ea, eb) = (lookup(&eps_a, cell), lookup(&eps_b, cell));
        let e = psm.entries(k);
        if e.len() == 2 {
            shared += 1;
            let (ga, gb) = (psm.entry_b[e.start], psm.entry_b[e.start + 1]);
            assert_eq!(psm.entry_particle[e.start], 0);
            let total = weight((ea + eb).min(1.0));
            if ea + eb >= 1.0 {
                full += 1;
            }
            assert!((ga + gb - total).abs() < 1e-14, "{ga} + {gb} vs {total}");
            assert!((ga * eb - gb * ea).abs() < 1e-14, "{ga}:{gb} vs {ea}:{eb}");
        } else {
            let want = if psm.entry_particle[e.start] == 0 {
                weight(ea)
            } else {
                weight(eb)
            };
            assert_eq!(psm.entry_b[e.start], want);
        }
    }
    println!("shared cells {shared}, of them full {full}");
    assert!(shared > 20 && full > 5, "{shared} {full}");
}

#[test]
fn periodic_wrap_preserves_the_sphere() {
    // A sphere straddling the corner of a fully periodic box covers the same solid volume, the
    // same number of cells and the same multiset of eps as the same sphere (same sub-cell
    // offset) in the middle of the box.
    let n = [20, 18, 16];
    let p = params(
        SolidFractionMethod::CellDecomposition { subsamples: 8 },
        BWeight::Epsilon,
    );
    let r = 4.3;
    let inside = build_one(n, [true; 3], p, Vector3::new(10.27, 9.61, 8.4), r);
    let corner = build_one(n, [true; 3], p, Vector3::new(0.27, 17.61, 15.4), r);
    check_csr(&corner, n.iter().product());
    assert_eq!(inside.len(), corner.len());
    let sorted = |s: &PartialSolid| {
        let mut v = s.entry_b.clone();
        v.sort_by(f64::total_cmp);
        v
    };
    assert_eq!(sorted(&inside), sorted(&corner));
    // Against a wall (non-periodic) the part beyond the wall is cut off instead.
    let cut = build_one(n, [false; 3], p, Vector3::new(0.27, 9.61, 8.4), r);
    let vi: f64 = inside.entry_b.iter().sum();
    let vc: f64 = cut.entry_b.iter().sum();
    assert!(vc < 0.6 * vi && vc > 0.4 * vi, "{vc} {vi}");
}

/// Positions, velocities, angular velocities and radii of a random packing.
type Packing = (
    Vec<Vector3<f64>>,
    Vec<Vector3<f64>>,
    Vec<Vector3<f64>>,
    Vec<f64>,
);

fn random_packing(count: usize, n: [usize; 3], seed: u64) -> Packing {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut x = Vec::new();
    let mut v = Vec::new();
    let mut w = Vec::new();
    let mut r = Vec::new();
    for _ in 0..count {
        x.push(Vector3::new(
            rng.random::<f64>() * n[0] as f64,
            rng.random::<f64>() * n[1] as f64,
            rng.random::<f64>() * n[2] as f64,
        ));
        v.push(
            Vector3::new(
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
            ) * 0.01,
        );
        w.push(
            Vector3::new(
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
            ) * 0.01,
        );
        r.push(2.0 + 2.0 * rng.random::<f64>());
    }
    (x, v, w, r)
}

fn build_and_forces(
    threads: usize,
    periodic: [bool; 3],
) -> (PartialSolid, Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
    let n = [40, 30, 20];
    let (x, v, w, r) = random_packing(120, n, 9);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut c = Coupling::new();
        let mut psm = PartialSolid::new();
        let p = CouplingParams::paper(0.9);
        // Twice, so the second build runs on reused buffers.
        for _ in 0..2 {
            c.build(n, periodic, &unit_lattice(), &p, &x, &v, &w, &r, &mut psm);
        }
        // Synthetic cell moments (m, rho): each entry's momentum B_e (m + rho u_e).
        psm.cell_moments = (0..psm.len())
            .map(|k| [1e-3 * (k % 7) as f64, 0.0, 1e-5 / (1 + k % 3) as f64, -1.0])
            .collect();
        let mut f = vec![Vector3::zeros(); x.len()];
        let mut t = vec![Vector3::zeros(); x.len()];
        c.forces(&psm, &unit_lattice(), &x, n, periodic, &mut f, &mut t);
        (psm, f, t)
    })
}

#[test]
fn deterministic_for_any_thread_count() {
    for periodic in [[false; 3], [true, false, true]] {
        let (a, fa, ta) = build_and_forces(1, periodic);
        let (b, fb, tb) = build_and_forces(2, periodic);
        let (c, fc, tc) = build_and_forces(5, periodic);
        check_csr(&a, 40 * 30 * 20);
        assert!(a.entry_particle.windows(1).count() > 5000);
        for s in [&b, &c] {
            assert_eq!(a.cells, s.cells);
            assert_eq!(a.entry_start, s.entry_start);
            assert_eq!(a.entry_particle, s.entry_particle);
            assert_eq!(
                a.entry_b.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                s.entry_b.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            );
            assert_eq!(a.entry_us, s.entry_us);
        }
        assert_eq!(fa, fb);
        assert_eq!(fa, fc);
        assert_eq!(ta, tb);
        assert_eq!(ta, tc);
    }
}

#[test]
fn force_and_torque_reduction() {
    // With entry momenta -B u_s (cell moments m = 0, rho = -1) for a sphere spinning about z in a periodic box that cuts
    // through it, F = sum B u_s = 0 by symmetry (up to round-off) and
    // T_z = sum B (x^2 + y^2) omega > 0, computed here independently from the entries.
    let units = FluidUnits {
        dx_m: 1e-3,
        dt_s: 1e-3,
        rho_kg_m3: 1000.0,
        nu_m2_s: 1e-6,
        tau: 1.0,
    };
    let n = [16, 16, 16];
    let x = Vector3::new(0.5, 8.0, 15.5) * units.dx_m; // a cell corner, on the periodic boundary
    let w = Vector3::new(0.0, 0.0, 2.0); // rad/s
    let mut c = Coupling::new();
    let mut psm = PartialSolid::new();
    let p = CouplingParams::paper(1.0);
    c.build(
        n,
        [true; 3],
        &units,
        &p,
        &[x],
        &[Vector3::zeros()],
        &[w],
        &[4.0 * units.dx_m],
        &mut psm,
    );
    let mut expect_tz = 0.0;
    let wl = w.z * units.dt_s;
    psm.cell_moments = vec![[0.0, 0.0, 0.0, -1.0]; psm.len()];
    for k in 0..psm.len() {
        for e in psm.entries(k) {
            let (b, us) = (psm.entry_b[e], psm.entry_us[e]);
            assert_eq!(
                psm.entry_momentum(k, e),
                [-b * us[0], -b * us[1], -b * us[2]]
            );
            // r_perp^2 = |u_s|^2 / omega^2 for a pure spin about z.
            expect_tz += b * (us[0] * us[0] + us[1] * us[1]) / wl;
        }
    }
    let mut f = vec![Vector3::zeros()];
    let mut t = vec![Vector3::zeros()];
    c.forces(&psm, &units, &[x], n, [true; 3], &mut f, &mut t);
    let tz = expect_tz * units.torque_scale_nm();
    assert!(f[0].norm() < 1e-12 * tz / units.dx_m, "{}", f[0]);
    assert!(t[0].x.abs() < 1e-12 * tz && t[0].y.abs() < 1e-12 * tz);
    assert!((t[0].z - tz).abs() < 1e-12 * tz, "{} vs {tz}", t[0].z);
}

#[test]
fn auto_substeps_respects_the_limit() {
    assert_eq!(auto_substeps(2e-5, 0.2 * 3.42e-6), 30);
    assert_eq!(auto_substeps(1e-5, 1e-5), 1);
    assert_eq!(auto_substeps(1e-5, 2e-5), 1);
    assert_eq!(auto_substeps(3e-5, 1e-5), 3);
    for (f, d) in [(2e-5, 6.84e-7), (1e-4, 3e-7), (7e-6, 7e-7)] {
        let n = auto_substeps(f, d);
        assert!(f / n as f64 <= d && (n == 1 || f / (n - 1) as f64 > d));
    }
    assert_eq!(auto_substeps(f64::NAN, 1.0), 1);
    assert_eq!(auto_substeps(1.0, 0.0), 1);
}

#[test]
fn empty_and_outside_particles() {
    let mut c = Coupling::new();
    let mut psm = PartialSolid::new();
    let p = CouplingParams::paper(1.0);
    c.build(
        [8; 3],
        [false; 3],
        &unit_lattice(),
        &p,
        &[],
        &[],
        &[],
        &[],
        &mut psm,
    );
    assert!(psm.is_empty());
    assert_eq!(psm.entry_start, vec![0]);
    // A particle wholly outside a walled box touches nothing.
    c.build(
        [8; 3],
        [false; 3],
        &unit_lattice(),
        &p,
        &[Vector3::new(-5.0, 4.0, 4.0)],
        &[Vector3::zeros()],
        &[Vector3::zeros()],
        &[2.0],
        &mut psm,
    );
    assert!(psm.is_empty());
}

#[test]
fn build_fractions_match_the_per_cell_function() {
    // The build shares the sub-sample lines along a row; every entry's eps (B = eps) must be
    // the value of `cell_solid_fraction` for that cell (the per-cell n^3 count, itself checked
    // against point counting), for several n and radii, with periodic wrap on x.
    use lbdem::coupling::cell_solid_fraction;
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let n = [20, 22, 21];
    let (mut checked, mut differ) = (0usize, 0usize);
    for sub in [1u32, 3, 4, 8] {
        for r in [0.7, 2.45, 4.0, 6.3] {
            for _ in 0..6 {
                let x = Vector3::new(
                    19.0 + 2.0 * rng.random::<f64>(),
                    11.0 + rng.random::<f64>(),
                    10.0 + rng.random::<f64>(),
                );
                let m = SolidFractionMethod::CellDecomposition { subsamples: sub };
                let psm = build_one(n, [true, false, false], params(m, BWeight::Epsilon), x, r);
                for (k, &cell) in psm.cells.iter().enumerate() {
                    let c = cell as usize;
                    let ijk = [c % n[0], (c / n[0]) % n[1], c / (n[0] * n[1])];
                    let mut d = [0.0; 3];
                    for a in 0..3 {
                        d[a] = ijk[a] as f64 + 0.5 - x[a];
                    }
                    // Minimum image on x.
                    d[0] -= n[0] as f64 * (d[0] / n[0] as f64).round();
                    let want = cell_solid_fraction(d, r, m);
                    let got = psm.entry_b[psm.entry_start[k] as usize];
                    checked += 1;
                    if got != want {
                        differ += 1;
                        // Only a sub-sample on the surface may flip with round-off.
                        let q = (sub as f64).powi(3);
                        assert!((got - want).abs() <= 1.0 / q + 1e-15, "{got} {want}");
                    }
                }
            }
        }
    }
    println!("{checked} cells checked, {differ} differ by one sub-sample");
    assert!(
        checked > 10_000 && differ * 1000 <= checked,
        "{differ} of {checked}"
    );
}
