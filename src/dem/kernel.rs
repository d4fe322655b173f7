//! The pair pass's two sweeps over the listed pairs of one particle chunk, and the contact law
//! they run over batches of touching pairs.
//!
//! - `touching_pairs` finds the pairs that touch: the minimum-image distance of each listed
//!   pair against its cut-off, without a data-dependent branch, compacting the touching pairs'
//!   indices through a table of lane orders (and clearing the spring and output record of a
//!   pair that stopped touching).
//! - `contact_pairs` gathers the touching pairs' inputs [`LANES`] at a time into lane-major
//!   arrays ([`BatchIn`]), runs the contact law across the lanes (`contact_lanes`), and
//!   writes the springs and output records.
//!
//! Both are written once over a lane group `V: F64Lanes` ([`crate::simd`]) and compiled for
//! each instruction-set level ([`crate::simd::level`]): the baseline with groups of two lanes
//! (one SSE2 register), AVX2 with groups of four (one register, intrinsics); the pairs at the
//! end of the touching sweep that do not fill a group take groups of one lane. The contact
//! law is [`super::contact::hertz_mindlin_lever`] written per component, operation for
//! operation in the same order (nalgebra's dot product is (a_x b_x + a_y b_y) + a_z b_z, its
//! cross product a_y b_z - a_z b_y, ...), and the two branches of the law (friction or not,
//! Coulomb sliding or not) become selects of values computed for every lane. Every lane
//! operation rounds as the scalar one ([`crate::simd`]), so each lane gives bitwise the
//! scalar result at every level (checked against the scalar law in the tests below).
//!
//! The contact sweep fills its lanes either with hardware gathers or with scalar loads: the
//! same values reach the same law, so the choice ([`hw_gather_for_contacts`]) changes only
//! the speed.

use super::contact::PairCoeffs;
use super::neighbour::{PairOut, PairStatic};
use super::{at, Wrap};
use crate::simd::{self, F64Lanes, Lanes, Real, COMPRESS_LANES};
use nalgebra::Vector3;

/// Pairs per batch (a power of two).
pub const LANES: usize = 8;
const _: () = assert!(LANES.is_power_of_two());

/// Inputs of a batch, one array per scalar (lane l = pair l of the batch).
#[derive(Clone, Copy, Debug)]
pub struct BatchIn {
    /// Minimum-image separation x_j - x_i (m).
    pub d: [[f64; LANES]; 3],
    /// Radii of i and j (m).
    pub r_i: [f64; LANES],
    /// Radius of j (m).
    pub r_j: [f64; LANES],
    /// R* (m).
    pub r_eff: [f64; LANES],
    /// m* (kg).
    pub m_eff: [f64; LANES],
    /// v_i - v_j (m/s).
    pub dv: [[f64; LANES]; 3],
    /// omega_i (rad/s).
    pub w_i: [[f64; LANES]; 3],
    /// omega_j (rad/s).
    pub w_j: [[f64; LANES]; 3],
    /// Tangential spring before the step (m).
    pub spring: [[f64; LANES]; 3],
    /// [`PairCoeffs::kn_per_sq`].
    pub kn_per_sq: [f64; LANES],
    /// [`PairCoeffs::sn_per_sq`].
    pub sn_per_sq: [f64; LANES],
    /// [`PairCoeffs::st_per_sq`].
    pub st_per_sq: [f64; LANES],
    /// [`PairCoeffs::damping`].
    pub damping: [f64; LANES],
    /// [`PairCoeffs::mu`].
    pub mu: [f64; LANES],
    /// [`PairCoeffs::gt_over_gn`].
    pub gt_over_gn: [f64; LANES],
}

impl Default for BatchIn {
    /// A harmless touching pair in every lane (unit overlap geometry), for padding lanes.
    fn default() -> Self {
        let one = [1.0; LANES];
        let zero = [0.0; LANES];
        Self {
            d: [one, zero, zero],
            r_i: one,
            r_j: one,
            r_eff: one,
            m_eff: one,
            dv: [zero; 3],
            w_i: [zero; 3],
            w_j: [zero; 3],
            spring: [zero; 3],
            kn_per_sq: one,
            sn_per_sq: one,
            st_per_sq: one,
            damping: zero,
            mu: zero,
            gt_over_gn: one,
        }
    }
}

impl BatchIn {
    /// Writes the coefficients of lane `l`.
    #[inline(always)]
    pub fn set_coeffs(&mut self, l: usize, k: &PairCoeffs) {
        self.kn_per_sq[l] = k.kn_per_sq;
        self.sn_per_sq[l] = k.sn_per_sq;
        self.st_per_sq[l] = k.st_per_sq;
        self.damping[l] = k.damping;
        self.mu[l] = k.mu;
        self.gt_over_gn[l] = k.gt_over_gn;
    }
}

/// Outputs of a batch.
#[derive(Clone, Copy, Debug, Default)]
pub struct BatchOut {
    /// Force on i (N).
    pub force: [[f64; LANES]; 3],
    /// n x F_t (N).
    pub n_cross_ft: [[f64; LANES]; 3],
    /// Arm of i (m).
    pub arm_i: [f64; LANES],
    /// Arm of j (m).
    pub arm_j: [f64; LANES],
    /// Overlap (m).
    pub delta: [f64; LANES],
    /// Tangential spring after the step (m).
    pub spring: [[f64; LANES]; 3],
}

/// Runs [`contact_lanes`] over lane groups `V`, or [`contact_lanes_normal`] when no lane has
/// friction.
#[inline(always)]
pub(crate) fn contact_batch<V: F64Lanes>(a: &BatchIn, dt_s: f64, o: &mut BatchOut) {
    // A batch without friction in any lane skips the tangential work: its results are the
    // frictionless lanes' of `contact_lanes` (the normal force, zero n x F_t and spring),
    // computed with the same operations.
    let frictionless = !a.mu.iter().any(|&m| m > 0.0);
    if frictionless {
        contact_lanes_normal::<V>(a, o);
    } else {
        contact_lanes::<V>(a, dt_s, o);
    }
}

