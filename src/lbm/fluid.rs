//! [`Fluid`]: the lattice state (distributions, step parity, obstacles) and everything read
//! from it (macroscopic fields, probes, stability guard, raw data for checkpoints).

// Index loops over directions and axes read like the equations they implement.
#![allow(clippy::needless_range_loop)]

use super::kernel::{self, Desc, Geom};
use super::lattice::{CF, Q, W};
use super::psm::PartialSolid;
use super::{
    Directions, FluidParams, Grid, Instability, LbmError, Precision, RawDistributions, RawOwned,
    StabilityLimits, StepSurvey,
};
use crate::simd::Stored;
use half::f16;
use rayon::prelude::*;

mod survey;

#[derive(Clone)]
enum Store {
    F16(Vec<f16>),
    F32(Vec<f32>),
    F64(Vec<f64>),
}

/// The fluid state: distributions of every direction of every cell (shifted by the weights,
/// direction-major SoA with each direction's array padded to `kernel::direction_stride`,
/// AA layout of the current parity), the number of steps done (its parity
/// says how to read the lattice) and the optional fixed obstacles.
#[derive(Clone)]
pub struct Fluid {
    grid: Grid,
    precision: Precision,
    steps: u64,
    store: Store,
    solid: Option<Vec<bool>>,
    /// Per row (y, z): the row or a neighbouring row holds a solid cell, so it takes the
    /// per-cell path. Empty without obstacles.
    slow_rows: Vec<bool>,
    /// Cells that are not obstacles.
    fluid_cells: usize,
    /// Scratch of [`Fluid::step_observed`]: one observation per row (not state).
    obs_rows: Vec<kernel::RowObs>,
}

impl std::fmt::Debug for Fluid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Fluid")
            .field("grid", &self.grid)
            .field("precision", &self.precision)
            .field("steps", &self.steps)
            .field("obstacles", &self.solid.is_some())
            .finish()
    }
}

fn check_grid(grid: &Grid) -> Result<usize, LbmError> {
    if grid.n.contains(&0) {
        return Err(LbmError::InvalidGrid {
            n: grid.n,
            why: "every axis needs at least one cell",
        });
    }
    let cells = grid.n[0]
        .checked_mul(grid.n[1])
        .and_then(|v| v.checked_mul(grid.n[2]))
        .filter(|&c| c <= u32::MAX as usize && c.checked_mul(Q).is_some())
        .ok_or(LbmError::InvalidGrid {
            n: grid.n,
            why: "more than 2^32 cells",
        })?;
    Ok(cells)
}

impl Fluid {
    /// A fluid at rest with rho = 1 everywhere.
    pub fn new(grid: Grid, precision: Precision) -> Result<Self, LbmError> {
        let cells = check_grid(&grid)?;
        let len = Q * kernel::direction_stride(cells);
        let store = match precision {
            Precision::F16 => Store::F16(vec![f16::ZERO; len]),
            Precision::F32 => Store::F32(vec![0.0; len]),
            Precision::F64 => Store::F64(vec![0.0; len]),
        };
        Ok(Self {
            grid,
            precision,
            steps: 0,
            store,
            solid: None,
            slow_rows: Vec::new(),
            fluid_cells: cells,
            obs_rows: Vec::new(),
        })
    }

    /// Memory the lattice needs (distributions, plus one byte per cell for an obstacle mask),
    /// for `lbdem check`; nothing is allocated.
    pub fn memory_bytes(grid: &Grid, precision: Precision) -> u64 {
        let cells = grid.n.iter().map(|&n| n as u64).product::<u64>();
        Self::memory_bytes_for(cells as usize, precision.bytes())
    }

    /// The distributions' memory for `cells` cells of `value_bytes` bytes per value, with the
    /// kernel's padding between directions.
    pub fn memory_bytes_for(cells: usize, value_bytes: usize) -> u64 {
        let stride = kernel::direction_stride(cells) as u64;
        stride * (Q as u64) * value_bytes as u64
    }

    /// The grid.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// The storage precision.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Steps done since the state was created; its parity selects the AA layout.
    pub fn steps_done(&self) -> u64 {
        self.steps
    }

    /// The obstacle mask, if any.
    pub fn obstacles(&self) -> Option<&[bool]> {
        self.solid.as_deref()
    }

