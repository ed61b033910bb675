//! Adaptive binary range coder (spec §7). The arithmetic is LZMA's carry-propagating range coder
//! with 12-bit probabilities; the models adapt quickly at first and then settle (a per-context
//! counter picks the adaptation shift), which matters for the many small contexts of a voxel chunk.

/// Probability precision of the coder, in bits.
const PROB_BITS: u32 = 12;
/// Range renormalisation threshold.
const TOP: u32 = 1 << 24;
/// The most bits [`Encoder::uniform_step`] codes in one step: the range keeps at least 2^8 of its
/// 2^24 or more, so that a step wastes at most 1/256 of a bit.
pub const UNIFORM_BITS: u32 = 16;

/// The low `n` bits (`n` up to 64).
pub(crate) fn low_mask(n: u32) -> u64 {
    u64::MAX.checked_shr(64 - n).unwrap_or(0)
}

/// Bits of the total of a [`Coder::symbol`] table: its intervals add up to 2^15.
pub const SYMBOL_TOTAL_BITS: u32 = 15;

/// The steps of at most [`UNIFORM_BITS`] that code `n` bits, highest first: (shift, bits).
fn uniform_steps(n: u32) -> impl Iterator<Item = (u32, u32)> {
    (0..n.div_ceil(UNIFORM_BITS)).rev().map(move |k| (k * UNIFORM_BITS, (n - k * UNIFORM_BITS).min(UNIFORM_BITS)))
}

/// One adaptive binary context: the probability that the next bit is 0, in 1/65536 units, and how
/// many bits it has seen (capped), which sets how fast it adapts.
#[derive(Debug, Clone, Copy)]
pub struct BitModel {
    p0: u16,
    seen: u8,
}

impl Default for BitModel {
    fn default() -> Self {
        BitModel { p0: 1 << 15, seen: 0 }
    }
}

/// Adaptation shift by number of bits seen: 1/2, 1/4, ... then 1/32 (spec §7.2). A static, not a
/// const: a const array indexed at run time is rebuilt on the stack at every coded bit.
static SHIFTS: [u8; 8] = [1, 2, 2, 3, 3, 4, 4, 5];

impl BitModel {
    /// Probability of a 0 bit as used by the coder, in (0, 4096).
    #[inline]
    fn p12(self) -> u32 {
        ((self.p0 as u32) >> (16 - PROB_BITS)).clamp(1, (1 << PROB_BITS) - 1)
    }

    /// What coding `bit` would cost now, in bits (for rate estimates; the model is not updated):
    /// -log2 of its probability, looked up (the same values, computed once).
    #[inline]
    pub fn cost(self, bit: bool) -> f64 {
        static COST: std::sync::LazyLock<Vec<f64>> = std::sync::LazyLock::new(|| {
            (0..1u32 << PROB_BITS).map(|p| -(p as f64 / (1u32 << PROB_BITS) as f64).log2()).collect()
        });
        let p0 = self.p12();
        COST[if bit { (1 << PROB_BITS) - p0 } else { p0 } as usize]
    }

    /// A context that starts at probability `p0` of a 0 (in 1/65536) as if it had already seen
    /// `seen` bits (0..=7: the adaptation shift it starts at, spec §7.2): a trained prior (§8.3.8).
    pub const fn with_prior(p0: u16, seen: u8) -> BitModel {
        BitModel { p0, seen }
    }

    /// The context's state: its probability of a 0 (in 1/65536) and the bits it has seen (capped).
    pub fn state(self) -> (u16, u8) {
        (self.p0, self.seen)
    }

    /// Adapts the context to `bit` as coding it would (for fitting priors without coding).
    pub fn adapt(&mut self, bit: bool) {
        self.update(bit);
    }

    #[inline]
    fn update(&mut self, bit: bool) {
        let shift = SHIFTS[self.seen as usize & (SHIFTS.len() - 1)];
        self.seen += ((self.seen as usize) < SHIFTS.len() - 1) as u8;
        // Both moves computed, one kept: the bit is what the coder cannot predict.
        let down = self.p0 - (self.p0 >> shift);
        let up = self.p0 + ((u16::MAX - self.p0) >> shift);
        self.p0 = if bit { down } else { up };
    }
}