/// Lane group `g` (lanes `g..g + V::LANES`) of a batch array.
#[inline(always)]
fn ld<V: F64Lanes>(x: &[f64; LANES], g: usize) -> V {
    const { assert!(LANES.is_multiple_of(V::LANES)) };
    debug_assert!(g + V::LANES <= LANES);
    // SAFETY: g + V::LANES <= LANES (the callers step g by V::LANES, which divides LANES).
    unsafe { V::load(x.as_ptr().add(g)) }
}

/// Stores lane group `g` of a batch array.
#[inline(always)]
fn st<V: F64Lanes>(x: &mut [f64; LANES], g: usize, v: V) {
    debug_assert!(g + V::LANES <= LANES);
    // SAFETY: as in `ld`.
    unsafe { v.store(x.as_mut_ptr().add(g)) }
}

/// The geometry of a pair step for one lane group: normal n = d (1 / r), overlap, arms, and
/// the relative velocity at the contact u = (v_i - v_j) + (w_i arm_i + w_j arm_j) x n.
struct Geometry<V> {
    n: [V; 3],
    delta: V,
    arm_i: V,
    arm_j: V,
    u: [V; 3],
}

#[inline(always)]
fn geometry<V: F64Lanes>(a: &BatchIn, g: usize) -> Geometry<V> {
    let (dx, dy, dz) = (
        ld::<V>(&a.d[0], g),
        ld::<V>(&a.d[1], g),
        ld::<V>(&a.d[2], g),
    );
    let r = (dx * dx + dy * dy + dz * dz).sqrt();
    let inv = V::splat(1.0) / r;
    let (nx, ny, nz) = (dx * inv, dy * inv, dz * inv);
    let (ri, rj) = (ld::<V>(&a.r_i, g), ld::<V>(&a.r_j, g));
    let delta = (ri + rj) - r;
    let half = V::splat(0.5);
    let arm_i = ri - half * delta;
    let arm_j = rj - half * delta;
    let w = |c: usize| ld::<V>(&a.w_i[c], g) * arm_i + ld::<V>(&a.w_j[c], g) * arm_j;
    let (wx, wy, wz) = (w(0), w(1), w(2));
    let ux = ld::<V>(&a.dv[0], g) + (wy * nz - wz * ny);
    let uy = ld::<V>(&a.dv[1], g) + (wz * nx - wx * nz);
    let uz = ld::<V>(&a.dv[2], g) + (wx * ny - wy * nx);
    Geometry {
        n: [nx, ny, nz],
        delta,
        arm_i,
        arm_j,
        u: [ux, uy, uz],
    }
}

/// The normal part of the contact law for one lane group, shared by [`contact_lanes`] and
/// [`contact_lanes_normal`] so that both compute it with the same operations.
struct Normal<V> {
    /// sqrt(R_eff delta).
    sq: V,
    /// Normal damping coefficient.
    gamma_n: V,
    /// Normal relative speed u . n.
    un: V,
    /// Signed magnitude of the normal force, k_n delta + gamma_n u_n.
    fn_mag: V,
}

#[inline(always)]
fn normal<V: F64Lanes>(a: &BatchIn, g: usize, n: [V; 3], delta: V, u: [V; 3]) -> Normal<V> {
    let [nx, ny, nz] = n;
    let [ux, uy, uz] = u;
    let sq = (ld::<V>(&a.r_eff, g) * delta).sqrt();
    let kn = ld::<V>(&a.kn_per_sq, g) * sq;
    let sn = ld::<V>(&a.sn_per_sq, g) * sq;
    let gamma_n = ld::<V>(&a.damping, g) * (sn * ld::<V>(&a.m_eff, g)).sqrt();
    let un = ux * nx + uy * ny + uz * nz;
    let fn_mag = kn * delta + gamma_n * un;
    Normal {
        sq,
        gamma_n,
        un,
        fn_mag,
    }
}

/// [`contact_lanes`] for lanes without friction (mu = 0 in every lane): the normal force
/// only, operation for operation as there; n x F_t and the spring are zero.
#[inline(always)]
pub(crate) fn contact_lanes_normal<V: F64Lanes>(a: &BatchIn, o: &mut BatchOut) {
    for g in (0..LANES).step_by(V::LANES) {
        let Geometry {
            n: [nx, ny, nz],
            delta,
            arm_i,
            arm_j,
            u: [ux, uy, uz],
        } = geometry::<V>(a, g);
        let Normal { fn_mag, .. } = normal::<V>(a, g, [nx, ny, nz], delta, [ux, uy, uz]);
        st(&mut o.force[0], g, nx * -fn_mag);
        st(&mut o.force[1], g, ny * -fn_mag);
        st(&mut o.force[2], g, nz * -fn_mag);
        let zero = V::splat(0.0);
        for c in 0..3 {
            st(&mut o.n_cross_ft[c], g, zero);
            st(&mut o.spring[c], g, zero);
        }
        st(&mut o.arm_i, g, arm_i);
        st(&mut o.arm_j, g, arm_j);
        st(&mut o.delta, g, delta);
    }
}

