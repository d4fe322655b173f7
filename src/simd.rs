//! What the fluid and particle kernels share to run one source at several instruction-set
//! levels: the level this processor supports ([`Level`], detected once per process), lane
//! groups to write the arithmetic over once (the crate-internal traits `Arith`, `Real`,
//! `LaneIo`, and `F64Lanes` for the selects and gathers of the contact sweeps), implemented
//! as plain arrays for the baseline build (`Lanes`) and as AVX2 / AVX-512 registers with one
//! intrinsic per operation, and the raw pointer that rayon tasks share to write disjoint parts
//! of one array (`SyncPtr`).
//!
//! Every implementation of an operation is the same IEEE 754 operation on every lane (add,
//! subtract, multiply, divide and square root correctly rounded; fused multiply-adds only
//! where the code calls `mul_add`, a correctly rounded library call in the baseline; selects,
//! negation and absolute value move bits), and Rust never contracts `a * b + c` into a fused
//! multiply-add. So a kernel written over these traits gives bitwise the same results at every
//! level and group width, and a run resumed on another machine goes on with the same bits.

// Lane loops index several arrays at once.
#![allow(clippy::needless_range_loop)]

use std::ops::{Add, Div, Mul, Neg, Sub};
use std::sync::OnceLock;

/// The instruction sets the kernels are compiled for, in increasing order; each level
/// includes the ones below it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Level {
    /// The x86-64 baseline (SSE2), or any other architecture.
    Baseline,
    /// AVX2, FMA and F16C.
    Avx2,
    /// AVX-512F, besides AVX2 and FMA (every processor with AVX-512F has both).
    Avx512,
}

impl Level {
    /// Whether the AVX2 (and FMA) instructions may run at this level.
    #[inline]
    pub fn avx2(self) -> bool {
        self >= Level::Avx2
    }

    /// Whether the AVX-512F instructions may run at this level.
    #[inline]
    pub fn avx512(self) -> bool {
        self >= Level::Avx512
    }
}

/// The level the kernels run at: the highest this processor supports ([`detected_level`]), or
/// in unit tests the one forced by `testing::force`.
#[inline]
pub fn level() -> Level {
    #[cfg(test)]
    {
        if let Some(l) = testing::forced() {
            return l;
        }
    }
    detected_level()
}

/// The highest level this processor supports, detected on the first call.
pub fn detected_level() -> Level {
    static DETECTED: OnceLock<Level> = OnceLock::new();
    *DETECTED.get_or_init(detect)
}

fn detect() -> Level {
    #[cfg(target_arch = "x86_64")]
    {
        // F16C (the half-float conversions of 16-bit fluid storage) came with or before AVX2
        // on every x86 processor; it is checked all the same.
        let avx2 = std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("fma")
            && std::is_x86_feature_detected!("f16c");
        if avx2 && std::is_x86_feature_detected!("avx512f") {
            return Level::Avx512;
        }
        if avx2 {
            return Level::Avx2;
        }
    }
    Level::Baseline
}

/// Whether the processor's CPUID vendor string is "AuthenticAMD" (false on other
/// architectures), detected on the first call.
pub fn cpu_is_amd() -> bool {
    static AMD: OnceLock<bool> = OnceLock::new();
    *AMD.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: CPUID leaf 0 exists on every x86-64 processor.
            #[allow(unused_unsafe)]
            let r = unsafe { std::arch::x86_64::__cpuid(0) };
            let mut v = [0u8; 12];
            v[..4].copy_from_slice(&r.ebx.to_le_bytes());
            v[4..8].copy_from_slice(&r.edx.to_le_bytes());
            v[8..].copy_from_slice(&r.ecx.to_le_bytes());
            &v == b"AuthenticAMD"
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    })
}

/// Unit tests run the kernels at a lower level than the processor's through this.
#[cfg(test)]
pub(crate) mod testing {
    use super::Level;
    use std::sync::atomic::{AtomicU8, Ordering};
    use std::sync::{Mutex, MutexGuard};

    /// The forced level as `Level as u8`, or `u8::MAX` for none.
    static FORCED: AtomicU8 = AtomicU8::new(u8::MAX);
    /// Held while a level is forced, so that two tests forcing levels take turns.
    static TURN: Mutex<()> = Mutex::new(());

    /// A forced level, in force until dropped.
    pub(crate) struct Forced(#[allow(dead_code)] MutexGuard<'static, ()>);

    impl Drop for Forced {
        fn drop(&mut self) {
            FORCED.store(u8::MAX, Ordering::SeqCst);
        }
    }

    /// Runs the kernels at `level` (at most the detected one) until the result is dropped;
    /// waits while another test forces a level. Tests that do not force a level and run at
    /// the same time run at `level` too, which changes none of their bits.
    pub(crate) fn force(level: Level) -> Forced {
        assert!(
            level <= super::detected_level(),
            "{level:?} is not supported here"
        );
        let turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
        FORCED.store(level as u8, Ordering::SeqCst);
        Forced(turn)
    }

    pub(super) fn forced() -> Option<Level> {
        match FORCED.load(Ordering::Relaxed) {
            0 => Some(Level::Baseline),
            1 => Some(Level::Avx2),
            2 => Some(Level::Avx512),
            _ => None,
        }
    }
}

/// A raw pointer that rayon tasks may share, to write disjoint parts of one array from
/// several tasks (ranges whose lengths differ, or scattered elements that no two tasks touch).
#[derive(Clone, Copy)]
pub(crate) struct SyncPtr<T>(*mut T);

// SAFETY: a `SyncPtr` is only dereferenced at elements (or through sub-slices) that no two
// tasks access at the same time; each user states why its accesses are disjoint.
unsafe impl<T: Send> Send for SyncPtr<T> {}
// SAFETY: as above.
unsafe impl<T: Send> Sync for SyncPtr<T> {}

impl<T> SyncPtr<T> {
    /// The start of `v`.
    #[inline(always)]
    pub(crate) fn new(v: &mut [T]) -> Self {
        Self(v.as_mut_ptr())
    }

    /// The pointer.
    #[inline(always)]
    pub(crate) fn get(&self) -> *mut T {
        self.0
    }

