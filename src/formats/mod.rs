//! Point-cloud file formats: KITTI `.bin`, PLY, PCD, LAS/LAZ. Readers take the whole file as bytes
//! (memory-mapped or read from stdin) so that they are easy to fuzz and never seek past the end.

pub mod kitti;
pub mod las;
pub mod pcd;
pub mod ply;

use crate::cloud::PointCloud;
use crate::limits::{Budget, LimitExceeded};
use std::io::{Seek, Write};

/// A point-cloud file format that `pct-enc` reads and `pct-dec` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Format {
    /// KITTI velodyne: little-endian f32 x, y, z, reflectance per point, no header.
    Kitti,
    Ply,
    Pcd,
    Las,
    /// LAS compressed with LASzip.
    Laz,
}

impl Format {
    /// Format from a file extension (case-insensitive): bin, ply, pcd, las, laz.
    pub fn from_extension(path: &std::path::Path) -> Option<Format> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "bin" => Some(Format::Kitti),
            "ply" => Some(Format::Ply),
            "pcd" => Some(Format::Pcd),
            "las" => Some(Format::Las),
            "laz" => Some(Format::Laz),
            _ => None,
        }
    }

    /// Format from the first bytes of a file; `None` for headerless data (KITTI) or unknown magic.
    pub fn sniff(bytes: &[u8]) -> Option<Format> {
        if bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n") {
            return Some(Format::Ply);
        }
        if bytes.starts_with(b"LASF") {
            // LAZ files carry the LASzip VLR and set the high bits of the point format id (byte 104).
            let compressed = bytes.get(104).is_some_and(|id| id & 0xC0 != 0);
            return Some(if compressed { Format::Laz } else { Format::Las });
        }
        let head = &bytes[..bytes.len().min(256)];
        let text = String::from_utf8_lossy(head);
        if text.starts_with("# .PCD") || text.starts_with("VERSION") || text.lines().any(|l| l.starts_with("FIELDS ")) {
            return Some(Format::Pcd);
        }
        None
    }

    /// Parses a `--format` value.
    pub fn parse(name: &str) -> Option<Format> {
        match name.to_ascii_lowercase().as_str() {
            "kitti" | "bin" => Some(Format::Kitti),
            "ply" => Some(Format::Ply),
            "pcd" => Some(Format::Pcd),
            "las" => Some(Format::Las),
            "laz" => Some(Format::Laz),
            _ => None,
        }
    }

    /// The format of an input: its magic bytes, else its extension.
    pub fn detect(path: &std::path::Path, bytes: &[u8]) -> Option<Format> {
        Format::sniff(bytes).or_else(|| Format::from_extension(path))
    }

    /// The file extension of the format (`bin` for KITTI).
    pub fn extension(self) -> &'static str {
        match self {
            Format::Kitti => "bin",
            Format::Ply => "ply",
            Format::Pcd => "pcd",
            Format::Las => "las",
            Format::Laz => "laz",
        }
    }

    /// The `.pct` header's `source_format` code (spec §3).
    pub fn source_code(self) -> u8 {
        match self {
            Format::Kitti => 1,
            Format::Ply => 2,
            Format::Pcd => 3,
            Format::Las => 4,
            Format::Laz => 5,
        }
    }

    /// The format of a `.pct` header's `source_format` code (spec §3); `None` for 0 (unknown) and
    /// codes this build does not know.
    pub fn from_source_code(code: u8) -> Option<Format> {
        [Format::Kitti, Format::Ply, Format::Pcd, Format::Las, Format::Laz]
            .into_iter()
            .find(|f| f.source_code() == code)
    }

    /// Whether the format stores coordinates as float32 (KITTI `.bin`, and PCD as this crate
    /// writes it), which loses centimetres on georeferenced coordinates: see [`float32_error`].
    pub fn writes_float32(self) -> bool {
        matches!(self, Format::Kitti | Format::Pcd)
    }

    pub fn name(self) -> &'static str {
        match self {
            Format::Kitti => "KITTI .bin",
            Format::Ply => "PLY",
            Format::Pcd => "PCD",
            Format::Las => "LAS",
            Format::Laz => "LAZ",
        }
    }
}

