//! The fused stream + collide pass (AA pattern) and the per-cell collision arithmetic.
//!
//! Every step is written as: for each cell x and direction i, *load* the pre-collision
//! population f_i(x) from a location `loc(x, i)` (plus a constant for moving walls), collide,
//! and *store* the post-collision population of the opposite direction, f_{-i}(x) (plus the
//! same constant), back to `loc(x, i)`. With
//! - even steps: `loc(x, i) = (x, slot i)` (local: the post-collision f_{-i} goes to slot i),
//! - odd steps: `loc(x, i) = (x - c_i, slot -i)`, or `(x, slot i)` with constant
//!   `6 w_i c_i . u_wall` when x - c_i is behind a wall or inside a solid cell (halfway
//!   bounce-back with a moving wall, Ladd 1994; Krüger et al. 2017 eq. 5.27),
//!
//! this is the AA pattern (Bailey et al. 2009): each cell reads and writes the same 19
//! locations, and the location sets of different cells are disjoint, so the update is in place
//! and race-free for any partition of the cells among threads. Rows of x are processed in chunks
//! of [`CH`] cells: the 19 contiguous source runs are copied into a small buffer, collided there
//! (the loop over the chunk vectorises; no aliasing), and copied back. Row-level descriptors take
//! care of y/z walls and wrap-around for free; only the two x-end cells of a row and the rows
//! next to fixed obstacles go through the table-driven per-cell path [`Geom::link`].

// Index loops over directions and axes read like the equations they implement.
#![allow(clippy::needless_range_loop)]

use super::lattice::{C, CF, OPP, Q, W};
use super::psm::PartialSolid;
use super::FluidParams;
use rayon::prelude::*;
use std::ops::{Add, Div, Mul, Sub};

/// Cells per chunk of a row (buffer of Q x CH values on the stack).
pub(crate) const CH: usize = 32;

/// The arithmetic the kernel needs from f32 and f64.
pub(crate) trait Real:
    Copy
    + Send
    + Sync
    + Default
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + 'static
{
    fn from_f64(v: f64) -> Self;
    fn to_f64(self) -> f64;
}

impl Real for f32 {
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
}

impl Real for f64 {
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
}

/// Geometry of the lattice plus the per-face bounce-back constants of one step.
pub(crate) struct Geom<'a> {
    pub n: [usize; 3],
    pub periodic: [bool; 3],
    pub ncell: usize,
    /// `face_k[axis][side][i]` = 6 w_i c_i . u_face (tangential part), the moving-wall term.
    pub face_k: [[[f64; Q]; 2]; 3],
    pub solid: Option<&'a [bool]>,
}

impl<'a> Geom<'a> {
    pub fn new(
        n: [usize; 3],
        periodic: [bool; 3],
        face_velocity: &[[[f64; 3]; 2]; 3],
        solid: Option<&'a [bool]>,
    ) -> Self {
        let mut face_k = [[[0.0; Q]; 2]; 3];
        for a in 0..3 {
            if periodic[a] {
                continue;
            }
            for s in 0..2 {
                let mut u = face_velocity[a][s];
                u[a] = 0.0; // tangential only
                for i in 0..Q {
                    let cu = CF[i][0] * u[0] + CF[i][1] * u[1] + CF[i][2] * u[2];
                    face_k[a][s][i] = 6.0 * W[i] * cu;
                }
            }
        }
        Self {
            n,
            periodic,
            ncell: n[0] * n[1] * n[2],
            face_k,
            solid,
        }
    }

    /// Odd-step location of the pre-collision f_i(x, y, z): (index into the lattice, constant
    /// to add). A link that crosses several walls (an edge or corner) adds every crossed face's
    /// moving-wall term.
    #[inline]
    pub fn link(&self, x: usize, y: usize, z: usize, i: usize) -> (usize, f64) {
        let p = [x, y, z];
        let mut s = [0usize; 3];
        let mut crossed = false;
        let mut k = 0.0;
        for a in 0..3 {
            let v = p[a] as i64 - C[i][a] as i64;
            let na = self.n[a] as i64;
            if v < 0 {
                if self.periodic[a] {
                    s[a] = (v + na) as usize;
                } else {
                    crossed = true;
                    k += self.face_k[a][0][i];
                }
            } else if v >= na {
                if self.periodic[a] {
                    s[a] = (v - na) as usize;
                } else {
                    crossed = true;
                    k += self.face_k[a][1][i];
                }
            } else {
                s[a] = v as usize;
            }
        }
        let own = x + self.n[0] * (y + self.n[1] * z);
        if crossed {
            return (i * self.ncell + own, k);
        }
        let src = s[0] + self.n[0] * (s[1] + self.n[1] * s[2]);
        if let Some(solid) = self.solid {
            if solid[src] {
                return (i * self.ncell + own, 0.0);
            }
        }
        (OPP[i] * self.ncell + src, 0.0)
    }

