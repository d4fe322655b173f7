//! The two passes of [`Coupling::build`](super::Coupling::build) over one chunk of lattice rows.
//!
//! The first pass ([`RowChunk::measure`]) computes every row's pieces (one per particle chord,
//! in particle order) and their solid fractions, and counts the chunk's covered cells and
//! entries. Prefix sums over the chunks, in chunk order, place each chunk in the CSR. The second
//! pass ([`RowChunk::write`]) writes the chunk straight into the final arrays: a per-cell
//! counter along the row gives each covered cell its entry slots, and the pieces, visited in
//! particle order, fill them. Cells therefore come out strictly increasing (x + nx (y + ny z),
//! rows in increasing y + ny z) with each cell's entries by particle index, the canonical CSR
//! order of `PartialSolid` whatever the thread count or chunking, and every value is a pure
//! function of one cell and one particle.

use super::build::{CsrOut, CsrRange, Geometry, LatticeParticle};
use super::grid::{ceil_i64, floor_i64, interval_distance, min_image};
use super::solid_fraction::piece_fractions;
use super::weight::{weigh_shared_cell, weigh_single_cell};
use super::SolidFractionMethod;

/// The flag of [`RowChunk`]'s `cell_of` for a cell covered by one particle (a chunk holds
/// fewer than 2^31 cells).
const SINGLE: u32 = 1 << 31;

/// One particle's chord in one row: cells `x0..x0+len` (already wrapped into the box), and the
/// x of the particle's centre image that this piece uses.
#[derive(Clone, Copy, Debug)]
pub(super) struct Piece {
    /// First cell (x) of the piece.
    pub(super) x0: u32,
    /// Number of cells.
    pub(super) len: u32,
    /// Index of the particle.
    pub(super) particle: u32,
    /// x of the particle's centre image (lattice).
    pub(super) xc: f64,
    /// Row centre minus particle centre in y and z (lattice, minimum image).
    pub(super) dy: f64,
    pub(super) dz: f64,
    /// Where the piece's `len` solid fractions start in `RowChunk::eps`.
    pub(super) eps_off: u32,
}

/// One chunk of rows of the build: its scratch (kept between steps, so no allocation once the
/// largest configuration has been seen) and where its output goes in the CSR.
#[derive(Clone, Debug, Default)]
pub(super) struct RowChunk {
    /// The pieces of every row of the chunk, row after row, in particle order within a row.
    pieces: Vec<Piece>,
    /// Per row of the chunk: the end of its pieces in `pieces`.
    row_end: Vec<u32>,
    /// Per row of the chunk: the end of its covered cells in `covered`.
    row_cover_end: Vec<u32>,
    /// The chunk's covered cells, row after row, x increasing: (x, entry count).
    covered: Vec<[u32; 2]>,
    /// Solid fraction of every cell of every piece (from `Piece::eps_off`).
    eps: Vec<f64>,
    /// The chunk's covered cells and entries (counted in the first pass) and its place in the
    /// CSR.
    pub(super) range: CsrRange,
    /// Per cell of a row (length nx): entries counted, then the next entry slot; all zero
    /// between rows.
    slot: Vec<u32>,
    /// Per cell of a row (length nx), in the second pass: the covered cell's index in the
    /// chunk, with [`SINGLE`] set where one particle covers it.
    cell_of: Vec<u32>,
    /// The shared covered cells of the row being written (indices in the chunk).
    shared: Vec<u32>,
    /// Piece scratch: the cut cells of one piece (indices into `eps`).
    cut: Vec<u32>,
    /// Piece scratch: sub-sample counts per cell of a piece, and their difference array.
    part: Vec<i64>,
    diff: Vec<i64>,
}

