//! Per-point attributes as the codec holds them (spec §8.4, §8.6 - §8.9, §10.2): the intensity
//! quantiser, the coded values of the encoder's input, one point's values and the decoded lists.

use super::EncodeOptions;
use crate::cloud::{Attribute, PointCloud};
use crate::container::{Header, ATTRIBUTE_BITS, ATTR_INTENSITY_BY_CELL};

/// Chooses the intensity quantiser (spec §8.4): exact when the values sit on a common grid that
/// fits 16 bits (integer LAS intensities, Ouster's 0..255, KITTI's hundredths), else 65535 levels.
pub(super) fn intensity_quantiser(values: &[f32]) -> (f64, f64) {
    let finite = || values.iter().copied().filter(|v| v.is_finite());
    let lo = finite().fold(f32::INFINITY, f32::min);
    let hi = finite().fold(f32::NEG_INFINITY, f32::max);
    if !lo.is_finite() || hi <= lo {
        return (if lo.is_finite() { lo as f64 } else { 0.0 }, 1.0);
    }
    let lo = lo as f64;
    let range = hi as f64 - lo;
    for step in [1.0, 0.5, 0.25, 0.1, 0.01, 1.0 / 255.0, 1.0 / 256.0, 0.001, 1.0 / 4096.0, 1.0 / 65535.0] {
        if range / step > 65535.0 {
            continue;
        }
        if finite().all(|v| dequantise_intensity(lo, step, quantise_intensity(lo, step, v)) == v) {
            return (lo, step);
        }
    }
    (lo, range / 65535.0)
}

pub(super) fn quantise_intensity(lo: f64, step: f64, v: f32) -> u16 {
    if !v.is_finite() {
        return 0;
    }
    ((v as f64 - lo) / step).round().clamp(0.0, 65535.0) as u16
}

/// Spec §10: intensity = f32(min + q * step), computed in f64.
pub fn dequantise_intensity(lo: f64, step: f64, q: u16) -> f32 {
    (lo + q as f64 * step) as f32
}

/// Per-point attribute lists, one per attribute, each `None` when absent: the encoder's coded
/// values ([`Quantised`]) and the decoder's ([`DecodedValues`]) differ only in how intensity and
/// returns are held. A new attribute adds its list here and to [`Columns::zip`].
#[derive(Debug, Clone)]
pub(super) struct Columns<I, R> {
    pub(super) intensity: Option<Vec<I>>,
    pub(super) class: Option<Vec<u8>>,
    pub(super) returns: Option<Vec<R>>,
    pub(super) flags: Option<Vec<u8>>,
    pub(super) colour: Option<Vec<[u16; 3]>>,
}

impl<I, R> Default for Columns<I, R> {
    fn default() -> Self {
        Columns { intensity: None, class: None, returns: None, flags: None, colour: None }
    }
}

/// An operation on one attribute's list, whatever its values, given the same list of another
/// [`Columns`].
trait ColumnOp {
    fn apply<T: Copy>(&mut self, to: &mut Option<Vec<T>>, from: Option<&Vec<T>>);
}

impl<I: Copy, R: Copy> Columns<I, R> {
    /// Applies `op` to each list, with the same list of `other`.
    fn zip(&mut self, other: Option<&Self>, op: &mut impl ColumnOp) {
        op.apply(&mut self.intensity, other.and_then(|o| o.intensity.as_ref()));
        op.apply(&mut self.class, other.and_then(|o| o.class.as_ref()));
        op.apply(&mut self.returns, other.and_then(|o| o.returns.as_ref()));
        op.apply(&mut self.flags, other.and_then(|o| o.flags.as_ref()));
        op.apply(&mut self.colour, other.and_then(|o| o.colour.as_ref()));
    }

    /// Empty lists, with room for `n` points, for the same attributes as `self`.
    pub(super) fn empty_like(&self, n: usize) -> Self {
        struct Like(usize);
        impl ColumnOp for Like {
            fn apply<T: Copy>(&mut self, to: &mut Option<Vec<T>>, from: Option<&Vec<T>>) {
                *to = from.map(|_| Vec::with_capacity(self.0));
            }
        }
        let mut out = Columns::default();
        out.zip(Some(self), &mut Like(n));
        out
    }

    /// Appends `copies` copies of point `i` of `from`.
    pub(super) fn repeat(&mut self, from: &Self, i: usize, copies: usize) {
        struct Repeat(usize, usize);
        impl ColumnOp for Repeat {
            fn apply<T: Copy>(&mut self, to: &mut Option<Vec<T>>, from: Option<&Vec<T>>) {
                if let (Some(to), Some(from)) = (to, from) {
                    to.extend(std::iter::repeat_n(from[self.0], self.1));
                }
            }
        }
        self.zip(Some(from), &mut Repeat(i, copies));
    }

