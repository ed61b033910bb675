//! The LAS / LAZ reader (see the module documentation of [`super`]).

use super::fields::{
    colour_offset, record_class, record_colour, record_fields, record_flags, record_returns, RECORD_LEN,
};
use super::{is_laszip, las_error, malformed, FORMAT, MIN_HEADER};
use crate::cloud::{charge_cloud, Attribute, LasMetadata, LasVlr, PointCloud};
use crate::formats::FormatError;
use crate::las_fields::LasFields;
use crate::limits::Budget;
use std::io::Cursor;

/// Points per `las::Reader` call when decompressing LAZ: a header that overstates the count costs
/// at most one batch of memory before the data runs out.
const LAZ_BATCH: u64 = 65_536;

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
    // The las crate takes any id with a compression bit set, whatever its low bits say.
    let point_format = raw.point_data_record_format & 0x3f;
    if point_format > 10 {
        return Err(malformed(
            "header field point_data_record_format",
            format!("point format {point_format} (of id {}) does not exist", raw.point_data_record_format),
        ));
    }
    let record_len = usize::from(raw.point_data_record_length);
    if record_len < usize::from(format.len()) {
        return Err(malformed(
            "header field point_data_record_length",
            format!("{record_len} bytes, less than the {} of point format {}", format.len(), point_format),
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
    let colour_at = colour_offset(point_format);
    let carried = [Attribute::Intensity, Attribute::Classification, Attribute::Returns, Attribute::Flags];
    charge_cloud(budget, n, carried.into_iter().chain(colour_at.map(|_| Attribute::Colour)))?;
    // The bytes after the point format's own fields are extra bytes (an Extra Bytes VLR may say
    // what they are; they are kept either way).
    let extra_len = record_len - RECORD_LEN[usize::from(point_format)];
    budget.charge("LAS point fields", n, LasFields::bytes_per_point(point_format, extra_len))?;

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

    let shape = Shape { point_format, extra_len, colour_at };
    let Points { positions, intensity, classification, returns, flags, colour, fields } = if format.is_compressed {
        // The point data ends where the EVLRs start, or at the end of the file.
        let point_end = raw
            .evlr
            .and_then(|e| usize::try_from(e.start_of_first_evlr).ok())
            .filter(|&e| e > point_start && e <= bytes.len())
            .unwrap_or(bytes.len());
        read_laz_points(bytes, n, (point_start, point_end), record_len, shape, &vlrs, budget)?
    } else {
        read_las_points(bytes, n, point_start, record_len, shape, &raw)?
    };
    let las = LasMetadata {
        version: (version.major, version.minor),
        point_format,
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
        las_fields: Some(fields),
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

/// What a point format's records hold beyond x, y, z and intensity.
#[derive(Debug, Clone, Copy)]
struct Shape {
    point_format: u8,
    extra_len: usize,
    colour_at: Option<usize>,
}

/// Positions, intensities, classes, returns, classification flags, colours (empty when the
/// point format has none) and the other fields of the points read so far.
struct Points {
    positions: Vec<[f64; 3]>,
    intensity: Vec<f32>,
    classification: Vec<u8>,
    returns: Vec<[u8; 2]>,
    flags: Vec<u8>,
    colour: Vec<[u16; 3]>,
    fields: LasFields,
}

impl Points {
    fn with_capacity(n: usize, shape: Shape) -> Points {
        let mut fields = LasFields::new(shape.point_format, shape.extra_len);
        fields.reserve(n);
        Points {
            positions: Vec::with_capacity(n),
            intensity: Vec::with_capacity(n),
            classification: Vec::with_capacity(n),
            returns: Vec::with_capacity(n),
            flags: Vec::with_capacity(n),
            colour: Vec::with_capacity(if shape.colour_at.is_some() { n } else { 0 }),
            fields,
        }
    }

    /// Appends a point record's class, returns, flags, colour where it has one, and other fields
    /// (the same rules for uncompressed records and decompressed LAZ ones).
    fn push_attributes(&mut self, rec: &[u8], shape: Shape) {
        let extended = shape.point_format >= 6;
        self.classification.push(record_class(rec, extended));
        self.returns.push(record_returns(rec, extended));
        self.flags.push(record_flags(rec, extended));
        if let Some(at) = shape.colour_at {
            self.colour.push(record_colour(rec, at));
        }
        self.fields.push(&record_fields(rec, shape.point_format, shape.extra_len));
    }
}

/// Where a point record's red, green, blue (three u16) start in a point format, `None` for the
/// formats without colour (1, 4, 6, 9 and 0): after the GPS time in 3 and 5, after format 6's 30
fn read_las_points(
    bytes: &[u8],
    n: u64,
    point_start: usize,
    record_len: usize,
    shape: Shape,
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
    let mut points = Points::with_capacity(body.len() / record_len, shape);
    // `record_len` is at least the point format's own length (checked by `read`) plus the extra
    // bytes, so every offset is in bounds.
    for rec in body.chunks_exact(record_len) {
        let coord = |a: usize| {
            let k = 4 * a;
            scale[a] * f64::from(i32::from_le_bytes([rec[k], rec[k + 1], rec[k + 2], rec[k + 3]])) + offset[a]
        };
        points.positions.push([coord(0), coord(1), coord(2)]);
        points.intensity.push(f32::from(u16::from_le_bytes([rec[12], rec[13]])));
        points.push_attributes(rec, shape);
    }
    Ok(points)
}

/// Decompresses LAZ point data with `las::Reader`.
fn read_laz_points(
    bytes: &[u8],
    n: u64,
    (point_start, point_end): (usize, usize),
    record_len: usize,
    shape: Shape,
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
        let mut points = Points::with_capacity(cap, shape);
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
            for rec in batch.raw_bytes().chunks_exact(batch.record_len()) {
                points.push_attributes(rec, shape);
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
pub(super) fn contain_laz_panic<T>(f: impl FnOnce() -> T) -> Option<T> {
    let previous_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    std::panic::set_hook(previous_hook);
    result.ok()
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
