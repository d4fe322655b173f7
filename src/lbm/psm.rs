//! Partially saturated cells: the data through which the immersed moving boundary
//! (Noble & Torczynski 1998; paper eqs. 2.9-2.12) enters the fused fluid kernel.
//!
//! The coupling layer fills the inputs (which cells are covered, by which particle, with what
//! weight B and solid velocity u_s); the fluid kernel applies the modified collision of eq. 2.9
//! to exactly these cells and writes back, per entry, the momentum that entry's solid
//! collision added to the fluid. Cells not listed take the plain fluid path. All values are in
//! lattice units. This struct is pure data: lbm does not know what a particle is.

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
    /// Output of each fluid step: B_p * sum_i Omega^s_i c_i for the entry (eq. 2.12 before the
    /// sign), i.e. the momentum the entry's solid collision added to the fluid in that step:
    /// B_p (rho u_s - j), j the cell's pre-collision first moment. Sized, not cleared, by the
    /// coupling's build; every entry is written by the step.
    /// The force on the particle is minus this.
    pub entry_momentum: Vec<[f64; 3]>,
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
        self.entry_momentum.clear();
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
