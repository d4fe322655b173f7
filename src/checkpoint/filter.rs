//! Filters: what a section's bytes go through before zstd, and back after it.
//!
//! - [`Filter::None`]: the bytes as they are.
//! - [`Filter::Shuffle`]: float arrays byte-shuffled per block ([`super::shuffle`]).
//! - [`Filter::Lattice`]: float arrays that are fields on an `nx x ny x nz` lattice (one or more
//!   such fields back to back, e.g. the 19 direction arrays of the distributions). Each value
//!   is predicted from its seven already-visited neighbours by the Lorenzo predictor (Ibarria,
//!   Lindstrom, Rossignac & Szymczak 2003; the predictor of fpzip, Lindstrom & Isenburg 2006):
//!   `p = f(x-1) + f(y-1) + f(z-1) - f(x-1,y-1) - f(x-1,z-1) - f(y-1,z-1) + f(x-1,y-1,z-1)`,
//!   exact for a field linear in x, y and z. What is stored is the integer
//!   difference between the value's bit pattern and the prediction's, both mapped to integers
//!   that order like the floats, zigzag-folded so that small differences of either sign are
//!   small numbers; then byte-shuffled. For smooth fields the high bytes of that difference are
//!   zero and zstd removes them. The decoder evaluates the same prediction, in the same IEEE
//!   operation order, from the values it has already rebuilt, so every bit comes back.
//!
//! A lattice frame holds whole xy planes of one field, shuffled over the whole frame (byte 0 of
//! every residual, then byte 1, ...), and the predictor reads no value outside the frame (a neighbour in the plane before the frame counts as zero), so frames decode
//! independently and in parallel.
//!
//! f32 fields take a specialised encoder ([`Predictable::encode_frame`]) that writes the same
//! bytes in 32-bit integers and loops without carried values (vector registers).
//!
//! Prediction from the cell's own equilibrium and from the opposite direction was measured as
//! well and compresses worse on the quick collapse's distributions (docs/checkpoints.md).

use super::shuffle::Element;
use serde::{Deserialize, Serialize};
use std::ops::{Add, Sub};

/// How a section's raw bytes are transformed before compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Filter {
    /// Stored as they are.
    None,
    /// Float bytes shuffled per block of [`shuffle::BLOCK_ELEMS`] elements.
    Shuffle,
    /// Lorenzo prediction residuals of lattice fields of `n` cells each, byte-shuffled.
    Lattice {
        /// Cells per axis; x runs fastest.
        n: [u64; 3],
    },
}

impl Filter {
    /// A short name for `inspect`.
    pub fn label(&self) -> &'static str {
        match self {
            Filter::None => "plain",
            Filter::Shuffle => "byte-shuffled",
            Filter::Lattice { .. } => "lattice-predicted, byte-shuffled",
        }
    }
}

/// A float that the lattice filter can predict: IEEE arithmetic and an order-preserving map of
/// its bits onto unsigned integers of the same width.
pub trait Predictable: Element + Add<Output = Self> + Sub<Output = Self> {
    /// The bits mapped so that integer order is float order (sign bit flipped for positive
    /// values, all bits flipped for negative ones).
    fn ordered(self) -> u64;
    /// Inverse of [`Predictable::ordered`].
    fn from_ordered(o: u64) -> Self;
    /// [`encode_lattice`] for this type (binary16 predicts in f32, below).
    fn encode_frame(src: &[Self], nx: usize, ny: usize, out: &mut Vec<u8>) {
        encode_lattice(src, nx, ny, out)
    }
    /// [`decode_lattice`] for this type.
    fn decode_frame(src: &[u8], nx: usize, ny: usize, dst: &mut [Self]) {
        decode_lattice(src, nx, ny, dst)
    }
}

