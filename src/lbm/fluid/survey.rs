//! The observers' read pass over the lattice: the fluid's total mass and the stability guard in
//! one row-parallel, vectorised sweep (docs/lbm-performance.md, "Observers").
//!
//! Why one pass for both: a series row needs the guard (no non-finite or out-of-limit state
//! reaches series.csv; docs/stability.md, "The guards in a run") and the mass drift, and each
//! reads every stored population, 76 bytes per f32 cell, half of what a step moves. Cell by
//! cell through the row reader the two took 11-26 steps' time per series row of a 128^3
//! lattice; here each row's 19 runs are read as lane groups of [`L`] cells, and the pass takes
//! about three quarters of a step.
//!
//! Nothing depends on the thread count or the SIMD level. For the mass a cell's density
//! deviation drho is formed from its stored, shifted populations g_i as the step kernel forms
//! it (`kernel::drho_tree`, in the working precision); within a row cell x adds its drho to
//! accumulator x mod L in increasing x, the accumulators are added as a fixed tree, the rows in
//! index order, and the total mass is the fluid cell count plus that sum: bitwise what an
//! observing step (`Fluid::step_observed`) reports for the state it starts from, which gives most
//! series rows their mass. The guard's screen and exact test use drho and j summed in f64 in
//! direction order. (Adding the small drho rather than rho = 1 + drho
//! keeps the low bits the mass drift is made of.) The guard decides every cell as the per-cell
//! test [`Fluid::check_cell`] does: the lane pass only screens (a cell it clears passes the
//! exact test whatever the rounding), and a row with a cell it cannot clear, or with a
//! moving-wall term, is tested again cell by cell.

use super::{moments, Fluid, Store};
use crate::lbm::kernel::{drho_tree, Desc, Geom, X_DIRS};
use crate::lbm::lattice::{C, Q};
use crate::lbm::{FluidParams, Instability, StabilityLimits};
use crate::simd::{Lanes, Real, Stored};
use rayon::prelude::*;

/// Cells per lane group: two AVX registers of f64 (four SSE2 ones) per accumulated moment.
const L: usize = 8;

/// Relative margin of the screening speed test |rho u|^2 <= u_max^2 (1 - margin) rho^2. The
/// exact test compares sqrt(sum_a ((j_a + F_a/2) / rho)^2) with u_max; the two sides differ
/// from the screened ones by a few roundings (relative 1e-15), far inside the margin, so a cell
/// the screen clears never fails the exact test.
const SPEED_MARGIN: f64 = 1e-9;

/// The guard of one pass: the geometry with the job's face velocities, the limits and the
/// screening constants.
struct Guard<'a> {
    geom: Geom<'a>,
    params: &'a FluidParams,
    limits: &'a StabilityLimits,
    /// Whether any face moves (a moving-wall term on some link).
    moving: bool,
    screen: Screen,
}

/// The lane screen's constants.
#[derive(Clone, Copy)]
struct Screen {
    min_density: f64,
    max_density: f64,
    /// u_max^2 (1 - SPEED_MARGIN).
    speed2: f64,
    /// F / 2, as `moments` adds it to j.
    half_force: [f64; 3],
}

impl Screen {
    /// Whether a cell with density deviation `drho` and first moment `j` passes the screen
    /// (false for any non-finite input).
    #[inline(always)]
    fn passes(&self, drho: f64, j: [f64; 3]) -> bool {
        let rho = 1.0 + drho;
        let jh = [
            j[0] + self.half_force[0],
            j[1] + self.half_force[1],
            j[2] + self.half_force[2],
        ];
        let q = jh[0] * jh[0] + jh[1] * jh[1] + jh[2] * jh[2];
        (rho >= self.min_density) & (rho <= self.max_density) & (q <= self.speed2 * (rho * rho))
    }
}

/// One row's part of the pass.
struct RowSum {
    /// Sum of drho over the row's fluid cells (module doc).
    drho: f64,
    /// Fluid cells in the row.
    cells: usize,
    /// The row's first cell (in x) that fails the guard: cell index, quantity, value.
    fail: Option<(usize, &'static str, f64)>,
}

/// The fixed tree over the row accumulators.
#[inline(always)]
fn tree(a: &[f64; L]) -> f64 {
    ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]))
}

/// How far ahead (in values) the pass prefetches each of the 19 runs it reads.
///
/// Why: as in the kernel (`kernel::PREFETCH_AHEAD`), 19 streams per thread are more than the
/// hardware prefetchers follow.
const PREFETCH_AHEAD: usize = 128;

