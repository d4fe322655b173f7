//! The covered cells of a step from a kept superset: [`Coupling::build`](super::Coupling::build)
//! for the linear solid-fraction estimate, incrementally.
//!
//! With `SolidFractionMethod::Analytic` a cell holds an entry of particle p exactly where its
//! centre lies closer than R_eff + 1/2 to p's centre (`solid_fraction`). The layout lists, in
//! the canonical CSR order (cells increasing, a cell's entries by particle), every (cell,
//! particle) whose centre distance was below R_eff + 1/2 + s at the particles' positions when
//! it was made, s the skin ([`COVER_SKIN`] cells). While no particle has moved more
//! than s from those positions, every entry of the current step is in the layout (triangle
//! inequality), so a step's build is one sweep over the layout: each entry's solid fraction
//! from the particle's current centre, the entries of eps 0 dropped, and the kept ones written
//! with their B and u_s. Dropping entries keeps the order, so the result is the canonical CSR
//! that the direct build (`build` and `rows`) writes, bit for bit: every value is the same
//! expression of the same cell and particle (`tests/suite/coupling_build.rs` compares the two
//! while grains move). The layout is scratch, not state: a resumed run makes its own and gets
//! the same bits.
//!
//! The layout itself is the direct build's entry set for the particles grown by s (R_eff and
//! R both), made whole at the start and when the radii, the particle count or the lattice
//! changed. When some particles have moved more than s from where the layout placed them,
//! only they (and those that have moved more than half of s) get their entries made afresh
//! at their current centres, merged in cell order into the others' (a patch): in a collapse
//! a few fast grains leave their skin every few steps while thousands barely move, and a
//! patch costs a merge of the layout's arrays where the whole layout cost a direct build.
//! Where a periodic axis is too short for the minimum image of a grown particle to be
//! unambiguous, or with the cell decomposition, the direct build runs instead. Costs:
//! docs/coupling-performance.md.

use rayon::prelude::*;

use super::build::{place, CsrOut, CsrRange, LatticeParticle};
use super::grid::min_image;
use super::weight::{weigh_shared_cell, weigh_single_cell};
use super::{BWeight, Coupling, CouplingParams, SolidFractionMethod};
use crate::lbm::PartialSolid;
use crate::simd::{self, F64Lanes, Real, COMPRESS_LANES, PREFIX_LANES};

/// The skin of the layout (cells): how far a particle may move before the layout is made
/// afresh. A wider skin lasts more steps and costs more entries per sweep, about
/// ((R_eff + 1/2 + s) / (R_eff + 1/2))^3 of the covered entries; 0.1, 0.25 and 0.5 measured
/// on the quick collapse (docs/coupling-performance.md, "A kept layout of covered cells").
pub(super) const COVER_SKIN: f64 = 0.25;

/// How far the layout grows each particle: the skin plus a margin far above round-off, so
/// that the triangle inequality holds as computed (the whole layout and patches alike).
const GROWN_SKIN: f64 = COVER_SKIN * (1.0 + 1e-9) + 1e-9;

/// Where the layout placed a particle: its centre (lattice) and radius (cells), as `at` keeps
/// them.
fn placed(lp: &LatticeParticle) -> [f64; 4] {
    [lp.centre[0], lp.centre[1], lp.centre[2], lp.radius]
}

/// A patch of the layout refreshes, with the particles that left their skin, every particle
/// that has moved more than this share of it, so that the next patch comes later.
const PATCH_REACH: f64 = 0.5;

/// Above this share of the particles to refresh, the layout is made whole instead of patched.
const PATCH_SHARE: f64 = 0.25;

/// The layout's sweep runs in about this many chunks of cells (load balance for rayon; the
/// result does not depend on it).
const SWEEP_CHUNKS: usize = 256;

/// A particle as the sweep reads it, in one cache line: centre (lattice), R_eff + 1/2,
/// (R_eff - 1/2)^2 where R_eff > 1/2 (else -1; the linear estimate's constants as
/// `solid_fraction` forms them) and velocity (lattice). The entries of a cell gather their
/// particles in no spatial order, so one line per particle instead of two or three.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(64))]
struct SweepParticle {
    centre: [f64; 3],
    top: f64,
    inner2: f64,
    vel: [f64; 3],
}

/// Angular velocity (radians per fluid step), half a cache line.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(32))]
struct Spin([f64; 3]);

/// One chunk of the layout's cells: its scratch and where its output goes in the CSR.
#[derive(Clone, Debug, Default)]
struct SweepChunk {
    /// Layout cells `c0..c1`.
    c0: usize,
    c1: usize,
    /// The solid fraction of every layout entry of the chunk, from its first. The four
    /// arrays are scratch grown to the largest chunk seen; only their fronts are this step's.
    eps: Vec<f64>,
    /// Per layout entry of the chunk, how many of the chunk's entries before it have eps > 0,
    /// then the chunk's total.
    before: Vec<u32>,
    /// The chunk's entries of eps > 0 (layout entries), in entry order: the first
    /// `range.nentries`.
    kept: Vec<u32>,
    /// The chunk's covered cells, in cell order: (layout cell, its entries in `kept`); the
    /// first `range.ncells`.
    covered: Vec<(u32, u32)>,
    /// The chunk's covered cells and entries, and its place in the CSR.
    range: CsrRange,
}

