//! LAS 1.0 - 1.4 and LAZ (LASzip-compressed LAS) reader and writer, on top of the `las` crate.
//!
//! The reader accepts point formats 0 - 10, with or without extra bytes, uncompressed or LAZ. It
//! returns the scaled f64 positions, the intensity (as f32, 0..65535), the classification (the
//! low five bits of byte 15 in point formats 0 - 5, byte 16 in 6 - 10), the return number and
//! number of returns (byte 14: three bits each in formats 0 - 5, four in 6 - 10), the
//! classification flags (synthetic, key point, withheld: the top three bits of byte 15 in formats
//! 0 - 5; those and overlap, its low four bits, in 6 - 10), the colour (red, green, blue in
//! point formats 2, 3, 5, 7, 8 and 10, as stored: LAS colours are 16-bit) and, in
//! [`PointCloud::las`], the header fields and the VLRs and EVLRs needed to write the file back.
//! Uncompressed point records are decoded here straight from the input bytes (x, y, z and
//! intensity lead every point format); LAZ point data goes through `las::Reader`. The `las` and
//! `laz` crates size buffers from header fields without checking them against the input, so the
//! header, VLRs and EVLRs, and for LAZ the LASzip item list, chunk table and layer sizes, are
//! checked here first; a panic inside the LAZ decoder (it can divide by zero on corrupt data) is
//! turned into an error.
//!
//! The writer writes positions, intensity, classification, returns, classification flags and
//! colour (where the point format has it); every other point attribute (GPS time, scan angle,
//! scanner channel, scan direction and edge of flight line, user data, point source id, near
//! infrared, extra bytes, waveform packets) is not kept by [`PointCloud`] and is written as zero
//! (return number and number of returns as 1 when the cloud has no returns). Class 12 (overlap in
//! point formats 0 - 5) is written as class 12; there the overlap flag is not written (formats
//! 0 - 5 have none). With [`PointCloud::las`] it keeps
//! the source's version, point format, scale and offset, file source id, GUID, system identifier,
//! generating software, creation date and global encoding (GPS time type, synthetic returns, WKT;
//! the `las` crate does not write the waveform bits, and sets the WKT bit for point formats 6 - 10
//! as LAS 1.4 requires), and its VLRs and EVLRs except those that describe point records this
//! writer does not reproduce: the LASzip VLR (the `las` crate writes its own), the extra-bytes
//! VLR (no extra bytes are written) and COPC records (the points are no longer a COPC octree).
//! Without it, it writes LAS 1.2 point format 0 (2 with colour) at scale 0.001 with the offset at
//! the floor of the bounding-box minimum, or LAS 1.4 point format 6 (7 with colour) when a class
//! does not fit format 0's five bits, a return its three, or a point has the overlap flag.

use super::FormatError;
use crate::cloud::{LasMetadata, LasVlr, PointCloud};
use crate::limits::Budget;
use std::io::{self, Cursor, Seek, SeekFrom, Write};

const FORMAT: &str = "LAS";

/// Size of the smallest (LAS 1.0 - 1.2) header.
const MIN_HEADER: usize = 227;

/// Points per `las::Reader` call when decompressing LAZ: a header that overstates the count costs
/// at most one batch of memory before the data runs out.
const LAZ_BATCH: u64 = 65_536;

fn malformed(at: impl Into<String>, what: impl Into<String>) -> FormatError {
    FormatError::malformed(FORMAT, at, what)
}

/// A las-crate error; its I/O errors (a failing output) stay I/O errors.
fn las_error(e: las::Error) -> FormatError {
    match e {
        las::Error::Io(e) => FormatError::Io(e),
        other => FormatError::Las(other.to_string()),
    }
}

/// Reads a LAS or LAZ file (see the module documentation for what is kept).
pub fn read(bytes: &[u8], budget: &Budget) -> Result<PointCloud, FormatError> {
    if bytes.len() < MIN_HEADER {
        return Err(malformed(
            format!("byte {}", bytes.len()),
            format!("file ends inside the LAS header ({MIN_HEADER} bytes at least)"),
        ));
    }
    let raw = las::raw::Header::read_from(bytes).map_err(|e| malformed("byte 0", format!("LAS header: {e}")))?;
    let version = raw.version;
    if version.major != 1 || version.minor > 4 {
        return Err(FormatError::Unsupported { format: FORMAT, what: format!("LAS version {version}") });
    }
    if raw.header_size < version.header_size() {
        return Err(malformed(
            "header field header_size",
            format!("{} bytes, less than the {} of a LAS {version} header", raw.header_size, version.header_size()),
        ));
    }
    let format = las::point::Format::new(raw.point_data_record_format)
        .map_err(|e| malformed("header field point_data_record_format", e.to_string()))?;
    let record_len = usize::from(raw.point_data_record_length);
    if record_len < usize::from(format.len()) {
        return Err(malformed(
            "header field point_data_record_length",
            format!(
                "{record_len} bytes, less than the {} of point format {}",
                format.len(),
                raw.point_data_record_format & 0x3f
            ),
        ));
    }
    let scale = [raw.x_scale_factor, raw.y_scale_factor, raw.z_scale_factor];
    let offset = [raw.x_offset, raw.y_offset, raw.z_offset];
    for (a, (&s, &o)) in scale.iter().zip(&offset).enumerate() {
        if !(s.is_finite() && s != 0.0 && o.is_finite()) {
            let axis = ["x", "y", "z"][a];
            return Err(malformed(
                format!("header fields {axis}_scale_factor / {axis}_offset"),
                format!("scale {s}, offset {o}: not finite, or a zero scale"),
            ));
        }
    }
    let point_start = raw.offset_to_point_data as usize;
    if point_start > bytes.len() || point_start < usize::from(raw.header_size) {
        return Err(malformed(
            "header field offset_to_point_data",
            format!(
                "byte {point_start} is outside the file after the {}-byte header (the file has {} bytes)",
                raw.header_size,
                bytes.len()
            ),
        ));
    }
    // LAS 1.4 keeps the legacy 32-bit count at 0 when it uses the 64-bit one.
    let n = match (raw.number_of_point_records, raw.large_file) {
        (0, Some(large)) => large.number_of_point_records,
        (legacy, _) => u64::from(legacy),
    };
    budget.charge_points(n)?;
    budget.charge("intensity", n, 4)?;
    budget.charge("classification", n, 1)?;
    budget.charge("returns", n, 2)?;
    budget.charge("classification flags", n, 1)?;
    let colour_at = colour_offset(raw.point_data_record_format & 0x3f);
    if colour_at.is_some() {
        budget.charge("colours", n, 6)?;
    }

    let mut vlrs = Vec::new();
    let mut pos = usize::from(raw.header_size);
    for k in 0..raw.number_of_variable_length_records {
        let (vlr, next) =
            parse_vlr(bytes, pos, false, budget)?.filter(|(_, next)| *next <= point_start).ok_or_else(|| {
                malformed(
                    format!("byte {pos}"),
                    format!(
                        "VLR {k} of {} runs past the start of the point data at byte {point_start}",
                        raw.number_of_variable_length_records
                    ),
                )
            })?;
        vlrs.push(vlr);
        pos = next;
    }
    let mut evlrs = Vec::new();
    if let Some(evlr) = raw.evlr {
        let mut pos = usize::try_from(evlr.start_of_first_evlr).unwrap_or(usize::MAX);
        for k in 0..evlr.number_of_evlrs {
            let (vlr, next) = parse_vlr(bytes, pos, true, budget)?.ok_or_else(|| {
                malformed(
                    format!("byte {}", pos.min(bytes.len())),
                    format!("EVLR {k} of {} runs past the end of the file", evlr.number_of_evlrs),
                )
            })?;
            evlrs.push(vlr);
            pos = next;
        }
    }

    let Points { positions, intensity, classification, returns, flags, colour } = if format.is_compressed {
        // The point data ends where the EVLRs start, or at the end of the file.
        let point_end = raw
            .evlr
            .and_then(|e| usize::try_from(e.start_of_first_evlr).ok())
            .filter(|&e| e > point_start && e <= bytes.len())
            .unwrap_or(bytes.len());
        read_laz_points(bytes, n, point_start, point_end, record_len, &vlrs, budget)?
    } else {
        read_las_points(bytes, n, point_start, record_len, format.is_extended, colour_at, &raw)?
    };
    let las = LasMetadata {
        version: (version.major, version.minor),
        point_format: raw.point_data_record_format & 0x3f,
        scale: [raw.x_scale_factor, raw.y_scale_factor, raw.z_scale_factor],
        offset: [raw.x_offset, raw.y_offset, raw.z_offset],
        file_source_id: raw.file_source_id,
        global_encoding: raw.global_encoding,
        guid: raw.guid,
        system_identifier: las_string(&raw.system_identifier),
        generating_software: las_string(&raw.generating_software),
        creation: match (raw.file_creation_day_of_year, raw.file_creation_year) {
            (0, 0) => None,
            date => Some(date),
        },
        vlrs,
        evlrs,
    };
    Ok(PointCloud {
        positions,
        intensity: Some(intensity),
        classification: Some(classification),
        returns: Some(returns),
        flags: Some(flags),
        colour: colour_at.map(|_| colour),
        las: Some(las),
    })
}

