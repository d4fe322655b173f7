//! Neighbour maintenance: a cell list feeding a half Verlet list with a skin.
//!
//! The list holds every pair (i < j) whose surfaces were closer than `skin` when it was built;
//! it is rebuilt when some particle has moved more than `skin / 2` since (so no pair outside the
//! list can touch in between). Per pair it carries the tangential spring and the per-step
//! force outputs. Pairs are sorted by (i, j), so those of one particle chunk (by i) are
//! contiguous, and a CSR index gives each particle p its "cross" pairs (i, p) with i in an
//! earlier chunk; with these, pass B sums each particle's pair forces in ascending partner
//! index, an order that depends neither on the thread count nor on when the list was built
//! (docs/design.md, "Guarantees").

use nalgebra::Vector3;
use rayon::prelude::*;

use super::{min_image, PairContact, Wall};

/// Particles per chunk of the per-particle passes; the pair pass works on the pairs of one
/// particle chunk at a time, and the force gather depends on it (see [`NeighbourList::cross_pair`]).
/// A fixed constant, so the trajectory does not depend on the thread count.
pub const PARTICLE_CHUNK: usize = 512;

/// What one pair's force evaluation leaves for the gather: the force on i, n x F_t and the two
/// arms (the torque on a side is n x F_t times its arm, formed in the gather with the same
/// arithmetic as [`super::contact::hertz_mindlin`]). 64 bytes, aligned to a cache line, so
/// that the gather touches one line per listed pair. All zero while the pair does not touch
/// (adding zeros to a sum that starts at +0 changes no bit), so the gather needs no flag.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(64))]
pub struct PairOut {
    /// Force on i (N); j receives its negative.
    pub force: Vector3<f64>,
    /// n x F_t (N).
    pub n_cross_ft: Vector3<f64>,
    /// Arms of i and j (m): distance from each centre to the contact point.
    pub arm_m: [f64; 2],
}

/// Per-pair constants fixed between builds: the effective radius and mass of the contact law
/// (computed once per build with the same arithmetic as per step, so bitwise the same).
#[derive(Clone, Copy, Debug, Default)]
pub struct PairStatic {
    /// R* = R_i R_j / (R_i + R_j) (m).
    pub r_eff_m: f64,
    /// m* = m_i m_j / (m_i + m_j) (kg).
    pub m_eff_kg: f64,
}

/// A (particle, wall) candidate's output: force and torque on the particle, and whether it
/// touched.
#[derive(Clone, Copy, Debug, Default)]
pub struct WallOut {
    /// Force on the particle (N).
    pub force: Vector3<f64>,
    /// Torque on the particle (N m).
    pub torque: Vector3<f64>,
    /// Whether the wall was active and overlapped.
    pub touching: bool,
}

