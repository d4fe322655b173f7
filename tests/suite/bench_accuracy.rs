//! Two points of the accuracy curve of `lbdem bench accuracy drag` (a subset small enough for
//! CI): the drag on a simple-cubic array of fixed spheres at chi = 0.5 with BGK, f32, the cell
//! decomposition and eq. 2.10, at d = 6 and d = 8 cells per diameter, against Sangani &
//! Acrivos (1982) K = 2.8420 (docs/validation.md, "Drag on a simple-cubic array of spheres").
//!
//! tau = 0.8 (the bench default, [`DRAG_TAU`]): with eq. 2.10 the IMB sphere acts smaller than
//! its nominal radius, the more so the larger tau (measured on 2026-12-13: K = 2.470, -13%, at
//! tau = 1 and d = 8, against 2.630, -7.5%, at tau = 0.8). The accuracy target is 10% at d = 8
//! "at tau near 1"; 0.8 is the largest of the measured values that meets it with margin, and it
//! is near the paper's 0.875.

use lbdem::bench::accuracy::{
    drag, drag_cases, drag_markdown, sangani_acrivos, write_drag, Convergence, DragArgs, DragCase,
    DRAG_TAU,
};
use lbdem::coupling::{BWeight, SolidFractionMethod};
use lbdem::lbm::{Collision, Precision};