/// The kept superset of covered cells (module docs).
#[derive(Clone, Debug, Default)]
pub(super) struct CoverLayout {
    /// Lattice size and periodicity the layout was made for; `None`: no layout.
    key: Option<([usize; 3], [bool; 3])>,
    /// Centre (lattice) and radius (cells) of every particle when the layout was made.
    at: Vec<[f64; 4]>,
    /// The centre (lattice) of every cell of the layout (`grown.cells`), then one unused.
    centre: Vec<[f64; 3]>,
    /// The layout cell (index into `grown.cells`) of every layout entry.
    entry_cell: Vec<u32>,
    /// Per entry of the layout where x is periodic (else empty): the shift of its particle's
    /// x image (lattice), as the direct build's row pieces take it.
    shift_x: Vec<f64>,
    /// Per particle, what the sweep reads, one cache line each (`SweepParticle`), and the
    /// angular velocities apart (only kept entries read them).
    shape: Vec<SweepParticle>,
    spin: Vec<Spin>,
    /// The layout as the direct build wrote it for the grown particles, then as patches
    /// merged particles' fresh entries into it: its cells, entry starts and entry particles
    /// are the layout's (its other arrays are the direct build's and not used).
    grown: PartialSolid,
    /// The grown particles the layout was made from.
    grown_particles: Vec<LatticeParticle>,
    chunks: Vec<SweepChunk>,
    /// The scratch of a patch (`Coupling::patch_layout`).
    patch: PatchScratch,
    /// How many times the layout was made whole, and patched (diagnostics).
    made: u64,
    patched: u64,
}

/// What a patch of the layout works in, grown and kept between patches: the particles it
/// refreshes (and a mark per particle), their new entries, and the merged layout's arrays,
/// swapped with the layout's own at the end.
#[derive(Clone, Debug, Default)]
struct PatchScratch {
    refresh: Vec<u32>,
    mark: Vec<bool>,
    /// (layout cell's lattice index, particle, x shift) of every refreshed particle's entry,
    /// particle by particle.
    new: Vec<(u32, u32, f64)>,
    /// `new` sorted by cell (stably), and the radix sort's counts.
    sorted: Vec<(u32, u32, f64)>,
    count: Vec<u32>,
    cells: Vec<u32>,
    start: Vec<u32>,
    particle: Vec<u32>,
    entry_cell: Vec<u32>,
    shift_x: Vec<f64>,
    centre: Vec<[f64; 3]>,
}

/// What a step's build does with the kept layout.
enum Refresh {
    /// Every particle is within the skin of where the layout placed it: the layout serves.
    None,
    /// Some particles left their skin: their entries are made afresh and merged in
    /// (`Coupling::patch_layout`); the list is in the patch scratch.
    Some,
    /// The layout is made afresh from the direct build.
    Whole,
}

impl Coupling {
    /// Whether the kept layout can serve `params` on this lattice: the linear estimate, and
    /// every periodic axis long enough that a grown particle's minimum image is
    /// unambiguous (its span plus two cells below half the axis).
    pub(super) fn layout_applies(
        &self,
        grid_n: [usize; 3],
        periodic: [bool; 3],
        params: &CouplingParams,
    ) -> bool {
        if !matches!(params.method, SolidFractionMethod::Analytic) {
            return false;
        }
        let reach = self
            .particles
            .iter()
            .fold(0.0f64, |m, lp| m.max(lp.radius.max(lp.r_eff + 0.5)))
            + COVER_SKIN
            + 2.0;
        (0..3).all(|a| !periodic[a] || (grid_n[a] as f64) > 2.0 * reach)
    }

    /// The step's covered cells from the layout (made afresh first where it is stale), into
    /// `psm`. `self.particles` holds the particles of this step.
    pub(super) fn build_from_layout(
        &mut self,
        grid_n: [usize; 3],
        periodic: [bool; 3],
        params: &CouplingParams,
        psm: &mut PartialSolid,
    ) {
        match self.layout_refresh(grid_n, periodic) {
            Refresh::None => {}
            Refresh::Some => self.patch_layout(grid_n, periodic),
            Refresh::Whole => self.make_layout(grid_n, periodic, params),
        }
        self.layout.load_shapes(&self.particles);
        self.layout.sweep(grid_n, periodic, params, psm);
    }

    /// What the layout needs this step: nothing while every particle is within the skin of
    /// where the layout placed it; a patch where some particles have left it (they, and every
    /// particle that has moved more than [`PATCH_REACH`] of the skin, are refreshed, listed in
    /// the patch scratch); made whole where more than [`PATCH_SHARE`] of the particles would
    /// be refreshed, a radius, the particle count or the lattice changed, or a centre is not
    /// finite.
    fn layout_refresh(&mut self, grid_n: [usize; 3], periodic: [bool; 3]) -> Refresh {
        let l = &mut self.layout;
        if l.key != Some((grid_n, periodic)) || l.at.len() != self.particles.len() {
            return Refresh::Whole;
        }
        let (skin2, near2) = (COVER_SKIN * COVER_SKIN, (PATCH_REACH * COVER_SKIN).powi(2));
        let mut stale = false;
        let refresh = &mut l.patch.refresh;
        refresh.clear();
        for (p, (a, lp)) in l.at.iter().zip(&self.particles).enumerate() {
            let d = [
                lp.centre[0] - a[0],
                lp.centre[1] - a[1],
                lp.centre[2] - a[2],
            ];
            let moved2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            if moved2.is_nan() || lp.radius != a[3] {
                return Refresh::Whole;
            }
            stale |= moved2 > skin2;
            if moved2 > near2 {
                refresh.push(p as u32);
            }
        }
        if !stale {
            Refresh::None
        } else if refresh.len() as f64 > PATCH_SHARE * self.particles.len() as f64 {
            Refresh::Whole
        } else {
            Refresh::Some
        }
    }