/// Range encoder writing into a byte vector (a clone codes on from where it was, so that an encoder
/// can try two codings and keep the smaller).
#[derive(Debug, Clone)]
pub struct Encoder {
    low: u64,
    range: u32,
    cache: u8,
    cache_size: u64,
    out: Vec<u8>,
}

impl Default for Encoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Encoder {
    pub fn new() -> Self {
        Self::with_capacity(0)
    }

    /// An encoder whose output has room for `bytes` before it grows.
    pub fn with_capacity(bytes: usize) -> Self {
        Encoder { low: 0, range: u32::MAX, cache: 0, cache_size: 1, out: Vec::with_capacity(bytes) }
    }

    fn shift_low(&mut self) {
        if (self.low as u32) < 0xFF00_0000 || (self.low >> 32) != 0 {
            let carry = (self.low >> 32) as u8;
            let mut temp = self.cache;
            loop {
                self.out.push(temp.wrapping_add(carry));
                temp = 0xFF;
                self.cache_size -= 1;
                if self.cache_size == 0 {
                    break;
                }
            }
            self.cache = ((self.low >> 24) & 0xFF) as u8;
        }
        self.cache_size += 1;
        self.low = (self.low & 0x00FF_FFFF) << 8;
    }

    /// Codes `bit` with the adaptive context `m`.
    #[inline(always)]
    pub fn bit(&mut self, m: &mut BitModel, bit: bool) {
        let bound = (self.range >> PROB_BITS) * m.p12();
        if bit {
            self.low += bound as u64;
            self.range -= bound;
        } else {
            self.range = bound;
        }
        m.update(bit);
        while self.range < TOP {
            self.range <<= 8;
            self.shift_low();
        }
    }

    /// Codes the low `n` bits of `value` (most significant first) at probability 1/2 each.
    pub fn raw_bits(&mut self, value: u64, n: u32) {
        for i in (0..n).rev() {
            self.range >>= 1;
            if (value >> i) & 1 != 0 {
                self.low += self.range as u64;
            }
            while self.range < TOP {
                self.range <<= 8;
                self.shift_low();
            }
        }
    }

    /// Codes the low `n` bits of `value` at probability 1/2 each in one step (spec §7.3.1; `n` at
    /// most [`UNIFORM_BITS`]): the range divided by 2^n, truncated, not bit after bit as
    /// [`Encoder::raw_bits`] does (other bytes: the two are not interchangeable).
    #[inline]
    pub fn uniform_step(&mut self, value: u64, n: u32) {
        debug_assert!(n <= UNIFORM_BITS);
        self.range >>= n;
        self.low += (value & ((1 << n) - 1)) * u64::from(self.range);
        while self.range < TOP {
            self.range <<= 8;
            self.shift_low();
        }
    }

    /// Codes the interval `start..end` of a total of 2^[`SYMBOL_TOTAL_BITS`] (spec §7.3.2).
    #[inline(always)]
    fn interval(&mut self, start: u32, end: u32) {
        let r = self.range >> SYMBOL_TOTAL_BITS;
        self.low += u64::from(start * r);
        self.range = (end - start) * r;
        while self.range < TOP {
            self.range <<= 8;
            self.shift_low();
        }
    }

    /// Bytes produced so far, counting those held back for carry propagation: a rate estimate
    /// that is exact up to the final flush.
    pub fn len(&self) -> usize {
        self.out.len() + self.cache_size as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Flushes the coder and returns the coded bytes.
    pub fn finish(mut self) -> Vec<u8> {
        for _ in 0..5 {
            self.shift_low();
        }
        self.out
    }
}

/// Range decoder over a byte slice. Reading past the end yields zero bytes and is reported by
/// [`Decoder::overrun`], so hostile input cannot make it panic; callers check it at the end.
#[derive(Debug)]
pub struct Decoder<'a> {
    code: u32,
    range: u32,
    data: &'a [u8],
    pos: usize,
}