/// drho and (with `SCREEN`) the first moment j = sum_i c_i g_i of N cells, from `load(i)` =
/// their stored g_i, in direction order as `moments` forms them (the terms with c_ia = 0,
/// which only add zeros, left out).
///
/// The directions are written out (`dir!`), so that c_i is a constant in each and the
/// accumulators stay in registers (a loop over i kept them on the stack).
#[inline(always)]
fn moments_of<const N: usize, const SCREEN: bool>(
    load: impl Fn(usize) -> [f64; N],
) -> ([f64; N], [[f64; N]; 3]) {
    let mut d = [0.0f64; N];
    let mut j = [[0.0f64; N]; 3];
    macro_rules! dir {
        ($($i:literal),*) => {$({
            let v = load($i);
            for l in 0..N {
                d[l] += v[l];
            }
            if SCREEN {
                for a in 0..3 {
                    if C[$i][a] == 1 {
                        for l in 0..N {
                            j[a][l] += v[l];
                        }
                    } else if C[$i][a] == -1 {
                        for l in 0..N {
                            j[a][l] -= v[l];
                        }
                    }
                }
            }
        })*};
    }
    dir!(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18);
    (d, j)
}

/// The density deviation of one cell for the mass, as the step kernel forms it ([`drho_tree`]
/// in the working precision, `E::R`), from its 19 stored populations widened to f64 (exact, so
/// narrowing back is exact).
#[inline(always)]
fn mass_drho<E: Stored>(g: &[f64; Q]) -> f64 {
    let r = |i: usize| <E::R as Real>::from_f64(g[i]);
    let sp: [E::R; 9] = std::array::from_fn(|p| r(2 * p + 1) + r(2 * p + 2));
    drho_tree(r(0), &sp).to_f64()
}

/// drho of the L cells from x0 of a row whose direction-i run starts at `run[i]`, and (with
/// `SCREEN`) whether any of them fails the screen.
///
/// # Safety
/// `run[i] + x0 + L <= data.len()` for every i (checked once per row by the caller: with 19
/// bounds checks per group LLVM staged all 19 lane groups on the stack before using them).
#[inline(always)]
unsafe fn group<E: Stored, const SCREEN: bool>(
    data: &[E],
    run: &[usize; Q],
    x0: usize,
    screen: &Screen,
) -> ([f64; L], bool) {
    let (d, j) = moments_of::<L, SCREEN>(|i| {
        let at = run[i] + x0;
        #[cfg(target_arch = "x86_64")]
        // SAFETY: a prefetch never faults; the address may lie past the lattice (formed with
        // wrapping arithmetic, never dereferenced).
        unsafe {
            std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                data.as_ptr().wrapping_add(at + PREFETCH_AHEAD) as *const i8,
            )
        };
        debug_assert!(at + L <= data.len());
        // SAFETY: within `data` (the caller's guarantee).
        let s = unsafe { &*(data.as_ptr().add(at) as *const [E; L]) };
        std::array::from_fn(|l| s[l].widen())
    });
    // The mass takes drho as the step kernel forms it (`mass_drho`), lane by lane.
    let real = |i: usize| -> Lanes<E::R, L> {
        // SAFETY: as above.
        let s = unsafe { &*(data.as_ptr().add(run[i] + x0) as *const [E; L]) };
        Lanes(std::array::from_fn(|l| s[l].to_real()))
    };
    let sp: [Lanes<E::R, L>; 9] = std::array::from_fn(|p| real(2 * p + 1) + real(2 * p + 2));
    let kd = drho_tree(real(0), &sp).0.map(|v| v.to_f64());
    let mut bad = false;
    if SCREEN {
        for l in 0..L {
            bad |= !screen.passes(d[l], [j[0][l], j[1][l], j[2][l]]);
        }
    }
    (kd, bad)
}

impl Fluid {
    /// Sum of rho over the fluid cells (lattice units), accumulated in f64 in an order fixed by
    /// the grid alone, so the same for any thread count (module doc). One read pass.
    pub fn total_mass(&self) -> f64 {
        match self.survey(None) {
            Ok(m) => m,
            Err(_) => unreachable!("a pass without the guard reports no failure"),
        }
    }

    /// The stability guard: every population finite, density within the limits, speed below
    /// the limit, in every fluid cell. Reports the first failing cell in index order, so the
    /// answer does not depend on the thread count. Cost: one read pass over the lattice.
    pub fn check_stability(
        &self,
        params: &FluidParams,
        limits: &StabilityLimits,
    ) -> Result<(), Instability> {
        self.check_stability_and_mass(params, limits).map(|_| ())
    }

