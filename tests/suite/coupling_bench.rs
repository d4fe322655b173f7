//! Accuracy versus cost of the solid-fraction estimates, and the coupling's time per fluid
//! step on a paper-like packing. The quick tests assert the accuracy claims of the module
//! docs; the `#[ignore]`d ones print the timing tables (run with
//! `cargo test --release --test suite coupling_bench:: -- --ignored --nocapture`).

use lbdem::bench::coupling::{solid_fraction_cost, time_coupling, time_step_with_coupling};
use lbdem::coupling::{BWeight, CouplingParams, SolidFractionMethod};
use lbdem::lbm::Precision;
use lbdem::testing::packing::paper_like_packing;

#[test]
fn fraction_estimates_accuracy() {
    for r in [4.0, 8.0] {
        let cd = solid_fraction_cost(
            SolidFractionMethod::CellDecomposition { subsamples: 8 },
            r,
            30,
            1,
        );
        let an = solid_fraction_cost(SolidFractionMethod::Analytic, r, 30, 1);
        println!("R = {r}: cell decomposition n=8 {cd:?}\n        analytic {an:?}");
        assert!(cd.worst_rel_error < 2e-3 && an.worst_rel_error < 1e-2);
        // Both are (nearly) unbiased on average.
        assert!(cd.mean_rel_error.abs() < 5e-4 && an.mean_rel_error.abs() < 2e-3);
    }
}

#[test]
fn packing_builds() {
    let s = paper_like_packing(200, 6.0, 1);
    assert!((180..=220).contains(&s.pos.len()), "{}", s.pos.len());
    let (t, psm) = time_coupling(&s, &CouplingParams::paper(0.8), 1);
    // Every grain covers about its volume in cells (eps-weighted sum is checked elsewhere).
    let per = t.entries as f64 / t.grains as f64;
    let vol = std::f64::consts::PI / 6.0 * (6.0f64 * 0.98).powi(3);
    assert!(per > vol && per < 2.5 * vol, "{per} {vol}");
    assert_eq!(psm.len(), t.covered_cells);
}

#[test]
#[ignore]
fn fraction_cost_table() {
    for r in [2.0, 4.0, 6.0, 8.0, 10.0] {
        for m in [
            SolidFractionMethod::CellDecomposition { subsamples: 4 },
            SolidFractionMethod::CellDecomposition { subsamples: 8 },
            SolidFractionMethod::Analytic,
        ] {
            let c = solid_fraction_cost(m, r, 200, 7);
            println!(
                "R {r:4.1} {m:?}: mean {:+.2e} rms {:.2e} worst {:.2e}  {:.1} us/sphere",
                c.mean_rel_error,
                c.rms_rel_error,
                c.worst_rel_error,
                c.ns_per_sphere * 1e-3
            );
        }
    }
}

#[test]
#[ignore]
fn coupling_time_table() {
    // The paper's ~9,000 grains at 8 cells per diameter; at 20 cells per diameter the paper's
    // tank (300 M cells, 23 GB in f32) does not fit this machine, so 1,000 grains in a tank
    // scaled with them (same covered fraction of the lattice).
    for (grains, cpd) in [(8952usize, 8.0), (1000, 20.0)] {
        for m in [
            SolidFractionMethod::CellDecomposition { subsamples: 8 },
            SolidFractionMethod::Analytic,
        ] {
            let s = paper_like_packing(grains, cpd, 3);
            let p = CouplingParams {
                method: m,
                b_weight: BWeight::NobleTorczynski,
                tau: 0.875,
            };
            let t = time_step_with_coupling(&s, &p, Precision::F32, 3);
            println!(
                "{grains} grains, {cpd} cells/d, {m:?}: lattice {} cells, {} covered, build {:.3} s, forces {:.3} s, plain step {:.3} s, PSM step {:.3} s, overhead {:.0}%",
                t.coupling.lattice_cells,
                t.coupling.covered_cells,
                t.coupling.build_s,
                t.coupling.forces_s,
                t.plain_step_s,
                t.psm_step_s,
                100.0 * t.overhead()
            );
        }
    }
}

