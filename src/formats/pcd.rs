//! PCD (Point Cloud Library) reader and writer.
//!
//! The reader accepts the header lines `VERSION FIELDS SIZE TYPE COUNT WIDTH HEIGHT VIEWPOINT
//! POINTS DATA` (`#` lines are comments; `COUNT` defaults to 1 per field and `POINTS` to
//! `WIDTH * HEIGHT`) and `DATA ascii`, `DATA binary` and `DATA binary_compressed` bodies. Field
//! types are `F` (size 4 or 8), `I` and `U` (size 1, 2, 4 or 8); binary values are little-endian,
//! as PCL writes them. Positions come from the fields `x`, `y`, `z` and the intensity from
//! `intensity`, `reflectance` or `i` (first found, in that order), the colour from `rgb` or
//! `rgba` (size 4: PCL packs 0x00RRGGBB into the bits of an f32 `rgb` or a u32 `rgba`; kept on
//! LAS's 16-bit scale, times 257); all of these must have `COUNT 1`. Other fields, and fields
//! with `COUNT` > 1 (descriptors, arrays ...), are skipped. `VIEWPOINT` is ignored: positions are returned as stored, in the sensor frame. Points
//! with NaN coordinates (PCL's "invalid" marker in organised clouds) are kept; the caller decides
//! whether to drop them.
//!
//! The writer writes `DATA binary` with `FIELDS x y z [intensity] [rgb]`, all `F 4` (`rgb`
//! packed as PCL does, alpha 255, 8 bits a channel: 8-bit colours exactly, LAS colours that never
//! exceed 255 as they are, others by their high byte). PCD tools expect
//! f32 coordinates, so georeferenced positions (UTM values near 1e6 m) lose precision, to about
//! 6 cm at 1e6 m; use PLY or LAS to keep them exactly.

use super::FormatError;
use crate::cloud::{Attribute, PointCloud};
use crate::limits::Budget;
use std::io::Write;

const FORMAT: &str = "PCD";