    /// Location of f_i for the given parity.
    #[inline]
    pub fn loc(&self, odd: bool, cell: usize, i: usize) -> (usize, f64) {
        if odd {
            let r = cell / self.n[0];
            self.link(cell % self.n[0], r % self.n[1], r / self.n[1], i)
        } else {
            (i * self.ncell + cell, 0.0)
        }
    }

    /// Row descriptors for the bulk path: element x of direction i is at `base + x + shift`,
    /// valid for x in `lo..hi`; the other x go through [`Geom::link`].
    fn row_desc(&self, odd: bool, row: usize) -> [Desc; Q] {
        let nx = self.n[0];
        let (ny, nz) = (self.n[1], self.n[2]);
        let (y, z) = (row % ny, row / ny);
        std::array::from_fn(|i| {
            if !odd {
                return Desc {
                    bounce: false,
                    base: i * self.ncell + row * nx,
                    shift: 0,
                    lo: 0,
                    hi: nx,
                    k: 0.0,
                };
            }
            let cx = C[i][0] as isize;
            let lo = cx.max(0) as usize;
            let hi = (nx as isize + cx.min(0)) as usize;
            let mut crossed = false;
            let mut k = 0.0;
            let mut s = [0usize; 2];
            for (j, (p, na)) in [(y, ny), (z, nz)].into_iter().enumerate() {
                let a = j + 1;
                let v = p as i64 - C[i][a] as i64;
                if v < 0 {
                    if self.periodic[a] {
                        s[j] = (v + na as i64) as usize;
                    } else {
                        crossed = true;
                        k += self.face_k[a][0][i];
                    }
                } else if v >= na as i64 {
                    if self.periodic[a] {
                        s[j] = (v - na as i64) as usize;
                    } else {
                        crossed = true;
                        k += self.face_k[a][1][i];
                    }
                } else {
                    s[j] = v as usize;
                }
            }
            if crossed {
                Desc {
                    bounce: true,
                    base: i * self.ncell + row * nx,
                    shift: 0,
                    lo,
                    hi,
                    k,
                }
            } else {
                let src_row = s[0] + ny * s[1];
                Desc {
                    bounce: false,
                    base: OPP[i] * self.ncell + src_row * nx,
                    shift: -cx,
                    lo,
                    hi,
                    k: 0.0,
                }
            }
        })
    }
}

impl Geom<'_> {
    /// Odd-step locations of the x-end links of a bulk row: `[side][m]` for direction
    /// `X_DIRS[side][m]` of cell x = 0 (side 0) or x = nx - 1 (side 1). Same result as
    /// [`Geom::link`] for rows without obstacles, from the row descriptors.
    fn edge_locs(&self, desc: &[Desc; Q], row: usize) -> [[(usize, f64); 5]; 2] {
        let nx = self.n[0];
        std::array::from_fn(|side| {
            let x = if side == 0 { 0 } else { nx - 1 };
            std::array::from_fn(|m| {
                let i = X_DIRS[side][m];
                let d = &desc[i];
                let own = i * self.ncell + row * nx + x;
                let kx = if self.periodic[0] {
                    0.0
                } else {
                    self.face_k[0][side][i]
                };
                if d.bounce {
                    (own, kx + d.k)
                } else if self.periodic[0] {
                    let sx = if side == 0 { nx - 1 } else { 0 };
                    (d.base + sx, 0.0)
                } else {
                    (own, kx)
                }
            })
        })
    }
}

#[derive(Clone, Copy)]
struct Desc {
    bounce: bool,
    base: usize,
    shift: isize,
    lo: usize,
    hi: usize,
    k: f64,
}

