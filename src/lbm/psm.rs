//! Partially saturated cells: the data through which the immersed moving boundary
//! (Noble & Torczynski 1998; paper eqs. 2.9-2.12) enters the fused fluid kernel.
//!
//! The coupling layer fills the inputs (which cells are covered, by which particle, with what
//! weight B and solid velocity u_s); the fluid kernel applies the modified collision of eq. 2.9
//! to exactly these cells and writes back, per covered cell, the two moments from which each
//! entry's momentum follows (`cell_moments`, [`PartialSolid::entry_momentum`]). Cells not
//! listed take the plain fluid path. All values are in lattice units. This struct is pure data:
//! lbm does not know what a particle is.
//!
//! The kernel reads only the per-cell sums `cell_b` and `cell_v` (the solid collision is linear
//! in u_s, so a cell's entries enter it only through B_n = sum B_e and V = sum B_e u_e), and
//! writes only per-cell outputs: one load and one store per covered cell, whatever its entry
//! count, in the order the kernel sweeps the cells.

/// Cells covered by particles, in CSR form (one cell may hold several entries, one per particle).
#[derive(Clone, Debug, Default)]
pub struct PartialSolid {
    /// Linear cell indices (x + nx*(y + ny*z)), strictly increasing.
    pub cells: Vec<u32>,
    /// `entry_start[k]..entry_start[k+1]` are the entries of `cells[k]`; length `cells.len() + 1`.
    pub entry_start: Vec<u32>,
    /// Which particle (an index meaningful to the coupling layer) each entry belongs to.
    pub entry_particle: Vec<u32>,
    /// B_p of eq. 2.10 for each entry; the sum over a cell's entries is at most 1.
    pub entry_b: Vec<f64>,
    /// Solid velocity u_s = v + omega x (x_cell - x_p) at the cell centre, lattice units.
    pub entry_us: Vec<[f64; 3]>,
    /// Per covered cell: B_n = the sum of its `entry_b`, added in entry order from 0
    /// ([`PartialSolid::sum_cells`]).
    pub cell_b: Vec<f64>,
    /// Per covered cell: V = the sum of B_e u_e over its entries, in entry order from 0.
    pub cell_v: Vec<[f64; 3]>,
    /// Output of each fluid step, per covered cell: (m, rho) with m = -2 j (j the cell's
    /// pre-collision first moment) and rho its density, such that the momentum the entry e's
    /// solid collision added to the fluid in that step (B_e sum_i Omega^s_i c_i, eq. 2.12
    /// before the sign) is B_e (m + rho u_e) ([`PartialSolid::entry_momentum`]). The force on
    /// the particle is minus that. Sized and written by the step.
    pub cell_moments: Vec<[f64; 4]>,
}

impl PartialSolid {
    /// Empty set: every cell takes the plain fluid path.
    pub fn new() -> Self {
        Self {
            entry_start: vec![0],
            ..Default::default()
        }
    }

    /// Remove every cell and entry, keeping the allocations (no allocation inside a time step).
    pub fn clear(&mut self) {
        self.cells.clear();
        self.entry_start.clear();
        self.entry_start.push(0);
        self.entry_particle.clear();
        self.entry_b.clear();
        self.entry_us.clear();
        self.cell_b.clear();
        self.cell_v.clear();
        self.cell_moments.clear();
    }

    /// Fill `cell_b` and `cell_v` from the entries (for a set built entry by entry; the
    /// coupling's build writes them itself, with the same sums in the same order).
    pub fn sum_cells(&mut self) {
        self.cell_b.clear();
        self.cell_v.clear();
        for k in 0..self.cells.len() {
            let (mut bt, mut v) = (0.0f64, [0.0f64; 3]);
            for e in self.entries(k) {
                let (b, u) = (self.entry_b[e], self.entry_us[e]);
                bt += b;
                for a in 0..3 {
                    v[a] += b * u[a];
                }
            }
            self.cell_b.push(bt);
            self.cell_v.push(v);
        }
    }

    /// The momentum entry `e` of covered cell `k` added to the fluid in the last step:
    /// B_e (m + rho u_e) from the cell's `cell_moments`.
    #[inline]
    pub fn entry_momentum(&self, k: usize, e: usize) -> [f64; 3] {
        let [m0, m1, m2, rho] = self.cell_moments[k];
        let (b, u) = (self.entry_b[e], self.entry_us[e]);
        [
            b * (m0 + rho * u[0]),
            b * (m1 + rho * u[1]),
            b * (m2 + rho * u[2]),
        ]
    }

    /// Every entry's momentum of the last step, in entry order (`entry_momentum`).
    pub fn entry_momenta(&self) -> impl Iterator<Item = [f64; 3]> + '_ {
        (0..self.cells.len())
            .flat_map(move |k| self.entries(k).map(move |e| self.entry_momentum(k, e)))
    }

    /// Number of covered cells.
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// True when no cell is covered.
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// Entries of the k-th covered cell.
    pub fn entries(&self, k: usize) -> std::ops::Range<usize> {
        self.entry_start[k] as usize..self.entry_start[k + 1] as usize
    }
}