    /// Make the layout: the direct build's entries for the particles grown by the skin (plus a
    /// margin far above round-off, so that the triangle inequality holds as computed).
    fn make_layout(&mut self, grid_n: [usize; 3], periodic: [bool; 3], params: &CouplingParams) {
        let grow = GROWN_SKIN;
        let mut grown = std::mem::take(&mut self.layout.grown_particles);
        grown.clear();
        grown.extend(self.particles.iter().map(|lp| LatticeParticle {
            radius: lp.radius + grow,
            r_eff: lp.r_eff + grow,
            ..*lp
        }));
        let mut out = std::mem::take(&mut self.layout.grown);
        std::mem::swap(&mut self.particles, &mut grown);
        self.build_direct(grid_n, periodic, params, &mut out);
        std::mem::swap(&mut self.particles, &mut grown);
        self.layout.grown = out;
        self.layout.grown_particles = grown;

        let l = &mut self.layout;
        let [nx, ny, _] = grid_n;
        l.centre.clear();
        l.centre.par_extend(l.grown.cells.par_iter().map(|&c| {
            let c = c as usize;
            let (x, j, k) = (c % nx, (c / nx) % ny, c / (nx * ny));
            [x as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5]
        }));
        // The x image each entry's row piece takes in the direct build: the image of the
        // cell nearest the particle (`rows::RowChunk::push_chord` splits a chord at the box
        // edges, each piece keeping the shift of its centre image). The layout only applies
        // where that image is unambiguous (`layout_applies`), and a particle that crosses the
        // periodic edge has moved by the box length, so the layout is made afresh. On a
        // wall-bounded x the shift is 0 and not stored (`View::offset`).
        l.entry_cell.clear();
        for c in 0..l.grown.cells.len() {
            let n = l.grown.entries(c).len();
            l.entry_cell.extend(std::iter::repeat_n(c as u32, n));
        }
        l.shift_x.clear();
        let particles = &self.particles;
        if periodic[0] {
            for (c, &cx) in l.centre.iter().enumerate() {
                for e in l.grown.entries(c) {
                    let xc = particles[l.grown.entry_particle[e] as usize].centre[0];
                    let n = nx as f64;
                    l.shift_x
                        .push((((xc - cx[0]) / n).round() as i64 * nx as i64) as f64);
                }
            }
        }
        // One cell more than the layout's, so that a cell's centre can be read as four values
        // (`F64Lanes::load_rows`).
        l.centre.push([0.0; 3]);
        l.at.clear();
        l.at.extend(particles.iter().map(placed));
        l.key = Some((grid_n, periodic));
        l.made += 1;
    }