    /// The sub-slice `a..b`.
    ///
    /// # Safety
    /// `a <= b <=` the length of the slice this was made from, which must outlive the result,
    /// and no two live results (or other accesses through this pointer) may overlap.
    #[allow(clippy::mut_from_ref)]
    #[inline(always)]
    pub(crate) unsafe fn slice(&self, a: usize, b: usize) -> &mut [T] {
        // SAFETY: the caller guarantees the range is in bounds and not aliased.
        unsafe { std::slice::from_raw_parts_mut(self.0.add(a), b - a) }
    }
}

/// Lane-wise arithmetic: a scalar (f32, f64) or a group of them ([`Lanes`], or one SIMD
/// register). Kernels are written once over this trait; every lane of a group runs exactly
/// the scalar sequence of IEEE operations, so the group width changes no bit of the result.
pub(crate) trait Arith:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self>
{
    /// The scalar of one lane.
    type S: Real;
    /// Every lane set to `v`.
    fn splat(v: Self::S) -> Self;
    /// `self * a + b` with one rounding (IEEE fused multiply-add) on every lane: one
    /// instruction with FMA hardware, a correctly rounded library call (`fmaf`, `fma`)
    /// without it, so that every level gives the same bits.
    fn mul_add(self, a: Self, b: Self) -> Self;
}

/// What the fluid step's observing variant needs of a lane group besides [`Arith`]: a screen
/// (which lanes are not <= 0) and the lanes added into eight f64 accumulators. Both are exact,
/// lane by lane, so they give the same result at every level and group width.
pub(crate) trait Observe: Copy {
    /// Bit l set where lane l is not <= 0 (greater than zero, or NaN).
    fn not_le_zero(self) -> u32;
    /// Add lane l, widened to f64 (exact), to `acc[(at + l) % 8]`, in lane order; `at` is a
    /// multiple of the group width, or of 8 for groups wider than 8.
    fn add_to_f64(self, acc: &mut [f64; 8], at: usize);
}

/// 1 unless the comparison with zero says less or equal (so 1 for NaN).
#[inline(always)]
fn not_le_zero(c: Option<std::cmp::Ordering>) -> u32 {
    use std::cmp::Ordering::{Equal, Less};
    (!matches!(c, Some(Less | Equal))) as u32
}

impl Observe for f32 {
    #[inline(always)]
    fn not_le_zero(self) -> u32 {
        not_le_zero(self.partial_cmp(&0.0))
    }
    #[inline(always)]
    fn add_to_f64(self, acc: &mut [f64; 8], at: usize) {
        acc[at % 8] += self as f64;
    }
}

impl Observe for f64 {
    #[inline(always)]
    fn not_le_zero(self) -> u32 {
        not_le_zero(self.partial_cmp(&0.0))
    }
    #[inline(always)]
    fn add_to_f64(self, acc: &mut [f64; 8], at: usize) {
        acc[at % 8] += self;
    }
}

impl<T: Real, const N: usize> Observe for Lanes<T, N> {
    #[inline(always)]
    fn not_le_zero(self) -> u32 {
        let zero = T::default();
        let mut bits = 0;
        for l in 0..N {
            bits |= not_le_zero(self.0[l].partial_cmp(&zero)) << l;
        }
        bits
    }
    #[inline(always)]
    fn add_to_f64(self, acc: &mut [f64; 8], at: usize) {
        for l in 0..N {
            acc[(at + l) % 8] += self.0[l].to_f64();
        }
    }
}

/// The precisions the kernels run in (f32, f64), with their lane group at each level.
pub(crate) trait Real:
    Arith<S = Self> + Send + Sync + Default + PartialOrd + 'static
{
    /// One lane group of this precision as a plain array of the width of an SSE2 register
    /// (4 f32 or 2 f64), for the baseline build.
    type V: Arith<S = Self> + LaneIo<Self> + Observe;
    /// One AVX register (8 f32 or 4 f64), for code compiled with AVX2 and FMA only.
    #[cfg(target_arch = "x86_64")]
    type Y: Arith<S = Self> + LaneIo<Self> + Observe;
    /// One AVX-512 register (16 f32 or 8 f64), for code compiled with AVX-512F only.
    #[cfg(target_arch = "x86_64")]
    type W: Arith<S = Self> + LaneIo<Self> + Observe;
    /// `v` rounded to this precision.
    fn from_f64(v: f64) -> Self;
    /// `self` as f64 (exact).
    fn to_f64(self) -> f64;
}

/// Unaligned loads and stores of a lane group from and to memory.
pub(crate) trait LaneIo<T> {
    /// Lanes in the group.
    const LANES: usize;
    /// # Safety
    /// `p` valid for `LANES` reads.
    unsafe fn load(p: *const T) -> Self;
    /// # Safety
    /// `p` valid for `LANES` writes.
    unsafe fn store(self, p: *mut T);
}

/// For each mask of up to 4 lanes (lane `l` at bit `l`), the set lanes in order, then
/// padding: a lane compaction as one table load (the sweeps that keep some lanes of a group
/// store these indices, offset by the group's start, and advance by the mask's popcount).
pub(crate) static COMPRESS_LANES: [[u32; 4]; 16] = {
    let mut t = [[0u32; 4]; 16];
    let mut mask = 0;
    while mask < 16 {
        let mut n = 0;
        let mut l = 0;
        while l < 4 {
            if mask >> l & 1 == 1 {
                t[mask][n] = l as u32;
                n += 1;
            }
            l += 1;
        }
        mask += 1;
    }
    t
};

/// For each mask of up to 4 lanes, the number of set lanes below each lane: where lane `l`
/// lands in a compaction by [`COMPRESS_LANES`].
pub(crate) static PREFIX_LANES: [[u32; 4]; 16] = {
    let mut t = [[0u32; 4]; 16];
    let mut mask = 0;
    while mask < 16 {
        let mut n = 0;
        let mut l = 0;
        while l < 4 {
            t[mask][l] = n;
            n += (mask >> l & 1) as u32;
            l += 1;
        }
        mask += 1;
    }
    t
};

/// The f64 operations of the contact sweeps besides [`Arith`]: square root, absolute value,
/// comparisons and selects, and gathers through element offsets. Every one is exact or
/// correctly rounded, lane by lane, as the scalar operation it stands for.
pub(crate) trait F64Lanes: Arith<S = f64> + LaneIo<f64> + Neg<Output = Self> {
    /// A comparison's result, one flag per lane.
    type Mask: Copy;
    /// `LANES` u32 values.
    type U32: Copy;
    /// `LANES` element offsets, for [`F64Lanes::gather`].
    type Idx: Copy;
    /// IEEE square root on every lane.
    fn sqrt(self) -> Self;
    /// `|x|` on every lane (clears the sign bit).
    fn abs(self) -> Self;
    /// `self > o` (false where either is NaN).
    fn gt(self, o: Self) -> Self::Mask;
    /// `self < o` (false where either is NaN).
    fn lt(self, o: Self) -> Self::Mask;
    /// `!(self >= o)` (true where either is NaN).
    fn not_ge(self, o: Self) -> Self::Mask;
    /// `a` where `m` is set, else `b`.
    fn select(m: Self::Mask, a: Self, b: Self) -> Self;
    /// `a` where `m` is set, else +0 (`select(m, a, +0)`, one bitwise and).
    fn keep(m: Self::Mask, a: Self) -> Self;
    /// The mask as bits, lane `l` at bit `l`.
    fn bits(m: Self::Mask) -> u32;
    /// # Safety
    /// `p` valid for `LANES` reads.
    unsafe fn load_u32(p: *const u32) -> Self::U32;
    /// # Safety
    /// `p` valid for `LANES` writes.
    unsafe fn store_u32(v: Self::U32, p: *mut u32);
    /// `v + s` on every lane (wrapping).
    fn add_u32(v: Self::U32, s: u32) -> Self::U32;
    /// `base[k]` for every lane's `k`.
    ///
    /// # Safety
    /// Every `base + k` valid for a read.
    unsafe fn gather_u32(base: *const u32, k: Self::U32) -> Self::U32;
    /// `M v` on every lane, as element offsets (`M` is 1, 2 or 3).
    fn offsets<const M: u32>(v: Self::U32) -> Self::Idx;
    /// `base[i]` for every lane's offset `i`.
    ///
    /// # Safety
    /// Every `base + i` valid for a read.
    unsafe fn gather(base: *const f64, i: Self::Idx) -> Self;
    /// The first four values of every lane's record at `base + S k` (`k` the lane's value of
    /// the `LANES` u32 at `k`), as four lane groups: group `r` holds value `r` of each record.
    /// Scalar-addressed loads and a transpose, for records read whole where the processor's
    /// gathers are slow.
    ///
    /// # Safety
    /// `k` valid for `LANES` reads; every `base + S k .. base + S k + 4` readable.
    unsafe fn load_rows<const S: usize>(base: *const f64, k: *const u32) -> [Self; 4];
    /// Writes lane `q` of the eight `rows` to the eight consecutive values at `rec(q)`, for
    /// `q < count` (a transpose: row `r` goes to `rec(q) + r`).
    ///
    /// # Safety
    /// `count <= LANES`; every `rec(q)` valid for 8 writes and 32-byte aligned.
    unsafe fn store_records(rows: &[Self; 8], rec: impl Fn(usize) -> *mut f64, count: usize);
}

impl Arith for f32 {
    type S = f32;
    #[inline(always)]
    fn splat(v: f32) -> Self {
        v
    }
    #[inline(always)]
    fn mul_add(self, a: Self, b: Self) -> Self {
        f32::mul_add(self, a, b)
    }
}

impl Arith for f64 {
    type S = f64;
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn mul_add(self, a: Self, b: Self) -> Self {
        f64::mul_add(self, a, b)
    }
}

impl Real for f32 {
    type V = Lanes<f32, 4>;
    #[cfg(target_arch = "x86_64")]
    type Y = x86::F32x8;
    #[cfg(target_arch = "x86_64")]
    type W = x86::F32x16;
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
    type V = Lanes<f64, 2>;
    #[cfg(target_arch = "x86_64")]
    type Y = x86::F64x4;
    #[cfg(target_arch = "x86_64")]
    type W = x86::F64x8;
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
}

/// How the fluid stores a population in memory: the element type, the precision it is
/// computed in ([`Stored::R`]), and the lane groups of that precision that load and store it at
/// each level. f32 and f64 are stored as they are computed; [`half::f16`] holds an f32 value
/// `v` as the IEEE binary16 number nearest to `v * 2^15` ([`F16_SCALE`]).
///
/// The lane groups' loads and stores convert without scaling: a kernel sees the values in
/// storage units, times [`Stored::SCALE`], and scales its constants instead (one multiply per
/// constant rather than one per population; exact, since the scale is a power of two). The
/// scalar methods below give and take the values themselves.
pub(crate) trait Stored: Copy + Default + Send + Sync + 'static {
    /// The precision the kernels compute in.
    type R: Real;
    /// Storage units per unit of the value: 1, or 2^15 for binary16.
    const SCALE: f64;
    /// The baseline lane group.
    type V: Arith<S = Self::R> + LaneIo<Self::R> + LaneIo<Self> + Observe;
    /// The AVX2 lane group.
    #[cfg(target_arch = "x86_64")]
    type Y: Arith<S = Self::R> + LaneIo<Self::R> + LaneIo<Self> + Observe;
    /// The AVX-512 lane group.
    #[cfg(target_arch = "x86_64")]
    type W: Arith<S = Self::R> + LaneIo<Self::R> + LaneIo<Self> + Observe;
    /// The stored value in the working precision (exact).
    fn to_real(self) -> Self::R;
    /// A working-precision value rounded to storage (to nearest, ties to even).
    fn from_real(v: Self::R) -> Self;
    /// The stored value as f64 (exact).
    fn widen(self) -> f64;
    /// An f64 value rounded to storage once (to nearest, ties to even).
    fn narrow(v: f64) -> Self;
    /// `self + k`, computed in the working precision and rounded to storage.
    #[inline(always)]
    fn add_real(self, k: Self::R) -> Self {
        Self::from_real(self.to_real() + k)
    }
    /// `narrow(widen(self) + k)`: the value plus an f64 wall constant, rounded once. With
    /// `k = +0` (the periodic and resting-wall ends of a row, most of them) no conversion is
    /// needed: the sum is the value itself, except that -0 becomes +0 (and a NaN is left to
    /// the general path), so that branch gives the same bits.
    #[inline(always)]
    fn add_wide(self, k: f64) -> Self {
        if k.to_bits() == 0 {
            self.plus_zero()
        } else {
            Self::narrow(self.widen() + k)
        }
    }
    /// `narrow(widen(self) + 0.0)`, bit for bit.
    fn plus_zero(self) -> Self;
}