    /// [`Fluid::check_stability`] and, when it passes, [`Fluid::total_mass`] (bitwise the same
    /// value), from the same single read pass.
    pub fn check_stability_and_mass(
        &self,
        params: &FluidParams,
        limits: &StabilityLimits,
    ) -> Result<f64, Instability> {
        let geom = self.geom(Some(params));
        let moving = geom.face_k.iter().flatten().flatten().any(|&k| k != 0.0);
        let ms = limits.max_speed;
        let guard = Guard {
            geom,
            params,
            limits,
            moving,
            screen: Screen {
                min_density: limits.min_density,
                max_density: limits.max_density,
                speed2: ms * ms * (1.0 - SPEED_MARGIN),
                half_force: params.body_force.map(|f| 0.5 * f),
            },
        };
        self.survey(Some(&guard))
    }

    /// The pass: per-row sums in parallel, then the rows in index order.
    fn survey(&self, guard: Option<&Guard<'_>>) -> Result<f64, Instability> {
        let geom0 = self.geom(None);
        let rows = self.grid.n[1] * self.grid.n[2];
        #[cfg(target_arch = "x86_64")]
        let avx2 = crate::simd::level().avx2();
        let sums: Vec<RowSum> = (0..rows)
            .into_par_iter()
            .with_min_len(4)
            .map(|row| {
                #[cfg(target_arch = "x86_64")]
                if avx2 {
                    // SAFETY: the level check above found AVX2.
                    return unsafe { self.row_sum_avx2(row, &geom0, guard) };
                }
                self.row_sum_base(row, &geom0, guard)
            })
            .collect();
        let (mut drho, mut cells) = (0.0, 0usize);
        for r in &sums {
            drho += r.drho;
            cells += r.cells;
        }
        if let Some((cell, what, value)) = sums.iter().find_map(|r| r.fail) {
            return Err(Instability {
                step: self.steps,
                cell: self.grid.coords(cell),
                what: what.to_string(),
                value,
            });
        }
        Ok(cells as f64 + drho)
    }

    fn row_sum_base(&self, row: usize, geom0: &Geom<'_>, guard: Option<&Guard<'_>>) -> RowSum {
        match &self.store {
            Store::F16(d) => self.row_sum(d, row, geom0, guard),
            Store::F32(d) => self.row_sum(d, row, geom0, guard),
            Store::F64(d) => self.row_sum(d, row, geom0, guard),
        }
    }