impl<'a> Decoder<'a> {
    pub fn new(data: &'a [u8]) -> Self {
        let mut d = Decoder { code: 0, range: u32::MAX, data, pos: 0 };
        for _ in 0..5 {
            d.code = (d.code << 8) | d.next_byte() as u32;
        }
        d
    }

    #[inline]
    fn next_byte(&mut self) -> u8 {
        let b = self.data.get(self.pos).copied().unwrap_or(0);
        self.pos += 1;
        b
    }

    #[inline(always)]
    pub fn bit(&mut self, m: &mut BitModel) -> bool {
        let bound = (self.range >> PROB_BITS) * m.p12();
        let bit = if self.code < bound {
            self.range = bound;
            false
        } else {
            self.code -= bound;
            self.range -= bound;
            true
        };
        m.update(bit);
        while self.range < TOP {
            self.range <<= 8;
            self.code = (self.code << 8) | self.next_byte() as u32;
        }
        bit
    }

    pub fn raw_bits(&mut self, n: u32) -> u64 {
        let mut v = 0u64;
        for _ in 0..n {
            self.range >>= 1;
            let bit = self.code >= self.range;
            if bit {
                self.code -= self.range;
            }
            v = (v << 1) | bit as u64;
            while self.range < TOP {
                self.range <<= 8;
                self.code = (self.code << 8) | self.next_byte() as u32;
            }
        }
        v
    }

    /// Reads what [`Encoder::uniform_step`] coded: `n` bits (at most [`UNIFORM_BITS`]). A corrupt
    /// stream's value beyond them is cut to the largest.
    #[inline]
    pub fn uniform_step(&mut self, n: u32) -> u64 {
        self.range >>= n;
        let v = (self.code / self.range).min((1 << n) - 1);
        self.code -= v * self.range;
        while self.range < TOP {
            self.range <<= 8;
            self.code = (self.code << 8) | self.next_byte() as u32;
        }
        u64::from(v)
    }

    /// Reads what [`Encoder::interval`] coded: the symbol `s` whose interval `cum[s]..cum[s + 1]`
    /// (`cum` rising from 0 to 2^[`SYMBOL_TOTAL_BITS`]) holds the code; a corrupt stream's
    /// beyond the last interval reads as the last symbol.
    #[inline(always)]
    fn interval(&mut self, cum: &[u32]) -> usize {
        let r = self.range >> SYMBOL_TOTAL_BITS;
        let target = (self.code / r).min((1 << SYMBOL_TOTAL_BITS) - 1);
        let last = cum.len() - 2;
        // Linear, not a bisection: the usual symbols (short bit lengths) come first, so it ends early.
        let s = cum[1..=last].iter().take_while(|&&c| c <= target).count();
        let (start, end) = (cum[s], cum[s + 1]);
        self.code -= start * r;
        // A corrupt stream: the code may lie beyond the symbol's interval; keep it in the range.
        self.range = (end - start) * r;
        if self.code >= self.range {
            self.code = self.range - 1;
        }
        while self.range < TOP {
            self.range <<= 8;
            self.code = (self.code << 8) | self.next_byte() as u32;
        }
        s
    }

    /// True when the decoder has read past the end of its data: the stream was truncated or corrupt.
    /// (The encoder's 5 flush bytes mean a valid stream never needs more than its own length.)
    pub fn overrun(&self) -> bool {
        self.pos > self.data.len()
    }

    /// Bytes consumed so far.
    pub fn position(&self) -> usize {
        self.pos.min(self.data.len())
    }
}

/// The coder's side of a decision: the [`Encoder`] codes the value it is given, the [`Decoder`]
/// ignores it and returns what it reads, [`Cost`] adds up what coding it would cost. A model
/// writes one walk through its decisions, generic over the coder, and encoding, decoding and
/// rate estimates cannot drift apart.
pub trait Coder {
    /// Codes `value` with the adaptive context `m`; returns the bit coded.
    fn bit(&mut self, m: &mut BitModel, value: bool) -> bool;
    /// Codes `value` at probability 1/2.
    fn raw_bit(&mut self, value: bool) -> bool;

