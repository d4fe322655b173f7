//! `lbdem bench accuracy permeability`: the Darcy permeability of a real deposit (a deposition
//! run's checkpoint) resolved by the immersed boundary at several resolutions, against
//! Kozeny-Carman.
//!
//! Why: the drag on an isolated sphere or a dilute array (`drag`) says little about a dense
//! random packing, whose pore throats are a fraction of a grain diameter and therefore only
//! one or two cells wide at the coarse resolutions of quick runs. The pore-pressure feedback that
//! separates the paper's dense and loose collapses is set by this permeability (a dilating
//! column sucks fluid in through it), so it is the number a user needs to judge a resolution.
//!
//! Set-up: the grains of the checkpoint are held fixed; the lattice covers a box inside the
//! column (away from the free surface and the side walls; default x 2-23 mm, y 1-15 mm, the
//! full periodic depth), with bounce-back walls on its x and y faces and periodic z; a uniform
//! body force G along z drives the fluid. At steady state Darcy's law U = k G / mu gives
//! k = U nu / G in lattice units, with U the superficial velocity sum (1 - eps) u_z / N
//! ([`superficial_velocity`]). The walls of the box add a Brinkman layer of
//! thickness ~sqrt(k) ~ 0.02 d, negligible against a box of 20 d. The reference is the
//! Kozeny-Carman relation k = d^2 (1 - phi)^3 / (180 phi^2) (Carman 1937; about +-20 % for
//! random sphere packings), phi the solid fraction of the box computed from the grains
//! (the coupling's own solid fractions summed). The finest resolution run is the second
//! reference: the error of a coarse lattice is also reported against it.

use crate::bench::accuracy::AccuracyError;
use crate::checkpoint::Checkpoint;
use crate::coupling::{BWeight, Coupling, CouplingParams, SolidFractionMethod};
use crate::lbm::{Collision, Fluid, FluidParams, Grid, PartialSolid, Precision, StabilityLimits};
use crate::testing::packing::unit_lattice;
use nalgebra::Vector3;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `lbdem bench accuracy permeability`.
#[derive(clap::Args, Debug, Clone)]
pub struct PermeabilityArgs {
    /// A deposition run's checkpoint (e.g. runs/quick-deposition-dense/checkpoints/final.lbdem).
    #[arg(long)]
    pub from: PathBuf,
    /// Resolutions in cells per grain diameter.
    #[arg(long, value_delimiter = ',', default_value = "4,5,6,8")]
    pub d: Vec<f64>,
    /// Relaxation times.
    #[arg(long, value_delimiter = ',', default_value = "0.65")]
    pub tau: Vec<f64>,
    /// B weights (eq2.10, eps).
    #[arg(long, value_delimiter = ',', default_value = "eq2.10,eps")]
    pub weights: Vec<String>,
    /// Solid-fraction method (cell or analytic).
    #[arg(long, default_value = "analytic")]
    pub method: String,
    /// Box inside the column: x_min,x_max,y_min,y_max in m (z: the full periodic depth).
    #[arg(long, value_delimiter = ',', default_value = "0.002,0.023,0.001,0.015")]
    pub r#box: Vec<f64>,
    /// Relative change of U over a window of 50 steps that counts as steady.
    #[arg(long, default_value_t = 1e-4)]
    pub tolerance: f64,
}

/// One measured case.
#[derive(Clone, Debug)]
pub struct PermeabilityResult {
    /// Cells per diameter.
    pub d_cells: f64,
    /// Relaxation time.
    pub tau: f64,
    /// B weight.
    pub weight: BWeight,
    /// Solid fraction of the box (from the coupling's solid fractions).
    pub phi: f64,
    /// k / d^2 measured.
    pub k_over_d2: f64,
    /// Kozeny-Carman k / d^2 at phi.
    pub k_kc_over_d2: f64,
    /// Steps to steady state.
    pub steps: u64,
    /// Converged within the step limit.
    pub converged: bool,
    /// Lattice cells.
    pub cells: usize,
    /// Wall time (s).
    pub wall_s: f64,
}

/// Kozeny-Carman k / d^2 at solid fraction phi.
pub fn kozeny_carman(phi: f64) -> f64 {
    (1.0 - phi).powi(3) / (180.0 * phi * phi)
}

