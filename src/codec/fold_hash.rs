//! The hasher of the codec's own tables: the refinement's neighbourhood memo, the sensor search's
//! cell counts, the LAS acquisition order's spatial hash.

/// A multiply-fold with a final shift (so that the low bits, which pick a table's bucket, depend
/// on every bit of the key): enough for keys that are not chosen against it (a hostile file can at
/// worst slow its own decoding). No table hashed with it is iterated in an order that reaches a
/// file's bytes.
#[derive(Default, Clone, Copy)]
pub(crate) struct FoldHasher(u64);

impl std::hash::Hasher for FoldHasher {
    fn finish(&self) -> u64 {
        self.0 ^ (self.0 >> 29)
    }

    fn write(&mut self, bytes: &[u8]) {
        let mut words = bytes.chunks_exact(8);
        for w in &mut words {
            let mut word = [0u8; 8];
            word.copy_from_slice(w);
            self.write_u64(u64::from_le_bytes(word));
        }
        for &b in words.remainder() {
            self.write_u64(b as u64);
        }
    }

    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(29) ^ v).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    }

    fn write_u128(&mut self, v: u128) {
        let folded = (v as u64) ^ ((v >> 64) as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        self.write_u64(folded ^ folded >> 29);
    }
}

pub(crate) type FoldHash = std::hash::BuildHasherDefault<FoldHasher>;