/// Per-step times on the quick-collapse-like packing and at 8 and 20 cells per
/// diameter (fewer grains than the paper's at 8 and 20 cells/d, in a tank scaled with them, so
/// the lattice fits this machine; the covered fraction stays the paper's).
#[test]
#[ignore]
fn psm_step_table() {
    use lbdem::testing::packing::quick_like_packing;
    let reps: usize = std::env::var("PSM_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let scenes = [
        ("quick-like 5 c/d", quick_like_packing(5)),
        (
            "paper-like 2000 grains 8 c/d",
            paper_like_packing(2000, 8.0, 3),
        ),
        (
            "paper-like 250 grains 20 c/d",
            paper_like_packing(250, 20.0, 3),
        ),
    ];
    for (name, s) in scenes {
        for m in [
            SolidFractionMethod::CellDecomposition { subsamples: 8 },
            SolidFractionMethod::Analytic,
        ] {
            let p = CouplingParams {
                method: m,
                b_weight: BWeight::NobleTorczynski,
                tau: 0.6875,
            };
            let t = time_step_with_coupling(&s, &p, Precision::F32, reps);
            let multi = t.coupling.entries - t.coupling.covered_cells;
            println!(
                "{name}, {m:?}: {} grains, lattice {} cells, {} covered ({} extra entries), build {:.4} s, forces {:.4} s, plain step {:.4} s, PSM step {:.4} s, overhead {:.0}%",
                t.coupling.grains,
                t.coupling.lattice_cells,
                t.coupling.covered_cells,
                multi,
                t.coupling.build_s,
                t.coupling.forces_s,
                t.plain_step_s,
                t.psm_step_s,
                100.0 * t.overhead()
            );
        }
    }
}

