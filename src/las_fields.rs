//! The LAS point fields that [`PointCloud`](crate::PointCloud) has no column of its own for: GPS
//! time, scan angle, user data, point source id, the scan direction, edge of flight line and
//! scanner channel bits, near infrared, wave packets and extra bytes. Together with the cloud's
//! positions, intensity, classification, returns, classification flags and colour they make every
//! byte of a LAS point record, so a LAS file read and written back keeps its records exactly.

/// Bytes of a LAS wave-packet descriptor (point formats 4, 5, 9, 10): descriptor index (u8), byte
/// offset to the waveform data (u64), packet size (u32), return point location (f32), x(t), y(t),
/// z(t) (f32 each), as stored.
pub const WAVE_LEN: usize = 29;

/// Which of the fields a LAS point format has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// Point formats 6 - 10: 16-bit scan angle, scanner channel, four bits per return.
    pub extended: bool,
    pub gps_time: bool,
    pub nir: bool,
    pub wave: bool,
}

impl Layout {
    /// The fields of point format `point_format`, `None` above 10.
    pub fn of(point_format: u8) -> Option<Layout> {
        let (gps_time, nir, wave) = match point_format {
            0 | 2 => (false, false, false),
            1 | 3 => (true, false, false),
            4 | 5 | 9 => (true, false, true),
            6 | 7 => (true, false, false),
            8 => (true, true, false),
            10 => (true, true, true),
            _ => return None,
        };
        Some(Layout { extended: point_format >= 6, gps_time, nir, wave })
    }
}

/// One value per point of each field its point format has (the others are empty), in the cloud's
/// point order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LasFields {
    /// Point data record format 0..=10 the fields come from.
    pub point_format: u8,
    /// Bytes per point after the point format's own fields (described by an Extra Bytes VLR, or not).
    pub extra_len: usize,
    /// GPS time, as the bits of its f64 (so that every value, NaN payloads included, survives).
    pub gps_time: Vec<u64>,
    /// Scan angle: the rank (i8, degrees) in formats 0 - 5, the scaled angle (i16, 0.006°) in 6 - 10.
    pub scan_angle: Vec<i16>,
    pub user_data: Vec<u8>,
    pub point_source_id: Vec<u16>,
    /// Bit 0 scan direction, bit 1 edge of flight line, bits 2 - 3 scanner channel (formats 6 - 10).
    pub scan: Vec<u8>,
    /// Near infrared (formats 8 and 10).
    pub nir: Vec<u16>,
    /// Wave-packet descriptors (formats 4, 5, 9 and 10).
    pub wave: Vec<[u8; WAVE_LEN]>,
    /// `extra_len` bytes per point, point after point.
    pub extra: Vec<u8>,
}

/// One point's fields (see [`LasFields`]; absent fields are zero).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Record<'a> {
    pub gps_time: u64,
    pub scan_angle: i16,
    pub user_data: u8,
    pub point_source_id: u16,
    pub scan: u8,
    pub nir: u16,
    pub wave: [u8; WAVE_LEN],
    pub extra: &'a [u8],
}

impl LasFields {
    /// No points yet, of point format `point_format` (0..=10) with `extra_len` extra bytes each.
    pub fn new(point_format: u8, extra_len: usize) -> LasFields {
        LasFields { point_format, extra_len, ..LasFields::default() }
    }

    /// The fields this point format has (format 0's for a format above 10, which
    /// [`LasFields::check`] refuses).
    pub fn layout(&self) -> Layout {
        Layout::of(self.point_format).unwrap_or(Layout { extended: false, gps_time: false, nir: false, wave: false })
    }

    pub fn len(&self) -> usize {
        self.scan.len()
    }

    pub fn is_empty(&self) -> bool {
        self.scan.is_empty()
    }