    /// Mark fixed solid cells (one flag per cell, index `x + nx*(y + ny*z)`). Links into solid
    /// cells bounce back (walls at rest halfway between the nodes). Solid cells are reset to rest.
    pub fn set_obstacles(&mut self, solid: &[bool]) -> Result<(), LbmError> {
        let cells = self.grid.cells();
        if solid.len() != cells {
            return Err(LbmError::Length {
                what: "obstacle mask",
                expected: cells,
                got: solid.len(),
            });
        }
        if !solid.iter().any(|&s| s) {
            self.solid = None;
            self.slow_rows.clear();
            self.fluid_cells = cells;
            return Ok(());
        }
        self.solid = Some(solid.to_vec());
        self.slow_rows = slow_rows(&self.grid, solid);
        self.fluid_cells = solid.iter().filter(|&&s| !s).count();
        let odd = self.steps % 2 == 1;
        let geom = Geom::new(self.grid.n, self.grid.periodic, &[[[0.0; 3]; 2]; 3], None);
        for (cell, _) in solid.iter().enumerate().filter(|(_, &s)| s) {
            for i in 0..Q {
                let (idx, _) = geom.loc(odd, cell, i);
                match &mut self.store {
                    Store::F16(d) => d[idx] = f16::ZERO,
                    Store::F32(d) => d[idx] = 0.0,
                    Store::F64(d) => d[idx] = 0.0,
                }
            }
        }
        Ok(())
    }

