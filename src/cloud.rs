//! The in-memory point cloud that every reader produces and every writer consumes.

use crate::las_fields::LasFields;
use crate::limits::{Budget, LimitExceeded};

/// A per-point attribute a [`PointCloud`] may carry beyond positions, in the order the codec codes
/// them (spec §8, step 4). A new attribute adds a variant here, its list to `PointCloud`, its
/// header bit to `container::ATTRIBUTE_BITS` (and a version to `container::version`), its coder
/// to `codec::attribute_coder`, and its field to the readers and writers that carry it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Attribute {
    Intensity,
    Classification,
    Returns,
    Flags,
    Colour,
}

impl Attribute {
    pub const ALL: [Attribute; 5] =
        [Attribute::Intensity, Attribute::Classification, Attribute::Returns, Attribute::Flags, Attribute::Colour];

    /// Bytes of one point's value in its [`PointCloud`] list.
    pub const fn bytes(self) -> u64 {
        match self {
            Attribute::Intensity => 4,
            Attribute::Classification => 1,
            Attribute::Returns => 2,
            Attribute::Flags => 1,
            Attribute::Colour => 6,
        }
    }

    /// What budgets and errors call its list.
    pub const fn name(self) -> &'static str {
        match self {
            Attribute::Intensity => "intensity",
            Attribute::Classification => "classification",
            Attribute::Returns => "returns",
            Attribute::Flags => "classification flags",
            Attribute::Colour => "colours",
        }
    }
}

const _: () = {
    let mut i = 0;
    while i < Attribute::ALL.len() {
        assert!(Attribute::ALL[i] as usize == i, "Attribute::ALL lists the attributes in declaration order");
        i += 1;
    }
};

/// Bytes of one point's position in a [`PointCloud`].
pub const POSITION_BYTES: u64 = 24;
/// Bytes of one point's values of every attribute.
pub const ALL_ATTRIBUTE_BYTES: u64 = {
    let (mut sum, mut i) = (0, 0);
    while i < Attribute::ALL.len() {
        sum += Attribute::ALL[i].bytes();
        i += 1;
    }
    sum
};

/// Charges `budget` for `n` points that carry `attributes` (spec §9): the point limit and their
/// positions, then each attribute's list, as every reader and the decoder allocate them.
pub fn charge_cloud(
    budget: &Budget,
    n: u64,
    attributes: impl IntoIterator<Item = Attribute>,
) -> Result<(), LimitExceeded> {
    budget.charge_points(n)?;
    attributes.into_iter().try_for_each(|a| budget.charge(a.name(), n, a.bytes()))
}

/// A point cloud as read from a file: f64 positions (so a UTM tile keeps its millimetres), an
/// optional per-point intensity, and, for LAS input, what is needed to write an equivalent LAS back.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// Point positions in metres, in the source file's coordinate system.
    pub positions: Vec<[f64; 3]>,
    /// Per-point intensity / reflectance in the source file's units (KITTI reflectance 0..1, LAS
    /// intensity 0..65535, Ouster reflectivity 0..255, PLY `intensity`). `None` when the source had none.
    pub intensity: Option<Vec<f32>>,
    /// Per-point classification (the ASPRS LAS classes: 2 ground, 6 building, ...; LAS point
    /// formats 0-5 hold 0..=31, 6-10 all of 0..=255; PLY `classification`). `None` when the
    /// source had none.
    pub classification: Option<Vec<u8>>,
    /// Per-point LAS returns: `[return number, number of returns]` of the pulse the point came
    /// from, each 0..=15 (LAS point formats 0-5 hold 0..=7). `None` when the source had none.
    pub returns: Option<Vec<[u8; 2]>>,
    /// Per-point LAS classification flags: bit 0 synthetic, bit 1 key point, bit 2 withheld, bit 3
    /// overlap (point formats 6-10; formats 0-5 mark overlap with class 12 instead). `None` when
    /// the source had none.
    pub flags: Option<Vec<u8>>,
    /// Per-point colour (red, green, blue) on LAS's 16-bit scale: LAS colours as they are, 8-bit
    /// colours (PLY `uchar red`, PCD `rgb`) times 257, so that 255 is 65535. `None` when the
    /// source had none.
    pub colour: Option<Vec<[u16; 3]>>,
    /// LAS header fields and VLRs of a LAS/LAZ source, kept so `pct-dec -o x.las` writes an equivalent file.
    pub las: Option<LasMetadata>,
    /// The rest of each LAS point record (GPS time, scan angle, point source id, ..., extra bytes)
    /// of a LAS/LAZ source. `None` when the source had none.
    pub las_fields: Option<LasFields>,
}