/// Collision constants in the working precision.
#[derive(Clone, Copy)]
pub(crate) struct Consts<T> {
    op: T,
    om: T,
    ap: T,
    am: T,
    f: [T; 3],
    hf: [T; 3],
    force: bool,
}

impl<T: Real> Consts<T> {
    pub fn new(params: &FluidParams) -> Self {
        let (op, om) = params.omegas();
        let f = params.body_force;
        Self {
            op: T::from_f64(op),
            om: T::from_f64(om),
            ap: T::from_f64(1.0 - 0.5 * op),
            am: T::from_f64(1.0 - 0.5 * om),
            f: f.map(T::from_f64),
            hf: f.map(|v| T::from_f64(0.5 * v)),
            force: f != [0.0; 3],
        }
    }
}

/// c_i . v for the first member of each of the 9 opposite pairs (directions 1, 3, ..., 17).
#[inline(always)]
fn pair_dots<T: Real>(x: T, y: T, z: T) -> [T; 9] {
    [x, y, z, x + y, x - y, x + z, x - z, y + z, y - z]
}

/// What the plain collision of one cell leaves for the solid collision to reuse.
struct Moments<T> {
    rho: T,
    /// First moment sum_i c_i g_i of the pre-collision populations (no force correction).
    j: [T; 3],
}

/// TRT collision with Guo forcing of one cell, in shifted populations g_i = f_i - w_i.
/// BGK is the case omega- = omega+. Equilibrium: Krüger et al. 2017 eq. 3.54; forcing:
/// Guo, Zheng & Shi (2002), S_i = (1 - omega/2) w_i [3 (c_i - u) + 9 (c_i.u) c_i] . F, split
/// into its even part (relaxed with omega+) and odd part (omega-) as in Seta (2013).
#[inline(always)]
fn collide_cell<T: Real, const FORCE: bool>(g: &[T; Q], k: &Consts<T>) -> ([T; Q], Moments<T>) {
    let c15 = T::from_f64(1.5);
    let c3 = T::from_f64(3.0);
    let c45 = T::from_f64(4.5);
    let c9 = T::from_f64(9.0);
    let half = T::from_f64(0.5);
    let one = T::from_f64(1.0);
    let w0 = T::from_f64(W[0]);
    let w1 = T::from_f64(W[1]);
    let w2 = T::from_f64(W[7]);

    let mut drho = g[0];
    for v in g.iter().skip(1) {
        drho = drho + *v;
    }
    let jx = (g[1] - g[2]) + (g[7] - g[8]) + (g[9] - g[10]) + (g[11] - g[12]) + (g[13] - g[14]);
    let jy = (g[3] - g[4]) + (g[7] - g[8]) + (g[10] - g[9]) + (g[15] - g[16]) + (g[17] - g[18]);
    let jz = (g[5] - g[6]) + (g[11] - g[12]) + (g[14] - g[13]) + (g[15] - g[16]) + (g[18] - g[17]);
    let rho = one + drho;
    let inv = one / rho;
    let ux = (jx + k.hf[0]) * inv;
    let uy = (jy + k.hf[1]) * inv;
    let uz = (jz + k.hf[2]) * inv;
    let uu = ux * ux + uy * uy + uz * uz;
    let uf = ux * k.f[0] + uy * k.f[1] + uz * k.f[2];
    let cu = pair_dots(ux, uy, uz);
    let cf = pair_dots(k.f[0], k.f[1], k.f[2]);

    let mut out = [T::default(); Q];
    let eq0 = w0 * (drho - rho * c15 * uu);
    out[0] = g[0] - k.op * (g[0] - eq0);
    if FORCE {
        out[0] = out[0] - k.ap * w0 * c3 * uf;
    }
    let mut eqp = [T::default(); 9];
    let mut eqm = [T::default(); 9];
    for p in 0..9 {
        let i = 2 * p + 1;
        let w = if p < 3 { w1 } else { w2 };
        let (gi, go) = (g[i], g[i + 1]);
        eqp[p] = w * (drho + rho * (c45 * cu[p] * cu[p] - c15 * uu));
        eqm[p] = w * rho * c3 * cu[p];
        let gp = (gi + go) * half;
        let gm = (gi - go) * half;
        let mut dp = T::default() - k.op * (gp - eqp[p]);
        let mut dm = T::default() - k.om * (gm - eqm[p]);
        if FORCE {
            dp = dp + k.ap * w * (c9 * cu[p] * cf[p] - c3 * uf);
            dm = dm + k.am * w * c3 * cf[p];
        }
        out[i] = gi + dp + dm;
        out[i + 1] = go + dp - dm;
    }
    let m = Moments {
        rho,
        j: [jx, jy, jz],
    };
    (out, m)
}