    /// Checks that every field the point format has holds `n` values and the others none.
    pub fn check(&self, n: usize) -> Result<(), String> {
        let l = Layout::of(self.point_format).ok_or_else(|| format!("point format {} > 10", self.point_format))?;
        let want = |has: bool| if has { n } else { 0 };
        let fields = [
            ("GPS times", self.gps_time.len(), want(l.gps_time)),
            ("scan angles", self.scan_angle.len(), n),
            ("user data", self.user_data.len(), n),
            ("point source ids", self.point_source_id.len(), n),
            ("scan flags", self.scan.len(), n),
            ("NIR values", self.nir.len(), want(l.nir)),
            ("wave packets", self.wave.len(), want(l.wave)),
        ];
        if let Some((what, got, want)) = fields.into_iter().find(|f| f.1 != f.2) {
            return Err(format!(
                "{want} values wanted but {got} {what} for {n} points of point format {}",
                self.point_format
            ));
        }
        if Some(self.extra.len()) != n.checked_mul(self.extra_len) {
            return Err(format!("{n} points of {} extra bytes but {} extra bytes", self.extra_len, self.extra.len()));
        }
        // A scanner channel needs formats 6 - 10, and only bits 0 - 3 mean anything.
        let max_scan = if l.extended { 15 } else { 3 };
        if let Some(k) = self.scan.iter().position(|&s| s > max_scan) {
            return Err(format!(
                "point {k}: scan flags {} do not fit point format {}",
                self.scan[k], self.point_format
            ));
        }
        if !l.extended {
            if let Some(k) = self.scan_angle.iter().position(|&a| i8::try_from(a).is_err()) {
                return Err(format!(
                    "point {k}: scan angle rank {} does not fit point format {} (-128 to 127)",
                    self.scan_angle[k], self.point_format
                ));
            }
        }
        Ok(())
    }