impl Predictable for f32 {
    fn encode_frame(src: &[Self], nx: usize, ny: usize, out: &mut Vec<u8>) {
        encode_lattice_f32(src, nx, ny, out)
    }
    fn ordered(self) -> u64 {
        let b = self.to_bits();
        // Negative: all bits flipped; positive: the sign bit set.
        (b ^ (((b as i32 >> 31) as u32) | 1 << 31)) as u64
    }
    fn from_ordered(o: u64) -> Self {
        let o = o as u32;
        f32::from_bits(o ^ (!((o as i32 >> 31) as u32) | 1 << 31))
    }
}

/// binary16 (the fluid's 16-bit storage). The prediction is formed in f32 from the exact f32
/// values of the neighbours, in the order of [`lorenzo_rest`], and rounded to binary16 once
/// (`encode_lattice_f16`): binary16 arithmetic op by op goes through a conversion per
/// operation and ran at 55 MB/s.
impl Predictable for half::f16 {
    fn encode_frame(src: &[Self], nx: usize, ny: usize, out: &mut Vec<u8>) {
        encode_lattice_f16(src, nx, ny, out)
    }
    fn decode_frame(src: &[u8], nx: usize, ny: usize, dst: &mut [Self]) {
        decode_lattice_f16(src, nx, ny, dst)
    }
    fn ordered(self) -> u64 {
        let b = self.to_bits();
        (b ^ (((b as i16 >> 15) as u16) | 1 << 15)) as u64
    }
    fn from_ordered(o: u64) -> Self {
        let o = o as u16;
        half::f16::from_bits(o ^ (!((o as i16 >> 15) as u16) | 1 << 15))
    }
}

impl Predictable for f64 {
    fn ordered(self) -> u64 {
        let b = self.to_bits();
        b ^ (((b as i64 >> 63) as u64) | 1 << 63)
    }
    fn from_ordered(o: u64) -> Self {
        f64::from_bits(o ^ (!((o as i64 >> 63) as u64) | 1 << 63))
    }
}

/// Bit mask of a `width`-byte integer.
fn mask(width: usize) -> u64 {
    if width >= 8 {
        u64::MAX
    } else {
        (1u64 << (8 * width)) - 1
    }
}

/// Zigzag fold of a `width`-byte two's-complement difference: 0, -1, 1, -2, ... -> 0, 1, 2, 3, ...
fn zigzag(d: u64, width: usize) -> u64 {
    let bits = 8 * width as u32;
    let s = ((d << (64 - bits)) as i64) >> (64 - bits); // sign-extend
    ((s << 1) ^ (s >> 63)) as u64 & mask(width)
}

/// Inverse of [`zigzag`].
fn unzigzag(z: u64) -> u64 {
    (z >> 1) ^ (z & 1).wrapping_neg()
}

/// The part of the Lorenzo prediction that does not involve f(x-1), for a whole row:
/// `q[x] = ((b[x] + c[x]) - ((b[x-1] + c[x-1]) + d[x])) + d[x-1]` with `b` the row before
/// (y-1), `c` the row in the plane before (z-1) and `d` the row before in the plane before
/// (values before x = 0 count as zero). The prediction of f(x) is then `f(x-1) + q[x]`. This
/// order of IEEE operations is part of the format.
fn lorenzo_rest<T: Predictable>(b: &[T], c: &[T], d: &[T], q: &mut [T]) {
    let z = T::default();
    q[0] = ((b[0] + c[0]) - (z + d[0])) + z;
    for x in 1..q.len() {
        q[x] = ((b[x] + c[x]) - ((b[x - 1] + c[x - 1]) + d[x])) + d[x - 1];
    }
}

/// Layout of a lattice section's frames: for field `k`, frames of `planes` xy planes (the last
/// one of each field may be shorter). Returns (field, first plane, planes) per frame.
pub fn lattice_frames(
    n: [usize; 3],
    fields: usize,
    width: usize,
    frame_bytes: usize,
) -> Vec<(usize, usize, usize)> {
    let plane = n[0] * n[1];
    let per = (frame_bytes / (width * plane).max(1)).max(1);
    let mut out = Vec::new();
    for k in 0..fields {
        let mut z = 0;
        while z < n[2] {
            let m = per.min(n[2] - z);
            out.push((k, z, m));
            z += m;
        }
    }
    out
}