    /// Appends another chunk's values.
    pub(super) fn append(&mut self, other: &Self) {
        struct Append;
        impl ColumnOp for Append {
            fn apply<T: Copy>(&mut self, to: &mut Option<Vec<T>>, from: Option<&Vec<T>>) {
                if let (Some(to), Some(from)) = (to, from) {
                    to.extend_from_slice(from);
                }
            }
        }
        self.zip(Some(other), &mut Append);
    }

    /// The values of points `order[0]`, `order[1]`, ...
    pub(super) fn permute(&mut self, order: &[usize]) {
        struct Permute<'a>(&'a [usize]);
        impl ColumnOp for Permute<'_> {
            fn apply<T: Copy>(&mut self, to: &mut Option<Vec<T>>, _: Option<&Vec<T>>) {
                if let Some(v) = to {
                    crate::cloud::permute(v, self.0);
                }
            }
        }
        self.zip(None, &mut Permute(order));
    }

    /// Keeps the values of the points where `keep` is true.
    pub(super) fn retain(&mut self, keep: &[bool]) {
        struct Retain<'a>(&'a [bool]);
        impl ColumnOp for Retain<'_> {
            fn apply<T: Copy>(&mut self, to: &mut Option<Vec<T>>, _: Option<&Vec<T>>) {
                crate::cloud::retain_kept(to, self.0);
            }
        }
        self.zip(None, &mut Retain(keep));
    }
}

/// Per-point attribute values as the encoder codes them (spec §8.4, §8.6 - §8.9): quantised
/// intensities, spec §8.7 returns symbols (number of returns × 16 + return number), coded colours
/// (divided by 257 in an 8-bit file).
pub(super) type Quantised = Columns<u16, u8>;

/// Per-point attributes as decoded (spec §10.2), as a [`PointCloud`] holds them.
pub(super) type DecodedValues = Columns<f32, [u8; 2]>;

/// How the header describes the coded values (spec §3, §8.4, §8.9).
pub(super) struct Quantisation {
    pub(super) intensity_min: f64,
    pub(super) intensity_step: f64,
    /// 0 without colours, else 8 or 16.
    pub(super) colour_bits: u8,
}

impl Columns<u16, u8> {
    /// The values of `cloud`'s attributes that `opts` codes (a list that does not hold one value
    /// a point is not coded), how the header describes them, and which attributes they are.
    pub(super) fn of(cloud: &PointCloud, opts: &EncodeOptions) -> (Quantised, Quantisation, Attributes) {
        let n = cloud.len();
        let intensity = cloud.intensity.as_ref().filter(|v| opts.intensity && v.len() == n);
        let (intensity_min, intensity_step) = intensity.map_or((0.0, 0.0), |v| intensity_quantiser(v));
        // Spec §8.9: 8-bit colours (each channel a multiple of 257, as 8-bit sources are read) are
        // coded divided by 257.
        let colour = cloud.colour.as_ref().filter(|v| opts.colour && v.len() == n);
        let colour_bits = match colour {
            None => 0,
            Some(c) if c.iter().flatten().all(|&x| x % 257 == 0) => 8,
            Some(_) => 16,
        };
        let colour_unit = if colour_bits == 8 { 257 } else { 1 };
        let values = Quantised {
            intensity: intensity
                .map(|v| v.iter().map(|&x| quantise_intensity(intensity_min, intensity_step, x)).collect()),
            class: cloud.classification.as_ref().filter(|v| opts.classification && v.len() == n).cloned(),
            // Spec §8.7: number of returns × 16 + return number.
            returns: cloud
                .returns
                .as_ref()
                .filter(|v| opts.returns && v.len() == n)
                .map(|v| v.iter().map(|r| r[1] << 4 | r[0]).collect()),
            flags: cloud.flags.as_ref().filter(|v| opts.flags && v.len() == n).cloned(),
            colour: colour.map(|c| c.iter().map(|rgb| rgb.map(|x| x / colour_unit)).collect()),
        };
        // Attribute bit 2 (spec §8.4) whenever intensity is coded, unless the caller needs a 1.3 file.
        let attributes = Attributes {
            coded: [
                values.intensity.is_some(),
                values.class.is_some(),
                values.returns.is_some(),
                values.flags.is_some(),
                values.colour.is_some(),
            ],
            by_cell: values.intensity.is_some() && opts.intensity_by_cell,
            colour_max: if colour_bits == 8 { 255 } else { u16::MAX },
        };
        (values, Quantisation { intensity_min, intensity_step, colour_bits }, attributes)
    }

    /// Point `i`'s values, 0 for attributes not coded.
    pub(super) fn at(&self, i: u32) -> PointValues {
        let i = i as usize;
        PointValues {
            intensity: self.intensity.as_ref().map_or(0, |v| v[i]),
            class: self.class.as_ref().map_or(0, |v| v[i]),
            returns: self.returns.as_ref().map_or(0, |v| v[i]),
            flags: self.flags.as_ref().map_or(0, |v| v[i]),
            colour: self.colour.as_ref().map_or([0; 3], |v| v[i]),
        }
    }
}

