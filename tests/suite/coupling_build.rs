//! The build of the partially saturated cells against an independent reference, over moving
//! packings: neither the row bins nor the layout of covered cells that `Coupling::build` keeps
//! between steps may make a step's cells, weights or solid velocities differ from a direct
//! build at the current positions, in any bit (docs/coupling-performance.md).

use lbdem::coupling::SolidFractionMethod;
use lbdem::coupling::{b_weight, cell_solid_fraction, BWeight, Coupling, CouplingParams};
use lbdem::lbm::PartialSolid;
use lbdem::units::FluidUnits;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn unit_lattice() -> FluidUnits {
    FluidUnits {
        dx_m: 1.0,
        dt_s: 1.0,
        rho_kg_m3: 1.0,
        nu_m2_s: 0.1,
        tau: 0.8,
    }
}

/// Minimum image of d on an axis of length n.
fn wrap(d: f64, n: usize, periodic: bool) -> f64 {
    if periodic {
        d - n as f64 * (d / n as f64).round()
    } else {
        d
    }
}

/// One entry of the reference: (cell, particle, B, u_s).
type Entry = (usize, usize, f64, [f64; 3]);

/// Every (cell, particle) with eps > 0 by brute force over each particle's bounding box, eps
/// from the per-cell function, B of each cell's total eps shared in proportion, u_s = v + omega x r;
/// sorted by cell, then particle.
#[allow(clippy::too_many_arguments)]
fn reference(
    n: [usize; 3],
    periodic: [bool; 3],
    p: &CouplingParams,
    x: &[Vector3<f64>],
    v: &[Vector3<f64>],
    w: &[Vector3<f64>],
    r: &[f64],
) -> Vec<Entry> {
    let mut out = Vec::new();
    for k in 0..x.len() {
        let reach = (r[k] + 2.0).ceil() as i64;
        let mut seen = std::collections::BTreeSet::new();
        for dk in -reach..=reach {
            for dj in -reach..=reach {
                for di in -reach..=reach {
                    let ijk = [di, dj, dk];
                    let mut cell = [0usize; 3];
                    let mut d = [0.0; 3];
                    let mut inside = true;
                    for a in 0..3 {
                        let c = x[k][a].floor() as i64 + ijk[a];
                        let m = n[a] as i64;
                        if !periodic[a] && (c < 0 || c >= m) {
                            inside = false;
                        }
                        cell[a] = c.rem_euclid(m) as usize;
                        d[a] = wrap(c as f64 + 0.5 - x[k][a], n[a], periodic[a]);
                    }
                    let idx = cell[0] + n[0] * (cell[1] + n[1] * cell[2]);
                    if !inside || !seen.insert(idx) {
                        continue;
                    }
                    let eps = cell_solid_fraction(d, r[k], p.method);
                    if eps <= 0.0 {
                        continue;
                    }
                    let us = [
                        v[k][0] + w[k][1] * d[2] - w[k][2] * d[1],
                        v[k][1] + w[k][2] * d[0] - w[k][0] * d[2],
                        v[k][2] + w[k][0] * d[1] - w[k][1] * d[0],
                    ];
                    // eps for now; the cell's weight follows once all its entries are known.
                    out.push((idx, k, eps, us));
                }
            }
        }
    }
    out.sort_by_key(|e| (e.0, e.1));
    let mut i = 0;
    while i < out.len() {
        let mut j = i;
        let mut sum = 0.0;
        while j < out.len() && out[j].0 == out[i].0 {
            sum += out[j].2;
            j += 1;
        }
        // eq. 2.10 of the cell's total solid fraction, shared in proportion to the fractions.
        let b = b_weight(sum, p.tau, p.b_weight);
        for e in &mut out[i..j] {
            e.2 = if j - i == 1 { b } else { b * e.2 / sum };
        }
        i = j;
    }
    out
}

fn entries(psm: &PartialSolid) -> Vec<Entry> {
    let mut out = Vec::new();
    for k in 0..psm.len() {
        for e in psm.entries(k) {
            out.push((
                psm.cells[k] as usize,
                psm.entry_particle[e] as usize,
                psm.entry_b[e],
                psm.entry_us[e],
            ));
        }
    }
    out
}