/// A profiling driver (`perf record`): `PROFILE_PHASE` = build, forces, psm or plain repeats
/// one phase of a coupled step on the quick-collapse-like packing `PROFILE_REPS` times.
#[test]
#[ignore]
fn profile_quick_phase() {
    use lbdem::coupling::Coupling;
    use lbdem::lbm::{Fluid, FluidParams, Grid, PartialSolid};
    use lbdem::testing::packing::{quick_like_packing, unit_lattice};
    use nalgebra::Vector3;
    let phase = std::env::var("PROFILE_PHASE").unwrap_or_else(|_| "build".into());
    let reps: usize = std::env::var("PROFILE_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20);
    // PROFILE_SCENE = quick (default), paper8 or paper20; PROFILE_METHOD = analytic or cell.
    let s = match std::env::var("PROFILE_SCENE").as_deref() {
        Ok("paper8") => paper_like_packing(2000, 8.0, 3),
        Ok("paper20") => paper_like_packing(250, 20.0, 3),
        _ => quick_like_packing(5),
    };
    let method = match std::env::var("PROFILE_METHOD").as_deref() {
        Ok("cell") => SolidFractionMethod::CellDecomposition { subsamples: 8 },
        _ => SolidFractionMethod::Analytic,
    };
    let p = CouplingParams {
        method,
        b_weight: BWeight::NobleTorczynski,
        tau: 0.65,
    };
    let units = unit_lattice(p.tau);
    let grid = Grid {
        n: s.grid_n,
        periodic: s.periodic,
    };
    let mut c = Coupling::new();
    let mut psm = PartialSolid::new();
    let np = s.pos.len();
    let (mut f, mut t) = (vec![Vector3::zeros(); np], vec![Vector3::zeros(); np]);
    let mut fluid = Fluid::new(grid, Precision::F32).unwrap();
    let fp = FluidParams::bgk(p.tau);
    let mut empty = PartialSolid::new();
    let build = |c: &mut Coupling, psm: &mut PartialSolid| {
        c.build(
            s.grid_n, s.periodic, &units, &p, &s.pos, &s.vel, &s.omega, &s.radius, psm,
        )
    };
    build(&mut c, &mut psm);
    let t0 = std::time::Instant::now();
    for _ in 0..reps {
        match phase.as_str() {
            "build" => build(&mut c, &mut psm),
            "forces" => c.forces(&psm, &units, &s.pos, s.grid_n, s.periodic, &mut f, &mut t),
            "psm" => fluid.step(&fp, &mut psm),
            _ => fluid.step(&fp, &mut empty),
        }
    }
    println!(
        "{phase}: {:.3} ms per call",
        t0.elapsed().as_secs_f64() * 1e3 / reps as f64
    );
}

/// The coupling's cost against its target (at most 50 % of the fluid step) in one interleaved
/// run: per fluid step, the coupling (build, forces, extra cost of the solid collision) against
/// the plain fluid step, and the DEM
/// sub-steps, for the quick-collapse-like packing and paper-like packings at 8 and 20 cells
/// per diameter (`cargo test --release --test suite coupling_bench::coupled_step_table -- --ignored
/// --nocapture`; COUPLED_REPS sets the repetitions).
#[test]
#[ignore]
fn coupled_step_table() {
    use lbdem::bench::coupling::time_coupled_step;
    use lbdem::testing::packing::quick_like_packing;
    let reps: usize = std::env::var("COUPLED_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let scenes = [
        ("quick-like 5 c/d, 20 sub-steps", quick_like_packing(5), 20),
        (
            "paper-like 2000 grains 8 c/d, 100 sub-steps",
            paper_like_packing(2000, 8.0, 3),
            100,
        ),
        (
            "paper-like 250 grains 20 c/d, 100 sub-steps",
            paper_like_packing(250, 20.0, 3),
            100,
        ),
    ];
    for (name, s, sub) in scenes {
        for m in [
            SolidFractionMethod::CellDecomposition { subsamples: 8 },
            SolidFractionMethod::Analytic,
        ] {
            let p = CouplingParams {
                method: m,
                b_weight: BWeight::NobleTorczynski,
                tau: 0.875,
            };
            let t = time_coupled_step(&s, &p, Precision::F32, sub, reps).unwrap();
            println!(
                "{name}, {m:?}: {} grains, {} cells, {} covered, build {:.4} s, forces {:.4} s, plain step {:.4} s, PSM step {:.4} s, coupling overhead {:.0}%, DEM sub-steps {:.4} s",
                t.coupling.grains,
                t.coupling.lattice_cells,
                t.coupling.covered_cells,
                t.coupling.build_s,
                t.coupling.forces_s,
                t.plain_step_s,
                t.psm_step_s,
                100.0 * t.overhead(),
                t.dem_substeps_s
            );
        }
    }
}

/// The quick collapse's own coupled step, phase by phase, on its real packing: the job
/// `COUPLING_JOB` (default jobs/quick/collapse-dense.toml) forked from the deposition checkpoint
/// `COUPLING_PARENT` (default runs/quick-deposition-dense/checkpoints/final.lbdem), advanced
/// `COUPLING_WARMUP` steps (default 300, so the gate is gone and the grains move), then
/// `COUPLING_STEPS` steps (default 40) timed phase by phase: build, fluid step with the covered
/// cells, forces, DEM sub-steps; and the same number of plain fluid steps on a copy of the
/// lattice (no covered cells). Prints milliseconds per fluid step (means). Run with
/// `cargo test --release --test suite coupling_bench::quick_collapse_breakdown -- --ignored --nocapture`.
#[test]
#[ignore]
fn quick_collapse_breakdown() {
    use lbdem::coupling::Coupling;
    use lbdem::lbm::PartialSolid;
    use lbdem::sim::{Model, State};
    use std::path::Path;
    use std::time::Instant;
    let env = |k: &str, d: &str| std::env::var(k).unwrap_or_else(|_| d.to_string());
    let job_path = env("COUPLING_JOB", "jobs/quick/collapse-dense.toml");
    let parent = env(
        "COUPLING_PARENT",
        "runs/quick-deposition-dense/checkpoints/final.lbdem",
    );
    let warm: u64 = env("COUPLING_WARMUP", "300").parse().unwrap();
    let steps: usize = env("COUPLING_STEPS", "40").parse().unwrap();
    let job = lbdem::job::load_job(Path::new(&job_path)).expect("job");
    let scene = job.to_scene().expect("scene");
    let model = Model::from_scene(&scene).expect("model");
    let ck = lbdem::checkpoint::Checkpoint::open(Path::new(&parent)).expect("parent checkpoint");
    let parent_state = State::from_checkpoint_any(&ck).expect("parent state");
    let mut state = State::fork(parent_state, &scene, &model).expect("fork");
    let t0 = Instant::now();
    state.advance(&model, warm).expect("warm-up");
    let warm_s = t0.elapsed().as_secs_f64();
    let fm = model.fluid.as_ref().unwrap();
    let dm = model.dem.as_ref().unwrap();
    let mut plain = state.fluid.clone().unwrap();
    let mut empty = PartialSolid::new();
    let mut c = Coupling::new();
    let mut psm = PartialSolid::new();
    // Wall and process CPU seconds per phase: [plain, build, PSM step, forces, DEM]. On a shared
    // machine the CPU time (all threads) is the steadier measure of work.
    let mut wall = [0.0f64; 5];
    let mut cpu = [0.0f64; 5];
    let cpu_s = || {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: a valid out pointer.
        unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
        ts.tv_sec as f64 + 1e-9 * ts.tv_nsec as f64
    };
    for _ in 0..steps {
        let (Some(fluid), Some(dem)) = (state.fluid.as_mut(), state.dem.as_mut()) else {
            panic!("coupled state");
        };
        let mut marks = [(Instant::now(), cpu_s()); 6];
        plain.step(&fm.params, &mut empty);
        marks[1] = (Instant::now(), cpu_s());
        let p = &mut dem.particles;
        c.build(
            fm.grid.n,
            fm.grid.periodic,
            &fm.units,
            &fm.coupling,
            &p.pos,
            &p.vel,
            &p.omega,
            &p.radius,
            &mut psm,
        );
        marks[2] = (Instant::now(), cpu_s());
        fluid.step(&fm.params, &mut psm);
        marks[3] = (Instant::now(), cpu_s());
        c.forces(
            &psm,
            &fm.units,
            &p.pos,
            fm.grid.n,
            fm.grid.periodic,
            &mut p.force_ext,
            &mut p.torque_ext,
        );
        marks[4] = (Instant::now(), cpu_s());
        dem.step(&dm.params, dm.substeps).expect("dem");
        marks[5] = (Instant::now(), cpu_s());
        for k in 0..5 {
            wall[k] += (marks[k + 1].0 - marks[k].0).as_secs_f64();
            cpu[k] += marks[k + 1].1 - marks[k].1;
        }
    }
    let t1 = Instant::now();
    state.advance(&model, steps as u64).expect("advance");
    let adv = t1.elapsed().as_secs_f64();
    let ms = |s: f64| 1e3 * s / steps as f64;
    let np = state.dem.as_ref().unwrap().particles.pos.len();
    println!(
        "{job_path}: {} grains, lattice {:?}, {} covered cells, {} entries, {} threads; warm-up {warm} steps in {warm_s:.1} s",
        np,
        fm.grid.n,
        psm.len(),
        psm.entry_particle.len(),
        rayon::current_num_threads()
    );
    for (what, t) in [("wall", wall), ("CPU", cpu)] {
        let [tplain, tb, tp, tf, td] = t;
        println!(
            "{what} ms per fluid step: build {:.2}, fluid step with PSM {:.2} (plain {:.2}, solid collision {:.2}), forces {:.2}, DEM ({} sub-steps) {:.2}; sum {:.2}",
            ms(tb),
            ms(tp),
            ms(tplain),
            ms(tp - tplain),
            ms(tf),
            dm.substeps,
            ms(td),
            ms(tb + tp + tf + td),
        );
    }
    println!("State::advance: {:.2} ms per fluid step (wall)", ms(adv));
    // The state after the timed steps: equal hashes mean bitwise the same evolution.
    println!(
        "state hash after {} steps: {:016x}",
        warm + 2 * steps as u64,
        state.state_hash()
    );
}