    fn geom(&self, params: Option<&FluidParams>) -> Geom<'_> {
        let fv = params
            .map(|p| p.face_velocity)
            .unwrap_or([[[0.0; 3]; 2]; 3]);
        Geom::new(self.grid.n, self.grid.periodic, &fv, self.solid.as_deref())
    }

    /// Advance one time step: one fused stream + collide pass (AA pattern), with the
    /// Noble-Torczynski collision in the cells listed in `psm` (whose `cell_moments` are
    /// overwritten with each covered cell's moments, from which each entry's momentum transfer
    /// to the fluid follows: `PartialSolid::entry_momentum`). Deterministic for any
    /// number of rayon threads.
    pub fn step(&mut self, params: &FluidParams, psm: &mut PartialSolid) {
        let odd = self.steps % 2 == 1;
        let fv = params.face_velocity;
        let geom = Geom::new(self.grid.n, self.grid.periodic, &fv, self.solid.as_deref());
        match &mut self.store {
            Store::F16(d) => kernel::step(d, &geom, &self.slow_rows, odd, params, psm, None),
            Store::F32(d) => kernel::step(d, &geom, &self.slow_rows, odd, params, psm, None),
            Store::F64(d) => kernel::step(d, &geom, &self.slow_rows, odd, params, psm, None),
        }
        self.steps += 1;
    }

    /// Whether [`Fluid::step_observed`] can take a step with these parameters: no wall moves (a
    /// moving wall's constants would enter the step's moments but not the stored populations
    /// the mass sums, and no observing kernel takes them).
    pub fn can_observe(params: &FluidParams) -> bool {
        params
            .face_velocity
            .iter()
            .flatten()
            .flatten()
            .all(|&v| v == 0.0)
    }

    /// [`Fluid::step`], observing the state it starts from in the same pass: that state's total
    /// mass (bitwise [`Fluid::total_mass`] of it) and the guard's first failing cell in index
    /// order against `limits` and against `hard` (a band at least as wide), decided
    /// on the moments the collision computes (in the working precision, widened exactly to
    /// f64), where [`Fluid::check_stability`] recomputes them in f64: the verdicts can differ
    /// only for a value within a rounding of the working precision of a limit. The lattice
    /// after the step is bitwise that of [`Fluid::step`].
    ///
    /// # Panics
    /// If a wall moves ([`Fluid::can_observe`]).
    pub fn step_observed(
        &mut self,
        params: &FluidParams,
        psm: &mut PartialSolid,
        limits: &StabilityLimits,
        hard: &StabilityLimits,
    ) -> StepSurvey {
        debug_assert!(
            hard.min_density <= limits.min_density
                && hard.max_density >= limits.max_density
                && hard.max_speed >= limits.max_speed,
            "the screen tests `limits` only, so `hard` must be at least as wide"
        );
        assert!(
            Self::can_observe(params),
            "an observing step takes no moving walls"
        );
        let before = self.steps;
        let odd = before % 2 == 1;
        let fv = params.face_velocity;
        let geom = Geom::new(self.grid.n, self.grid.periodic, &fv, self.solid.as_deref());
        let rows = self.grid.n[1] * self.grid.n[2];
        self.obs_rows.resize(rows, kernel::RowObs::default());
        let lim = kernel::ObsLimits {
            soft: *limits,
            hard: *hard,
        };
        let survey = Some((&mut self.obs_rows[..], lim));
        match &mut self.store {
            Store::F16(d) => kernel::step(d, &geom, &self.slow_rows, odd, params, psm, survey),
            Store::F32(d) => kernel::step(d, &geom, &self.slow_rows, odd, params, psm, survey),
            Store::F64(d) => kernel::step(d, &geom, &self.slow_rows, odd, params, psm, survey),
        }
        self.steps += 1;
        let mut drho = 0.0;
        for r in &self.obs_rows {
            drho += r.drho;
        }
        let fail = |f: Option<(usize, &'static str, f64)>| {
            f.map(|(cell, what, value)| Instability {
                step: before,
                cell: self.grid.coords(cell),
                what: what.to_string(),
                value,
            })
        };
        StepSurvey {
            mass: self.fluid_cells as f64 + drho,
            soft: fail(self.obs_rows.iter().find_map(|r| r.soft)),
            hard: fail(self.obs_rows.iter().find_map(|r| r.hard)),
        }
    }

    /// True for solid (obstacle) cells.
    #[inline]
    pub fn is_solid(&self, cell: usize) -> bool {
        self.solid.as_ref().is_some_and(|s| s[cell])
    }

    /// The kernel's row descriptors of `row` for the read passes, where they give the same
    /// locations as [`Geom::loc`]: always without obstacles (with obstacles a link to a
    /// solid cell bounces, which only `loc` knows, so those lattices take `loc` throughout).
    fn row_reader(&self, geom: &Geom<'_>, row: usize) -> Option<[Desc; Q]> {
        self.solid
            .is_none()
            .then(|| geom.row_desc(self.steps % 2 == 1, row))
    }

    /// [`Fluid::shifted_with`] for cell x of the row `desc` was made for: one add per
    /// population in the row's bulk instead of `loc`'s division and per-axis tests (the
    /// field passes, and the guard's cell-by-cell test; the guard and mass pass itself reads
    /// lane groups, `survey`).
    #[inline]
    fn shifted_in_row(
        &self,
        geom: &Geom<'_>,
        desc: Option<&[Desc; Q]>,
        cell: usize,
        x: usize,
    ) -> [f64; Q] {
        let Some(desc) = desc else {
            return self.shifted_with(geom, cell);
        };
        let odd = self.steps % 2 == 1;
        std::array::from_fn(|i| {
            let (idx, k) = desc[i].at(x).unwrap_or_else(|| geom.loc(odd, cell, i));
            self.stored(idx) + k
        })
    }

    /// The stored (shifted) value at lattice index `idx`, in f64.
    #[inline]
    fn stored(&self, idx: usize) -> f64 {
        match &self.store {
            Store::F16(d) => d[idx].widen(),
            Store::F32(d) => d[idx] as f64,
            Store::F64(d) => d[idx],
        }
    }

    fn shifted_with(&self, geom: &Geom<'_>, cell: usize) -> [f64; Q] {
        let odd = self.steps % 2 == 1;
        std::array::from_fn(|i| {
            let (idx, k) = geom.loc(odd, cell, i);
            self.stored(idx) + k
        })
    }

    /// Pre-collision populations f_i of a cell at the current time (moving-wall terms included;
    /// `params` supplies the face velocities, `None` for walls at rest).
    pub fn distributions(&self, cell: usize, params: Option<&FluidParams>) -> [f64; Q] {
        let g = self.shifted_with(&self.geom(params), cell);
        std::array::from_fn(|i| g[i] + W[i])
    }

    /// Density and physical velocity u = (sum f_i c_i + F/2) / rho of one cell (lattice units).
    pub fn density_velocity(&self, cell: usize, params: &FluidParams) -> (f64, [f64; 3]) {
        let g = self.shifted_with(&self.geom(Some(params)), cell);
        moments(&g, params.body_force)
    }

    /// Density and velocity of every cell (solid cells: rho = 1, u = 0).
    pub fn macroscopic(&self, params: &FluidParams, rho: &mut [f64], u: &mut [[f64; 3]]) {
        let geom = self.geom(Some(params));
        let nx = self.grid.n[0];
        rho.par_chunks_mut(nx)
            .zip(u.par_chunks_mut(nx))
            .enumerate()
            .for_each(|(row, (r, v))| {
                let desc = self.row_reader(&geom, row);
                for x in 0..r.len() {
                    let cell = row * nx + x;
                    if self.is_solid(cell) {
                        r[x] = 1.0;
                        v[x] = [0.0; 3];
                    } else {
                        let g = self.shifted_in_row(&geom, desc.as_ref(), cell, x);
                        let (d, w) = moments(&g, params.body_force);
                        r[x] = d;
                        v[x] = w;
                    }
                }
            });
    }

    /// Total momentum sum_i f_i c_i over the fluid cells (without the F/2 correction).
    pub fn total_momentum(&self) -> [f64; 3] {
        let mut out = [0.0; 3];
        for a in 0..3 {
            let s = self.reduce_rows(|g| (0..Q).map(|i| CF[i][a] * g[i]).sum());
            out[a] = s.iter().sum();
        }
        out
    }

    /// Per-row sums of `f(g)` over fluid cells at rest wall velocity; deterministic order.
    fn reduce_rows(&self, f: impl Fn(&[f64; Q]) -> f64 + Sync) -> Vec<f64> {
        let geom = self.geom(None);
        let nx = self.grid.n[0];
        let rows = self.grid.n[1] * self.grid.n[2];
        (0..rows)
            .into_par_iter()
            .map(|row| {
                let desc = self.row_reader(&geom, row);
                let mut s = 0.0;
                for x in 0..nx {
                    let cell = row * nx + x;
                    if !self.is_solid(cell) {
                        s += f(&self.shifted_in_row(&geom, desc.as_ref(), cell, x));
                    }
                }
                s
            })
            .collect()
    }

    /// Density interpolated trilinearly at `pos_lattice` (cell units, cell centres at i + 1/2).
    /// Periodic axes wrap; on wall axes the position is clamped to the outermost centres.
    /// Solid cells are left out and the remaining weights renormalised.
    pub fn density_trilinear(&self, pos_lattice: [f64; 3]) -> f64 {
        self.density_trilinear_where(pos_lattice, |_| true)
            .map_or(1.0, |(rho, _)| rho)
    }

    /// [`Fluid::density_trilinear`] over the corner cells that are fluid and that `include`
    /// accepts, the weights renormalised: `(rho, share)`, `share` the part of the trilinear
    /// weight those corners carry. `None` when no corner with a positive weight qualifies.
    pub fn density_trilinear_where(
        &self,
        pos_lattice: [f64; 3],
        include: impl Fn(usize) -> bool,
    ) -> Option<(f64, f64)> {
        let geom = self.geom(None);
        let mut idx = [[0usize; 2]; 3];
        let mut frac = [0.0; 3];
        for a in 0..3 {
            let n = self.grid.n[a];
            let mut s = pos_lattice[a] - 0.5;
            if self.grid.periodic[a] {
                s = s.rem_euclid(n as f64);
                let i0 = (s.floor() as usize).min(n - 1);
                idx[a] = [i0, (i0 + 1) % n];
                frac[a] = s - i0 as f64;
            } else {
                s = s.clamp(0.0, (n - 1) as f64);
                let i0 = (s.floor() as usize).min(n.saturating_sub(2));
                idx[a] = [i0, (i0 + 1).min(n - 1)];
                frac[a] = s - i0 as f64;
            }
        }
        let (mut sum, mut wsum) = (0.0, 0.0);
        for corner in 0..8 {
            let b = [corner & 1, (corner >> 1) & 1, (corner >> 2) & 1];
            let mut w = 1.0;
            for a in 0..3 {
                w *= if b[a] == 1 { frac[a] } else { 1.0 - frac[a] };
            }
            let cell = self.grid.index(idx[0][b[0]], idx[1][b[1]], idx[2][b[2]]);
            if w == 0.0 || self.is_solid(cell) || !include(cell) {
                continue;
            }
            let g = self.shifted_with(&geom, cell);
            sum += w * (1.0 + g.iter().sum::<f64>());
            wsum += w;
        }
        (wsum > 0.0).then(|| (sum / wsum, wsum))
    }

    /// Density of one cell (lattice; 1 for a solid cell).
    pub fn density(&self, cell: usize) -> f64 {
        if self.is_solid(cell) {
            return 1.0;
        }
        1.0 + self
            .shifted_with(&self.geom(None), cell)
            .iter()
            .sum::<f64>()
    }

    /// Set every fluid cell to the equilibrium of `state(x, y, z) = (rho, u)` (lattice units).
    pub fn set_equilibrium(&mut self, state: impl Fn([usize; 3]) -> (f64, [f64; 3])) {
        let geom = Geom::new(
            self.grid.n,
            self.grid.periodic,
            &[[[0.0; 3]; 2]; 3],
            self.solid.as_deref(),
        );
        let odd = self.steps % 2 == 1;
        let mut writes = Vec::with_capacity(Q);
        for cell in 0..self.grid.cells() {
            if self.is_solid(cell) {
                continue;
            }
            let (rho, u) = state(self.grid.coords(cell));
            writes.clear();
            for i in 0..Q {
                let (idx, k) = geom.loc(odd, cell, i);
                writes.push((idx, super::lattice::equilibrium(i, rho, u) - W[i] - k));
            }
            match &mut self.store {
                Store::F16(d) => writes.iter().for_each(|&(i, v)| d[i] = f16::narrow(v)),
                Store::F32(d) => writes.iter().for_each(|&(i, v)| d[i] = v as f32),
                Store::F64(d) => writes.iter().for_each(|&(i, v)| d[i] = v),
            }
        }
    }

    /// The raw distributions (f_i - w_i, AA layout of the parity of `steps_done`), for
    /// checkpoints and state hashes: the packed direction arrays, without the padding.
    pub fn raw(&self) -> RawDistributions<'_> {
        let cells = self.grid.cells();
        let stride = kernel::direction_stride(cells);
        match &self.store {
            Store::F16(d) => RawDistributions::F16(Directions::new(d, cells, stride)),
            Store::F32(d) => RawDistributions::F32(Directions::new(d, cells, stride)),
            Store::F64(d) => RawDistributions::F64(Directions::new(d, cells, stride)),
        }
    }

    /// Rebuild a fluid from what [`Fluid::raw`], [`Fluid::steps_done`] and
    /// [`Fluid::obstacles`] gave.
    pub fn from_raw(
        grid: Grid,
        precision: Precision,
        steps_done: u64,
        obstacles: Option<Vec<bool>>,
        data: RawOwned,
    ) -> Result<Self, LbmError> {
        let cells = check_grid(&grid)?;
        let got = data.precision();
        let mut store = match (precision, data) {
            (Precision::F16, RawOwned::F16(d)) => Store::F16(d),
            (Precision::F32, RawOwned::F32(d)) => Store::F32(d),
            (Precision::F64, RawOwned::F64(d)) => Store::F64(d),
            (expected, _) => return Err(LbmError::Precision { expected, got }),
        };
        let len = match &store {
            Store::F16(d) => d.len(),
            Store::F32(d) => d.len(),
            Store::F64(d) => d.len(),
        };
        if len != Q * cells {
            return Err(LbmError::Length {
                what: "raw distributions",
                expected: Q * cells,
                got: len,
            });
        }
        let stride = kernel::direction_stride(cells);
        match &mut store {
            Store::F16(d) => pad_directions(d, cells, stride),
            Store::F32(d) => pad_directions(d, cells, stride),
            Store::F64(d) => pad_directions(d, cells, stride),
        }
        let mut fluid = Self {
            grid,
            precision,
            steps: steps_done,
            store,
            solid: None,
            slow_rows: Vec::new(),
            fluid_cells: cells,
            obs_rows: Vec::new(),
        };
        if let Some(mask) = obstacles {
            if mask.len() != cells {
                return Err(LbmError::Length {
                    what: "obstacle mask",
                    expected: cells,
                    got: mask.len(),
                });
            }
            if mask.iter().any(|&s| s) {
                fluid.slow_rows = slow_rows(&grid, &mask);
                fluid.fluid_cells = mask.iter().filter(|&&s| !s).count();
                fluid.solid = Some(mask);
            }
        }
        Ok(fluid)
    }
}