/// The derived neighbour structure (not checkpointed: rebuilt from [`super::Contacts`]).
#[derive(Clone, Debug, Default)]
pub struct NeighbourList {
    /// First particle of each pair (sorted by (i, j), i < j).
    pub pi: Vec<u32>,
    /// Second particle of each pair.
    pub pj: Vec<u32>,
    /// Per-pair constants.
    pub stat: Vec<PairStatic>,
    /// (R_i + R_j)^2 of each pair (m^2): the pair touches when closer.
    pub cut2: Vec<f64>,
    /// Tangential spring of each pair (m), zero when not touching.
    pub spring: Vec<Vector3<f64>>,
    /// Whether the pair touched in the last force evaluation.
    pub active: Vec<bool>,
    /// Scratch of the pair pass: per chunk, the indices of its touching pairs (len n_pairs).
    pub touching: Vec<u32>,
    /// Force and torques of the last evaluation.
    pub out: Vec<PairOut>,
    /// Pairs of particle chunk c (those whose i lies in particles
    /// `c * PARTICLE_CHUNK..(c + 1) * PARTICLE_CHUNK`) are `chunk_pair_start[c]..[c + 1]`
    /// (len n_chunks + 1; pairs are sorted by i).
    pub chunk_pair_start: Vec<u32>,
    /// Touching pairs of each chunk in the last pair pass (the first entries of the chunk's
    /// range of `touching`).
    pub touch_count: Vec<u32>,
    /// CSR row starts per particle (len n + 1) into `cross_pair`.
    pub cross_start: Vec<u32>,
    /// Cross pairs of each particle p: the pairs (i, p) whose i lies in an earlier particle
    /// chunk than p, ascending i. The gather of pass B sums these first, then the pairs of
    /// p's own chunk in pair order, which is ascending partner overall.
    pub cross_pair: Vec<u32>,
    /// Wall candidates, sorted by (particle, wall): the particles whose centre was within
    /// R + skin of a wall's plane (or behind it) at the build. Between builds no particle moves
    /// more than skin / 2, so no other (particle, wall) can touch.
    pub wall_particle: Vec<u32>,
    /// Wall index of each candidate.
    pub wall_index: Vec<u32>,
    /// Tangential spring of each candidate (m).
    pub wall_spring: Vec<Vector3<f64>>,
    /// Output of each candidate's last evaluation.
    pub wall_out: Vec<WallOut>,
    /// CSR row starts per particle into the candidates (len n + 1).
    pub wall_row: Vec<u32>,
    /// The walls' planes (point, normal) at the build; a change forces a rebuild.
    pub wall_planes: Vec<(Vector3<f64>, Vector3<f64>)>,
    /// Positions at the last build.
    pub pos_at_build: Vec<Vector3<f64>>,
    /// Number of builds so far (diagnostic).
    pub builds: u64,
}

/// Where a build takes the springs from.
pub enum SpringSource<'a> {
    /// The checkpointed contacts: pairs sorted by (i, j), and the wall springs
    /// `[particle * stride + wall]` with their stride.
    Contacts(&'a [PairContact], &'a [Vector3<f64>], usize),
    /// This list's previous pairs and candidates (a rebuild during a run).
    Previous,
}

/// Cell-list grid: periodic axes span [0, L); non-periodic axes span the particles' extent.
struct Grid {
    n: [usize; 3],
    origin: [f64; 3],
    inv_cell: [f64; 3],
    periodic: [bool; 3],
}

impl Grid {
    fn new(pos: &[Vector3<f64>], size_m: [f64; 3], periodic: [bool; 3], min_cell_m: f64) -> Self {
        let mut lo = [0.0; 3];
        let mut len = size_m;
        for a in 0..3 {
            if !periodic[a] {
                let (mn, mx) = pos
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), p| {
                        (l.min(p[a]), h.max(p[a]))
                    });
                if mn.is_finite() && mx.is_finite() {
                    lo[a] = mn;
                    len[a] = (mx - mn).max(min_cell_m) * (1.0 + 1e-9);
                }
            }
        }
        let mut n = [1usize; 3];
        for a in 0..3 {
            n[a] = ((len[a] / min_cell_m).floor() as usize).clamp(1, 1 << 20);
        }
        // Cap the cell count near the particle count (sparse scenes in large boxes); bigger
        // cells only add candidates, never miss pairs.
        let cap = (2 * pos.len()).max(27) as f64;
        let total = (n[0] * n[1] * n[2]) as f64;
        if total > cap {
            let f = (cap / total).cbrt();
            for v in n.iter_mut() {
                *v = ((*v as f64 * f).floor() as usize).max(1);
            }
        }
        let mut inv_cell = [0.0; 3];
        for a in 0..3 {
            inv_cell[a] = n[a] as f64 / len[a];
        }
        Self {
            n,
            origin: lo,
            inv_cell,
            periodic,
        }
    }

    fn coord(&self, x: f64, a: usize) -> usize {
        let c = ((x - self.origin[a]) * self.inv_cell[a]).floor();
        if c < 0.0 {
            0
        } else {
            (c as usize).min(self.n[a] - 1)
        }
    }

    fn cell_of(&self, p: &Vector3<f64>) -> [usize; 3] {
        [self.coord(p.x, 0), self.coord(p.y, 1), self.coord(p.z, 2)]
    }

    fn flat(&self, c: [usize; 3]) -> usize {
        (c[2] * self.n[1] + c[1]) * self.n[0] + c[0]
    }

    /// Distinct neighbouring coordinates along axis `a` of cell coordinate `c`.
    fn neighbours_1d(&self, c: usize, a: usize, out: &mut [usize; 3]) -> usize {
        let n = self.n[a];
        let mut k = 0;
        for d in [-1isize, 0, 1] {
            let v = c as isize + d;
            let v = if v < 0 || v >= n as isize {
                if !self.periodic[a] {
                    continue;
                }
                v.rem_euclid(n as isize)
            } else {
                v
            } as usize;
            if !out[..k].contains(&v) {
                out[k] = v;
                k += 1;
            }
        }
        k
    }
}

