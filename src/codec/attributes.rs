//! Per-point attributes as the codec holds them (spec §8.4, §8.6 - §8.9, §10.2): the intensity
//! quantiser, the coded values of the encoder's input, one point's values and the decoded lists.

use crate::container::Header;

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

/// Per-point attribute values as the encoder codes them (spec §8.4, §8.6, §8.7), each `None` when
/// not coded.
#[derive(Clone, Default)]
pub(super) struct Quantised {
    pub(super) intensity: Option<Vec<u16>>,
    pub(super) class: Option<Vec<u8>>,
    /// Spec §8.7 symbols: number of returns × 16 + return number.
    pub(super) returns: Option<Vec<u8>>,
    pub(super) flags: Option<Vec<u8>>,
    /// Spec §8.9: coded colours (divided by 257 in an 8-bit file).
    pub(super) colour: Option<Vec<[u16; 3]>>,
}

impl Quantised {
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

/// Which per-point attributes a chunk codes (spec §3 attribute bits 0, 2, 3 and 4).
#[derive(Clone, Copy)]
pub(super) struct Attributes {
    pub(super) intensity: bool,
    /// Attribute bit 2: direct points' intensities are predicted by cell and neighbours.
    pub(super) by_cell: bool,
    pub(super) class: bool,
    pub(super) returns: bool,
    pub(super) flags: bool,
    pub(super) colour: bool,
    /// Spec §8.9: the largest coded colour channel value (255 or 65535).
    pub(super) colour_max: u16,
}

impl Attributes {
    /// Whether the chunk keeps the window of its last direct points (spec §8.4, §8.6).
    pub(super) fn window(self) -> bool {
        (self.intensity && self.by_cell) || self.class || self.returns || self.flags || self.colour
    }

    pub(super) fn any(self) -> bool {
        self.intensity || self.class || self.returns || self.flags || self.colour
    }
}

/// One point's attribute values as coded: quantised intensity, class, returns symbol (spec
/// §8.7: number of returns × 16 + return number); 0 for those the file does not have.
#[derive(Clone, Copy, Default)]
pub(super) struct PointValues {
    pub(super) intensity: u16,
    pub(super) class: u8,
    pub(super) returns: u8,
    pub(super) flags: u8,
    /// Coded red, green, blue (spec §8.9).
    pub(super) colour: [u16; 3],
}

/// Per-point attributes as decoded (spec §10.2), each `None` when the file has none.
#[derive(Debug, Default)]
pub(super) struct DecodedValues {
    pub(super) intensity: Option<Vec<f32>>,
    pub(super) class: Option<Vec<u8>>,
    pub(super) returns: Option<Vec<[u8; 2]>>,
    pub(super) flags: Option<Vec<u8>>,
    pub(super) colour: Option<Vec<[u16; 3]>>,
}

impl DecodedValues {
    /// Empty lists, with room for `n` points, for the attributes of `h`'s file.
    pub(super) fn with_capacity(h: &Header, n: usize) -> Self {
        DecodedValues {
            intensity: h.has_intensity().then(|| Vec::with_capacity(n)),
            class: h.has_classification().then(|| Vec::with_capacity(n)),
            returns: h.has_returns().then(|| Vec::with_capacity(n)),
            flags: h.has_flags().then(|| Vec::with_capacity(n)),
            colour: h.has_colour().then(|| Vec::with_capacity(n)),
        }
    }

    /// Empty lists for the same attributes as `self`.
    pub(super) fn empty_with_capacity(&self, n: usize) -> Self {
        DecodedValues {
            intensity: self.intensity.as_ref().map(|_| Vec::with_capacity(n)),
            class: self.class.as_ref().map(|_| Vec::with_capacity(n)),
            returns: self.returns.as_ref().map(|_| Vec::with_capacity(n)),
            flags: self.flags.as_ref().map(|_| Vec::with_capacity(n)),
            colour: self.colour.as_ref().map(|_| Vec::with_capacity(n)),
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

    /// Appends `copies` copies of point `i` of `from`.
    pub(super) fn repeat(&mut self, from: &DecodedValues, i: usize, copies: usize) {
        if let (Some(all), Some(v)) = (&mut self.intensity, &from.intensity) {
            all.extend(std::iter::repeat_n(v[i], copies));
        }
        if let (Some(all), Some(v)) = (&mut self.class, &from.class) {
            all.extend(std::iter::repeat_n(v[i], copies));
        }
        if let (Some(all), Some(v)) = (&mut self.returns, &from.returns) {
            all.extend(std::iter::repeat_n(v[i], copies));
        }
        if let (Some(all), Some(v)) = (&mut self.flags, &from.flags) {
            all.extend(std::iter::repeat_n(v[i], copies));
        }
        if let (Some(all), Some(v)) = (&mut self.colour, &from.colour) {
            all.extend(std::iter::repeat_n(v[i], copies));
        }
    }

    /// Appends another chunk's values.
    pub(super) fn append(&mut self, other: DecodedValues) {
        if let (Some(all), Some(v)) = (&mut self.intensity, other.intensity) {
            all.extend_from_slice(&v);
        }
        if let (Some(all), Some(v)) = (&mut self.class, other.class) {
            all.extend_from_slice(&v);
        }
        if let (Some(all), Some(v)) = (&mut self.returns, other.returns) {
            all.extend_from_slice(&v);
        }
        if let (Some(all), Some(v)) = (&mut self.flags, other.flags) {
            all.extend_from_slice(&v);
        }
        if let (Some(all), Some(v)) = (&mut self.colour, other.colour) {
            all.extend_from_slice(&v);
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