/// The contact law of [`super::contact::hertz_mindlin_lever`] for every lane, plus the
/// geometry of the pair step (normal, overlap, arms, relative velocity at the contact).
#[inline(always)]
pub(crate) fn contact_lanes<V: F64Lanes>(a: &BatchIn, dt_s: f64, o: &mut BatchOut) {
    let dt = V::splat(dt_s);
    let zero = V::splat(0.0);
    for g in (0..LANES).step_by(V::LANES) {
        let Geometry {
            n: [nx, ny, nz],
            delta,
            arm_i,
            arm_j,
            u: [ux, uy, uz],
        } = geometry::<V>(a, g);
        let Normal {
            sq,
            gamma_n,
            un,
            fn_mag,
        } = normal::<V>(a, g, [nx, ny, nz], delta, [ux, uy, uz]);
        let (fnx, fny, fnz) = (nx * -fn_mag, ny * -fn_mag, nz * -fn_mag);
        // Tangential spring and force.
        let (utx, uty, utz) = (ux - nx * un, uy - ny * un, uz - nz * un);
        let kt = ld::<V>(&a.st_per_sq, g) * sq;
        let gamma_t = gamma_n * ld::<V>(&a.gt_over_gn, g);
        let (sx, sy, sz) = (
            ld::<V>(&a.spring[0], g),
            ld::<V>(&a.spring[1], g),
            ld::<V>(&a.spring[2], g),
        );
        let sn_dot = sx * nx + sy * ny + sz * nz;
        let (sx, sy, sz) = (sx - nx * sn_dot, sy - ny * sn_dot, sz - nz * sn_dot);
        let (sx, sy, sz) = (sx + utx * dt, sy + uty * dt, sz + utz * dt);
        let mkt = -kt;
        let ftx = sx * mkt - utx * gamma_t;
        let fty = sy * mkt - uty * gamma_t;
        let ftz = sz * mkt - utz * gamma_t;
        let ft2 = ftx * ftx + fty * fty + ftz * ftz;
        let mu = ld::<V>(&a.mu, g);
        let limit = mu * fn_mag.abs();
        // Coulomb: a spring whose force exceeds mu |F_n| slides, the force scaled back to the
        // limit and the spring to the force.
        let slide = ft2.gt(limit * limit);
        let scale = limit / ft2.sqrt();
        let ftx = V::select(slide, ftx * scale, ftx);
        let fty = V::select(slide, fty * scale, fty);
        let ftz = V::select(slide, ftz * scale, ftz);
        let back = V::splat(-1.0) / kt;
        let sx = V::select(slide, ftx * back, sx);
        let sy = V::select(slide, fty * back, sy);
        let sz = V::select(slide, ftz * back, sz);
        let fric = mu.gt(zero);
        st(&mut o.force[0], g, V::select(fric, fnx + ftx, fnx));
        st(&mut o.force[1], g, V::select(fric, fny + fty, fny));
        st(&mut o.force[2], g, V::select(fric, fnz + ftz, fnz));
        st(
            &mut o.n_cross_ft[0],
            g,
            V::select(fric, ny * ftz - nz * fty, zero),
        );
        st(
            &mut o.n_cross_ft[1],
            g,
            V::select(fric, nz * ftx - nx * ftz, zero),
        );
        st(
            &mut o.n_cross_ft[2],
            g,
            V::select(fric, nx * fty - ny * ftx, zero),
        );
        st(&mut o.spring[0], g, V::select(fric, sx, zero));
        st(&mut o.spring[1], g, V::select(fric, sy, zero));
        st(&mut o.spring[2], g, V::select(fric, sz, zero));
        st(&mut o.arm_i, g, arm_i);
        st(&mut o.arm_j, g, arm_j);
        st(&mut o.delta, g, delta);
    }
}

/// Tests set this to pick the contact sweep's fill: 0 as detected, 1 hardware gathers,
/// 2 scalar loads.
#[cfg(test)]
static FORCE_FILL: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(0);

/// Whether the AVX2 contact sweep fills its lanes with hardware gathers (`vgatherqpd`) rather
/// than scalar loads. Both give the same bits (the same values reach the same lane-major
/// contact law); which one is faster depends on the processor's gathers. On AMD's Zen 3 the
/// scalar fill made the whole step faster, while the touching sweep's gathers of the
/// positions stayed faster than scalar loads there; elsewhere the hardware gathers were kept,
/// as they take fewer instructions per particle-step (docs/dem-performance.md, "The contact
/// sweep's fill"). So: scalar fill on AMD processors, hardware gathers on others.
pub fn hw_gather_for_contacts() -> bool {
    #[cfg(test)]
    {
        match FORCE_FILL.load(std::sync::atomic::Ordering::Relaxed) {
            1 => return true,
            2 => return false,
            _ => {}
        }
    }
    !simd::cpu_is_amd()
}

/// What the contact sweep reads: one chunk's list arrays and the particles.
pub(crate) struct PairCtx<'a> {
    /// First particle of each listed pair of the chunk.
    pub(crate) pi: &'a [u32],
    /// Second particle (j > i).
    pub(crate) pj: &'a [u32],
    /// The pairs' R* and m*.
    pub(crate) stat: &'a [PairStatic],
    /// Particle positions (m).
    pub(crate) pos: &'a [Vector3<f64>],
    /// Particle velocities (m/s).
    pub(crate) vel: &'a [Vector3<f64>],
    /// Particle angular velocities (rad/s).
    pub(crate) omega: &'a [Vector3<f64>],
    /// Particle radii (m).
    pub(crate) radius: &'a [f64],
    /// Particle materials.
    pub(crate) material: &'a [u16],
    /// Pair coefficients, `coeffs[m_i * nm + m_j]`.
    pub(crate) coeffs: &'a [PairCoeffs],
    /// Number of materials.
    pub(crate) nm: usize,
    /// The minimum image.
    pub(crate) wrap: Wrap,
    /// Time step (s).
    pub(crate) dt: f64,
    /// Overlap guard: the largest overlap allowed, as a fraction of the smaller radius.
    pub(crate) limit: f64,
}

/// First sweep of the pair pass over one chunk: which listed pairs touch. Writes their indices
/// (within the chunk) to the front of `touching` and returns their count; clears the spring
/// and the output record of a pair that stopped touching.
#[allow(clippy::too_many_arguments)]
pub(crate) fn touching_pairs(
    pi: &[u32],
    pj: &[u32],
    cut2: &[f64],
    pos: &[Vector3<f64>],
    wrap: Wrap,
    active: &mut [bool],
    spring: &mut [Vector3<f64>],
    out: &mut [PairOut],
    touching: &mut [u32],
) -> usize {
    #[cfg(target_arch = "x86_64")]
    {
        if simd::level().avx2() {
            // SAFETY: the processor has AVX2 and FMA (detected).
            return unsafe {
                avx2::touching(pi, pj, cut2, pos, wrap, active, spring, out, touching)
            };
        }
    }
    // SAFETY: baseline instructions only.
    unsafe { base::touching(pi, pj, cut2, pos, wrap, active, spring, out, touching) }
}