/// Why a point-cloud file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// The file breaks its format: `at` says where (byte offset, line number or header field).
    #[error("malformed {format} file at {at}: {what}")]
    Malformed { format: &'static str, at: String, what: String },
    /// A valid file using a feature this reader does not implement.
    #[error("unsupported {format} feature: {what}")]
    Unsupported { format: &'static str, what: String },
    #[error(transparent)]
    Limit(#[from] LimitExceeded),
    #[error("LAS/LAZ error: {0}")]
    Las(String),
}

impl FormatError {
    pub(crate) fn malformed(format: &'static str, at: impl Into<String>, what: impl Into<String>) -> Self {
        FormatError::Malformed { format, at: at.into(), what: what.into() }
    }
}

/// How to write a PLY file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlyEncoding {
    #[default]
    BinaryLittleEndian,
    BinaryBigEndian,
    Ascii,
}

/// Options for [`write`].
#[derive(Debug, Clone, Copy, Default)]
pub struct WriteOptions {
    pub ply: PlyEncoding,
}

/// Reads a whole file's bytes as `format`. Non-finite coordinates are kept: the caller decides
/// whether to drop or reject them (see [`PointCloud::drop_non_finite`]).
pub fn read(bytes: &[u8], format: Format, budget: &Budget) -> Result<PointCloud, FormatError> {
    match format {
        Format::Kitti => kitti::read(bytes, budget),
        Format::Ply => ply::read(bytes, budget),
        Format::Pcd => pcd::read(bytes, budget),
        Format::Las | Format::Laz => las::read(bytes, budget),
    }
}

/// Writes `cloud` as `format` to `out`. Intensities are written in the cloud's units (LAS clamps
/// them to 0..=65535); to carry them between the units of KITTI and LAS, apply [`IntensityScale`]
/// first, as `pct-dec` does.
pub fn write<W: Write + Seek + Send + Sync + 'static>(
    cloud: &PointCloud,
    format: Format,
    opts: WriteOptions,
    out: W,
) -> Result<(), FormatError> {
    match format {
        Format::Kitti => kitti::write(cloud, out),
        Format::Ply => ply::write(cloud, opts.ply, out),
        Format::Pcd => pcd::write(cloud, out),
        Format::Las => las::write(cloud, false, out),
        Format::Laz => las::write(cloud, true, out),
    }
}

/// How intensities are carried between formats whose intensity has a unit of its own: LAS
/// intensity is a u16, 0..=65535; KITTI reflectance is a float in [0, 1]. The rule (also in
/// `doc/cli.md`):
///
/// - into LAS/LAZ, from a source that is not LAS/LAZ, when every intensity lies in [0, 1]
///   (KITTI-style reflectance): `round(r × 65535)`, so 0.00..0.99 stay 100 distinct values instead
///   of becoming 0 and 1;
/// - into KITTI `.bin`, from a LAS/LAZ source: `i / 65535`, a reflectance in [0, 1] (exact enough
///   that `round(r × 65535)` gives `i` back);
/// - everything else as it is (Ouster's 0..255, PLY and PCD intensities, LAS to LAS).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IntensityScale {
    AsIs,
    /// Reflectance in [0, 1] to LAS intensity: `round(r × 65535)`.
    ReflectanceToLas,
    /// LAS intensity to reflectance in [0, 1]: `i / 65535`.
    LasToReflectance,
}

/// The top of LAS's intensity range.
const LAS_INTENSITY_MAX: f32 = 65535.0;

impl IntensityScale {
    /// The rule above, for a cloud made from `source` (`None`: unknown) written as `target`.
    pub fn choose(source: Option<Format>, target: Format, intensity: &[f32]) -> IntensityScale {
        let las = |f: Option<Format>| matches!(f, Some(Format::Las | Format::Laz));
        if las(Some(target)) && !las(source) && intensity.iter().all(|v| (0.0..=1.0).contains(v)) {
            IntensityScale::ReflectanceToLas
        } else if target == Format::Kitti && las(source) {
            IntensityScale::LasToReflectance
        } else {
            IntensityScale::AsIs
        }
    }

