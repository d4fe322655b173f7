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
//! and race-free for any partition of the cells among threads. Rows of x are processed in
//! chunks of [`CH`] = 16 cells. A direction whose locations are contiguous in the lattice
//! (all 19 in the interior chunks, 14 at the ends of a row) is loaded and stored in place by
//! the kernel, one lane group (one SIMD register: 8 f32 or 4 f64 with AVX2, 16 or 8 with
//! AVX-512) at a time; a row's run of interior chunks without partially saturated cells is
//! one kernel call. Only the x-leaving links of the two end cells of a row, partial chunks,
//! and the rows next to fixed obstacles are staged in a small buffer (the last through the
//! table-driven per-cell path [`Geom::link`]). Row-level descriptors take care of y/z walls
//! and wrap-around.
//!
//! The arithmetic is written once over the lane groups of [`crate::simd`] ([`Arith`]) and
//! compiled as small kernels for three instruction sets (baseline, AVX2 + FMA, AVX-512F, the
//! last two with explicit intrinsics), picked once per step from [`crate::simd::level`].
//! Every lane runs the same sequence of IEEE operations, with fused multiply-adds exactly
//! where the code calls `mul_add` (a correctly rounded library call in the baseline), so
//! every level, thread count and chunk path gives bitwise the same lattice, and a run resumed
//! on another machine goes on with the same bits. An observing variant of each kernel ([`Obs`])
//! also sums the pre-collision density deviations and screens the guard's limits, so that a
//! series row needs no read pass of its own. Design, bytes per update and measurements:
//! docs/lbm-performance.md.

// Index loops over directions and axes read like the equations they implement.
#![allow(clippy::needless_range_loop)]

use super::lattice::{C, CF, OPP, Q, W};
use super::psm::PartialSolid;
use super::FluidParams;
use crate::lbm::StabilityLimits;
use crate::simd::{Arith, LaneIo, Level, Observe, Real, Stored, SyncPtr};
use rayon::prelude::*;

/// Cells per chunk of a row (buffer of Q x CH values on the stack).
pub(crate) const CH: usize = 16;

/// How far ahead (in values) the kernel prefetches each of the 19 runs it streams through.
///
/// Why: 19 read-write streams per thread are more than the hardware prefetchers keep up
/// with. Of the distances timed, 128 values ahead was the fastest, clearly faster than no
/// prefetch (docs/lbm-performance.md, "Software prefetch").
const PREFETCH_AHEAD: usize = 128;

/// A constant in any lane type.
#[inline(always)]
fn cst<A: Arith>(v: f64) -> A {
    A::splat(A::S::from_f64(v))
}

/// Elements between the starts of two directions' arrays in the lattice: the cell count
/// rounded up to 16 elements (a 64-byte line in f32), then to the next multiple of 16 whose
/// line count is 27 modulo 64.
///
/// Why: with the direction arrays packed, a grid whose cell count has a large power-of-two
/// factor (128^3, 256 x 128 x 64) puts the 19 streams of the kernel at addresses equal modulo
/// 4 KiB, so they fall into the same set of the 8-way L1 and evict each other every chunk. An
/// odd line count modulo 64 puts direction i at line set 27 i mod 64: 19 different sets at
/// least 3 lines apart, and different L2 sets too. Packed, an aliased grid ran far slower
/// than a slightly different unaliased one (docs/lbm-performance.md, "Direction padding").
/// The padding costs
/// at most 1024 elements per direction and is never read or written by the kernel;
/// checkpoints and state hashes see the packed arrays ([`super::Directions`]).
pub(crate) fn direction_stride(ncell: usize) -> usize {
    let lines = ncell.div_ceil(16);
    let lines = lines + (27 + 64 - lines % 64) % 64;
    lines * 16
}