/// The rows `b`, `c`, `d` that [`lorenzo_rest`] reads for row `y` of plane `z` of a frame
/// (`prev`: the plane before, if it is in the frame; `cur`: the current plane up to row y).
fn neighbour_rows<'r, T>(
    cur: &'r [T],
    prev: Option<&'r [T]>,
    y: usize,
    nx: usize,
    zeros: &'r [T],
) -> (&'r [T], &'r [T], &'r [T]) {
    let b = if y > 0 {
        &cur[(y - 1) * nx..y * nx]
    } else {
        zeros
    };
    match prev {
        Some(p) => (
            b,
            &p[y * nx..(y + 1) * nx],
            if y > 0 {
                &p[(y - 1) * nx..y * nx]
            } else {
                zeros
            },
        ),
        None => (b, zeros, zeros),
    }
}

/// Every row of a frame of `planes` xy planes (`src`, x fastest), in order: `f(row, b, c, d,
/// at)` with the rows [`lorenzo_rest`] reads for it ([`neighbour_rows`]) and the row's first
/// value's index in the frame. The walk the encoders share.
fn for_each_row<T: Copy + Default>(
    src: &[T],
    nx: usize,
    ny: usize,
    mut f: impl FnMut(&[T], &[T], &[T], &[T], usize),
) {
    let plane = nx * ny;
    let zeros = vec![T::default(); nx];
    let mut at = 0;
    for (z, cur) in src.chunks_exact(plane.max(1)).enumerate() {
        let prev = (z > 0).then(|| &src[(z - 1) * plane..z * plane]);
        for y in 0..ny {
            let (b, c, d) = neighbour_rows(cur, prev, y, nx, &zeros);
            f(&cur[y * nx..(y + 1) * nx], b, c, d, at);
            at += nx;
        }
    }
}

/// Encodes `planes` xy planes of one field (`src`: `planes * nx * ny` values, x fastest) into
/// `out` (cleared and filled): the residuals' byte `k` of every value of the frame, then byte
/// `k + 1`, ... (the byte shuffle over the whole frame).
pub fn encode_lattice<T: Predictable>(src: &[T], nx: usize, ny: usize, out: &mut Vec<u8>) {
    let w = T::WIDTH;
    let len = src.len();
    debug_assert_eq!(len % (nx * ny).max(1), 0);
    out.clear();
    out.resize(len * w, 0);
    let mut q = vec![T::default(); nx];
    let mut res = vec![0u64; nx];
    for_each_row(src, nx, ny, |row, b, c, d, at| {
        lorenzo_rest(b, c, d, &mut q);
        let mut a = T::default();
        for ((r, &v), &qx) in res.iter_mut().zip(row).zip(&q) {
            let p = a + qx;
            *r = zigzag(v.ordered().wrapping_sub(p.ordered()), w);
            a = v;
        }
        for k in 0..w {
            let dst = &mut out[k * len + at..k * len + at + nx];
            for (o, &r) in dst.iter_mut().zip(&res) {
                *o = (r >> (8 * k)) as u8;
            }
        }
    });
}