    /// Rescales `intensity` in place.
    pub fn apply(self, intensity: &mut [f32]) {
        match self {
            IntensityScale::AsIs => {}
            IntensityScale::ReflectanceToLas => {
                intensity.iter_mut().for_each(|v| *v = (*v * LAS_INTENSITY_MAX).round())
            }
            IntensityScale::LasToReflectance => intensity.iter_mut().for_each(|v| *v /= LAS_INTENSITY_MAX),
        }
    }

    /// What the rule did, for a note; `None` for [`IntensityScale::AsIs`].
    pub fn describe(self) -> Option<&'static str> {
        match self {
            IntensityScale::AsIs => None,
            IntensityScale::ReflectanceToLas => {
                Some("reflectances in [0, 1] are written as LAS intensities round(r x 65535), 0..65535")
            }
            IntensityScale::LasToReflectance => {
                Some("LAS intensities 0..65535 are written as KITTI reflectances i / 65535, in [0, 1]")
            }
        }
    }
}

/// The largest distance, per axis, by which storing `positions` as float32 moves a coordinate
/// (0 for an empty cloud): half the float32 spacing at that magnitude, 1.6 cm at a UTM easting
/// of 500 000 m, 12.5 cm at a northing of 4 000 000 m, micrometres on a sensor-centred sweep.
pub fn float32_error(positions: &[[f64; 3]]) -> f64 {
    positions.iter().flatten().map(|&c| (c - f64::from(c as f32)).abs()).filter(|e| e.is_finite()).fold(0.0, f64::max)
}

/// The cloud's intensity, checked to have one value per point.
pub(crate) fn intensity_for_write(cloud: &PointCloud) -> Result<Option<&[f32]>, FormatError> {
    one_per_point(cloud, cloud.intensity.as_deref(), "intensities")
}

/// The cloud's classification, checked to have one value per point.
pub(crate) fn classification_for_write(cloud: &PointCloud) -> Result<Option<&[u8]>, FormatError> {
    one_per_point(cloud, cloud.classification.as_deref(), "classes")
}

/// The cloud's returns, checked to have one per point.
pub(crate) fn returns_for_write(cloud: &PointCloud) -> Result<Option<&[[u8; 2]]>, FormatError> {
    one_per_point(cloud, cloud.returns.as_deref(), "returns")
}

/// The cloud's classification flags, checked to have one per point.
pub(crate) fn flags_for_write(cloud: &PointCloud) -> Result<Option<&[u8]>, FormatError> {
    one_per_point(cloud, cloud.flags.as_deref(), "classification flags")
}

/// How 16-bit colours ([`PointCloud::colour`]) become 8-bit ones, for formats with 8 bits a
/// channel (PCD's `rgb`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EightBit {
    /// Every value is a multiple of 257 (an 8-bit source): divided by 257, exactly.
    Exact,
    /// No value exceeds 255: 8-bit values stored in LAS's 16-bit fields (many LAS files do), as
    /// they are.
    AsIs,
    /// The high byte: 16-bit colours lose their low bits.
    HighByte,
}

impl EightBit {
    pub fn of(colours: &[[u16; 3]]) -> EightBit {
        let values = || colours.iter().flatten();
        if values().all(|&v| v % 257 == 0) {
            EightBit::Exact
        } else if values().all(|&v| v <= 255) {
            EightBit::AsIs
        } else {
            EightBit::HighByte
        }
    }

    pub fn apply(self, v: u16) -> u8 {
        match self {
            EightBit::Exact => (v / 257) as u8,
            EightBit::AsIs => v as u8,
            EightBit::HighByte => (v >> 8) as u8,
        }
    }
}

pub(crate) fn colour_for_write(cloud: &PointCloud) -> Result<Option<&[[u16; 3]]>, FormatError> {
    one_per_point(cloud, cloud.colour.as_deref(), "colours")
}

