//! Blosc-style byte shuffle for float arrays.
//!
//! A float array stored as-is interleaves sign/exponent bytes, which change slowly from one
//! element to the next, with mantissa bytes, which look random. Regrouping byte 0 of every
//! element, then byte 1, and so on (the "shuffle" filter of Blosc, Alted 2010) puts the slowly
//! varying bytes next to each other, where zstd finds long matches. The shuffle is done per
//! block of [`BLOCK_ELEMS`] elements so that it streams through a small buffer into the
//! compressor: peak memory stays at the array itself plus one block.

/// Elements per shuffle block (256 KiB of f32, 512 KiB of f64: about an L2 cache).
pub const BLOCK_ELEMS: usize = 1 << 16;

/// Shuffles `src` (a whole number of `width`-byte elements) into `dst` of the same length:
/// `dst[b * n + i] = src[i * width + b]` with `n = src.len() / width`.
pub fn shuffle_into(src: &[u8], width: usize, dst: &mut [u8]) {
    debug_assert_eq!(src.len(), dst.len());
    debug_assert_eq!(src.len() % width, 0);
    let n = src.len() / width;
    for (b, plane) in dst.chunks_exact_mut(n.max(1)).take(width).enumerate() {
        for (i, out) in plane.iter_mut().enumerate() {
            *out = src[i * width + b];
        }
    }
}

/// Inverse of [`shuffle_into`]: `dst[i * width + b] = src[b * n + i]`.
pub fn unshuffle_into(src: &[u8], width: usize, dst: &mut [u8]) {
    debug_assert_eq!(src.len(), dst.len());
    debug_assert_eq!(src.len() % width, 0);
    let n = src.len() / width;
    for (b, plane) in src.chunks_exact(n.max(1)).take(width).enumerate() {
        for (i, &v) in plane.iter().enumerate() {
            dst[i * width + b] = v;
        }
    }
}

/// A float type stored in checkpoints: its width and its bits as a `u64`.
pub trait Element: Copy + Default {
    /// Bytes per element.
    const WIDTH: usize;
    /// The IEEE bits, zero-extended.
    fn to_bits64(self) -> u64;
    /// Inverse of [`Element::to_bits64`].
    fn from_bits64(bits: u64) -> Self;
}

impl Element for f32 {
    const WIDTH: usize = 4;
    fn to_bits64(self) -> u64 {
        self.to_bits() as u64
    }
    fn from_bits64(bits: u64) -> Self {
        f32::from_bits(bits as u32)
    }
}

impl Element for half::f16 {
    const WIDTH: usize = 2;
    fn to_bits64(self) -> u64 {
        self.to_bits() as u64
    }
    fn from_bits64(bits: u64) -> Self {
        half::f16::from_bits(bits as u16)
    }
}

impl Element for f64 {
    const WIDTH: usize = 8;
    fn to_bits64(self) -> u64 {
        self.to_bits()
    }
    fn from_bits64(bits: u64) -> Self {
        f64::from_bits(bits)
    }
}

/// Writes `src` as little-endian bytes into `dst` (`WIDTH * src.len()` bytes), shuffled
/// (plane `b` holds byte `b` of every element) or plain. One pass per byte plane over a
/// cache-sized block, without bounds checks in the inner loop.
pub fn encode_block<T: Element>(src: &[T], shuffled: bool, dst: &mut [u8]) {
    let n = src.len();
    debug_assert_eq!(dst.len(), n * T::WIDTH);
    if shuffled {
        for (b, plane) in dst.chunks_exact_mut(n.max(1)).take(T::WIDTH).enumerate() {
            for (o, v) in plane.iter_mut().zip(src) {
                *o = (v.to_bits64() >> (8 * b)) as u8;
            }
        }
    } else {
        for (o, v) in dst.chunks_exact_mut(T::WIDTH).zip(src) {
            o.copy_from_slice(&v.to_bits64().to_le_bytes()[..T::WIDTH]);
        }
    }
}

/// Inverse of [`encode_block`].
pub fn decode_block<T: Element>(src: &[u8], shuffled: bool, dst: &mut [T]) {
    let n = dst.len();
    debug_assert_eq!(src.len(), n * T::WIDTH);
    if shuffled {
        // Gather in sub-blocks of SUB elements so the accumulators stay in L1.
        const SUB: usize = 512;
        for (k, out) in dst.chunks_mut(SUB).enumerate() {
            let base = k * SUB;
            let m = out.len();
            let mut acc = [0u64; SUB];
            for b in 0..T::WIDTH {
                let plane = &src[b * n + base..b * n + base + m];
                for (a, &p) in acc.iter_mut().zip(plane) {
                    *a |= (p as u64) << (8 * b);
                }
            }
            for (o, &bits) in out.iter_mut().zip(acc.iter()) {
                *o = T::from_bits64(bits);
            }
        }
    } else {
        for (o, bytes) in dst.iter_mut().zip(src.chunks_exact(T::WIDTH)) {
            let mut le = [0u8; 8];
            le[..T::WIDTH].copy_from_slice(bytes);
            *o = T::from_bits64(u64::from_le_bytes(le));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn typed_blocks_match_the_byte_shuffle() {
        let v: Vec<f64> = (0..1000).map(|i| (i as f64 * 0.3).sin() * 1e-3).collect();
        let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        let mut reference = vec![0u8; bytes.len()];
        shuffle_into(&bytes, 8, &mut reference);
        for shuffled in [true, false] {
            let mut enc = vec![0u8; bytes.len()];
            encode_block(&v, shuffled, &mut enc);
            assert_eq!(&enc, if shuffled { &reference } else { &bytes });
            let mut back = vec![0.0f64; v.len()];
            decode_block(&enc, shuffled, &mut back);
            assert_eq!(back, v);
        }
        let w: Vec<f32> = v.iter().map(|&x| x as f32).collect();
        let wb: Vec<u8> = w.iter().flat_map(|x| x.to_le_bytes()).collect();
        let mut r32 = vec![0u8; wb.len()];
        shuffle_into(&wb, 4, &mut r32);
        let mut enc = vec![0u8; wb.len()];
        encode_block(&w, true, &mut enc);
        assert_eq!(enc, r32);
        let mut back = vec![0.0f32; w.len()];
        decode_block(&enc, true, &mut back);
        assert_eq!(back, w);
    }

    #[test]
    fn shuffle_round_trip_and_layout() {
        let src: Vec<u8> = (0u8..12).collect();
        let mut sh = vec![0u8; 12];
        shuffle_into(&src, 4, &mut sh);
        assert_eq!(sh, vec![0, 4, 8, 1, 5, 9, 2, 6, 10, 3, 7, 11]);
        let mut back = vec![0u8; 12];
        unshuffle_into(&sh, 4, &mut back);
        assert_eq!(back, src);
        // Empty input is a no-op.
        shuffle_into(&[], 8, &mut []);
    }
}