/// The partially saturated cell of paper eq. 2.9 (Noble & Torczynski 1998) on top of the
/// plain update `out` = f^fluid of [`collide_cell`]:
/// f_i^out = f_i + (1 - B_tot) (f_i^fluid - f_i) + sum_e B_e Omega_i^s(u_e), with the solid
/// collision of each entry the odd (antisymmetric) part of the paper's eq. 2.11,
/// Omega_i^s(u_e) = f_{-i} - f_i + 3 w_i c_i . (j + rho u_e),
/// i.e. eq. 2.11 with both equilibria cut to their linear terms, f^eq_i = w_i (rho + 3 c_i . m)
/// at momentum m = j (the populations' own, so the forcing's half step does not leak into the
/// solid) and m = rho u_e. Its moments: mass 0, momentum rho u_e - j (as eq. 2.11: a cell with
/// B = 1 leaves with momentum rho u_s), and it does not touch the even part.
/// Evaluated as f_i^fluid + B_tot (f_{-i} - f_i^fluid) + 3 w_i c_i . (B_tot j + rho V),
/// V = sum_e B_e u_e, so the forcing is scaled by 1 - B_tot and a column with B = 0 gets the
/// plain update (up to the sign of a zero).
///
/// Why not eq. 2.11 as printed: its even part, the quadratic terms
/// w_i rho (9/2 ((c_i.u_s)^2 - (c_i.u)^2) - 3/2 (u_s^2 - u^2)), moves mass between directions
/// wherever the fluid velocity u of a covered cell differs from u_s. In a fixed sphere in a
/// steadily driven flow that fed mass into the B = 1 cells at a constant rate, quadratic in the
/// flow speed and without bound (measured: `tests/coupling_mass.rs`). With the odd part only,
/// the even part of a wholly covered cell is bounced back unchanged, and the fluid a solid
/// encloses keeps its mass. (The full bounce-back with the moving-wall term, f_{-i} - f_i +
/// 6 w_i rho c_i . u_s, also keeps the mass but reflects the momentum instead of relaxing it:
/// the enclosed fluid of a spinning sphere then oscillates and the torque is wrong.) Drag and
/// torque are as with eq. 2.11 to within 0.5% (d = 8, chi = 0.5; docs/accuracy.md).
#[inline(always)]
fn psm_correct<T: Real>(g: &[T; Q], out: &mut [T; Q], m: &Moments<T>, b: T, v: [T; 3]) {
    let c3 = T::from_f64(3.0);
    let w1 = T::from_f64(W[1]);
    let w2 = T::from_f64(W[7]);
    let rho = m.rho;
    // b j + rho V, the momentum the odd part is turned towards.
    let q = [0, 1, 2].map(|a| b * m.j[a] + rho * v[a]);
    let cv = pair_dots(q[0], q[1], q[2]);
    // In shifted populations f_{-i} - f_i^fluid = g_{-i} - out_i (w_i = w_{-i}).
    out[0] = out[0] + b * (g[0] - out[0]);
    for p in 0..9 {
        let i = 2 * p + 1;
        let w = if p < 3 { w1 } else { w2 };
        let sm = w * c3 * cv[p];
        let (oi, oo) = (out[i], out[i + 1]);
        out[i] = oi + b * (g[i + 1] - oi) + sm;
        out[i + 1] = oo + b * (g[i] - oo) - sm;
    }
}

/// Per-column inputs and outputs of the partially saturated cells of one chunk (columns that
/// no particle covers hold zeros and come out as plain fluid cells).
///
/// A cell's entries e (weight B_e, solid velocity u_e) enter the solid collision only through
/// B_tot = sum B_e and V = sum B_e u_e, because Omega^s is linear in u_e.
struct PsmCols<T> {
    b: [T; CH],
    v: [[T; CH]; 3],
    /// Output: -2 j (j = sum_i c_i g_i), the cell's part of every entry's momentum.
    jm: [[T; CH]; 3],
    /// Output: rho.
    rho: [T; CH],
}