/// Parses the (E)VLR at `pos`: returns it and the offset after it, or `None` when it runs past
/// the end of `bytes`.
fn parse_vlr(
    bytes: &[u8],
    pos: usize,
    extended: bool,
    budget: &Budget,
) -> Result<Option<(LasVlr, usize)>, FormatError> {
    let head_len = if extended { 60 } else { 54 };
    let Some(head) = pos.checked_add(head_len).and_then(|end| bytes.get(pos..end)) else { return Ok(None) };
    // Fixed layout: reserved u16, user id [16], record id u16, length (u16, or u64 for an EVLR),
    // description [32].
    let (len, description) = if extended {
        (u64::from_le_bytes(head[20..28].try_into().unwrap_or_default()), &head[28..60])
    } else {
        (u64::from(u16::from_le_bytes([head[20], head[21]])), &head[22..54])
    };
    let data_start = pos + head_len;
    let Some(data) = usize::try_from(len)
        .ok()
        .and_then(|len| data_start.checked_add(len))
        .and_then(|end| bytes.get(data_start..end))
    else {
        return Ok(None);
    };
    budget.charge("LAS VLR data", len, 1)?;
    let vlr = LasVlr {
        user_id: las_string(&head[2..18]),
        record_id: u16::from_le_bytes([head[18], head[19]]),
        description: las_string(description),
        data: data.to_vec(),
    };
    Ok(Some((vlr, data_start + data.len())))
}

/// A NUL-padded LAS string field.
fn las_string(field: &[u8]) -> String {
    let end = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    String::from_utf8_lossy(&field[..end]).into_owned()
}

/// Positions, intensities, classes, returns, classification flags and colours (empty when the
/// point format has none) of the points read so far.
#[derive(Default)]
struct Points {
    positions: Vec<[f64; 3]>,
    intensity: Vec<f32>,
    classification: Vec<u8>,
    returns: Vec<[u8; 2]>,
    flags: Vec<u8>,
    colour: Vec<[u16; 3]>,
}

impl Points {
    fn with_capacity(n: usize, coloured: bool) -> Points {
        Points {
            positions: Vec::with_capacity(n),
            intensity: Vec::with_capacity(n),
            classification: Vec::with_capacity(n),
            returns: Vec::with_capacity(n),
            flags: Vec::with_capacity(n),
            colour: Vec::with_capacity(if coloured { n } else { 0 }),
        }
    }

    /// Appends a point record's class, returns, flags and, with `colour_at`, colour (the same
    /// rules for uncompressed records and decompressed LAZ ones).
    fn push_attributes(&mut self, rec: &[u8], extended: bool, colour_at: Option<usize>) {
        self.classification.push(record_class(rec, extended));
        self.returns.push(record_returns(rec, extended));
        self.flags.push(record_flags(rec, extended));
        if let Some(at) = colour_at {
            self.colour.push(record_colour(rec, at));
        }
    }
}

/// Where a point record's red, green, blue (three u16) start in a point format, `None` for the
/// formats without colour (1, 4, 6, 9 and 0): after the GPS time in 3 and 5, after format 6's 30
/// bytes in 7, 8 and 10.
fn colour_offset(point_format: u8) -> Option<usize> {
    match point_format {
        2 => Some(20),
        3 | 5 => Some(28),
        7 | 8 | 10 => Some(30),
        _ => None,
    }
}

/// A point record's colour at `at` (see [`colour_offset`]; the record is at least the format's
/// length, so it is in bounds).
fn record_colour(rec: &[u8], at: usize) -> [u16; 3] {
    std::array::from_fn(|k| u16::from_le_bytes([rec[at + 2 * k], rec[at + 2 * k + 1]]))
}

/// Where a point record's classification is: the low five bits of byte 15 in the legacy point
/// formats 0 - 5 (whose top three bits are flags), byte 16 in the extended formats 6 - 10.
fn record_class(rec: &[u8], extended: bool) -> u8 {
    if extended {
        rec[16]
    } else {
        rec[15] & 0x1f
    }
}