/// The scale of 16-bit storage: a stored binary16 number is the value times 2^15.
///
/// Why: the fluid stores g_i = f_i - w_i, whose magnitude stays below 2 wherever the guard
/// passes (density within [0.5, 2]), while the small deviations of a fluid near rest are
/// 1e-4 to 1e-7; binary16 is normal from 6.1e-5 to 65504, so 2^15 puts |g| < 2 below the
/// largest finite value and deviations down to 2e-9 in the normal range (FluidX3D's FP16S
/// storage uses the same shift by w_i and scale; Lehmann et al. 2022). A power of two, so the
/// scaling itself never rounds.
pub(crate) const F16_SCALE: f32 = 32768.0;

/// f32 and f64: stored as computed, with [`Real`]'s lane groups.
macro_rules! stored_as_computed {
    ($t:ty) => {
        impl Stored for $t {
            type R = $t;
            const SCALE: f64 = 1.0;
            type V = <$t as Real>::V;
            #[cfg(target_arch = "x86_64")]
            type Y = <$t as Real>::Y;
            #[cfg(target_arch = "x86_64")]
            type W = <$t as Real>::W;
            #[inline(always)]
            fn to_real(self) -> $t {
                self
            }
            #[inline(always)]
            fn from_real(v: $t) -> Self {
                v
            }
            #[inline(always)]
            fn widen(self) -> f64 {
                self as f64
            }
            #[inline(always)]
            fn narrow(v: f64) -> Self {
                v as $t
            }
            #[inline(always)]
            fn plus_zero(self) -> Self {
                // Exact but for -0 + 0 = +0, in either precision (a NaN stays a NaN of the
                // same payload, quieted, as through f64).
                self + 0.0
            }
        }
    };
}
stored_as_computed!(f32);
stored_as_computed!(f64);

