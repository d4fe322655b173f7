//! Mass of the fluid around a fixed sphere in a body-force-driven flow.
//!
//! With the paper's non-equilibrium bounce-back (eq. 2.11) the fluid lost mass into the cells
//! wholly covered by the sphere (B = 1) at a constant rate, quadratic in the flow speed
//! (measured before the fix, f64, this set-up: fluid mass -1.44e-6 relative after 4,000 steps
//! at G = 1e-5, -4.97e-6 at G = 2e-5, and still falling linearly). The bounce-back solid
//! collision of `lbm::kernel::psm_pair` keeps it constant after the start-up transient.

use lbdem::coupling::{BWeight, Coupling, CouplingParams, SolidFractionMethod};
use lbdem::lbm::{Collision, Fluid, FluidParams, Grid, PartialSolid, Precision};
use lbdem::testing::packing::unit_lattice;
use nalgebra::Vector3;

/// Fluid mass (sum of rho over the cells not wholly covered, B_tot < 1) at the given steps of a
/// sphere of diameter 8 in a periodic cube of 16 (the drag test's chi = 0.5) driven by a body
/// force `g` along x; also the total mass at the end.
fn fluid_mass(precision: Precision, collision: Collision, g: f64, at: &[usize]) -> (Vec<f64>, f64) {
    let l = 16usize;
    let tau = 0.8;
    let grid = Grid {
        n: [l; 3],
        periodic: [true; 3],
    };
    let mut fluid = Fluid::new(grid, precision).unwrap();
    let params = FluidParams {
        body_force: [g, 0.0, 0.0],
        collision,
        ..FluidParams::bgk(tau)
    };
    let units = unit_lattice(tau);
    let cp = CouplingParams {
        method: SolidFractionMethod::CellDecomposition { subsamples: 8 },
        b_weight: BWeight::NobleTorczynski,
        tau,
    };
    let centre = [Vector3::new(8.0, 8.0, 8.0)];
    let mut c = Coupling::new();
    let mut psm = PartialSolid::new();
    c.build(
        grid.n,
        grid.periodic,
        &units,
        &cp,
        &centre,
        &[Vector3::zeros()],
        &[Vector3::zeros()],
        &[4.0],
        &mut psm,
    );
    let n = grid.cells();
    let mut covered = vec![false; n];
    for k in 0..psm.len() {
        let b: f64 = psm.entries(k).map(|e| psm.entry_b[e]).sum();
        covered[psm.cells[k] as usize] = b >= 1.0;
    }
    assert!(covered.iter().filter(|&&x| x).count() > 100);
    let mut rho = vec![0.0; n];
    let mut u = vec![[0.0; 3]; n];
    let mut out = Vec::new();
    let m0 = fluid.total_mass();
    for s in 0..=*at.last().unwrap() {
        if at.contains(&s) {
            fluid.macroscopic(&params, &mut rho, &mut u);
            out.push((0..n).filter(|&i| !covered[i]).map(|i| rho[i]).sum());
        }
        fluid.step(&params, &mut psm);
    }
    (out, fluid.total_mass() / m0 - 1.0)
}

#[test]
fn fluid_mass_outside_a_fixed_sphere_is_constant() {
    let trt = Collision::Trt { magic: 3.0 / 16.0 };
    for (precision, collision) in [(Precision::F32, Collision::Bgk), (Precision::F32, trt)] {
        let (m, total) = fluid_mass(precision, collision, 2e-5, &[0, 2000, 4000]);
        let drift = m[2] / m[0] - 1.0;
        let late = m[2] / m[1] - 1.0;
        println!("{precision:?} {collision:?}: fluid mass drift {drift:.3e} (last 2000 steps {late:.3e}), total {total:.3e}");
        // Before the fix: -5.0e-6 and -2.8e-6 (BGK); f32 round-off alone is ~1e-9 here.
        assert!(drift.abs() < 1e-6, "{drift}");
        assert!(late.abs() < 1e-7, "{late}");
        assert!(total.abs() < 1e-8, "{total}");
    }
}