    /// Patch the layout: the entries of the particles in the patch scratch's list made afresh
    /// at their current centres (every cell whose centre lies closer than R_eff + 1/2 + the
    /// skin, with the margin of `make_layout`) and merged, cell by cell and within a cell by
    /// particle, with the other particles' entries, which stay as they were. Each particle's
    /// entries then hold every cell within R_eff + 1/2 + skin of its `at`, so the layout is a
    /// superset of the covered entries while no particle moves more than the skin from its
    /// `at` (module docs); where it holds more cells than the direct build of the grown
    /// particles would, they are entries of eps 0 at every step the layout serves, and the
    /// sweep drops them. The sweep's output does not depend on how the layout was made.
    fn patch_layout(&mut self, grid_n: [usize; 3], periodic: [bool; 3]) {
        let [nx, ny, _] = grid_n;
        let grow = GROWN_SKIN;
        let particles = &self.particles;
        let l = &mut self.layout;
        let ps = &mut l.patch;
        ps.mark.clear();
        ps.mark.resize(particles.len(), false);
        ps.new.clear();
        for &p in &ps.refresh {
            ps.mark[p as usize] = true;
            fresh_entries(
                &particles[p as usize],
                p,
                grow,
                grid_n,
                periodic,
                &mut ps.new,
            );
        }
        // By cell, stably: the list comes particle by particle in increasing order, so a
        // cell's new entries stay in particle order.
        sort_by_cell(&mut ps.new, &mut ps.sorted, &mut ps.count);

        // The merge, cell by cell in lattice order, into arrays sized for the most it can
        // write (every old entry kept and every new one added) and cut to what it wrote.
        let (oc, os, op) = (
            &l.grown.cells,
            &l.grown.entry_start,
            &l.grown.entry_particle,
        );
        let (new, mark, px) = (&ps.sorted, &ps.mark, periodic[0]);
        let (nold, nnew) = (oc.len(), new.len());
        let (max_c, max_e) = (nold + nnew, op.len() + nnew);
        grow_vec(&mut ps.cells, max_c, 0);
        grow_vec(&mut ps.start, max_c + 1, 0);
        grow_vec(&mut ps.centre, max_c + 1, [0.0; 3]);
        grow_vec(&mut ps.particle, max_e, 0);
        grow_vec(&mut ps.entry_cell, max_e, 0);
        if px {
            grow_vec(&mut ps.shift_x, max_e, 0.0);
        }
        let (cells, start, centre) = (&mut ps.cells, &mut ps.start, &mut ps.centre);
        let (particle, entry_cell, shift) = (&mut ps.particle, &mut ps.entry_cell, &mut ps.shift_x);
        let (mut i, mut j, mut nc, mut ne) = (0usize, 0usize, 0usize, 0usize);
        loop {
            let cj = new.get(j).map_or(u32::MAX, |e| e.0);
            // The old cells before the next new entry's: their entries but the refreshed
            // particles', without a branch per entry (each slot is written, the count moves
            // past the kept ones); the cell's centre as it was.
            while i < nold && oc[i] < cj {
                let first = ne;
                let (a0, a1) = (os[i] as usize, os[i + 1] as usize);
                for (a, &q) in (a0..a1).zip(&op[a0..a1]) {
                    particle[ne] = q;
                    entry_cell[ne] = nc as u32;
                    if px {
                        shift[ne] = l.shift_x[a];
                    }
                    ne += !mark[q as usize] as usize;
                }
                cells[nc] = oc[i];
                start[nc] = first as u32;
                centre[nc] = l.centre[i];
                nc += (ne > first) as usize;
                i += 1;
            }
            if j == nnew {
                break;
            }
            // The cell of new entries: the old ones left and the new merged by particle.
            let first = ne;
            let (mut a, a1) = if i < nold && oc[i] == cj {
                i += 1;
                (os[i - 1] as usize, os[i] as usize)
            } else {
                (0, 0)
            };
            loop {
                while a < a1 && mark[op[a] as usize] {
                    a += 1;
                }
                let from_new = j < nnew && new[j].0 == cj;
                let (q, sx) = if a < a1 && (!from_new || op[a] < new[j].1) {
                    a += 1;
                    (op[a - 1], if px { l.shift_x[a - 1] } else { 0.0 })
                } else if from_new {
                    j += 1;
                    (new[j - 1].1, new[j - 1].2)
                } else {
                    break;
                };
                particle[ne] = q;
                entry_cell[ne] = nc as u32;
                if px {
                    shift[ne] = sx;
                }
                ne += 1;
            }
            if ne > first {
                let c = cj as usize;
                let (x, y, z) = (c % nx, (c / nx) % ny, c / (nx * ny));
                cells[nc] = cj;
                start[nc] = first as u32;
                centre[nc] = [x as f64 + 0.5, y as f64 + 0.5, z as f64 + 0.5];
                nc += 1;
            }
        }
        start[nc] = ne as u32;
        centre[nc] = [0.0; 3];
        cells.truncate(nc);
        start.truncate(nc + 1);
        centre.truncate(nc + 1);
        particle.truncate(ne);
        entry_cell.truncate(ne);
        shift.truncate(if px { ne } else { 0 });
        std::mem::swap(&mut l.grown.cells, cells);
        std::mem::swap(&mut l.grown.entry_start, start);
        std::mem::swap(&mut l.grown.entry_particle, particle);
        std::mem::swap(&mut l.entry_cell, entry_cell);
        std::mem::swap(&mut l.shift_x, shift);
        std::mem::swap(&mut l.centre, centre);
        for &p in &ps.refresh {
            let lp = &particles[p as usize];
            l.at[p as usize] = placed(lp);
        }
        l.patched += 1;
    }

    /// How many times the kept layout of covered cells was made whole (diagnostics: a build
    /// that reused it made none).
    pub fn layouts_made(&self) -> u64 {
        self.layout.made
    }

    /// How many times the kept layout was patched (some particles' entries made afresh).
    pub fn layouts_patched(&self) -> u64 {
        self.layout.patched
    }
}

impl CoverLayout {
    /// The sweep's per-particle constants, formed as `solid_fraction::analytic_piece` forms
    /// them.
    fn load_shapes(&mut self, particles: &[LatticeParticle]) {
        self.shape.clear();
        self.shape.extend(particles.iter().map(|lp| {
            let inner = lp.r_eff - 0.5;
            SweepParticle {
                centre: lp.centre,
                top: lp.r_eff + 0.5,
                inner2: if inner > 0.0 { inner * inner } else { -1.0 },
                vel: lp.vel,
            }
        }));
        self.spin.clear();
        self.spin.extend(particles.iter().map(|lp| Spin(lp.omega)));
    }

