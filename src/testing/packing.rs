//! Static packings on a lattice, in lattice units (dx = 1 m, dt = 1 s): a column with the
//! paper's proportions and one like the quick collapse's, for the coupling's tests and
//! benchmarks.
//!
//! The paper-like packing imitates the paper's column: grains of diameter d on a simple
//! cubic arrangement at spacing d (touching) fill a column whose footprint keeps the paper's
//! proportions (25 x 20 mm of an 80 x 30 mm tank, 8 mm = 10 d periodic depth); for fewer grains
//! than the paper's ~9,000 the column and the tank shrink together in x and y, so the
//! fraction of the lattice the particles cover, which sets the coupling-to-fluid ratio, stays
//! the paper's.

use crate::units::FluidUnits;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Grains in the paper's column: phi 0.6 of 25 x 20 x 8 mm in grains of 0.8 mm.
pub const PAPER_GRAINS: usize = 8952;

/// A static packing on a lattice, in lattice units.
#[derive(Clone, Debug)]
pub struct Packing {
    /// Lattice size.
    pub grid_n: [usize; 3],
    /// Periodic axes (the paper's tank: z only).
    pub periodic: [bool; 3],
    /// Centres (lattice units).
    pub pos: Vec<Vector3<f64>>,
    /// Velocities (lattice units), small random values so u_s is exercised.
    pub vel: Vec<Vector3<f64>>,
    /// Angular velocities (rad per step).
    pub omega: Vec<Vector3<f64>>,
    /// Radii (lattice units).
    pub radius: Vec<f64>,
}

/// Lattice units as SI with dx = 1 m, dt = 1 s, rho = 1 (what the benches and tests use).
pub fn unit_lattice(tau: f64) -> FluidUnits {
    FluidUnits {
        dx_m: 1.0,
        dt_s: 1.0,
        rho_kg_m3: 1.0,
        nu_m2_s: (tau - 0.5) / 3.0,
        tau,
    }
}

/// A paper-like column of about `grains` grains at `cells_per_diameter` (module docs).
pub fn paper_like_packing(grains: usize, cells_per_diameter: f64, seed: u64) -> Packing {
    column(grains, cells_per_diameter, 1.0, 0.49, seed)
}

/// [`paper_like_packing`] with its grains in contact, as in a settled bed: spacing 0.99 d in x
/// and y (neighbours overlap by 1 % of d) and d in the periodic z, radius d / 2 (the jitter
/// makes about half the z neighbours overlap), so a grain has 4-6 contacts, and cells between
/// neighbours carry two entries.
pub fn touching_column_packing(grains: usize, cells_per_diameter: f64, seed: u64) -> Packing {
    column(grains, cells_per_diameter, 0.99, 0.5, seed)
}

/// The column of both: grain spacing `spacing_xy` d in x and y, radius `radius_d` d.
fn column(
    grains: usize,
    cells_per_diameter: f64,
    spacing_xy: f64,
    radius_d: f64,
    seed: u64,
) -> Packing {
    let d = cells_per_diameter;
    let depth = 10usize; // 8 mm / 0.8 mm
    let per_layer = (grains as f64 / depth as f64).max(1.0);
    // Column width : height = 25 : 20 in grains.
    let ny_g = (per_layer / 1.25).sqrt().round().max(1.0) as usize;
    let nx_g = (per_layer / ny_g as f64).round().max(1.0) as usize;
    // Tank: 80/25 of the column length, 30/20 of its height.
    let nx = ((nx_g as f64 * d) * 80.0 / 25.0).ceil() as usize;
    let ny = ((ny_g as f64 * d) * 30.0 / 20.0).ceil() as usize;
    let nz = (depth as f64 * d).round() as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut s = Packing {
        grid_n: [nx, ny, nz],
        periodic: [false, false, true],
        pos: Vec::new(),
        vel: Vec::new(),
        omega: Vec::new(),
        radius: Vec::new(),
    };
    for k in 0..depth {
        for j in 0..ny_g {
            for i in 0..nx_g {
                // Sub-cell jitter so the grains sample different offsets against the lattice.
                let jitter = Vector3::new(
                    rng.random::<f64>(),
                    rng.random::<f64>(),
                    rng.random::<f64>(),
                ) * 0.02
                    * d;
                s.pos.push(
                    Vector3::new(
                        (i as f64 * spacing_xy + 0.5) * d,
                        (j as f64 * spacing_xy + 0.5) * d,
                        (k as f64 + 0.5) * d,
                    ) + jitter,
                );
                s.vel.push(
                    Vector3::new(rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5, 0.0) * 0.02,
                );
                s.omega
                    .push(Vector3::new(0.0, 0.0, rng.random::<f64>() - 0.5) * 0.01);
                s.radius.push(radius_d * d);
            }
        }
    }
    s
}

/// A packing like the quick collapse job's (jobs/quick/collapse-*.toml) at its start: grains of
/// d = 5 cells (0.8 mm at dx = 0.16 mm) filling the 25 x 20 x 4 mm column (156 x 125 x 25 cells)
/// at the left of the 48 x 28.8 x 4 mm tank (300 x 180 x 25 cells, periodic in z), about 4,450
/// grains at solid fraction about 0.6. The grains sit on a jittered lattice at spacing d in z
/// and 0.93 d in x and y, so neighbours overlap slightly and the cells between them carry two
/// entries, as in a dense random packing where grains touch.
pub fn quick_like_packing(seed: u64) -> Packing {
    let d = 5.0;
    let (nx_g, ny_g, nz_g) = (33usize, 27usize, 5usize);
    let sxy = 156.0 / nx_g as f64;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut s = Packing {
        grid_n: [300, 180, 25],
        periodic: [false, false, true],
        pos: Vec::new(),
        vel: Vec::new(),
        omega: Vec::new(),
        radius: Vec::new(),
    };
    for k in 0..nz_g {
        for j in 0..ny_g {
            for i in 0..nx_g {
                let jitter = Vector3::new(
                    rng.random::<f64>() - 0.5,
                    rng.random::<f64>() - 0.5,
                    rng.random::<f64>() - 0.5,
                ) * 0.1;
                s.pos.push(
                    Vector3::new(
                        (i as f64 + 0.5) * sxy,
                        (j as f64 + 0.5) * sxy,
                        (k as f64 + 0.5) * d,
                    ) + jitter,
                );
                s.vel.push(
                    Vector3::new(rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5, 0.0) * 0.02,
                );
                s.omega
                    .push(Vector3::new(0.0, 0.0, rng.random::<f64>() - 0.5) * 0.01);
                s.radius.push(0.5 * d * 0.98);
            }
        }
    }
    s
}