/// [`encode_lattice`] for f32 fields, the same bytes: the residuals formed in 32-bit
/// integers (the low half of the generic 64-bit difference, zigzag-folded at width 4) over
/// whole rows, in loops without a carried value, so that they run in vector registers.
fn encode_lattice_f32(src: &[f32], nx: usize, ny: usize, out: &mut Vec<u8>) {
    const W: usize = 4;
    let ord = |v: f32| {
        let b = v.to_bits();
        b ^ (((b as i32 >> 31) as u32) | 1 << 31)
    };
    let len = src.len();
    debug_assert_eq!(len % (nx * ny).max(1), 0);
    // Every byte is written below: a buffer of the right length (the writer's, reused from the
    // frame before) is not cleared first.
    if out.len() != len * W {
        out.clear();
        out.resize(len * W, 0);
    }
    if nx == 0 {
        return;
    }
    let mut res = vec![0u32; nx];
    for_each_row(src, nx, ny, |row, b, c, d, at| {
        let (b, c, d, res) = (&b[..nx], &c[..nx], &d[..nx], &mut res[..nx]);
        // f(x) predicted by f(x-1) + q[x], q as `lorenzo_rest` forms it (the same operations
        // in the same order), f(-1) = +0 as the generic encoder takes it.
        let fold = |v: f32, p: f32| {
            let s = ord(v).wrapping_sub(ord(p)) as i32;
            ((s << 1) ^ (s >> 31)) as u32
        };
        res[0] = fold(row[0], 0.0 + (((b[0] + c[0]) - (0.0 + d[0])) + 0.0));
        for x in 1..nx {
            let q = ((b[x] + c[x]) - ((b[x - 1] + c[x - 1]) + d[x])) + d[x - 1];
            res[x] = fold(row[x], row[x - 1] + q);
        }
        for k in 0..W {
            let dst = &mut out[k * len + at..k * len + at + nx];
            for (o, &r) in dst.iter_mut().zip(res.iter()) {
                *o = (r >> (8 * k)) as u8;
            }
        }
    });
}

/// Inverse of [`encode_lattice`]: rebuilds `dst` (`planes * nx * ny` values) from `src`.
pub fn decode_lattice<T: Predictable>(src: &[u8], nx: usize, ny: usize, dst: &mut [T]) {
    let w = T::WIDTH;
    let plane = nx * ny;
    let len = dst.len();
    debug_assert_eq!(src.len(), len * w);
    let zeros = vec![T::default(); nx];
    let mut q = vec![T::default(); nx];
    let mut res = vec![0u64; nx];
    let mut at = 0;
    let planes = len / plane.max(1);
    for z in 0..planes {
        let (done, rest) = dst.split_at_mut(z * plane);
        let prev = (z > 0).then(|| &done[(z - 1) * plane..]);
        let cur = &mut rest[..plane];
        for y in 0..ny {
            let (above, row) = cur.split_at_mut(y * nx);
            let (b, c, d) = neighbour_rows(above, prev, y, nx, &zeros);
            lorenzo_rest(b, c, d, &mut q);
            res.iter_mut().for_each(|r| *r = 0);
            for k in 0..w {
                let plane_k = &src[k * len + at..k * len + at + nx];
                for (r, &byte) in res.iter_mut().zip(plane_k) {
                    *r |= (byte as u64) << (8 * k);
                }
            }
            let mut a = T::default();
            for ((o, &r), &qx) in row[..nx].iter_mut().zip(&res).zip(&q) {
                let p = a + qx;
                let v = T::from_ordered(p.ordered().wrapping_add(unzigzag(r)) & mask(w));
                *o = v;
                a = v;
            }
            at += nx;
        }
    }
}

/// [`encode_lattice`] for binary16 fields: the prediction of f(x) is binary16(f(x-1) + q[x])
/// with `q` from [`lorenzo_rest`] on the neighbours' exact f32 values, every operation in f32.
fn encode_lattice_f16(src: &[half::f16], nx: usize, ny: usize, out: &mut Vec<u8>) {
    use half::slice::HalfFloatSliceExt;
    const W: usize = 2;
    let len = src.len();
    debug_assert_eq!(len % (nx * ny).max(1), 0);
    out.clear();
    out.resize(len * W, 0);
    let mut wide = vec![0.0f32; len];
    src.convert_to_f32_slice(&mut wide);
    let mut q = vec![0.0f32; nx];
    let mut p = vec![half::f16::ZERO; nx];
    for_each_row(&wide, nx, ny, |row, b, c, d, at| {
        lorenzo_rest(b, c, d, &mut q);
        // f(x-1) + q[x], then one rounding of the whole row to binary16; at x = 0 the
        // decoder adds q to +0, which turns a -0 into +0 as this does.
        q[0] += 0.0;
        for x in (1..nx).rev() {
            q[x] += row[x - 1];
        }
        p.convert_from_f32_slice(&q);
        let stored = &src[at..at + nx];
        for (x, (&v, &px)) in stored.iter().zip(&p).enumerate() {
            let r = zigzag(v.ordered().wrapping_sub(px.ordered()), W);
            out[at + x] = r as u8;
            out[len + at + x] = (r >> 8) as u8;
        }
    });
}