    /// One sweep: every layout entry's solid fraction now, then the entries of eps > 0 with
    /// their B and u_s into `psm`, in two passes over fixed chunks of cells (prefix sums over
    /// the chunks in chunk order place each chunk, as in the direct build).
    fn sweep(
        &mut self,
        grid_n: [usize; 3],
        periodic: [bool; 3],
        params: &CouplingParams,
        psm: &mut PartialSolid,
    ) {
        let ncells = self.grown.cells.len();
        let per_chunk = ncells.div_ceil(SWEEP_CHUNKS).max(1);
        let nchunks = ncells.div_ceil(per_chunk);
        if self.chunks.len() < nchunks {
            self.chunks.resize_with(nchunks, SweepChunk::default);
        }
        let axes = Axes {
            ny: grid_n[1] as f64,
            nz: grid_n[2] as f64,
            periodic,
        };
        let view = View {
            centre: &self.centre,
            start: &self.grown.entry_start,
            cell: &self.entry_cell,
            particle: &self.grown.entry_particle,
            shift_x: &self.shift_x,
            shape: &self.shape,
            spin: &self.spin,
        };
        let chunks = &mut self.chunks[..nchunks];
        chunks.par_iter_mut().enumerate().for_each(|(i, ch)| {
            ch.c0 = i * per_chunk;
            ch.c1 = ((i + 1) * per_chunk).min(ncells);
            ch.measure(&view, &axes);
        });
        let out = place(chunks.iter_mut().map(|ch| &mut ch.range), psm);
        let cells = &self.grown.cells;
        let (tau, weight) = (params.tau, params.b_weight);
        chunks.par_iter_mut().for_each(|ch| {
            // SAFETY: `place` sized the CSR arrays to the totals and each chunk writes only its
            // own range (prefix sums of the measured counts).
            unsafe { ch.write(&view, cells, &axes, tau, weight, out) };
        });
    }
}

/// The minimum image on y and z, as the direct build's rows form dy and dz.
struct Axes {
    ny: f64,
    nz: f64,
    periodic: [bool; 3],
}

/// The layout's arrays, shared by the chunks of a sweep.
struct View<'a> {
    centre: &'a [[f64; 3]],
    start: &'a [u32],
    cell: &'a [u32],
    particle: &'a [u32],
    shift_x: &'a [f64],
    shape: &'a [SweepParticle],
    spin: &'a [Spin],
}

impl View<'_> {
    /// Cell centre minus the particle's centre (its x image as the direct build's piece takes
    /// it, y and z by the minimum image), the same expressions as `rows` and `solid_fraction`.
    #[inline(always)]
    fn offset(&self, c: usize, e: usize, s: &SweepParticle, axes: &Axes) -> [f64; 3] {
        let cc = self.centre[c];
        // The direct build's piece subtracts a shift of 0.0 on a wall-bounded x, which
        // changes no bit.
        let xc = if axes.periodic[0] {
            s.centre[0] - self.shift_x[e]
        } else {
            s.centre[0]
        };
        [
            cc[0] - xc,
            min_image(cc[1] - s.centre[1], axes.ny, axes.periodic[1]),
            min_image(cc[2] - s.centre[2], axes.nz, axes.periodic[2]),
        ]
    }
}

impl SweepChunk {
    /// First pass: the solid fraction of every entry of the chunk (in lane groups, entry
    /// after entry across the chunk's cells: a cell holds 1.4 entries on average), the kept
    /// entries and each cell's count of them.
    #[inline(never)]
    fn measure(&mut self, v: &View, axes: &Axes) {
        let (e0, e1) = (v.start[self.c0] as usize, v.start[self.c1] as usize);
        let n = e1 - e0;
        // Grown, never cleared: every slot read is written first (no memset per step).
        grow_vec(&mut self.eps, n, 0.0);
        grow_vec(&mut self.before, n + 1, 0);
        grow_vec(&mut self.kept, n, 0);
        grow_vec(&mut self.covered, self.c1 - self.c0, (0, 0));
        let out = Fractions {
            eps: &mut self.eps[..n],
            before: &mut self.before[..n + 1],
            kept: &mut self.kept[..n],
        };
        let ne = entry_fractions(v, axes, e0, e1, out);
        // The cells, without a branch per cell: every slot is written, the next one starts
        // where the last covered one ended.
        let mut nc = 0usize;
        for c in self.c0..self.c1 {
            let (a, b) = (v.start[c] as usize - e0, v.start[c + 1] as usize - e0);
            let k = self.before[b] - self.before[a];
            self.covered[nc] = (c as u32, k);
            nc += (k > 0) as usize;
        }
        self.range.ncells = nc;
        self.range.nentries = ne;
    }

    /// Second pass: the chunk's covered cells and their entries of eps > 0 into `out`, with
    /// B and u_s as `rows::RowChunk::write` forms them (the same operations in the same order).
    ///
    /// # Safety
    /// `out` must be valid for the chunk's ranges, which no other writer touches.
    #[allow(clippy::too_many_arguments)]
    #[inline(never)]
    unsafe fn write(
        &self,
        v: &View,
        layout_cells: &[u32],
        axes: &Axes,
        tau: f64,
        weight: BWeight,
        out: CsrOut,
    ) {
        let (cells, start, particle, bw, us, cell_b, cell_v) = unsafe { out.part(&self.range) };
        let e0 = v.start[self.c0] as usize;
        let mut k = 0usize;
        for (ci, &(c, n)) in self.covered[..self.range.ncells].iter().enumerate() {
            let c = c as usize;
            cells[ci] = layout_cells[c];
            start[ci] = (self.range.entry_base + k) as u32;
            let k0 = k;
            for &e in &self.kept[k0..k0 + n as usize] {
                let e = e as usize;
                let eps = self.eps[e - e0];
                let (p, q) = (v.particle[e], v.particle[e] as usize);
                let sp = &v.shape[q];
                let d = v.offset(c, e, sp, axes);
                let (v0, w) = (sp.vel, v.spin[q].0);
                let u = [
                    v0[0] + w[1] * d[2] - w[2] * d[1],
                    v0[1] + w[2] * d[0] - w[0] * d[2],
                    v0[2] + w[0] * d[1] - w[1] * d[0],
                ];
                particle[k] = p;
                us[k] = u;
                if n == 1 {
                    let (b, v) = weigh_single_cell(eps, u, tau, weight);
                    bw[k] = b;
                    cell_b[ci] = 0.0 + b;
                    cell_v[ci] = v;
                } else {
                    bw[k] = eps;
                }
                k += 1;
            }
            if n > 1 {
                (cell_b[ci], cell_v[ci]) =
                    weigh_shared_cell(&mut bw[k0..k], &us[k0..k], tau, weight);
            }
        }
        debug_assert!(k == self.range.nentries);
    }
}