    /// Codes the low `n` bits of `value` (`n` up to 64) at probability 1/2 each, in steps of
    /// [`Encoder::uniform_step`] of at most [`UNIFORM_BITS`], the highest first; returns them.
    fn uniform(&mut self, value: u64, n: u32) -> u64;

    /// Codes symbol `value` of the table `cum` (intervals `cum[s]..cum[s + 1]`, rising from 0 to
    /// 2^[`SYMBOL_TOTAL_BITS`], none empty: see [`crate::symbol_coder`]); returns the symbol coded.
    fn symbol(&mut self, cum: &[u32], value: usize) -> usize;

    /// True when a decoder has read past the end of its data (see [`Decoder::overrun`]); an
    /// encoder or a rate estimate never has.
    fn overrun(&self) -> bool {
        false
    }

    /// Codes an unsigned integer (spec §7.3).
    fn uint(&mut self, m: &mut UIntModel, value: u64) -> u64
    where
        Self: Sized,
    {
        m.code(self, value)
    }

    /// Codes a signed integer (spec §7.3).
    fn int(&mut self, m: &mut IntModel, value: i64) -> i64
    where
        Self: Sized,
    {
        m.code(self, value)
    }

    /// Runs `f` as one term of a rate estimate: [`Cost`] sums its decisions apart, then adds
    /// them, so that an estimate adds the same numbers in the same order whoever groups them.
    fn group<R>(&mut self, f: impl FnOnce(&mut Self) -> R) -> R
    where
        Self: Sized,
    {
        f(self)
    }
}

impl Coder for Encoder {
    #[inline(always)]
    fn bit(&mut self, m: &mut BitModel, value: bool) -> bool {
        Encoder::bit(self, m, value);
        value
    }

    #[inline]
    fn raw_bit(&mut self, value: bool) -> bool {
        self.raw_bits(value as u64, 1);
        value
    }

    #[inline(always)]
    fn symbol(&mut self, cum: &[u32], value: usize) -> usize {
        self.interval(cum[value], cum[value + 1]);
        value
    }

    #[inline]
    fn uniform(&mut self, value: u64, n: u32) -> u64 {
        for (shift, bits) in uniform_steps(n) {
            self.uniform_step(value >> shift, bits);
        }
        value & low_mask(n)
    }
}

impl Coder for Decoder<'_> {
    #[inline(always)]
    fn bit(&mut self, m: &mut BitModel, _: bool) -> bool {
        Decoder::bit(self, m)
    }

    #[inline]
    fn raw_bit(&mut self, _: bool) -> bool {
        self.raw_bits(1) != 0
    }

    #[inline(always)]
    fn symbol(&mut self, cum: &[u32], _: usize) -> usize {
        self.interval(cum)
    }

    #[inline]
    fn uniform(&mut self, _: u64, n: u32) -> u64 {
        uniform_steps(n).fold(0, |v, (_, bits)| v << bits | self.uniform_step(bits))
    }

    fn overrun(&self) -> bool {
        Decoder::overrun(self)
    }
}

/// A [`Coder`] that adds up what each decision would cost, in bits, with the contexts as they
/// are (it does not adapt them): the rate estimate of the encoder's mode decision.
#[derive(Debug, Clone, Copy, Default)]
pub struct Cost {
    pub bits: f64,
}

impl Cost {
    /// What `walk` would cost now, in bits, without adapting a model.
    pub fn of<R>(walk: impl FnOnce(&mut Cost) -> R) -> f64 {
        let mut c = Cost::default();
        walk(&mut c);
        c.bits
    }
}

impl Coder for Cost {
    #[inline]
    fn bit(&mut self, m: &mut BitModel, value: bool) -> bool {
        self.bits += m.cost(value);
        value
    }

    #[inline]
    fn raw_bit(&mut self, value: bool) -> bool {
        self.bits += 1.0;
        value
    }