fn one_per_point<'a, T>(
    cloud: &PointCloud,
    values: Option<&'a [T]>,
    what: &str,
) -> Result<Option<&'a [T]>, FormatError> {
    match values {
        Some(v) if v.len() != cloud.len() => Err(FormatError::Io(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("cloud has {} points but {} {what}", cloud.len(), v.len()),
        ))),
        other => Ok(other),
    }
}

/// Splits `bytes[start..]` into lines: `(1-based line number, line without "\r\n", offset of the
/// next line)`.
pub(crate) fn lines(bytes: &[u8], start: usize, first_line: usize) -> impl Iterator<Item = (usize, &[u8], usize)> {
    let mut pos = start;
    let mut line_no = first_line;
    std::iter::from_fn(move || {
        let rest = bytes.get(pos..).filter(|r| !r.is_empty())?;
        let (line, next) = match rest.iter().position(|&b| b == b'\n') {
            Some(i) => (&rest[..i], pos + i + 1),
            None => (rest, bytes.len()),
        };
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        let item = (line_no, line, next);
        pos = next;
        line_no += 1;
        Some(item)
    })
}

/// For the readers' hostile-input tests: overwrites 1 to `most` bytes of `f`, at places and with
/// values drawn from the xorshift state `seed`.
#[cfg(test)]
pub(crate) fn mutate(f: &mut [u8], seed: &mut u64, most: u64) {
    for _ in 0..1 + *seed % most {
        *seed ^= *seed << 13;
        *seed ^= *seed >> 7;
        *seed ^= *seed << 17;
        let i = (*seed >> 8) as usize % f.len();
        f[i] = (*seed >> 40) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn source_codes_are_those_of_spec_3_and_invert() {
        let all = [Format::Kitti, Format::Ply, Format::Pcd, Format::Las, Format::Laz];
        assert_eq!(all.map(Format::source_code), [1, 2, 3, 4, 5]);
        for f in all {
            assert_eq!(Format::from_source_code(f.source_code()), Some(f));
        }
        assert_eq!(Format::from_source_code(0), None, "0: not recorded");
        assert_eq!(Format::from_source_code(6), None);
    }

    #[test]
    fn intensity_scale_follows_the_documented_rule() {
        use IntensityScale::*;
        let kitti = [0.0, 0.25, 0.99, 1.0];
        assert_eq!(IntensityScale::choose(Some(Format::Kitti), Format::Las, &kitti), ReflectanceToLas);
        assert_eq!(IntensityScale::choose(None, Format::Laz, &kitti), ReflectanceToLas);
        assert_eq!(IntensityScale::choose(Some(Format::Kitti), Format::Las, &[0.0, 255.0]), AsIs, "Ouster 0..255");
        assert_eq!(IntensityScale::choose(Some(Format::Las), Format::Laz, &kitti), AsIs, "LAS to LAS");
        assert_eq!(IntensityScale::choose(Some(Format::Laz), Format::Kitti, &[300.0]), LasToReflectance);
        assert_eq!(IntensityScale::choose(Some(Format::Las), Format::Ply, &[300.0]), AsIs);
        let mut v = kitti;
        ReflectanceToLas.apply(&mut v);
        assert_eq!(v, [0.0, 16384.0, 64880.0, 65535.0]);
    }

    #[test]
    fn every_las_intensity_comes_back_from_its_reflectance() {
        let mut v: Vec<f32> = (0..=u16::MAX).map(f32::from).collect();
        IntensityScale::LasToReflectance.apply(&mut v);
        assert!(v.iter().all(|r| (0.0..=1.0).contains(r)));
        IntensityScale::ReflectanceToLas.apply(&mut v);
        assert!(v.iter().zip(0..=u16::MAX).all(|(&r, i)| r == f32::from(i)));
    }

    #[test]
    fn float32_error_is_half_the_spacing_at_the_magnitude() {
        assert_eq!(float32_error(&[]), 0.0);
        assert!(float32_error(&[[1.5, -2.25, 3.0]]) == 0.0);
        let utm = float32_error(&[[500_000.01, 4_000_000.02, 100.5]]);
        assert!(utm > 0.02 && utm <= 0.125, "{utm}");
    }
}
