//! The LAS / LAZ writer (see the module documentation of [`super`]): the header, VLRs, point
//! records and EVLRs are written here byte by byte, the LAZ point data by the `laz` crate's
//! compressor from those records. Every value is checked before the first byte is written, so a
//! value the point format cannot hold is an error naming the point, the field and the value, and
//! no half-written file is left behind by it.

use super::fields::{PointRecord, RECORD_LEN};
use super::{is_laszip, FORMAT};
use crate::cloud::{LasMetadata, LasVlr, PointCloud};
use crate::formats::FormatError;
use crate::las_fields::{LasFields, Layout, Record};
use std::io::{self, Seek, SeekFrom, Write};

/// Header size of LAS 1.0 - 1.2, 1.3 and 1.4.
fn header_size(minor: u8) -> usize {
    match minor {
        0..=2 => 227,
        3 => 235,
        _ => 375,
    }
}

/// The highest point format each LAS 1.x minor version defines.
fn max_point_format(minor: u8) -> u8 {
    match minor {
        0 | 1 => 1,
        2 => 3,
        3 => 5,
        _ => 10,
    }
}

/// Points handed to the LAZ compressor at a time.
const LAZ_BATCH: usize = 50_000;

fn las_err(what: String) -> FormatError {
    FormatError::Las(what)
}

/// What the header says, before the counts and bounds of the points.
struct Plan<'a> {
    version: (u8, u8),
    point_format: u8,
    scale: [f64; 3],
    offset: [f64; 3],
    meta: Option<&'a LasMetadata>,
    /// The cloud's other point fields, when they are of this point format.
    fields: Option<&'a LasFields>,
    extra_len: usize,
}

/// The header's point format and transforms: from the cloud's [`LasMetadata`] when it has one,
/// else LAS 1.2 point format 0 (2 with colour) at millimetre scale, or LAS 1.4 point format 6 (7)
/// when a class, a return or the overlap flag does not fit format 0.
fn plan(cloud: &PointCloud) -> Result<Plan<'_>, FormatError> {
    let Some(meta) = &cloud.las else {
        let wide = cloud.classification.as_ref().is_some_and(|c| c.iter().any(|&c| c > 31))
            || cloud.returns.as_ref().is_some_and(|r| r.iter().any(|r| r[0] > 7 || r[1] > 7))
            || cloud.flags.as_ref().is_some_and(|f| f.iter().any(|f| f & 8 != 0));
        let point_format = match (wide, cloud.colour.is_some()) {
            (false, false) => 0,
            (false, true) => 2,
            (true, false) => 6,
            (true, true) => 7,
        };
        let lo = cloud.bounds().map_or([0.0; 3], |(lo, _)| lo);
        return Ok(Plan {
            version: if wide { (1, 4) } else { (1, 2) },
            point_format,
            scale: [0.001; 3],
            offset: lo.map(f64::floor),
            meta: None,
            fields: None,
            extra_len: 0,
        });
    };
    let (major, minor) = meta.version;
    if major != 1 || minor > 4 {
        return Err(FormatError::Unsupported { format: FORMAT, what: format!("LAS version {major}.{minor}") });
    }
    if meta.point_format > max_point_format(minor) {
        return Err(las_err(format!("point format {} does not exist in LAS {major}.{minor}", meta.point_format)));
    }
    let fields = cloud.las_fields.as_ref().filter(|f| f.point_format == meta.point_format);
    if let Some(f) = fields {
        f.check(cloud.len()).map_err(las_err)?;
    }
    Ok(Plan {
        version: meta.version,
        point_format: meta.point_format,
        scale: meta.scale,
        offset: meta.offset,
        meta: Some(meta),
        fields,
        extra_len: fields.map_or(0, |f| f.extra_len),
    })
}