impl RowChunk {
    /// First pass over rows `rows`: the pieces of each row (particle order), their solid
    /// fractions, and the counts of covered cells and entries of the chunk.
    #[inline(never)]
    pub(super) fn measure(
        &mut self,
        rows: std::ops::Range<usize>,
        row_start: &[u32],
        row_particles: &[u32],
        particles: &[LatticeParticle],
        geo: &Geometry,
    ) {
        let nx = geo.n[0];
        self.pieces.clear();
        self.row_end.clear();
        self.row_cover_end.clear();
        self.covered.clear();
        self.eps.clear();
        self.range.ncells = 0;
        self.range.nentries = 0;
        if self.slot.len() != nx {
            self.slot.clear();
            self.slot.resize(nx, 0);
        }
        for row in rows {
            let list = &row_particles[row_start[row] as usize..row_start[row + 1] as usize];
            let p0 = self.pieces.len();
            if !list.is_empty() {
                self.push_pieces(row, list, particles, geo);
            }
            let (mut lo, mut hi) = (u32::MAX, 0u32);
            for qi in p0..self.pieces.len() {
                let off = self.eps.len() as u32;
                // Copy the piece out before writing its offset back: a narrow store followed by
                // the wide loads of the copy cannot be forwarded and stalled this loop.
                let mut q = self.pieces[qi];
                q.eps_off = off;
                self.pieces[qi].eps_off = off;
                lo = lo.min(q.x0);
                hi = hi.max(q.x0 + q.len);
                let lp = &particles[q.particle as usize];
                piece_fractions(
                    &q,
                    lp,
                    geo.params.method,
                    &mut self.eps,
                    &mut self.cut,
                    &mut self.part,
                    &mut self.diff,
                );
                let eps = &self.eps[off as usize..];
                let slot = &mut self.slot[q.x0 as usize..(q.x0 + q.len) as usize];
                for (s, &e) in slot.iter_mut().zip(eps) {
                    let hit = (e > 0.0) as u32;
                    *s += hit;
                    self.range.nentries += hit as usize;
                }
            }
            // The row's covered cells in increasing x, without a branch per cell (whether a
            // cell is covered follows the grains, not a pattern a predictor learns).
            if hi > lo {
                let start = self.covered.len();
                self.covered.resize(start + (hi - lo) as usize, [0, 0]);
                let out = &mut self.covered[start..];
                let mut k = 0usize;
                for (x, s) in (lo..hi).zip(&mut self.slot[lo as usize..hi as usize]) {
                    out[k] = [x, *s];
                    k += (*s > 0) as usize;
                    *s = 0;
                }
                self.covered.truncate(start + k);
            }
            self.row_end.push(self.pieces.len() as u32);
            self.row_cover_end.push(self.covered.len() as u32);
        }
        self.range.ncells = self.covered.len();
    }