impl Stored for half::f16 {
    type R = f32;
    const SCALE: f64 = F16_SCALE as f64;
    type V = Lanes<f32, 4>;
    #[cfg(target_arch = "x86_64")]
    type Y = x86::F32x8;
    #[cfg(target_arch = "x86_64")]
    type W = x86::F32x16;
    #[inline(always)]
    fn to_real(self) -> f32 {
        self.to_f32() * (1.0 / F16_SCALE)
    }
    #[inline(always)]
    fn from_real(v: f32) -> Self {
        half::f16::from_f32(v * F16_SCALE)
    }
    #[inline(always)]
    fn widen(self) -> f64 {
        self.to_real() as f64
    }
    #[inline(always)]
    fn narrow(v: f64) -> Self {
        // One rounding, straight from f64 (the scaling is exact).
        half::f16::from_f64(v * F16_SCALE as f64)
    }
    #[inline(always)]
    fn plus_zero(self) -> Self {
        // The scaling is a power of two and every binary16 value is exact in f32 and f64, so
        // the round trip returns the value; -0 comes back as +0. A NaN takes the round trip
        // (its payload through the conversions).
        if self.is_nan() {
            Self::narrow(self.widen() + 0.0)
        } else if self.to_bits() == 0x8000 {
            half::f16::from_bits(0)
        } else {
            self
        }
    }
}

impl LaneIo<half::f16> for Lanes<f32, 4> {
    const LANES: usize = 4;
    #[inline(always)]
    unsafe fn load(p: *const half::f16) -> Self {
        // SAFETY: the caller guarantees 4 readable values at p.
        let h = unsafe { std::ptr::read_unaligned(p as *const [half::f16; 4]) };
        Lanes(h.map(half::f16::to_f32))
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut half::f16) {
        // SAFETY: the caller guarantees 4 writable values at p.
        unsafe {
            std::ptr::write_unaligned(p as *mut [half::f16; 4], self.0.map(half::f16::from_f32))
        }
    }
}

/// `N` values of one quantity, operated on lane by lane: the baseline build's lane group.
/// Written as plain array loops that LLVM turns into one vector instruction per operation
/// where it can; `mul_add` is one `fmaf` / `fma` call per lane (glibc picks the FMA
/// instruction where the CPU has it). With `N = 1` it is the scalar code.
#[derive(Clone, Copy)]
#[repr(transparent)]
pub(crate) struct Lanes<T, const N: usize>(pub [T; N]);

macro_rules! lane_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl<T: Real, const N: usize> $tr for Lanes<T, N> {
            type Output = Self;
            #[inline(always)]
            fn $f(self, o: Self) -> Self {
                let mut r = self.0;
                for l in 0..N {
                    r[l] = r[l] $op o.0[l];
                }
                Lanes(r)
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);
lane_op!(Div, div, /);

impl<const N: usize> Neg for Lanes<f64, N> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        Lanes(self.0.map(|x| -x))
    }
}

impl<T: Real, const N: usize> Arith for Lanes<T, N> {
    type S = T;
    #[inline(always)]
    fn splat(v: T) -> Self {
        Lanes([v; N])
    }
    #[inline(always)]
    fn mul_add(self, a: Self, b: Self) -> Self {
        let mut r = self.0;
        for l in 0..N {
            r[l] = r[l].mul_add(a.0[l], b.0[l]);
        }
        Lanes(r)
    }
}

impl<T: Copy, const N: usize> LaneIo<T> for Lanes<T, N> {
    const LANES: usize = N;
    #[inline(always)]
    unsafe fn load(p: *const T) -> Self {
        // SAFETY: the caller guarantees N readable values at p.
        Lanes(unsafe { std::ptr::read_unaligned(p as *const [T; N]) })
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut T) {
        // SAFETY: the caller guarantees N writable values at p.
        unsafe { std::ptr::write_unaligned(p as *mut [T; N], self.0) }
    }
}

