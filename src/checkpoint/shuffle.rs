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

#[cfg(test)]
mod tests {
    use super::*;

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