impl<T: Real> PsmCols<T> {
    fn new() -> Self {
        Self {
            b: [T::default(); CH],
            v: [[T::default(); CH]; 3],
            jm: [[T::default(); CH]; 3],
            rho: [T::default(); CH],
        }
    }
}

#[inline(always)]
fn collide_chunk<T: Real, const FORCE: bool>(buf: &mut [[T; CH]; Q], k: &Consts<T>) {
    for c in 0..CH {
        let g: [T; Q] = std::array::from_fn(|i| buf[i][c]);
        let (out, _) = collide_cell::<T, FORCE>(&g, k);
        for i in 0..Q {
            buf[i][c] = out[i];
        }
    }
}

/// [`collide_chunk`] with the partially saturated cells of `pc`: every column goes through
/// the same arithmetic (uncovered ones with B = 0), so the loop vectorises.
#[inline(always)]
fn collide_chunk_psm<T: Real, const FORCE: bool>(
    buf: &mut [[T; CH]; Q],
    k: &Consts<T>,
    pc: &mut PsmCols<T>,
) {
    for c in 0..CH {
        let g: [T; Q] = std::array::from_fn(|i| buf[i][c]);
        let (mut out, m) = collide_cell::<T, FORCE>(&g, k);
        let v = [pc.v[0][c], pc.v[1][c], pc.v[2][c]];
        psm_correct(&g, &mut out, &m, pc.b[c], v);
        for a in 0..3 {
            pc.jm[a][c] = T::default() - m.j[a];
        }
        pc.rho[c] = m.rho;
        for i in 0..Q {
            buf[i][c] = out[i];
        }
    }
}

/// [`collide_chunk`] reading the pre-collision populations straight from the lattice
/// (`src[i]` points at CH consecutive values of direction i) and writing the post-collision
/// ones to `buf`, which cannot alias the lattice.
///
/// # Safety
/// Each `src[i]` must be valid for CH reads.
#[inline(always)]
unsafe fn collide_direct<T: Real, const FORCE: bool>(
    src: &[*const T; Q],
    buf: &mut [[T; CH]; Q],
    k: &Consts<T>,
) {
    for c in 0..CH {
        let g: [T; Q] = std::array::from_fn(|i| unsafe { *src[i].add(c) });
        let (out, _) = collide_cell::<T, FORCE>(&g, k);
        for i in 0..Q {
            buf[i][c] = out[i];
        }
    }
}

/// Copy `n` values; full chunks take a fixed-size copy the compiler inlines as vector moves.
///
/// # Safety
/// Both ranges valid for `n` values and disjoint.
#[inline(always)]
unsafe fn copy_run<T: Copy>(src: *const T, dst: *mut T, n: usize) {
    if n == CH {
        std::ptr::write_unaligned(
            dst as *mut [T; CH],
            std::ptr::read_unaligned(src as *const [T; CH]),
        );
    } else {
        std::ptr::copy_nonoverlapping(src, dst, n);
    }
}

/// Raw pointer shared across the rayon workers; see the module doc for why the accesses are
/// disjoint.
#[derive(Clone, Copy)]
struct SyncPtr<T>(*mut T);
impl<T> SyncPtr<T> {
    #[inline(always)]
    fn get(&self) -> *mut T {
        self.0
    }
}
unsafe impl<T> Send for SyncPtr<T> {}
unsafe impl<T> Sync for SyncPtr<T> {}