    /// Point `i`'s fields; `i` must be below [`LasFields::len`].
    pub fn record(&self, i: usize) -> Record<'_> {
        Record {
            gps_time: self.gps_time.get(i).copied().unwrap_or(0),
            scan_angle: self.scan_angle[i],
            user_data: self.user_data[i],
            point_source_id: self.point_source_id[i],
            scan: self.scan[i],
            nir: self.nir.get(i).copied().unwrap_or(0),
            wave: self.wave.get(i).copied().unwrap_or([0; WAVE_LEN]),
            extra: self.extra.get(i * self.extra_len..(i + 1) * self.extra_len).unwrap_or(&[]),
        }
    }

    /// Appends a point (the fields its format lacks are ignored; `r.extra` must hold `extra_len` bytes).
    pub fn push(&mut self, r: &Record) {
        let l = self.layout();
        if l.gps_time {
            self.gps_time.push(r.gps_time);
        }
        self.scan_angle.push(r.scan_angle);
        self.user_data.push(r.user_data);
        self.point_source_id.push(r.point_source_id);
        self.scan.push(r.scan);
        if l.nir {
            self.nir.push(r.nir);
        }
        if l.wave {
            self.wave.push(r.wave);
        }
        debug_assert_eq!(r.extra.len(), self.extra_len);
        self.extra.extend_from_slice(r.extra);
    }

    /// Room for `n` more points.
    pub fn reserve(&mut self, n: usize) {
        let l = self.layout();
        if l.gps_time {
            self.gps_time.reserve(n);
        }
        self.scan_angle.reserve(n);
        self.user_data.reserve(n);
        self.point_source_id.reserve(n);
        self.scan.reserve(n);
        if l.nir {
            self.nir.reserve(n);
        }
        if l.wave {
            self.wave.reserve(n);
        }
        self.extra.reserve(n.saturating_mul(self.extra_len));
    }

    /// Bytes per point these columns take in memory (for [`Budget`](crate::Budget) charges).
    pub fn bytes_per_point(point_format: u8, extra_len: usize) -> u64 {
        let l =
            Layout::of(point_format).unwrap_or(Layout { extended: false, gps_time: false, nir: false, wave: false });
        (if l.gps_time { 8 } else { 0 })
            + 2
            + 1
            + 2
            + 1
            + if l.nir { 2 } else { 0 }
            + if l.wave { WAVE_LEN as u64 } else { 0 }
            + extra_len as u64
    }

    /// Appends `other`'s points (of the same format and extra length).
    pub fn append(&mut self, other: LasFields) {
        debug_assert_eq!((self.point_format, self.extra_len), (other.point_format, other.extra_len));
        self.gps_time.extend(other.gps_time);
        self.scan_angle.extend(other.scan_angle);
        self.user_data.extend(other.user_data);
        self.point_source_id.extend(other.point_source_id);
        self.scan.extend(other.scan);
        self.nir.extend(other.nir);
        self.wave.extend(other.wave);
        self.extra.extend(other.extra);
    }

    /// Puts the points in `order` (a permutation of `0..len()`).
    pub fn permute(&mut self, order: &[usize]) {
        use crate::cloud::permute;
        permute(&mut self.gps_time, order);
        permute(&mut self.scan_angle, order);
        permute(&mut self.user_data, order);
        permute(&mut self.point_source_id, order);
        permute(&mut self.scan, order);
        permute(&mut self.nir, order);
        permute(&mut self.wave, order);
        let w = self.extra_len;
        if w > 0 {
            self.extra = order.iter().flat_map(|&i| self.extra[i * w..(i + 1) * w].iter().copied()).collect();
        }
    }

    /// Keeps point `i` where `keep[i]` (`keep` has one entry per point).
    pub fn retain(&mut self, keep: &[bool]) {
        use crate::cloud::retain_mask;
        let l = self.layout();
        if l.gps_time {
            retain_mask(&mut self.gps_time, keep);
        }
        retain_mask(&mut self.scan_angle, keep);
        retain_mask(&mut self.user_data, keep);
        retain_mask(&mut self.point_source_id, keep);
        retain_mask(&mut self.scan, keep);
        if l.nir {
            retain_mask(&mut self.nir, keep);
        }
        if l.wave {
            retain_mask(&mut self.wave, keep);
        }
        if self.extra_len > 0 {
            let mut k = 0;
            self.extra.retain(|_| {
                k += 1;
                keep[(k - 1) / self.extra_len]
            });
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;

    fn fields(point_format: u8, n: usize) -> LasFields {
        let mut f = LasFields::new(point_format, 3);
        for i in 0..n {
            let extra = [i as u8, 7, 255 - i as u8];
            f.push(&Record {
                gps_time: (1.5e8 + i as f64).to_bits(),
                scan_angle: -(i as i16),
                user_data: i as u8,
                point_source_id: 1000 + i as u16,
                scan: (i % 4) as u8,
                nir: 300 * i as u16,
                wave: [i as u8; WAVE_LEN],
                extra: &extra,
            });
        }
        f
    }

    #[test]
    fn every_format_keeps_its_fields_and_only_them() {
        for pf in 0..=10u8 {
            let f = fields(pf, 5);
            f.check(5).unwrap();
            let l = Layout::of(pf).unwrap();
            assert_eq!(f.gps_time.len(), if l.gps_time { 5 } else { 0 }, "PF {pf}");
            assert_eq!(f.nir.len(), if l.nir { 5 } else { 0 }, "PF {pf}");
            assert_eq!(f.wave.len(), if l.wave { 5 } else { 0 }, "PF {pf}");
            assert_eq!(f.record(3).extra, &[3, 7, 252]);
            assert_eq!(f.record(2).point_source_id, 1002);
            assert!(f.check(4).unwrap_err().contains("but 5 "), "PF {pf}");
            assert!(f.check(4).unwrap_err().contains("for 4 points of point format"), "PF {pf}");
        }
        assert!(Layout::of(11).is_none());
        assert!(LasFields::new(11, 0).check(0).is_err());
    }

    #[test]
    fn retain_and_append_keep_points_together() {
        let mut f = fields(10, 6);
        let whole = f.clone();
        f.retain(&[true, false, false, true, true, false]);
        f.check(3).unwrap();
        for (k, i) in [0, 3, 4].into_iter().enumerate() {
            assert_eq!(f.record(k), whole.record(i));
        }
        let mut g = fields(10, 0);
        g.append(f.clone());
        assert_eq!(g, f);
    }

    #[test]
    fn values_a_format_cannot_hold_are_named() {
        let mut f = fields(1, 3);
        f.scan_angle[1] = 200;
        assert!(f.check(3).unwrap_err().contains("point 1: scan angle rank 200"));
        let mut f = fields(1, 3);
        f.scan[2] = 4;
        assert!(f.check(3).unwrap_err().contains("point 2: scan flags 4"));
        let mut f = fields(6, 3);
        f.scan[2] = 15;
        f.scan_angle[0] = 30_000;
        f.check(3).unwrap();
    }
}
