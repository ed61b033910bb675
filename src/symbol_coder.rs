//! Adaptive models of small alphabets for the range coder (spec §7.3.2): one coder step a symbol
//! where a binary tree takes one decision a bit. The model counts its symbols and, every so
//! often (more rarely as it settles, as LASzip's `ArithmeticModel` does), turns the counts
//! into the table of intervals the coder uses, in integers, so that every decoder computes the
//! same table.

use crate::entropy::{Coder, SYMBOL_TOTAL_BITS};

/// Symbols of a [`Symbols16`].
pub const SYMBOLS: usize = 16;
/// Counts are halved when their total passes this.
const MAX_TOTAL: u32 = 1 << 12;
/// The most symbols between two updates of the table.
const MAX_UPDATE_CYCLE: u32 = 32;
/// What a symbol adds to its count: with [`MAX_TOTAL`], how fast old counts fade.
const INCREMENT: u32 = 32;

/// An adaptive model of a symbol below [`SYMBOLS`].
#[derive(Debug, Clone)]
pub struct Symbols16 {
    counts: [u32; SYMBOLS],
    /// The coder's table: symbol `s` has `cum[s]..cum[s + 1]` of 2^[`SYMBOL_TOTAL_BITS`].
    cum: [u32; SYMBOLS + 1],
    until_update: u32,
    update_cycle: u32,
}

impl Default for Symbols16 {
    fn default() -> Self {
        let mut m = Symbols16 {
            counts: [1; SYMBOLS],
            cum: [0; SYMBOLS + 1],
            until_update: 0,
            update_cycle: (SYMBOLS as u32 + 6) / 2,
        };
        m.update_table();
        m.until_update = m.update_cycle;
        m
    }
}

impl Symbols16 {
    /// Codes `v` (the encoder's, below [`SYMBOLS`]); returns the symbol coded.
    #[inline]
    pub fn code<C: Coder>(&mut self, c: &mut C, v: usize) -> usize {
        let s = c.symbol(&self.cum, v.min(SYMBOLS - 1));
        self.counts[s] += INCREMENT;
        self.until_update -= 1;
        if self.until_update == 0 {
            self.update_cycle = (self.update_cycle * 5 / 4).min(MAX_UPDATE_CYCLE);
            self.until_update = self.update_cycle;
            self.update_table();
        }
        s
    }

    /// The table from the counts: every symbol one unit, the rest of the total shared by count
    /// (rounded down), so that no interval is empty and they add up to the total.
    fn update_table(&mut self) {
        let mut total: u32 = self.counts.iter().sum();
        if total > MAX_TOTAL {
            self.counts.iter_mut().for_each(|c| *c = c.div_ceil(2));
            total = self.counts.iter().sum();
        }
        let share = u64::from((1 << SYMBOL_TOTAL_BITS) - SYMBOLS as u32);
        let mut below = 0u64;
        for s in 0..SYMBOLS {
            self.cum[s] = s as u32 + (below * share / u64::from(total)) as u32;
            below += u64::from(self.counts[s]);
        }
        self.cum[SYMBOLS] = 1 << SYMBOL_TOTAL_BITS;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::entropy::{Decoder, Encoder};

    #[test]
    fn symbols_round_trip_and_compress_a_skewed_source() {
        let mut seed = 9u64;
        let values: Vec<usize> = (0..50_000)
            .map(|_| {
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                // Mostly 5 or 6, sometimes anything.
                match seed >> 60 {
                    0..=9 => 5,
                    10..=13 => 6,
                    _ => (seed >> 33) as usize % SYMBOLS,
                }
            })
            .collect();
        let mut enc = Encoder::new();
        let mut m = Symbols16::default();
        for &v in &values {
            assert_eq!(m.code(&mut enc, v), v);
        }
        let bytes = enc.finish();
        // Entropy: 10/16 and 4/16 plus 2/16 spread over 16: about 1.69 bits a symbol; the fast
        // fading counts pay a few per cent for following a source that changes (4 bits: none).
        assert!(bytes.len() * 8 < values.len() * 18 / 10, "{} bytes", bytes.len());
        let mut dec = Decoder::new(&bytes);
        let mut m = Symbols16::default();
        for &v in &values {
            assert_eq!(m.code(&mut dec, 0), v);
        }
        assert!(!dec.overrun());
    }

    #[test]
    fn garbage_decodes_to_symbols_without_panic() {
        for data in [&[][..], &[0xff; 9][..], &[0x80, 0, 0xff, 3, 7, 0xfe, 0x11][..]] {
            let mut dec = Decoder::new(data);
            let mut m = Symbols16::default();
            for _ in 0..5000 {
                assert!(m.code(&mut dec, 0) < SYMBOLS);
            }
        }
    }
}