    /// [`Fluid::row_sum_base`] compiled for AVX2 (the same operations on every lane).
    ///
    /// # Safety
    /// The processor has AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn row_sum_avx2(
        &self,
        row: usize,
        geom0: &Geom<'_>,
        guard: Option<&Guard<'_>>,
    ) -> RowSum {
        match &self.store {
            Store::F16(d) => self.row_sum(d, row, geom0, guard),
            Store::F32(d) => self.row_sum(d, row, geom0, guard),
            Store::F64(d) => self.row_sum(d, row, geom0, guard),
        }
    }

    /// One row: the end cells from the row descriptors and the x-end links, the cells between
    /// in lane groups (all 19 runs are contiguous there on both parities), rows near obstacles
    /// and short rows cell by cell.
    #[inline(always)]
    fn row_sum<E: Stored>(
        &self,
        data: &[E],
        row: usize,
        geom0: &Geom<'_>,
        guard: Option<&Guard<'_>>,
    ) -> RowSum {
        let nx = self.grid.n[0];
        let slow = !self.slow_rows.is_empty() && self.slow_rows[row];
        if slow || nx < L + 2 {
            return self.row_sum_cells(row, geom0, guard);
        }
        let odd = self.steps % 2 == 1;
        // The job's face velocities change only the constants of the descriptors, never
        // where the runs lie.
        let desc = geom0.row_desc(odd, row);
        let run: [usize; Q] = std::array::from_fn(|i| desc[i].start());
        let edges = odd.then(|| geom0.edge_locs(&desc, row));
        // The screen reads the stored values, which are the populations only where no
        // moving-wall constant is added.
        let plain = guard.is_some_and(|g| !g.moving || !has_wall_term(&g.geom, odd, row));
        let screen = guard.map_or(
            Screen {
                min_density: 0.0,
                max_density: 0.0,
                speed2: 0.0,
                half_force: [0.0; 3],
            },
            |g| g.screen,
        );
        // An end cell: its x-leaving links (odd steps) from the x-end locations, the others
        // from the runs.
        let end = |x: usize, side: usize, acc: &mut [f64; L]| -> bool {
            let mut v: [f64; Q] = std::array::from_fn(|i| data[run[i] + x].widen());
            if let Some(e) = &edges {
                for (m, &i) in X_DIRS[side].iter().enumerate() {
                    v[i] = data[e[side][m].0].widen();
                }
            }
            let (d, j) = if plain {
                moments_of::<1, true>(|i| [v[i]])
            } else {
                moments_of::<1, false>(|i| [v[i]])
            };
            acc[x % L] += mass_drho::<E>(&v);
            plain && !screen.passes(d[0], [j[0][0], j[1][0], j[2][0]])
        };
        let mut acc = [0.0f64; L];
        let mut suspect = end(0, 0, &mut acc);
        // Cells 1..nx - 1: every direction's run is contiguous there.
        let bulk_end = nx - 1;
        assert!(run.iter().all(|&r| r + bulk_end <= data.len()));
        let mut x0 = 1;
        while x0 + L <= bulk_end {
            // SAFETY: run[i] + x0 + L <= run[i] + nx - 1 <= data.len() (the assert above).
            let (d, bad) = unsafe {
                if plain {
                    group::<E, true>(data, &run, x0, &screen)
                } else {
                    group::<E, false>(data, &run, x0, &screen)
                }
            };
            for l in 0..L {
                acc[(x0 + l) % L] += d[l];
            }
            suspect |= bad;
            x0 += L;
        }
        if x0 < bulk_end {
            // One more group, ending at x = nx - 2; its lanes before x0 are summed already.
            let s = bulk_end - L;
            // SAFETY: as above (s + L = nx - 1).
            let (d, bad) = unsafe {
                if plain {
                    group::<E, true>(data, &run, s, &screen)
                } else {
                    group::<E, false>(data, &run, s, &screen)
                }
            };
            for l in x0 - s..L {
                acc[(s + l) % L] += d[l];
            }
            suspect |= bad;
        }
        suspect |= end(nx - 1, 1, &mut acc);
        let fail = guard
            .filter(|_| suspect || !plain)
            .and_then(|g| self.first_failure_in_row(row, g));
        RowSum {
            drho: tree(&acc),
            cells: nx,
            fail,
        }
    }

    /// [`Fluid::row_sum`] cell by cell, through [`Geom::loc`] where the row descriptors do not
    /// apply (obstacles).
    fn row_sum_cells(&self, row: usize, geom0: &Geom<'_>, guard: Option<&Guard<'_>>) -> RowSum {
        let nx = self.grid.n[0];
        let desc = self.row_reader(geom0, row);
        let mut acc = [0.0f64; L];
        let mut cells = 0;
        for x in 0..nx {
            let cell = row * nx + x;
            if self.is_solid(cell) {
                continue;
            }
            let g = self.shifted_in_row(geom0, desc.as_ref(), cell, x);
            acc[x % L] += self.mass_drho_cell(&g);
            cells += 1;
        }
        RowSum {
            drho: tree(&acc),
            cells,
            fail: guard.and_then(|g| self.first_failure_in_row(row, g)),
        }
    }

    /// [`mass_drho`] in this fluid's working precision.
    fn mass_drho_cell(&self, g: &[f64; Q]) -> f64 {
        match &self.store {
            Store::F16(_) => mass_drho::<half::f16>(g),
            Store::F32(_) => mass_drho::<f32>(g),
            Store::F64(_) => mass_drho::<f64>(g),
        }
    }

    /// The first cell of `row` (in x) that fails the guard's exact test.
    fn first_failure_in_row(
        &self,
        row: usize,
        g: &Guard<'_>,
    ) -> Option<(usize, &'static str, f64)> {
        let nx = self.grid.n[0];
        let desc = self.row_reader(&g.geom, row);
        (0..nx).find_map(|x| {
            let cell = row * nx + x;
            (!self.is_solid(cell))
                .then(|| self.check_cell(&g.geom, desc.as_ref(), cell, x, g.params, g.limits))
                .flatten()
        })
    }

    /// The guard's exact test of one fluid cell (x of the row `desc` was made for): the first
    /// of non-finite population, density, speed that fails, with its value.
    fn check_cell(
        &self,
        geom: &Geom<'_>,
        desc: Option<&[Desc; Q]>,
        cell: usize,
        x: usize,
        params: &FluidParams,
        limits: &StabilityLimits,
    ) -> Option<(usize, &'static str, f64)> {
        let g = self.shifted_in_row(geom, desc, cell, x);
        if let Some(v) = g.iter().find(|v| !v.is_finite()) {
            return Some((cell, "non-finite distribution", *v));
        }
        let (rho, u) = moments(&g, params.body_force);
        if !(limits.min_density..=limits.max_density).contains(&rho) {
            return Some((cell, "density", rho));
        }
        let speed = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
        if speed > limits.max_speed {
            return Some((cell, "speed", speed));
        }
        None
    }
}

