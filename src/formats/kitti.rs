//! KITTI velodyne `.bin`: a headerless array of little-endian f32 records `x, y, z, reflectance`
//! (16 bytes per point). Used by KITTI and by the Ouster sample sweeps in `../shared/data`.

use super::FormatError;
use crate::cloud::{Attribute, PointCloud};
use crate::limits::Budget;
use std::io::Write;

const RECORD: usize = 16;

/// Coordinates beyond this are no sweep of anything on Earth (ECEF coordinates stay below
/// 6.4e6 m, UTM northings below 1e7 m): such a file is not a KITTI `.bin`.
const MAX_PLAUSIBLE_COORDINATE: f64 = 1e8;

/// Bytes looked at to tell text from float records.
const TEXT_PROBE: usize = 4096;

/// Reads KITTI records. A file that is text (a point list renamed `.bin`) or whose finite
/// coordinates go beyond [`MAX_PLAUSIBLE_COORDINATE`] is rejected as not a KITTI sweep: a
/// headerless format has no other way to tell a wrong file from a cloud.
pub fn read(bytes: &[u8], budget: &Budget) -> Result<PointCloud, FormatError> {
    let probe = &bytes[..bytes.len().min(TEXT_PROBE)];
    if !probe.is_empty() && probe.iter().all(|&b| b.is_ascii_graphic() || b.is_ascii_whitespace()) {
        let start: String = String::from_utf8_lossy(&probe[..probe.len().min(40)]).escape_debug().collect();
        return Err(FormatError::malformed(
            "KITTI .bin",
            "byte 0",
            format!("does not look like a KITTI sweep: it is text (it starts with \"{start}\")"),
        ));
    }
    if bytes.len() % RECORD != 0 {
        return Err(FormatError::malformed(
            "KITTI .bin",
            format!("byte {}", bytes.len() - bytes.len() % RECORD),
            format!(
                "file size {} is not a multiple of 16 (x, y, z, reflectance as f32); {} trailing bytes",
                bytes.len(),
                bytes.len() % RECORD
            ),
        ));
    }
    let n = bytes.len() / RECORD;
    crate::cloud::charge_cloud(budget, n as u64, [Attribute::Intensity])?;
    // Each column in one pass over the records, collected without a per-point push.
    let f = |r: &[u8], k: usize| f32::from_le_bytes([r[4 * k], r[4 * k + 1], r[4 * k + 2], r[4 * k + 3]]);
    let positions: Vec<[f64; 3]> =
        bytes.chunks_exact(RECORD).map(|r| [f(r, 0) as f64, f(r, 1) as f64, f(r, 2) as f64]).collect();
    let intensity: Vec<f32> = bytes.chunks_exact(RECORD).map(|r| f(r, 3)).collect();
    let far = positions.iter().flatten().map(|c| c.abs()).filter(|c| c.is_finite()).fold(0.0, f64::max);
    if far > MAX_PLAUSIBLE_COORDINATE {
        let at = positions.iter().position(|p| p.iter().any(|c| c.is_finite() && c.abs() == far)).unwrap_or(0);
        return Err(FormatError::malformed(
            "KITTI .bin",
            format!("byte {}", at * RECORD),
            format!("does not look like a KITTI sweep (coordinates up to {far:.1e} m)"),
        ));
    }
    Ok(PointCloud { positions, intensity: Some(intensity), ..PointCloud::default() })
}

/// Writes f32 records; a cloud without intensity gets reflectance 0. Coordinates are rounded to
/// float32 (see [`super::float32_error`]: centimetres at UTM coordinates, which `pct-dec` warns
/// of), and intensities are written as they are (KITTI reflectance is in [0, 1]: for a LAS
/// source apply [`super::IntensityScale`] first).
pub fn write<W: Write>(cloud: &PointCloud, out: W) -> Result<(), FormatError> {
    let mut out = out;
    // Records converted a block at a time, written with one call a block.
    const BLOCK: usize = 1 << 14;
    let mut buf: Vec<u8> = Vec::with_capacity(BLOCK.min(cloud.len()) * RECORD);
    for (k, block) in cloud.positions.chunks(BLOCK).enumerate() {
        buf.clear();
        let intensity = cloud.intensity.as_ref().map(|v| &v[k * BLOCK..k * BLOCK + block.len()]);
        for (i, p) in block.iter().enumerate() {
            let r = intensity.map_or(0.0, |v| v[i]);
            for c in [p[0] as f32, p[1] as f32, p[2] as f32, r] {
                buf.extend_from_slice(&c.to_le_bytes());
            }
        }
        out.write_all(&buf)?;
    }
    out.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::limits::Limits;

    #[test]
    fn size_not_multiple_of_16_names_the_size() {
        let e = read(&[0u8; 33], &Budget::new(Limits::default())).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("33") && msg.contains("multiple of 16"), "{msg}");
    }

    #[test]
    fn text_and_absurd_coordinates_are_not_a_sweep() {
        // A point list renamed .bin, of a size that is a multiple of 16.
        let text = b"1.0 2.0 3.0 0.5\n".repeat(4);
        let msg = read(&text, &Budget::new(Limits::default())).unwrap_err().to_string();
        assert!(msg.contains("it is text") && msg.contains("1.0 2.0 3.0"), "{msg}");
        let mut far = Vec::new();
        for c in [1.0f32, 2.0, 3.6e36, 0.5] {
            far.extend_from_slice(&c.to_le_bytes());
        }
        let msg = read(&far, &Budget::new(Limits::default())).unwrap_err().to_string();
        assert!(msg.contains("does not look like a KITTI sweep (coordinates up to 3.6e36 m)"), "{msg}");
    }

    #[test]
    fn round_trip() {
        let cloud = PointCloud {
            positions: vec![[1.5, -2.25, 3.0], [0.0, 0.0, -1.0]],
            intensity: Some(vec![0.5, 0.25]),
            ..PointCloud::default()
        };
        let mut buf = std::io::Cursor::new(Vec::new());
        write(&cloud, &mut buf).unwrap();
        let back = read(buf.get_ref(), &Budget::new(Limits::default())).unwrap();
        assert_eq!(back, cloud);
    }
}
