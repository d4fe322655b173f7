//! The solid fraction eps of a lattice cell covered by a sphere.
//!
//! * [`SolidFractionMethod::CellDecomposition`] (Noble & Torczynski 1998): cells wholly inside
//!   (centre distance r <= R - sqrt(3)/2) get eps = 1, wholly outside (r >= R + sqrt(3)/2) are
//!   skipped, and only cells cut by the surface are sub-sampled on an n x n x n grid of points.
//!   The n^3 point count is evaluated exactly but in O(n^2) operations: for each (y, z)
//!   sub-sample line the chord of the sphere is known analytically, and the number of x
//!   sub-samples on it is a difference of two floors. In `Coupling::build` the n^2 lines are
//!   shared by all cells of a row (they have the same y, z offset): each line's inside points
//!   are one interval of the row's fine x sub-samples, added to the cells with a difference
//!   array, O(1) per line and row instead of per line and cell (same counts as the per-cell
//!   function, checked in `tests/suite/coupling_geometry.rs`).
//! * [`SolidFractionMethod::Analytic`]: the linear distance-based estimate of Strack & Cook
//!   (2007) / Jones & Williams (2017), eps = clamp(R_eff + 1/2 - r, 0, 1), with the radius
//!   corrected to R_eff = R - 1/(12 R) so that the estimate is unbiased on average: averaged
//!   over positions, sum_cells clamp(R + 1/2 - r) = 4/3 pi (R^3 + R/4), and
//!   R_eff^3 + R_eff/4 = R^3 + O(R^-3). One square root per cell, no sub-sampling.
//!
//! Tolerances on the covered volume: docs/validation.md, "Solid fraction and weights"; cost
//! and drag of the two: docs/accuracy.md.

use super::build::LatticeParticle;
use super::grid::{ceil_i64, floor_i64};
use super::rows::Piece;
use super::SolidFractionMethod;

/// Half the diagonal of a unit cell, sqrt(3)/2: a cell whose centre is farther than this from
/// the sphere surface lies wholly on one side of it.
const HALF_DIAGONAL: f64 = 0.866_025_403_784_438_6;

/// Solid fraction of the unit cell centred at `d` (cell centre minus sphere centre, lattice
/// units) in a sphere of radius `r_lattice`, by `method` (module docs).
#[inline]
pub fn cell_solid_fraction(d: [f64; 3], r_lattice: f64, method: SolidFractionMethod) -> f64 {
    let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    match method {
        SolidFractionMethod::CellDecomposition { subsamples } => {
            let inner = r_lattice - HALF_DIAGONAL;
            if inner > 0.0 && r2 <= inner * inner {
                return 1.0;
            }
            let outer = r_lattice + HALF_DIAGONAL;
            if r2 >= outer * outer {
                return 0.0;
            }
            subsampled_fraction(d, r_lattice, subsamples.max(1))
        }
        SolidFractionMethod::Analytic => {
            // Strack & Cook (2007) linear estimate with the bias-free radius (module docs).
            let r_eff = r_lattice - 1.0 / (12.0 * r_lattice);
            let inner = r_eff - 0.5;
            if inner > 0.0 && r2 <= inner * inner {
                return 1.0;
            }
            (r_eff + 0.5 - r2.sqrt()).clamp(0.0, 1.0)
        }
    }
}