impl<const N: usize> F64Lanes for Lanes<f64, N> {
    type Mask = [bool; N];
    type U32 = [u32; N];
    type Idx = [usize; N];
    #[inline(always)]
    fn sqrt(self) -> Self {
        Lanes(self.0.map(f64::sqrt))
    }
    #[inline(always)]
    fn abs(self) -> Self {
        Lanes(self.0.map(f64::abs))
    }
    #[inline(always)]
    fn gt(self, o: Self) -> [bool; N] {
        let mut m = [false; N];
        for l in 0..N {
            m[l] = self.0[l] > o.0[l];
        }
        m
    }
    #[inline(always)]
    fn lt(self, o: Self) -> [bool; N] {
        let mut m = [false; N];
        for l in 0..N {
            m[l] = self.0[l] < o.0[l];
        }
        m
    }
    #[inline(always)]
    fn not_ge(self, o: Self) -> [bool; N] {
        let mut m = [false; N];
        for l in 0..N {
            let ge = self.0[l] >= o.0[l];
            m[l] = !ge;
        }
        m
    }
    #[inline(always)]
    fn select(m: [bool; N], a: Self, b: Self) -> Self {
        let mut r = b.0;
        for l in 0..N {
            if m[l] {
                r[l] = a.0[l];
            }
        }
        Lanes(r)
    }
    #[inline(always)]
    fn keep(m: [bool; N], a: Self) -> Self {
        Self::select(m, a, Lanes([0.0; N]))
    }
    #[inline(always)]
    fn bits(m: [bool; N]) -> u32 {
        let mut b = 0;
        for (l, &on) in m.iter().enumerate() {
            b |= (on as u32) << l;
        }
        b
    }
    #[inline(always)]
    unsafe fn load_u32(p: *const u32) -> [u32; N] {
        // SAFETY: the caller guarantees N readable values at p.
        unsafe { std::ptr::read_unaligned(p as *const [u32; N]) }
    }
    #[inline(always)]
    unsafe fn store_u32(v: [u32; N], p: *mut u32) {
        // SAFETY: the caller guarantees N writable values at p.
        unsafe { std::ptr::write_unaligned(p as *mut [u32; N], v) }
    }
    #[inline(always)]
    fn add_u32(v: [u32; N], s: u32) -> [u32; N] {
        v.map(|x| x.wrapping_add(s))
    }
    #[inline(always)]
    unsafe fn gather_u32(base: *const u32, k: [u32; N]) -> [u32; N] {
        // SAFETY: the caller guarantees every base + k readable.
        k.map(|k| unsafe { *base.add(k as usize) })
    }
    #[inline(always)]
    fn offsets<const M: u32>(v: [u32; N]) -> [usize; N] {
        v.map(|x| M as usize * x as usize)
    }
    #[inline(always)]
    unsafe fn gather(base: *const f64, i: [usize; N]) -> Self {
        // SAFETY: the caller guarantees every base + i readable.
        Lanes(i.map(|i| unsafe { *base.add(i) }))
    }
    #[inline(always)]
    unsafe fn load_rows<const S: usize>(base: *const f64, k: *const u32) -> [Self; 4] {
        let mut rows = [Lanes([0.0; N]); 4];
        for l in 0..N {
            // SAFETY: the caller guarantees N indices at k and 4 readable values per record.
            unsafe {
                let p = base.add(S * *k.add(l) as usize);
                for (r, row) in rows.iter_mut().enumerate() {
                    row.0[l] = *p.add(r);
                }
            }
        }
        rows
    }
    #[inline(always)]
    unsafe fn store_records(rows: &[Self; 8], rec: impl Fn(usize) -> *mut f64, count: usize) {
        for q in 0..count {
            let p = rec(q);
            for (r, row) in rows.iter().enumerate() {
                // SAFETY: the caller guarantees 8 writable values at p.
                unsafe { *p.add(r) = row.0[q] };
            }
        }
    }
}

/// Lane groups as AVX-512 and AVX registers, one intrinsic per operation (the same IEEE
/// operations as the scalar code, so bitwise the same results). The array-based [`Lanes`]
/// relies on LLVM's SLP vectoriser, which gives up on large kernels (the fluid's partially
/// saturated collision came out as scalar code with thousands of spills); these cannot.
///
/// Only for code compiled with `avx512f` (F32x16, F64x8) or `avx2`, `fma` and `f16c` (F32x8, F64x4)
/// that runs after [`level`] found that feature: the intrinsics are called without a check.
// The AVX-512 intrinsics are stable since Rust 1.89, the crate's declared rust-version.
#[cfg(target_arch = "x86_64")]
pub(crate) mod x86 {
    use super::{Arith, F64Lanes, LaneIo, Observe};
    use std::arch::x86_64::*;
    use std::ops::{Add, Div, Mul, Neg, Sub};

    /// 16 f32 in an AVX-512 register.
    #[derive(Clone, Copy)]
    #[repr(transparent)]
    pub(crate) struct F32x16(__m512);
    /// 8 f64 in an AVX-512 register.
    #[derive(Clone, Copy)]
    #[repr(transparent)]
    pub(crate) struct F64x8(__m512d);
    /// 8 f32 in an AVX register.
    #[derive(Clone, Copy)]
    #[repr(transparent)]
    pub(crate) struct F32x8(__m256);
    /// 4 f64 in an AVX register.
    #[derive(Clone, Copy)]
    #[repr(transparent)]
    pub(crate) struct F64x4(__m256d);

    macro_rules! ops {
        ($t:ident, $s:ty, $add:ident, $sub:ident, $mul:ident, $div:ident, $fma:ident, $set1:ident, $load:ident, $store:ident, $n:literal) => {
            impl Add for $t {
                type Output = Self;
                #[inline(always)]
                fn add(self, o: Self) -> Self {
                    // SAFETY: only used where the type's feature is present (module doc).
                    unsafe { $t($add(self.0, o.0)) }
                }
            }
            impl Sub for $t {
                type Output = Self;
                #[inline(always)]
                fn sub(self, o: Self) -> Self {
                    // SAFETY: as above.
                    unsafe { $t($sub(self.0, o.0)) }
                }
            }
            impl Mul for $t {
                type Output = Self;
                #[inline(always)]
                fn mul(self, o: Self) -> Self {
                    // SAFETY: as above.
                    unsafe { $t($mul(self.0, o.0)) }
                }
            }
            impl Div for $t {
                type Output = Self;
                #[inline(always)]
                fn div(self, o: Self) -> Self {
                    // SAFETY: as above.
                    unsafe { $t($div(self.0, o.0)) }
                }
            }
            impl Arith for $t {
                type S = $s;
                #[inline(always)]
                fn splat(v: $s) -> Self {
                    // SAFETY: as above.
                    unsafe { $t($set1(v)) }
                }
                #[inline(always)]
                fn mul_add(self, a: Self, b: Self) -> Self {
                    // SAFETY: as above (the AVX2 kernels are compiled with, and run after a
                    // check for, FMA too).
                    unsafe { $t($fma(self.0, a.0, b.0)) }
                }
            }
            impl LaneIo<$s> for $t {
                const LANES: usize = $n;
                #[inline(always)]
                unsafe fn load(p: *const $s) -> Self {
                    unsafe { $t($load(p)) }
                }
                #[inline(always)]
                unsafe fn store(self, p: *mut $s) {
                    unsafe { $store(p, self.0) }
                }
            }
        };
    }
    ops!(
        F32x16,
        f32,
        _mm512_add_ps,
        _mm512_sub_ps,
        _mm512_mul_ps,
        _mm512_div_ps,
        _mm512_fmadd_ps,
        _mm512_set1_ps,
        _mm512_loadu_ps,
        _mm512_storeu_ps,
        16
    );
    ops!(
        F64x8,
        f64,
        _mm512_add_pd,
        _mm512_sub_pd,
        _mm512_mul_pd,
        _mm512_div_pd,
        _mm512_fmadd_pd,
        _mm512_set1_pd,
        _mm512_loadu_pd,
        _mm512_storeu_pd,
        8
    );
    ops!(
        F32x8,
        f32,
        _mm256_add_ps,
        _mm256_sub_ps,
        _mm256_mul_ps,
        _mm256_div_ps,
        _mm256_fmadd_ps,
        _mm256_set1_ps,
        _mm256_loadu_ps,
        _mm256_storeu_ps,
        8
    );
    ops!(
        F64x4,
        f64,
        _mm256_add_pd,
        _mm256_sub_pd,
        _mm256_mul_pd,
        _mm256_div_pd,
        _mm256_fmadd_pd,
        _mm256_set1_pd,
        _mm256_loadu_pd,
        _mm256_storeu_pd,
        4
    );