/// Writes `cloud` as LAS, or LAZ when `laz` (see the module documentation for what is kept).
/// Positions that are not finite or do not fit a LAS 32-bit integer at the header's scale and
/// offset are an error, and so are classes over 31 and returns over 7 in point formats 0 - 5, and
/// returns over 15 in any; intensities are rounded and clamped to 0..65535 (NaN as 0).
pub fn write<W: Write + Seek + Send + Sync + 'static>(
    cloud: &PointCloud,
    laz: bool,
    out: W,
) -> Result<(), FormatError> {
    let intensity = crate::formats::intensity_for_write(cloud)?;
    let classification = crate::formats::classification_for_write(cloud)?;
    let returns = crate::formats::returns_for_write(cloud)?;
    let flags = crate::formats::flags_for_write(cloud)?;
    let colour = crate::formats::colour_for_write(cloud)?;
    let plan = plan(cloud)?;
    let n = cloud.len();
    if plan.version.1 < 4 && n > u32::MAX as usize {
        return Err(las_err(format!("{n} points do not fit a LAS 1.{} file", plan.version.1)));
    }
    let layout =
        Layout::of(plan.point_format).unwrap_or(Layout { extended: false, gps_time: false, nir: false, wave: false });
    let max_return = if layout.extended { 15 } else { 7 };
    // Checked up front, so that a failure does not leave a truncated file.
    let mut xyz = Vec::with_capacity(n);
    for (k, p) in cloud.positions.iter().enumerate() {
        let mut q = [0i32; 3];
        for a in 0..3 {
            let v = ((p[a] - plan.offset[a]) / plan.scale[a]).round();
            if !(v >= f64::from(i32::MIN) && v <= f64::from(i32::MAX)) {
                return Err(las_err(format!(
                    "point {k}: {} = {} does not fit a LAS 32-bit integer at scale {} and offset {}",
                    ["x", "y", "z"][a],
                    p[a],
                    plan.scale[a],
                    plan.offset[a]
                )));
            }
            q[a] = v as i32;
        }
        xyz.push(q);
    }
    if let Some(k) = classification.filter(|_| !layout.extended).and_then(|c| c.iter().position(|&c| c > 31)) {
        return Err(las_err(format!(
            "point {k}: class {} does not fit LAS point format {} (0 to 31; formats 6 to 10 hold 0 to 255)",
            classification.map_or(0, |c| c[k]),
            plan.point_format
        )));
    }
    if let Some((k, r)) =
        returns.and_then(|r| r.iter().enumerate().find(|(_, r)| r[0] > max_return || r[1] > max_return))
    {
        return Err(las_err(format!(
            "point {k}: return {} of {} does not fit LAS point format {} (0 to {max_return})",
            r[0], r[1], plan.point_format
        )));
    }
    let record_len = RECORD_LEN[usize::from(plan.point_format)] + plan.extra_len;
    let Ok(record_len_u16) = u16::try_from(record_len) else {
        return Err(las_err(format!("{} extra bytes make point records longer than 65535 bytes", plan.extra_len)));
    };
    let zeros = vec![0u8; plan.extra_len];
    let record = |i: usize| PointRecord {
        xyz: xyz[i],
        intensity: intensity.map_or(0, |v| v[i].round().clamp(0.0, 65535.0) as u16),
        class: classification.map_or(0, |c| c[i]),
        returns: returns.map_or([1, 1], |r| r[i]),
        flags: flags.map_or(0, |f| f[i]),
        colour: colour.map_or([0; 3], |c| c[i]),
        fields: plan.fields.map_or(Record { extra: &zeros, ..Record::default() }, |f| f.record(i)),
    };

    // Bounds and counts by return of the records as written.
    let mut lo = [i32::MAX; 3];
    let mut hi = [i32::MIN; 3];
    for q in &xyz {
        for a in 0..3 {
            lo[a] = lo[a].min(q[a]);
            hi[a] = hi[a].max(q[a]);
        }
    }
    let mut by_return = [0u64; 15];
    for r in returns.unwrap_or(&[]) {
        let number = usize::from(r[0] & if layout.extended { 15 } else { 7 });
        if (1..=15).contains(&number) {
            by_return[number - 1] += 1;
        }
    }
    if returns.is_none() {
        by_return[0] = n as u64;
    }
    let bounds: [[f64; 2]; 3] = std::array::from_fn(|a| {
        if n == 0 {
            [0.0; 2]
        } else {
            [hi[a], lo[a]].map(|v| f64::from(v) * plan.scale[a] + plan.offset[a])
        }
    });

    // The VLRs: the source's, less those that no longer describe the file (see `keeps`), with a
    // LASzip VLR for LAZ where the source had one (else last).
    let minor = plan.version.1;
    let source_vlrs: &[LasVlr] = plan.meta.map_or(&[], |m| &m.vlrs);
    let laszip_at = source_vlrs.iter().filter(|v| keeps(v, plan.extra_len) || is_laszip(v)).position(is_laszip);
    let mut vlrs: Vec<LasVlr> = source_vlrs.iter().filter(|v| keeps(v, plan.extra_len)).cloned().collect();
    let laz_vlr = if laz {
        let items = laz::LazItemRecordBuilder::default_for_point_format_id(plan.point_format, plan.extra_len as u16)
            .map_err(|e| las_err(e.to_string()))?;
        let vlr = laz::LazVlr::from_laz_items(items);
        let mut data = Vec::new();
        vlr.write_to(&mut data)?;
        let record = LasVlr {
            user_id: "laszip encoded".into(),
            record_id: 22204,
            description: "by PCT via laz-rs".into(),
            data,
        };
        vlrs.insert(laszip_at.unwrap_or(vlrs.len()).min(vlrs.len()), record);
        Some(vlr)
    } else {
        None
    };
    if let Some(v) = vlrs.iter().find(|v| v.data.len() > usize::from(u16::MAX)) {
        return Err(las_err(format!(
            "VLR {} {} holds {} bytes, more than 65535",
            v.user_id,
            v.record_id,
            v.data.len()
        )));
    }
    let evlrs: &[LasVlr] = if minor >= 4 { plan.meta.map_or(&[], |m| &m.evlrs) } else { &[] };
    let evlrs: Vec<&LasVlr> = evlrs.iter().filter(|v| keeps(v, plan.extra_len)).collect();
    let head_len = header_size(minor);
    let offset_to_points = head_len + vlrs.iter().map(|v| 54 + v.data.len()).sum::<usize>();
    let Ok(offset_to_points) = u32::try_from(offset_to_points) else {
        return Err(las_err(format!("VLRs of {offset_to_points} bytes do not fit a LAS header")));
    };

    let mut h = Vec::with_capacity(head_len);
    h.extend_from_slice(b"LASF");
    let (file_source_id, global_encoding, guid) =
        plan.meta.map_or((0, if layout.extended { 0x10 } else { 0 }, [0; 16]), |m| {
            (m.file_source_id, m.global_encoding, m.guid)
        });
    h.extend_from_slice(&file_source_id.to_le_bytes());
    h.extend_from_slice(&global_encoding.to_le_bytes());
    h.extend_from_slice(&guid);
    h.extend_from_slice(&[plan.version.0, minor]);
    let software = format!("PCT {}", env!("CARGO_PKG_VERSION"));
    let (system, software) =
        plan.meta.map_or(("OTHER", software.as_str()), |m| (&m.system_identifier, &m.generating_software));
    put_str(&mut h, system, 32);
    put_str(&mut h, software, 32);
    let (day, year) = plan.meta.and_then(|m| m.creation).unwrap_or((0, 0));
    h.extend_from_slice(&day.to_le_bytes());
    h.extend_from_slice(&year.to_le_bytes());
    h.extend_from_slice(&(head_len as u16).to_le_bytes());
    h.extend_from_slice(&offset_to_points.to_le_bytes());
    h.extend_from_slice(&(vlrs.len() as u32).to_le_bytes());
    h.push(plan.point_format | if laz { 0x80 } else { 0 });
    h.extend_from_slice(&record_len_u16.to_le_bytes());
    // LAS 1.4 keeps the legacy counts at 0 for formats 6 - 10, or when they do not fit.
    let legacy = !layout.extended && n <= u32::MAX as usize;
    let legacy_count = |v: u64| if legacy { v as u32 } else { 0 };
    h.extend_from_slice(&legacy_count(n as u64).to_le_bytes());
    for &c in &by_return[..5] {
        h.extend_from_slice(&legacy_count(c).to_le_bytes());
    }
    for v in plan.scale.iter().chain(&plan.offset) {
        h.extend_from_slice(&v.to_le_bytes());
    }
    for b in bounds.iter().flatten() {
        h.extend_from_slice(&b.to_le_bytes());
    }
    let evlr_at_field = h.len() + 8;
    if minor >= 3 {
        // The start of the waveform data packet record: fixed below once the EVLRs are placed.
        h.extend_from_slice(&0u64.to_le_bytes());
    }
    if minor >= 4 {
        h.extend_from_slice(&0u64.to_le_bytes());
        h.extend_from_slice(&(evlrs.len() as u32).to_le_bytes());
        h.extend_from_slice(&(n as u64).to_le_bytes());
        for c in by_return {
            h.extend_from_slice(&c.to_le_bytes());
        }
    }
    debug_assert_eq!(h.len(), head_len);

    let mut out = io::BufWriter::new(out);
    out.write_all(&h)?;
    for v in &vlrs {
        write_vlr(&mut out, v, false)?;
    }
    let mut buf = vec![0u8; record_len];
    let mut out = if let Some(vlr) = laz_vlr {
        let mut compressor = laz::LasZipCompressor::new(out, vlr).map_err(|e| las_err(e.to_string()))?;
        let mut batch = Vec::with_capacity(record_len * LAZ_BATCH.min(n));
        for start in (0..n).step_by(LAZ_BATCH) {
            batch.clear();
            for i in start..n.min(start + LAZ_BATCH) {
                record(i).write(plan.point_format, &mut buf);
                batch.extend_from_slice(&buf);
            }
            compressor.compress_many(&batch)?;
        }
        compressor.done()?;
        compressor.into_inner()
    } else {
        for i in 0..n {
            record(i).write(plan.point_format, &mut buf);
            out.write_all(&buf)?;
        }
        out
    };
    if !evlrs.is_empty() {
        let at = out.stream_position()?;
        let mut waveform = 0u64;
        let mut pos = at;
        for v in &evlrs {
            // The waveform data packets (record 65535) are where the header's field says.
            if v.user_id == "LASF_Spec" && v.record_id == 65535 && waveform == 0 {
                waveform = pos;
            }
            write_vlr(&mut out, v, true)?;
            pos += 60 + v.data.len() as u64;
        }
        out.seek(SeekFrom::Start(evlr_at_field as u64 - 8))?;
        out.write_all(&waveform.to_le_bytes())?;
        out.write_all(&at.to_le_bytes())?;
    }
    let mut inner = out.into_inner().map_err(|e| FormatError::Io(e.into_error()))?;
    inner.flush()?;
    Ok(())
}