/// Fraction of the n^3 sub-sample points of the cell centred at `d` that lie in the sphere
/// (|p| <= R). Points sit at d + ((a + 1/2)/n - 1/2) per axis. The x count on each (y, z) line
/// is computed from the chord half-length h: points with -h <= x_a <= h. On each z plane of
/// sub-samples the lines that are wholly inside or wholly outside form intervals in y, found
/// with one square root each; only the lines at their edges (with one line of margin, so
/// round-off cannot misclassify a line) are counted one by one.
fn subsampled_fraction(d: [f64; 3], r: f64, n: u32) -> f64 {
    let nf = n as f64;
    let inv_n = 1.0 / nf;
    let ni = n as i64;
    let r2 = r * r;
    // The first and last x sub-sample of a line, and the squares that decide a whole line.
    let x_first = d[0] - 0.5 + 0.5 * inv_n;
    let x_last = d[0] + 0.5 - 0.5 * inv_n;
    let far2 = x_first.abs().max(x_last.abs()).powi(2);
    let near2 = if x_first <= 0.0 && x_last >= 0.0 {
        0.0
    } else {
        x_first.abs().min(x_last.abs()).powi(2)
    };
    // Sub-sample indices a with |py_a| <= s, py_a = d1 - 1/2 + (a + 1/2)/n, clamped to 0..n.
    let y_range = |s: f64| -> (i64, i64) {
        let lo = ceil_i64((-s - d[1] + 0.5) * nf - 0.5).max(0);
        let hi = floor_i64((s - d[1] + 0.5) * nf - 0.5).min(ni - 1);
        (lo, hi)
    };
    let line = |a: i64, rz: f64| -> i64 {
        let py = d[1] - 0.5 + (a as f64 + 0.5) * inv_n;
        let h2 = rz - py * py;
        if h2 < near2 {
            return 0; // no point of the line inside
        }
        if h2 >= far2 {
            return ni; // every point inside
        }
        let h = h2.sqrt();
        // x_k = d0 - 1/2 + (k + 1/2)/n; -h <= x_k <= h  <=>  lo <= k <= hi.
        let lo = ceil_i64((-h - d[0] + 0.5) * nf - 0.5).max(0);
        let hi = floor_i64((h - d[0] + 0.5) * nf - 0.5).min(ni - 1);
        (hi - lo + 1).max(0)
    };
    let mut count: i64 = 0;
    for b in 0..n {
        let pz = d[2] - 0.5 + (b as f64 + 0.5) * inv_n;
        let rz = r2 - pz * pz;
        if rz < near2 {
            continue;
        }
        // Lines that may hold a point: |py| <= sqrt(rz - near2), widened by one line.
        let (a0, a1) = y_range((rz - near2).sqrt());
        let (a0, a1) = ((a0 - 1).max(0), (a1 + 1).min(ni - 1));
        // Lines wholly inside: |py| <= sqrt(rz - far2), narrowed by one line.
        let (f0, f1) = if rz > far2 {
            let (f0, f1) = y_range((rz - far2).sqrt());
            (f0 + 1, f1 - 1)
        } else {
            (a1 + 1, a1) // empty
        };
        if f0 <= f1 {
            count += ni * (f1 - f0 + 1);
            for a in a0..f0.min(a1 + 1) {
                count += line(a, rz);
            }
            for a in (f1 + 1).max(a0)..=a1 {
                count += line(a, rz);
            }
        } else {
            for a in a0..=a1 {
                count += line(a, rz);
            }
        }
    }
    count as f64 / (nf * nf * nf)
}

/// The solid fractions of the cells of one row-piece (`q.len` values pushed to `eps`), the
/// same values as [`cell_solid_fraction`] (up to round-off at a sub-sample on the surface).
/// `cut`, `part` and `diff` are scratch of the cell decomposition, kept by the caller so that
/// nothing is allocated once the largest piece has been seen.
#[inline(never)]
pub(super) fn piece_fractions(
    q: &Piece,
    lp: &LatticeParticle,
    method: SolidFractionMethod,
    eps: &mut Vec<f64>,
    cut: &mut Vec<u32>,
    part: &mut Vec<i64>,
    diff: &mut Vec<i64>,
) {
    match method {
        SolidFractionMethod::CellDecomposition { subsamples } => {
            let n = subsamples.max(1);
            let first = eps.len();
            classify_piece(q, lp.radius, eps, cut);
            if cut.is_empty() {
                return;
            }
            count_piece_subsamples(q, lp.radius, n, part, diff);
            let nf = n as f64;
            let total = nf * nf * nf;
            for &k in cut.iter() {
                let c = k as usize - first;
                eps[k as usize] = part[c] as f64 / total;
            }
        }
        SolidFractionMethod::Analytic => analytic_piece(q, lp.r_eff, eps),
    }
}

/// `cell_solid_fraction`'s linear estimate along a piece, with the piece's constants hoisted:
/// the same operations in the same order, so bitwise the same values.
fn analytic_piece(q: &Piece, r_eff: f64, eps: &mut Vec<f64>) {
    let inner = r_eff - 0.5;
    // r2 >= 0 (or NaN) never passes a negative bound: "inner > 0 && r2 <= inner^2".
    let inner2 = if inner > 0.0 { inner * inner } else { -1.0 };
    let top = r_eff + 0.5;
    let (dy2, dz2) = (q.dy * q.dy, q.dz * q.dz);
    eps.extend((q.x0..q.x0 + q.len).map(|x| {
        let d0 = x as f64 + 0.5 - q.xc;
        let r2 = d0 * d0 + dy2 + dz2;
        if r2 <= inner2 {
            1.0
        } else {
            (top - r2.sqrt()).clamp(0.0, 1.0)
        }
    }));
}