/// For each particle i, the j > i within the cutoff r_i + r_j + skin, ascending: a counting
/// sort into cells of at least the largest cutoff, then a search of the neighbouring cells.
fn candidate_rows(
    pos: &[Vector3<f64>],
    radius: &[f64],
    size_m: [f64; 3],
    periodic: [bool; 3],
    skin_m: f64,
) -> Vec<Vec<u32>> {
    let n = pos.len();
    let r_max = radius.iter().cloned().fold(0.0, f64::max);
    let grid = Grid::new(pos, size_m, periodic, 2.0 * r_max + skin_m);
    let n_cells = grid.n[0] * grid.n[1] * grid.n[2];
    // Counting sort of particles into cells (ascending index within a cell).
    let cell: Vec<usize> = pos.iter().map(|p| grid.flat(grid.cell_of(p))).collect();
    let mut cell_start = vec![0u32; n_cells + 1];
    for &c in &cell {
        cell_start[c + 1] += 1;
    }
    for c in 0..n_cells {
        cell_start[c + 1] += cell_start[c];
    }
    let mut fill = cell_start.clone();
    let mut cell_particles = vec![0u32; n];
    for (i, &c) in cell.iter().enumerate() {
        cell_particles[fill[c] as usize] = i as u32;
        fill[c] += 1;
    }
    // Rows: for each i, the j > i within cutoff, ascending.
    (0..n)
        .into_par_iter()
        .with_min_len(256)
        .map(|i| {
            let mut row = Vec::new();
            let pi = pos[i];
            let ri = radius[i];
            let c = grid.cell_of(&pi);
            let (mut nx, mut ny, mut nz) = ([0; 3], [0; 3], [0; 3]);
            let kx = grid.neighbours_1d(c[0], 0, &mut nx);
            let ky = grid.neighbours_1d(c[1], 1, &mut ny);
            let kz = grid.neighbours_1d(c[2], 2, &mut nz);
            for &cz in &nz[..kz] {
                for &cy in &ny[..ky] {
                    for &cx in &nx[..kx] {
                        let f = grid.flat([cx, cy, cz]);
                        for &j in
                            &cell_particles[cell_start[f] as usize..cell_start[f + 1] as usize]
                        {
                            if (j as usize) <= i {
                                continue;
                            }
                            let d = min_image(pos[j as usize] - pi, size_m, periodic);
                            let cut = ri + radius[j as usize] + skin_m;
                            if d.norm_squared() < cut * cut {
                                row.push(j);
                            }
                        }
                    }
                }
            }
            row.sort_unstable();
            row
        })
        .collect()
}