/// Every array of the CSR as bits, in one list (equal lists: bitwise equal builds).
fn bits(psm: &PartialSolid) -> Vec<u64> {
    let mut out: Vec<u64> = vec![psm.cells.len() as u64, psm.entry_particle.len() as u64];
    out.extend(psm.cells.iter().map(|&c| c as u64));
    out.extend(psm.entry_start.iter().map(|&c| c as u64));
    out.extend(psm.entry_particle.iter().map(|&c| c as u64));
    out.extend(psm.entry_b.iter().map(|b| b.to_bits()));
    out.extend(psm.entry_us.iter().flat_map(|u| u.map(f64::to_bits)));
    out.extend(psm.cell_b.iter().map(|b| b.to_bits()));
    out.extend(psm.cell_v.iter().flat_map(|v| v.map(f64::to_bits)));
    out
}

/// A dense random packing drifting through the box (some grains overlap, so cells are
/// shared) at up to `speed` cells per step, followed for `steps` builds. Each step: the
/// persistent `Coupling` (bins and, for the linear estimate, the layout of covered cells
/// reused) must give bitwise what a direct build (`Coupling::direct`) gives, and the same
/// cells and particles as the brute-force reference, with B and u_s equal to round-off.
/// Returns (bins made, layouts made whole, layouts patched).
fn follow(
    method: SolidFractionMethod,
    weight: BWeight,
    periodic: [bool; 3],
    steps: usize,
    speed: f64,
) -> (u64, u64, u64) {
    follow_with(method, weight, periodic, steps, |_| speed)
}

/// [`follow`] with particle k's speed `speed(k)`.
fn follow_with(
    method: SolidFractionMethod,
    weight: BWeight,
    periodic: [bool; 3],
    steps: usize,
    speed: impl Fn(usize) -> f64,
) -> (u64, u64, u64) {
    let n = [28, 24, 18];
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let np = 90;
    let mut x: Vec<Vector3<f64>> = (0..np)
        .map(|_| {
            Vector3::new(
                rng.random::<f64>() * n[0] as f64,
                rng.random::<f64>() * n[1] as f64,
                rng.random::<f64>() * n[2] as f64,
            )
        })
        .collect();
    let v: Vec<Vector3<f64>> = (0..np)
        .map(|k| {
            Vector3::new(rng.random(), rng.random(), rng.random()).map(|c: f64| c - 0.5)
                * (2.0 * speed(k))
        })
        .collect();
    let w: Vec<Vector3<f64>> = (0..np)
        .map(|_| Vector3::new(rng.random(), rng.random(), rng.random()).map(|c: f64| c - 0.5) * 0.1)
        .collect();
    let r: Vec<f64> = (0..np).map(|_| 1.2 + 1.8 * rng.random::<f64>()).collect();
    let p = CouplingParams {
        method,
        b_weight: weight,
        tau: 0.8,
    };
    let units = unit_lattice();
    let mut kept = Coupling::new();
    let mut direct = Coupling::direct();
    let mut psm = PartialSolid::new();
    let mut direct_psm = PartialSolid::new();
    let mut compared = 0usize;
    for _ in 0..steps {
        kept.build(n, periodic, &units, &p, &x, &v, &w, &r, &mut psm);
        direct.build(n, periodic, &units, &p, &x, &v, &w, &r, &mut direct_psm);
        assert_eq!(
            bits(&psm),
            bits(&direct_psm),
            "the kept bins or layout changed the result"
        );
        // The build's per-cell sums are those of `PartialSolid::sum_cells`, bit for bit.
        let mut summed = psm.clone();
        summed.sum_cells();
        assert_eq!(bits(&psm), bits(&summed), "cell sums differ from sum_cells");
        let got = entries(&psm);
        let want = reference(n, periodic, &p, &x, &v, &w, &r);
        assert_eq!(got.len(), want.len());
        for (g, e) in got.iter().zip(&want) {
            assert_eq!((g.0, g.1), (e.0, e.1));
            assert!((g.2 - e.2).abs() < 1e-12, "B {} vs {}", g.2, e.2);
            for a in 0..3 {
                assert!(
                    (g.3[a] - e.3[a]).abs() < 1e-12,
                    "u_s {:?} vs {:?}",
                    g.3,
                    e.3
                );
            }
        }
        compared += got.len();
        for (xi, vi) in x.iter_mut().zip(&v) {
            *xi += vi;
            // Keep the packing in the box on periodic axes, as the DEM does.
            for a in 0..3 {
                if periodic[a] {
                    xi[a] = xi[a].rem_euclid(n[a] as f64);
                }
            }
        }
    }
    let (rebins, layouts, patches) = (direct.rebins(), kept.layouts_made(), kept.layouts_patched());
    println!(
        "{method:?} {weight:?} {periodic:?}: {compared} entries compared, {rebins} rebins \
         (direct), {layouts} layouts made and {patches} patched (kept) in {steps} builds"
    );
    assert!(compared > 1000 * steps);
    (rebins, layouts, patches)
}