/// Every cell whose centre lies closer than R_eff + 1/2 + `grow` (with the relative margin
/// of the direct build's bound) to the centre of particle `p` (`lp`), as (lattice index, p,
/// the x shift of the particle's image nearest the cell, as `make_layout` takes it) into
/// `out`: the minimum image on periodic y and z, the cells of the box on walled axes. The
/// layout applies only where a periodic axis is longer than twice this reach, so no cell
/// comes twice.
fn fresh_entries(
    lp: &LatticeParticle,
    p: u32,
    grow: f64,
    [nx, ny, nz]: [usize; 3],
    periodic: [bool; 3],
    out: &mut Vec<(u32, u32, f64)>,
) {
    let top = lp.r_eff + grow + 0.5;
    let bound2 = top * top * (1.0 + 1e-9) + 1e-9;
    let c = lp.centre;
    let n = [nx, ny, nz];
    // The cells whose centre a + 1/2 lies within `reach` of c on axis `ax`.
    let span = |ax: usize, reach: f64| {
        let (lo, hi) = (
            (c[ax] - 0.5 - reach).floor() as i64,
            (c[ax] - 0.5 + reach).ceil() as i64,
        );
        let m = n[ax] as i64;
        let (lo, hi) = if periodic[ax] {
            (lo, hi)
        } else {
            (lo.max(0), hi.min(m - 1))
        };
        (lo..=hi).map(move |a| a.rem_euclid(m.max(1)) as usize)
    };
    let reach = bound2.sqrt();
    for z in span(2, reach) {
        let dz = min_image(z as f64 + 0.5 - c[2], nz as f64, periodic[2]);
        for y in span(1, reach) {
            let dy = min_image(y as f64 + 0.5 - c[1], ny as f64, periodic[1]);
            let dyz2 = dy * dy + dz * dz;
            if dyz2 >= bound2 {
                continue;
            }
            // The row's cells within reach: x + 1/2 within h of c[0].
            let h = (bound2 - dyz2).sqrt();
            for x in span(0, h) {
                let cx = x as f64 + 0.5;
                let shift = if periodic[0] {
                    (((c[0] - cx) / nx as f64).round() as i64 * nx as i64) as f64
                } else {
                    0.0
                };
                let d0 = cx - (c[0] - shift);
                if d0 * d0 + dyz2 < bound2 {
                    out.push(((x + nx * (y + ny * z)) as u32, p, shift));
                }
            }
        }
    }
}

/// `v` sorted by its cell (`.0`) into `out`, stably: a least-significant-digit radix sort in
/// three passes of 11 bits (the cell indices are u32), `count` its scratch; `v` is left as
/// scratch.
fn sort_by_cell(
    v: &mut Vec<(u32, u32, f64)>,
    out: &mut Vec<(u32, u32, f64)>,
    count: &mut Vec<u32>,
) {
    const BITS: u32 = 11;
    out.clear();
    out.resize(v.len(), (0, 0, 0.0));
    for pass in 0..3 {
        let shift = BITS * pass;
        let digit = |e: &(u32, u32, f64)| ((e.0 >> shift) & ((1 << BITS) - 1)) as usize;
        count.clear();
        count.resize((1 << BITS) + 1, 0);
        for e in v.iter() {
            count[digit(e) + 1] += 1;
        }
        for d in 0..1 << BITS {
            count[d + 1] += count[d];
        }
        for e in v.iter() {
            let d = digit(e);
            out[count[d] as usize] = *e;
            count[d] += 1;
        }
        std::mem::swap(v, out);
    }
    // Each pass leaves its result in `v`.
    std::mem::swap(v, out);
}

/// `v` at least `n` long (new slots `fill`), its contents kept.
fn grow_vec<T: Copy>(v: &mut Vec<T>, n: usize, fill: T) {
    if v.len() < n {
        v.resize(n, fill);
    }
}

/// The solid fraction of one layout entry: `solid_fraction::analytic_piece`'s linear estimate,
/// r2 = d0^2 + dy^2 + dz^2 in that order.
#[inline(always)]
fn entry_eps(v: &View, axes: &Axes, e: usize) -> f64 {
    let s = &v.shape[v.particle[e] as usize];
    let d = v.offset(v.cell[e] as usize, e, s, axes);
    let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    if r2 <= s.inner2 {
        1.0
    } else {
        (s.top - r2.sqrt()).clamp(0.0, 1.0)
    }
}