impl NeighbourList {
    /// Rebuilds the list for `pos`/`radius`, carrying the springs over from `from_contacts`
    /// (pairs sorted by (i, j)) when given, else from this list's previous pairs; old pairs not
    /// in the new list are not touching and are dropped.
    #[allow(clippy::too_many_arguments)]
    pub fn build(
        &mut self,
        pos: &[Vector3<f64>],
        radius: &[f64],
        mass: &[f64],
        walls: &[Wall],
        size_m: [f64; 3],
        periodic: [bool; 3],
        skin_m: f64,
        from: SpringSource<'_>,
    ) {
        let rows = candidate_rows(pos, radius, size_m, periodic, skin_m);
        let n_pairs: usize = rows.iter().map(|r| r.len()).sum();
        // Old springs, merged by (i, j).
        let old_pairs = std::mem::take(&mut self.pi);
        let old_pj = std::mem::take(&mut self.pj);
        let old_spring = std::mem::take(&mut self.spring);
        self.pi = Vec::with_capacity(n_pairs);
        self.pj = Vec::with_capacity(n_pairs);
        self.spring = Vec::with_capacity(n_pairs);
        for (i, row) in rows.iter().enumerate() {
            for &j in row {
                self.pi.push(i as u32);
                self.pj.push(j);
            }
        }
        self.spring.resize(n_pairs, Vector3::zeros());
        // Source of springs: the previous list if it exists, else the checkpointed contacts.
        match from {
            SpringSource::Contacts(old, _, _) => merge_springs(
                &self.pi,
                &self.pj,
                &mut self.spring,
                old.iter().map(|c| (c.i, c.j, c.spring_m)),
            ),
            SpringSource::Previous => merge_springs(
                &self.pi,
                &self.pj,
                &mut self.spring,
                old_pairs
                    .iter()
                    .zip(&old_pj)
                    .zip(&old_spring)
                    .map(|((&a, &b), s)| (a, b, *s)),
            ),
        }
        // Every pair starts as "touching" so that the first pair pass clears the spring of a
        // carried-over pair that no longer touches (the pass clears on the touching -> not
        // touching transition only).
        self.active.clear();
        self.active.resize(n_pairs, true);
        self.out.clear();
        self.out.resize(n_pairs, PairOut::default());
        self.touching.clear();
        self.touching.resize(n_pairs, 0);
        self.stat.clear();
        self.stat
            .extend(self.pi.iter().zip(&self.pj).map(|(&i, &j)| {
                let (i, j) = (i as usize, j as usize);
                let (ri, rj, mi, mj) = (radius[i], radius[j], mass[i], mass[j]);
                PairStatic {
                    r_eff_m: ri * rj / (ri + rj),
                    m_eff_kg: mi * mj / (mi + mj),
                }
            }));
        self.cut2.clear();
        self.cut2
            .extend(self.pi.iter().zip(&self.pj).map(|(&i, &j)| {
                let sum = radius[i as usize] + radius[j as usize];
                sum * sum
            }));
        self.build_walls(pos, radius, walls, skin_m, &from);
        self.index_chunks(&rows);
        self.pos_at_build.clear();
        self.pos_at_build.extend_from_slice(pos);
        self.builds += 1;
    }

    /// The pair ranges of the particle chunks, their touch counters and the cross CSR (for
    /// each particle, the pairs with a partner in an earlier chunk), from the sorted rows.
    fn index_chunks(&mut self, rows: &[Vec<u32>]) {
        let n = rows.len();
        // Pair ranges of the particle chunks (pairs are sorted by i).
        let n_chunks = n.div_ceil(PARTICLE_CHUNK);
        self.chunk_pair_start.clear();
        self.chunk_pair_start.push(0);
        let mut acc = 0u32;
        for c in 0..n_chunks {
            let end = ((c + 1) * PARTICLE_CHUNK).min(n);
            for row in &rows[c * PARTICLE_CHUNK..end] {
                acc += row.len() as u32;
            }
            self.chunk_pair_start.push(acc);
        }
        self.touch_count.clear();
        self.touch_count.resize(n_chunks, 0);
        // Cross CSR: for each p, the pairs (i, p) with i in an earlier chunk, in pair order
        // (ascending i).
        let mut n_cross = vec![0u32; n];
        for (&i, &j) in self.pi.iter().zip(&self.pj) {
            if (i as usize) / PARTICLE_CHUNK != (j as usize) / PARTICLE_CHUNK {
                n_cross[j as usize] += 1;
            }
        }
        self.cross_start.clear();
        self.cross_start.resize(n + 1, 0);
        for (p, &c) in n_cross.iter().enumerate() {
            self.cross_start[p + 1] = self.cross_start[p] + c;
        }
        self.cross_pair.clear();
        self.cross_pair.resize(self.cross_start[n] as usize, 0);
        let mut fill: Vec<u32> = self.cross_start[..n].to_vec();
        for (k, (&i, &j)) in self.pi.iter().zip(&self.pj).enumerate() {
            if (i as usize) / PARTICLE_CHUNK != (j as usize) / PARTICLE_CHUNK {
                let slot = &mut fill[j as usize];
                self.cross_pair[*slot as usize] = k as u32;
                *slot += 1;
            }
        }
    }