/// The distance test of the cell decomposition along a piece of a sphere of radius `r`: cells
/// wholly inside get 1 and wholly outside 0, pushed to `eps`; cut cells get a placeholder 0 and
/// their index in `eps` in `cut`.
fn classify_piece(q: &Piece, r: f64, eps: &mut Vec<f64>, cut: &mut Vec<u32>) {
    let inner = r - HALF_DIAGONAL;
    let outer = r + HALF_DIAGONAL;
    let dyz2 = q.dy * q.dy + q.dz * q.dz;
    cut.clear();
    for x in q.x0..q.x0 + q.len {
        let d0 = x as f64 + 0.5 - q.xc;
        let r2 = d0 * d0 + dyz2;
        if inner > 0.0 && r2 <= inner * inner {
            eps.push(1.0);
        } else if r2 >= outer * outer {
            eps.push(0.0);
        } else {
            cut.push(eps.len() as u32);
            eps.push(0.0);
        }
    }
}

/// The n^3 sub-sample counts of every cell of a piece (into `part[..q.len]`), with the work
/// shared along the row. Points sit at d + ((a + 1/2)/n - 1/2) per axis, as in
/// `subsampled_fraction`. Every cell of the piece has the same (y, z) offset, so the n^2
/// sub-sample lines (their chord half-lengths h, one square root each) are the same for all of
/// them. Along the piece the x sub-samples form one fine row, point m = c n + k at
/// c + (k + 1/2)/n (c the cell within the piece); on the line (a, b) the points inside are the
/// fine interval m in [ceil((t - h) n - 1/2), floor((t + h) n - 1/2)], t the centre's x from the
/// piece start. Each line adds its interval to the end cells and, via the difference array
/// `diff`, n to every cell in between: O(1) per line and piece instead of per line and cell.
fn count_piece_subsamples(q: &Piece, r: f64, n: u32, part: &mut Vec<i64>, diff: &mut Vec<i64>) {
    let len = q.len as usize;
    let nf = n as f64;
    let inv_n = 1.0 / nf;
    let ni = n as i64;
    let fine_last = len as i64 * ni - 1;
    let pow2_shift = n.is_power_of_two().then(|| n.trailing_zeros());
    let t = q.xc - q.x0 as f64;
    let r2 = r * r;
    part.clear();
    part.resize(len + 1, 0);
    diff.clear();
    diff.resize(len + 1, 0);
    for b in 0..n {
        let pz = q.dz - 0.5 + (b as f64 + 0.5) * inv_n;
        let rz = r2 - pz * pz;
        if rz < 0.0 {
            continue;
        }
        for a in 0..n {
            let py = q.dy - 0.5 + (a as f64 + 0.5) * inv_n;
            let h2 = rz - py * py;
            if h2 < 0.0 {
                continue;
            }
            let h = h2.sqrt();
            let lo = ceil_i64((t - h) * nf - 0.5).max(0);
            let hi = floor_i64((t + h) * nf - 0.5).min(fine_last);
            if lo > hi {
                continue;
            }
            // The cells of the end points (a shift for the usual power-of-two n: the integer
            // division dominated this loop).
            let (cl, ch) = match pow2_shift {
                Some(sh) => ((lo >> sh) as usize, (hi >> sh) as usize),
                None => ((lo / ni) as usize, (hi / ni) as usize),
            };
            if cl == ch {
                part[cl] += hi - lo + 1;
            } else {
                part[cl] += (cl as i64 + 1) * ni - lo;
                part[ch] += hi - ch as i64 * ni + 1;
                diff[cl + 1] += ni;
                diff[ch] -= ni;
            }
        }
    }
    let mut run = 0i64;
    for c in 0..len {
        run += diff[c];
        part[c] += run;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The n^3 points counted one by one.
    fn brute_force(d: [f64; 3], r: f64, n: u32) -> f64 {
        let inv = 1.0 / n as f64;
        let mut c = 0;
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let p = [i, j, k].map(|m| (m as f64 + 0.5) * inv - 0.5);
                    let q = [d[0] + p[0], d[1] + p[1], d[2] + p[2]];
                    if q[0] * q[0] + q[1] * q[1] + q[2] * q[2] <= r * r {
                        c += 1;
                    }
                }
            }
        }
        c as f64 / (n as f64).powi(3)
    }

    #[test]
    fn subsampling_matches_point_counting() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..20_000 {
            let r = 0.3 + 9.0 * rng.random::<f64>();
            let n = 1 + (rng.random::<u32>() % 12);
            // Centres near the surface (where the cell is cut), in every octant.
            let dir = [0; 3].map(|_| rng.random::<f64>() * 2.0 - 1.0);
            let norm = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2])
                .sqrt()
                .max(1e-9);
            let dist = r + (rng.random::<f64>() * 2.0 - 1.0) * HALF_DIAGONAL;
            let d = dir.map(|x| x / norm * dist);
            assert_eq!(
                subsampled_fraction(d, r, n),
                brute_force(d, r, n),
                "d {d:?} r {r} n {n}"
            );
        }
    }
}