    /// Second pass: write the chunk's cells (increasing) and entries (by particle index within
    /// a cell) into `out` at `cell_base` and `entry_base`, rows from `r0` on as measured. Every
    /// value is a function of one cell and one particle only, except the weight of a cell that
    /// several particles cover: B of the cell's total solid fraction, shared in proportion to
    /// the particles' fractions (`weight::share_cell_weight`).
    ///
    /// # Safety
    /// `out` must be valid for the chunk's ranges, which no other writer touches.
    #[inline(never)]
    pub(super) unsafe fn write(
        &mut self,
        r0: usize,
        particles: &[LatticeParticle],
        geo: &Geometry,
        out: CsrOut,
    ) {
        let nx = geo.n[0];
        // The chunk's own parts of the CSR, as slices (no other writer, no aliasing).
        let (cells, start, particle, bw, us, cell_b, cell_v) = unsafe { out.part(&self.range) };
        let (tau, weight) = (geo.params.tau, geo.params.b_weight);
        let entry_base = self.range.entry_base as u32;
        // Next cell and entry of the chunk (local indices).
        let mut c = 0usize;
        let mut e = 0u32;
        let (mut p0, mut k0) = (0usize, 0usize);
        let slot = &mut self.slot;
        let cell_of = &mut self.cell_of;
        if cell_of.len() != nx {
            cell_of.clear();
            cell_of.resize(nx, 0);
        }
        let shared = &mut self.shared;
        for (ri, (&end, &kend)) in self.row_end.iter().zip(&self.row_cover_end).enumerate() {
            let pieces = &self.pieces[p0..end as usize];
            let cover = &self.covered[k0..kend as usize];
            p0 = end as usize;
            k0 = kend as usize;
            if cover.is_empty() {
                continue;
            }
            // The row's covered cells (increasing, counted by the first pass); each cell's
            // counter becomes its next entry slot, and `cell_of` its index in the chunk. A cell
            // of one entry is finished in the entry loop below (its weight and sums need no
            // other entry); shared cells are listed for the loop after it.
            let base = ((r0 + ri) * nx) as u32;
            shared.clear();
            for &[x, n] in cover {
                cells[c] = base + x;
                start[c] = entry_base + e;
                slot[x as usize] = e;
                cell_of[x as usize] = c as u32 | if n == 1 { SINGLE } else { 0 };
                if n != 1 {
                    shared.push(c as u32);
                }
                e += n;
                c += 1;
            }
            // Entries: pieces in particle order, so each cell's entries come out by particle.
            for q in pieces {
                let lp = &particles[q.particle as usize];
                let (v0, w) = (lp.vel, lp.omega);
                let (xc, dy, dz) = (q.xc, q.dy, q.dz);
                let (x0, x1) = (q.x0 as usize, (q.x0 + q.len) as usize);
                let eps = &self.eps[q.eps_off as usize..(q.eps_off + q.len) as usize];
                let s = &mut slot[x0..x1];
                let owner = &cell_of[x0..x1];
                for (i, ((&v, s), &own)) in eps.iter().zip(s.iter_mut()).zip(owner).enumerate() {
                    if v <= 0.0 {
                        continue;
                    }
                    let k = *s as usize;
                    *s += 1;
                    let d = [(q.x0 + i as u32) as f64 + 0.5 - xc, dy, dz];
                    particle[k] = q.particle;
                    let u = [
                        v0[0] + w[1] * d[2] - w[2] * d[1],
                        v0[1] + w[2] * d[0] - w[0] * d[2],
                        v0[2] + w[0] * d[1] - w[1] * d[0],
                    ];
                    us[k] = u;
                    if own & SINGLE != 0 {
                        // Eq. 2.10 on the one particle's fraction, and the cell's sums.
                        let (b, sums) = weigh_single_cell(v, u, tau, weight);
                        bw[k] = b;
                        let ci = (own & !SINGLE) as usize;
                        cell_b[ci] = 0.0 + b;
                        cell_v[ci] = sums;
                    } else {
                        // The solid fraction for now; the shared cell's weight follows below.
                        bw[k] = v;
                    }
                }
            }
            // Each shared cell's weight: eq. 2.10 on the cell's total, shared in proportion
            // (`weight`); then the cell's sums B_n = sum B_e and V = sum B_e u_e that the fluid
            // kernel takes (`PartialSolid::sum_cells`, the same operations in the same order).
            for &ci in shared.iter() {
                let ci = ci as usize;
                let k = (start[ci] - entry_base) as usize;
                let kend = if ci + 1 < c {
                    (start[ci + 1] - entry_base) as usize
                } else {
                    e as usize
                };
                (cell_b[ci], cell_v[ci]) =
                    weigh_shared_cell(&mut bw[k..kend], &us[k..kend], tau, weight);
            }
            for &[x, _] in cover {
                slot[x as usize] = 0;
            }
        }
        debug_assert!(c == self.range.ncells && e as usize == self.range.nentries);
    }