fn parse_weight(s: &str) -> Result<BWeight, AccuracyError> {
    match s.trim().to_ascii_lowercase().as_str() {
        "eq2.10" | "nt" => Ok(BWeight::NobleTorczynski),
        "eps" | "b=eps" => Ok(BWeight::Epsilon),
        _ => Err(AccuracyError::Invalid(format!(
            "unknown weight `{s}` (eq2.10, eps)"
        ))),
    }
}

/// Solid fraction of every cell of `n` (x fastest) covered by the spheres (lattice units),
/// summed over spheres and clamped at 1; periodic axes wrap. For superficial velocities:
/// sum (1 - eps) u / N counts the fluid's flux only (the velocity a Guo-forced cell reports
/// inside a fixed grain is F/2, not zero, which would bias a mean over all cells in a dense
/// packing by up to ~20 %).
pub fn solid_fraction_field(
    n: [usize; 3],
    periodic: [bool; 3],
    pos: &[Vector3<f64>],
    radius: &[f64],
    method: SolidFractionMethod,
) -> Vec<f64> {
    let mut eps = vec![0.0; n[0] * n[1] * n[2]];
    for (p, &r) in pos.iter().zip(radius) {
        let lo = [0, 1, 2].map(|a| (p[a] - r - 1.0).floor() as i64);
        let hi = [0, 1, 2].map(|a| (p[a] + r + 1.0).ceil() as i64);
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                for x in lo[0]..=hi[0] {
                    let c = [x, y, z];
                    let mut idx = [0usize; 3];
                    let mut inside = true;
                    for a in 0..3 {
                        let m = n[a] as i64;
                        let v = if periodic[a] {
                            c[a].rem_euclid(m)
                        } else {
                            c[a]
                        };
                        if v < 0 || v >= m {
                            inside = false;
                        }
                        idx[a] = v.max(0) as usize;
                    }
                    if !inside {
                        continue;
                    }
                    let d = [0, 1, 2].map(|a| c[a] as f64 + 0.5 - p[a]);
                    let e = crate::coupling::cell_solid_fraction(d, r, method);
                    if e > 0.0 {
                        let k = (idx[2] * n[1] + idx[1]) * n[0] + idx[0];
                        eps[k] = (eps[k] + e).min(1.0);
                    }
                }
            }
        }
    }
    eps
}

/// Superficial velocity along `axis`: sum over cells of (1 - eps) u / N.
pub fn superficial_velocity(u: &[[f64; 3]], eps: &[f64], axis: usize) -> f64 {
    u.iter()
        .zip(eps)
        .map(|(v, e)| (1.0 - e) * v[axis])
        .sum::<f64>()
        / u.len() as f64
}

/// Grains of a deposit in a box: centres and radii (m), periodic depth (m), largest diameter (m).
type BoxGrains = (Vec<Vector3<f64>>, Vec<f64>, f64, f64);

/// Grains of the checkpoint inside (or overlapping) the box, in metres, and the depth.
fn grains(path: &Path, bx: [f64; 4]) -> Result<BoxGrains, AccuracyError> {
    let bad = |m: String| AccuracyError::Invalid(format!("{}: {m}", path.display()));
    let ck = Checkpoint::open(path)
        .and_then(|c| c.verify().map(|_| c))
        .map_err(|e| bad(e.to_string()))?;
    let state = crate::sim::State::from_checkpoint_any(&ck).map_err(|e| bad(e.to_string()))?;
    let dem = state
        .dem
        .as_ref()
        .ok_or_else(|| bad("the checkpoint holds no particles".into()))?;
    if !dem.domain.periodic[2] {
        return Err(bad(
            "the deposit must be periodic in z (the flow runs along z)".into(),
        ));
    }
    let p = &dem.particles;
    let (mut pos, mut rad) = (Vec::new(), Vec::new());
    let mut dmax: f64 = 0.0;
    for i in 0..p.len() {
        let (x, y, r) = (p.pos[i].x, p.pos[i].y, p.radius[i]);
        dmax = dmax.max(2.0 * r);
        if x + r > bx[0] && x - r < bx[1] && y + r > bx[2] && y - r < bx[3] {
            pos.push(p.pos[i]);
            rad.push(r);
        }
    }
    if pos.is_empty() {
        return Err(bad("no grain in the box".into()));
    }
    Ok((pos, rad, dem.domain.size_m[2], dmax))
}

