//! Particles binned by the lattice rows (a row is the line of cells of fixed y and z) that
//! their sphere, grown by a skin of [`BIN_SKIN`] cells, reaches.
//!
//! A row's particle list is in increasing particle index because the binning loops over
//! particles in order (a counting sort). The bins are kept between builds and made afresh only
//! when some particle has moved more than the skin in y and z (or the radii, the lattice or the
//! particle count changed). Every listed particle is tested against its current position in
//! each row, so reused bins give exactly the result of fresh ones: the bins are a list of
//! candidates, never of results (`tests/suite/coupling_build.rs`).

use super::build::LatticeParticle;
use super::grid::{ceil_i64, floor_i64, interval_distance};
use super::Coupling;

/// How far (cells, in y and z) a particle may move before the row bins are made afresh; the
/// bins list every particle within this distance of a row.
const BIN_SKIN: f64 = 0.3;

impl Coupling {
    /// Bin `self.particles` afresh unless the bins of the previous build still list every row
    /// each particle reaches: made for the same lattice, periodicity, particle count and radii,
    /// and no particle has moved more than [`BIN_SKIN`] in y, z since. A non-finite centre or
    /// radius always rebins.
    pub(super) fn refresh_bins(&mut self, grid_n: [usize; 3], periodic: [bool; 3]) {
        let grid_key = (grid_n, periodic);
        let stale = self.binned_grid != Some(grid_key)
            || self.binned.len() != self.particles.len()
            || self.binned.iter().zip(&self.particles).any(|(b, lp)| {
                let (dy, dz) = (lp.centre[1] - b[0], lp.centre[2] - b[1]);
                let moved2 = dy * dy + dz * dz;
                moved2.is_nan() || moved2 > BIN_SKIN * BIN_SKIN || lp.radius != b[2]
            });
        if stale {
            self.rebin([grid_n[1], grid_n[2]], [periodic[1], periodic[2]]);
            self.binned_grid = Some(grid_key);
            self.rebins += 1;
        }
    }

    /// Bin the particles by the rows (y + ny z) within BIN_SKIN of their sphere.
    #[inline(never)]
    fn rebin(&mut self, n: [usize; 2], periodic: [bool; 2]) {
        let nrows = n[0] * n[1];
        self.row_start.clear();
        self.row_start.resize(nrows + 1, 0);
        for pass in 0..2 {
            if pass == 1 {
                // Inclusive prefix: row_start[r] becomes the start of row r.
                for r in 0..nrows {
                    self.row_start[r + 1] += self.row_start[r];
                }
                self.row_particles.clear();
                self.row_particles.resize(self.row_start[nrows] as usize, 0);
            }
            for (p, lp) in self.particles.iter().enumerate() {
                for_each_row(lp, BIN_SKIN, n, periodic, |row| {
                    if pass == 0 {
                        self.row_start[row + 1] += 1;
                    } else {
                        let slot = &mut self.row_start[row];
                        self.row_particles[*slot as usize] = p as u32;
                        *slot += 1;
                    }
                });
            }
        }
        // After the fill, row_start[r] points at the end of row r; shift back.
        for r in (1..=nrows).rev() {
            self.row_start[r] = self.row_start[r - 1];
        }
        self.row_start[0] = 0;
        self.binned.clear();
        self.binned.extend(
            self.particles
                .iter()
                .map(|lp| [lp.centre[1], lp.centre[2], lp.radius]),
        );
    }
}

/// Call `f(row)` for every row (y + ny z) whose cell squares the sphere, grown by `skin`
/// (plus a hair for round-off), reaches.
fn for_each_row(
    lp: &LatticeParticle,
    skin: f64,
    n: [usize; 2],
    periodic: [bool; 2],
    mut f: impl FnMut(usize),
) {
    if !lp.radius.is_finite() || lp.radius <= 0.0 || !lp.centre.iter().all(|c| c.is_finite()) {
        return;
    }
    let r = lp.radius * (1.0 + 1e-12) + skin + 1e-12;
    let range = |c: f64, n: usize, per: bool| -> (i64, i64) {
        // Cells [j, j+1] that intersect (c - r, c + r).
        let mut lo = floor_i64(c - r);
        let mut hi = ceil_i64(c + r) - 1;
        if per {
            if hi - lo + 1 > n as i64 {
                hi = lo + n as i64 - 1;
            }
        } else {
            lo = lo.max(0);
            hi = hi.min(n as i64 - 1);
        }
        (lo, hi)
    };
    let (y0, y1) = range(lp.centre[1], n[0], periodic[0]);
    let (z0, z1) = range(lp.centre[2], n[1], periodic[1]);
    let r2 = r * r;
    for z in z0..=z1 {
        let dz = interval_distance(z as f64 + 0.5 - lp.centre[2]);
        let rz = r2 - dz * dz;
        if rz <= 0.0 {
            continue;
        }
        let zw = z.rem_euclid(n[1] as i64) as usize;
        for y in y0..=y1 {
            let dy = interval_distance(y as f64 + 0.5 - lp.centre[1]);
            if dy * dy >= rz {
                continue;
            }
            let yw = y.rem_euclid(n[0] as i64) as usize;
            f(yw + n[0] * zw);
        }
    }
}
