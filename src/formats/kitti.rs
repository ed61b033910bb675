//! KITTI velodyne `.bin`: a headerless array of little-endian f32 records `x, y, z, reflectance`
//! (16 bytes per point). Used by KITTI and by the Ouster sample sweeps in `../shared/data`.

use super::FormatError;
use crate::cloud::{Attribute, PointCloud};
use crate::limits::Budget;
use std::io::Write;

const RECORD: usize = 16;

pub fn read(bytes: &[u8], budget: &Budget) -> Result<PointCloud, FormatError> {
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
    let mut positions = Vec::with_capacity(n);
    let mut intensity = Vec::with_capacity(n);
    for rec in bytes.chunks_exact(RECORD) {
        let f = |i: usize| f32::from_le_bytes([rec[i], rec[i + 1], rec[i + 2], rec[i + 3]]);
        positions.push([f(0) as f64, f(4) as f64, f(8) as f64]);
        intensity.push(f(12));
    }
    Ok(PointCloud {
        positions,
        intensity: Some(intensity),
        las: None,
        classification: None,
        returns: None,
        flags: None,
        colour: None,
    })
}

/// Writes f32 records; a cloud without intensity gets reflectance 0.
pub fn write<W: Write>(cloud: &PointCloud, out: W) -> Result<(), FormatError> {
    let mut out = std::io::BufWriter::new(out);
    for (i, p) in cloud.positions.iter().enumerate() {
        let r = cloud.intensity.as_ref().map_or(0.0, |v| v[i]);
        for c in [p[0] as f32, p[1] as f32, p[2] as f32, r] {
            out.write_all(&c.to_le_bytes())?;
        }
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
    fn round_trip() {
        let cloud = PointCloud {
            positions: vec![[1.5, -2.25, 3.0], [0.0, 0.0, -1.0]],
            intensity: Some(vec![0.5, 0.25]),
            las: None,
            classification: None,
            returns: None,
            flags: None,
            colour: None,
        };
        let mut buf = std::io::Cursor::new(Vec::new());
        write(&cloud, &mut buf).unwrap();
        let back = read(buf.get_ref(), &Budget::new(Limits::default())).unwrap();
        assert_eq!(back, cloud);
    }
}
