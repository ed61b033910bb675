//! Where each field of a LAS point record lies (LAS 1.4 R15, tables 7 - 17), and a record read into
//! the cloud's columns and written back from them, byte for byte.

use crate::las_fields::{Layout, Record, WAVE_LEN};

/// Bytes of each point format's own fields (extra bytes follow them).
pub(super) const RECORD_LEN: [usize; 11] = [20, 28, 26, 34, 57, 63, 30, 36, 38, 59, 67];

/// Where a point record's red, green, blue (three u16) start in a point format, `None` for the
/// formats without colour (1, 4, 6, 9 and 0): after the GPS time in 3 and 5, after format 6's 30
/// bytes in 7, 8 and 10.
pub(super) fn colour_offset(point_format: u8) -> Option<usize> {
    match point_format {
        2 => Some(20),
        3 | 5 => Some(28),
        7 | 8 | 10 => Some(30),
        _ => None,
    }
}

/// Where the GPS time (f64) starts: after the 20 bytes of format 0 in the legacy formats, after
/// the 22 first bytes of format 6 in the extended ones.
fn gps_offset(point_format: u8) -> Option<usize> {
    match point_format {
        1 | 3 | 4 | 5 => Some(20),
        6..=10 => Some(22),
        _ => None,
    }
}

/// Where the near infrared (u16) is: after the colour of formats 8 and 10.
fn nir_offset(point_format: u8) -> Option<usize> {
    matches!(point_format, 8 | 10).then_some(36)
}

/// Where the wave-packet descriptor starts: after the GPS time (4, 9), the colour (5) or the NIR (10).
fn wave_offset(point_format: u8) -> Option<usize> {
    match point_format {
        4 => Some(28),
        5 => Some(34),
        9 => Some(30),
        10 => Some(38),
        _ => None,
    }
}

fn u16_at(rec: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([rec[at], rec[at + 1]])
}

/// A point record's colour at `at` (see [`colour_offset`]; the record is at least the format's
/// length, so it is in bounds).
pub(super) fn record_colour(rec: &[u8], at: usize) -> [u16; 3] {
    std::array::from_fn(|k| u16_at(rec, at + 2 * k))
}

/// Where a point record's classification is: the low five bits of byte 15 in the legacy point
/// formats 0 - 5 (whose top three bits are flags), byte 16 in the extended formats 6 - 10.
pub(super) fn record_class(rec: &[u8], extended: bool) -> u8 {
    if extended {
        rec[16]
    } else {
        rec[15] & 0x1f
    }
}

/// A point record's classification flags as [`PointCloud::flags`](crate::PointCloud::flags) has
/// them (bit 0 synthetic, 1 key point, 2 withheld, 3 overlap): byte 15's top three bits in the
/// legacy point formats, its low four in the extended ones.
pub(super) fn record_flags(rec: &[u8], extended: bool) -> u8 {
    if extended {
        rec[15] & 15
    } else {
        rec[15] >> 5
    }
}

/// A point record's [return number, number of returns], from byte 14: bits 0-2 and 3-5 in the
/// legacy point formats, the low and high four bits in the extended ones.
pub(super) fn record_returns(rec: &[u8], extended: bool) -> [u8; 2] {
    if extended {
        [rec[14] & 15, rec[14] >> 4]
    } else {
        [rec[14] & 7, rec[14] >> 3 & 7]
    }
}

/// The fields of a point record of `point_format` that [`LasFields`](crate::LasFields) keeps; the
/// record holds at least the format's own bytes and `extra_len` more.
pub(super) fn record_fields(rec: &[u8], point_format: u8, extra_len: usize) -> Record<'_> {
    let extended = point_format >= 6;
    let base = RECORD_LEN[usize::from(point_format.min(10))];
    let (scan, scan_angle, user_data, point_source_id) = if extended {
        let scan = (rec[15] >> 6 & 1) | (rec[15] >> 7) << 1 | (rec[15] >> 4 & 3) << 2;
        (scan, u16_at(rec, 18) as i16, rec[17], u16_at(rec, 20))
    } else {
        ((rec[14] >> 6 & 1) | (rec[14] >> 7) << 1, i16::from(rec[16] as i8), rec[17], u16_at(rec, 18))
    };
    Record {
        gps_time: gps_offset(point_format).map_or(0, |at| u64::from_le_bytes(std::array::from_fn(|k| rec[at + k]))),
        scan_angle,
        user_data,
        point_source_id,
        scan,
        nir: nir_offset(point_format).map_or(0, |at| u16_at(rec, at)),
        wave: wave_offset(point_format).map_or([0; WAVE_LEN], |at| std::array::from_fn(|k| rec[at + k])),
        extra: &rec[base..base + extra_len],
    }
}