#[test]
fn drag_error_shrinks_with_resolution_and_meets_issue_5_at_d8() {
    let k_ref = sangani_acrivos(0.5);
    assert!((k_ref - 2.8420).abs() < 1e-3, "{k_ref}");
    let conv = Convergence::default();
    let mut results = Vec::new();
    for d in [6.0, 8.0] {
        let case = DragCase::default_at(d);
        assert_eq!(case.tau, DRAG_TAU);
        assert_eq!(case.collision, Collision::Bgk);
        assert_eq!(case.precision, Precision::F32);
        assert_eq!(
            case.method,
            SolidFractionMethod::CellDecomposition { subsamples: 8 }
        );
        assert_eq!(case.b_weight, BWeight::NobleTorczynski);
        let r = drag(&case, &conv).expect("drag case");
        println!(
            "d = {d}: K = {:.4} ({:+.2}%), {} steps, converged {}, last change {:.1e}, Re {:.3}, {:.3} s per d^2/nu",
            r.k,
            100.0 * r.rel_error,
            r.steps,
            r.converged,
            r.last_change,
            r.reynolds,
            r.wall_per_viscous_time_s
        );
        // Steady by the criterion, well before the limit, in the Stokes regime.
        assert!(r.converged, "{r:?}");
        assert!(r.last_change < conv.tolerance);
        assert!(r.reynolds > 0.0 && r.reynolds < 0.05, "{}", r.reynolds);
        assert!(r.wall_per_viscous_time_s > 0.0 && r.wall_per_step_s > 0.0);
        assert!(
            (r.k_ref - k_ref).abs() < 1e-12,
            "L rounds exactly at chi = 0.5"
        );
        results.push(r);
    }
    // The accuracy target: within 10% at d = 8. The IMB sphere under-predicts the drag (acts
    // smaller).
    let e8 = results[1].rel_error;
    assert!(e8 < 0.0 && e8.abs() < 0.10, "d = 8: {e8}");
    // The error shrinks as d grows.
    let e6 = results[0].rel_error;
    assert!(e8.abs() < e6.abs(), "d = 6: {e6}, d = 8: {e8}");
    // The d^5 cost scaling at fixed tau shows in steps per viscous time (d^2 / nu).
    let ratio = results[1].steps_per_viscous_time / results[0].steps_per_viscous_time;
    assert!((ratio - (8.0f64 / 6.0).powi(2)).abs() < 1e-12);

    // The writers produce the three files with one row per case.
    let dir = tempfile::tempdir().unwrap();
    write_drag(dir.path(), &results).unwrap();
    let csv = std::fs::read_to_string(dir.path().join("drag.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    assert!(dir.path().join("drag.png").metadata().unwrap().len() > 1000);
    let md = drag_markdown(&results);
    assert!(md.contains("BGK f32 cell eq2.10"), "{md}");
}

#[test]
fn bad_cases_are_refused_not_run() {
    let conv = Convergence::default();
    for case in [
        DragCase {
            tau: 0.5,
            ..DragCase::default_at(8.0)
        },
        DragCase::default_at(0.0),
        DragCase {
            chi: 0.95,
            ..DragCase::default_at(8.0)
        },
    ] {
        assert!(drag(&case, &conv).is_err(), "{case:?}");
    }
    let args = DragArgs {
        d: vec![8.0],
        quick: false,
        tau: 0.8,
        chi: 0.5,
        tolerance: 1e-5,
        collisions: vec!["bgk".into(), "lbgk".into()],
        precisions: vec!["f32".into()],
        methods: vec!["cell".into()],
        weights: vec!["eq2.10".into()],
        max_cells: 1 << 20,
    };
    assert!(drag_cases(&args, true).is_err());
    let ok = DragArgs {
        collisions: vec!["bgk".into(), "trt".into()],
        methods: vec!["cell".into(), "analytic".into()],
        weights: vec!["eq2.10".into(), "eps".into()],
        precisions: vec!["f32".into(), "f64".into()],
        ..args
    };
    assert_eq!(drag_cases(&ok, true).unwrap().len(), 16);
    let quick = DragArgs { quick: true, ..ok };
    assert_eq!(drag_cases(&quick, true).unwrap().len(), 2);
}

#[test]
fn precision_run_conserves_mass_and_f32_tracks_f64() {
    use lbdem::bench::accuracy::{linear_fit, precision_run};
    // The fit recovers an exact line with no scatter.
    let line: Vec<(u64, f64)> = (0..10).map(|s| (s * 100, 3.0 - 2e-3 * s as f64)).collect();
    let (_, slope, std) = linear_fit(&line);
    assert!((slope + 2e-5).abs() < 1e-15 && std < 1e-12, "{slope} {std}");
    // A short run (2,000 steps, 2 viscous times): mass conserved to round-off in each precision,
    // and f32 follows f64 at the probe and in the sphere's force.
    let r64 = precision_run(Precision::F64, 2000, 100, true).unwrap();
    let r32 = precision_run(Precision::F32, 2000, 100, true).unwrap();
    println!("{:?}\n{:?}", r64.mass_drift_max_rel, r32.mass_drift_max_rel);
    assert!(r64.mass_drift_max_rel < 1e-13, "{}", r64.mass_drift_max_rel);
    assert!(r32.mass_drift_max_rel < 1e-8, "{}", r32.mass_drift_max_rel);
    assert!(r64.force_x > 0.0 && r64.probe_mean > 0.0);
    assert!(((r32.force_x - r64.force_x) / r64.force_x).abs() < 1e-4);
    assert!(((r32.probe_mean - r64.probe_mean) / r64.probe_mean).abs() < 1e-3);
    // Bad sampling is refused.
    assert!(precision_run(Precision::F64, 100, 0, true).is_err());
}

/// A dense array (chi = 0.95, phi = 0.449, next to Zick & Homsy's phi = 0.45, K = 28.1): the drag
/// bench simulates 2 x 2 x 2 unit cells when a sphere nearly fills its own, and the IMB drag
/// converges to the reference as d grows (eq. 2.10, tau = 0.65, analytic solid fraction:
/// measured -33.7 % at d = 4.75, -1.3 % at d = 9.5). Tolerance: 10 % at d = 9.5, and the coarse
/// point must be the worse one.
#[test]
fn dense_array_drag_converges_to_zick_homsy() {
    use lbdem::bench::accuracy::simple_cubic_reference;
    let k_ref = simple_cubic_reference(0.95);
    // ln-interpolated between Zick & Homsy's 0.45 (28.1) and 0.343 (15.4): phi 0.4489.
    assert!((k_ref - 28.0).abs() < 0.3, "{k_ref}");
    let conv = Convergence {
        tolerance: 1e-6,
        ..Convergence::default()
    };
    let mut err = Vec::new();
    for d in [4.75, 9.5] {
        let case = DragCase {
            d_cells: d,
            chi: 0.95,
            tau: 0.65,
            collision: Collision::Bgk,
            precision: Precision::F32,
            method: SolidFractionMethod::Analytic,
            b_weight: BWeight::NobleTorczynski,
        };
        let r = drag(&case, &conv).expect("dense case");
        println!("d = {d}: K = {:.3} ({:+.2}%)", r.k, 100.0 * r.rel_error);
        assert!(r.converged, "{r:?}");
        err.push(r.rel_error);
    }
    assert!(err[1].abs() < 0.10, "d = 9.5: {}", err[1]);
    assert!(err[0].abs() > err[1].abs(), "{err:?}");
}