    /// Lists the (particle, wall) candidates and carries their springs over.
    fn build_walls(
        &mut self,
        pos: &[Vector3<f64>],
        radius: &[f64],
        walls: &[Wall],
        skin_m: f64,
        from: &SpringSource<'_>,
    ) {
        let n = pos.len();
        let old_p = std::mem::take(&mut self.wall_particle);
        let old_w = std::mem::take(&mut self.wall_index);
        let old_s = std::mem::take(&mut self.wall_spring);
        self.wall_row.clear();
        self.wall_row.push(0);
        for i in 0..n {
            for (w, wall) in walls.iter().enumerate() {
                let dist = (pos[i] - wall.point).dot(&wall.normal);
                if dist < radius[i] + skin_m {
                    self.wall_particle.push(i as u32);
                    self.wall_index.push(w as u32);
                }
            }
            self.wall_row.push(self.wall_particle.len() as u32);
        }
        let m = self.wall_particle.len();
        self.wall_spring.clear();
        self.wall_spring.resize(m, Vector3::zeros());
        match *from {
            SpringSource::Contacts(_, springs, stride) => {
                for k in 0..m {
                    let idx = self.wall_particle[k] as usize * stride + self.wall_index[k] as usize;
                    if let Some(s) = springs.get(idx) {
                        self.wall_spring[k] = *s;
                    }
                }
            }
            SpringSource::Previous => merge_springs(
                &self.wall_particle,
                &self.wall_index,
                &mut self.wall_spring,
                old_p
                    .iter()
                    .zip(&old_w)
                    .zip(&old_s)
                    .map(|((&a, &b), s)| (a, b, *s)),
            ),
        }
        self.wall_out.clear();
        self.wall_out.resize(m, WallOut::default());
        self.wall_planes.clear();
        self.wall_planes
            .extend(walls.iter().map(|w| (w.point, w.normal)));
    }

    /// Whether the walls' planes differ from those the list was built with.
    pub fn walls_changed(&self, walls: &[Wall]) -> bool {
        self.wall_planes.len() != walls.len()
            || self
                .wall_planes
                .iter()
                .zip(walls)
                .any(|(&(p, n), w)| p != w.point || n != w.normal)
    }

    /// Writes the candidates' springs into `springs` (`[particle * stride + wall]`, all other
    /// entries zeroed: they do not touch).
    pub fn export_walls(&self, springs: &mut [Vector3<f64>], stride: usize) {
        springs.fill(Vector3::zeros());
        for k in 0..self.wall_particle.len() {
            let idx = self.wall_particle[k] as usize * stride + self.wall_index[k] as usize;
            springs[idx] = self.wall_spring[k];
        }
    }

    /// Writes the touching pairs with their springs into `out` (cleared first).
    pub fn export(&self, out: &mut Vec<PairContact>) {
        out.clear();
        for k in 0..self.pi.len() {
            if self.active[k] {
                out.push(PairContact {
                    i: self.pi[k],
                    j: self.pj[k],
                    spring_m: self.spring[k],
                });
            }
        }
    }
}

/// Copies springs from `src` (sorted by (i, j)) into the matching pairs of (`pi`, `pj`).
fn merge_springs(
    pi: &[u32],
    pj: &[u32],
    spring: &mut [Vector3<f64>],
    src: impl Iterator<Item = (u32, u32, Vector3<f64>)>,
) {
    let mut k = 0usize;
    for (a, b, s) in src {
        while k < pi.len() && (pi[k], pj[k]) < (a, b) {
            k += 1;
        }
        if k < pi.len() && (pi[k], pj[k]) == (a, b) {
            spring[k] = s;
        }
    }
}