/// One fused stream + collide step over the whole lattice.
pub(crate) fn step<T: Real>(
    data: &mut [T],
    geom: &Geom<'_>,
    slow_rows: &[bool],
    odd: bool,
    params: &FluidParams,
    psm: &mut PartialSolid,
) {
    let [_, ny, nz] = geom.n;
    assert_eq!(data.len(), Q * geom.ncell);
    let rows = ny * nz;
    let n_entries = *psm.entry_start.last().unwrap_or(&0) as usize;
    psm.entry_momentum.resize(n_entries, [0.0; 3]);
    assert!(psm.entry_b.len() >= n_entries && psm.entry_us.len() >= n_entries);
    assert_eq!(psm.entry_start.len(), psm.cells.len() + 1);
    if let Some(&last) = psm.cells.last() {
        assert!(
            (last as usize) < geom.ncell,
            "PartialSolid cell out of range"
        );
    }
    assert!(
        psm.cells.windows(2).all(|w| w[0] < w[1]),
        "PartialSolid cells must be strictly increasing"
    );
    let consts = Consts::<T>::new(params);
    let ptr = SyncPtr(data.as_mut_ptr());
    let mom_ptr = SyncPtr(psm.entry_momentum.as_mut_ptr());
    let psm_ref: &PartialSolid = psm;
    let n_blocks = rows.min(8 * rayon::current_num_threads()).max(1);
    let ctx = Ctx {
        ptr,
        mom_ptr,
        geom,
        slow_rows,
        odd,
        consts,
        psm: psm_ref,
        rows,
        n_blocks,
    };
    let level = simd_level();
    (0..n_blocks).into_par_iter().for_each(|b| {
        if level == 2 {
            // SAFETY: the CPU supports AVX-512F (checked at run time).
            #[cfg(target_arch = "x86_64")]
            unsafe {
                run_block_avx512(&ctx, b)
            }
        } else if level == 1 {
            // SAFETY: the CPU supports AVX2 (checked at run time).
            #[cfg(target_arch = "x86_64")]
            unsafe {
                run_block_avx2(&ctx, b)
            }
        } else {
            run_block(&ctx, b)
        }
    });
}

/// Everything one block of rows needs.
struct Ctx<'a, T> {
    ptr: SyncPtr<T>,
    mom_ptr: SyncPtr<[f64; 3]>,
    geom: &'a Geom<'a>,
    slow_rows: &'a [bool],
    odd: bool,
    consts: Consts<T>,
    psm: &'a PartialSolid,
    rows: usize,
    n_blocks: usize,
}

// SAFETY: the raw pointers are only used for disjoint accesses (module doc).
unsafe impl<T: Send> Sync for Ctx<'_, T> {}

/// 2 with AVX-512F, 1 with AVX2, 0 otherwise. Vector width changes no result (no FMA
/// contraction, IEEE division), so every level gives bitwise the same lattice.
fn simd_level() -> u8 {
    #[cfg(test)]
    {
        let forced = tests::FORCE_LEVEL.load(std::sync::atomic::Ordering::Relaxed);
        if forced != u8::MAX {
            return forced;
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            2
        } else if std::is_x86_feature_detected!("avx2") {
            1
        } else {
            0
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        0
    }
}

#[cfg(test)]
fn simd_level_detected() -> u8 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            return 2;
        }
        if std::is_x86_feature_detected!("avx2") {
            return 1;
        }
    }
    0
}

/// [`run_block`] compiled for AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn run_block_avx512<T: Real>(ctx: &Ctx<'_, T>, b: usize) {
    run_block(ctx, b)
}

/// [`run_block`] compiled for AVX2 (wider vectors; no FMA, so results are bitwise those of
/// the baseline build).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn run_block_avx2<T: Real>(ctx: &Ctx<'_, T>, b: usize) {
    run_block(ctx, b)
}