    fn uniform(&mut self, value: u64, n: u32) -> u64 {
        self.bits += f64::from(n);
        value
    }

    fn symbol(&mut self, cum: &[u32], value: usize) -> usize {
        self.bits += symbol_cost(cum, value);
        value
    }

    fn uint(&mut self, m: &mut UIntModel, value: u64) -> u64 {
        self.group(|c| m.code(c, value))
    }

    fn int(&mut self, m: &mut IntModel, value: i64) -> i64 {
        self.group(|c| m.code(c, value))
    }

    fn group<R>(&mut self, f: impl FnOnce(&mut Self) -> R) -> R {
        let mut term = Cost::default();
        let r = f(&mut term);
        self.bits += term.bits;
        r
    }
}

/// What coding symbol `value` of the table `cum` costs, in bits.
pub fn symbol_cost(cum: &[u32], value: usize) -> f64 {
    f64::from(SYMBOL_TOTAL_BITS) - f64::from(cum[value + 1] - cum[value]).log2()
}

/// Adaptive Exp-Golomb code for unsigned integers (spec §7.3): the bit length of `v + 1` in unary
/// with one context per position, then the bits below the leading one, the top `CTX_MANTISSA`
/// of them with contexts per (length, position) and the rest at probability 1/2.
#[derive(Debug, Clone)]
pub struct UIntModel {
    len: [BitModel; 64],
    mantissa: [[BitModel; CTX_MANTISSA]; 64],
}

const CTX_MANTISSA: usize = 2;

impl Default for UIntModel {
    fn default() -> Self {
        UIntModel { len: [BitModel::default(); 64], mantissa: [[BitModel::default(); CTX_MANTISSA]; 64] }
    }
}

/// Contexts of one [`UIntModel`]: the 64 length positions, then the mantissa contexts of each length.
pub const UINT_CONTEXTS: usize = 64 + 64 * CTX_MANTISSA;

impl UIntModel {
    /// A model whose context `i` (0..[`UINT_CONTEXTS`]: length position `i`, or for `i >= 64`
    /// mantissa bit `(i - 64) % 2` of length `(i - 64) / 2 + 1`) starts as `f(i)` (spec §8.3.8).
    pub fn with_priors(mut f: impl FnMut(usize) -> BitModel) -> UIntModel {
        UIntModel {
            len: std::array::from_fn(&mut f),
            mantissa: std::array::from_fn(|n| std::array::from_fn(|j| f(64 + n * CTX_MANTISSA + j))),
        }
    }

    /// Codes `v` (the encoder's value, below `u64::MAX`, so [`IntModel`] takes `i64::MIN + 1 ..=
    /// i64::MAX`); returns the value coded. Never panics on any decoder input.
    pub fn code<C: Coder>(&mut self, c: &mut C, v: u64) -> u64 {
        let x = v.saturating_add(1);
        let target = 64 - x.leading_zeros(); // >= 1
        let mut nbits = 1u32;
        while nbits < 64 && c.bit(&mut self.len[nbits as usize - 1], nbits < target) {
            nbits += 1;
        }
        let rest = nbits - 1;
        let mut out = 1u64;
        for j in 0..rest {
            let b = (x >> (rest - 1 - j)) & 1 != 0;
            let b = if (j as usize) < CTX_MANTISSA {
                c.bit(&mut self.mantissa[nbits as usize - 1][j as usize], b)
            } else {
                c.raw_bit(b)
            };
            out = (out << 1) | b as u64;
        }
        out - 1
    }

    pub fn encode(&mut self, enc: &mut Encoder, v: u64) {
        self.code(enc, v);
    }

    pub fn decode(&mut self, dec: &mut Decoder) -> u64 {
        self.code(dec, 0)
    }
}

/// Signed integers via the zig-zag map onto [`UIntModel`].
#[derive(Debug, Clone, Default)]
pub struct IntModel(UIntModel);