/// Whether any link of `row` adds a moving-wall constant: a y or z wall the row touches
/// (its descriptors) or an x wall at its ends.
fn has_wall_term(geom: &Geom<'_>, odd: bool, row: usize) -> bool {
    if !odd {
        return false;
    }
    let desc = geom.row_desc(odd, row);
    desc.iter().any(|d| d.k() != 0.0)
        || geom
            .edge_locs(&desc, row)
            .iter()
            .flatten()
            .any(|&(_, k)| k != 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lbm::kernel;
    use crate::lbm::{Grid, PartialSolid, Precision};
    use crate::simd::{self, Level};

    /// Lattices with flow on both parities: periodic, walls moving on two axes with a body
    /// force, obstacles, and rows shorter than, equal to and longer than a lane group plus the
    /// two ends.
    fn cases(precision: Precision) -> Vec<(Fluid, FluidParams)> {
        let setups: [([usize; 3], [bool; 3], bool, bool); 6] = [
            ([40, 6, 5], [true; 3], false, false),
            ([37, 7, 6], [false, true, false], true, false),
            ([30, 8, 6], [true, false, true], false, true),
            ([7, 5, 4], [false, true, true], true, false),
            ([10, 4, 3], [true, true, false], false, false),
            ([17, 5, 5], [false, false, false], true, true),
        ];
        let mut out = Vec::new();
        for (n, periodic, moving, obstacles) in setups {
            let grid = Grid { n, periodic };
            let mut f = Fluid::new(grid, precision).unwrap();
            if obstacles {
                let mut solid = vec![false; grid.cells()];
                for x in n[0] / 3..n[0] / 3 + 3 {
                    solid[grid.index(x, n[1] / 2, n[2] / 2)] = true;
                }
                f.set_obstacles(&solid).unwrap();
            }
            f.set_equilibrium(|[x, y, z]| {
                let a = (x * 7 + y * 3 + z * 11) as f64;
                (
                    1.0 + 0.01 * (a * 0.37).sin(),
                    [0.03 * (a * 0.11).cos(), 0.02 * (y as f64).sin(), -0.01],
                )
            });
            let mut p = FluidParams::bgk(0.7);
            if moving {
                p.face_velocity[0][1] = [0.0, 0.03, 0.01];
                p.face_velocity[2][0] = [0.02, -0.01, 0.0];
                p.body_force = [1e-5, -2e-6, 3e-6];
            }
            let mut psm = PartialSolid::new();
            for steps in [3, 4] {
                let mut g = f.clone();
                for _ in 0..steps {
                    g.step(&p, &mut psm);
                }
                out.push((g, p));
            }
        }
        out
    }

    /// The mass as the per-cell sum through `loc` and the row reader gave it (before the lane
    /// pass): sum over cells of (sum_i g_i + 1), row by row.
    fn mass_cell_by_cell(f: &Fluid) -> f64 {
        let geom = f.geom(None);
        let nx = f.grid.n[0];
        (0..f.grid.n[1] * f.grid.n[2])
            .map(|row| {
                let desc = f.row_reader(&geom, row);
                let mut s = 0.0;
                for x in 0..nx {
                    let cell = row * nx + x;
                    if !f.is_solid(cell) {
                        s += f
                            .shifted_in_row(&geom, desc.as_ref(), cell, x)
                            .iter()
                            .sum::<f64>()
                            + 1.0;
                    }
                }
                s
            })
            .sum()
    }

    /// Every stored value's bits.
    fn bits(f: &Fluid) -> Vec<u64> {
        match &f.store {
            Store::F16(d) => d.iter().map(|v| v.to_bits() as u64).collect(),
            Store::F32(d) => d.iter().map(|v| v.to_bits() as u64).collect(),
            Store::F64(d) => d.iter().map(|v| v.to_bits()).collect(),
        }
    }

    /// Sum over fluid cells of sum_i |g_i|.
    fn abs_sum(f: &Fluid) -> f64 {
        let geom = f.geom(None);
        (0..f.grid.cells())
            .filter(|&c| !f.is_solid(c))
            .map(|c| {
                f.shifted_with(&geom, c)
                    .iter()
                    .map(|v| v.abs())
                    .sum::<f64>()
            })
            .sum()
    }

    /// The guard as the per-cell test gave it, and each fluid cell's (rho, speed).
    fn guard_cell_by_cell(
        f: &Fluid,
        p: &FluidParams,
        limits: &StabilityLimits,
    ) -> (Result<(), Instability>, Vec<(f64, f64)>) {
        let geom = f.geom(Some(p));
        let mut first = None;
        let mut rs = Vec::new();
        for cell in 0..f.grid.cells() {
            if f.is_solid(cell) {
                continue;
            }
            let g = f.shifted_with(&geom, cell);
            let (rho, u) = moments(&g, p.body_force);
            rs.push((rho, (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt()));
            if first.is_some() {
                continue;
            }
            let bad = if let Some(v) = g.iter().find(|v| !v.is_finite()) {
                Some(("non-finite distribution", *v))
            } else if !(limits.min_density..=limits.max_density).contains(&rho) {
                Some(("density", rho))
            } else {
                let (_, s) = rs[rs.len() - 1];
                (s > limits.max_speed).then_some(("speed", s))
            };
            first = bad.map(|(what, value)| Instability {
                step: f.steps,
                cell: f.grid.coords(cell),
                what: what.to_string(),
                value,
            });
        }
        (first.map_or(Ok(()), Err), rs)
    }

    fn same(a: &Result<(), Instability>, b: &Result<(), Instability>) -> bool {
        match (a, b) {
            (Ok(()), Ok(())) => true,
            (Err(x), Err(y)) => {
                x.step == y.step
                    && x.cell == y.cell
                    && x.what == y.what
                    && x.value.to_bits() == y.value.to_bits()
            }
            _ => false,
        }
    }

    /// A limit halfway between two neighbouring values of `v` (sorted, descending when `down`)
    /// that lie further apart (1e-4 relative) than the working precision's rounding, so that the
    /// exact test in f64 and the observing step's test on kernel-precision moments must agree.
    fn separated_limit(mut v: Vec<f64>, down: bool) -> Option<f64> {
        v.sort_by(f64::total_cmp);
        if down {
            v.reverse();
        }
        v.windows(2)
            .skip(v.len() / 50)
            .find(|w| (w[0] - w[1]).abs() > 1e-4 * w[0].abs().max(1e-3))
            .map(|w| 0.5 * (w[0] + w[1]))
    }

    /// An observing step (`Fluid::step_observed`) leaves the lattice of a plain step, gives the
    /// mass of the state it starts from bit for bit as the read pass, and the guard's verdicts
    /// of the per-cell test: the same cell and quantity, the value within the working
    /// precision, for limits that separate the fluid's values, at every SIMD level (the cases
    /// without moving walls).
    #[test]
    fn an_observing_step_reports_what_the_pass_reports() {
        let mut levels = vec![Level::Baseline];
        for l in [Level::Avx2, Level::Avx512] {
            if l <= simd::detected_level() {
                levels.push(l);
            }
        }
        for precision in [Precision::F32, Precision::F64, Precision::F16] {
            // The kernel's moments in the working precision (f32 for 16-bit storage).
            let tol = if precision == Precision::F64 {
                1e-14
            } else {
                1e-6
            };
            // Observing steps take no moving walls (`Fluid::can_observe`).
            for (f, p) in cases(precision)
                .into_iter()
                .filter(|(_, p)| Fluid::can_observe(p))
            {
                let (_, rs) = guard_cell_by_cell(&f, &p, &StabilityLimits::default());
                let mut limit_sets = vec![StabilityLimits::default()];
                let rho: Vec<f64> = rs.iter().map(|r| r.0).collect();
                let speed: Vec<f64> = rs.iter().map(|r| r.1).collect();
                if let Some(m) = separated_limit(rho.clone(), true) {
                    limit_sets.push(StabilityLimits {
                        max_density: m,
                        ..Default::default()
                    });
                }
                if let Some(m) = separated_limit(rho, false) {
                    limit_sets.push(StabilityLimits {
                        min_density: m,
                        ..Default::default()
                    });
                }
                if let Some(m) = separated_limit(speed, true) {
                    limit_sets.push(StabilityLimits {
                        max_speed: m,
                        ..Default::default()
                    });
                }
                assert!(limit_sets.len() >= 3, "{f:?}: too few separated values");
                let hard = StabilityLimits::default();
                for limits in &limit_sets {
                    let (want, _) = guard_cell_by_cell(&f, &p, limits);
                    let mut plain = f.clone();
                    plain.step(&p, &mut PartialSolid::new());
                    for &level in &levels {
                        let _forced = simd::testing::force(level);
                        let mut g = f.clone();
                        let got = g.step_observed(&p, &mut PartialSolid::new(), limits, &hard);
                        assert!(
                            bits(&g) == bits(&plain),
                            "{f:?} {level:?}: the lattice differs"
                        );
                        assert_eq!(
                            got.mass.to_bits(),
                            f.total_mass().to_bits(),
                            "{f:?} {level:?}"
                        );
                        let close =
                            |a: &Option<Instability>, b: &Result<(), Instability>| match (a, b) {
                                (None, Ok(())) => true,
                                (Some(x), Err(y)) => {
                                    x.step == y.step
                                        && x.cell == y.cell
                                        && x.what == y.what
                                        && (x.value - y.value).abs() <= tol * y.value.abs()
                                }
                                _ => false,
                            };
                        assert!(
                            close(&got.soft, &want),
                            "{f:?} {level:?} {limits:?}: {:?} against {want:?}",
                            got.soft
                        );
                        assert!(got.hard.is_none(), "{f:?} {level:?}: {:?}", got.hard);
                    }
                }
                // A non-finite population: both limits fail at its cell.
                let mut bad = f.clone();
                let cells = bad.grid.cells();
                let idx = 5 * kernel::direction_stride(cells) + cells / 2 + 3;
                match &mut bad.store {
                    Store::F16(d) => d[idx] = half::f16::NAN,
                    Store::F32(d) => d[idx] = f32::NAN,
                    Store::F64(d) => d[idx] = f64::NAN,
                }
                let (want, _) = guard_cell_by_cell(&bad, &p, &hard);
                let want = want.expect_err("a NaN population fails");
                for &level in &levels {
                    let _forced = simd::testing::force(level);
                    let mut g = bad.clone();
                    let got = g.step_observed(&p, &mut PartialSolid::new(), &hard, &hard);
                    for r in [&got.soft, &got.hard] {
                        let r = r.as_ref().expect("a NaN population fails");
                        assert_eq!(r.what, "non-finite distribution");
                        assert_eq!(r.cell, want.cell, "{level:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn mass_matches_the_cell_by_cell_sum() {
        for precision in [Precision::F32, Precision::F64, Precision::F16] {
            for (f, p) in cases(precision) {
                let m = f.total_mass();
                let old = mass_cell_by_cell(&f);
                // Each cell's drho is formed in the working precision (the step kernel's
                // tree): six roundings of partial sums bounded by sum_i |g_i|, each within
                // half an ulp (2^-24 in f32, 2^-53 in f64), against the f64 sum here.
                let eps = if precision == Precision::F64 {
                    2f64.powi(-53)
                } else {
                    2f64.powi(-24)
                };
                let bound = 6.0 * eps * abs_sum(&f) + 1e-13 * old;
                assert!((m - old).abs() <= bound, "{f:?}: {m} against {old}");
                let guarded = f
                    .check_stability_and_mass(&p, &StabilityLimits::default())
                    .unwrap();
                assert_eq!(guarded.to_bits(), m.to_bits(), "{f:?}");
            }
        }
    }

    /// The same verdicts, cells and values as the per-cell test: with the default limits, at
    /// each limit set exactly to the fluid's extreme (passes) and one value inside it (fails
    /// at the first cell that reaches it), and with a non-finite population.
    #[test]
    fn guard_matches_the_cell_by_cell_test() {
        for precision in [Precision::F32, Precision::F64, Precision::F16] {
            for (mut f, p) in cases(precision) {
                let def = StabilityLimits::default();
                let (old, rs) = guard_cell_by_cell(&f, &p, &def);
                assert!(old.is_ok());
                assert!(same(&f.check_stability(&p, &def), &old));
                let rho_min = rs.iter().map(|r| r.0).fold(f64::INFINITY, f64::min);
                let rho_max = rs.iter().map(|r| r.0).fold(0.0, f64::max);
                let speed = rs.iter().map(|r| r.1).fold(0.0, f64::max);
                let at = StabilityLimits {
                    min_density: rho_min,
                    max_density: rho_max,
                    max_speed: speed,
                };
                let inside = [
                    StabilityLimits {
                        max_speed: speed.next_down(),
                        ..at
                    },
                    StabilityLimits {
                        max_density: rho_max.next_down(),
                        ..at
                    },
                    StabilityLimits {
                        min_density: rho_min.next_up(),
                        ..at
                    },
                ];
                for (k, limits) in std::iter::once(at).chain(inside).enumerate() {
                    let (old, _) = guard_cell_by_cell(&f, &p, &limits);
                    assert_eq!(old.is_ok(), k == 0);
                    let new = f.check_stability(&p, &limits);
                    assert!(
                        same(&new, &old),
                        "{f:?} {limits:?}: {new:?} against {old:?}"
                    );
                }
                let cells = f.grid.cells();
                let idx = 5 * kernel::direction_stride(cells) + cells / 2 + 3;
                match &mut f.store {
                    Store::F16(d) => d[idx] = half::f16::INFINITY,
                    Store::F32(d) => d[idx] = f32::NAN,
                    Store::F64(d) => d[idx] = f64::INFINITY,
                }
                let (old, _) = guard_cell_by_cell(&f, &p, &def);
                assert!(old.is_err());
                assert!(same(&f.check_stability(&p, &def), &old), "{f:?}");
            }
        }
    }

    /// Bitwise the same mass and verdict at 1, 2 and 3 threads and at every SIMD level.
    #[test]
    fn pass_is_independent_of_threads_and_level() {
        let tight = StabilityLimits {
            max_speed: 0.03,
            ..StabilityLimits::default()
        };
        for precision in [Precision::F32, Precision::F64, Precision::F16] {
            for (f, p) in cases(precision) {
                let run = || {
                    (
                        f.total_mass().to_bits(),
                        f.check_stability(&p, &tight)
                            .map_err(|e| (e.cell, e.value.to_bits())),
                    )
                };
                let base = {
                    let _l = simd::testing::force(Level::Baseline);
                    run()
                };
                for threads in [1, 2, 3] {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()
                        .unwrap();
                    for level in [Level::Baseline, Level::Avx2, Level::Avx512] {
                        if level > simd::detected_level() {
                            continue;
                        }
                        let _l = simd::testing::force(level);
                        assert_eq!(
                            pool.install(run),
                            base,
                            "{f:?}, {threads} threads, {level:?}"
                        );
                    }
                }
            }
        }
    }

    /// The pass against a step and against a plain sum of the lattice (the read floor), on
    /// the periodic 128^3 f32 lattice of `lbdem bench lbm` with 2 threads: medians of 9, each
    /// round a step, the mass, the guard with the mass, and the plain sum in turn
    /// (docs/lbm-performance.md, "Observers"), and an observing step against a plain one (each
    /// the mean of two consecutive steps, one of each parity).
    /// `N=64` for another cube.
    #[test]
    #[ignore]
    fn pass_timing() {
        let n = std::env::var("N")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(128);
        let grid = Grid {
            n: [n, n, n],
            periodic: [true; 3],
        };
        let mut f = Fluid::new(grid, Precision::F32).unwrap();
        let k = 2.0 * std::f64::consts::PI / n as f64;
        f.set_equilibrium(|[x, y, _]| {
            (
                1.0,
                [
                    0.02 * (k * (y as f64 + 0.5)).sin(),
                    0.02 * (k * (x as f64 + 0.5)).cos(),
                    0.0,
                ],
            )
        });
        let p = FluidParams::bgk(0.6);
        let mut psm = PartialSolid::new();
        let limits = StabilityLimits::default();
        // Every stored value in f64, 16 lanes, one contiguous block per task.
        let plain = |f: &Fluid| -> f64 {
            let Store::F32(d) = &f.store else {
                unreachable!()
            };
            let parts: Vec<f64> = d
                .par_chunks(1 << 14)
                .map(|c| {
                    let mut a = [0.0f64; 16];
                    for g in c.chunks_exact(16) {
                        for l in 0..16 {
                            a[l] += g[l] as f64;
                        }
                    }
                    a.iter().sum()
                })
                .collect();
            parts.iter().sum()
        };
        let ms = |t: std::time::Instant| t.elapsed().as_secs_f64() * 1e3;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        pool.install(|| {
            for _ in 0..3 {
                f.step(&p, &mut psm);
            }
            let mut t: [Vec<f64>; 5] = Default::default();
            for _ in 0..9 {
                // Two of each, so that both parities (the odd step stages the x-end links) count.
                let a = std::time::Instant::now();
                f.step(&p, &mut psm);
                f.step(&p, &mut psm);
                t[0].push(0.5 * ms(a));
                let a = std::time::Instant::now();
                std::hint::black_box(f.step_observed(&p, &mut psm, &limits, &limits));
                std::hint::black_box(f.step_observed(&p, &mut psm, &limits, &limits));
                t[4].push(0.5 * ms(a));
                let a = std::time::Instant::now();
                std::hint::black_box(f.total_mass());
                t[1].push(ms(a));
                let a = std::time::Instant::now();
                std::hint::black_box(f.check_stability_and_mass(&p, &limits).unwrap());
                t[2].push(ms(a));
                let a = std::time::Instant::now();
                std::hint::black_box(plain(&f));
                t[3].push(ms(a));
            }
            for v in &mut t {
                v.sort_by(f64::total_cmp);
            }
            println!(
                "{n}^3 f32, 2 threads, median ms: step {:.2}, observing step {:.2}, mass {:.2}, guard and mass {:.2}, plain sum {:.2}",
                t[0][4], t[4][4], t[1][4], t[2][4], t[3][4]
            );
        });
    }
}