/// Second sweep of the pair pass over one chunk: the contact law for the `touching` pairs
/// (indices within the chunk, from [`touching_pairs`]), writing their springs and output
/// records. Returns the worst overlap-guard violation (fraction, index within the chunk,
/// overlap).
pub(crate) fn contact_pairs(
    ctx: &PairCtx<'_>,
    touching: &[u32],
    spring: &mut [Vector3<f64>],
    out: &mut [PairOut],
) -> Option<(f64, usize, f64)> {
    #[cfg(target_arch = "x86_64")]
    {
        let level = simd::level();
        if level.avx2() {
            // SAFETY: the processor has the instructions of the code called (detected):
            // AVX-512F with AVX2 and FMA, or AVX2 and FMA.
            return unsafe {
                match (level.avx512(), hw_gather_for_contacts()) {
                    (true, true) => avx512::contacts::<true>(ctx, touching, spring, out),
                    (true, false) => avx512::contacts::<false>(ctx, touching, spring, out),
                    (false, true) => avx2::contacts::<true>(ctx, touching, spring, out),
                    (false, false) => avx2::contacts::<false>(ctx, touching, spring, out),
                }
            };
        }
    }
    // SAFETY: baseline instructions only.
    unsafe { base::contacts::<false>(ctx, touching, spring, out) }
}