/// A point record's classification flags as [`PointCloud::flags`] has them (bit 0 synthetic, 1 key
/// point, 2 withheld, 3 overlap): byte 15's top three bits in the legacy point formats, its low
/// four in the extended ones.
fn record_flags(rec: &[u8], extended: bool) -> u8 {
    if extended {
        rec[15] & 15
    } else {
        rec[15] >> 5
    }
}

/// A point record's [return number, number of returns], from byte 14: bits 0-2 and 3-5 in the
/// legacy point formats, the low and high four bits in the extended ones.
fn record_returns(rec: &[u8], extended: bool) -> [u8; 2] {
    if extended {
        [rec[14] & 15, rec[14] >> 4]
    } else {
        [rec[14] & 7, rec[14] >> 3 & 7]
    }
}

/// Decodes uncompressed point records: x, y, z as i32 and intensity as u16 lead every format.
fn read_las_points(
    bytes: &[u8],
    n: u64,
    point_start: usize,
    record_len: usize,
    extended: bool,
    colour_at: Option<usize>,
    raw: &las::raw::Header,
) -> Result<Points, FormatError> {
    let available = bytes.len() - point_start;
    let Some(body) = n
        .checked_mul(record_len as u64)
        .and_then(|len| usize::try_from(len).ok())
        .and_then(|len| bytes.get(point_start..point_start + len))
    else {
        return Err(malformed(
            format!("byte {}", bytes.len()),
            format!(
                "point data ends early: the header claims {n} points of {record_len} bytes from byte \
                 {point_start}, but the file holds only {} of them",
                available / record_len
            ),
        ));
    };
    let scale = [raw.x_scale_factor, raw.y_scale_factor, raw.z_scale_factor];
    let offset = [raw.x_offset, raw.y_offset, raw.z_offset];
    let mut points = Points::with_capacity(body.len() / record_len, colour_at.is_some());
    // `record_len` is at least the 20 bytes of point format 0 (30 of format 6 when `extended`), so
    // these offsets are in bounds.
    for rec in body.chunks_exact(record_len) {
        let coord = |a: usize| {
            let k = 4 * a;
            scale[a] * f64::from(i32::from_le_bytes([rec[k], rec[k + 1], rec[k + 2], rec[k + 3]])) + offset[a]
        };
        points.positions.push([coord(0), coord(1), coord(2)]);
        points.intensity.push(f32::from(u16::from_le_bytes([rec[12], rec[13]])));
        points.push_attributes(rec, extended, colour_at);
    }
    Ok(points)
}

/// Decompresses LAZ point data with `las::Reader`.
fn read_laz_points(
    bytes: &[u8],
    n: u64,
    point_start: usize,
    point_end: usize,
    record_len: usize,
    vlrs: &[LasVlr],
    budget: &Budget,
) -> Result<Points, FormatError> {
    let laszip = vlrs
        .iter()
        .find(|v| is_laszip(v))
        .ok_or_else(|| malformed("header", "compressed point format but no LASzip VLR"))?;
    check_laz_structure(bytes, n, point_start, point_end, record_len, laszip, budget)?;
    // `las::Reader` wants an owned `'static` source.
    budget.charge("LAZ file copy", bytes.len() as u64, 1)?;
    let decode = || {
        let mut reader = las::Reader::new(Cursor::new(bytes.to_vec())).map_err(las_error)?;
        let cap = n.min(LAZ_BATCH) as usize;
        let mut points = Points::with_capacity(cap, false);
        while (points.positions.len() as u64) < n {
            let done = points.positions.len() as u64;
            let batch = reader
                .read_points((n - done).min(LAZ_BATCH))
                .map_err(|e| FormatError::Las(format!("decompressing point {done} of {n}: {e}")))?;
            if batch.is_empty() {
                return Err(FormatError::Las(format!("LAZ data ends after {done} of {n} points")));
            }
            points.positions.extend(batch.x().zip(batch.y()).zip(batch.z()).map(|((x, y), z)| [x, y, z]));
            points.intensity.extend(batch.intensity().map(f32::from));
            // The decompressed records have the LAS layout: read the rest as from uncompressed ones
            // (the las crate has no column for the flags).
            let (len, extended) = (batch.record_len(), batch.format().is_extended);
            let colour_at = batch.format().to_u8().ok().and_then(colour_offset);
            for rec in batch.raw_bytes().chunks_exact(len) {
                points.push_attributes(rec, extended, colour_at);
            }
        }
        Ok(points)
    };
    // The LAZ decoder is third-party code fed untrusted bytes, and its arithmetic decoder indexes
    // out of bounds on some corrupt streams (found by fuzz/read_las, regression
    // `laz-corrupt-stream-table-index-panic`); what checks can find before decoding is done in
    // `check_laz_structure`. A panic left in it becomes an error, so one bad file cannot take the
    // process down, and the panic hook is silenced meanwhile so that users see the error, not a
    // panic message (and libFuzzer's hook does not abort on a panic that pct contains).
    contain_laz_panic(decode)
        .unwrap_or_else(|| Err(FormatError::Las("the LAZ decoder failed on corrupt compressed points".into())))
}

/// Runs third-party LAZ code on untrusted bytes; `None` if it panicked (see [`read_laz_points`]).
fn contain_laz_panic<T>(f: impl FnOnce() -> T) -> Option<T> {
    let previous_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    std::panic::set_hook(previous_hook);
    result.ok()
}

fn is_laszip(vlr: &LasVlr) -> bool {
    vlr.user_id == "laszip encoded" && vlr.record_id == 22204
}