/// Stream + collide the rows of block `b`.
#[inline(always)]
fn run_block<T: Real>(ctx: &Ctx<'_, T>, b: usize) {
    let Ctx {
        ptr,
        mom_ptr,
        geom,
        slow_rows,
        odd,
        ref consts,
        psm: psm_ref,
        rows,
        n_blocks,
    } = *ctx;
    let nx = geom.n[0];
    let r0 = rows * b / n_blocks;
    let r1 = rows * (b + 1) / n_blocks;
    let mut cursor = psm_ref.cells.partition_point(|&c| (c as usize) < r0 * nx);
    let mut buf = [[T::default(); CH]; Q];
    let mut pc = PsmCols::<T>::new();
    for row in r0..r1 {
        let slow = !slow_rows.is_empty() && slow_rows[row];
        let desc = geom.row_desc(odd, row);
        let edges = if odd && !slow {
            geom.edge_locs(&desc, row)
        } else {
            [[(0, 0.0); 5]; 2]
        };
        let any_k = desc.iter().any(|d| d.k != 0.0);
        let mut x0 = 0;
        while x0 < nx {
            let len = CH.min(nx - x0);
            let cell0 = row * nx + x0;
            let no_psm_here =
                cursor >= psm_ref.cells.len() || psm_ref.cells[cursor] as usize >= cell0 + len;
            if !slow && !any_k && len == CH && x0 > 0 && x0 + len < nx && no_psm_here {
                // ---- interior chunk: collide straight from the 19 source runs ----
                // SAFETY: 0 < x0 and x0 + CH < nx, so every run base + x + shift lies in this
                // row's source rows (lo <= 1, hi >= nx - 1).
                let src: [*const T; Q] = std::array::from_fn(|i| unsafe {
                    ptr.get()
                        .add((desc[i].base as isize + x0 as isize + desc[i].shift) as usize)
                        as *const T
                });
                unsafe {
                    if consts.force {
                        collide_direct::<T, true>(&src, &mut buf, consts);
                    } else {
                        collide_direct::<T, false>(&src, &mut buf, consts);
                    }
                    for i in 0..Q {
                        let dst = src[i] as *mut T;
                        copy_run(buf[OPP[i]].as_ptr(), dst, CH);
                    }
                }
                x0 += len;
                continue;
            }
            // ---- load ----
            // SAFETY: every index is inside the lattice (lo/hi clip the runs; link and
            // loc return in-range cells) and belongs to this chunk's cells only.
            unsafe {
                if slow {
                    let solid = geom.solid.expect("slow rows exist only with obstacles");
                    for c in 0..len {
                        if solid[cell0 + c] {
                            continue;
                        }
                        for i in 0..Q {
                            let (idx, k) = geom.loc(odd, cell0 + c, i);
                            buf[i][c] = T::from_f64((*ptr.get().add(idx)).to_f64() + k);
                        }
                    }
                } else {
                    for i in 0..Q {
                        let d = &desc[i];
                        let lo = d.lo.max(x0);
                        let hi = d.hi.min(x0 + len);
                        if lo < hi {
                            let src = ptr
                                .0
                                .add((d.base as isize + lo as isize + d.shift) as usize);
                            let dst = &mut buf[i][lo - x0..hi - x0];
                            copy_run(src, dst.as_mut_ptr(), hi - lo);
                            if d.k != 0.0 {
                                let kt = T::from_f64(d.k);
                                for v in dst.iter_mut() {
                                    *v = *v + kt;
                                }
                            }
                        }
                    }
                    if odd {
                        for (x, side) in edge_columns(x0, len, nx) {
                            for (m, &i) in X_DIRS[side].iter().enumerate() {
                                let (idx, k) = edges[side][m];
                                buf[i][x - x0] = T::from_f64((*ptr.get().add(idx)).to_f64() + k);
                            }
                        }
                    }
                }
            }
            // ---- partially saturated cells: B_tot and V per column (see `PsmCols`) ----
            let psm_first = cursor;
            while cursor < psm_ref.cells.len() && (psm_ref.cells[cursor] as usize) < cell0 + len {
                let col = psm_ref.cells[cursor] as usize - cell0;
                let (mut bt, mut v) = (0.0f64, [0.0f64; 3]);
                for e in psm_ref.entries(cursor) {
                    let (b, u) = (psm_ref.entry_b[e], psm_ref.entry_us[e]);
                    bt += b;
                    for a in 0..3 {
                        v[a] += b * u[a];
                    }
                }
                pc.b[col] = T::from_f64(bt);
                for a in 0..3 {
                    pc.v[a][col] = T::from_f64(v[a]);
                }
                cursor += 1;
            }
            // ---- collide ----
            match (consts.force, cursor > psm_first) {
                (true, false) => collide_chunk::<T, true>(&mut buf, consts),
                (false, false) => collide_chunk::<T, false>(&mut buf, consts),
                (true, true) => collide_chunk_psm::<T, true>(&mut buf, consts, &mut pc),
                (false, true) => collide_chunk_psm::<T, false>(&mut buf, consts, &mut pc),
            }
            // ---- per-entry momentum B_e sum_i Omega_i^s c_i = B_e (-2 j + 2 rho u_e) ----
            // (the first moment of the bounce-back solid collision of `psm_correct`).
            for kcell in psm_first..cursor {
                let col = psm_ref.cells[kcell] as usize - cell0;
                let jm = [0, 1, 2].map(|a| pc.jm[a][col].to_f64());
                let rho = pc.rho[col].to_f64();
                let e = psm_ref.entries(kcell);
                // SAFETY: entry ranges of distinct cells are disjoint.
                let mom =
                    unsafe { std::slice::from_raw_parts_mut(mom_ptr.get().add(e.start), e.len()) };
                for (m, ei) in mom.iter_mut().zip(e) {
                    let (b, u) = (psm_ref.entry_b[ei], psm_ref.entry_us[ei]);
                    *m = [0, 1, 2].map(|a| b * (jm[a] + rho * u[a]));
                }
                // Leave the columns empty for the next chunk.
                pc.b[col] = T::default();
                for a in 0..3 {
                    pc.v[a][col] = T::default();
                }
            }
            // ---- store: f_{-i} goes where f_i came from ----
            unsafe {
                if slow {
                    let solid = geom.solid.expect("slow rows exist only with obstacles");
                    for c in 0..len {
                        if solid[cell0 + c] {
                            continue;
                        }
                        for i in 0..Q {
                            let (idx, k) = geom.loc(odd, cell0 + c, i);
                            *ptr.get().add(idx) = T::from_f64(buf[OPP[i]][c].to_f64() + k);
                        }
                    }
                } else {
                    for i in 0..Q {
                        let d = &desc[i];
                        let lo = d.lo.max(x0);
                        let hi = d.hi.min(x0 + len);
                        if lo < hi {
                            let src = &mut buf[OPP[i]][lo - x0..hi - x0];
                            if d.k != 0.0 {
                                let kt = T::from_f64(d.k);
                                for v in src.iter_mut() {
                                    *v = *v + kt;
                                }
                            }
                            let dst = ptr
                                .0
                                .add((d.base as isize + lo as isize + d.shift) as usize);
                            copy_run(src.as_ptr(), dst, hi - lo);
                        }
                    }
                    if odd {
                        for (x, side) in edge_columns(x0, len, nx) {
                            for (m, &i) in X_DIRS[side].iter().enumerate() {
                                let (idx, k) = edges[side][m];
                                *ptr.get().add(idx) = T::from_f64(buf[OPP[i]][x - x0].to_f64() + k);
                            }
                        }
                    }
                }
            }
            x0 += len;
        }
    }
}