impl IntModel {
    pub fn code<C: Coder>(&mut self, c: &mut C, v: i64) -> i64 {
        let u = self.0.code(c, ((v << 1) ^ (v >> 63)) as u64);
        ((u >> 1) as i64) ^ -((u & 1) as i64)
    }

    pub fn encode(&mut self, enc: &mut Encoder, v: i64) {
        self.code(enc, v);
    }

    pub fn decode(&mut self, dec: &mut Decoder) -> i64 {
        self.code(dec, 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: &mut u64) -> u64 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        *seed >> 33
    }

    #[test]
    fn bits_round_trip_and_compress_skewed_data() {
        let mut seed = 7;
        let bits: Vec<bool> = (0..100_000).map(|_| lcg(&mut seed) % 10 == 0).collect();
        let mut enc = Encoder::new();
        let mut m = BitModel::default();
        for &b in &bits {
            enc.bit(&mut m, b);
        }
        let out = enc.finish();
        // Entropy of p = 0.1 is 0.469 bits; allow 4% overhead (shift-5 adaptation noise).
        assert!((out.len() * 8) as f64 <= 100_000.0 * 0.469 * 1.04, "{} bytes", out.len());
        let mut dec = Decoder::new(&out);
        let mut m = BitModel::default();
        for &b in &bits {
            assert_eq!(dec.bit(&mut m), b);
        }
        assert!(!dec.overrun());
    }

    #[test]
    fn a_bit_costs_minus_log2_of_its_probability() {
        for p0 in (0..=u16::MAX).step_by(7).chain([0, 15, 16, u16::MAX]) {
            let m = BitModel { p0, seen: 0 };
            let p = m.p12() as f64 / 4096.0;
            assert_eq!(m.cost(false).to_bits(), (-p.log2()).to_bits(), "p0 {p0}");
            assert_eq!(m.cost(true).to_bits(), (-(1.0 - p).log2()).to_bits(), "p0 {p0}");
        }
    }

    #[test]
    fn the_adaptation_follows_the_shift_table() {
        // Spec §7.2: after k bits seen the shift is SHIFTS[k], then 5 from the eighth bit on.
        let mut m = BitModel::default();
        let mut p0 = m.p0;
        for k in 0..12 {
            let bit = k % 3 == 0;
            m.update(bit);
            let shift = [1, 2, 2, 3, 3, 4, 4, 5][k.min(7)];
            p0 = if bit { p0 - (p0 >> shift) } else { p0 + ((u16::MAX - p0) >> shift) };
            assert_eq!(m.p0, p0, "bit {k}");
        }
    }

    #[test]
    fn integers_round_trip_including_extremes() {
        let values: Vec<u64> = vec![0, 1, 2, 3, 1000, 65535, 1 << 40, u64::MAX - 1, 7, 0];
        let signed: Vec<i64> = vec![0, -1, 1, i64::MIN + 1, i64::MAX, -1000, 123456789];
        let mut enc = Encoder::new();
        let (mut um, mut sm) = (UIntModel::default(), IntModel::default());
        for &v in &values {
            um.encode(&mut enc, v);
        }
        for &v in &signed {
            sm.encode(&mut enc, v);
        }
        enc.raw_bits(0b1011, 4);
        let out = enc.finish();
        let mut dec = Decoder::new(&out);
        let (mut um, mut sm) = (UIntModel::default(), IntModel::default());
        for &v in &values {
            assert_eq!(um.decode(&mut dec), v);
        }
        for &v in &signed {
            assert_eq!(sm.decode(&mut dec), v);
        }
        assert_eq!(dec.raw_bits(4), 0b1011);
        assert!(!dec.overrun());
    }

    #[test]
    fn garbage_and_empty_input_never_panic() {
        for data in [&[][..], &[0xFF; 3][..], &[0x12, 0x34, 0x56, 0x78, 0x9A, 0xBC, 0xDE, 0xF0][..]] {
            let mut dec = Decoder::new(data);
            let mut um = UIntModel::default();
            for _ in 0..100 {
                um.decode(&mut dec);
            }
            assert!(dec.overrun());
        }
    }
}