/// Checks the parts of LAZ point data that the `laz` crate sizes allocations from without
/// checking them against the input (it would reserve up to 64 GiB for a hostile chunk table, or
/// 4 GiB per layer of a layered chunk) or that make it panic (a LASzip VLR without items).
/// `point_end` is where the point data must end at the latest (the EVLRs or the end of the file).
fn check_laz_structure(
    bytes: &[u8],
    n: u64,
    point_start: usize,
    point_end: usize,
    record_len: usize,
    laszip: &LasVlr,
    budget: &Budget,
) -> Result<(), FormatError> {
    let vlr_error = |what: &str| malformed("LASzip VLR", what.to_string());
    let data = &laszip.data;
    let u16_at = |at: usize| data.get(at..at + 2).map(|b| u16::from_le_bytes([b[0], b[1]]));
    let compressor = u16_at(0).ok_or_else(|| vlr_error("too short"))?;
    // 32 bytes of settings, then the item count and 6-byte items: type, size, version.
    let item_count = u16_at(32).ok_or_else(|| vlr_error("too short"))?;
    let items: Vec<(u16, u16, u16)> = (0..usize::from(item_count))
        .map(|k| {
            let at = 34 + 6 * k;
            Some((u16_at(at)?, u16_at(at + 2)?, u16_at(at + 4)?))
        })
        .collect::<Option<_>>()
        .ok_or_else(|| vlr_error("ends inside its item list"))?;
    let Some(&(_, _, first_version)) = items.first() else { return Err(vlr_error("lists no items")) };
    // Sizes and layer counts of the items; `laz` rejects an unknown item type itself.
    let Some(known) = items.iter().map(|&(t, size, _)| laz_item(t, size)).collect::<Option<Vec<_>>>() else {
        return Ok(());
    };
    // `laz` splits each point record by the item sizes, both those stored here and those implied
    // by the item types, and panics when they disagree or overrun the record.
    if let Some((k, &(t, size, _))) =
        items.iter().enumerate().find(|&(k, &(_, size, _))| usize::from(size) != known[k].0)
    {
        return Err(vlr_error(&format!("item {k} of type {t} is {size} bytes, not {}", known[k].0)));
    }
    let total: usize = known.iter().map(|&(len, _)| len).sum();
    if total != record_len {
        return Err(vlr_error(&format!("items describe {total}-byte points, the header {record_len}-byte ones")));
    }
    // Compressors 0 and 1 (none, point-wise) read no chunk table; with the variable-chunk-size
    // marker (chunk_size 0 or u32::MAX, VLR offset 12) `laz` then panics looking for the table it
    // never read (found by fuzz/read_las, regression `laz-pointwise-variable-chunks-panic`).
    let chunk_size = data.get(12..16).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]));
    if compressor <= 1 && matches!(chunk_size, Some(0 | u32::MAX)) {
        return Err(vlr_error("unchunked compressor with variable-size chunks"));
    }
    if compressor == 1 {
        return Ok(());
    }
    // The chunk table is found as `laz` finds it: an i64 offset at the start of the point data,
    // or in the last 8 bytes of the file. When it is absent or out of range `laz` reports that.
    let i64_at = |at: usize| bytes.get(at..at.checked_add(8)?).and_then(|b| b.try_into().ok()).map(i64::from_le_bytes);
    let start = point_start as i64;
    let table = [i64_at(point_start), i64_at(bytes.len() - 8)]
        .into_iter()
        .flatten()
        .find(|&t| t > start)
        .and_then(|t| usize::try_from(t).ok())
        .filter(|&t| t <= bytes.len());
    if let Some(table) = table {
        // Every chunk takes at least one byte, so the count is at most the size of the data.
        if let Some(count) = bytes.get(table + 4..table + 8).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]])) {
            if count as usize > table - point_start {
                return Err(malformed(
                    format!("byte {}", table + 4),
                    format!("LAZ chunk table claims {count} chunks in {} bytes of point data", table - point_start),
                ));
            }
            budget.charge("LAZ chunk table", u64::from(count), 16)?;
        }
    }
    // With variable-size chunks `laz` takes each chunk's point count from the table and indexes
    // the table by chunk number without a bound check, so a table with fewer points than the
    // header panics (found by fuzz/read_las, regression `laz-short-chunk-table-index-panic`).
    if matches!(chunk_size, Some(0 | u32::MAX)) {
        if let Ok(vlr) = laz::LazVlr::read_from(data.as_slice()) {
            let mut src = Cursor::new(bytes);
            src.set_position(point_start as u64);
            // The table is itself arithmetic-coded and `laz` can panic decoding a corrupt one
            // (found by fuzz/read_las, regression `laz-corrupt-chunk-table-panic`).
            let table = contain_laz_panic(|| laz::laszip::ChunkTable::read_from(&mut src, &vlr))
                .ok_or_else(|| malformed("LAZ chunk table", "corrupt (the decoder failed on it)"))?;
            if let Ok(table) = table {
                let mut total = 0u64;
                let mut open_ended = false;
                for e in table.as_ref() {
                    total = total.saturating_add(e.point_count);
                    open_ended |= e.point_count == 0;
                }
                if !open_ended && total < n {
                    return Err(malformed(
                        "LAZ chunk table",
                        format!("its chunks hold {total} points, the header says {n}"),
                    ));
                }
            }
        }
    }
    // Layered chunks (item versions 3 and 4, point formats 6 - 10) follow one another from just
    // after the chunk-table offset: the first point raw, a u32 point count, one u32 size per
    // layer, then the layers. Walk them and check that every chunk's layers fit.
    if !(3..=4).contains(&first_version) {
        return Ok(());
    }
    let layers: usize = known.iter().map(|&(_, layers)| layers).sum();
    let end = table.unwrap_or(point_end).min(point_end);
    let mut pos = point_start + 8;
    let mut chunk = 0u64;
    while pos < end {
        let sizes_at = pos + record_len + 4;
        let total: u64 = bytes
            .get(sizes_at..sizes_at + 4 * layers)
            .filter(|_| sizes_at + 4 * layers <= end)
            .ok_or_else(|| {
                malformed(
                    format!("byte {pos}"),
                    format!("LAZ chunk {chunk} starts too close to the end of the point data at byte {end}"),
                )
            })?
            .chunks_exact(4)
            .map(|b| u64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])))
            .sum();
        let layers_at = sizes_at + 4 * layers;
        if total > (end - layers_at) as u64 {
            return Err(malformed(
                format!("byte {sizes_at}"),
                format!(
                    "LAZ chunk {chunk} claims {total} bytes of layers, but the point data ends {} bytes later",
                    end - layers_at
                ),
            ));
        }
        pos = layers_at + total as usize;
        chunk += 1;
    }
    Ok(())
}