/// The directions that leave the row at x = 0 (c_x = +1, their source is at x = -1) and at
/// x = nx - 1 (c_x = -1).
const X_DIRS: [[usize; 5]; 2] = [[1, 7, 9, 11, 13], [2, 8, 10, 12, 14]];

/// The x-end cells (x = 0 with side 0, x = nx - 1 with side 1) in the chunk starting at x0.
#[inline]
fn edge_columns(x0: usize, len: usize, nx: usize) -> impl Iterator<Item = (usize, usize)> {
    let first = (x0 == 0).then_some((0, 0));
    let last = (x0 + len == nx).then_some((nx - 1, 1));
    first.into_iter().chain(last)
}

#[cfg(test)]
mod tests {
    use super::super::{Fluid, FluidParams, Grid, PartialSolid, Precision, RawDistributions};
    use std::sync::atomic::{AtomicU8, Ordering};

    /// Test-only override of the SIMD level (u8::MAX: detect).
    pub(super) static FORCE_LEVEL: AtomicU8 = AtomicU8::new(u8::MAX);

    #[test]
    fn simd_levels_give_bitwise_identical_lattices() {
        let run = |level: u8| {
            FORCE_LEVEL.store(level, Ordering::Relaxed);
            let grid = Grid {
                n: [70, 9, 6],
                periodic: [false, true, false],
            };
            let mut f = Fluid::new(grid, Precision::F32).unwrap();
            f.set_equilibrium(|[x, y, z]| {
                (
                    1.0 + 0.001 * (x as f64).sin(),
                    [0.01 * (y as f64).cos(), 0.0, 0.003 * z as f64],
                )
            });
            let mut p = FluidParams::bgk(0.57);
            p.body_force = [1e-5, 2e-6, 0.0];
            p.face_velocity[0][1] = [0.0, 0.02, 0.01];
            let mut psm = PartialSolid::new();
            for _ in 0..9 {
                f.step(&p, &mut psm);
            }
            let RawDistributions::F32(d) = f.raw() else {
                unreachable!()
            };
            d.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        };
        let levels: Vec<u8> = (0..=super::simd_level_detected()).collect();
        let base = run(0);
        for l in levels {
            assert!(run(l) == base, "level {l} differs");
        }
        FORCE_LEVEL.store(u8::MAX, Ordering::Relaxed);
    }
}