fn malformed(at: impl Into<String>, what: impl Into<String>) -> FormatError {
    FormatError::malformed(FORMAT, at, what)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Type {
    F,
    I,
    U,
}

#[derive(Debug)]
struct Field {
    name: String,
    ty: Type,
    size: usize,
    count: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Data {
    Ascii,
    Binary,
    BinaryCompressed,
}

#[derive(Debug)]
struct Header {
    fields: Vec<Field>,
    /// Bytes of one point: the sum of SIZE * COUNT.
    record_size: usize,
    points: u64,
    data: Data,
    /// Offset of the first body byte, just after the `DATA` line.
    body_start: usize,
    /// 1-based line number of the first body line.
    body_line: usize,
}

/// Where x, y, z, the intensity and the colour sit in a record: field indices into
/// `Header::fields`.
struct Layout {
    xyz: [usize; 3],
    intensity: Option<usize>,
    /// `rgb` or `rgba`: 0x00RRGGBB (0xAARRGGBB) packed in a u32, or in the bits of an f32 (PCL's
    /// `PointXYZRGB`).
    colour: Option<usize>,
}

/// The red, green, blue of a packed PCD colour (see [`Layout::colour`]), on LAS's scale (times
/// 257). Read as bits, never through a float: PCL sets the alpha byte to 255, which makes the
/// f32 a NaN whose payload a float conversion may change.
fn unpack_colour(bits: u32) -> [u16; 3] {
    [bits >> 16, bits >> 8, bits].map(|c| (c & 255) as u16 * 257)
}

fn parse_header(bytes: &[u8]) -> Result<Header, FormatError> {
    let mut names: Option<Vec<String>> = None;
    let mut sizes: Option<Vec<usize>> = None;
    let mut types: Option<Vec<Type>> = None;
    let mut counts: Option<Vec<usize>> = None;
    let mut width: Option<u64> = None;
    let mut height: Option<u64> = None;
    let mut points: Option<u64> = None;
    for (n, raw, next) in super::lines(bytes, 0, 1) {
        let at = || format!("line {n}");
        let text = String::from_utf8_lossy(raw);
        let mut words = text.split_ascii_whitespace();
        let Some(key) = words.next() else { continue };
        if key.starts_with('#') {
            continue;
        }
        let values: Vec<&str> = words.collect();
        let field_at = || format!("header field {key}");
        let number = |v: &str| {
            v.parse::<u64>().map_err(|_| malformed(field_at(), format!("`{v}` is not a non-negative integer")))
        };
        let single = || match values.as_slice() {
            [v] => number(v),
            _ => Err(malformed(field_at(), format!("expected one value, found {}", values.len()))),
        };
        match key {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" => names = Some(values.iter().map(|v| v.to_string()).collect()),
            "SIZE" => {
                let v = values.iter().map(|v| number(v)).collect::<Result<Vec<u64>, _>>()?;
                if let Some(bad) = v.iter().find(|s| ![1, 2, 4, 8].contains(*s)) {
                    return Err(malformed(field_at(), format!("size {bad} is not 1, 2, 4 or 8")));
                }
                sizes = Some(v.into_iter().map(|s| s as usize).collect());
            }
            "TYPE" => {
                let v = values.iter().map(|v| match *v {
                    "F" => Ok(Type::F),
                    "I" => Ok(Type::I),
                    "U" => Ok(Type::U),
                    other => Err(malformed(field_at(), format!("type `{other}` is not F, I or U"))),
                });
                types = Some(v.collect::<Result<_, _>>()?);
            }
            "COUNT" => {
                let v = values.iter().map(|v| number(v)).collect::<Result<Vec<u64>, _>>()?;
                // A point holds its values, so no count exceeds the file size.
                if let Some(bad) = v.iter().find(|&&c| c == 0 || c > bytes.len() as u64) {
                    return Err(malformed(field_at(), format!("count {bad} is out of range")));
                }
                counts = Some(v.into_iter().map(|c| c as usize).collect());
            }
            "WIDTH" => width = Some(single()?),
            "HEIGHT" => height = Some(single()?),
            "POINTS" => points = Some(single()?),
            "DATA" => {
                let data = match values.as_slice() {
                    ["ascii"] => Data::Ascii,
                    ["binary"] => Data::Binary,
                    ["binary_compressed"] => Data::BinaryCompressed,
                    _ => {
                        return Err(malformed(
                            field_at(),
                            format!("`{}` is not ascii, binary or binary_compressed", values.join(" ")),
                        ))
                    }
                };
                let names = names.ok_or_else(|| malformed("header field FIELDS", "missing"))?;
                let sizes = sizes.ok_or_else(|| malformed("header field SIZE", "missing"))?;
                let types = types.ok_or_else(|| malformed("header field TYPE", "missing"))?;
                let counts = counts.unwrap_or_else(|| vec![1; names.len()]);
                for (key, len) in [("SIZE", sizes.len()), ("TYPE", types.len()), ("COUNT", counts.len())] {
                    if len != names.len() {
                        return Err(malformed(
                            format!("header field {key}"),
                            format!("{len} values for {} FIELDS", names.len()),
                        ));
                    }
                }
                let mut fields = Vec::with_capacity(names.len());
                for (((name, size), ty), count) in names.into_iter().zip(sizes).zip(types).zip(counts) {
                    if ty == Type::F && size != 4 && size != 8 {
                        return Err(FormatError::Unsupported {
                            format: FORMAT,
                            what: format!("field {name} is a float of size {size} (only 4 and 8 are read)"),
                        });
                    }
                    fields.push(Field { name, ty, size, count });
                }
                let record_size = fields
                    .iter()
                    .try_fold(0usize, |acc, f| acc.checked_add(f.size.checked_mul(f.count)?))
                    .ok_or_else(|| malformed("header field COUNT", "the point size overflows"))?;
                let points = match (points, width, height) {
                    (Some(p), _, _) => p,
                    (None, Some(w), Some(h)) => {
                        w.checked_mul(h).ok_or_else(|| malformed("header field WIDTH", "WIDTH * HEIGHT overflows"))?
                    }
                    (None, Some(w), None) => w,
                    _ => return Err(malformed("header field POINTS", "missing, and no WIDTH to infer it from")),
                };
                return Ok(Header { fields, record_size, points, data, body_start: next, body_line: n + 1 });
            }
            other => return Err(malformed(at(), format!("unknown header line `{other}`"))),
        }
    }
    Err(malformed(format!("byte {}", bytes.len()), "file ends before the `DATA` line"))
}

impl Header {
    fn layout(&self) -> Result<Layout, FormatError> {
        let find = |name: &str| self.fields.iter().position(|f| f.count == 1 && f.name == name);
        let axis = |name: &str| {
            find(name).ok_or_else(|| malformed("header field FIELDS", format!("no field `{name}` with COUNT 1")))
        };
        Ok(Layout {
            xyz: [axis("x")?, axis("y")?, axis("z")?],
            intensity: ["intensity", "reflectance", "i"].into_iter().find_map(find),
            colour: ["rgb", "rgba"].into_iter().find_map(find).filter(|&f| self.fields[f].size == 4),
        })
    }
}

/// Decodes a little-endian value of `ty`/`size` at `bytes[at..]`; `None` when out of bounds.
fn decode(bytes: &[u8], at: usize, ty: Type, size: usize) -> Option<f64> {
    fn get<const N: usize>(bytes: &[u8], at: usize) -> Option<[u8; N]> {
        bytes.get(at..at.checked_add(N)?)?.try_into().ok()
    }
    Some(match (ty, size) {
        (Type::F, 4) => f64::from(f32::from_le_bytes(get(bytes, at)?)),
        (Type::F, 8) => f64::from_le_bytes(get(bytes, at)?),
        (Type::I, 1) => f64::from(i8::from_le_bytes(get(bytes, at)?)),
        (Type::I, 2) => f64::from(i16::from_le_bytes(get(bytes, at)?)),
        (Type::I, 4) => f64::from(i32::from_le_bytes(get(bytes, at)?)),
        (Type::I, 8) => i64::from_le_bytes(get(bytes, at)?) as f64,
        (Type::U, 1) => f64::from(u8::from_le_bytes(get(bytes, at)?)),
        (Type::U, 2) => f64::from(u16::from_le_bytes(get(bytes, at)?)),
        (Type::U, 4) => f64::from(u32::from_le_bytes(get(bytes, at)?)),
        (Type::U, 8) => u64::from_le_bytes(get(bytes, at)?) as f64,
        // `parse_header` admits only these combinations.
        _ => return None,
    })
}

/// Reads a PCD file (see the module documentation for what is accepted).
pub fn read(bytes: &[u8], budget: &Budget) -> Result<PointCloud, FormatError> {
    let header = parse_header(bytes)?;
    let layout = header.layout()?;
    match header.data {
        Data::Ascii => read_ascii(bytes, &header, &layout, budget),
        Data::Binary => {
            let body = &bytes[header.body_start..];
            let record = header.record_size;
            check_body(header.points, record, body.len(), header.body_start)?;
            // Field `f` of point `i` sits at `i * record + offset[f]`.
            let offsets = field_offsets(&header.fields, |f| f.size * f.count);
            decode_points(body, &header, &layout, budget, |f, i| i * record + offsets[f])
        }
        Data::BinaryCompressed => {
            let data = decompress_body(bytes, &header, budget)?;
            // Columns: field `f` of all points is stored contiguously from `points * offset[f]`.
            let points = header.points as usize;
            let offsets = field_offsets(&header.fields, |f| f.size * f.count * points);
            decode_points(&data, &header, &layout, budget, |f, i| offsets[f] + i * header.fields[f].size)
        }
    }
}

/// Running sums of `len(field)`: the start of each field.
fn field_offsets(fields: &[Field], len: impl Fn(&Field) -> usize) -> Vec<usize> {
    fields
        .iter()
        .scan(0usize, |acc, f| {
            let start = *acc;
            *acc += len(f);
            Some(start)
        })
        .collect()
}

/// Fails unless `points` records of `record` bytes fit in the `available` bytes after the header.
fn check_body(points: u64, record: usize, available: usize, body_start: usize) -> Result<(), FormatError> {
    if points.checked_mul(record as u64).is_some_and(|need| need <= available as u64) {
        return Ok(());
    }
    Err(malformed(
        format!("byte {}", body_start + available),
        format!(
            "binary data ends early: POINTS {points} needs {record} bytes per point, but only {available} \
             bytes follow the header (room for {} points)",
            available / record.max(1)
        ),
    ))
}

/// Decodes `header.points` points whose field `f` of point `i` lies at `offset(f, i)` in `data`;
/// the caller has checked that every offset is in bounds.
fn decode_points(
    data: &[u8],
    header: &Header,
    layout: &Layout,
    budget: &Budget,
    offset: impl Fn(usize, usize) -> usize,
) -> Result<PointCloud, FormatError> {
    let (mut cloud, n) = new_cloud(header.points, layout, budget)?;
    let value = |f: usize, i: usize| {
        let field = &header.fields[f];
        decode(data, offset(f, i), field.ty, field.size)
            .ok_or_else(|| malformed("header", format!("field {} of point {i} lies outside the data", field.name)))
    };
    for i in 0..n {
        let [fx, fy, fz] = layout.xyz;
        cloud.positions.push([value(fx, i)?, value(fy, i)?, value(fz, i)?]);
        if let (Some(f), Some(int)) = (layout.intensity, &mut cloud.intensity) {
            int.push(value(f, i)? as f32);
        }
        if let (Some(f), Some(colour)) = (layout.colour, &mut cloud.colour) {
            let at = offset(f, i);
            let bits = data.get(at..at + 4).and_then(|b| b.try_into().ok()).map(u32::from_le_bytes);
            let bits =
                bits.ok_or_else(|| malformed("header", format!("field rgb of point {i} lies outside the data")))?;
            colour.push(unpack_colour(bits));
        }
    }
    Ok(cloud)
}

/// Charges the budget for `points` points and returns the empty cloud to fill and the count as a
/// `usize`. Callers have checked `points` against the body size, so the reservation is bounded by
/// the file size.
fn new_cloud(points: u64, layout: &Layout, budget: &Budget) -> Result<(PointCloud, usize), FormatError> {
    let carried = [(Attribute::Intensity, layout.intensity.is_some()), (Attribute::Colour, layout.colour.is_some())];
    crate::cloud::charge_cloud(budget, points, carried.iter().filter(|c| c.1).map(|c| c.0))?;
    let n = usize::try_from(points).map_err(|_| malformed("header field POINTS", "does not fit in memory"))?;
    let cloud = PointCloud {
        positions: Vec::with_capacity(n),
        intensity: layout.intensity.map(|_| Vec::with_capacity(n)),
        las: None,
        las_fields: None,
        classification: None,
        returns: None,
        flags: None,
        colour: layout.colour.map(|_| Vec::with_capacity(n)),
    };
    Ok((cloud, n))
}

fn read_ascii(bytes: &[u8], header: &Header, layout: &Layout, budget: &Budget) -> Result<PointCloud, FormatError> {
    let tokens_per_point: usize = header.fields.iter().map(|f| f.count).sum();
    // Each point is a line of `tokens_per_point` values of at least one character plus a
    // separator: a POINTS value that cannot fit fails before anything is allocated.
    let available = bytes.len() - header.body_start + 1;
    if header.points.checked_mul(2 * tokens_per_point as u64).is_none_or(|need| need > available as u64) {
        return Err(malformed(
            format!("byte {}", bytes.len()),
            format!(
                "ascii data ends early: POINTS {} cannot fit in the {} bytes after the header \
                 ({tokens_per_point} values per point)",
                header.points,
                available - 1
            ),
        ));
    }
    // Token index of each wanted field within a line.
    let token_of = field_offsets(&header.fields, |f| f.count);
    let (mut cloud, _) = new_cloud(header.points, layout, budget)?;
    let mut body =
        super::lines(bytes, header.body_start, header.body_line).filter(|(_, l, _)| !l.trim_ascii().is_empty());
    for i in 0..header.points {
        let (n, line, _) = body.next().ok_or_else(|| {
            malformed(
                format!("byte {}", bytes.len()),
                format!("file ends after {i} of POINTS {} ascii points", header.points),
            )
        })?;
        let at = || format!("line {n}");
        let text = std::str::from_utf8(line).map_err(|_| malformed(at(), "point line is not text"))?;
        let tokens: Vec<&str> = text.split_ascii_whitespace().collect();
        if tokens.len() != tokens_per_point {
            return Err(malformed(at(), format!("{} values, expected {tokens_per_point}", tokens.len())));
        }
        let value = |f: usize| {
            let tok = tokens[token_of[f]];
            tok.parse::<f64>()
                .map_err(|_| malformed(at(), format!("`{tok}` is not a number (field {})", header.fields[f].name)))
        };
        let [fx, fy, fz] = layout.xyz;
        cloud.positions.push([value(fx)?, value(fy)?, value(fz)?]);
        if let (Some(f), Some(int)) = (layout.intensity, &mut cloud.intensity) {
            int.push(value(f)? as f32);
        }
        if let (Some(f), Some(colour)) = (layout.colour, &mut cloud.colour) {
            // Writers print an f32 `rgb` as the integer of its bits (PCL) or as the float: an
            // integer token is the bits, any other the float.
            let tok = tokens[token_of[f]];
            let bits = tok.parse::<u32>().ok().or_else(|| tok.parse::<f32>().ok().map(f32::to_bits));
            let bits = bits.ok_or_else(|| malformed(at(), format!("`{tok}` is not a packed colour (field rgb)")))?;
            colour.push(unpack_colour(bits));
        }
    }
    Ok(cloud)
}

/// Reads the `binary_compressed` body: u32 compressed size, u32 uncompressed size (little
/// endian), then LZF data that expands to the field columns.
fn decompress_body(bytes: &[u8], header: &Header, budget: &Budget) -> Result<Vec<u8>, FormatError> {
    let start = header.body_start;
    let word = |at: usize| {
        bytes
            .get(at..at + 4)
            .and_then(|b| b.try_into().ok())
            .map(u32::from_le_bytes)
            .ok_or_else(|| malformed(format!("byte {at}"), "file ends inside the compressed-data sizes"))
    };
    let compressed_len = word(start)? as usize;
    let uncompressed_len = word(start + 4)? as usize;
    let record = header.record_size;
    if header.points.checked_mul(record as u64) != Some(uncompressed_len as u64) {
        return Err(malformed(
            format!("byte {}", start + 4),
            format!(
                "uncompressed size {uncompressed_len} is not POINTS {} times the {record}-byte point size",
                header.points
            ),
        ));
    }
    let data_start = start + 8;
    let compressed = bytes.get(data_start..).and_then(|b| b.get(..compressed_len)).ok_or_else(|| {
        malformed(
            format!("byte {}", bytes.len()),
            format!(
                "compressed data ends early: {} of {compressed_len} bytes present, for POINTS {}",
                bytes.len().saturating_sub(data_start),
                header.points
            ),
        )
    })?;
    budget.charge("PCD decompressed data", uncompressed_len as u64, 1)?;
    lzf_decompress(compressed, uncompressed_len)
        .map_err(|(at, what)| malformed(format!("byte {}", data_start + at), what))
}

/// LZF decompression (the liblzf format PCL uses): a control byte below 32 starts a run of
/// `ctrl + 1` literal bytes; otherwise its top 3 bits are a match length (7 means "add the next
/// byte") and the low 5 bits with the next byte a back-reference distance. The output must come to
/// exactly `expected` bytes. Errors carry the offset in `input` and a description.
fn lzf_decompress(input: &[u8], expected: usize) -> Result<Vec<u8>, (usize, String)> {
    let mut out = Vec::with_capacity(expected);
    let mut ip = 0;
    let overflow = |at: usize| (at, format!("LZF data expands past the stated {expected} bytes"));
    let truncated = |at: usize| (at, "LZF data ends inside a control sequence".to_string());
    while let Some(&ctrl) = input.get(ip) {
        let at = ip;
        ip += 1;
        if ctrl < 32 {
            let len = usize::from(ctrl) + 1;
            let literal = input.get(ip..ip + len).ok_or_else(|| truncated(at))?;
            if out.len() + len > expected {
                return Err(overflow(at));
            }
            out.extend_from_slice(literal);
            ip += len;
        } else {
            let mut len = usize::from(ctrl >> 5);
            if len == 7 {
                len += usize::from(*input.get(ip).ok_or_else(|| truncated(at))?);
                ip += 1;
            }
            len += 2;
            let low = usize::from(*input.get(ip).ok_or_else(|| truncated(at))?);
            ip += 1;
            let distance = (usize::from(ctrl & 0x1f) << 8) + low + 1;
            let from = out.len().checked_sub(distance).ok_or_else(|| {
                (at, format!("LZF back-reference {distance} bytes back, before the start of the output"))
            })?;
            if out.len() + len > expected {
                return Err(overflow(at));
            }
            // The source may overlap the bytes being written (a run), so copy byte by byte.
            for k in from..from + len {
                out.push(out[k]);
            }
        }
    }
    if out.len() != expected {
        return Err((input.len(), format!("LZF data expands to {} bytes, expected {expected}", out.len())));
    }
    Ok(out)
}

/// Writes `cloud` as binary PCD with f32 `x y z` and, when present, f32 `intensity` and PCL's
/// packed f32 `rgb` (8 bits a channel, by [`super::EightBit`]; see the module documentation on
/// precision: [`super::float32_error`] says what float32 costs a cloud, and `pct-dec` warns of
/// it). No offset is subtracted: `VIEWPOINT` is the sensor's pose, which PCL and its viewers do
/// not add to the points, so shifted points would be misplaced in every other tool.
pub fn write<W: Write>(cloud: &PointCloud, out: W) -> Result<(), FormatError> {
    let intensity = super::intensity_for_write(cloud)?;
    let colour = super::colour_for_write(cloud)?;
    let mut out = std::io::BufWriter::new(out);
    let (mut fields, mut size, mut ty, mut count) =
        (String::from("x y z"), "4 4 4".to_owned(), "F F F".to_owned(), "1 1 1".to_owned());
    for (present, name) in [(intensity.is_some(), "intensity"), (colour.is_some(), "rgb")] {
        if present {
            fields += &format!(" {name}");
            size += " 4";
            ty += " F";
            count += " 1";
        }
    }
    let n = cloud.len();
    write!(
        out,
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {ty}\n\
         COUNT {count}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
    )?;
    let mut intensity = intensity.map(|v| v.iter().copied());
    let eight = colour.map_or(super::EightBit::Exact, super::EightBit::of);
    let mut colour = colour.map(|v| v.iter().copied());
    for p in &cloud.positions {
        for c in p {
            out.write_all(&(*c as f32).to_le_bytes())?;
        }
        if let Some(i) = intensity.as_mut().and_then(Iterator::next) {
            out.write_all(&i.to_le_bytes())?;
        }
        if let Some(c) = colour.as_mut().and_then(Iterator::next) {
            // Alpha 255, as PCL's `PointXYZRGB` has it.
            let [r, g, b] = c.map(|v| u32::from(eight.apply(v)));
            let packed = 0xff00_0000 | r << 16 | g << 8 | b;
            out.write_all(&packed.to_le_bytes())?;
        }
    }
    out.flush()?;
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;
    use crate::limits::Limits;

    fn budget() -> Budget {
        Budget::new(Limits::fuzzing())
    }

    fn at(e: FormatError) -> String {
        match e {
            FormatError::Malformed { at, what, .. } => format!("{at}: {what}"),
            other => panic!("expected Malformed, got {other:?}"),
        }
    }

    fn header(fields: &str, size: &str, ty: &str, count: &str, points: usize, data: &str) -> String {
        format!(
            "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {ty}\n\
             COUNT {count}\nWIDTH {points}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA {data}\n"
        )
    }

    /// LZF with literal runs only (valid, if not small).
    fn lzf_literals(data: &[u8]) -> Vec<u8> {
        data.chunks(32).flat_map(|c| std::iter::once(c.len() as u8 - 1).chain(c.iter().copied())).collect()
    }

    #[test]
    fn lzf_back_references_and_errors() {
        // "abc", then 6 bytes from 3 back (overlapping), then 19 bytes from 1 back (long form).
        let out = lzf_decompress(&[2, b'a', b'b', b'c', 0x80, 2, 0xE0, 10, 0], 28).unwrap();
        assert_eq!(out, b"abcabcabcccccccccccccccccccc");
        assert_eq!(lzf_decompress(&[0x80, 0], 2).unwrap_err().0, 0, "reference before the start");
        assert!(lzf_decompress(&[3, 1, 2], 4).is_err(), "literal run cut short");
        assert!(lzf_decompress(&[2, 1, 2, 3], 2).is_err(), "more than stated");
        assert!(lzf_decompress(&[2, 1, 2, 3], 4).is_err(), "less than stated");
        assert!(lzf_decompress(&[0, 1, 0xE0], 40).is_err(), "long match cut short");
    }

    #[test]
    fn ascii_with_skipped_fields_and_nan() {
        let mut file = header("x y z normal intensity", "4 4 4 4 1", "F F F F U", "1 1 1 3 1", 3, "ascii");
        file.push_str("1 2 3 0 0 1 7\n\nnan nan nan 0 0 0 0\n-1.5 2.25e3 0.1 1 1 1 255\n");
        let cloud = read(file.as_bytes(), &budget()).unwrap();
        assert_eq!(cloud.positions[0], [1.0, 2.0, 3.0]);
        assert!(cloud.positions[1].iter().all(|c| c.is_nan()), "NaN points are kept");
        assert_eq!(cloud.positions[2], [-1.5, 2250.0, 0.1]);
        assert_eq!(cloud.intensity, Some(vec![7.0, 0.0, 255.0]));
    }

    /// Two points with fields `x` F8, `pad` U2 COUNT 2, `y` I2, `z` F4, `i` U1.
    const FIELDS: [&str; 4] = ["x pad y z i", "8 2 2 4 1", "F U I F U", "1 2 1 1 1"];
    const XS: [f64; 2] = [1.5, f64::NAN];
    const YS: [i16; 2] = [-7, 300];
    const ZS: [f32; 2] = [0.25, -2.0];
    const IS: [u8; 2] = [9, 200];

    fn check(cloud: &PointCloud) {
        assert_eq!(cloud.positions[0], [1.5, -7.0, 0.25]);
        assert!(cloud.positions[1][0].is_nan());
        assert_eq!(cloud.positions[1][1..], [300.0, -2.0]);
        assert_eq!(cloud.intensity, Some(vec![9.0, 200.0]));
    }

    #[test]
    fn binary_mixed_types() {
        let [f, s, t, c] = FIELDS;
        let mut file = header(f, s, t, c, 2, "binary").into_bytes();
        for k in 0..2 {
            file.extend_from_slice(&XS[k].to_le_bytes());
            file.extend_from_slice(&[0xAA; 4]);
            file.extend_from_slice(&YS[k].to_le_bytes());
            file.extend_from_slice(&ZS[k].to_le_bytes());
            file.push(IS[k]);
        }
        check(&read(&file, &budget()).unwrap());
        // Every cut is an error naming where the data ends and the POINTS expected.
        for len in 0..file.len() {
            assert!(read(&file[..len], &budget()).is_err(), "cut at {len}");
        }
        let e = at(read(&file[..file.len() - 1], &budget()).unwrap_err());
        assert!(e.starts_with(&format!("byte {}", file.len() - 1)) && e.contains("POINTS 2"), "{e}");
    }

    #[test]
    fn binary_compressed_columns() {
        let [f, s, t, c] = FIELDS;
        let mut columns = Vec::new();
        XS.iter().for_each(|x| columns.extend_from_slice(&x.to_le_bytes()));
        columns.extend_from_slice(&[0xAA; 8]);
        YS.iter().for_each(|y| columns.extend_from_slice(&y.to_le_bytes()));
        ZS.iter().for_each(|z| columns.extend_from_slice(&z.to_le_bytes()));
        columns.extend_from_slice(&IS);
        let lzf = lzf_literals(&columns);
        let mut file = header(f, s, t, c, 2, "binary_compressed").into_bytes();
        file.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
        file.extend_from_slice(&(columns.len() as u32).to_le_bytes());
        file.extend_from_slice(&lzf);
        check(&read(&file, &budget()).unwrap());
        for len in 0..file.len() {
            assert!(read(&file[..len], &budget()).is_err(), "cut at {len}");
        }
        // An uncompressed size that disagrees with POINTS is refused before decompressing.
        let sizes_at = file.len() - lzf.len() - 4;
        let mut wrong = file.clone();
        wrong[sizes_at..sizes_at + 4].copy_from_slice(&1000u32.to_le_bytes());
        assert!(at(read(&wrong, &budget()).unwrap_err()).contains("uncompressed size 1000"));
    }

    #[test]
    fn huge_counts_fail_before_allocating() {
        let b = budget();
        for data in ["ascii", "binary"] {
            let mut file = header("x y z", "4 4 4", "F F F", "1 1 1", 4_000_000_000, data).into_bytes();
            file.extend_from_slice(&[b'0'; 100]);
            let e = at(read(&file, &b).unwrap_err());
            assert!(e.contains("4000000000"), "{e}");
        }
        // A compressed body claiming 4 GiB when decompressed (consistent with POINTS) hits the budget.
        let points = u32::MAX / 12;
        let mut file = header("x y z", "4 4 4", "F F F", "1 1 1", points as usize, "binary_compressed").into_bytes();
        file.extend_from_slice(&1u32.to_le_bytes());
        file.extend_from_slice(&(points * 12).to_le_bytes());
        file.push(0);
        assert!(matches!(read(&file, &b), Err(FormatError::Limit(_))));
        assert_eq!(b.used(), 0, "nothing charged, nothing allocated");
    }

    #[test]
    fn header_errors_name_the_field() {
        let cases = [
            (header("x y", "4 4", "F F", "1 1", 1, "ascii") + "1 2\n", "header field FIELDS: no field `z`"),
            (header("x y z", "4 4", "F F F", "1 1 1", 1, "ascii"), "header field SIZE"),
            (header("x y z", "4 4 3", "F F F", "1 1 1", 1, "ascii"), "header field SIZE"),
            (header("x y z", "4 4 4", "F F X", "1 1 1", 1, "ascii"), "header field TYPE"),
            (header("x y z", "4 4 4", "F F F", "1 1 0", 1, "ascii"), "header field COUNT"),
            (header("x y z", "4 4 4", "F F F", "1 1 1", 1, "lzma"), "header field DATA"),
            (header("x y z", "4 4 4", "F F F", "1 1 2", 1, "ascii"), "header field FIELDS: no field `z`"),
            ("VERSION 0.7\nFIELDS x y z\nBOGUS 1\n".to_string(), "line 3"),
            ("VERSION 0.7\nFIELDS x y z\n".to_string(), "byte 25"),
        ];
        for (text, want) in cases {
            let e = at(read(text.as_bytes(), &budget()).unwrap_err());
            assert!(e.starts_with(want), "{text:?}: {e}");
        }
        let half = header("x y z", "2 4 4", "F F F", "1 1 1", 1, "ascii");
        assert!(matches!(read(half.as_bytes(), &budget()), Err(FormatError::Unsupported { .. })));
    }

    #[test]
    fn ascii_errors_name_the_line() {
        let head = header("x y z", "4 4 4", "F F F", "1 1 1", 2, "ascii");
        let line = head.lines().count() + 2;
        for (body, want) in [
            ("1 2 3\n1 2 q\n", format!("line {line}: `q` is not a number")),
            ("1 2 3\n1 2  \n", format!("line {line}: 2 values, expected 3")),
            ("1 2 3\n\n\n\n\n\n", "file ends after 1 of POINTS 2".to_string()),
        ] {
            let e = at(read(format!("{head}{body}").as_bytes(), &budget()).unwrap_err());
            assert!(e.contains(&want), "{body:?}: {e}");
        }
    }

    #[test]
    fn packed_colours_are_read_as_bits_in_every_encoding() {
        // PCL's PointXYZRGB: alpha 255, so the f32 is a NaN; red below 128 makes it a signalling
        // one, which a float conversion would quieten (changing red's top bit).
        let packed = [0xff10_2030u32, 0xff80_ff00, 0x0001_0203];
        let want: Vec<[u16; 3]> =
            vec![[0x10 * 257, 0x20 * 257, 0x30 * 257], [0x80 * 257, 0xff * 257, 0], [257, 2 * 257, 3 * 257]];
        let mut binary = header("x y z rgb", "4 4 4 4", "F F F F", "1 1 1 1", 3, "binary").into_bytes();
        for (i, p) in packed.iter().enumerate() {
            for c in [i as f32, 0.0, 1.0] {
                binary.extend_from_slice(&c.to_le_bytes());
            }
            binary.extend_from_slice(&p.to_le_bytes());
        }
        assert_eq!(read(&binary, &budget()).unwrap().colour, Some(want.clone()));
        // `rgba` as a u32 column, compressed.
        let mut columns = Vec::new();
        for axis in 0..3 {
            (0..3).for_each(|i| columns.extend_from_slice(&((i * axis) as f32).to_le_bytes()));
        }
        packed.iter().for_each(|p| columns.extend_from_slice(&p.to_le_bytes()));
        let lzf = lzf_literals(&columns);
        let mut compressed = header("x y z rgba", "4 4 4 4", "F F F U", "1 1 1 1", 3, "binary_compressed").into_bytes();
        compressed.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
        compressed.extend_from_slice(&(columns.len() as u32).to_le_bytes());
        compressed.extend_from_slice(&lzf);
        assert_eq!(read(&compressed, &budget()).unwrap().colour, Some(want.clone()));
        // Ascii: PCL prints the bits as an integer; a float token is the float's bits.
        let small = f32::from_bits(0x0001_0203);
        let ascii = format!(
            "{}0 0 0 {}\n1 0 0 {}\n2 0 0 {small:e}\n",
            header("x y z rgb", "4 4 4 4", "F F F F", "1 1 1 1", 3, "ascii"),
            packed[0],
            packed[1]
        );
        assert_eq!(read(ascii.as_bytes(), &budget()).unwrap().colour, Some(want));
        let bad = header("x y z rgb", "4 4 4 4", "F F F F", "1 1 1 1", 1, "ascii") + "0 0 0 red\n";
        assert!(at(read(bad.as_bytes(), &budget()).unwrap_err()).contains("`red` is not a packed colour (field rgb)"));
    }

    #[test]
    fn colours_are_written_with_8_bits_a_channel() {
        let positions = vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]];
        for (colour, want) in [
            // 8-bit sources exactly, 8-bit values in LAS's 16-bit fields as they are, others by
            // their high byte.
            (vec![[257, 0, 65535], [257 * 7, 257 * 128, 257 * 254]], vec![[1, 0, 255], [7, 128, 254]]),
            (vec![[1, 0, 255], [7, 128, 254]], vec![[1, 0, 255], [7, 128, 254]]),
            (vec![[256, 0, 65535], [7 * 256 + 100, 40000, 254 * 256]], vec![[1, 0, 255], [7, 156, 254]]),
        ] {
            let cloud = PointCloud { positions: positions.clone(), colour: Some(colour), ..PointCloud::default() };
            let mut out = Vec::new();
            write(&cloud, &mut out).unwrap();
            assert!(String::from_utf8_lossy(&out).contains("FIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\n"));
            let back = read(&out, &budget()).unwrap().colour.unwrap();
            assert_eq!(back, want.iter().map(|c| c.map(|v: u16| v * 257)).collect::<Vec<_>>());
        }
    }

    #[test]
    fn points_defaults_to_width_times_height() {
        let file = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 1\nDATA ascii\n1 2 3\n4 5 6\n";
        assert_eq!(read(file.as_bytes(), &budget()).unwrap().positions, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
    }

    #[test]
    fn write_round_trip_and_header() {
        let cloud = PointCloud {
            positions: vec![[1.5, -2.0, 1e6 + 0.03], [f64::NAN, 0.0, 0.0]],
            intensity: Some(vec![3.0, 0.5]),
            ..PointCloud::default()
        };
        let mut out = Vec::new();
        write(&cloud, &mut out).unwrap();
        assert!(String::from_utf8_lossy(&out).contains("FIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\n"));
        let back = read(&out, &budget()).unwrap();
        assert_eq!(back.positions[0], [1.5, -2.0, f64::from((1e6 + 0.03) as f32)], "f32 precision");
        assert!(back.positions[1][0].is_nan());
        assert_eq!(back.intensity, cloud.intensity);
        let plain = PointCloud { intensity: None, ..cloud };
        let mut out = Vec::new();
        write(&plain, &mut out).unwrap();
        assert_eq!(read(&out, &budget()).unwrap().intensity, None);
    }

    #[test]
    fn mutated_files_never_panic() {
        let [f, s, t, c] = FIELDS;
        let mut compressed = header(f, s, t, c, 2, "binary_compressed").into_bytes();
        let lzf = [2, b'a', b'b', b'c', 0x80, 2, 0xE0, 10, 0, 9, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10];
        compressed.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
        compressed.extend_from_slice(&38u32.to_le_bytes());
        compressed.extend_from_slice(&lzf);
        let mut ascii = header("x y z intensity", "4 4 4 4", "F F F F", "1 1 1 1", 2, "ascii").into_bytes();
        ascii.extend_from_slice(b"1 2 3 4\n5 6 7 8\n");
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        for file in [compressed, ascii] {
            for _ in 0..3000 {
                let mut f = file.clone();
                crate::formats::mutate(&mut f, &mut seed, 4);
                let _ = read(&f, &budget());
            }
        }
    }
}