/// Spread packed direction arrays (`Q x cells`) to the kernel's padded layout in place: the
/// vector grows to `Q x stride` (a reallocation, never a second lattice held beside it), the
/// directions move up from the last one down (each move goes to a higher or the same offset),
/// and the padding is zeroed.
fn pad_directions<T: Copy + Default>(d: &mut Vec<T>, cells: usize, stride: usize) {
    debug_assert_eq!(d.len(), Q * cells);
    d.resize(Q * stride, T::default());
    for i in (1..Q).rev() {
        d.copy_within(i * cells..(i + 1) * cells, i * stride);
    }
    for i in 0..Q {
        d[i * stride + cells..(i + 1) * stride].fill(T::default());
    }
}

/// Density and velocity (with the Guo half-force correction) from shifted populations.
fn moments(g: &[f64; Q], force: [f64; 3]) -> (f64, [f64; 3]) {
    let mut drho = 0.0;
    let mut j = [0.0; 3];
    for i in 0..Q {
        drho += g[i];
        for a in 0..3 {
            j[a] += CF[i][a] * g[i];
        }
    }
    let rho = 1.0 + drho;
    (rho, [0, 1, 2].map(|a| (j[a] + 0.5 * force[a]) / rho))
}

/// Rows (y, z) that hold a solid cell or neighbour a row that does.
fn slow_rows(grid: &Grid, solid: &[bool]) -> Vec<bool> {
    let [nx, ny, nz] = grid.n;
    let has: Vec<bool> = solid.chunks(nx).map(|r| r.iter().any(|&s| s)).collect();
    let mut out = vec![false; ny * nz];
    for z in 0..nz {
        for y in 0..ny {
            if !has[y + ny * z] {
                continue;
            }
            for dz in -1i64..=1 {
                for dy in -1i64..=1 {
                    let (mut yy, mut zz) = (y as i64 + dy, z as i64 + dz);
                    if grid.periodic[1] {
                        yy = yy.rem_euclid(ny as i64);
                    }
                    if grid.periodic[2] {
                        zz = zz.rem_euclid(nz as i64);
                    }
                    if (0..ny as i64).contains(&yy) && (0..nz as i64).contains(&zz) {
                        out[yy as usize + ny * zz as usize] = true;
                    }
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lbm::{FluidParams, Grid, Precision};

    /// The padded stride keeps every direction on its own line set, and packed raw data
    /// round-trips through the padding with zeros left in the pads.
    #[test]
    fn padded_directions_round_trip() {
        for cells in [1usize, 210, 4096, 1 << 21, 144 * 127 * 129] {
            let s = kernel::direction_stride(cells);
            assert!(
                s >= cells && s.is_multiple_of(16) && (s / 16) % 64 == 27,
                "{cells}: {s}"
            );
            assert!(s - cells <= 64 * 16);
        }
        let grid = Grid {
            n: [7, 6, 5],
            periodic: [true, false, true],
        };
        let mut a = Fluid::new(grid, Precision::F32).unwrap();
        a.set_equilibrium(|[x, y, z]| (1.0 + 1e-3 * (x + 2 * y + 3 * z) as f64, [0.01, 0.0, 0.0]));
        let RawDistributions::F32(d) = a.raw() else {
            unreachable!()
        };
        let packed = d.to_vec();
        assert_eq!(packed.len(), Q * 210);
        let b = Fluid::from_raw(grid, Precision::F32, 0, None, RawOwned::F32(packed)).unwrap();
        let (Store::F32(da), Store::F32(db)) = (&a.store, &b.store) else {
            unreachable!()
        };
        assert_eq!(da, db);
        let stride = kernel::direction_stride(210);
        for i in 0..Q {
            assert!(db[i * stride + 210..(i + 1) * stride]
                .iter()
                .all(|&v| v == 0.0));
        }
    }

    /// The read passes' row path gives exactly the populations `loc` gives, on both parities,
    /// with walls on two axes (one moving), a periodic axis and a periodic x.
    #[test]
    fn row_reader_matches_loc() {
        for periodic in [[false, false, true], [true, false, false]] {
            let grid = Grid {
                n: [7, 6, 5],
                periodic,
            };
            let mut fluid = Fluid::new(grid, Precision::F64).unwrap();
            fluid.set_equilibrium(|[x, y, z]| {
                let a = (x * 7 + y * 3 + z) as f64;
                (
                    1.0 + 1e-3 * (a * 0.37).sin(),
                    [0.01 * (a * 0.11).cos(), 0.005, -0.002],
                )
            });
            let mut params = FluidParams::bgk(0.8);
            params.face_velocity[1][1] = [0.02, 0.0, 0.01];
            let mut psm = PartialSolid::new();
            for _ in 0..2 {
                fluid.step(&params, &mut psm);
                let geom = fluid.geom(Some(&params));
                let nx = grid.n[0];
                for row in 0..grid.n[1] * grid.n[2] {
                    let desc = fluid.row_reader(&geom, row);
                    assert!(desc.is_some());
                    for x in 0..nx {
                        let cell = row * nx + x;
                        let a = fluid.shifted_in_row(&geom, desc.as_ref(), cell, x);
                        let b = fluid.shifted_with(&geom, cell);
                        assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits), "cell {cell}");
                    }
                }
            }
        }
    }
}
