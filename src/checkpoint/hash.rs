//! `state_hash`: a fast hash of all evolving state in a fixed order (docs/design.md, "Guarantees").
//!
//! Bitwise resume and thread-count independence are checked by comparing one number, so the
//! hash must see every bit of every float (no tolerance, `-0.0 != 0.0`, NaN payloads count)
//! and must not depend on the machine: values are fed as little-endian bytes, in the order the
//! caller feeds them, with each piece's length mixed in so that moving a value from one array
//! to the next changes the hash. xxh3-64 runs at memory bandwidth, so hashing a lattice costs
//! about as much as one read of it.

use serde::Serialize;
use xxhash_rust::xxh3::Xxh3;

/// Streaming xxh3-64 over typed pieces of state.
pub struct StateHasher {
    h: Xxh3,
    buf: Vec<u8>,
}

impl Default for StateHasher {
    fn default() -> Self {
        Self::new()
    }
}

impl StateHasher {
    /// An empty hasher.
    pub fn new() -> Self {
        StateHasher {
            h: Xxh3::new(),
            buf: Vec::new(),
        }
    }

    fn len_tag(&mut self, tag: u8, len: usize) {
        self.h.update(&[tag]);
        self.h.update(&(len as u64).to_le_bytes());
    }

    /// Adds an f32 array (bits, little-endian).
    pub fn f32s(&mut self, v: &[f32]) {
        self.f32_parts(&[v]);
    }

    /// Adds an f64 array (bits, little-endian).
    pub fn f64s(&mut self, v: &[f64]) {
        self.f64_parts(&[v]);
    }

    /// Adds the concatenation of f32 arrays: the same hash as [`StateHasher::f32s`] of the
    /// concatenated array, without building it (the padded lattice's packed directions).
    pub fn f32_parts(&mut self, parts: &[&[f32]]) {
        self.float_parts(4, parts, |x| x.to_bits().to_le_bytes());
    }

    /// Adds the concatenation of binary16 arrays, as [`StateHasher::f32_parts`].
    pub fn f16_parts(&mut self, parts: &[&[half::f16]]) {
        self.float_parts(2, parts, |x| x.to_bits().to_le_bytes());
    }

    /// Adds the concatenation of f64 arrays, as [`StateHasher::f32_parts`].
    pub fn f64_parts(&mut self, parts: &[&[f64]]) {
        self.float_parts(8, parts, |x| x.to_bits().to_le_bytes());
    }

    /// Length tag `width`, then every value's little-endian bits, 64 KiB of bytes at a time.
    fn float_parts<T: Copy, const W: usize>(
        &mut self,
        width: u8,
        parts: &[&[T]],
        bytes: impl Fn(T) -> [u8; W],
    ) {
        self.len_tag(width, parts.iter().map(|p| p.len()).sum());
        for p in parts {
            for chunk in p.chunks((1 << 16) / W) {
                self.buf.clear();
                self.buf.extend(chunk.iter().flat_map(|&x| bytes(x)));
                self.h.update(&self.buf);
            }
        }
    }

    /// Adds a u64.
    pub fn u64(&mut self, x: u64) {
        self.len_tag(1, 1);
        self.h.update(&x.to_le_bytes());
    }

    /// Adds raw bytes.
    pub fn bytes(&mut self, b: &[u8]) {
        self.len_tag(0, b.len());
        self.h.update(b);
    }

    /// Adds a serde value through its bincode-2 encoding (as stored in checkpoints).
    pub fn serde<T: Serialize + ?Sized>(
        &mut self,
        value: &T,
    ) -> Result<(), bincode::error::EncodeError> {
        let b = bincode::serde::encode_to_vec(value, bincode::config::standard())?;
        self.bytes(&b);
        Ok(())
    }

    /// The hash of everything added.
    pub fn finish(&self) -> u64 {
        self.h.digest()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hash(f: impl FnOnce(&mut StateHasher)) -> u64 {
        let mut h = StateHasher::new();
        f(&mut h);
        h.finish()
    }

    #[test]
    fn parts_hash_as_their_concatenation() {
        let v: Vec<f32> = (0..40_000).map(|i| i as f32 * 0.5).collect();
        let w: Vec<f64> = (0..20_000).map(|i| i as f64 * 0.25).collect();
        let a = hash(|h| h.f32s(&v));
        assert_eq!(
            a,
            hash(|h| h.f32_parts(&[&v[..7], &v[7..20_001], &v[20_001..]]))
        );
        assert_ne!(a, hash(|h| h.f32_parts(&[&v[..7]])));
        let b = hash(|h| h.f64s(&w));
        assert_eq!(b, hash(|h| h.f64_parts(&[&w[..9_999], &[], &w[9_999..]])));
    }

    #[test]
    fn sees_every_bit_and_the_split_between_pieces() {
        let a = hash(|h| h.f32s(&[1.0, 2.0, 0.0]));
        assert_eq!(a, hash(|h| h.f32s(&[1.0, 2.0, 0.0])));
        assert_ne!(a, hash(|h| h.f32s(&[1.0, 2.0, -0.0])));
        assert_ne!(
            a,
            hash(|h| h.f32s(&[1.0, f32::from_bits(2.0f32.to_bits() ^ 1), 0.0]))
        );
        assert_ne!(
            hash(|h| {
                h.f64s(&[1.0]);
                h.f64s(&[2.0, 3.0])
            }),
            hash(|h| {
                h.f64s(&[1.0, 2.0]);
                h.f64s(&[3.0])
            })
        );
        // A long array crosses the internal chunking.
        let v: Vec<f64> = (0..50_000).map(|i| i as f64).collect();
        let mut w = v.clone();
        w[49_999] = -1.0;
        assert_ne!(hash(|h| h.f64s(&v)), hash(|h| h.f64s(&w)));
        assert_ne!(hash(|h| h.u64(1)), hash(|h| h.u64(2)));
        assert_ne!(
            hash(|h| h.serde(&(1u32, "a")).unwrap()),
            hash(|h| h.serde(&(1u32, "b")).unwrap())
        );
    }
}