/// Measure one case.
#[allow(clippy::too_many_arguments)]
fn measure(
    pos_m: &[Vector3<f64>],
    radius_m: &[f64],
    depth_m: f64,
    d_m: f64,
    bx: [f64; 4],
    d_cells: f64,
    tau: f64,
    weight: BWeight,
    method: SolidFractionMethod,
    tolerance: f64,
) -> Result<PermeabilityResult, AccuracyError> {
    let dx = d_m / d_cells;
    let n = [
        ((bx[1] - bx[0]) / dx).round() as usize,
        ((bx[3] - bx[2]) / dx).round() as usize,
        (depth_m / dx).round() as usize,
    ];
    if ((depth_m / dx) - n[2] as f64).abs() > 1e-6 {
        return Err(AccuracyError::Invalid(format!(
            "the periodic depth {depth_m} m is {:.3} cells at d = {d_cells}: choose a resolution that divides it",
            depth_m / dx
        )));
    }
    let grid = Grid {
        n,
        periodic: [false, false, true],
    };
    let cells = grid.cells();
    // Lattice units: x in cells from the box corner.
    let pos: Vec<Vector3<f64>> = pos_m
        .iter()
        .map(|p| Vector3::new((p.x - bx[0]) / dx, (p.y - bx[2]) / dx, p.z / dx))
        .collect();
    let radius: Vec<f64> = radius_m.iter().map(|r| r / dx).collect();
    let zero = vec![Vector3::zeros(); pos.len()];
    let units = unit_lattice(tau);
    let cp = CouplingParams {
        method,
        b_weight: weight,
        tau,
    };
    let mut coupling = Coupling::new();
    let mut psm = PartialSolid::new();
    let eps = solid_fraction_field(grid.n, grid.periodic, &pos, &radius, method);
    let phi = eps.iter().sum::<f64>() / cells as f64;
    coupling.build(
        grid.n,
        grid.periodic,
        &units,
        &cp,
        &pos,
        &zero,
        &zero,
        &radius,
        &mut psm,
    );
    let nu = (tau - 0.5) / 3.0;
    // Body force for a pore-scale Reynolds number of ~1e-3 at the Kozeny-Carman estimate.
    let k_est = kozeny_carman(phi) * d_cells * d_cells;
    let g = 1e-3 * nu * nu / (k_est * d_cells);
    let params = FluidParams {
        body_force: [0.0, 0.0, g],
        collision: Collision::Bgk,
        ..FluidParams::bgk(tau)
    };
    let mut fluid =
        Fluid::new(grid, Precision::F32).map_err(|e| AccuracyError::Invalid(e.to_string()))?;
    let mut rho = vec![0.0; cells];
    let mut u = vec![[0.0; 3]; cells];
    let window = 50u64;
    // Momentum diffuses across a pore (~d/3) in (d/3)^2/nu steps; allow a hundred of those.
    let max_steps = ((400.0 * (d_cells / 3.0).powi(2) / nu) as u64).max(20 * window);
    let start = Instant::now();
    let (mut steps, mut last, mut converged, mut u_mean) = (0u64, f64::NAN, false, 0.0);
    let fixed = vec![Vector3::zeros(); pos.len()];
    let mut f = fixed.clone();
    let mut t = fixed.clone();
    while steps < max_steps {
        for _ in 0..window {
            // Fixed grains: the lists do not change, and the step needs no rebuild.
            fluid.step(&params, &mut psm);
        }
        coupling.forces(&psm, &units, &pos, grid.n, grid.periodic, &mut f, &mut t);
        steps += window;
        fluid.check_stability(&params, &StabilityLimits::default())?;
        fluid.macroscopic(&params, &mut rho, &mut u);
        u_mean = superficial_velocity(&u, &eps, 2);
        if ((u_mean - last) / u_mean).abs() < tolerance {
            converged = true;
            break;
        }
        last = u_mean;
    }
    let k = u_mean * nu / g;
    Ok(PermeabilityResult {
        d_cells,
        tau,
        weight,
        phi,
        k_over_d2: k / (d_cells * d_cells),
        k_kc_over_d2: kozeny_carman(phi),
        steps,
        converged,
        cells,
        wall_s: start.elapsed().as_secs_f64(),
    })
}