/// Geometry of the lattice plus the per-face bounce-back constants of one step.
pub(crate) struct Geom<'a> {
    pub n: [usize; 3],
    pub periodic: [bool; 3],
    pub ncell: usize,
    /// Elements from one direction's array to the next ([`direction_stride`]).
    pub stride: usize,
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
            stride: direction_stride(n[0] * n[1] * n[2]),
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
            return (i * self.stride + own, k);
        }
        let src = s[0] + self.n[0] * (s[1] + self.n[1] * s[2]);
        if let Some(solid) = self.solid {
            if solid[src] {
                return (i * self.stride + own, 0.0);
            }
        }
        (OPP[i] * self.stride + src, 0.0)
    }

    /// Location of f_i for the given parity.
    #[inline]
    pub fn loc(&self, odd: bool, cell: usize, i: usize) -> (usize, f64) {
        if odd {
            let r = cell / self.n[0];
            self.link(cell % self.n[0], r % self.n[1], r / self.n[1], i)
        } else {
            (i * self.stride + cell, 0.0)
        }
    }

    /// Row descriptors for the bulk path: element x of direction i is at `base + x + shift`,
    /// valid for x in `lo..hi`; the other x go through [`Geom::link`].
    pub(crate) fn row_desc(&self, odd: bool, row: usize) -> [Desc; Q] {
        let nx = self.n[0];
        let (ny, nz) = (self.n[1], self.n[2]);
        let (y, z) = (row % ny, row / ny);
        std::array::from_fn(|i| {
            if !odd {
                return Desc {
                    bounce: false,
                    base: i * self.stride + row * nx,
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
                    base: i * self.stride + row * nx,
                    shift: 0,
                    lo,
                    hi,
                    k,
                }
            } else {
                let src_row = s[0] + ny * s[1];
                Desc {
                    bounce: false,
                    base: OPP[i] * self.stride + src_row * nx,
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
    pub(crate) fn edge_locs(&self, desc: &[Desc; Q], row: usize) -> [[(usize, f64); 5]; 2] {
        let nx = self.n[0];
        std::array::from_fn(|side| {
            let x = if side == 0 { 0 } else { nx - 1 };
            std::array::from_fn(|m| {
                let i = X_DIRS[side][m];
                let d = &desc[i];
                let own = i * self.stride + row * nx + x;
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
pub(crate) struct Desc {
    bounce: bool,
    base: usize,
    shift: isize,
    lo: usize,
    hi: usize,
    k: f64,
}

impl Desc {
    /// Location of element x of the row in this direction, if x lies in the bulk range
    /// (`lo..hi`); `None` sends the caller to [`Geom::loc`].
    #[inline]
    pub(crate) fn at(&self, x: usize) -> Option<(usize, f64)> {
        (self.lo..self.hi)
            .contains(&x)
            .then(|| ((self.base as isize + self.shift) as usize + x, self.k))
    }

    /// Where element x = 0 of the row's run would be: element x of the bulk range is at
    /// `start() + x`.
    #[inline]
    pub(crate) fn start(&self) -> usize {
        (self.base as isize + self.shift) as usize
    }

    /// The moving-wall constant added to every element of the bulk range.
    #[inline]
    pub(crate) fn k(&self) -> f64 {
        self.k
    }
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

/// `unroll!(i in [0, 1, ...] => body)`: the body once per listed index, as straight-line code.
/// Used for the loops over directions and pairs inside the lane kernels: left as loops, LLVM's
/// loop vectoriser vectorised *across* directions (gathers and scatters of lane groups, seen
/// in objdump) instead of keeping one lane group per register.
macro_rules! unroll {
    ($i:ident in [$($n:literal),*] => $body:expr) => {
        $({
            let $i: usize = $n;
            $body;
        })*
    };
}
macro_rules! unroll_pairs {
    ($p:ident => $body:expr) => {
        unroll!($p in [0, 1, 2, 3, 4, 5, 6, 7, 8] => $body)
    };
}

/// c_i . v for the first member of opposite pair `p` (directions 1, 3, ..., 17): pair p's
/// direction is (1,0,0), (0,1,0), (0,0,1), (1,1,0), (1,-1,0), (1,0,1), (1,0,-1), (0,1,1),
/// (0,1,-1) (lattice.rs). Formed per pair where it is used, so that the nine values are not
/// all live at once (they would not fit the 16 registers of AVX2 and were spilled).
#[inline(always)]
fn pair_dot<A: Arith>(p: usize, x: A, y: A, z: A) -> A {
    match p {
        0 => x,
        1 => y,
        2 => z,
        3 => x + y,
        4 => x - y,
        5 => x + z,
        6 => x - z,
        7 => y + z,
        _ => y - z,
    }
}

/// The moments of one lane group of cells, from pass 1 of [`collide_group`].
#[derive(Clone, Copy)]
struct Moments<A> {
    drho: A,
    rho: A,
    /// 1 / rho.
    inv: A,
    /// rho u = j + F/2, the momentum with the forcing's half step (Guo et al. 2002).
    jh: [A; 3],
    /// First moment j = sum_i c_i g_i of the pre-collision populations (no force correction).
    j: [A; 3],
}

/// The partially saturated cell's inputs of one lane group: B_tot and V = sum_e B_e u_e.
struct SolidIn<A> {
    b: A,
    v: [A; 3],
}

/// The density deviation of a cell as [`moments`] forms it, from g_0 and the sums g_i + g_-i
/// of the nine opposite pairs: a fixed tree (the read pass forms the mass with it too, so that
/// an observing step and the pass give the same bits).
#[inline(always)]
pub(crate) fn drho_tree<A: Arith>(g0: A, sp: &[A; 9]) -> A {
    g0 + ((((sp[0] + sp[1]) + (sp[2] + sp[3])) + ((sp[4] + sp[5]) + (sp[6] + sp[7]))) + sp[8])
}

/// Pass 1 of the collision of one lane group: its moments, from `load(i)` = the
/// pre-collision g_i (shifted populations g_i = f_i - w_i).
///
/// The sum and difference of each opposite pair (directions 2p + 1, 2p + 2) give the moments
/// as balanced sums (short dependency chains) instead of one running sum; pass 2 forms them
/// again for the even and odd parts it relaxes.
#[inline(always)]
///
/// `load` gives the populations in storage units, times `scale` (`Stored::SCALE`, a constant
/// after inlining): the sums are formed on them and multiplied by 1 / scale, which is exact for
/// a power of two, so the moments are bitwise those of the unscaled populations.
fn moments<A: Arith, const FORCE: bool>(
    load: impl Fn(usize) -> A,
    k: &Consts<A::S>,
    scale: f64,
) -> Moments<A> {
    let one = cst::<A>(1.0);
    let zero = cst::<A>(0.0);
    let g0 = load(0);
    let mut sp = [zero; 9];
    let mut dp_ = [zero; 9];
    unroll_pairs!(p => {
        let (gi, go) = (load(2 * p + 1), load(2 * p + 2));
        sp[p] = gi + go;
        dp_[p] = gi - go;
    });
    let mut drho = drho_tree(g0, &sp);
    let mut j = [
        ((dp_[0] + dp_[3]) + (dp_[4] + dp_[5])) + dp_[6],
        ((dp_[1] + dp_[3]) - (dp_[4] - dp_[7])) + dp_[8],
        ((dp_[2] + dp_[5]) - (dp_[6] - dp_[7])) - dp_[8],
    ];
    if scale != 1.0 {
        let inv = cst::<A>(1.0 / scale);
        drho = drho * inv;
        j = j.map(|v| v * inv);
    }
    let jh = if FORCE {
        let hf = k.hf.map(A::splat);
        [j[0] + hf[0], j[1] + hf[1], j[2] + hf[2]]
    } else {
        j
    };
    let rho = one + drho;
    Moments {
        drho,
        rho,
        inv: one / rho,
        jh,
        j,
    }
}

/// Pass 2 of the collision of one lane group of cells, whose [`moments`] are `m`: TRT with
/// Guo forcing, in shifted populations g_i = f_i - w_i; BGK is the case omega- = omega+.
/// Equilibrium: Krüger et al. 2017 eq. 3.54; forcing: Guo, Zheng & Shi (2002),
/// S_i = (1 - omega/2) w_i [3 (c_i - u) + 9 (c_i.u) c_i] . F, split into its even part
/// (relaxed with omega+) and odd part (omega-) as in Seta (2013). With `solid`, the
/// partially saturated update of [`psm_pair`] on top.
///
/// `load(i)` gives the pre-collision g_i again; `store(i, v)` writes v, the post-collision
/// population of the opposite direction, to the location `load(i)` read (AA pattern, module
/// doc). The populations are read twice, once for the moments and again, pair by pair, for
/// the update, just before that pair's two stores, so at most a few are live at a time and
/// the group fits the registers: holding all 19 (and their pair sums) made LLVM spill much
/// of the AVX2 kernel to the stack (docs/lbm-performance.md, "Design"). The second read hits
/// L1. The arithmetic is the same sequence of IEEE operations on every lane whatever the
/// group width.
///
/// The equilibrium is written in the momentum J = rho u instead of the velocity, so that
/// little waits on the division 1/rho (its latency, with the ~150 operations behind it,
/// bounded one core's rate: docs/lbm-performance.md): with c.J = rho c.u,
/// 2 eq+ = 2 w (drho + (1/rho) (9/2 (c.J)^2 - 3/2 J^2)) and 2 eq- = 6 w c.J, and the
/// even-part update is (omega+/2) (2 eq+ - s) = [(omega+ w) drho - (omega+/2) s]
/// + (omega+ w / rho) (9/2 (c.J)^2 - 3/2 J^2), where only the last product waits on 1/rho.
#[inline(always)]
///
/// With `scale` != 1 (16-bit storage) the populations come and go in storage units (times
/// `scale`, a power of two): every term that enters a population carries one rest weight w_i,
/// so scaling the weights scales the update, and each product and sum is then exactly `scale`
/// times the unscaled one (no rounding changes), while the moments stay unscaled.
fn collide_group<A: Arith, const FORCE: bool>(
    load: impl Fn(usize) -> A,
    mut store: impl FnMut(usize, A),
    m: &Moments<A>,
    k: &Consts<A::S>,
    solid: Option<SolidIn<A>>,
    scale: f64,
) {
    let c3 = cst::<A>(3.0);
    let c45 = cst::<A>(4.5);
    let c9 = cst::<A>(9.0);
    let half = cst::<A>(0.5);
    let w0 = cst::<A>(W[0] * scale);
    let w = [cst::<A>(W[1] * scale), cst::<A>(W[7] * scale)];
    let (op, om, ap, am) = (
        A::splat(k.op),
        A::splat(k.om),
        A::splat(k.ap),
        A::splat(k.am),
    );
    let f = k.f.map(A::splat);
    let (drho, rho, inv) = (m.drho, m.rho, m.inv);
    let [jx, jy, jz] = m.jh;
    // Fused multiply-adds (`mul_add`) where the formula has a product plus a term: fewer
    // instructions, one rounding instead of two; written out, so every level agrees.
    // -3/2 J^2 and -3 J.F (the negations are exact).
    let m15jj = cst::<A>(-1.5) * jz.mul_add(jz, jy.mul_add(jy, jx * jx));
    let m3jf = cst::<A>(-3.0) * jz.mul_add(f[2], jy.mul_add(f[1], jx * f[0]));
    // b j + rho V, the momentum the solid collision turns the odd part towards.
    let sq = solid.as_ref().map(|s| {
        [
            s.b.mul_add(m.j[0], rho * s.v[0]),
            s.b.mul_add(m.j[1], rho * s.v[1]),
            s.b.mul_add(m.j[2], rho * s.v[2]),
        ]
    });

    // The rest population: eq_0 = w_0 (drho - (3/2) J^2 / rho).
    let g0 = load(0);
    let eq0 = w0 * m15jj.mul_add(inv, drho);
    let mut o0 = op.mul_add(eq0 - g0, g0);
    if FORCE {
        // - (1 - omega+/2) 3 w_0 u.F
        o0 = (ap * w0 * inv).mul_add(m3jf, o0);
    }
    if let Some(s) = &solid {
        // In shifted populations f_{-i} - f_i^fluid = g_{-i} - out_i (w_i = w_{-i}).
        o0 = s.b.mul_add(g0 - o0, o0);
    }
    store(0, o0);
    // Per weight class: omega+ w drho, omega+ w / rho, and for the force (1 - omega/2) w / rho.
    let opw = [op * w[0], op * w[1]];
    let bw = [opw[0] * drho, opw[1] * drho];
    let kw = [opw[0] * inv, opw[1] * inv];
    let noph = cst::<A>(-0.5) * op;
    let omh = om * half;
    let w6 = [cst::<A>(6.0 * W[1] * scale), cst::<A>(6.0 * W[7] * scale)];
    unroll_pairs!(p => {
        let i = 2 * p + 1;
        let c = if p < 3 { 0 } else { 1 };
        let (gi, go) = (load(i), load(i + 1));
        // s and -d (d = g_i - g_-i).
        let (s, nd) = (gi + go, go - gi);
        let cj = pair_dot(p, jx, jy, jz);
        // 9/2 (c.J)^2 - 3/2 J^2.
        let t = (c45 * cj).mul_add(cj, m15jj);
        let mut dp = kw[c].mul_add(t, noph.mul_add(s, bw[c]));
        let mut dm = omh * w6[c].mul_add(cj, nd);
        if FORCE {
            // Even part (1 - omega+/2) w (9 (c.u)(c.F) - 3 u.F), odd part (1 - omega-/2) 3 w c.F.
            let cf = pair_dot(p, f[0], f[1], f[2]);
            dp = (ap * w[c] * inv).mul_add((c9 * cj).mul_add(cf, m3jf), dp);
            dm = (am * w[c] * c3).mul_add(cf, dm);
        }
        let mut oi = gi + dp + dm;
        let mut oo = go + dp - dm;
        if let (Some(s), Some(q)) = (&solid, &sq) {
            (oi, oo) = psm_pair(p, w[c] * c3, gi, go, oi, oo, s.b, q);
        }
        // The post-collision f_i goes to the location of f_{-i} and vice versa.
        store(i + 1, oi);
        store(i, oo);
    });
}

/// The partially saturated cell of paper eq. 2.9 (Noble & Torczynski 1998) for opposite pair
/// `p` (directions i, -i), on top of the plain update (`oi`, `oo`) = f^fluid of
/// [`collide_group`]:
/// f_i^out = f_i + (1 - B_tot) (f_i^fluid - f_i) + sum_e B_e Omega_i^s(u_e), with the solid
/// collision of each entry the odd (antisymmetric) part of the paper's eq. 2.11,
/// Omega_i^s(u_e) = f_{-i} - f_i + 3 w_i c_i . (j + rho u_e),
/// i.e. eq. 2.11 with both equilibria cut to their linear terms, f^eq_i = w_i (rho + 3 c_i . m)
/// at momentum m = j (the populations' own, so the forcing's half step does not leak into the
/// solid) and m = rho u_e. Its moments: mass 0, momentum rho u_e - j (as eq. 2.11: a cell with
/// B = 1 leaves with momentum rho u_s), and it does not touch the even part.
/// Evaluated as f_i^fluid + B_tot (f_{-i} - f_i^fluid) + 3 w_i c_i . (B_tot j + rho V),
/// V = sum_e B_e u_e (`q` = B_tot j + rho V), so the forcing is scaled by 1 - B_tot and a
/// column with B = 0 gets the plain update (up to the sign of a zero). The rest population
/// gets f_0^fluid + B_tot (f_0 - f_0^fluid).
///
/// Why not eq. 2.11 as printed: its even part, the quadratic terms
/// w_i rho (9/2 ((c_i.u_s)^2 - (c_i.u)^2) - 3/2 (u_s^2 - u^2)), moves mass between directions
/// wherever the fluid velocity u of a covered cell differs from u_s. In a fixed sphere in a
/// steadily driven flow that fed mass into the B = 1 cells at a constant rate, quadratic in the
/// flow speed and without bound (measured: `tests/suite/coupling_mass.rs`). With the odd part only,
/// the even part of a wholly covered cell is bounced back unchanged, and the fluid a solid
/// encloses keeps its mass. (The full bounce-back with the moving-wall term, f_{-i} - f_i +
/// 6 w_i rho c_i . u_s, also keeps the mass but reflects the momentum instead of relaxing it:
/// the enclosed fluid of a spinning sphere then oscillates and the torque is wrong.) Drag and
/// torque stay close to those of eq. 2.11 (compared in docs/accuracy.md).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn psm_pair<A: Arith>(p: usize, w3: A, gi: A, go: A, oi: A, oo: A, b: A, q: &[A; 3]) -> (A, A) {
    // `w3` = 3 w_i.
    let sm = w3 * pair_dot(p, q[0], q[1], q[2]);
    // In shifted populations f_{-i} - f_i^fluid = g_{-i} - out_i (w_i = w_{-i}).
    (b.mul_add(go - oi, oi) + sm, b.mul_add(gi - oo, oo) - sm)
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

/// Relative margin of the observing step's lane screen: the band and the speed limit are
/// narrowed by it, so that a cell whose kernel-precision moments (rounded at 6e-8 in f32) could
/// fail the exact test is always looked at by [`Obs::decide`], which then decides exactly.
const OBS_MARGIN: f64 = 1e-5;

/// What the observing step ([`step`] with a survey) reports for one row of the state it starts
/// from: the sum of the cells' density deviations (cell x into accumulator x mod 8, the
/// accumulators as a fixed tree) and the row's first cell (in x) that fails the job's limits
/// and the hard limits: (cell index, quantity, value).
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct RowObs {
    pub drho: f64,
    pub soft: Option<(usize, &'static str, f64)>,
    pub hard: Option<(usize, &'static str, f64)>,
}

/// The limits an observing step tests: the job's and the hard band.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ObsLimits {
    pub soft: StabilityLimits,
    pub hard: StabilityLimits,
}

/// The fixed tree over a row's eight mass accumulators (as the read pass forms it).
#[inline(always)]
pub(crate) fn acc_tree(a: &[f64; 8]) -> f64 {
    ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]))
}

/// One block's observation scratch: the screen's constants in the working precision, the
/// current row's accumulators and first failures.
pub(crate) struct Obs<T> {
    /// The screen: rho above `hi` or below `lo`, or |j + F/2|^2 above `s2` rho^2, or any NaN,
    /// sends a lane group to [`Obs::decide`]. The soft limits narrowed by [`OBS_MARGIN`] (the
    /// hard band is at least as wide).
    hi: T,
    lo: T,
    s2: T,
    limits: Option<ObsLimits>,
    half_force: [f64; 3],
    acc: [f64; 8],
    /// Cell index of offset 0 of the current kernel call.
    cell0: usize,
    soft: Option<(usize, &'static str, f64)>,
    hard: Option<(usize, &'static str, f64)>,
}

impl<T: Real> Obs<T> {
    fn new(limits: Option<ObsLimits>, half_force: [f64; 3]) -> Self {
        let (hi, lo, s2) = limits.map_or((0.0, 0.0, 0.0), |l| {
            let s = l.soft;
            (
                s.max_density - OBS_MARGIN * s.max_density.abs(),
                s.min_density + OBS_MARGIN * s.min_density.abs(),
                s.max_speed * s.max_speed * (1.0 - OBS_MARGIN),
            )
        });
        Self {
            hi: T::from_f64(hi),
            lo: T::from_f64(lo),
            s2: T::from_f64(s2),
            limits,
            half_force,
            acc: [0.0; 8],
            cell0: 0,
            soft: None,
            hard: None,
        }
    }

    /// Start a row.
    fn begin_row(&mut self) {
        self.acc = [0.0; 8];
        self.soft = None;
        self.hard = None;
    }

    /// The row's result.
    fn end_row(&self) -> RowObs {
        RowObs {
            drho: acc_tree(&self.acc),
            soft: self.soft,
            hard: self.hard,
        }
    }

    /// Observe the lane group at offset `s` of the current call, whose moments are `m`.
    #[inline(always)]
    fn see<V: Arith<S = T> + Observe + LaneIo<T>>(&mut self, s: usize, m: &Moments<V>) {
        m.drho.add_to_f64(&mut self.acc, s);
        let q = m.jh[0].mul_add(m.jh[0], m.jh[1].mul_add(m.jh[1], m.jh[2] * m.jh[2]));
        let bits = (m.rho - V::splat(self.hi)).not_le_zero()
            | (V::splat(self.lo) - m.rho).not_le_zero()
            | (q - V::splat(self.s2) * (m.rho * m.rho)).not_le_zero();
        if bits != 0 {
            self.decide(s, m, bits);
        }
    }

    /// The exact test (`Fluid::check_cell`'s order: non-finite, density, speed) of the
    /// screened lanes `bits` of the group at offset `s`, on the kernel's moments widened to
    /// f64, against both limits; the row keeps its first failure of each.
    #[cold]
    #[inline(never)]
    fn decide<V: Arith<S = T> + LaneIo<T>>(&mut self, s: usize, m: &Moments<V>, bits: u32) {
        let Some(limits) = self.limits else { return };
        let mut d = [T::default(); 16];
        let mut j = [[T::default(); 16]; 3];
        // SAFETY: a group has at most 16 lanes.
        unsafe {
            m.drho.store(d.as_mut_ptr());
            for a in 0..3 {
                m.j[a].store(j[a].as_mut_ptr());
            }
        }
        for l in 0..<V as LaneIo<T>>::LANES {
            if bits & (1 << l) == 0 {
                continue;
            }
            let cell = self.cell0 + s + l;
            let drho = d[l].to_f64();
            let jl = [j[0][l].to_f64(), j[1][l].to_f64(), j[2][l].to_f64()];
            let test = |lim: &StabilityLimits| -> Option<(usize, &'static str, f64)> {
                if let Some(v) = std::iter::once(drho).chain(jl).find(|v| !v.is_finite()) {
                    return Some((cell, "non-finite distribution", v));
                }
                let rho = 1.0 + drho;
                if !(lim.min_density..=lim.max_density).contains(&rho) {
                    return Some((cell, "density", rho));
                }
                let u = [0, 1, 2].map(|a| (jl[a] + self.half_force[a]) / rho);
                let speed = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
                (speed > lim.max_speed).then_some((cell, "speed", speed))
            };
            if self.soft.is_none() {
                self.soft = test(&limits.soft);
            }
            if self.hard.is_none() {
                self.hard = test(&limits.hard);
            }
        }
    }
}

/// The locations of a run of cells (see [`collide_locs`]) and their moving-wall constants.
struct Group<'a, E, V> {
    loc: &'a [*mut E; Q],
    /// Whether direction i has a non-zero constant `kv[i]`.
    knz: [bool; Q],
    kv: [V; Q],
}

impl<E: Stored, V: Arith<S = E::R> + LaneIo<E> + LaneIo<E::R>> Group<'_, E, V> {
    /// The pre-collision g_i of the group at offset `s`.
    ///
    /// # Safety
    /// `s + LANES` within the run.
    #[inline(always)]
    unsafe fn load(&self, s: usize, i: usize) -> V {
        let v = unsafe { <V as LaneIo<E>>::load(self.loc[i].add(s)) };
        if self.knz[i] {
            v + self.kv[i]
        } else {
            v
        }
    }

    /// Write `v` back to the location of g_i of the group at offset `s`.
    ///
    /// # Safety
    /// As for [`Group::load`].
    #[inline(always)]
    unsafe fn store(&self, s: usize, i: usize, v: V) {
        let v = if self.knz[i] { v + self.kv[i] } else { v };
        unsafe { <V as LaneIo<E>>::store(v, self.loc[i].add(s)) }
    }

    /// Pass 2 of the group at offset `s`, whose moments are `m` (and, with `PSM`, its
    /// partially saturated columns' inputs and outputs in `pc`).
    ///
    /// # Safety
    /// As for [`Group::load`], and `s + LANES <= CH` with `PSM`.
    #[inline(always)]
    unsafe fn update<const FORCE: bool, const PSM: bool>(
        &self,
        s: usize,
        m: &Moments<V>,
        k: &Consts<E::R>,
        pc: &mut PsmCols<E::R>,
    ) {
        let load = |i: usize| unsafe { self.load(s, i) };
        let store = |i: usize, v: V| unsafe { self.store(s, i, v) };
        if PSM {
            unsafe {
                let at = |p: *const E::R| <V as LaneIo<E::R>>::load(p.add(s));
                let solid = SolidIn {
                    b: at(pc.b.as_ptr()),
                    v: [
                        at(pc.v[0].as_ptr()),
                        at(pc.v[1].as_ptr()),
                        at(pc.v[2].as_ptr()),
                    ],
                };
                collide_group::<V, FORCE>(load, store, m, k, Some(solid), E::SCALE);
                let zero = cst::<V>(0.0);
                for a in 0..3 {
                    <V as LaneIo<E::R>>::store(zero - m.j[a], pc.jm[a].as_mut_ptr().add(s));
                }
                <V as LaneIo<E::R>>::store(m.rho, pc.rho.as_mut_ptr().add(s));
            }
        } else {
            collide_group::<V, FORCE>(load, store, m, k, None, E::SCALE);
        }
    }
}

/// Stream + collide `n` consecutive cells of a row (a multiple of CH), one lane group of
/// `V` at a time.
///
/// `loc[i]` points at the `n` consecutive locations that hold the cells' pre-collision
/// population of direction i (AA pattern: each cell reads and writes the same 19 locations,
/// see the module doc): straight into the lattice where the run is contiguous there, or into
/// a staging buffer the caller filled (row ends, obstacles, partial chunks). `kt[i]` is the
/// moving-wall constant of a direct location (added on load and on store where non-zero, as
/// the staging does for staged ones). The post-collision population of the opposite
/// direction goes back to `loc[i]`. With `PSM` (then `n` = CH), the partially saturated
/// cells' B_tot and V come from `pc`, and their -j and rho go back to it (columns with B = 0
/// are plain cells).
///
/// A lane group reads each of its locations before it writes it, and different groups and
/// directions touch disjoint locations, so direct locations need no buffer.
///
/// # Safety
/// Each `loc[i]` valid for `n` reads and writes, the Q runs disjoint, no other thread
/// touching them; `n` a multiple of CH, and CH with `PSM`.
#[inline(always)]
unsafe fn collide_locs<
    E: Stored,
    V: Arith<S = E::R> + LaneIo<E> + LaneIo<E::R> + Observe,
    const FORCE: bool,
    const K: bool,
    const PSM: bool,
    const OBS: bool,
>(
    loc: &[*mut E; Q],
    kt: &[f64; Q],
    k: &Consts<E::R>,
    pc: &mut PsmCols<E::R>,
    obs: &mut Obs<E::R>,
    n: usize,
) {
    debug_assert!(n.is_multiple_of(CH) && (!PSM || n == CH));
    let knz: [bool; Q] = std::array::from_fn(|i| K && kt[i] != 0.0);
    // The moving-wall constants in storage units (times `E::SCALE`, a power of two).
    let kv: [V; Q] = std::array::from_fn(|i| V::splat(<E::R as Real>::from_f64(kt[i] * E::SCALE)));
    let lanes = <V as LaneIo<E>>::LANES;
    let g = Group { loc, knz, kv };
    let mut s = 0;
    // One prefetch per 64-byte line of each run.
    let pf_every = (64 / std::mem::size_of::<E>()).max(lanes);
    while s < n {
        #[cfg(target_arch = "x86_64")]
        if s.is_multiple_of(pf_every) {
            for i in 0..Q {
                // SAFETY: a prefetch never faults; the address may lie past the run (and is
                // formed with wrapping arithmetic, never dereferenced).
                unsafe {
                    std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                        loc[i].wrapping_add(s + PREFETCH_AHEAD) as *const i8,
                    )
                };
            }
        }
        // SAFETY: s + LANES <= n (LANES divides CH), and <= CH with PSM (then n = CH).
        unsafe {
            let m = moments::<V, FORCE>(|i| g.load(s, i), k, E::SCALE);
            if OBS {
                obs.see(s, &m);
            }
            g.update::<FORCE, PSM>(s, &m, k, pc);
        }
        s += lanes;
    }
}

type ChunkFn<E> = unsafe fn(
    &[*mut E; Q],
    &[f64; Q],
    &Consts<<E as Stored>::R>,
    &mut PsmCols<<E as Stored>::R>,
    &mut Obs<<E as Stored>::R>,
    usize,
);

/// The chunk kernels of one instruction set, picked once per step:
/// `chunk[kernel_index(force, k, psm, obs)]` is [`collide_locs`] without / with body force,
/// moving-wall constants on direct locations, partially saturated cells, the observation of
/// the state the step starts from ([`Obs`]; only without moving-wall constants, the only case
/// a run observes, so that no kernel is compiled that nothing calls).
struct Kernels<E: Stored> {
    chunk: [ChunkFn<E>; 12],
}

/// Where [`Kernels::chunk`] holds the kernel of a chunk: 0-7 the plain ones by force, k and
/// psm, 8-11 the observing ones (no moving-wall constant) by force and psm.
#[inline(always)]
fn kernel_index(force: bool, k: bool, psm: bool, observing: bool) -> usize {
    if observing {
        assert!(!k, "an observing step takes no moving-wall constants");
        8 + force as usize + 2 * psm as usize
    } else {
        force as usize + 2 * k as usize + 4 * psm as usize
    }
}

/// The kernels compiled for one instruction set. Each is a small `#[inline(never)]` function
/// of its own, so LLVM keeps the lane groups in registers (inlined into the large row loop it
/// spilled them) and the assembly of each is easy to find (`objdump -d`,
/// `lbm::kernel::avx512::chunk`).
macro_rules! level_kernels {
    ($name:ident, $v:ident $(, $feat:literal)?) => {
        mod $name {
            use super::*;
            $(#[target_feature(enable = $feat)])?
            #[inline(never)]
            pub(super) unsafe fn chunk<
                E: Stored,
                const FORCE: bool,
                const K: bool,
                const PSM: bool,
                const OBS: bool,
            >(
                loc: &[*mut E; Q],
                kt: &[f64; Q],
                k: &Consts<E::R>,
                pc: &mut PsmCols<E::R>,
                obs: &mut Obs<E::R>,
                n: usize,
            ) {
                unsafe { collide_locs::<E, E::$v, FORCE, K, PSM, OBS>(loc, kt, k, pc, obs, n) }
            }
            pub(super) fn kernels<E: Stored>() -> Kernels<E> {
                Kernels {
                    chunk: [
                        chunk::<E, false, false, false, false>,
                        chunk::<E, true, false, false, false>,
                        chunk::<E, false, true, false, false>,
                        chunk::<E, true, true, false, false>,
                        chunk::<E, false, false, true, false>,
                        chunk::<E, true, false, true, false>,
                        chunk::<E, false, true, true, false>,
                        chunk::<E, true, true, true, false>,
                        chunk::<E, false, false, false, true>,
                        chunk::<E, true, false, false, true>,
                        chunk::<E, false, false, true, true>,
                        chunk::<E, true, false, true, true>,
                    ],
                }
            }
        }
    };
}
level_kernels!(base, V);
#[cfg(target_arch = "x86_64")]
level_kernels!(avx2, Y, "avx2,fma,f16c");
#[cfg(target_arch = "x86_64")]
level_kernels!(avx512, W, "avx512f");

impl<E: Stored> Kernels<E> {
    /// The kernels compiled for `level` ([`crate::simd::level`]).
    fn for_level(level: Level) -> Self {
        match level {
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 => avx512::kernels(),
            #[cfg(target_arch = "x86_64")]
            Level::Avx2 => avx2::kernels(),
            _ => base::kernels(),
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

/// One fused stream + collide step over the whole lattice. With `survey`, the step also
/// observes the state it starts from, row by row ([`RowObs`], one per row of y + ny z): the
/// moments it collides with give the density deviations and the guard's verdicts at no extra
/// pass over the lattice (docs/lbm-performance.md, "Observers").
pub(crate) fn step<E: Stored>(
    data: &mut [E],
    geom: &Geom<'_>,
    slow_rows: &[bool],
    odd: bool,
    params: &FluidParams,
    psm: &mut PartialSolid,
    survey: Option<(&mut [RowObs], ObsLimits)>,
) {
    let [_, ny, nz] = geom.n;
    assert_eq!(data.len(), Q * geom.stride);
    let rows = ny * nz;
    let ncov = psm.cells.len();
    psm.cell_moments.resize(ncov, [0.0; 4]);
    assert!(
        psm.cell_b.len() == ncov && psm.cell_v.len() == ncov,
        "PartialSolid cell sums missing (PartialSolid::sum_cells)"
    );
    assert_eq!(psm.entry_start.len(), ncov + 1);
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
    let consts = Consts::<E::R>::new(params);
    let ptr = SyncPtr::new(data);
    let mom_ptr = SyncPtr::new(&mut psm.cell_moments);
    let psm_ref: &PartialSolid = psm;
    let n_blocks = rows.min(8 * rayon::current_num_threads()).max(1);
    let (obs_rows, obs_limits) = match survey {
        Some((out, limits)) => {
            assert_eq!(out.len(), rows, "one RowObs per row");
            (Some(SyncPtr::new(out)), Some(limits))
        }
        None => (None, None),
    };
    let ctx = Ctx {
        ptr,
        mom_ptr,
        obs_rows,
        obs_limits,
        half_force: params.body_force.map(|f| 0.5 * f),
        geom,
        slow_rows,
        odd,
        consts,
        psm: psm_ref,
        rows,
        n_blocks,
        kern: Kernels::for_level(crate::simd::level()),
    };
    (0..n_blocks)
        .into_par_iter()
        .for_each(|b| run_block(&ctx, b));
}

/// Everything one block of rows needs.
struct Ctx<'a, E: Stored> {
    ptr: SyncPtr<E>,
    mom_ptr: SyncPtr<[f64; 4]>,
    /// Where an observing step writes each row's [`RowObs`], and the limits it tests.
    obs_rows: Option<SyncPtr<RowObs>>,
    obs_limits: Option<ObsLimits>,
    half_force: [f64; 3],
    geom: &'a Geom<'a>,
    slow_rows: &'a [bool],
    odd: bool,
    consts: Consts<E::R>,
    psm: &'a PartialSolid,
    rows: usize,
    n_blocks: usize,
    kern: Kernels<E>,
}

// SAFETY: the raw pointers are only used for disjoint accesses (module doc).
unsafe impl<E: Stored> Sync for Ctx<'_, E> {}

/// Stream + collide the rows of block `b`.
///
/// Each row is cut into chunks of CH cells. In a chunk, a direction whose run of CH
/// locations is contiguous in the lattice (every direction of the interior chunks; all but
/// the five x-leaving ones at the row ends) is handed to the kernel as a pointer into the
/// lattice; the others are staged in `buf` (copied in with their bounce-back constants,
/// collided in place, copied back): the x-end links, partial chunks at the end of a row, and
/// rows next to obstacles (per cell, through [`Geom::loc`]).
fn run_block<E: Stored>(ctx: &Ctx<'_, E>, b: usize) {
    let Ctx {
        ptr,
        mom_ptr,
        obs_rows,
        obs_limits,
        half_force,
        geom,
        slow_rows,
        odd,
        ref consts,
        psm: psm_ref,
        rows,
        n_blocks,
        ref kern,
    } = *ctx;
    let nx = geom.n[0];
    let r0 = rows * b / n_blocks;
    let r1 = rows * (b + 1) / n_blocks;
    let mut cursor = psm_ref.cells.partition_point(|&c| (c as usize) < r0 * nx);
    let mut buf = [[E::default(); CH]; Q];
    let mut pc = PsmCols::<E::R>::new();
    let observing = obs_rows.is_some();
    let mut obs = Obs::<E::R>::new(obs_limits, half_force);
    for row in r0..r1 {
        if observing {
            obs.begin_row();
        }
        let slow = !slow_rows.is_empty() && slow_rows[row];
        let desc = geom.row_desc(odd, row);
        let edges = if odd && !slow {
            geom.edge_locs(&desc, row)
        } else {
            [[(0, 0.0); 5]; 2]
        };
        // Start of each direction's run (x = 0) and its wall constant, for the interior chunks.
        let run: [usize; Q] =
            std::array::from_fn(|i| (desc[i].base as isize + desc[i].shift) as usize);
        let row_kt: [f64; Q] = std::array::from_fn(|i| desc[i].k);
        let row_any_k = row_kt.iter().any(|&k| k != 0.0);
        // The end of the last interior chunk (one that holds neither x = 0 nor x = nx - 1).
        let interior_end = (nx - 1) / CH * CH;
        let mut x0 = 0;
        while x0 < nx {
            if !slow && x0 > 0 && x0 + CH < nx {
                // The interior chunks up to the next partially saturated cell: one kernel call
                // over their direct runs.
                let next_psm = psm_ref
                    .cells
                    .get(cursor)
                    .map_or(usize::MAX, |&c| c as usize - row * nx);
                let end = interior_end.min(x0 + (next_psm - x0) / CH * CH);
                if end > x0 {
                    let loc: [*mut E; Q] =
                        // SAFETY: inside the lattice: lo <= 1 and hi >= nx - 1 for every
                        // direction, and x0 >= CH, end <= nx - 1.
                        std::array::from_fn(|i| unsafe { ptr.get().add(run[i] + x0) });
                    let which = kernel_index(consts.force, row_any_k, false, observing);
                    obs.cell0 = row * nx + x0;
                    // SAFETY: these chunks' own locations (module doc); the kernels need only
                    // the CPU features of the level `crate::simd::level` found.
                    unsafe {
                        (kern.chunk[which])(&loc, &row_kt, consts, &mut pc, &mut obs, end - x0)
                    };
                    x0 = end;
                    continue;
                }
            }
            let len = CH.min(nx - x0);
            let cell0 = row * nx + x0;
            // ---- locations: direct runs in the lattice, or staged in `buf` ----
            let mut loc = [std::ptr::null_mut::<E>(); Q];
            let mut kt = [0.0f64; Q];
            let mut staged = [false; Q];
            // SAFETY: every index is inside the lattice (lo/hi clip the runs; link and loc
            // return in-range cells) and belongs to this chunk's cells only (module doc).
            unsafe {
                if !slow && x0 > 0 && x0 + CH < nx {
                    // Interior chunk: lo <= 1 and hi >= nx - 1 for every direction.
                    for i in 0..Q {
                        loc[i] = ptr.get().add(run[i] + x0);
                    }
                    kt = row_kt;
                } else if slow {
                    let solid = geom.solid.expect("slow rows exist only with obstacles");
                    for c in 0..CH {
                        if c >= len || solid[cell0 + c] {
                            // A solid cell's column is a zero (rho = 1, j = 0): it adds nothing
                            // to an observing step's mass, passes its guard, and gives the same
                            // moments to a covered cell there in either kind of step. Columns
                            // past the row's end (no cells, never covered) are zeroed only
                            // where an observing step reads them.
                            if c < len || observing {
                                for b in buf.iter_mut() {
                                    b[c] = E::default();
                                }
                            }
                            continue;
                        }
                        for i in 0..Q {
                            let (idx, k) = geom.loc(odd, cell0 + c, i);
                            buf[i][c] = (*ptr.get().add(idx)).add_wide(k);
                        }
                    }
                    for i in 0..Q {
                        loc[i] = buf[i].as_mut_ptr();
                        staged[i] = true;
                    }
                } else {
                    for i in 0..Q {
                        let d = &desc[i];
                        let run = (d.base as isize + d.shift) as usize;
                        if len == CH && d.lo <= x0 && x0 + CH <= d.hi {
                            loc[i] = ptr.get().add(run + x0);
                            kt[i] = d.k;
                            continue;
                        }
                        staged[i] = true;
                        loc[i] = buf[i].as_mut_ptr();
                        let lo = d.lo.max(x0);
                        let hi = d.hi.min(x0 + len);
                        if lo < hi {
                            let dst = &mut buf[i][lo - x0..hi - x0];
                            copy_run(ptr.get().add(run + lo), dst.as_mut_ptr(), hi - lo);
                            if d.k != 0.0 {
                                let kt = <E::R as Real>::from_f64(d.k);
                                for v in dst.iter_mut() {
                                    *v = v.add_real(kt);
                                }
                            }
                        }
                    }
                    if odd {
                        for (x, side) in edge_columns(x0, len, nx) {
                            for (m, &i) in X_DIRS[side].iter().enumerate() {
                                let (idx, k) = edges[side][m];
                                buf[i][x - x0] = (*ptr.get().add(idx)).add_wide(k);
                            }
                        }
                    }
                    // A partial chunk is staged in every direction (len < CH); an observing
                    // step zeroes the columns past the row's end (see the slow rows above).
                    if observing && len < CH {
                        for b in buf.iter_mut() {
                            for v in &mut b[len..] {
                                *v = E::default();
                            }
                        }
                    }
                }
            }
            // ---- partially saturated cells: B_tot and V per column (see `PsmCols`) ----
            let psm_first = cursor;
            while cursor < psm_ref.cells.len() && (psm_ref.cells[cursor] as usize) < cell0 + len {
                let col = psm_ref.cells[cursor] as usize - cell0;
                let (bt, v) = (psm_ref.cell_b[cursor], psm_ref.cell_v[cursor]);
                pc.b[col] = <E::R as Real>::from_f64(bt);
                for a in 0..3 {
                    pc.v[a][col] = <E::R as Real>::from_f64(v[a]);
                }
                cursor += 1;
            }
            // ---- collide ----
            let any_k = kt.iter().any(|&k| k != 0.0);
            let which = kernel_index(consts.force, any_k, cursor > psm_first, observing);
            obs.cell0 = cell0;
            // SAFETY: the locations are valid and this chunk's own (above); the kernels need
            // only the CPU features of the level `crate::simd::level` found.
            unsafe { (kern.chunk[which])(&loc, &kt, consts, &mut pc, &mut obs, CH) };
            // ---- per-cell moments (-2 j, rho), from which each entry's momentum
            // B_e (-2 j + 2 rho u_e) of the bounce-back solid collision of `psm_pair` follows ----
            for kcell in psm_first..cursor {
                let col = psm_ref.cells[kcell] as usize - cell0;
                let m = [
                    pc.jm[0][col].to_f64(),
                    pc.jm[1][col].to_f64(),
                    pc.jm[2][col].to_f64(),
                    pc.rho[col].to_f64(),
                ];
                // SAFETY: each covered cell belongs to one chunk; `cell_moments` has one
                // element per covered cell.
                unsafe { *mom_ptr.get().add(kcell) = m };
                // Leave the columns empty for the next chunk.
                pc.b[col] = Default::default();
                for a in 0..3 {
                    pc.v[a][col] = Default::default();
                }
            }
            // ---- copy the staged locations back ----
            // SAFETY: as for the staging.
            unsafe {
                if slow {
                    let solid = geom.solid.expect("slow rows exist only with obstacles");
                    for c in 0..len {
                        if solid[cell0 + c] {
                            continue;
                        }
                        for i in 0..Q {
                            let (idx, k) = geom.loc(odd, cell0 + c, i);
                            *ptr.get().add(idx) = buf[i][c].add_wide(k);
                        }
                    }
                } else {
                    for i in 0..Q {
                        if !staged[i] {
                            continue;
                        }
                        let d = &desc[i];
                        let lo = d.lo.max(x0);
                        let hi = d.hi.min(x0 + len);
                        if lo < hi {
                            let src = &mut buf[i][lo - x0..hi - x0];
                            if d.k != 0.0 {
                                let kt = <E::R as Real>::from_f64(d.k);
                                for v in src.iter_mut() {
                                    *v = v.add_real(kt);
                                }
                            }
                            let run = (d.base as isize + d.shift) as usize;
                            copy_run(src.as_ptr(), ptr.get().add(run + lo), hi - lo);
                        }
                    }
                    if odd {
                        for (x, side) in edge_columns(x0, len, nx) {
                            for (m, &i) in X_DIRS[side].iter().enumerate() {
                                let (idx, k) = edges[side][m];
                                *ptr.get().add(idx) = buf[i][x - x0].add_wide(k);
                            }
                        }
                    }
                }
            }
            x0 += len;
        }
        if let Some(out) = obs_rows {
            // SAFETY: each row belongs to one block; `out` has one element per row.
            unsafe { *out.get().add(row) = obs.end_row() };
        }
    }
}

/// The directions that leave the row at x = 0 (c_x = +1, their source is at x = -1) and at
/// x = nx - 1 (c_x = -1).
pub(crate) const X_DIRS: [[usize; 5]; 2] = [[1, 7, 9, 11, 13], [2, 8, 10, 12, 14]];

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
    use crate::simd::{self, Level};

    /// A lattice's bits and the entry momenta of every step, after 9 steps at one SIMD level:
    /// moving walls, a body force, obstacles and partially saturated cells (1 or 2 entries)
    /// on a grid whose rows hold end chunks, interior runs and a partial chunk.
    fn fingerprint(level: Level, precision: Precision, trt: bool) -> (Vec<u64>, Vec<u64>) {
        fingerprint_observed(level, precision, trt, true, false).0
    }

    /// The lattice and entry momenta after nine steps (with `moving`, two walls move; with
    /// `observe`, every other step observes), and what the observing steps reported: mass bits
    /// and verdicts.
    fn fingerprint_observed(
        level: Level,
        precision: Precision,
        trt: bool,
        moving: bool,
        observe: bool,
    ) -> ((Vec<u64>, Vec<u64>), Vec<String>) {
        let _forced = simd::testing::force(level);
        let grid = Grid {
            n: [70, 9, 6],
            periodic: [false, true, false],
        };
        let mut f = Fluid::new(grid, precision).unwrap();
        f.set_equilibrium(|[x, y, z]| {
            (
                1.0 + 0.001 * (x as f64).sin(),
                [0.01 * (y as f64).cos(), 0.0, 0.003 * z as f64],
            )
        });
        let mut solid = vec![false; grid.cells()];
        for x in 40..43 {
            solid[grid.index(x, 4, 2)] = true;
        }
        f.set_obstacles(&solid).unwrap();
        let mut p = FluidParams::bgk(0.57);
        if trt {
            p.collision = super::super::Collision::Trt { magic: 3.0 / 16.0 };
        }
        p.body_force = [1e-5, 2e-6, 0.0];
        if moving {
            p.face_velocity[0][1] = [0.0, 0.02, 0.01];
            p.face_velocity[2][0] = [0.01, -0.02, 0.0];
        }
        let mut psm = PartialSolid::new();
        for c in (0..grid.cells()).filter(|&c| c % 11 == 3 && !solid[c]) {
            for e in 0..1 + c % 2 {
                psm.entry_particle.push(e as u32);
                psm.entry_b.push(0.25 + 0.3 * e as f64);
                psm.entry_us.push([0.01, -0.004 * e as f64, 0.002]);
            }
            psm.cells.push(c as u32);
            psm.entry_start.push(psm.entry_b.len() as u32);
        }
        psm.sum_cells();
        let mut momenta = Vec::new();
        let mut seen = Vec::new();
        // Tight enough that some cells fail: the verdicts are compared too.
        let soft = crate::lbm::StabilityLimits {
            max_speed: 0.012,
            ..Default::default()
        };
        let hard = crate::lbm::StabilityLimits::default();
        for k in 0..9 {
            if observe && k % 2 == 1 {
                let s = f.step_observed(&p, &mut psm, &soft, &hard);
                seen.push(format!("{:x} {:?} {:?}", s.mass.to_bits(), s.soft, s.hard));
            } else {
                f.step(&p, &mut psm);
            }
            momenta.extend(psm.entry_momenta().flatten().map(|v| v.to_bits()));
        }
        let bits = match f.raw() {
            RawDistributions::F16(d) => d.iter().map(|v| v.to_bits() as u64).collect(),
            RawDistributions::F32(d) => d.iter().map(|v| v.to_bits() as u64).collect(),
            RawDistributions::F64(d) => d.iter().map(|v| v.to_bits()).collect(),
        };
        ((bits, momenta), seen)
    }

    /// Observing steps (with covered cells, obstacles, walls at rest, a body force) leave every
    /// bit of the lattice and of the entry momenta of plain steps, and report the same mass
    /// and verdicts at every SIMD level.
    #[test]
    fn observing_steps_change_nothing_and_agree_across_levels() {
        for precision in [Precision::F32, Precision::F64, Precision::F16] {
            let (plain, _) = fingerprint_observed(Level::Baseline, precision, false, false, false);
            let (base, seen) = fingerprint_observed(Level::Baseline, precision, false, false, true);
            assert!(
                base == plain,
                "{precision:?}: observing changed the lattice"
            );
            assert_eq!(seen.len(), 4);
            assert!(seen.iter().any(|s| s.contains("speed")), "{seen:?}");
            for level in [Level::Avx2, Level::Avx512] {
                if level > simd::detected_level() {
                    continue;
                }
                let other = fingerprint_observed(level, precision, false, false, true);
                assert!(other.0 == plain, "{level:?} {precision:?}: lattice");
                assert_eq!(other.1, seen, "{level:?} {precision:?}: observations");
            }
        }
    }

    #[test]
    fn simd_levels_give_bitwise_identical_lattices() {
        for precision in [Precision::F32, Precision::F64, Precision::F16] {
            for trt in [false, true] {
                let base = fingerprint(Level::Baseline, precision, trt);
                assert!(base.1.len() > 1000);
                for level in [Level::Avx2, Level::Avx512] {
                    if level > simd::detected_level() {
                        continue;
                    }
                    let other = fingerprint(level, precision, trt);
                    assert!(
                        other == base,
                        "{level:?} differs from the baseline ({precision:?}, TRT {trt})"
                    );
                }
            }
        }
    }
}