/// Inverse of [`encode_lattice_f16`].
fn decode_lattice_f16(src: &[u8], nx: usize, ny: usize, dst: &mut [half::f16]) {
    const W: usize = 2;
    let plane = nx * ny;
    let len = dst.len();
    debug_assert_eq!(src.len(), len * W);
    let zeros = vec![0.0f32; nx];
    let mut q = vec![0.0f32; nx];
    // The decoded values in f32 (exact), which the predictions read.
    let mut wide = vec![0.0f32; len];
    let mut at = 0;
    for z in 0..len / plane.max(1) {
        let (done, rest) = wide.split_at_mut(z * plane);
        let prev = (z > 0).then(|| &done[(z - 1) * plane..]);
        let cur = &mut rest[..plane];
        for y in 0..ny {
            let (above, row) = cur.split_at_mut(y * nx);
            let (b, c, d) = neighbour_rows(above, prev, y, nx, &zeros);
            lorenzo_rest(b, c, d, &mut q);
            let mut a = 0.0f32;
            for x in 0..nx {
                let r = src[at + x] as u64 | (src[len + at + x] as u64) << 8;
                let p = half::f16::from_f32(a + q[x]);
                let v = half::f16::from_ordered(p.ordered().wrapping_add(unzigzag(r)) & mask(W));
                dst[at + x] = v;
                a = v.to_f32();
                row[x] = a;
            }
            at += nx;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ordered_bits_sort_like_the_floats() {
        let v = [-1e30f32, -1.0, -1e-30, -0.0, 0.0, 1e-30, 1.0, 1e30];
        for p in v.windows(2) {
            assert!(p[0].ordered() < p[1].ordered(), "{p:?}");
        }
        for &x in &v {
            assert_eq!(f32::from_ordered(x.ordered()).to_bits(), x.to_bits());
            let y = x as f64;
            assert_eq!(f64::from_ordered(y.ordered()).to_bits(), y.to_bits());
        }
    }

    #[test]
    fn zigzag_folds_both_signs() {
        for w in [4, 8] {
            let m = mask(w);
            for (d, z) in [(0u64, 0u64), (m, 1), (1, 2), (m - 1, 3), (2, 4)] {
                assert_eq!(zigzag(d, w), z, "width {w}, d {d:x}");
                assert_eq!(unzigzag(z) & m, d);
            }
        }
    }

    fn round_trip<T: Predictable + std::fmt::Debug>(v: &[T], nx: usize, ny: usize) -> usize {
        let mut out = Vec::new();
        T::encode_frame(v, nx, ny, &mut out);
        let mut back = vec![T::default(); v.len()];
        T::decode_frame(&out, nx, ny, &mut back);
        for (a, b) in v.iter().zip(&back) {
            assert_eq!(a.to_bits64(), b.to_bits64());
        }
        // The top byte plane: zero where the residual is small.
        let n = v.len();
        out[(T::WIDTH - 1) * n..]
            .iter()
            .filter(|&&b| b == 0)
            .count()
    }

    #[test]
    fn binary16_lattice_filter_is_lossless() {
        // A smooth field (most residuals fit the low byte) and every awkward value: signed
        // zeros, subnormals, infinities, NaN, the largest finite value.
        let (nx, ny, nz) = (13, 7, 5);
        let smooth: Vec<half::f16> = (0..nx * ny * nz)
            .map(|i| {
                let (x, y, z) = (i % nx, i / nx % ny, i / (nx * ny));
                let v = 300.0 * ((x as f32 * 0.3).sin() + (y as f32 * 0.2).cos() - 0.1 * z as f32);
                half::f16::from_f32(v)
            })
            .collect();
        let zeros_top = round_trip(&smooth, nx, ny);
        assert!(zeros_top > smooth.len() / 2, "{zeros_top}");
        let odd: Vec<half::f16> = (0..nx * ny * nz)
            .map(|i| match i % 7 {
                0 => half::f16::NAN,
                1 => half::f16::NEG_ZERO,
                2 => half::f16::from_bits(1),
                3 => half::f16::INFINITY,
                4 => half::f16::MAX,
                5 => half::f16::from_f32(-(i as f32)),
                _ => half::f16::ZERO,
            })
            .collect();
        round_trip(&odd, nx, ny);
    }

    #[test]
    fn lattice_filter_is_lossless_and_exact_for_trilinear_fields() {
        let (nx, ny, nz) = (13, 7, 5);
        let smooth: Vec<f32> = (0..nx * ny * nz)
            .map(|i| {
                let (x, y, z) = (i % nx, i / nx % ny, i / (nx * ny));
                1e-3 * ((x as f32 * 0.3).sin() + (y as f32 * 0.2).cos() - 0.1 * z as f32)
            })
            .collect();
        let zeros_top = round_trip(&smooth, nx, ny);
        assert!(zeros_top > smooth.len() * 9 / 10, "{zeros_top}");
        let odd: Vec<f64> = (0..nx * ny * nz)
            .map(|i| match i % 5 {
                0 => f64::NAN,
                1 => -0.0,
                2 => f64::INFINITY,
                3 => -1e-300,
                _ => (i as f64).sqrt(),
            })
            .collect();
        round_trip(&odd, nx, ny);
        // A field linear in x, y and z has zero residuals away from the frame's edges.
        let lin: Vec<f32> = (0..nx * ny * nz)
            .map(|i| ((i % nx) + 2 * (i / nx % ny) + 4 * (i / (nx * ny))) as f32)
            .collect();
        let mut out = Vec::new();
        encode_lattice(&lin, nx, ny, &mut out);
        let nonzero = out.iter().filter(|&&b| b != 0).count();
        assert!(nonzero < lin.len() / 4, "{nonzero} of {}", lin.len());
        round_trip(&lin, nx, ny);
    }

    #[test]
    fn the_f32_encoder_writes_the_generic_bytes() {
        // Smooth, random and awkward values (signed zeros, subnormals, infinities, NaNs), on
        // rows of one, two and thirteen cells: every byte as the generic encoder writes it.
        let mut seed = 12345u64;
        let mut next = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 33) as u32
        };
        for (nx, ny, nz) in [(1, 1, 1), (1, 5, 3), (2, 3, 4), (13, 7, 5)] {
            let n = nx * ny * nz;
            let fields: [Vec<f32>; 3] = [
                (0..n)
                    .map(|i| 0.05 + 1e-4 * (i as f32 * 0.37).sin())
                    .collect(),
                (0..n).map(|_| f32::from_bits(next())).collect(),
                (0..n)
                    .map(|i| match i % 6 {
                        0 => f32::NAN,
                        1 => -0.0,
                        2 => f32::from_bits(1),
                        3 => f32::NEG_INFINITY,
                        4 => f32::MAX,
                        _ => -(i as f32),
                    })
                    .collect(),
            ];
            for v in &fields {
                let (mut generic, mut fast) = (Vec::new(), vec![7u8; 4 * n]);
                encode_lattice(v, nx, ny, &mut generic);
                f32::encode_frame(v, nx, ny, &mut fast);
                assert_eq!(generic, fast, "{nx} x {ny} x {nz}");
                round_trip(v, nx, ny);
            }
        }
    }

    #[test]
    fn frames_hold_whole_planes_of_one_field() {
        let f = lattice_frames([10, 10, 7], 3, 4, 4 * 100 * 3);
        assert_eq!(f.len(), 9);
        assert_eq!(f[0], (0, 0, 3));
        assert_eq!(f[2], (0, 6, 1));
        assert_eq!(f[3], (1, 0, 3));
        // A plane larger than a frame still makes one frame per plane.
        assert_eq!(lattice_frames([10, 10, 2], 1, 4, 8).len(), 2);
    }
}
