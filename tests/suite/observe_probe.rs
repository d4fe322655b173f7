//! Pore-pressure probes read fluid nodes only (`sim::read_probe`): covered cells are left out
//! of the trilinear interpolation, a fully covered probe reads the nearest fluid node, and a
//! probe with no fluid node within its search reports NaN. Also the default reference probe.

use lbdem::job::spec::default_reference_probe_m;
use lbdem::lbm::{Fluid, Grid, PartialSolid, Precision};
use lbdem::sim::read_probe;

/// A fluid at rest whose density is linear in x, so interpolation is exact: rho = 1 + a x.
const A: f64 = 1e-3;

fn linear_fluid() -> Fluid {
    let grid = Grid {
        n: [12, 10, 8],
        periodic: [false, false, true],
    };
    let mut f = Fluid::new(grid, Precision::F64).unwrap();
    f.set_equilibrium(|[x, _, _]| (1.0 + A * (x as f64 + 0.5), [0.0; 3]));
    f
}

/// A covered-cell set holding `cells` (one entry each; only membership matters to a probe).
fn covering(cells: &mut [u32]) -> PartialSolid {
    cells.sort_unstable();
    let mut psm = PartialSolid::new();
    for (k, &c) in cells.iter().enumerate() {
        psm.cells.push(c);
        psm.entry_start.push(k as u32 + 1);
        psm.entry_particle.push(0);
        psm.entry_b.push(0.5);
        psm.entry_us.push([0.0; 3]);
    }
    psm.sum_cells();
    psm
}

#[test]
fn an_uncovered_probe_interpolates_all_eight_corners() {
    let f = linear_fluid();
    let r = read_probe(&f, &PartialSolid::new(), [4.3, 5.2, 3.9], 3);
    assert!((r.density - (1.0 + A * 4.3)).abs() < 1e-14, "{r:?}");
    assert_eq!(r.covered_share, 0.0);
}

#[test]
fn covered_corners_are_left_out_and_their_weight_is_reported() {
    let f = linear_fluid();
    let g = *f.grid();
    // Probe at x = 4.25 between centres 3.5 and 4.5 (cells 3 and 4): weights 0.25 and 0.75.
    // Covering the four x = 4 corners leaves the x = 3 ones: rho(3.5), share 0.75 covered.
    let pos = [4.25, 5.0, 4.0];
    let mut cells: Vec<u32> = [(4, 4, 3), (4, 5, 3), (4, 4, 4), (4, 5, 4)]
        .iter()
        .map(|&(x, y, z)| g.index(x, y, z) as u32)
        .collect();
    let psm = covering(&mut cells);
    let r = read_probe(&f, &psm, pos, 3);
    assert!((r.density - (1.0 + A * 3.5)).abs() < 1e-14, "{r:?}");
    assert!((r.covered_share - 0.75).abs() < 1e-14);
}

#[test]
fn a_fully_covered_probe_reads_the_nearest_fluid_node_or_none() {
    let f = linear_fluid();
    let g = *f.grid();
    // Cover the 4 x 4 x 4 block of cells 2..6 around the probe at (4.2, 4.0, 4.0) except the
    // cell (6, 4, 4), the nearest uncovered one beyond the block's +x face.
    let pos = [4.2, 4.0, 4.0];
    let mut cells = Vec::new();
    for z in 1..7 {
        for y in 1..7 {
            for x in 1..7 {
                if (x, y, z) != (6, 3, 3) {
                    cells.push(g.index(x, y, z) as u32);
                }
            }
        }
    }
    let psm = covering(&mut cells.clone());
    let r = read_probe(&f, &psm, pos, 3);
    assert_eq!(r.covered_share, 1.0);
    assert!((r.density - (1.0 + A * 6.5)).abs() < 1e-14, "{r:?}");
    // With that cell covered too and a search of one cell, no fluid node is in reach: NaN.
    cells.push(g.index(6, 3, 3) as u32);
    let psm = covering(&mut cells);
    let r = read_probe(&f, &psm, pos, 1);
    assert!(r.density.is_nan() && r.covered_share == 1.0, "{r:?}");
}

#[test]
fn the_default_reference_probe_sits_high_in_the_tank() {
    // The quick tank: 80 x 26.4 x 4 mm, gravity along -y: centre in x and z, 10 % below the lid.
    let p = default_reference_probe_m([0.08, 0.0264, 0.004], [0.0, -9.81, 0.0]);
    assert!((p[0] - 0.04).abs() < 1e-15 && (p[2] - 0.002).abs() < 1e-15);
    assert!((p[1] - 0.9 * 0.0264).abs() < 1e-15, "{p:?}");
    assert_eq!(
        default_reference_probe_m([1.0, 2.0, 3.0], [0.0; 3]),
        [0.5, 1.0, 1.5]
    );
}