/// What the sweep's first pass writes for the layout entries `e0..e1` of a chunk, from `e0`.
struct Fractions<'a> {
    /// Every entry's solid fraction.
    eps: &'a mut [f64],
    /// Every entry's count of kept entries (eps > 0) before it; one slot more for the total.
    before: &'a mut [u32],
    /// The kept entries, from the front.
    kept: &'a mut [u32],
}

/// The solid fractions of the layout entries `e0..e1` into `out` ([`Fractions`], the total
/// of kept entries in the slot after the last). Returns the kept count. Lane groups at the best level present, bitwise the
/// scalar [`entry_eps`] (tests/suite/coupling_build.rs compares the sweep with the direct
/// build at every level).
fn entry_fractions(v: &View, axes: &Axes, e0: usize, e1: usize, out: Fractions) -> usize {
    let n = e1 - e0;
    assert!(out.eps.len() == n && out.before.len() > n && out.kept.len() == n);
    assert!(e1 <= v.particle.len() && e1 <= v.cell.len());
    // A cell's centre is read as four values: the layout keeps one unused cell after its own.
    assert!(v.centre.len() == v.start.len() && v.shape.len() == v.spin.len());
    assert!(!axes.periodic[0] || e1 <= v.shift_x.len());
    #[cfg(target_arch = "x86_64")]
    {
        if simd::level().avx2() {
            // SAFETY: AVX2 and FMA are present (detected); the lengths are asserted above.
            return unsafe { fractions_avx2(v, axes, e0, e1, out) };
        }
    }
    // SAFETY: as above, baseline instructions only.
    unsafe { fractions_lanes::<<f64 as Real>::V>(v, axes, e0, e1, out) }
}

/// [`fractions_lanes`] on AVX2 registers (4 lanes; the compaction takes at most 4).
///
/// # Safety
/// The processor has AVX2 and FMA; the slices as [`entry_fractions`] asserts.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline(never)]
unsafe fn fractions_avx2(v: &View, axes: &Axes, e0: usize, e1: usize, out: Fractions) -> usize {
    unsafe { fractions_lanes::<<f64 as Real>::Y>(v, axes, e0, e1, out) }
}

/// The minimum image of one axis of a group of displacements, as [`min_image`] forms it for
/// a displacement within one period of the box, and the lanes it leaves outside half a
/// period (to be redone by [`min_image`]).
#[inline(always)]
fn image_lanes<V: F64Lanes>(d: V, n: f64, periodic: bool) -> (V, u32) {
    if !periodic {
        return (d, 0);
    }
    let half = 0.5 * n;
    let (h, nh, len) = (V::splat(half), V::splat(-half), V::splat(n));
    let r = V::select(d.gt(h), d - len, V::select(d.lt(nh), d + len, d));
    (r, V::bits(r.gt(h)) | V::bits(r.lt(nh)))
}