/// Run the study; writes permeability.csv and permeability.md under `out`.
pub fn run(a: &PermeabilityArgs, out: &Path) -> Result<(), AccuracyError> {
    if a.r#box.len() != 4 || !(a.r#box[0] < a.r#box[1] && a.r#box[2] < a.r#box[3]) {
        return Err(AccuracyError::Invalid(format!(
            "--box {:?}: x_min,x_max,y_min,y_max with min < max",
            a.r#box
        )));
    }
    let bx = [a.r#box[0], a.r#box[1], a.r#box[2], a.r#box[3]];
    let method = match a.method.trim().to_ascii_lowercase().as_str() {
        "cell" | "cells" => SolidFractionMethod::default(),
        "analytic" => SolidFractionMethod::Analytic,
        m => {
            return Err(AccuracyError::Invalid(format!(
                "--method `{m}` (cell, analytic)"
            )))
        }
    };
    let weights = a
        .weights
        .iter()
        .map(|w| parse_weight(w))
        .collect::<Result<Vec<_>, _>>()?;
    if let Some(t) = a.tau.iter().find(|t| !(**t > 0.5 && **t < 5.0)) {
        return Err(AccuracyError::Invalid(format!(
            "tau {t}: between 0.5 and 5"
        )));
    }
    if let Some(d) = a.d.iter().find(|d| !(**d >= 2.0 && **d <= 32.0)) {
        return Err(AccuracyError::Invalid(format!("d {d}: 2 to 32 cells")));
    }
    let (pos, rad, depth, d_m) = grains(&a.from, bx)?;
    println!(
        "permeability of {} ({} grains in the box), Kozeny-Carman reference; {} threads",
        a.from.display(),
        pos.len(),
        rayon::current_num_threads()
    );
    let mut results = Vec::new();
    for &d in &a.d {
        for &tau in &a.tau {
            for &w in &weights {
                let r = measure(&pos, &rad, depth, d_m, bx, d, tau, w, method, a.tolerance)?;
                println!(
                    "d = {:>4}  tau {:<5} {:<7} phi {:.4}  k/d^2 = {:.3e} (Kozeny-Carman {:.3e}, ratio {:.2})  {} steps{}  {:.1} s",
                    d,
                    tau,
                    crate::bench::accuracy::weight_name(w),
                    r.phi,
                    r.k_over_d2,
                    r.k_kc_over_d2,
                    r.k_over_d2 / r.k_kc_over_d2,
                    r.steps,
                    if r.converged { "" } else { " (NOT converged)" },
                    r.wall_s
                );
                results.push(r);
            }
        }
    }
    write(out, &results)
}

fn write(out: &Path, results: &[PermeabilityResult]) -> Result<(), AccuracyError> {
    let io = |p: &Path, e: std::io::Error| AccuracyError::Io {
        path: p.to_path_buf(),
        source: e,
    };
    std::fs::create_dir_all(out).map_err(|e| io(out, e))?;
    let finest = results
        .iter()
        .map(|r| r.d_cells)
        .fold(f64::NEG_INFINITY, f64::max);
    let mut csv = String::from(
        "d_cells,tau,b_weight,phi,k_over_d2,k_kozeny_carman_over_d2,ratio_to_kc,ratio_to_finest,steps,converged,cells,wall_s\n",
    );
    let mut md = String::from(
        "| d (cells) | tau | B | phi | k/d² | Kozeny-Carman | k / k_KC | k / k(finest d, same tau and B) | steps | wall (s) |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in results {
        let fine = results
            .iter()
            .find(|f| f.d_cells == finest && f.tau == r.tau && f.weight == r.weight)
            .map(|f| r.k_over_d2 / f.k_over_d2)
            .unwrap_or(f64::NAN);
        let w = crate::bench::accuracy::weight_name(r.weight);
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            r.d_cells,
            r.tau,
            w,
            r.phi,
            r.k_over_d2,
            r.k_kc_over_d2,
            r.k_over_d2 / r.k_kc_over_d2,
            fine,
            r.steps,
            r.converged,
            r.cells,
            r.wall_s
        );
        let _ = writeln!(
            md,
            "| {} | {} | {} | {:.4} | {:.3e} | {:.3e} | {:.2} | {:.2} | {}{} | {:.1} |",
            r.d_cells,
            r.tau,
            w,
            r.phi,
            r.k_over_d2,
            r.k_kc_over_d2,
            r.k_over_d2 / r.k_kc_over_d2,
            fine,
            r.steps,
            if r.converged { "" } else { " (not converged)" },
            r.wall_s
        );
    }
    for (name, body) in [("permeability.csv", &csv), ("permeability.md", &md)] {
        let p = out.join(name);
        crate::output::write_atomic(&p, body.as_bytes())?;
    }
    print!("{md}");
    println!("(written to {})", out.display());
    Ok(())
}