#[test]
fn analytic_builds_match_the_reference_while_grains_move() {
    for periodic in [[false; 3], [false, false, true], [true, true, true]] {
        for weight in [BWeight::Epsilon, BWeight::NobleTorczynski] {
            // Up to 0.15 cells per step: bins and layout are remade or patched every few
            // steps.
            let (rebins, layouts, patches) =
                follow(SolidFractionMethod::Analytic, weight, periodic, 12, 0.15);
            assert!(rebins > 1 && rebins < 12, "{rebins} rebins");
            assert!(
                layouts >= 1 && layouts + patches > 1,
                "{layouts} + {patches} layouts"
            );
            assert!(layouts + patches <= 12, "{layouts} + {patches} layouts");
        }
    }
}

#[test]
fn a_kept_layout_of_covered_cells_gives_the_direct_build_while_grains_creep() {
    // Up to 0.02 cells per step: the layout (a skin of 0.25 cells) serves many steps, each
    // of them compared bitwise with the direct build; the grains still cross cell boundaries,
    // so the covered set changes under the kept layout.
    for periodic in [[false; 3], [true, false, true], [true, true, true]] {
        let (_, layouts, patches) = follow(
            SolidFractionMethod::Analytic,
            BWeight::NobleTorczynski,
            periodic,
            40,
            0.02,
        );
        // A grain crossing a periodic edge moves by the box length: it is refreshed.
        assert!(
            (2..=12).contains(&(layouts + patches)),
            "{layouts} + {patches} layouts in 40 builds"
        );
    }
}

#[test]
fn a_patched_layout_gives_the_direct_build_when_a_few_grains_run_ahead() {
    // Every tenth grain at up to 0.2 cells per step, the others at 0.004: the fast ones
    // leave their skin every few steps and are merged in afresh while the slow ones keep
    // their entries; every step is compared bitwise with the direct build, on walled,
    // partly and fully periodic boxes (grains crossing the periodic edges included).
    for periodic in [[false; 3], [true, false, true], [true, true, true]] {
        let (_, layouts, patches) = follow_with(
            SolidFractionMethod::Analytic,
            BWeight::NobleTorczynski,
            periodic,
            40,
            |k| if k % 10 == 0 { 0.2 } else { 0.004 },
        );
        assert_eq!(layouts, 1, "made whole only at the start");
        assert!(patches >= 10, "{patches} patches in 40 builds");
    }
}

#[test]
fn reused_bins_give_the_fresh_build_for_the_cell_decomposition() {
    // The shared sub-sampling of a row may differ from the per-cell count by one sub-sample
    // (tests/suite/coupling_geometry.rs), so here only the bitwise reuse check applies.
    let n = [30, 20, 16];
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let np = 60;
    let mut x: Vec<Vector3<f64>> = (0..np)
        .map(|_| {
            Vector3::new(rng.random(), rng.random(), rng.random())
                .component_mul(&Vector3::new(30.0, 20.0, 16.0))
        })
        .collect();
    let v: Vec<Vector3<f64>> = (0..np)
        .map(|_| Vector3::new(rng.random(), rng.random(), rng.random()).map(|c: f64| c - 0.5) * 0.3)
        .collect();
    let w = vec![Vector3::new(0.0, 0.0, 0.02); np];
    let r: Vec<f64> = (0..np).map(|_| 1.5 + 2.0 * rng.random::<f64>()).collect();
    let p = CouplingParams::paper(0.7);
    let mut kept = Coupling::new();
    let (mut a, mut b) = (PartialSolid::new(), PartialSolid::new());
    for _ in 0..10 {
        kept.build(
            n,
            [false, false, true],
            &unit_lattice(),
            &p,
            &x,
            &v,
            &w,
            &r,
            &mut a,
        );
        Coupling::new().build(
            n,
            [false, false, true],
            &unit_lattice(),
            &p,
            &x,
            &v,
            &w,
            &r,
            &mut b,
        );
        assert_eq!(bits(&a), bits(&b));
        assert!(a.entry_particle.len() > 2000);
        for (xi, vi) in x.iter_mut().zip(&v) {
            *xi += vi;
            xi.z = xi.z.rem_euclid(16.0);
        }
    }
    assert!(kept.rebins() > 1 && kept.rebins() < 10, "{}", kept.rebins());
}