/// [`entry_fractions`] with lane groups `V` (at most 4 lanes), the last entries and any group
/// with a displacement beyond one period one at a time.
///
/// # Safety
/// The slices as [`entry_fractions`] asserts; `V::LANES <= 4`.
#[inline(always)]
unsafe fn fractions_lanes<V: F64Lanes>(
    v: &View,
    axes: &Axes,
    e0: usize,
    e1: usize,
    out: Fractions,
) -> usize {
    let Fractions { eps, before, kept } = out;
    const { assert!(V::LANES <= 4) };
    let lanes = V::LANES;
    let full = e0 + (e1 - e0) / lanes * lanes;
    let shape = v.shape.as_ptr() as *const f64;
    let centre = v.centre.as_ptr() as *const f64;
    let (zero, one) = (V::splat(0.0), V::splat(1.0));
    let mut ne = 0usize;
    let one_by_one =
        |e: usize, ne: &mut usize, eps: &mut [f64], before: &mut [u32], kept: &mut [u32]| {
            let x = entry_eps(v, axes, e);
            eps[e - e0] = x;
            before[e - e0] = *ne as u32;
            kept[*ne] = e as u32;
            *ne += (x > 0.0) as usize;
        };
    let mut e = e0;
    while e < full {
        // SAFETY: e + lanes <= full <= e1, within `particle`, `cell` and (periodic x)
        // `shift_x`; the particles and cells they name lie in `shape` and `centre`, whose
        // records are 8 and 3 values long; ne <= e - e0, so the lanes stored at ne fit in
        // `kept`, and those at e - e0 in `eps` and `before`.
        let done = unsafe {
            let [sx, sy, sz, top] = V::load_rows::<8>(shape, v.particle.as_ptr().add(e));
            let [cx, cy, cz, _] = V::load_rows::<3>(centre, v.cell.as_ptr().add(e));
            let xc = if axes.periodic[0] {
                sx - V::load(v.shift_x.as_ptr().add(e))
            } else {
                sx
            };
            let d0 = cx - xc;
            let (d1, bad1) = image_lanes(cy - sy, axes.ny, axes.periodic[1]);
            let (d2, bad2) = image_lanes(cz - sz, axes.nz, axes.periodic[2]);
            if bad1 | bad2 != 0 {
                false
            } else {
                let r2 = d0 * d0 + d1 * d1 + d2 * d2;
                let [inner2, ..] = V::load_rows::<8>(shape.add(4), v.particle.as_ptr().add(e));
                let t = top - r2.sqrt();
                let clamped = V::select(t.lt(zero), zero, V::select(t.gt(one), one, t));
                // `r2 <= inner2` gives 1; its negation, NaN included, the clamped chord.
                let x = V::select(inner2.not_ge(r2), clamped, one);
                x.store(eps.as_mut_ptr().add(e - e0));
                let on = V::bits(x.gt(zero)) as usize;
                let pre = V::load_u32(PREFIX_LANES[on].as_ptr());
                V::store_u32(V::add_u32(pre, ne as u32), before.as_mut_ptr().add(e - e0));
                let idx = V::load_u32(COMPRESS_LANES[on].as_ptr());
                V::store_u32(V::add_u32(idx, e as u32), kept.as_mut_ptr().add(ne));
                ne += on.count_ones() as usize;
                true
            }
        };
        if !done {
            for q in e..e + lanes {
                one_by_one(q, &mut ne, eps, before, kept);
            }
        }
        e += lanes;
    }
    for q in full..e1 {
        one_by_one(q, &mut ne, eps, before, kept);
    }
    before[e1 - e0] = ne as u32;
    ne
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simd::{detected_level, testing, Level};
    use crate::units::FluidUnits;
    use nalgebra::Vector3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The CSR's arrays as bits.
    fn bits(p: &PartialSolid) -> Vec<u64> {
        let mut b: Vec<u64> = p.cells.iter().map(|&c| c as u64).collect();
        b.extend(p.entry_start.iter().map(|&c| c as u64));
        b.extend(p.entry_particle.iter().map(|&c| c as u64));
        b.extend(p.entry_b.iter().map(|v| v.to_bits()));
        b.extend(p.entry_us.iter().flatten().map(|v| v.to_bits()));
        b.extend(p.cell_b.iter().map(|v| v.to_bits()));
        b.extend(p.cell_v.iter().flatten().map(|v| v.to_bits()));
        b
    }

    /// Builds a moving packing for `steps` steps through the kept layout at `level` and
    /// returns every step's CSR bits, and how many layouts were made.
    fn sweep_at(level: Level, periodic: [bool; 3], steps: usize) -> (Vec<Vec<u64>>, u64) {
        let _forced = testing::force(level);
        let n = [26, 22, 17];
        let mut rng = ChaCha8Rng::seed_from_u64(41);
        let np = 80;
        let mut x: Vec<Vector3<f64>> = (0..np)
            .map(|_| Vector3::from_fn(|a, _| rng.random::<f64>() * n[a] as f64))
            .collect();
        let v: Vec<Vector3<f64>> = (0..np)
            .map(|_| Vector3::from_fn(|_, _| (rng.random::<f64>() - 0.5) * 0.06))
            .collect();
        let w: Vec<Vector3<f64>> = (0..np)
            .map(|_| Vector3::from_fn(|_, _| (rng.random::<f64>() - 0.5) * 0.1))
            .collect();
        // Radii from below half a cell (no interior cells) to three cells.
        let r: Vec<f64> = (0..np).map(|_| 0.3 + 2.7 * rng.random::<f64>()).collect();
        let units = FluidUnits {
            dx_m: 1.0,
            dt_s: 1.0,
            rho_kg_m3: 1.0,
            nu_m2_s: 0.1,
            tau: 0.8,
        };
        let params = CouplingParams {
            method: SolidFractionMethod::Analytic,
            b_weight: BWeight::NobleTorczynski,
            tau: 0.8,
        };
        let mut c = Coupling::new();
        let mut psm = PartialSolid::new();
        let mut out = Vec::new();
        for _ in 0..steps {
            c.build(n, periodic, &units, &params, &x, &v, &w, &r, &mut psm);
            out.push(bits(&psm));
            for (xi, vi) in x.iter_mut().zip(&v) {
                *xi += vi;
                for a in 0..3 {
                    if periodic[a] {
                        xi[a] = xi[a].rem_euclid(n[a] as f64);
                    }
                }
            }
        }
        (out, c.layouts_made())
    }

    #[test]
    fn the_radix_sort_orders_by_cell_and_keeps_the_particle_order_of_a_cell() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        // Cells over all 32 bits (every digit of the three passes), few enough to repeat.
        let pool: Vec<u32> = (0..40).map(|_| rng.random()).collect();
        let mut v: Vec<(u32, u32, f64)> = (0..3000u32)
            .map(|p| (pool[rng.random_range(0..pool.len())], p, p as f64))
            .collect();
        let mut want = v.clone();
        want.sort_by_key(|e| e.0);
        let (mut out, mut count) = (Vec::new(), Vec::new());
        sort_by_cell(&mut v, &mut out, &mut count);
        assert_eq!(out, want);
    }

    #[test]
    fn the_sweep_in_lanes_gives_the_baseline_bits_at_every_level() {
        for periodic in [[false; 3], [true, false, true], [true, true, true]] {
            let (base, made) = sweep_at(Level::Baseline, periodic, 30);
            assert!((2..30).contains(&made), "{made} layouts in 30 builds");
            assert!(base.iter().all(|b| b.len() > 3000));
            for level in [Level::Avx2, Level::Avx512] {
                if level <= detected_level() {
                    let (got, _) = sweep_at(level, periodic, 30);
                    assert!(
                        got == base,
                        "{level:?} differs from the baseline ({periodic:?})"
                    );
                }
            }
        }
    }
}