/// Which per-point attributes a chunk codes (spec §3 attribute bits 0 and 2 to 6).
#[derive(Clone, Copy)]
pub(super) struct Attributes {
    /// Whether each of [`Attribute::ALL`] is coded.
    coded: [bool; Attribute::ALL.len()],
    /// Attribute bit 2: direct points' intensities are predicted by cell and neighbours.
    pub(super) by_cell: bool,
    /// Spec §8.9: the largest coded colour channel value (255 or 65535).
    pub(super) colour_max: u16,
}

impl Attributes {
    pub(super) fn has(self, a: Attribute) -> bool {
        self.coded[a as usize]
    }

    /// Whether the chunk keeps the window of its last direct points (spec §8.4, §8.6).
    pub(super) fn window(self) -> bool {
        (self.has(Attribute::Intensity) && self.by_cell) || self.beyond_intensity()
    }

    pub(super) fn any(self) -> bool {
        self.coded.iter().any(|&c| c)
    }

    /// Whether any attribute other than intensity is coded.
    pub(super) fn beyond_intensity(self) -> bool {
        Attribute::ALL.iter().any(|&a| a != Attribute::Intensity && self.has(a))
    }

    /// The header's attribute bits (spec §3) for these attributes.
    pub(super) fn header_bits(self) -> u8 {
        let bits = ATTRIBUTE_BITS.iter().filter(|&&(a, _)| self.has(a)).fold(0, |bits, (_, bit)| bits | bit);
        bits | if self.by_cell { ATTR_INTENSITY_BY_CELL } else { 0 }
    }

    /// The attributes a file with header `h` codes.
    pub(super) fn of_header(h: &Header) -> Attributes {
        Attributes {
            coded: Attribute::ALL.map(|a| h.has(a)),
            by_cell: h.intensity_by_cell(),
            colour_max: if h.colour_bits == 8 { 255 } else { u16::MAX },
        }
    }
}

/// One point's attribute values as coded: quantised intensity, class, returns symbol (spec
/// §8.7: number of returns × 16 + return number); 0 for those the file does not have.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(super) struct PointValues {
    pub(super) intensity: u16,
    pub(super) class: u8,
    pub(super) returns: u8,
    pub(super) flags: u8,
    /// Coded red, green, blue (spec §8.9).
    pub(super) colour: [u16; 3],
}

impl Columns<f32, [u8; 2]> {
    /// Empty lists, with room for `n` points, for the attributes of `h`'s file.
    pub(super) fn with_capacity(h: &Header, n: usize) -> Self {
        Columns {
            intensity: h.has_intensity().then(|| Vec::with_capacity(n)),
            class: h.has_classification().then(|| Vec::with_capacity(n)),
            returns: h.has_returns().then(|| Vec::with_capacity(n)),
            flags: h.has_flags().then(|| Vec::with_capacity(n)),
            colour: h.has_colour().then(|| Vec::with_capacity(n)),
        }
    }

    /// Appends one point's coded values (spec §10.2; §8.7: the returns symbol's low four bits are
    /// the return number, its high four the number of returns).
    pub(super) fn push(&mut self, h: &Header, v: PointValues) {
        if let Some(int) = &mut self.intensity {
            int.push(dequantise_intensity(h.intensity_min, h.intensity_step, v.intensity));
        }
        if let Some(class) = &mut self.class {
            class.push(v.class);
        }
        if let Some(returns) = &mut self.returns {
            returns.push([v.returns & 15, v.returns >> 4]);
        }
        if let Some(flags) = &mut self.flags {
            flags.push(v.flags);
        }
        if let Some(colour) = &mut self.colour {
            // Spec §10.2: an 8-bit file's colours times 257.
            let unit = if h.colour_bits == 8 { 257 } else { 1 };
            colour.push(v.colour.map(|c| c * unit));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intensity_quantiser_is_exact_on_grids() {
        let ints: Vec<f32> = (0..300).map(|i| (i * 7 % 256) as f32).collect();
        let (lo, step) = intensity_quantiser(&ints);
        assert_eq!(step, 1.0);
        assert!(ints.iter().all(|&v| dequantise_intensity(lo, step, quantise_intensity(lo, step, v)) == v));
        let hundredths: Vec<f32> = (0..100).map(|i| i as f32 / 100.0).collect();
        let (lo, step) = intensity_quantiser(&hundredths);
        assert!(hundredths.iter().all(|&v| dequantise_intensity(lo, step, quantise_intensity(lo, step, v)) == v));
        let odd = [0.123_456_7f32, 1e6, -5.0];
        let (lo, step) = intensity_quantiser(&odd);
        for v in odd {
            let back = dequantise_intensity(lo, step, quantise_intensity(lo, step, v));
            assert!(((back - v).abs() as f64) <= step, "{v} -> {back}");
        }
    }
}