impl PointCloud {
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Axis-aligned bounding box `(min, max)`, or `None` for an empty cloud.
    pub fn bounds(&self) -> Option<([f64; 3], [f64; 3])> {
        let first = *self.positions.first()?;
        let mut lo = first;
        let mut hi = first;
        for p in &self.positions {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        Some((lo, hi))
    }

    /// Drops points with a NaN or infinite coordinate (and their attributes); returns how many were dropped.
    pub fn drop_non_finite(&mut self) -> usize {
        let keep: Vec<bool> = self.positions.iter().map(|p| p.iter().all(|c| c.is_finite())).collect();
        let dropped = keep.iter().filter(|k| !**k).count();
        if dropped == 0 {
            return 0;
        }
        retain_mask(&mut self.positions, &keep);
        retain_kept(&mut self.intensity, &keep);
        retain_kept(&mut self.classification, &keep);
        retain_kept(&mut self.returns, &keep);
        retain_kept(&mut self.flags, &keep);
        retain_kept(&mut self.colour, &keep);
        if let Some(f) = &mut self.las_fields {
            f.retain(&keep);
        }
        dropped
    }

    /// Puts the points in `order` (a permutation of `0..len()`), with their attributes.
    pub fn permute(&mut self, order: &[usize]) {
        permute(&mut self.positions, order);
        for v in self.intensity.iter_mut() {
            permute(v, order);
        }
        for v in self.classification.iter_mut().chain(self.flags.iter_mut()) {
            permute(v, order);
        }
        for v in self.returns.iter_mut() {
            permute(v, order);
        }
        for v in self.colour.iter_mut() {
            permute(v, order);
        }
        if let Some(f) = &mut self.las_fields {
            f.permute(order);
        }
    }

    /// Number of points with a non-finite coordinate.
    pub fn count_non_finite(&self) -> usize {
        self.positions.iter().filter(|p| !p.iter().all(|c| c.is_finite())).count()
    }
}

/// `values[order[0]], values[order[1]], ...` (where `values` has a value there).
pub(crate) fn permute<T: Copy>(values: &mut Vec<T>, order: &[usize]) {
    if !values.is_empty() {
        *values = order.iter().map(|&i| values[i]).collect();
    }
}

/// Keeps the values of an attribute whose point is kept.
pub(crate) fn retain_kept<T>(values: &mut Option<Vec<T>>, keep: &[bool]) {
    if let Some(v) = values {
        retain_mask(v, keep);
    }
}

/// Keeps `values[i]` where `keep[i]`.
pub(crate) fn retain_mask<T>(values: &mut Vec<T>, keep: &[bool]) {
    let mut i = 0;
    values.retain(|_| {
        i += 1;
        keep[i - 1]
    });
}

/// The LAS header fields and variable-length records a `.pct` keeps for LAS/LAZ input
/// (spec §5, section `LASM`). Point records themselves are rebuilt from positions, intensity,
/// classification, returns, classification flags, colour and [`LasFields`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LasMetadata {
    /// LAS version, e.g. (1, 2) or (1, 4).
    pub version: (u8, u8),
    /// Point data record format id, 0..=10.
    pub point_format: u8,
    /// Coordinate scale factors (x, y, z) of the source file.
    pub scale: [f64; 3],
    /// Coordinate offsets (x, y, z) of the source file.
    pub offset: [f64; 3],
    pub file_source_id: u16,
    /// Raw LAS global encoding bits (GPS time type, WKT flag, ...).
    pub global_encoding: u16,
    pub guid: [u8; 16],
    pub system_identifier: String,
    pub generating_software: String,
    /// File creation (day of year, year); `None` when the source left it unset.
    pub creation: Option<(u16, u16)>,
    /// Variable-length records, in file order (GeoTIFF keys, WKT, ...).
    pub vlrs: Vec<LasVlr>,
    /// Extended variable-length records (LAS 1.4), in file order.
    pub evlrs: Vec<LasVlr>,
}

impl LasMetadata {
    /// The finest of the x, y, z scale factors: a `.pct` grid step (`--precision`) of at most this
    /// keeps every point of the source exactly, as the source stored it (spec §8.11).
    pub fn finest_scale(&self) -> f64 {
        self.scale.iter().map(|s| s.abs()).fold(f64::INFINITY, f64::min)
    }
}

/// One LAS (E)VLR: the CRS lives in these (GeoKeyDirectory 34735, WKT 2112, ...).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LasVlr {
    pub user_id: String,
    pub record_id: u16,
    pub description: String,
    pub data: Vec<u8>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dropping_non_finite_points_drops_their_attributes() {
        let mut c = PointCloud {
            positions: vec![[0.0; 3], [f64::NAN, 0.0, 0.0], [1.0, 2.0, 3.0], [0.0, f64::INFINITY, 0.0]],
            intensity: Some(vec![1.0, 2.0, 3.0, 4.0]),
            classification: Some(vec![2, 6, 5, 9]),
            returns: Some(vec![[1, 1], [1, 2], [2, 2], [1, 3]]),
            flags: Some(vec![0, 4, 1, 8]),
            colour: Some(vec![[1, 2, 3], [4, 5, 6], [7, 8, 9], [10, 11, 12]]),
            las: None,
            las_fields: None,
        };
        assert_eq!(c.count_non_finite(), 2);
        assert_eq!(c.drop_non_finite(), 2);
        assert_eq!(c.positions, vec![[0.0; 3], [1.0, 2.0, 3.0]]);
        assert_eq!(c.intensity, Some(vec![1.0, 3.0]));
        assert_eq!(c.classification, Some(vec![2, 5]));
        assert_eq!(c.returns, Some(vec![[1, 1], [2, 2]]));
        assert_eq!(c.flags, Some(vec![0, 1]));
        assert_eq!(c.colour, Some(vec![[1, 2, 3], [7, 8, 9]]));
        assert_eq!(c.drop_non_finite(), 0);
    }
}