    /// The pieces of one row: every listed particle's chord, split at the box edges on a
    /// periodic x axis, in particle order.
    #[inline(never)]
    fn push_pieces(
        &mut self,
        row: usize,
        list: &[u32],
        particles: &[LatticeParticle],
        geo: &Geometry,
    ) {
        let [nx, ny, nz] = geo.n;
        let j = row % ny;
        let k = row / ny;
        let n = nx as i64;
        let analytic = matches!(geo.params.method, SolidFractionMethod::Analytic);
        for &p in list {
            let lp = &particles[p as usize];
            let dy = min_image(j as f64 + 0.5 - lp.centre[1], ny as f64, geo.periodic[1]);
            let dz = min_image(k as f64 + 0.5 - lp.centre[2], nz as f64, geo.periodic[2]);
            let xc = lp.centre[0];
            // The analytic estimate's own bound: only cells with centre distance below
            // R_eff + 1/2 get eps > 0 (the linear estimate); a relative margin of 1e-9, far
            // above round-off, keeps every cell whose computed eps could be positive, so only
            // cells of eps 0 are dropped. Every such cell's cube meets the sphere (it holds the
            // ball of radius 1/2 about its centre, and R_eff < R), so the sphere's chord below
            // would drop nothing more than cells of eps 0: it is needed only where a periodic
            // row is shorter than the estimate's span and the chord decides the centre image.
            let bound = if analytic {
                let top = lp.r_eff + 0.5;
                let t2 = top * top * (1.0 + 1e-9) + 1e-9 - (dy * dy + dz * dz);
                if t2.is_nan() || t2 <= 0.0 {
                    continue;
                }
                let h = t2.sqrt();
                let (lo, hi) = (floor_i64(xc - 0.5 - h), ceil_i64(xc - 0.5 + h));
                if !(geo.periodic[0] && hi - lo + 1 > n) {
                    self.push_chord(p, lo, hi, n, geo.periodic[0], [xc, dy, dz]);
                    continue;
                }
                Some((lo, hi))
            } else {
                None
            };
            let dyz = interval_distance(dy).powi(2) + interval_distance(dz).powi(2);
            let r2 = lp.radius * lp.radius;
            if dyz >= r2 {
                continue;
            }
            let hw = (r2 - dyz).sqrt();
            let mut lo = floor_i64(xc - hw);
            let mut hi = ceil_i64(xc + hw) - 1;
            if geo.periodic[0] && hi - lo + 1 > n {
                hi = lo + n - 1;
            }
            if let Some((blo, bhi)) = bound {
                lo = lo.max(blo);
                hi = hi.min(bhi);
                if hi < lo {
                    continue;
                }
            }
            self.push_chord(p, lo, hi, n, geo.periodic[0], [xc, dy, dz]);
        }
    }

    /// Push the chord of particle `p` over cells `lo..=hi` of a row of `n` cells: on a periodic
    /// x axis split at the box edges into wrapped pieces, each keeping its centre image; on a
    /// wall-bounded one clipped to the box. `c` is (x of the centre, dy, dz).
    fn push_chord(&mut self, p: u32, lo: i64, hi: i64, n: i64, periodic: bool, c: [f64; 3]) {
        let [xc, dy, dz] = c;
        if periodic {
            let mut a = lo;
            while a <= hi {
                let shift = a.div_euclid(n);
                let end = hi.min((shift + 1) * n - 1);
                self.pieces.push(Piece {
                    x0: (a - shift * n) as u32,
                    len: (end - a + 1) as u32,
                    particle: p,
                    xc: xc - (shift * n) as f64,
                    dy,
                    dz,
                    eps_off: 0,
                });
                a = end + 1;
            }
        } else {
            let (lo, hi) = (lo.max(0), hi.min(n - 1));
            if hi >= lo {
                self.pieces.push(Piece {
                    x0: lo as u32,
                    len: (hi - lo + 1) as u32,
                    particle: p,
                    xc,
                    dy,
                    dz,
                    eps_off: 0,
                });
            }
        }
    }
}