/// Bytes of a LASzip item in the point record and, for the layered items of point formats
/// 6 - 10, how many layers it is compressed into; `None` for a type `laz` does not know.
fn laz_item(item_type: u16, size: u16) -> Option<(usize, usize)> {
    Some(match item_type {
        0 => (usize::from(size), 0),                  // Byte: extra bytes
        6 => (20, 0),                                 // Point10
        7 => (8, 0),                                  // GpsTime
        8 => (6, 0),                                  // RGB12
        9 => (29, 0),                                 // WavePacket13
        10 => (30, 9),                                // Point14: x/y/channel/returns, z, classification, flags, ...
        11 => (6, 1),                                 // RGB14
        12 => (8, 2),                                 // RGBNIR14: an RGB and a NIR layer
        13 => (29, 1),                                // WavePacket14
        14 => (usize::from(size), usize::from(size)), // Byte14: one layer per extra byte
        _ => return None,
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
    let intensity = super::intensity_for_write(cloud)?;
    let classification = super::classification_for_write(cloud)?;
    let returns = super::returns_for_write(cloud)?;
    let flags = super::flags_for_write(cloud)?;
    let colour = super::colour_for_write(cloud)?;
    let header = build_header(cloud, laz)?;
    // Before LAS 1.4 the point count is a u32; the las crate would only find out when closing.
    if header.version() < las::Version::new(1, 4) && cloud.len() > u32::MAX as usize {
        return Err(FormatError::Las(format!("{} points do not fit a LAS {} file", cloud.len(), header.version())));
    }
    let t = *header.transforms();
    // Checked up front: the las crate would store NaN as the offset (`NaN as i32` is 0), and a
    // failure half-way through would leave a truncated file.
    for (k, p) in cloud.positions.iter().enumerate() {
        for (axis, (c, tr)) in ["x", "y", "z"].into_iter().zip(p.iter().zip([t.x, t.y, t.z])) {
            let q = ((c - tr.offset) / tr.scale).round();
            if !(q >= f64::from(i32::MIN) && q <= f64::from(i32::MAX)) {
                return Err(FormatError::Las(format!(
                    "point {k}: {axis} = {c} does not fit a LAS 32-bit integer at scale {} and offset {}",
                    tr.scale, tr.offset
                )));
            }
        }
    }
    let format = *header.point_format();
    if let Some(k) = classification.filter(|_| !format.is_extended).and_then(|c| c.iter().position(|&c| c > 31)) {
        return Err(FormatError::Las(format!(
            "point {k}: class {} does not fit LAS point format {} (0 to 31; formats 6 to 10 hold 0 to 255)",
            classification.map_or(0, |c| c[k]),
            format.to_u8().unwrap_or(0)
        )));
    }
    let max_return = if format.is_extended { 15 } else { 7 };
    if let Some((k, r)) =
        returns.and_then(|r| r.iter().enumerate().find(|(_, r)| r[0] > max_return || r[1] > max_return))
    {
        return Err(FormatError::Las(format!(
            "point {k}: return {} of {} does not fit LAS point format {} (0 to {max_return})",
            r[0],
            r[1],
            format.to_u8().unwrap_or(0)
        )));
    }
    let mut writer = las::Writer::new(io::BufWriter::new(Sticky::new(out)), header).map_err(las_error)?;
    let mut intensity = intensity.map(|v| v.iter().copied());
    let mut classification = classification.map(|v| v.iter().copied());
    let mut returns = returns.map(|v| v.iter().copied());
    let mut flags = flags.map(|v| v.iter().copied());
    let mut colour = colour.map(|v| v.iter().copied());
    // Formats 0 - 5 mark overlap by class 12, which the las crate would write over the class.
    let overlap = if format.is_extended { 8 } else { 0 };
    let mut written = Ok(());
    for p in &cloud.positions {
        let i = intensity.as_mut().and_then(Iterator::next).unwrap_or(0.0);
        let c = classification.as_mut().and_then(Iterator::next).unwrap_or(0);
        let [return_number, number_of_returns] = returns.as_mut().and_then(Iterator::next).unwrap_or([1, 1]);
        let f = flags.as_mut().and_then(Iterator::next).unwrap_or(0);
        let [red, green, blue] = colour.as_mut().and_then(Iterator::next).unwrap_or([0; 3]);
        let point = las::Point {
            x: p[0],
            y: p[1],
            z: p[2],
            intensity: i.round().clamp(0.0, 65535.0) as u16,
            // The las crate refuses 12 in `new` (it wants the overlap flag instead), but writes it
            // as any other reserved class.
            classification: las::point::Classification::new(c).unwrap_or(las::point::Classification::Reserved(c)),
            return_number,
            number_of_returns,
            is_synthetic: f & 1 != 0,
            is_key_point: f & 2 != 0,
            is_withheld: f & 4 != 0,
            is_overlap: f & overlap != 0,
            gps_time: format.has_gps_time.then_some(0.0),
            color: format.has_color.then_some(las::Color { red, green, blue }),
            waveform: format.has_waveform.then(las::raw::point::Waveform::default),
            nir: format.has_nir.then_some(0),
            extra_bytes: vec![0; usize::from(format.extra_bytes)],
            ..Default::default()
        };
        written = writer.write_point(point);
        if written.is_err() {
            break;
        }
    }
    // Close even after an error, to get the output back: its first I/O error is the one to
    // report, however the las or laz crate wrapped it on the way.
    let closed = writer
        .into_inner()
        .map_err(las_error)
        .and_then(|buffered| buffered.into_inner().map_err(|e| FormatError::Io(e.into_error())));
    match closed {
        Ok(Sticky { failure: Some((kind, what)), .. }) => Err(FormatError::Io(io::Error::new(kind, what))),
        Ok(_) => written.map_err(las_error),
        Err(e) => Err(written.err().map_or(e, las_error)),
    }
}

/// The `las` header for `cloud`: from its [`LasMetadata`] when it has one, else LAS 1.2 point
/// format 0 at millimetre scale.
fn build_header(cloud: &PointCloud, laz: bool) -> Result<las::Header, FormatError> {
    let mut builder = match &cloud.las {
        Some(meta) => {
            let (major, minor) = meta.version;
            if major != 1 || minor > 4 {
                return Err(FormatError::Unsupported { format: FORMAT, what: format!("LAS version {major}.{minor}") });
            }
            let format = las::point::Format::new(meta.point_format).map_err(las_error)?;
            let (day, year) = meta.creation.unwrap_or((0, 0));
            // Going through a raw header lets the las crate decode the global encoding bits and
            // the date exactly as it does when reading.
            let raw = las::raw::Header {
                file_source_id: meta.file_source_id,
                global_encoding: meta.global_encoding,
                guid: meta.guid,
                version: las::Version::new(major, minor),
                system_identifier: las_bytes(&meta.system_identifier),
                generating_software: las_bytes(&meta.generating_software),
                file_creation_day_of_year: day,
                file_creation_year: year,
                point_data_record_format: meta.point_format,
                point_data_record_length: format.len(),
                x_scale_factor: meta.scale[0],
                y_scale_factor: meta.scale[1],
                z_scale_factor: meta.scale[2],
                x_offset: meta.offset[0],
                y_offset: meta.offset[1],
                z_offset: meta.offset[2],
                ..Default::default()
            };
            let mut builder = las::Builder::new(raw).map_err(las_error)?;
            builder.vlrs = meta.vlrs.iter().filter(|v| keeps(v)).map(to_las_vlr).collect();
            builder.evlrs = meta.evlrs.iter().filter(|v| keeps(v)).map(to_las_vlr).collect();
            builder
        }
        None => {
            let wide = cloud.classification.as_ref().is_some_and(|c| c.iter().any(|&c| c > 31))
                || cloud.returns.as_ref().is_some_and(|r| r.iter().any(|r| r[0] > 7 || r[1] > 7))
                || cloud.flags.as_ref().is_some_and(|f| f.iter().any(|f| f & 8 != 0));
            let mut builder = las::Builder::from(if wide { (1, 4) } else { (1, 2) });
            // Formats 0 and 6, or 2 and 7 with colour.
            let coloured = cloud.colour.is_some();
            let id = match (wide, coloured) {
                (false, false) => 0,
                (false, true) => 2,
                (true, false) => 6,
                (true, true) => 7,
            };
            builder.point_format = las::point::Format::new(id).map_err(las_error)?;
            builder.system_identifier = "OTHER".into();
            builder.generating_software = format!("PCT {}", env!("CARGO_PKG_VERSION"));
            let lo = cloud.bounds().map_or([0.0; 3], |(lo, _)| lo);
            let t = |a: usize| las::Transform { scale: 0.001, offset: lo[a].floor() };
            builder.transforms = las::Vector { x: t(0), y: t(1), z: t(2) };
            builder
        }
    };
    builder.point_format.is_compressed = laz;
    builder.into_header().map_err(las_error)
}

/// Whether a source (E)VLR still describes the written file (see the module documentation).
fn keeps(vlr: &LasVlr) -> bool {
    let extra_bytes = vlr.user_id == "LASF_Spec" && vlr.record_id == 4;
    !(is_laszip(vlr) || extra_bytes || vlr.user_id == "copc")
}

fn to_las_vlr(vlr: &LasVlr) -> las::Vlr {
    las::Vlr {
        user_id: truncated(&vlr.user_id, 16),
        record_id: vlr.record_id,
        description: truncated(&vlr.description, 32),
        data: vlr.data.clone(),
    }
}

/// `s` cut to at most `max` bytes at a character boundary (LAS string fields are fixed-size).
fn truncated(s: &str, max: usize) -> String {
    let mut end = s.len().min(max);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    s[..end].to_string()
}

/// `s` as a NUL-padded 32-byte LAS string field, cut to fit.
fn las_bytes(s: &str) -> [u8; 32] {
    let mut field = [0u8; 32];
    let s = truncated(s, 32);
    field[..s.len()].copy_from_slice(s.as_bytes());
    field
}

/// The output as `las::Writer` sees it. That writer closes itself when dropped and panics if the
/// close fails, so after an I/O error (a full disk) dropping it would panic. This wrapper keeps
/// the first error and turns every later call into a no-op that succeeds: the error still reaches
/// the caller (through the las crate, or from `failure` once writing is over) and the drop is
/// harmless. After a failure it keeps counting the stream position as if the writes had landed,
/// because the `laz` compressor subtracts positions it asked for earlier.
struct Sticky<W> {
    inner: W,
    failure: Option<(io::ErrorKind, String)>,
    pos: u64,
    end: u64,
}

impl<W> Sticky<W> {
    fn new(inner: W) -> Self {
        Sticky { inner, failure: None, pos: 0, end: 0 }
    }

    fn moved_to(&mut self, pos: u64) -> u64 {
        self.pos = pos;
        self.end = self.end.max(pos);
        pos
    }

    fn fail(&mut self, e: &io::Error) {
        if e.kind() != io::ErrorKind::Interrupted {
            self.failure = Some((e.kind(), e.to_string()));
        }
    }
}

impl<W: Write> Write for Sticky<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let written = if self.failure.is_some() { Ok(buf.len()) } else { self.inner.write(buf) };
        match written {
            Ok(n) => {
                self.moved_to(self.pos.saturating_add(n as u64));
                Ok(n)
            }
            Err(e) => {
                self.fail(&e);
                Err(e)
            }
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        if self.failure.is_some() {
            return Ok(());
        }
        self.inner.flush().inspect_err(|e| self.fail(e))
    }
}

impl<W: Seek> Seek for Sticky<W> {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        let pos = if self.failure.is_some() {
            Ok(match to {
                SeekFrom::Start(n) => n,
                SeekFrom::Current(d) => self.pos.saturating_add_signed(d),
                SeekFrom::End(d) => self.end.saturating_add_signed(d),
            })
        } else {
            self.inner.seek(to)
        };
        match pos {
            Ok(p) => Ok(self.moved_to(p)),
            Err(e) => {
                self.fail(&e);
                Err(e)
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;
    use crate::limits::Limits;
    use std::io::Read;

    fn budget() -> Budget {
        Budget::new(Limits::fuzzing())
    }

    /// Writes through a temporary file (the writer wants an owned `'static` output).
    fn written(cloud: &PointCloud, laz: bool) -> Vec<u8> {
        let mut file = tempfile::tempfile().unwrap();
        write(cloud, laz, file.try_clone().unwrap()).unwrap();
        let mut bytes = Vec::new();
        file.seek(SeekFrom::Start(0)).unwrap();
        file.read_to_end(&mut bytes).unwrap();
        bytes
    }

    fn at(e: FormatError) -> String {
        match e {
            FormatError::Malformed { at, what, .. } => format!("{at}: {what}"),
            other => panic!("expected Malformed, got {other:?}"),
        }
    }

    fn cloud(n: usize) -> PointCloud {
        PointCloud {
            positions: (0..n).map(|i| [i as f64 * 0.5, -(i as f64), 100.0 + i as f64 * 0.001]).collect(),
            intensity: Some((0..n).map(|i| i as f32).collect()),
            las: None,
            classification: None,
            returns: None,
            flags: None,
            colour: None,
        }
    }

    fn put_u32(bytes: &mut [u8], at: usize, v: u32) {
        bytes[at..at + 4].copy_from_slice(&v.to_le_bytes());
    }

    fn get_u32(bytes: &[u8], at: usize) -> u32 {
        u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap())
    }

    /// A LAS 1.4 file with one VLR and one EVLR.
    fn las14(laz: bool) -> Vec<u8> {
        let vlr =
            |user: &str, data: Vec<u8>| LasVlr { user_id: user.into(), record_id: 1, description: "d".into(), data };
        let meta = LasMetadata {
            version: (1, 4),
            point_format: 7,
            scale: [0.001; 3],
            vlrs: vec![vlr("pct-test", vec![1, 2, 3])],
            evlrs: vec![vlr("pct-test-e", vec![4; 10])],
            ..LasMetadata::default()
        };
        written(&PointCloud { las: Some(meta), ..cloud(100) }, laz)
    }

    #[test]
    fn truncated_point_data_names_the_byte_and_the_count() {
        let file = written(&cloud(3), false);
        let e = at(read(&file[..file.len() - 1], &budget()).unwrap_err());
        assert!(e.starts_with(&format!("byte {}", file.len() - 1)), "{e}");
        assert!(e.contains("claims 3 points of 20 bytes") && e.contains("only 2 of them"), "{e}");
        for len in 0..file.len() {
            assert!(read(&file[..len], &budget()).is_err(), "cut at {len}");
        }
    }

    #[test]
    fn truncated_laz_is_an_error() {
        let file = written(&cloud(500), true);
        assert_eq!(read(&file, &budget()).unwrap().len(), 500);
        for len in (0..file.len()).step_by(7) {
            assert!(read(&file[..len], &budget()).is_err(), "cut at {len}");
        }
    }

    #[test]
    fn huge_claimed_counts_fail_fast() {
        for laz in [false, true] {
            let mut file = written(&cloud(10), laz);
            put_u32(&mut file, 107, 4_000_000_000);
            let b = budget();
            assert!(matches!(read(&file, &b), Err(FormatError::Limit(_))), "laz {laz}");
            assert_eq!(b.used(), 0);
            // Within the point limit but beyond the data.
            put_u32(&mut file, 107, 1 << 20);
            assert!(read(&file, &budget()).is_err(), "laz {laz}");
        }
        let mut file = written(&cloud(10), false);
        put_u32(&mut file, 100, u32::MAX);
        assert!(at(read(&file, &budget()).unwrap_err()).contains("VLR 0 of 4294967295"));
    }

    #[test]
    fn hostile_evlr_and_chunk_table_sizes_are_refused() {
        for laz in [false, true] {
            let file = las14(laz);
            let back = read(&file, &budget()).unwrap();
            let meta = back.las.unwrap();
            assert_eq!(meta.evlrs.len(), 1);
            assert_eq!(meta.evlrs[0].data, vec![4; 10]);
            // EVLR length field: 60-byte EVLR header, length at +20.
            let evlr = u64::from_le_bytes(file[235..243].try_into().unwrap()) as usize;
            let mut bad = file.clone();
            bad[evlr + 20..evlr + 28].copy_from_slice(&(1u64 << 60).to_le_bytes());
            assert!(at(read(&bad, &budget()).unwrap_err()).contains("EVLR 0 of 1 runs past the end"));
            let mut bad = file.clone();
            put_u32(&mut bad, 243, 2);
            assert!(at(read(&bad, &budget()).unwrap_err()).contains("EVLR 1 of 2"));
        }
        let mut file = written(&cloud(10), true);
        let start = get_u32(&file, 96) as usize;
        let table = i64::from_le_bytes(file[start..start + 8].try_into().unwrap()) as usize;
        put_u32(&mut file, table + 4, u32::MAX);
        let e = at(read(&file, &budget()).unwrap_err());
        assert!(e.contains("chunk table claims 4294967295 chunks"), "{e}");
    }

    #[test]
    fn hostile_laz_layers_and_items_are_refused() {
        let file = las14(true);
        let start = get_u32(&file, 96) as usize;
        // Point format 7: Point14 (30 raw bytes) and RGB14 (6), then the point count, then the
        // first of 10 layer sizes.
        let mut bad = file.clone();
        put_u32(&mut bad, start + 8 + 36 + 4, 0xFFFF_FF00);
        let e = at(read(&bad, &budget()).unwrap_err());
        assert!(e.contains("LAZ chunk 0 claims"), "{e}");
        let vlr = file.windows(14).position(|w| w == b"laszip encoded").unwrap() - 2;
        let mut bad = file.clone();
        bad[vlr + 54 + 32..vlr + 54 + 34].copy_from_slice(&[0, 0]);
        assert!(at(read(&bad, &budget()).unwrap_err()).contains("lists no items"));
    }

    #[test]
    fn every_point_format_round_trips() {
        for point_format in 0..=10u8 {
            let meta = LasMetadata { version: (1, 4), point_format, scale: [0.001; 3], ..LasMetadata::default() };
            // On the millimetre grid, computed as the reader computes it, so that it reads back exactly.
            let grid = |k: i32| 0.001 * f64::from(k);
            let positions = (0..300).map(|i| [grid(500 * i), grid(-1000 * i), grid(100_000 + i)]).collect();
            // Every class the format holds, 12 (overlap in formats 0 - 5) included.
            let top = if point_format >= 6 { 256 } else { 32 };
            let classification = Some((0..300).map(|i| (i * 7 % top) as u8).collect());
            // Every return the format holds (three bits each in formats 0 - 5, four in 6 - 10).
            let max = if point_format >= 6 { 16 } else { 8 };
            let returns = Some((0..300).map(|i| [(i % max) as u8, (i / max % max) as u8]).collect());
            // Every flag the format holds: synthetic, key point, withheld; overlap in 6 - 10 only.
            let bits = if point_format >= 6 { 16 } else { 8 };
            let flags = Some((0..300).map(|i| (i * 5 % bits) as u8).collect());
            // Colours, in the formats that hold them, over the whole 16-bit range.
            let colour = colour_offset(point_format).map(|_| {
                (0..300u32).map(|i| [i * 219 % 65536, i * 7919 % 65536, 65535 - i].map(|v| v as u16)).collect()
            });
            let c = PointCloud { positions, las: Some(meta), classification, returns, flags, colour, ..cloud(300) };
            for laz in [false, true] {
                let back = read(&written(&c, laz), &budget()).unwrap();
                assert_eq!(back.positions, c.positions, "PF {point_format}, laz {laz}");
                assert_eq!(back.intensity, c.intensity);
                assert_eq!(back.classification, c.classification, "PF {point_format}, laz {laz}");
                assert_eq!(back.returns, c.returns, "PF {point_format}, laz {laz}");
                assert_eq!(back.flags, c.flags, "PF {point_format}, laz {laz}");
                assert_eq!(back.colour, c.colour, "PF {point_format}, laz {laz}");
                assert_eq!(back.colour.is_some(), [2, 3, 5, 7, 8, 10].contains(&point_format));
                assert_eq!(back.las.unwrap().point_format, point_format);
            }
        }
    }

    #[test]
    fn colour_without_metadata_picks_a_format_that_holds_it() {
        let mut c = cloud(3);
        c.colour = Some(vec![[0, 1, 2], [65535, 256, 255], [7, 8, 9]]);
        for (classes, want) in [(vec![2, 31, 6], ((1, 2), 2)), (vec![2, 200, 6], ((1, 4), 7))] {
            c.classification = Some(classes);
            for laz in [false, true] {
                let back = read(&written(&c, laz), &budget()).unwrap();
                assert_eq!(back.colour, c.colour);
                assert_eq!(back.las.map(|m| (m.version, m.point_format)), Some(want));
            }
        }
    }

    #[test]
    fn classes_that_do_not_fit_the_point_format_are_errors_or_widen_it() {
        let mut c = cloud(3);
        c.classification = Some(vec![2, 32, 6]);
        // Without LAS metadata the writer picks a format that holds every class.
        let back = read(&written(&c, false), &budget()).unwrap();
        assert_eq!(back.classification, c.classification);
        assert_eq!(back.las.map(|m| (m.version, m.point_format)), Some(((1, 4), 6)));
        c.classification = Some(vec![2, 31, 6]);
        let back = read(&written(&c, true), &budget()).unwrap();
        assert_eq!(back.las.map(|m| (m.version, m.point_format)), Some(((1, 2), 0)));
        // A format 1 header (from a .pct's LASM) with a class over 31: an error naming the point.
        c.classification = Some(vec![2, 6, 200]);
        c.las = Some(LasMetadata { version: (1, 2), point_format: 1, scale: [0.001; 3], ..LasMetadata::default() });
        let e = write(&c, false, Cursor::new(Vec::new())).unwrap_err().to_string();
        assert!(e.contains("point 2: class 200 does not fit LAS point format 1"), "{e}");
        c.classification = Some(vec![2]);
        let e = write(&c, false, Cursor::new(Vec::new())).unwrap_err().to_string();
        assert!(e.contains("3 points but 1 classes"), "{e}");
        // Returns: over 7 do not fit formats 0 - 5 either.
        c.classification = None;
        c.returns = Some(vec![[1, 1], [2, 8], [1, 2]]);
        let e = write(&c, false, Cursor::new(Vec::new())).unwrap_err().to_string();
        assert!(e.contains("point 1: return 2 of 8 does not fit LAS point format 1 (0 to 7)"), "{e}");
        c.las = None;
        let back = read(&written(&c, true), &budget()).unwrap();
        assert_eq!(back.returns, c.returns);
        assert_eq!(back.las.map(|m| (m.version, m.point_format)), Some(((1, 4), 6)));
        // Without returns, each point is the only return of its pulse.
        c.returns = None;
        assert_eq!(read(&written(&c, false), &budget()).unwrap().returns, Some(vec![[1, 1]; 3]));
        // The overlap flag exists in formats 6 - 10 only: a cloud with one gets format 6.
        c.flags = Some(vec![0, 8, 4]);
        let back = read(&written(&c, false), &budget()).unwrap();
        assert_eq!((back.flags, back.las.map(|m| m.point_format)), (c.flags.clone(), Some(6)));
        // In formats 0 - 5 overlap is class 12 and the flag is not written (it would overwrite
        // the class); the other flags are.
        c.las = Some(LasMetadata { version: (1, 2), point_format: 1, scale: [0.001; 3], ..LasMetadata::default() });
        c.classification = Some(vec![2, 6, 12]);
        let back = read(&written(&c, true), &budget()).unwrap();
        assert_eq!(back.flags, Some(vec![0, 0, 4]));
        assert_eq!(back.classification, c.classification);
    }

    #[test]
    fn mutated_files_never_panic() {
        let mut seed = 0x1234_5678_9abc_def1u64;
        for file in [las14(false), las14(true), written(&cloud(50), true)] {
            for _ in 0..300 {
                let mut f = file.clone();
                for _ in 0..1 + seed % 3 {
                    seed ^= seed << 13;
                    seed ^= seed >> 7;
                    seed ^= seed << 17;
                    let i = (seed >> 8) as usize % f.len();
                    f[i] = (seed >> 40) as u8;
                }
                let _ = read(&f, &budget());
            }
        }
    }

    #[test]
    fn intensity_is_rounded_and_clamped() {
        let mut c = cloud(4);
        c.intensity = Some(vec![-5.0, 1.5, 1e9, f32::NAN]);
        let back = read(&written(&c, false), &budget()).unwrap();
        assert_eq!(back.intensity, Some(vec![0.0, 2.0, 65535.0, 0.0]));
        c.intensity = None;
        assert_eq!(read(&written(&c, false), &budget()).unwrap().intensity, Some(vec![0.0; 4]));
    }

    #[test]
    fn over_long_strings_are_cut_to_fit() {
        let meta = LasMetadata {
            version: (1, 2),
            scale: [0.01; 3],
            system_identifier: "é".repeat(20),
            generating_software: "x".repeat(40),
            vlrs: vec![LasVlr { user_id: "u".repeat(20), record_id: 3, description: "d".repeat(40), data: vec![] }],
            ..LasMetadata::default()
        };
        let back = read(&written(&PointCloud { las: Some(meta), ..cloud(1) }, false), &budget()).unwrap();
        let meta = back.las.unwrap();
        assert_eq!(meta.system_identifier, "é".repeat(16));
        assert_eq!(meta.generating_software, "x".repeat(32));
        assert_eq!((meta.vlrs[0].user_id.len(), meta.vlrs[0].description.len()), (16, 32));
    }

    #[test]
    fn bad_metadata_is_an_error() {
        for (version, point_format) in [((2, 0), 0), ((1, 2), 11), ((1, 2), 6)] {
            let meta = LasMetadata { version, point_format, scale: [0.01; 3], ..LasMetadata::default() };
            let r = write(&PointCloud { las: Some(meta), ..cloud(1) }, false, Cursor::new(Vec::new()));
            assert!(r.is_err(), "{version:?} PF {point_format}");
        }
        let zero_scale = LasMetadata { version: (1, 2), ..LasMetadata::default() };
        let r = write(&PointCloud { las: Some(zero_scale), ..cloud(1) }, false, Cursor::new(Vec::new()));
        assert!(r.unwrap_err().to_string().contains("does not fit"));
        // A file whose header has a zero or non-finite scale, or a non-finite offset, is refused
        // when read, naming the fields (bytes 131.. hold the x, y, z scales, then the offsets).
        let good = written(&cloud(3), false);
        for (byte, v) in [(131 + 8, 0.0), (131 + 16, f64::NAN), (155, f64::INFINITY)] {
            let mut bad = good.clone();
            bad[byte..byte + 8].copy_from_slice(&f64::to_le_bytes(v));
            let e = at(read(&bad, &budget()).unwrap_err());
            assert!(e.contains("_scale_factor / ") && e.contains("not finite, or a zero scale"), "{e}");
        }
    }

    /// Output that fails once `left` bytes are written.
    struct Failing {
        inner: Cursor<Vec<u8>>,
        left: usize,
    }

    impl Write for Failing {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            if buf.len() > self.left {
                return Err(io::Error::other("disk full"));
            }
            self.left -= buf.len();
            self.inner.write(buf)
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    impl Seek for Failing {
        fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
            self.inner.seek(pos)
        }
    }

    #[test]
    fn io_errors_are_returned_not_panicked() {
        for laz in [false, true] {
            let full = written(&cloud(2000), laz).len();
            for left in [0, 100, 300, full / 3, full - 1] {
                let out = Failing { inner: Cursor::new(Vec::new()), left };
                let e = write(&cloud(2000), laz, out).unwrap_err();
                assert!(matches!(&e, FormatError::Io(io) if io.to_string() == "disk full"), "laz {laz}, {left}: {e:?}");
            }
        }
    }
}