/// Everything a point record holds, as the writer has it.
pub(super) struct PointRecord<'a> {
    /// x, y, z as the stored integers.
    pub xyz: [i32; 3],
    pub intensity: u16,
    pub class: u8,
    pub returns: [u8; 2],
    pub flags: u8,
    pub colour: [u16; 3],
    pub fields: Record<'a>,
}

impl PointRecord<'_> {
    /// Writes the record of `point_format` into `rec` (its format's length plus the extra bytes).
    /// In formats 0 - 5 only the low three flag bits are written (the overlap flag has no place:
    /// class 12 says it), the low three bits of each return, and the low two scan bits.
    pub fn write(&self, point_format: u8, rec: &mut [u8]) {
        let l =
            Layout::of(point_format).unwrap_or(Layout { extended: false, gps_time: false, nir: false, wave: false });
        for (a, v) in self.xyz.iter().enumerate() {
            rec[4 * a..4 * a + 4].copy_from_slice(&v.to_le_bytes());
        }
        rec[12..14].copy_from_slice(&self.intensity.to_le_bytes());
        let [number, count] = self.returns;
        let f = &self.fields;
        let (scan_direction, edge) = (f.scan & 1, f.scan >> 1 & 1);
        if l.extended {
            rec[14] = (number & 15) | (count & 15) << 4;
            rec[15] = (self.flags & 15) | (f.scan >> 2 & 3) << 4 | scan_direction << 6 | edge << 7;
            rec[16] = self.class;
            rec[17] = f.user_data;
            rec[18..20].copy_from_slice(&f.scan_angle.to_le_bytes());
            rec[20..22].copy_from_slice(&f.point_source_id.to_le_bytes());
        } else {
            rec[14] = (number & 7) | (count & 7) << 3 | scan_direction << 6 | edge << 7;
            rec[15] = (self.class & 0x1f) | (self.flags & 7) << 5;
            rec[16] = f.scan_angle as i8 as u8;
            rec[17] = f.user_data;
            rec[18..20].copy_from_slice(&f.point_source_id.to_le_bytes());
        }
        if let Some(at) = gps_offset(point_format) {
            rec[at..at + 8].copy_from_slice(&f.gps_time.to_le_bytes());
        }
        if let Some(at) = colour_offset(point_format) {
            for (k, c) in self.colour.iter().enumerate() {
                rec[at + 2 * k..at + 2 * k + 2].copy_from_slice(&c.to_le_bytes());
            }
        }
        if let Some(at) = nir_offset(point_format) {
            rec[at..at + 2].copy_from_slice(&f.nir.to_le_bytes());
        }
        if let Some(at) = wave_offset(point_format) {
            rec[at..at + WAVE_LEN].copy_from_slice(&f.wave);
        }
        let base = RECORD_LEN[usize::from(point_format.min(10))];
        rec[base..base + f.extra.len()].copy_from_slice(f.extra);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;

    /// Every byte of every point format's record survives a read into the columns and a write
    /// back (formats 0 - 5 have a reserved place for nothing, so all 256 values of each byte do).
    #[test]
    fn every_record_byte_survives() {
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        for pf in 0..=10u8 {
            let extended = pf >= 6;
            let len = RECORD_LEN[usize::from(pf)] + 5;
            for _ in 0..2000 {
                let rec: Vec<u8> = (0..len)
                    .map(|_| {
                        seed ^= seed << 13;
                        seed ^= seed >> 7;
                        seed ^= seed << 17;
                        seed as u8
                    })
                    .collect();
                let xyz = std::array::from_fn(|a| i32::from_le_bytes(std::array::from_fn(|k| rec[4 * a + k])));
                let p = PointRecord {
                    xyz,
                    intensity: u16_at(&rec, 12),
                    class: record_class(&rec, extended),
                    returns: record_returns(&rec, extended),
                    flags: record_flags(&rec, extended),
                    colour: colour_offset(pf).map_or([0; 3], |at| record_colour(&rec, at)),
                    fields: record_fields(&rec, pf, 5),
                };
                let mut back = vec![0u8; len];
                p.write(pf, &mut back);
                assert_eq!(back, rec, "point format {pf}");
            }
        }
    }
}