    // The observing step's screen and mass accumulators ([`super::Observe`]): an unordered
    // not-less-or-equal compare (true for NaN) and exact widenings to f64.
    impl Observe for F32x8 {
        #[inline(always)]
        fn not_le_zero(self) -> u32 {
            // SAFETY: as for the arithmetic (module doc).
            unsafe {
                _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_NLE_UQ>(self.0, _mm256_setzero_ps())) as u32
            }
        }
        #[inline(always)]
        fn add_to_f64(self, acc: &mut [f64; 8], at: usize) {
            debug_assert!(at.is_multiple_of(8));
            // SAFETY: as above; `acc` holds 8 values.
            unsafe {
                let lo = _mm256_cvtps_pd(_mm256_castps256_ps128(self.0));
                let hi = _mm256_cvtps_pd(_mm256_extractf128_ps::<1>(self.0));
                let p = acc.as_mut_ptr();
                _mm256_storeu_pd(p, _mm256_add_pd(_mm256_loadu_pd(p), lo));
                _mm256_storeu_pd(p.add(4), _mm256_add_pd(_mm256_loadu_pd(p.add(4)), hi));
            }
        }
    }
    impl Observe for F64x4 {
        #[inline(always)]
        fn not_le_zero(self) -> u32 {
            // SAFETY: as for the arithmetic (module doc).
            unsafe {
                _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_NLE_UQ>(self.0, _mm256_setzero_pd())) as u32
            }
        }
        #[inline(always)]
        fn add_to_f64(self, acc: &mut [f64; 8], at: usize) {
            debug_assert!(at.is_multiple_of(4));
            // SAFETY: as above; at % 8 is 0 or 4, so four values from there lie in `acc`.
            unsafe {
                let p = acc.as_mut_ptr().add(at % 8);
                _mm256_storeu_pd(p, _mm256_add_pd(_mm256_loadu_pd(p), self.0));
            }
        }
    }
    impl Observe for F32x16 {
        #[inline(always)]
        fn not_le_zero(self) -> u32 {
            // SAFETY: as for the arithmetic (module doc).
            unsafe { _mm512_cmp_ps_mask::<_CMP_NLE_UQ>(self.0, _mm512_setzero_ps()) as u32 }
        }
        #[inline(always)]
        fn add_to_f64(self, acc: &mut [f64; 8], at: usize) {
            debug_assert!(at.is_multiple_of(8));
            // SAFETY: as above; lanes 0-7 first, then 8-15, as eight-lane groups add them.
            unsafe {
                let lo = _mm512_cvtps_pd(_mm512_castps512_ps256(self.0));
                let hi = _mm512_cvtps_pd(_mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(
                    _mm512_castps_pd(self.0),
                )));
                let p = acc.as_mut_ptr();
                _mm512_storeu_pd(p, _mm512_add_pd(_mm512_loadu_pd(p), lo));
                _mm512_storeu_pd(p, _mm512_add_pd(_mm512_loadu_pd(p), hi));
            }
        }
    }
    impl Observe for F64x8 {
        #[inline(always)]
        fn not_le_zero(self) -> u32 {
            // SAFETY: as for the arithmetic (module doc).
            unsafe { _mm512_cmp_pd_mask::<_CMP_NLE_UQ>(self.0, _mm512_setzero_pd()) as u32 }
        }
        #[inline(always)]
        fn add_to_f64(self, acc: &mut [f64; 8], at: usize) {
            debug_assert!(at.is_multiple_of(8));
            // SAFETY: as above.
            unsafe {
                let p = acc.as_mut_ptr();
                _mm512_storeu_pd(p, _mm512_add_pd(_mm512_loadu_pd(p), self.0));
            }
        }
    }

    // 16-bit storage ([`super::Stored`] for `half::f16`): the hardware conversions (F16C with
    // the AVX2 kernels, AVX-512F's own), round to nearest even as the baseline's software
    // conversion, in storage units (the kernels scale their constants, `Stored::SCALE`).
    impl LaneIo<half::f16> for F32x8 {
        const LANES: usize = 8;
        #[inline(always)]
        unsafe fn load(p: *const half::f16) -> Self {
            // SAFETY: 8 readable values at p (the caller); F16C with AVX2 (module doc).
            unsafe {
                let h = _mm_loadu_si128(p as *const __m128i);
                F32x8(_mm256_cvtph_ps(h))
            }
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut half::f16) {
            // SAFETY: as above, 8 writable values.
            unsafe {
                let h = _mm256_cvtps_ph::<_MM_FROUND_TO_NEAREST_INT>(self.0);
                _mm_storeu_si128(p as *mut __m128i, h)
            }
        }
    }

    impl LaneIo<half::f16> for F32x16 {
        const LANES: usize = 16;
        #[inline(always)]
        unsafe fn load(p: *const half::f16) -> Self {
            // SAFETY: 16 readable values at p (the caller); AVX-512F (module doc).
            unsafe {
                let h = _mm256_loadu_si256(p as *const __m256i);
                F32x16(_mm512_cvtph_ps(h))
            }
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut half::f16) {
            // SAFETY: as above, 16 writable values.
            unsafe {
                let h =
                    _mm512_cvtps_ph::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(self.0);
                _mm256_storeu_si256(p as *mut __m256i, h)
            }
        }
    }

    impl Neg for F64x8 {
        type Output = Self;
        #[inline(always)]
        fn neg(self) -> Self {
            // SAFETY: as for the arithmetic (module doc). Flips the sign bit, as scalar
            // negation does.
            unsafe {
                F64x8(_mm512_castsi512_pd(_mm512_xor_si512(
                    _mm512_castpd_si512(self.0),
                    _mm512_set1_epi64(i64::MIN),
                )))
            }
        }
    }

    /// The contact sweeps' operations on 8 lanes: comparisons give AVX-512 mask registers,
    /// the u32 indices live in an AVX register (AVX2 gathers them), the f64 offsets in an
    /// AVX-512 one. Every operation is the scalar one lane by lane, as for [`F64x4`].
    impl F64Lanes for F64x8 {
        type Mask = __mmask8;
        type U32 = __m256i;
        type Idx = __m512i;
        #[inline(always)]
        fn sqrt(self) -> Self {
            // SAFETY: as above.
            unsafe { F64x8(_mm512_sqrt_pd(self.0)) }
        }
        #[inline(always)]
        fn abs(self) -> Self {
            // SAFETY: as above. Clears the sign bit.
            unsafe {
                F64x8(_mm512_castsi512_pd(_mm512_and_si512(
                    _mm512_castpd_si512(self.0),
                    _mm512_set1_epi64(i64::MAX),
                )))
            }
        }
        #[inline(always)]
        fn gt(self, o: Self) -> __mmask8 {
            // SAFETY: as above.
            unsafe { _mm512_cmp_pd_mask::<_CMP_GT_OQ>(self.0, o.0) }
        }
        #[inline(always)]
        fn lt(self, o: Self) -> __mmask8 {
            // SAFETY: as above.
            unsafe { _mm512_cmp_pd_mask::<_CMP_LT_OQ>(self.0, o.0) }
        }
        #[inline(always)]
        fn not_ge(self, o: Self) -> __mmask8 {
            // SAFETY: as above.
            unsafe { _mm512_cmp_pd_mask::<_CMP_NGE_UQ>(self.0, o.0) }
        }
        #[inline(always)]
        fn select(m: __mmask8, a: Self, b: Self) -> Self {
            // SAFETY: as above.
            unsafe { F64x8(_mm512_mask_blend_pd(m, b.0, a.0)) }
        }
        #[inline(always)]
        fn keep(m: __mmask8, a: Self) -> Self {
            // SAFETY: as above. Zeroed lanes are +0.
            unsafe { F64x8(_mm512_maskz_mov_pd(m, a.0)) }
        }
        #[inline(always)]
        fn bits(m: __mmask8) -> u32 {
            m as u32
        }
        #[inline(always)]
        unsafe fn load_u32(p: *const u32) -> __m256i {
            unsafe { _mm256_loadu_si256(p as *const __m256i) }
        }
        #[inline(always)]
        unsafe fn store_u32(v: __m256i, p: *mut u32) {
            unsafe { _mm256_storeu_si256(p as *mut __m256i, v) }
        }
        #[inline(always)]
        fn add_u32(v: __m256i, s: u32) -> __m256i {
            // SAFETY: as above (AVX2 with AVX-512F).
            unsafe { _mm256_add_epi32(v, _mm256_set1_epi32(s as i32)) }
        }
        #[inline(always)]
        unsafe fn gather_u32(base: *const u32, k: __m256i) -> __m256i {
            // The indices stay below 2^31 as for F64x4.
            unsafe { _mm256_i32gather_epi32::<4>(base as *const i32, k) }
        }
        #[inline(always)]
        fn offsets<const M: u32>(v: __m256i) -> __m512i {
            // SAFETY: as above.
            unsafe {
                let w = _mm512_cvtepu32_epi64(v);
                match M {
                    1 => w,
                    2 => _mm512_slli_epi64::<1>(w),
                    3 => _mm512_add_epi64(_mm512_slli_epi64::<1>(w), w),
                    _ => _mm512_mul_epu32(w, _mm512_set1_epi64(M as i64)),
                }
            }
        }
        #[inline(always)]
        unsafe fn gather(base: *const f64, i: __m512i) -> Self {
            unsafe { F64x8(_mm512_i64gather_pd::<8>(i, base)) }
        }
        #[inline(always)]
        unsafe fn load_rows<const S: usize>(base: *const f64, k: *const u32) -> [Self; 4] {
            // Two 4 x 4 transposes (lanes 0-3 and 4-7), joined.
            // SAFETY: as the trait requires; AVX-512F (module doc).
            unsafe {
                let lo = transpose4::<S>(base, k);
                let hi = transpose4::<S>(base, k.add(4));
                [0, 1, 2, 3].map(|r| {
                    F64x8(_mm512_insertf64x4::<1>(
                        _mm512_castpd256_pd512(lo[r]),
                        hi[r],
                    ))
                })
            }
        }
        #[inline(always)]
        unsafe fn store_records(rows: &[Self; 8], rec: impl Fn(usize) -> *mut f64, count: usize) {
            // The 8 x 8 transpose through the stack: row r's lane q goes to rec(q) + r.
            let mut t = [[0.0f64; 8]; 8];
            for (r, row) in rows.iter().enumerate() {
                // SAFETY: 8 writable values.
                unsafe { _mm512_storeu_pd(t[r].as_mut_ptr(), row.0) };
            }
            for q in 0..count.min(8) {
                let p = rec(q);
                for (r, tr) in t.iter().enumerate() {
                    // SAFETY: the caller guarantees 8 writable values at p.
                    unsafe { *p.add(r) = tr[q] };
                }
            }
        }
    }

    /// The first four values of the records at `base + S k[l]` for the four lanes `l`,
    /// transposed: value `r` of every record in register `r`.
    ///
    /// # Safety
    /// AVX2; `k` valid for 4 reads; every record's 4 values readable.
    #[inline(always)]
    unsafe fn transpose4<const S: usize>(base: *const f64, k: *const u32) -> [__m256d; 4] {
        // SAFETY: as the function requires.
        unsafe {
            let row = |l: usize| _mm256_loadu_pd(base.add(S * *k.add(l) as usize));
            let (a0, a1, a2, a3) = (row(0), row(1), row(2), row(3));
            let t0 = _mm256_unpacklo_pd(a0, a1);
            let t1 = _mm256_unpackhi_pd(a0, a1);
            let t2 = _mm256_unpacklo_pd(a2, a3);
            let t3 = _mm256_unpackhi_pd(a2, a3);
            [
                _mm256_permute2f128_pd::<0x20>(t0, t2),
                _mm256_permute2f128_pd::<0x20>(t1, t3),
                _mm256_permute2f128_pd::<0x31>(t0, t2),
                _mm256_permute2f128_pd::<0x31>(t1, t3),
            ]
        }
    }

    impl Neg for F64x4 {
        type Output = Self;
        #[inline(always)]
        fn neg(self) -> Self {
            // SAFETY: as above. Flips the sign bit, as scalar negation does.
            unsafe { F64x4(_mm256_xor_pd(self.0, _mm256_set1_pd(-0.0))) }
        }
    }

    /// A comparison's result: all-ones lanes where true.
    #[derive(Clone, Copy)]
    #[repr(transparent)]
    pub(crate) struct M64x4(__m256d);

    impl F64Lanes for F64x4 {
        type Mask = M64x4;
        type U32 = __m128i;
        type Idx = __m256i;
        #[inline(always)]
        fn sqrt(self) -> Self {
            // SAFETY: as above.
            unsafe { F64x4(_mm256_sqrt_pd(self.0)) }
        }
        #[inline(always)]
        fn abs(self) -> Self {
            // SAFETY: as above.
            unsafe { F64x4(_mm256_andnot_pd(_mm256_set1_pd(-0.0), self.0)) }
        }
        #[inline(always)]
        fn gt(self, o: Self) -> M64x4 {
            // SAFETY: as above.
            unsafe { M64x4(_mm256_cmp_pd::<_CMP_GT_OQ>(self.0, o.0)) }
        }
        #[inline(always)]
        fn lt(self, o: Self) -> M64x4 {
            // SAFETY: as above.
            unsafe { M64x4(_mm256_cmp_pd::<_CMP_LT_OQ>(self.0, o.0)) }
        }
        #[inline(always)]
        fn not_ge(self, o: Self) -> M64x4 {
            // SAFETY: as above.
            unsafe { M64x4(_mm256_cmp_pd::<_CMP_NGE_UQ>(self.0, o.0)) }
        }
        #[inline(always)]
        fn select(m: M64x4, a: Self, b: Self) -> Self {
            // SAFETY: as above.
            unsafe { F64x4(_mm256_blendv_pd(b.0, a.0, m.0)) }
        }
        #[inline(always)]
        fn keep(m: M64x4, a: Self) -> Self {
            // SAFETY: as above. A comparison's lanes are all ones or all zeros.
            unsafe { F64x4(_mm256_and_pd(m.0, a.0)) }
        }
        #[inline(always)]
        fn bits(m: M64x4) -> u32 {
            // SAFETY: as above.
            unsafe { _mm256_movemask_pd(m.0) as u32 }
        }
        #[inline(always)]
        unsafe fn load_u32(p: *const u32) -> __m128i {
            unsafe { _mm_loadu_si128(p as *const __m128i) }
        }
        #[inline(always)]
        unsafe fn store_u32(v: __m128i, p: *mut u32) {
            unsafe { _mm_storeu_si128(p as *mut __m128i, v) }
        }
        #[inline(always)]
        fn add_u32(v: __m128i, s: u32) -> __m128i {
            // SAFETY: as above.
            unsafe { _mm_add_epi32(v, _mm_set1_epi32(s as i32)) }
        }
        #[inline(always)]
        unsafe fn gather_u32(base: *const u32, k: __m128i) -> __m128i {
            // The indices are unsigned; as i32 they stay below 2^31 because they index
            // arrays of at most 2^31 - 1 u32 values.
            unsafe { _mm_i32gather_epi32::<4>(base as *const i32, k) }
        }
        #[inline(always)]
        fn offsets<const M: u32>(v: __m128i) -> __m256i {
            // SAFETY: as above.
            unsafe {
                let w = _mm256_cvtepu32_epi64(v);
                match M {
                    1 => w,
                    2 => _mm256_slli_epi64::<1>(w),
                    3 => _mm256_add_epi64(_mm256_slli_epi64::<1>(w), w),
                    _ => _mm256_mul_epu32(w, _mm256_set1_epi64x(M as i64)),
                }
            }
        }
        #[inline(always)]
        unsafe fn gather(base: *const f64, i: __m256i) -> Self {
            unsafe { F64x4(_mm256_i64gather_pd::<8>(base, i)) }
        }
        #[inline(always)]
        unsafe fn load_rows<const S: usize>(base: *const f64, k: *const u32) -> [Self; 4] {
            // SAFETY: as the trait requires; AVX2 (module doc).
            unsafe { transpose4::<S>(base, k).map(F64x4) }
        }
        #[inline(always)]
        unsafe fn store_records(rows: &[Self; 8], rec: impl Fn(usize) -> *mut f64, count: usize) {
            // Two 4 x 4 transposes: rows 0-3 to the first half of each record, 4-7 to the
            // second.
            let t4 = |r: &[F64x4]| {
                // SAFETY: as above.
                unsafe {
                    let a = _mm256_unpacklo_pd(r[0].0, r[1].0);
                    let b = _mm256_unpackhi_pd(r[0].0, r[1].0);
                    let c = _mm256_unpacklo_pd(r[2].0, r[3].0);
                    let d = _mm256_unpackhi_pd(r[2].0, r[3].0);
                    [
                        _mm256_permute2f128_pd::<0x20>(a, c),
                        _mm256_permute2f128_pd::<0x20>(b, d),
                        _mm256_permute2f128_pd::<0x31>(a, c),
                        _mm256_permute2f128_pd::<0x31>(b, d),
                    ]
                }
            };
            let lo = t4(&rows[..4]);
            let hi = t4(&rows[4..]);
            for q in 0..count.min(4) {
                let p = rec(q);
                // SAFETY: the caller guarantees 8 writable, 32-byte aligned values at p.
                unsafe {
                    _mm256_store_pd(p, lo[q]);
                    _mm256_store_pd(p.add(4), hi[q]);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Stored;

    /// `plus_zero` against the round trip it stands for, on every binary16 value and on f32
    /// and f64 values of every kind (zeros of both signs, subnormals, infinities, NaNs).
    #[test]
    fn plus_zero_is_the_round_trip_through_f64_bit_for_bit() {
        for b in 0..=u16::MAX {
            let x = half::f16::from_bits(b);
            let want = <half::f16 as Stored>::narrow(x.widen() + 0.0);
            assert_eq!(x.plus_zero().to_bits(), want.to_bits(), "f16 bits {b:#06x}");
        }
        let f32s = [
            0.0f32,
            -0.0,
            1.0,
            -3.5e-3,
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE / 8.0,
            f32::MAX,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            f32::from_bits(0x7fa0_0001),
        ];
        for x in f32s {
            let want = <f32 as Stored>::narrow(x.widen() + 0.0);
            assert_eq!(x.plus_zero().to_bits(), want.to_bits(), "f32 {x:e}");
        }
        for x in [
            0.0f64,
            -0.0,
            2.5e-300,
            -1.0e-320,
            f64::INFINITY,
            f64::NAN,
            -7.25,
        ] {
            let want = <f64 as Stored>::narrow(x.widen() + 0.0);
            assert_eq!(x.plus_zero().to_bits(), want.to_bits(), "f64 {x:e}");
        }
    }
}