/// The sweeps compiled for one instruction set, with lane groups `$v`. Each is a function of
/// its own (`#[inline(never)]`), so that its loop keeps its pointers in registers. With
/// `contacts` first, only the contact sweep and its test batch.
macro_rules! level_sweeps {
    (@contacts $v:ty $(, $feat:literal)?) => {
        /// [`contact_sweep`] at this level, filling the lanes with hardware gathers
        /// (`HW`) or scalar loads.
        ///
        /// # Safety
        /// The processor has this level's instructions.
        $(#[target_feature(enable = $feat)])?
        #[inline(never)]
        pub(super) unsafe fn contacts<const HW: bool>(
            ctx: &PairCtx<'_>,
            touching: &[u32],
            spring: &mut [Vector3<f64>],
            out: &mut [PairOut],
        ) -> Option<(f64, usize, f64)> {
            contact_sweep::<$v, HW>(ctx, touching, spring, out)
        }

        /// [`contact_batch`] at this level.
        ///
        /// # Safety
        /// The processor has this level's instructions.
        #[cfg(test)]
        $(#[target_feature(enable = $feat)])?
        pub(super) unsafe fn batch(a: &BatchIn, dt_s: f64, o: &mut BatchOut) {
            contact_batch::<$v>(a, dt_s, o)
        }
    };
    (contacts $name:ident, $v:ty $(, $feat:literal)?) => {
        mod $name {
            use super::*;

            level_sweeps!(@contacts $v $(, $feat)?);
        }
    };
    ($name:ident, $v:ty $(, $feat:literal)?) => {
        mod $name {
            use super::*;

            /// [`touching_chunk`] at this level.
            ///
            /// # Safety
            /// The processor has this level's instructions.
            #[allow(clippy::too_many_arguments)]
            $(#[target_feature(enable = $feat)])?
            #[inline(never)]
            pub(super) unsafe fn touching(
                pi: &[u32],
                pj: &[u32],
                cut2: &[f64],
                pos: &[Vector3<f64>],
                wrap: Wrap,
                active: &mut [bool],
                spring: &mut [Vector3<f64>],
                out: &mut [PairOut],
                touching: &mut [u32],
            ) -> usize {
                touching_chunk::<$v>(pi, pj, cut2, pos, wrap, active, spring, out, touching)
            }

            level_sweeps!(@contacts $v $(, $feat)?);
        }
    };
}
level_sweeps!(base, <f64 as Real>::V);
#[cfg(target_arch = "x86_64")]
level_sweeps!(avx2, <f64 as Real>::Y, "avx2,fma");
// The contact sweep on AVX-512 registers (8 lanes: one lane group per batch of `LANES` pairs);
// the touching sweep stays on AVX2, as its lane compaction takes at most 4 lanes.
#[cfg(target_arch = "x86_64")]
level_sweeps!(contacts avx512, <f64 as Real>::W, "avx512f,avx2,fma");

/// The minimum image of one axis of a separation, `(half, -half, len, -len)` of the axis:
/// x + s with s = -L if x > L/2, else L if x < -L/2, else 0 ([`Wrap::apply`]).
#[inline(always)]
fn wrap_lanes<V: F64Lanes>(x: V, (h, nh, l, nl): (V, V, V, V)) -> V {
    x + V::select(x.gt(h), nl, V::keep(x.lt(nh), l))
}

/// [`wrap_lanes`]'s constants for the three axes.
#[inline(always)]
fn wrap_consts<V: F64Lanes>(wrap: Wrap) -> [(V, V, V, V); 3] {
    let axis = |a: usize| {
        (
            V::splat(wrap.half[a]),
            V::splat(-wrap.half[a]),
            V::splat(wrap.len[a]),
            V::splat(-wrap.len[a]),
        )
    };
    [axis(0), axis(1), axis(2)]
}

/// The `n` flags at `p` (bools: bytes 0 or 1) as bits, flag `b` at bit `b`.
///
/// # Safety
/// `p` valid for `n` reads; `n` is 1, 2 or 4.
#[inline(always)]
unsafe fn read_flags(p: *const bool, n: usize) -> u32 {
    // SAFETY: the caller guarantees n readable bytes at p.
    unsafe {
        match n {
            4 => {
                let w = (p as *const u32).read_unaligned();
                ((w & 0x0101_0101).wrapping_mul(0x0102_0408) >> 24) & 0xf
            }
            2 => {
                let w = (p as *const u16).read_unaligned() as u32;
                ((w & 0x0101).wrapping_mul(0x0102) >> 8) & 0x3
            }
            _ => *p as u32,
        }
    }
}

/// Writes bits `0..n` of `bits` as the `n` flags at `p`.
///
/// # Safety
/// `p` valid for `n` writes; `n` is 1, 2 or 4.
#[inline(always)]
unsafe fn write_flags(p: *mut bool, n: usize, bits: u32) {
    // SAFETY: the caller guarantees n writable bytes at p.
    unsafe {
        match n {
            4 => (p as *mut u32).write_unaligned(bits.wrapping_mul(0x0020_4081) & 0x0101_0101),
            2 => (p as *mut u16).write_unaligned((bits.wrapping_mul(0x81) & 0x0101) as u16),
            _ => *p = bits & 1 != 0,
        }
    }
}

/// [`touching_pairs`] with lane groups `V`, then the pairs that do not fill a group one at a
/// time.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn touching_chunk<V: F64Lanes>(
    pi: &[u32],
    pj: &[u32],
    cut2: &[f64],
    pos: &[Vector3<f64>],
    wrap: Wrap,
    active: &mut [bool],
    spring: &mut [Vector3<f64>],
    out: &mut [PairOut],
    touching: &mut [u32],
) -> usize {
    let len = pi.len();
    assert!(
        pj.len() == len
            && cut2.len() == len
            && active.len() == len
            && spring.len() == len
            && out.len() == len
            && touching.len() == len
    );
    let full = len - len % V::LANES;
    // SAFETY: the lengths are equal (asserted), full <= len and a multiple of V::LANES.
    unsafe {
        let m = touching_sweep::<V>(
            0, full, 0, pi, pj, cut2, pos, wrap, active, spring, out, touching,
        );
        touching_sweep::<Lanes<f64, 1>>(
            full, len, m, pi, pj, cut2, pos, wrap, active, spring, out, touching,
        )
    }
}

/// The touching sweep over pairs `k0..k1`, `V::LANES` at a time, with `m0` touching pairs
/// found before `k0`: gathers both positions, forms the minimum image and the squared
/// distance with the scalar code's operations in its order ((x^2 + y^2) + z^2), so the
/// touching decisions are bitwise the scalar ones, and compacts the touching pairs' indices
/// through [`COMPRESS_LANES`]. Returns the touching count after `k1`.
///
/// # Safety
/// All slices but `pos` have one length, `k1` at most that, `k1 - k0` a multiple of
/// `V::LANES` (at most 4), `m0 <= k0`; `pi` and `pj` name particles of `pos`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn touching_sweep<V: F64Lanes>(
    k0: usize,
    k1: usize,
    m0: usize,
    pi: &[u32],
    pj: &[u32],
    cut2: &[f64],
    pos: &[Vector3<f64>],
    wrap: Wrap,
    active: &mut [bool],
    spring: &mut [Vector3<f64>],
    out: &mut [PairOut],
    touching: &mut [u32],
) -> usize {
    const { assert!(V::LANES <= 4) };
    debug_assert!(k1 <= pi.len() && (k1 - k0).is_multiple_of(V::LANES) && m0 <= k0);
    let base = pos.as_ptr() as *const f64;
    let last = pos.len().wrapping_sub(1) as u32;
    let [ax, ay, az] = wrap_consts::<V>(wrap);
    let mut m = m0;
    let mut k = k0;
    while k < k1 {
        // SAFETY: k + V::LANES <= k1 <= len, the common length; pi, pj name particles of
        // `pos` (the list was built for them), so the gathered offsets 3 i + c lie in `pos`,
        // and so do the four values read from 3 i for every particle but the last;
        // m <= k, so the V::LANES indices stored at m fit in `touching`.
        unsafe {
            // Each position read as four values (its own three and the next particle's x)
            // and transposed, which is faster than gathers on some processors; a group
            // holding the last particle (always a pair's j, as j > i) takes the gathers.
            let (ip, jp) = (pi.as_ptr().add(k), pj.as_ptr().add(k));
            let holds_last = (0..V::LANES).any(|l| *jp.add(l) == last);
            let ([xi, yi, zi], [xj, yj, zj]) = if holds_last {
                let i3 = V::offsets::<3>(V::load_u32(ip));
                let j3 = V::offsets::<3>(V::load_u32(jp));
                let g = |c: usize, idx: V::Idx| V::gather(base.add(c), idx);
                (
                    [g(0, i3), g(1, i3), g(2, i3)],
                    [g(0, j3), g(1, j3), g(2, j3)],
                )
            } else {
                let [xi, yi, zi, _] = V::load_rows::<3>(base, ip);
                let [xj, yj, zj, _] = V::load_rows::<3>(base, jp);
                ([xi, yi, zi], [xj, yj, zj])
            };
            let dx = wrap_lanes(xj - xi, ax);
            let dy = wrap_lanes(yj - yi, ay);
            let dz = wrap_lanes(zj - zi, az);
            let d2 = dx * dx + dy * dy + dz * dz;
            // Not `<`: a NaN distance counts as touching, so the guards see it.
            let on = V::bits(d2.not_ge(V::load(cut2.as_ptr().add(k))));
            let idx = V::add_u32(V::load_u32(COMPRESS_LANES[on as usize].as_ptr()), k as u32);
            V::store_u32(idx, touching.as_mut_ptr().add(m));
            m += on.count_ones() as usize;
            let ap = active.as_mut_ptr().add(k);
            let stop = read_flags(ap, V::LANES) & !on;
            if stop != 0 {
                for b in 0..V::LANES {
                    if stop >> b & 1 == 1 {
                        *spring.get_unchecked_mut(k + b) = Vector3::zeros();
                        *out.get_unchecked_mut(k + b) = PairOut::default();
                    }
                }
            }
            write_flags(ap, V::LANES, on);
        }
        k += V::LANES;
    }
    m
}

/// [`contact_pairs`] with lane groups `V`, the lanes filled by hardware gathers (`HW`: `V`'s
/// gathers and a transposed store of the output records) or by scalar loads and stores, pair
/// by pair.
#[inline(always)]
fn contact_sweep<V: F64Lanes, const HW: bool>(
    ctx: &PairCtx<'_>,
    touching: &[u32],
    spring: &mut [Vector3<f64>],
    out: &mut [PairOut],
) -> Option<(f64, usize, f64)> {
    let PairCtx {
        pi,
        pj,
        stat,
        pos,
        vel,
        omega,
        radius,
        material,
        coeffs,
        nm,
        wrap,
        dt,
        limit,
    } = *ctx;
    let len = pi.len();
    assert!(pj.len() == len && stat.len() == len && spring.len() == len && out.len() == len);
    if HW {
        assert!(touching.iter().all(|&k| (k as usize) < len));
    }
    let mut worst: Option<(f64, usize, f64)> = None;
    // The lanes past the end of a short last batch hold inputs that are valid (the previous
    // batch's, its first pair's, or the harmless defaults); their results are not read.
    let mut bi = BatchIn::default();
    let mut bo = BatchOut::default();
    // One material: the coefficients are the same in every lane, written once.
    let one_material = nm == 1;
    if one_material {
        for l in 0..LANES {
            bi.set_coeffs(l, &coeffs[0]);
        }
    }
    let ax = wrap_consts::<V>(wrap);
    let (posp, velp, omp) = (
        pos.as_ptr() as *const f64,
        vel.as_ptr() as *const f64,
        omega.as_ptr() as *const f64,
    );
    let springp = spring.as_ptr() as *const f64;
    let statp = stat.as_ptr() as *const f64;
    let radp = radius.as_ptr();
    for batch in touching.chunks(LANES) {
        if HW {
            // Lanes past the end of a short batch repeat its first pair.
            // (A fixed-length copy: a slice copy of variable length calls memcpy.)
            let kb: [u32; LANES] = match batch.try_into() {
                Ok(full) => full,
                Err(_) => {
                    let mut kb = [batch[0]; LANES];
                    for (d, &k) in kb.iter_mut().zip(batch) {
                        *d = k;
                    }
                    kb
                }
            };
            for o in (0..LANES).step_by(V::LANES) {
                // SAFETY: every k < len (asserted), the list was built for these particles,
                // so i, j < n = the length of every per-particle array (`check_lengths`); the
                // gathered offsets 3 i + c, 3 k + c and 2 k + c lie in their arrays (the
                // indices, below 2^31, gather as i32); PairStatic and Vector3<f64> are plain
                // f64 records.
                unsafe {
                    let kv = V::load_u32(kb.as_ptr().add(o));
                    let iv = V::gather_u32(pi.as_ptr(), kv);
                    let jv = V::gather_u32(pj.as_ptr(), kv);
                    let (i1, j1) = (V::offsets::<1>(iv), V::offsets::<1>(jv));
                    let (i3, j3, k3) = (
                        V::offsets::<3>(iv),
                        V::offsets::<3>(jv),
                        V::offsets::<3>(kv),
                    );
                    let k2 = V::offsets::<2>(kv);
                    let g = |b: *const f64, off: usize, idx: V::Idx| V::gather(b.add(off), idx);
                    for (c, &axis_c) in ax.iter().enumerate() {
                        let d = wrap_lanes(g(posp, c, j3) - g(posp, c, i3), axis_c);
                        st(&mut bi.d[c], o, d);
                        st(&mut bi.dv[c], o, g(velp, c, i3) - g(velp, c, j3));
                        st(&mut bi.w_i[c], o, g(omp, c, i3));
                        st(&mut bi.w_j[c], o, g(omp, c, j3));
                        st(&mut bi.spring[c], o, g(springp, c, k3));
                    }
                    st(&mut bi.r_i, o, g(radp, 0, i1));
                    st(&mut bi.r_j, o, g(radp, 0, j1));
                    st(&mut bi.r_eff, o, g(statp, 0, k2));
                    st(&mut bi.m_eff, o, g(statp, 1, k2));
                }
            }
            if !one_material {
                for (l, &k) in kb.iter().enumerate() {
                    let k = k as usize;
                    let (i, j) = (pi[k] as usize, pj[k] as usize);
                    bi.set_coeffs(l, &coeffs[material[i] as usize * nm + material[j] as usize]);
                }
            }
        } else {
            for (l, &k) in batch.iter().enumerate() {
                // l < LANES (a power of two); the mask only tells the compiler so.
                let l = l & (LANES - 1);
                let k = k as usize;
                debug_assert!(k < len);
                // SAFETY: `touching` holds indices < len (from `touching_pairs`); the list was
                // built for these particles (same count, checked in `step`), so i, j < n,
                // every per-particle array has length n (`check_lengths`), materials < nm
                // (`validate`).
                unsafe {
                    let (i, j) = (at(pi, k) as usize, at(pj, k) as usize);
                    let ps = at(stat, k);
                    let d = wrap.apply(at(pos, j) - at(pos, i));
                    let dv = at(vel, i) - at(vel, j);
                    let (wi, wj) = (at(omega, i), at(omega, j));
                    let sp = at(spring, k);
                    for c in 0..3 {
                        bi.d[c][l] = d[c];
                        bi.dv[c][l] = dv[c];
                        bi.w_i[c][l] = wi[c];
                        bi.w_j[c][l] = wj[c];
                        bi.spring[c][l] = sp[c];
                    }
                    bi.r_i[l] = at(radius, i);
                    bi.r_j[l] = at(radius, j);
                    bi.r_eff[l] = ps.r_eff_m;
                    bi.m_eff[l] = ps.m_eff_kg;
                    if !one_material {
                        bi.set_coeffs(
                            l,
                            &*coeffs
                                .as_ptr()
                                .add(at(material, i) as usize * nm + at(material, j) as usize),
                        );
                    }
                }
            }
        }
        contact_batch::<V>(&bi, dt, &mut bo);
        for (l, &k) in batch.iter().enumerate() {
            let l = l & (LANES - 1);
            let k = k as usize;
            let delta = bo.delta[l];
            let r_min = bi.r_i[l].min(bi.r_j[l]);
            if delta > limit * r_min {
                let frac = delta / r_min;
                if frac > limit && worst.is_none_or(|w| frac > w.0) {
                    worst = Some((frac, k, delta));
                }
            }
            let v = |a: &[[f64; LANES]; 3]| Vector3::new(a[0][l], a[1][l], a[2][l]);
            // SAFETY: k < chunk length.
            unsafe {
                *spring.as_mut_ptr().add(k) = v(&bo.spring);
                if !HW {
                    *out.as_mut_ptr().add(k) = PairOut {
                        force: v(&bo.force),
                        n_cross_ft: v(&bo.n_cross_ft),
                        arm_m: [bo.arm_i[l], bo.arm_j[l]],
                    };
                }
            }
        }
        if HW {
            let outp = out.as_mut_ptr();
            // The records: each `PairOut` is the 8 values (F, n x F_t, arm_i, arm_j) of one
            // lane, so a lane group's records are a transpose of 8 rows.
            for o in (0..batch.len()).step_by(V::LANES) {
                let rows = [
                    ld::<V>(&bo.force[0], o),
                    ld::<V>(&bo.force[1], o),
                    ld::<V>(&bo.force[2], o),
                    ld::<V>(&bo.n_cross_ft[0], o),
                    ld::<V>(&bo.n_cross_ft[1], o),
                    ld::<V>(&bo.n_cross_ft[2], o),
                    ld::<V>(&bo.arm_i, o),
                    ld::<V>(&bo.arm_j, o),
                ];
                let count = (batch.len() - o).min(V::LANES);
                // SAFETY: the records of the batch's pairs (k < chunk length), 64-byte
                // aligned (`PairOut`), 8 f64 each.
                unsafe {
                    V::store_records(
                        &rows,
                        |q| outp.add(batch[o + q] as usize) as *mut f64,
                        count,
                    )
                };
            }
        }
    }
    worst
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::contact::{hertz_mindlin_lever, ContactInput};
    use crate::dem::Material;
    use crate::simd::Level;
    use nalgebra::Vector3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A whole trajectory (frictional grains under gravity, a periodic axis, walls, list
    /// rebuilds) is bitwise the same with the code of the detected level (AVX2, or AVX-512's
    /// contact sweep with AVX2's touching sweep; either fill) and with the baseline code.
    #[test]
    fn detected_level_and_baseline_trajectories_are_bitwise_equal() {
        use crate::dem::{Dem, DemDomain, DemParams, Particles};
        // (level, fill): the baseline code, and the detected level's code with either
        // contact fill.
        let run = |(level, fill): (Level, u8)| {
            let _forced = simd::testing::force(level);
            FORCE_FILL.store(fill, std::sync::atomic::Ordering::Relaxed);
            let mut rng = ChaCha8Rng::seed_from_u64(9);
            let mut parts = Particles::default();
            let mut id = 0;
            for ix in 0..8 {
                for iy in 0..8 {
                    for iz in 0..4 {
                        let jit = |rng: &mut ChaCha8Rng| rng.random_range(-0.05e-3..0.05e-3);
                        let x = Vector3::new(
                            (ix as f64 + 0.5) * 1.0e-3 + jit(&mut rng),
                            (iy as f64 + 0.5) * 1.0e-3 + jit(&mut rng),
                            (iz as f64 + 0.5) * 1.0e-3 + jit(&mut rng),
                        );
                        parts.push_sphere(id, x, rng.random_range(0.4e-3..0.45e-3), 2500.0, 0);
                        let k = parts.len() - 1;
                        parts.vel[k] = Vector3::new(
                            rng.random_range(-0.3..0.3),
                            rng.random_range(-0.3..0.3),
                            rng.random_range(-0.3..0.3),
                        );
                        id += 1;
                    }
                }
            }
            let domain = DemDomain {
                size_m: [8e-3, 12e-3, 4e-3],
                periodic: [true, false, true],
            };
            let mut dem = Dem::new(domain, parts, vec![]);
            let params = DemParams {
                dt_s: 2e-6,
                gravity_m_s2: Vector3::new(0.0, -300.0, 0.0),
                fluid_density_kg_m3: 0.0,
                materials: vec![Material {
                    density_kg_m3: 2500.0,
                    youngs_modulus_pa: 1e8,
                    poisson_ratio: 0.24,
                    restitution: 0.65,
                    friction: 0.5,
                }],
                skin_m: 0.1e-3,
                max_overlap_fraction: 0.3,
                lubrication: None,
            };
            dem.step(&params, 1500).unwrap();
            FORCE_FILL.store(0, std::sync::atomic::Ordering::Relaxed);
            let springs = dem
                .contacts
                .pairs
                .iter()
                .filter(|c| c.spring_m.norm() > 0.0)
                .count();
            (
                bincode::serde::encode_to_vec(&dem, bincode::config::standard()).unwrap(),
                dem.neighbour_builds(),
                springs,
            )
        };
        let detected = simd::detected_level();
        let (gathers, builds, springs) = run((detected, 1));
        let (loads, _, _) = run((detected, 2));
        let (base, _, _) = run((Level::Baseline, 0));
        assert!(
            builds >= 2 && springs >= 50,
            "builds {builds}, springs {springs}"
        );
        assert!(
            gathers == base,
            "{detected:?} (hardware gathers) and baseline code differ"
        );
        assert!(
            loads == base,
            "{detected:?} (scalar fill) and baseline code differ"
        );
    }

    /// The frictionless kernel gives bitwise the frictionless results of the full one, in
    /// groups of one and two lanes (the batches of `lanes_match_the_scalar_law_bitwise` with
    /// mu = 0 in every lane run it at every level).
    #[test]
    fn frictionless_kernel_matches_the_full_kernel_bitwise() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let m = Material {
            density_kg_m3: 2500.0,
            youngs_modulus_pa: 1e9,
            poisson_ratio: 0.24,
            restitution: 0.65,
            friction: 0.0,
        };
        let k = PairCoeffs::new(&m, &m);
        for _ in 0..200 {
            let mut a = BatchIn::default();
            for l in 0..LANES {
                let (ri, rj) = (
                    rng.random_range(0.3e-3..0.5e-3),
                    rng.random_range(0.3e-3..0.5e-3),
                );
                let r = (ri + rj) * rng.random_range(0.95..0.9999);
                let dir = Vector3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                )
                .normalize();
                for c in 0..3 {
                    a.d[c][l] = dir[c] * r;
                    a.dv[c][l] = rng.random_range(-0.1..0.1);
                    a.w_i[c][l] = rng.random_range(-100.0..100.0);
                    a.w_j[c][l] = rng.random_range(-100.0..100.0);
                    a.spring[c][l] = rng.random_range(-1e-6..1e-6);
                }
                a.r_i[l] = ri;
                a.r_j[l] = rj;
                a.r_eff[l] = ri * rj / (ri + rj);
                a.m_eff[l] = rng.random_range(1e-7..1e-6);
                a.set_coeffs(l, &k);
            }
            let (mut full, mut normal) = (BatchOut::default(), BatchOut::default());
            let mut normal2 = BatchOut::default();
            contact_lanes::<Lanes<f64, 1>>(&a, 1e-7, &mut full);
            contact_lanes_normal::<Lanes<f64, 1>>(&a, &mut normal);
            contact_lanes_normal::<Lanes<f64, 2>>(&a, &mut normal2);
            let bits = |o: &BatchOut| {
                let mut v: Vec<u64> = Vec::new();
                for c in 0..3 {
                    v.extend(o.force[c].iter().map(|x| x.to_bits()));
                    v.extend(o.n_cross_ft[c].iter().map(|x| x.to_bits()));
                    v.extend(o.spring[c].iter().map(|x| x.to_bits()));
                }
                v.extend(
                    o.arm_i
                        .iter()
                        .chain(&o.arm_j)
                        .chain(&o.delta)
                        .map(|x| x.to_bits()),
                );
                v
            };
            assert_eq!(bits(&full), bits(&normal));
            assert_eq!(bits(&full), bits(&normal2));
            assert!(full.force[0].iter().any(|&f| f != 0.0));
        }
    }

    /// Every lane equals the scalar law bit for bit, with and without friction, in stick and
    /// in slip, at every level this processor has and with one-lane groups.
    #[test]
    fn lanes_match_the_scalar_law_bitwise() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut checked = [0usize; 3]; // frictionless, stick, slip
        for round in 0..400 {
            let mats = [
                Material {
                    density_kg_m3: 2500.0,
                    youngs_modulus_pa: 1e9,
                    poisson_ratio: 0.24,
                    restitution: 0.65,
                    friction: if round % 4 == 0 { 0.0 } else { 0.4 },
                },
                Material {
                    density_kg_m3: 2500.0,
                    youngs_modulus_pa: 5e8,
                    poisson_ratio: 0.3,
                    restitution: 0.9,
                    friction: 0.7,
                },
            ];
            let mut a = BatchIn::default();
            let mut want = Vec::new();
            for l in 0..LANES {
                let k = PairCoeffs::new(&mats[0], &mats[l % 2]);
                let ri = rng.random_range(0.3e-3..0.5e-3);
                let rj = rng.random_range(0.3e-3..0.5e-3);
                let dir = Vector3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                )
                .normalize();
                let d = dir * ((ri + rj) * rng.random_range(0.95..0.9999));
                let v = |rng: &mut ChaCha8Rng, s: f64| {
                    Vector3::new(
                        rng.random_range(-s..s),
                        rng.random_range(-s..s),
                        rng.random_range(-s..s),
                    )
                };
                let (dv, wi, wj) = (v(&mut rng, 0.1), v(&mut rng, 100.0), v(&mut rng, 100.0));
                // Small springs stick, large ones slip.
                let spring = v(&mut rng, if round % 2 == 0 { 1e-9 } else { 1e-5 });
                let (r_eff, m_eff) = (ri * rj / (ri + rj), rng.random_range(1e-7..1e-6));
                for c in 0..3 {
                    a.d[c][l] = d[c];
                    a.dv[c][l] = dv[c];
                    a.w_i[c][l] = wi[c];
                    a.w_j[c][l] = wj[c];
                    a.spring[c][l] = spring[c];
                }
                a.r_i[l] = ri;
                a.r_j[l] = rj;
                a.r_eff[l] = r_eff;
                a.m_eff[l] = m_eff;
                a.set_coeffs(l, &k);
                // The scalar path, exactly as the pair pass wrote it before batching.
                let r = d.norm_squared().sqrt();
                let n = d * (1.0 / r);
                let delta = ri + rj - r;
                let (arm_i, arm_j) = (ri - 0.5 * delta, rj - 0.5 * delta);
                let u = dv + (wi * arm_i + wj * arm_j).cross(&n);
                let input = ContactInput {
                    normal: n,
                    delta_m: delta,
                    r_eff_m: r_eff,
                    m_eff_kg: m_eff,
                    arm_i_m: arm_i,
                    arm_j_m: arm_j,
                    rel_vel_m_s: u,
                };
                let mut s = spring;
                let o = hertz_mindlin_lever(&input, &k, 1e-7, &mut s);
                let slid = k.mu > 0.0 && {
                    let mut s2 = spring;
                    s2 -= n * s2.dot(&n);
                    s2 += (u - n * u.dot(&n)) * 1e-7;
                    (s - s2).norm() > 0.0
                };
                checked[if k.mu == 0.0 {
                    0
                } else if slid {
                    2
                } else {
                    1
                }] += 1;
                want.push((o, s, arm_i, arm_j, delta));
            }
            let mut runs: Vec<fn(&BatchIn, f64, &mut BatchOut)> = vec![
                contact_batch::<Lanes<f64, 1>>,
                // SAFETY: baseline instructions only.
                |a, dt, o| unsafe { base::batch(a, dt, o) },
            ];
            #[cfg(target_arch = "x86_64")]
            if simd::detected_level().avx2() {
                // SAFETY: the processor has AVX2 and FMA (checked).
                runs.push(|a, dt, o| unsafe { avx2::batch(a, dt, o) });
            }
            #[cfg(target_arch = "x86_64")]
            if simd::detected_level().avx512() {
                // SAFETY: the processor has AVX-512F (checked).
                runs.push(|a, dt, o| unsafe { avx512::batch(a, dt, o) });
            }
            for run in runs {
                let mut o = BatchOut::default();
                run(&a, 1e-7, &mut o);
                for (l, (w, s, arm_i, arm_j, delta)) in want.iter().enumerate() {
                    for c in 0..3 {
                        assert_eq!(o.force[c][l].to_bits(), w.force[c].to_bits(), "force");
                        assert_eq!(
                            o.n_cross_ft[c][l].to_bits(),
                            w.n_cross_ft[c].to_bits(),
                            "n x ft"
                        );
                        assert_eq!(o.spring[c][l].to_bits(), s[c].to_bits(), "spring");
                    }
                    assert_eq!(o.arm_i[l].to_bits(), arm_i.to_bits());
                    assert_eq!(o.arm_j[l].to_bits(), arm_j.to_bits());
                    assert_eq!(o.delta[l].to_bits(), delta.to_bits());
                }
            }
        }
        assert!(
            checked.iter().all(|&c| c > 100),
            "cases covered: {checked:?}"
        );
    }
}
