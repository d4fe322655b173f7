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
//! R both), made afresh when some particle has moved more than s, the radii, the particle
//! count or the lattice changed. Where a periodic axis is too short for the minimum image of a
//! grown particle to be unambiguous, or with the cell decomposition, the direct build runs
//! instead. Costs: docs/coupling-performance.md.

use rayon::prelude::*;

use super::build::{place, CsrOut, CsrRange, LatticeParticle};
use super::grid::min_image;
use super::weight::{weigh_shared_cell, weigh_single_cell};
use super::{BWeight, Coupling, CouplingParams, SolidFractionMethod};
use crate::lbm::PartialSolid;

/// The skin of the layout (cells): how far a particle may move before the layout is made
/// afresh. A wider skin lasts more steps and costs more entries per sweep, about
/// ((R_eff + 1/2 + s) / (R_eff + 1/2))^3 of the covered entries; 0.1, 0.25 and 0.5 measured
/// on the quick collapse (docs/coupling-performance.md, "A kept layout of covered cells").
pub(super) const COVER_SKIN: f64 = 0.25;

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
    /// The chunk's entries of eps > 0, in entry order: (layout entry, eps).
    kept: Vec<(u32, f64)>,
    /// The chunk's covered cells, in cell order: (layout cell, its entries in `kept`).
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
    /// The centre (lattice) of every cell of the layout (`grown.cells`).
    centre: Vec<[f64; 3]>,
    /// Per entry of the layout where x is periodic (else empty): the shift of its particle's
    /// x image (lattice), as the direct build's row pieces take it.
    shift_x: Vec<f64>,
    /// Per particle, what the sweep reads, one cache line each (`SweepParticle`), and the
    /// angular velocities apart (only kept entries read them).
    shape: Vec<SweepParticle>,
    spin: Vec<Spin>,
    /// The layout as the direct build wrote it for the grown particles: its cells, entry
    /// starts and entry particles are the layout's (its B and u_s are not used).
    grown: PartialSolid,
    /// The grown particles the layout was made from.
    grown_particles: Vec<LatticeParticle>,
    chunks: Vec<SweepChunk>,
    /// How many times the layout was made (diagnostics).
    made: u64,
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
        if self.layout_stale(grid_n, periodic) {
            self.make_layout(grid_n, periodic, params);
        }
        self.layout.load_shapes(&self.particles);
        self.layout.sweep(grid_n, periodic, params, psm);
    }

    /// Whether some particle has moved more than the skin since the layout was made (or its
    /// radius, the particle count or the lattice changed, or a centre is not finite).
    fn layout_stale(&self, grid_n: [usize; 3], periodic: [bool; 3]) -> bool {
        let l = &self.layout;
        let skin = COVER_SKIN;
        l.key != Some((grid_n, periodic))
            || l.at.len() != self.particles.len()
            || l.at.iter().zip(&self.particles).any(|(a, lp)| {
                let d = [
                    lp.centre[0] - a[0],
                    lp.centre[1] - a[1],
                    lp.centre[2] - a[2],
                ];
                let moved2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                moved2.is_nan() || moved2 > skin * skin || lp.radius != a[3]
            })
    }

    /// Make the layout: the direct build's entries for the particles grown by the skin (plus a
    /// margin far above round-off, so that the triangle inequality holds as computed).
    fn make_layout(&mut self, grid_n: [usize; 3], periodic: [bool; 3], params: &CouplingParams) {
        let grow = COVER_SKIN * (1.0 + 1e-9) + 1e-9;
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
        l.at.clear();
        l.at.extend(
            particles
                .iter()
                .map(|lp| [lp.centre[0], lp.centre[1], lp.centre[2], lp.radius]),
        );
        l.key = Some((grid_n, periodic));
        l.made += 1;
    }

    /// How many times the kept layout of covered cells was made (diagnostics: a build that
    /// reused it made none).
    pub fn layouts_made(&self) -> u64 {
        self.layout.made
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
    /// First pass: the solid fraction of every entry of the chunk and the counts.
    #[inline(never)]
    fn measure(&mut self, v: &View, axes: &Axes) {
        let (e0, e1) = (v.start[self.c0] as usize, v.start[self.c1] as usize);
        // Filled without a branch per entry or cell (whether an entry has eps > 0 follows
        // the grains, not a pattern a predictor learns): every slot is written, and the
        // next one starts where the last kept one ended.
        self.kept.clear();
        self.kept.resize(e1 - e0, (0, 0.0));
        self.covered.clear();
        self.covered.resize(self.c1 - self.c0, (0, 0));
        let (mut nc, mut ne) = (0usize, 0usize);
        for c in self.c0..self.c1 {
            let mut n = 0u32;
            for e in v.start[c] as usize..v.start[c + 1] as usize {
                let s = &v.shape[v.particle[e] as usize];
                let d = v.offset(c, e, s, axes);
                // `solid_fraction::analytic_piece`: r2 = d0^2 + dy^2 + dz^2 in that order.
                let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                let eps = if r2 <= s.inner2 {
                    1.0
                } else {
                    (s.top - r2.sqrt()).clamp(0.0, 1.0)
                };
                self.kept[ne] = (e as u32, eps);
                let hit = (eps > 0.0) as u32;
                n += hit;
                ne += hit as usize;
            }
            self.covered[nc] = (c as u32, n);
            nc += (n > 0) as usize;
        }
        self.kept.truncate(ne);
        self.covered.truncate(nc);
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
        let mut k = 0usize;
        for (ci, &(c, n)) in self.covered.iter().enumerate() {
            let c = c as usize;
            cells[ci] = layout_cells[c];
            start[ci] = (self.range.entry_base + k) as u32;
            let k0 = k;
            for &(e, eps) in &self.kept[k0..k0 + n as usize] {
                let e = e as usize;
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
        debug_assert!(self.covered.len() == self.range.ncells && k == self.range.nentries);
    }
}
