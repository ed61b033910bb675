//! pct-dec's rules for what an output format cannot hold of a decoded cloud, and for naming its
//! output: shared with the Python binding (python/src/lib.rs), in the same words.

use pct::codec::Decoded;
use pct::formats::{self, Format, IntensityScale};
use std::path::Path;

/// The format a `.pct` file was made from, for naming its output; PLY when the header does not
/// say or cannot be read (the decoding then reports why).
pub fn source_format(input: &Path) -> Format {
    let header = super::read_input_header(input);
    header.and_then(|h| Format::from_source_code(h.source_format)).unwrap_or(Format::Ply)
}

/// How much of the file a decoding of a region took, and how many points lie there.
pub fn region_note(decoded: &Decoded) -> String {
    format!(
        "{} points lie in the region ({} of the file's {} chunks decoded)",
        decoded.cloud.len(),
        decoded.chunks_decoded,
        decoded.header.chunk_count
    )
}

/// What `format` cannot hold of the decoded cloud, each as (`note` or `warning`, text); rescales
/// the intensities for the target's unit ([`IntensityScale`]).
pub fn losses(decoded: &mut Decoded, format: Format, force_float32: bool) -> Vec<(&'static str, String)> {
    let mut said = Vec::new();
    let c = &mut decoded.cloud;
    if let Some(intensity) = c.intensity.as_mut() {
        // A LAS/LAZ source: said by the header, or by the LAS metadata it kept (spec §5).
        let source = match Format::from_source_code(decoded.header.source_format) {
            None if c.las.is_some() => Some(Format::Las),
            known => known,
        };
        let scale = IntensityScale::choose(source, format, intensity);
        scale.apply(intensity);
        if let Some(what) = scale.describe() {
            said.push(("note", what.to_string()));
        }
    }
    if format.writes_float32() && !force_float32 {
        let error = formats::float32_error(&c.positions);
        let step = decoded.header.step;
        if error > step / 10.0 {
            said.push((
                "warning",
                format!(
                    "{} stores coordinates as float32, which moves these by up to {} (the file's precision is {}); \
                     write .ply, .las or .laz to keep them, or pass --force-float32 to write float32 without this \
                     warning",
                    format.name(),
                    metres(error),
                    metres(step)
                ),
            ));
        }
    }
    if (c.classification.is_some() || c.returns.is_some()) && matches!(format, Format::Kitti | Format::Pcd) {
        said.push((
            "note",
            format!(
                "{} has no classification or returns fields, so the points' classes and returns are not written \
                 (write .ply, .las or .laz to keep them)",
                format.name()
            ),
        ));
    }
    if c.flags.as_ref().is_some_and(|f| f.iter().any(|&f| f != 0)) && format != Format::Las && format != Format::Laz {
        said.push((
            "note",
            format!(
                "{} has no classification flags field, so the synthetic, key point, withheld and overlap flags are \
                 not written (write .las or .laz to keep them)",
                format.name()
            ),
        ));
    }
    if let Some(colour) = &c.colour {
        if format == Format::Kitti {
            said.push(("note", "KITTI .bin has no colour field, so the points' colours are not written".into()));
        } else if format == Format::Pcd && formats::EightBit::of(colour) == formats::EightBit::HighByte {
            said.push((
                "note",
                "PCD's rgb holds 8 bits a channel, so the 16-bit colours are written as their high bytes (write \
                 .ply, .las or .laz to keep them)"
                    .into(),
            ));
        }
    }
    said
}

/// A length for messages: in cm from 1 cm, else in mm.
pub fn metres(m: f64) -> String {
    if m >= 0.01 {
        format!("{:.1} cm", m * 100.0)
    } else {
        format!("{:.2} mm", m * 1000.0)
    }
}