/// Whether a source (E)VLR still describes the written file: not the LASzip VLR (the compressor's
/// own is written for LAZ), not the Extra Bytes VLR when no extra bytes are written, not COPC
/// records (the points are no longer a COPC octree).
fn keeps(vlr: &LasVlr, extra_len: usize) -> bool {
    let extra_bytes = vlr.user_id == "LASF_Spec" && vlr.record_id == 4;
    !(is_laszip(vlr) || extra_bytes && extra_len == 0 || vlr.user_id == "copc")
}

/// A VLR (60-byte header with a u64 length when `extended`, else 54 with a u16 one) and its data.
fn write_vlr(out: &mut impl Write, v: &LasVlr, extended: bool) -> io::Result<()> {
    let mut head = Vec::with_capacity(60);
    head.extend_from_slice(&[0, 0]);
    put_str(&mut head, &v.user_id, 16);
    head.extend_from_slice(&v.record_id.to_le_bytes());
    if extended {
        head.extend_from_slice(&(v.data.len() as u64).to_le_bytes());
    } else {
        head.extend_from_slice(&(v.data.len() as u16).to_le_bytes());
    }
    put_str(&mut head, &v.description, 32);
    out.write_all(&head)?;
    out.write_all(&v.data)
}

/// `s` as a NUL-padded fixed-size LAS string field of `len` bytes, cut at a character boundary to fit.
fn put_str(out: &mut Vec<u8>, s: &str, len: usize) {
    let mut end = s.len().min(len);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    out.extend_from_slice(&s.as_bytes()[..end]);
    out.resize(out.len() + len - end, 0);
}
