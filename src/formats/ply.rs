//! PLY (Stanford polygon file format) reader and writer.
//!
//! The reader accepts `format ascii 1.0`, `binary_little_endian 1.0` and `binary_big_endian 1.0`
//! files with a `vertex` element holding scalar properties `x`, `y` and `z` of any PLY scalar type
//! (`char uchar short ushort int uint float double` or their `int8 .. float64` aliases). The
//! intensity comes from the first scalar vertex property named `intensity`, `reflectance` or
//! `scalar_intensity` (case-insensitive; CloudCompare writes `scalar_Intensity`), and the
//! classification from the first named `classification`, `class` or `scalar_classification`
//! (PDAL writes `classification`), whose values must be whole numbers 0..=255, and LAS returns
//! from `return_number` and `number_of_returns` (or `ReturnNumber`, `NumberOfReturns`; both
//! needed), whole numbers 0..=15, and colours from `red`, `green` and `blue` (or `r`, `g`, `b`;
//! all three needed): 8-bit types (`uchar`, `char`) hold 0..=255, kept times 257 on LAS's 16-bit
//! scale, other types 0..=65535, as they are. Every other
//! property, list properties included, and every other element (faces, range grids, ...) is
//! skipped rather than rejected. `comment` and `obj_info` lines are ignored. Nothing after the
//! vertex element is read, so a file whose trailing elements are damaged still yields its points.
//!
//! The writer writes a `vertex` element with `double x, y, z` (positions are f64 and may be UTM
//! coordinates near 1e6 m, where f32 would lose centimetres), `float intensity`, `uchar
//! classification`, `uchar return_number, number_of_returns` and `uchar` (8-bit) or `ushort`
//! `red, green, blue` when the cloud has them.

use super::{FormatError, PlyEncoding};
use crate::cloud::{Attribute, PointCloud};
use crate::limits::Budget;
use std::io::Write;

const FORMAT: &str = "PLY";

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// Decodes the value at `bytes[at..]`; `None` when the bytes run out.
    fn decode(self, bytes: &[u8], at: usize, big_endian: bool) -> Option<f64> {
        fn get<const N: usize>(bytes: &[u8], at: usize, big_endian: bool) -> Option<[u8; N]> {
            let mut a: [u8; N] = bytes.get(at..at.checked_add(N)?)?.try_into().ok()?;
            if big_endian {
                a.reverse();
            }
            Some(a)
        }
        Some(match self {
            Scalar::I8 => f64::from(i8::from_le_bytes(get(bytes, at, big_endian)?)),
            Scalar::U8 => f64::from(u8::from_le_bytes(get(bytes, at, big_endian)?)),
            Scalar::I16 => f64::from(i16::from_le_bytes(get(bytes, at, big_endian)?)),
            Scalar::U16 => f64::from(u16::from_le_bytes(get(bytes, at, big_endian)?)),
            Scalar::I32 => f64::from(i32::from_le_bytes(get(bytes, at, big_endian)?)),
            Scalar::U32 => f64::from(u32::from_le_bytes(get(bytes, at, big_endian)?)),
            Scalar::F32 => f64::from(f32::from_le_bytes(get(bytes, at, big_endian)?)),
            Scalar::F64 => f64::from_le_bytes(get(bytes, at, big_endian)?),
        })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Scalar(Scalar),
    /// `property list <count type> <item type> <name>`: a count, then that many items.
    List {
        count: Scalar,
        item: Scalar,
    },
}

#[derive(Debug)]
struct Property {
    name: String,
    kind: Kind,
}

#[derive(Debug)]
struct Element {
    name: String,
    count: u64,
    props: Vec<Property>,
    /// Header line of the `element` keyword, for error messages.
    line: usize,
}

impl Element {
    /// Fewest bytes one binary record can take: a list contributes only its count.
    fn min_binary_size(&self) -> u64 {
        self.props
            .iter()
            .map(|p| match p.kind {
                Kind::Scalar(s) | Kind::List { count: s, .. } => s.size() as u64,
            })
            .sum()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Ascii,
    Binary { big_endian: bool },
}

#[derive(Debug)]
struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    /// Byte offset of the first body byte, just after the `end_header` line.
    body_start: usize,
    /// 1-based line number of the first body line (used by ascii bodies).
    body_line: usize,
}

fn malformed(at: impl Into<String>, what: impl Into<String>) -> FormatError {
    FormatError::malformed(FORMAT, at, what)
}

fn parse_header(bytes: &[u8]) -> Result<Header, FormatError> {
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut it = super::lines(bytes, 0, 1);
    match it.next() {
        Some((_, b"ply", _)) => {}
        _ => return Err(malformed("line 1", "a PLY file starts with a line `ply`")),
    }
    for (n, raw, next) in it {
        let at = || format!("line {n}");
        let text = String::from_utf8_lossy(raw);
        let mut words = text.split_ascii_whitespace();
        match words.next() {
            None | Some("comment") | Some("obj_info") => {}
            Some("format") => {
                let enc = match words.next() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::Binary { big_endian: false },
                    Some("binary_big_endian") => Encoding::Binary { big_endian: true },
                    other => {
                        return Err(malformed(
                            at(),
                            format!(
                                "format `{}` is none of ascii, binary_little_endian, binary_big_endian",
                                other.unwrap_or("")
                            ),
                        ))
                    }
                };
                if encoding.replace(enc).is_some() {
                    return Err(malformed(at(), "second `format` line"));
                }
            }
            Some("element") => {
                let (Some(name), Some(count), None) = (words.next(), words.next(), words.next()) else {
                    return Err(malformed(at(), "expected `element <name> <count>`"));
                };
                let count = count
                    .parse::<u64>()
                    .map_err(|_| malformed(at(), format!("element count `{count}` is not a non-negative integer")))?;
                elements.push(Element { name: name.to_string(), count, props: Vec::new(), line: n });
            }
            Some("property") => {
                let Some(element) = elements.last_mut() else {
                    return Err(malformed(at(), "`property` before any `element`"));
                };
                let words: Vec<&str> = words.collect();
                let scalar = |name: &str| {
                    Scalar::parse(name).ok_or_else(|| malformed(at(), format!("unknown property type `{name}`")))
                };
                let (kind, name) = match words.as_slice() {
                    ["list", count, item, name] => {
                        let count = scalar(count)?;
                        if !count.is_integer() {
                            return Err(malformed(at(), "a list count type must be an integer type"));
                        }
                        (Kind::List { count, item: scalar(item)? }, *name)
                    }
                    [ty, name] => (Kind::Scalar(scalar(ty)?), *name),
                    _ => {
                        return Err(malformed(
                            at(),
                            "expected `property <type> <name>` or `property list <count type> <item type> <name>`",
                        ))
                    }
                };
                element.props.push(Property { name: name.to_string(), kind });
            }
            Some("end_header") => {
                let encoding = encoding.ok_or_else(|| malformed("header", "no `format` line"))?;
                return Ok(Header { encoding, elements, body_start: next, body_line: n + 1 });
            }
            Some(other) => return Err(malformed(at(), format!("unknown header keyword `{other}`"))),
        }
    }
    Err(malformed(format!("byte {}", bytes.len()), "file ends before `end_header`"))
}

/// Where each wanted value of a vertex lands: slots 0..3 are x, y, z, slot 3 the intensity, slot
/// 4 the classification, slots 5 and 6 the return number and number of returns, slots 7..10 red,
/// green and blue.
struct VertexLayout {
    slot_of: Vec<Option<usize>>,
    has_intensity: bool,
    has_classification: bool,
    has_returns: bool,
    /// With `red`, `green` and `blue`: the largest value of their type's depth (255 for 8-bit
    /// types, else 65535).
    colour_max: Option<u16>,
}

/// The wanted values of one vertex: x, y, z, intensity, classification, return number, number of
/// returns, red, green, blue.
type Vertex = [f64; 10];

impl VertexLayout {
    fn new(vertex: &Element) -> Result<VertexLayout, FormatError> {
        let scalar_index = |wanted: &dyn Fn(&str) -> bool| {
            vertex.props.iter().position(|p| matches!(p.kind, Kind::Scalar(_)) && wanted(&p.name))
        };
        let mut slot_of = vec![None; vertex.props.len()];
        for (slot, axis) in ["x", "y", "z"].into_iter().enumerate() {
            let i = scalar_index(&|name| name == axis).ok_or_else(|| {
                malformed(format!("line {}", vertex.line), format!("element vertex has no scalar property `{axis}`"))
            })?;
            slot_of[i] = Some(slot);
        }
        let intensity = scalar_index(&|name| {
            ["intensity", "reflectance", "scalar_intensity"].iter().any(|w| name.eq_ignore_ascii_case(w))
        });
        if let Some(i) = intensity {
            slot_of[i] = Some(3);
        }
        let classification = scalar_index(&|name| {
            ["classification", "class", "scalar_classification"].iter().any(|w| name.eq_ignore_ascii_case(w))
        });
        if let Some(i) = classification {
            slot_of[i] = Some(4);
        }
        let named =
            |names: [&'static str; 2]| scalar_index(&move |name| names.iter().any(|w| name.eq_ignore_ascii_case(w)));
        let returns = named(["return_number", "returnnumber"]).zip(named(["number_of_returns", "numberofreturns"]));
        if let Some((r, n)) = returns {
            (slot_of[r], slot_of[n]) = (Some(5), Some(6));
        }
        let channels = [["red", "r"], ["green", "g"], ["blue", "b"]].map(named);
        let colour_max = match channels {
            [Some(r), Some(g), Some(b)] => {
                let eight = [r, g, b].iter().all(|&i| matches!(vertex.props[i].kind, Kind::Scalar(s) if s.size() == 1));
                (slot_of[r], slot_of[g], slot_of[b]) = (Some(7), Some(8), Some(9));
                Some(if eight { 255 } else { u16::MAX })
            }
            _ => None,
        };
        Ok(VertexLayout {
            slot_of,
            has_intensity: intensity.is_some(),
            has_classification: classification.is_some(),
            has_returns: returns.is_some(),
            colour_max,
        })
    }
}

/// Reads a PLY file (see the module documentation for what is accepted). Points with NaN
/// coordinates are kept.
pub fn read(bytes: &[u8], budget: &Budget) -> Result<PointCloud, FormatError> {
    let header = parse_header(bytes)?;
    let vertex_index = header
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| malformed("header", "no `element vertex`"))?;
    let (before, vertex) = (&header.elements[..vertex_index], &header.elements[vertex_index]);
    let layout = VertexLayout::new(vertex)?;
    match header.encoding {
        Encoding::Binary { big_endian } => {
            read_binary(bytes, header.body_start, before, vertex, &layout, big_endian, budget)
        }
        Encoding::Ascii => read_ascii(bytes, &header, before, vertex, &layout, budget),
    }
}

/// Fails unless `element.count` records of at least `min_size` bytes fit in `bytes[pos..]`
/// (`slack` extra bytes allowed), so that a huge count fails before anything is allocated or walked.
fn check_fits(bytes: &[u8], pos: usize, element: &Element, min_size: u64, slack: u64) -> Result<(), FormatError> {
    let remaining = (bytes.len() - pos) as u64;
    if element.count.checked_mul(min_size).is_some_and(|need| need <= remaining + slack) {
        return Ok(());
    }
    Err(malformed(
        format!("byte {}", bytes.len()),
        format!(
            "file ends early: element {} claims {} records of at least {min_size} bytes from byte {pos}, \
             but only {remaining} bytes remain",
            element.name, element.count
        ),
    ))
}

/// Charges the budget for the vertices and returns the empty cloud to fill. Callers have checked
/// the count against the body size, so this reserves at most a small multiple of the file size.
fn new_cloud(vertex: &Element, layout: &VertexLayout, budget: &Budget) -> Result<PointCloud, FormatError> {
    let carried = [
        (Attribute::Intensity, layout.has_intensity),
        (Attribute::Classification, layout.has_classification),
        (Attribute::Returns, layout.has_returns),
        (Attribute::Colour, layout.colour_max.is_some()),
    ];
    crate::cloud::charge_cloud(budget, vertex.count, carried.iter().filter(|c| c.1).map(|c| c.0))?;
    let n = usize::try_from(vertex.count).map_err(|_| malformed("header", "vertex count does not fit in memory"))?;
    Ok(PointCloud {
        positions: Vec::with_capacity(n),
        intensity: layout.has_intensity.then(|| Vec::with_capacity(n)),
        classification: layout.has_classification.then(|| Vec::with_capacity(n)),
        returns: layout.has_returns.then(|| Vec::with_capacity(n)),
        flags: None,
        colour: layout.colour_max.map(|_| Vec::with_capacity(n)),
        las: None,
        las_fields: None,
    })
}

/// Reads a binary body: skips the elements `before` the vertices, then reads the vertices.
fn read_binary(
    bytes: &[u8],
    mut pos: usize,
    before: &[Element],
    vertex: &Element,
    layout: &VertexLayout,
    big_endian: bool,
    budget: &Budget,
) -> Result<PointCloud, FormatError> {
    let broken = |(at, why): (usize, &str), record: String| malformed(format!("byte {at}"), format!("{why} {record}"));
    for element in before {
        check_fits(bytes, pos, element, element.min_binary_size(), 0)?;
        if element.props.iter().all(|p| matches!(p.kind, Kind::Scalar(_))) {
            // Fixed-size records: `check_fits` covered the whole element.
            pos += (element.count * element.min_binary_size()) as usize;
        } else {
            for i in 0..element.count {
                pos = walk_binary_record(bytes, pos, element, big_endian, &[], &mut [0.0; 10])
                    .map_err(|e| broken(e, format!("{} record {i} of {}", element.name, element.count)))?;
            }
        }
    }
    check_fits(bytes, pos, vertex, vertex.min_binary_size(), 0)?;
    let mut cloud = new_cloud(vertex, layout, budget)?;
    for i in 0..vertex.count {
        let mut v = [0.0f64; 10];
        let start = pos;
        pos = walk_binary_record(bytes, pos, vertex, big_endian, &layout.slot_of, &mut v)
            .map_err(|e| broken(e, format!("vertex {i}; element vertex expects {} vertices", vertex.count)))?;
        push_vertex(&mut cloud, v, layout.colour_max)
            .map_err(|what| malformed(format!("byte {start}"), format!("vertex {i}: {what}")))?;
    }
    Ok(cloud)
}

/// Walks one binary record starting at `pos`, storing the scalar property `k` into
/// `v[slot_of[k]]` where `slot_of` names a slot (other elements pass an empty `slot_of`). Returns
/// the offset after the record, or where and why it cannot be read.
fn walk_binary_record(
    bytes: &[u8],
    mut pos: usize,
    element: &Element,
    big_endian: bool,
    slot_of: &[Option<usize>],
    v: &mut Vertex,
) -> Result<usize, (usize, &'static str)> {
    const ENDS: &str = "file ends inside";
    for (k, prop) in element.props.iter().enumerate() {
        match prop.kind {
            Kind::Scalar(s) => {
                if let Some(slot) = slot_of.get(k).copied().flatten() {
                    v[slot] = s.decode(bytes, pos, big_endian).ok_or((pos, ENDS))?;
                }
                pos = pos.checked_add(s.size()).filter(|&end| end <= bytes.len()).ok_or((pos, ENDS))?;
            }
            Kind::List { count, item } => {
                let n = count.decode(bytes, pos, big_endian).ok_or((pos, ENDS))?;
                if n < 0.0 {
                    return Err((pos, "negative list count in"));
                }
                pos += count.size();
                let end = (n as usize).checked_mul(item.size()).and_then(|len| pos.checked_add(len));
                pos = end.filter(|&end| end <= bytes.len()).ok_or((bytes.len(), ENDS))?;
            }
        }
    }
    Ok(pos)
}

/// Appends one vertex; a classification that is not a whole number 0..=255, a return number or
/// number of returns not one 0..=15, or a colour channel not one 0..=`colour_max`, is an error.
/// 8-bit colours are kept times 257 ([`PointCloud::colour`]).
fn push_vertex(cloud: &mut PointCloud, v: Vertex, colour_max: Option<u16>) -> Result<(), String> {
    let whole = |x: f64, max: f64| x >= 0.0 && x <= max && x.fract() == 0.0;
    if let Some(class) = &mut cloud.classification {
        if !whole(v[4], 255.0) {
            return Err(format!("classification {} is not a whole number 0 to 255", v[4]));
        }
        class.push(v[4] as u8);
    }
    if let Some(returns) = &mut cloud.returns {
        if !(whole(v[5], 15.0) && whole(v[6], 15.0)) {
            return Err(format!("return {} of {} is not two whole numbers 0 to 15", v[5], v[6]));
        }
        returns.push([v[5] as u8, v[6] as u8]);
    }
    if let (Some(colour), Some(max)) = (&mut cloud.colour, colour_max) {
        if let Some(k) = (7..10).find(|&k| !whole(v[k], f64::from(max))) {
            let channel = ["red", "green", "blue"][k - 7];
            return Err(format!("{channel} {} is not a whole number 0 to {max}", v[k]));
        }
        let unit = if max == 255 { 257 } else { 1 };
        colour.push([v[7] as u16 * unit, v[8] as u16 * unit, v[9] as u16 * unit]);
    }
    cloud.positions.push([v[0], v[1], v[2]]);
    if let Some(int) = &mut cloud.intensity {
        int.push(v[3] as f32);
    }
    Ok(())
}

/// Reads an ascii body, one record per non-blank line: skips the lines of the elements `before`
/// the vertices, then parses the vertices.
fn read_ascii(
    bytes: &[u8],
    header: &Header,
    before: &[Element],
    vertex: &Element,
    layout: &VertexLayout,
    budget: &Budget,
) -> Result<PointCloud, FormatError> {
    let mut body =
        super::lines(bytes, header.body_start, header.body_line).filter(|(_, l, _)| !l.trim_ascii().is_empty());
    let ends_early = |element: &Element, i: u64| {
        malformed(
            format!("byte {}", bytes.len()),
            format!("file ends after {i} of the {} records of element {}", element.count, element.name),
        )
    };
    // A record holds at least one token per property, each at least one character and a
    // separator (the last line may lack its newline).
    let min_size = |element: &Element| 2 * element.props.len().max(1) as u64;
    let mut pos = header.body_start;
    for element in before {
        check_fits(bytes, pos, element, min_size(element), 1)?;
        for i in 0..element.count {
            (_, _, pos) = body.next().ok_or_else(|| ends_early(element, i))?;
        }
    }
    check_fits(bytes, pos, vertex, min_size(vertex), 1)?;
    let mut cloud = new_cloud(vertex, layout, budget)?;
    for i in 0..vertex.count {
        let (n, line, _) = body.next().ok_or_else(|| ends_early(vertex, i))?;
        let v =
            parse_ascii_vertex(line, vertex, &layout.slot_of).map_err(|what| malformed(format!("line {n}"), what))?;
        push_vertex(&mut cloud, v, layout.colour_max).map_err(|what| malformed(format!("line {n}"), what))?;
    }
    Ok(cloud)
}

/// Parses one ascii vertex line into its wanted values.
fn parse_ascii_vertex(line: &[u8], element: &Element, slot_of: &[Option<usize>]) -> Result<Vertex, String> {
    let text = std::str::from_utf8(line).map_err(|_| "vertex line is not text".to_string())?;
    let mut tokens = text.split_ascii_whitespace();
    let mut v = [0.0f64; 10];
    for (k, prop) in element.props.iter().enumerate() {
        let mut next = |what: &str| {
            let tok = tokens.next().ok_or_else(|| format!("line ends before {what} of property {}", prop.name))?;
            tok.parse::<f64>().map_err(|_| format!("`{tok}` is not a number ({what} of property {})", prop.name))
        };
        match prop.kind {
            Kind::Scalar(_) => {
                let value = next("the value")?;
                if let Some(slot) = slot_of.get(k).copied().flatten() {
                    v[slot] = value;
                }
            }
            Kind::List { .. } => {
                let n = next("the count")?;
                if n < 0.0 || n.fract() != 0.0 {
                    return Err(format!("list count `{n}` of property {} is not a non-negative integer", prop.name));
                }
                for _ in 0..n as u64 {
                    next("an item")?;
                }
            }
        }
    }
    match tokens.count() {
        0 => Ok(v),
        extra => Err(format!("{extra} values after the last vertex property")),
    }
}

/// Writes `cloud` as PLY: `double x, y, z` and, when present, `float intensity`, `uchar
/// classification`, `uchar return_number, number_of_returns` and `red, green, blue` (`uchar` when
/// every colour is 8-bit, i.e. a multiple of 257, else `ushort`). Ascii values use Rust's shortest round-trip formatting, so reading the file
/// back gives the same numbers.
pub fn write<W: Write>(cloud: &PointCloud, enc: PlyEncoding, out: W) -> Result<(), FormatError> {
    let intensity = super::intensity_for_write(cloud)?;
    let classification = super::classification_for_write(cloud)?;
    let returns = super::returns_for_write(cloud)?;
    let colour = super::colour_for_write(cloud)?;
    // 8-bit colours (as 8-bit sources are read: times 257) as `uchar`, others as `ushort`.
    let eight = colour.is_some_and(|c| c.iter().flatten().all(|&v| v % 257 == 0));
    let mut out = std::io::BufWriter::new(out);
    let format = match enc {
        PlyEncoding::Ascii => "ascii",
        PlyEncoding::BinaryLittleEndian => "binary_little_endian",
        PlyEncoding::BinaryBigEndian => "binary_big_endian",
    };
    write!(
        out,
        "ply\nformat {format} 1.0\ncomment written by PCT {}\nelement vertex {}\n\
         property double x\nproperty double y\nproperty double z\n",
        env!("CARGO_PKG_VERSION"),
        cloud.len()
    )?;
    if intensity.is_some() {
        writeln!(out, "property float intensity")?;
    }
    if classification.is_some() {
        writeln!(out, "property uchar classification")?;
    }
    if returns.is_some() {
        writeln!(out, "property uchar return_number\nproperty uchar number_of_returns")?;
    }
    if colour.is_some() {
        let t = if eight { "uchar" } else { "ushort" };
        writeln!(out, "property {t} red\nproperty {t} green\nproperty {t} blue")?;
    }
    writeln!(out, "end_header")?;
    match enc {
        PlyEncoding::Ascii => {
            let mut intensity = intensity.map(|v| v.iter().copied());
            let mut classification = classification.map(|v| v.iter().copied());
            let mut returns = returns.map(|v| v.iter().copied());
            let mut colour = colour.map(|v| v.iter().copied());
            for p in &cloud.positions {
                write!(out, "{} {} {}", p[0], p[1], p[2])?;
                if let Some(i) = intensity.as_mut().and_then(Iterator::next) {
                    write!(out, " {i}")?;
                }
                if let Some(c) = classification.as_mut().and_then(Iterator::next) {
                    write!(out, " {c}")?;
                }
                if let Some([r, n]) = returns.as_mut().and_then(Iterator::next) {
                    write!(out, " {r} {n}")?;
                }
                if let Some(c) = colour.as_mut().and_then(Iterator::next) {
                    let [r, g, b] = if eight { c.map(|v| v / 257) } else { c };
                    write!(out, " {r} {g} {b}")?;
                }
                writeln!(out)?;
            }
        }
        PlyEncoding::BinaryLittleEndian | PlyEncoding::BinaryBigEndian => {
            let big = enc == PlyEncoding::BinaryBigEndian;
            // Records converted a block at a time into one buffer, written with one call a block.
            const BLOCK: usize = 1 << 14;
            let record = 24
                + 4 * usize::from(intensity.is_some())
                + usize::from(classification.is_some())
                + 2 * usize::from(returns.is_some())
                + if eight { 3 } else { 6 } * usize::from(colour.is_some());
            let mut buf: Vec<u8> = Vec::with_capacity(BLOCK.min(cloud.len()) * record);
            for (k, block) in cloud.positions.chunks(BLOCK).enumerate() {
                buf.clear();
                let at = k * BLOCK;
                for (j, p) in block.iter().enumerate() {
                    for c in p {
                        buf.extend_from_slice(&if big { c.to_be_bytes() } else { c.to_le_bytes() });
                    }
                    if let Some(v) = intensity {
                        buf.extend_from_slice(&if big { v[at + j].to_be_bytes() } else { v[at + j].to_le_bytes() });
                    }
                    if let Some(v) = classification {
                        buf.push(v[at + j]);
                    }
                    if let Some(v) = returns {
                        buf.extend_from_slice(&v[at + j]);
                    }
                    if let Some(v) = colour {
                        for c in v[at + j] {
                            match eight {
                                true => buf.push((c / 257) as u8),
                                false => buf.extend_from_slice(&if big { c.to_be_bytes() } else { c.to_le_bytes() }),
                            }
                        }
                    }
                }
                out.write_all(&buf)?;
            }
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

    fn written(cloud: &PointCloud, enc: PlyEncoding) -> Vec<u8> {
        let mut out = Vec::new();
        write(cloud, enc, &mut out).unwrap();
        out
    }

    fn at_of(e: FormatError) -> String {
        match e {
            FormatError::Malformed { at, what, .. } => format!("{at}: {what}"),
            other => panic!("expected Malformed, got {other:?}"),
        }
    }

    #[test]
    fn ascii_with_comments_aliases_and_skipped_elements() {
        let text = "ply\r\nformat ascii 1.0\r\ncomment made by hand\r\nobj_info nothing\r\n\
            element face 2\r\nproperty list uchar int vertex_indices\r\n\
            element vertex 3\r\nproperty uchar flags\r\nproperty float32 x\r\nproperty float64 y\r\n\
            property list ushort float normals\r\nproperty int z\r\nproperty float scalar_Intensity\r\n\
            element edge 1\r\nproperty int a\r\nend_header\r\n\
            3 0 1 2\r\n0\r\n\
            7 1.5 -2.25 3 1 2 3 4 0.5\r\n7 nan 1e300 0 -5 0.25\r\n\r\n0 0.1 0.2 2 0 0 -1 inf\r\n";
        let cloud = read(text.as_bytes(), &budget()).unwrap();
        assert_eq!(cloud.positions.len(), 3);
        assert_eq!(cloud.positions[0], [1.5, -2.25, 4.0]);
        assert!(cloud.positions[1][0].is_nan(), "NaN is kept");
        assert_eq!(cloud.positions[1][1..], [1e300, -5.0]);
        assert_eq!(cloud.positions[2], [0.1, 0.2, -1.0]);
        assert_eq!(cloud.intensity, Some(vec![0.5, 0.25, f32::INFINITY]));
    }

    /// A binary file with a `face` element before the vertices and a list inside each vertex.
    fn binary_file(big_endian: bool) -> Vec<u8> {
        let enc = if big_endian { "binary_big_endian" } else { "binary_little_endian" };
        let mut b = format!(
            "ply\nformat {enc} 1.0\nelement face 2\nproperty list uchar int vertex_indices\n\
             element vertex 2\nproperty double x\nproperty short y\nproperty list int uchar tags\n\
             property float z\nproperty ushort Reflectance\nelement tail 1\nproperty list uchar uchar t\nend_header\n"
        )
        .into_bytes();
        let mut put = |bytes: &[u8]| {
            let mut v = bytes.to_vec();
            if big_endian {
                v.reverse();
            }
            b.extend_from_slice(&v);
        };
        // Faces: 3 indices, then 1 index.
        put(&[3]);
        for i in [0i32, 1, 2] {
            put(&i.to_le_bytes());
        }
        put(&[1]);
        put(&7i32.to_le_bytes());
        // Vertex 0: x, y, two tags, z, reflectance.
        put(&1.25f64.to_le_bytes());
        put(&(-3i16).to_le_bytes());
        put(&2i32.to_le_bytes());
        put(&[9]);
        put(&[9]);
        put(&0.5f32.to_le_bytes());
        put(&1000u16.to_le_bytes());
        // Vertex 1: no tags.
        put(&f64::NAN.to_le_bytes());
        put(&4i16.to_le_bytes());
        put(&0i32.to_le_bytes());
        put(&(-1.0f32).to_le_bytes());
        put(&7u16.to_le_bytes());
        b
    }

    #[test]
    fn binary_both_endians_with_lists_and_other_elements() {
        for big_endian in [false, true] {
            let cloud = read(&binary_file(big_endian), &budget()).unwrap();
            assert_eq!(cloud.positions[0], [1.25, -3.0, 0.5], "big endian {big_endian}");
            assert!(cloud.positions[1][0].is_nan());
            assert_eq!(cloud.positions[1][1..], [4.0, -1.0]);
            assert_eq!(cloud.intensity, Some(vec![1000.0, 7.0]));
        }
    }

    #[test]
    fn truncated_binary_names_the_byte_and_the_count() {
        let file = binary_file(false);
        // Cut inside the last value: found while walking the records.
        let e = at_of(read(&file[..file.len() - 1], &budget()).unwrap_err());
        assert!(e.starts_with(&format!("byte {}", file.len() - 2)), "{e}");
        assert!(e.contains("vertex 1") && e.contains("expects 2 vertices"), "{e}");
        // Cut shorter than the smallest records: found before reading any.
        let e = at_of(read(&file[..file.len() - 3], &budget()).unwrap_err());
        assert!(e.starts_with(&format!("byte {}", file.len() - 3)), "{e}");
        assert!(e.contains("element vertex claims 2 records"), "{e}");
        // A negative list count is named as such. Vertex 0's `tags` count sits after 18 bytes of
        // faces and its x and y; the body is 60 bytes.
        let mut negative = file.clone();
        let at = file.len() - 60 + 18 + 10;
        negative[at..at + 4].copy_from_slice(&(-1i32).to_le_bytes());
        let e = at_of(read(&negative, &budget()).unwrap_err());
        assert!(e.starts_with(&format!("byte {at}: negative list count in vertex 0")), "{e}");
        // Every cut is an error, never a panic.
        for len in 0..file.len() {
            let r = read(&file[..len], &budget());
            assert!(r.is_err(), "cut at {len} read as {r:?}");
        }
    }

    #[test]
    fn huge_counts_fail_before_allocating() {
        for enc in ["ascii", "binary_little_endian"] {
            let mut file = format!(
                "ply\nformat {enc} 1.0\nelement vertex 4000000000\nproperty float x\nproperty float y\n\
                 property float z\nend_header\n"
            )
            .into_bytes();
            file.extend_from_slice(&[b'1'; 100]);
            let b = budget();
            let e = at_of(read(&file, &b).unwrap_err());
            assert!(e.contains("4000000000") && e.contains("only 100 bytes remain"), "{e}");
            assert_eq!(b.used(), 0, "nothing charged");
            // An element before the vertices is checked the same way.
            let skipped = format!(
                "ply\nformat {enc} 1.0\nelement face 18446744073709551615\nproperty list uchar int v\n\
                 element vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0\n"
            );
            assert!(at_of(read(skipped.as_bytes(), &b).unwrap_err()).contains("element face"));
        }
        // A count within the body size but above the point limit is a limit error.
        let mut file =
            b"ply\nformat binary_little_endian 1.0\nelement vertex 2000000\nproperty uchar x\nproperty uchar y\nproperty uchar z\nend_header\n"
                .to_vec();
        file.resize(file.len() + 6_000_000, 0);
        assert!(matches!(read(&file, &budget()), Err(FormatError::Limit(_))));
    }

    #[test]
    fn header_errors_name_the_line() {
        let cases = [
            (
                "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n0 0\n",
                "line 3",
            ),
            ("ply\nformat ascii 1.0\nproperty float x\nend_header\n", "line 3"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty half x\nend_header\n", "line 4"),
            ("ply\nformat utf16 1.0\nend_header\n", "line 2"),
            ("ply\nformat ascii 1.0\nelement vertex -1\nend_header\n", "line 3"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty list float int x\nend_header\n", "line 4"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n", "byte"),
            ("PLY\n", "line 1"),
        ];
        for (text, want) in cases {
            let e = at_of(read(text.as_bytes(), &budget()).unwrap_err());
            assert!(e.starts_with(want), "{text:?}: {e}");
        }
    }

    #[test]
    fn classification_is_read_from_its_usual_names_and_must_be_a_byte() {
        let head = |name: &str, ty: &str, n: usize| {
            format!("ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nproperty {ty} {name}\nend_header\n")
        };
        for (name, ty) in [("classification", "uchar"), ("Class", "int"), ("scalar_Classification", "float")] {
            let cloud = read(format!("{}1 2 3 6\n4 5 6 0\n", head(name, ty, 2)).as_bytes(), &budget()).unwrap();
            assert_eq!(cloud.classification, Some(vec![6, 0]), "{name}");
            assert_eq!(cloud.intensity, None);
        }
        for bad in ["2.5", "256", "-1", "nan"] {
            let text = format!("{}1 2 3 1\n1 2 3 {bad}\n", head("scalar_Classification", "float", 2));
            let e = at_of(read(text.as_bytes(), &budget()).unwrap_err());
            assert!(e.starts_with("line 10: classification") && e.contains("not a whole number 0 to 255"), "{e}");
        }
        // Returns: both properties, PDAL's names too; whole numbers 0..=15.
        let text = format!(
            "{}1 2 3 6 1 2\n4 5 6 0 2 2\n",
            head("classification", "uchar", 2)
                .replace("end_header", "property uchar ReturnNumber\nproperty uchar NumberOfReturns\nend_header")
        );
        assert_eq!(read(text.as_bytes(), &budget()).unwrap().returns, Some(vec![[1, 2], [2, 2]]));
        let bad = text.replace("4 5 6 0 2 2", "4 5 6 0 16 2");
        let e = at_of(read(bad.as_bytes(), &budget()).unwrap_err());
        assert!(e.starts_with("line 12: return 16 of 2 is not two whole numbers 0 to 15"), "{e}");
        let one = format!(
            "{}1 2 3 6 1\n",
            head("classification", "uchar", 1).replace("end_header", "property uchar return_number\nend_header")
        );
        assert_eq!(read(one.as_bytes(), &budget()).unwrap().returns, None, "both properties are needed");
        // Binary: the error names the record's byte.
        let mut bin = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nproperty float classification\nend_header\n".to_vec();
        let start = bin.len();
        for v in [1.0f32, 2.0, 3.0, 1.5] {
            bin.extend_from_slice(&v.to_le_bytes());
        }
        let e = at_of(read(&bin, &budget()).unwrap_err());
        assert!(e.starts_with(&format!("byte {start}: vertex 0: classification 1.5")), "{e}");
    }

    #[test]
    fn ascii_body_errors_name_the_line() {
        let head = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
        for (body, want) in [
            ("1 2 3\n1 2 x\n", "line 9: `x` is not a number"),
            ("1 2 3\n1    2\n", "line 9: line ends before"),
            ("1 2 3 4\n1 2 3\n", "line 8: 1 values after"),
            ("1 2 3\n\n\n\n\n\n\n", "file ends after 1 of the 2"),
            ("1 2 3\n", "file ends early"),
        ] {
            let e = at_of(read(format!("{head}{body}").as_bytes(), &budget()).unwrap_err());
            assert!(e.contains(want), "{body:?}: {e}");
        }
    }

    #[test]
    fn writer_headers_and_exact_round_trip() {
        let cloud = PointCloud {
            positions: vec![[512_345.678_901_234_5, -5_401_234.000_000_1, f64::MIN_POSITIVE], [f64::NAN, 0.0, 1.0]],
            intensity: Some(vec![0.1, 255.0]),
            las: None,
            las_fields: None,
            classification: Some(vec![2, 255]),
            returns: Some(vec![[1, 3], [15, 15]]),
            flags: None,
            colour: None,
        };
        for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian, PlyEncoding::BinaryBigEndian] {
            let bytes = written(&cloud, enc);
            let text = String::from_utf8_lossy(&bytes);
            assert!(text.contains("property double x\n") && text.contains("property float intensity\n"));
            assert!(text.contains(
                "property float intensity\nproperty uchar classification\nproperty uchar return_number\n\
                 property uchar number_of_returns\nend_header\n"
            ));
            let back = read(&bytes, &budget()).unwrap();
            assert_eq!(back.positions[0], cloud.positions[0], "{enc:?}");
            assert!(back.positions[1][0].is_nan());
            assert_eq!(back.intensity, cloud.intensity);
            assert_eq!(back.classification, cloud.classification, "{enc:?}");
            assert_eq!(back.returns, cloud.returns, "{enc:?}");
        }
        let without = PointCloud { classification: None, returns: None, flags: None, ..cloud.clone() };
        let text = String::from_utf8_lossy(&written(&without, PlyEncoding::Ascii)).into_owned();
        assert!(!text.contains("classification") && !text.contains("return"), "{text}");
        let bad = PointCloud { intensity: Some(vec![1.0]), ..cloud };
        assert!(write(&bad, PlyEncoding::Ascii, Vec::new()).is_err(), "one intensity per point");
    }

    #[test]
    fn colours_round_trip_as_uchar_when_8_bit_and_as_ushort_otherwise() {
        let positions = vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]];
        let eight = vec![[0, 257 * 128, 65535], [257, 257 * 7, 257 * 254]];
        let sixteen = vec![[0, 1, 65535], [256, 255, 40000]];
        for (colour, ty) in [(eight, "uchar"), (sixteen, "ushort")] {
            let cloud = PointCloud { positions: positions.clone(), colour: Some(colour), ..PointCloud::default() };
            for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian, PlyEncoding::BinaryBigEndian] {
                let bytes = written(&cloud, enc);
                let text = String::from_utf8_lossy(&bytes);
                assert!(text.contains(&format!("property {ty} red\nproperty {ty} green\nproperty {ty} blue\n")));
                assert_eq!(read(&bytes, &budget()).unwrap().colour, cloud.colour, "{ty} {enc:?}");
            }
        }
    }

    #[test]
    fn colours_are_read_from_their_usual_names_and_checked() {
        let head = |ty: &str, names: [&str; 3]| {
            format!(
                "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n\
                 property {ty} {}\nproperty {ty} {}\nproperty {ty} {}\nend_header\n",
                names[0], names[1], names[2]
            )
        };
        // 8-bit types on LAS's scale, others as they are; `r g b` too.
        let text = format!("{}1 2 3 255 0 7\n1 2 3 1 2 3\n", head("uchar", ["red", "green", "blue"]));
        assert_eq!(read(text.as_bytes(), &budget()).unwrap().colour, Some(vec![[65535, 0, 1799], [257, 514, 771]]));
        let text = format!("{}1 2 3 255 0 7\n1 2 3 1 2 3\n", head("ushort", ["r", "g", "b"]));
        assert_eq!(read(text.as_bytes(), &budget()).unwrap().colour, Some(vec![[255, 0, 7], [1, 2, 3]]));
        let two = format!(
            "{}1 2 3 255 0\n1 2 3 1 2\n",
            head("uchar", ["red", "green", "x"]).replace("property uchar x\n", "")
        );
        assert_eq!(read(two.as_bytes(), &budget()).unwrap().colour, None, "all three are needed");
        for (ty, bad, what) in
            [("float", "0.5", "red 0.5 is not a whole number 0 to 65535"), ("int", "70000", "red 70000")]
        {
            let text = format!("{}1 2 3 1 2 3\n1 2 3 {bad} 2 3\n", head(ty, ["red", "green", "blue"]));
            let e = at_of(read(text.as_bytes(), &budget()).unwrap_err());
            assert!(e.starts_with("line 12: ") && e.contains(what), "{e}");
        }
        let text = format!("{}1 2 3 1 2 3\n1 2 3 1 -2 3\n", head("char", ["red", "green", "blue"]));
        let e = at_of(read(text.as_bytes(), &budget()).unwrap_err());
        assert!(e.contains("green -2 is not a whole number 0 to 255"), "{e}");
    }

    #[test]
    fn mutated_files_never_panic() {
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let sources = [
            binary_file(false),
            binary_file(true),
            written(
                &PointCloud {
                    positions: vec![[1.0, 2.0, 3.0]; 3],
                    intensity: Some(vec![1.0; 3]),
                    ..PointCloud::default()
                },
                PlyEncoding::Ascii,
            ),
        ];
        for file in sources {
            for _ in 0..2000 {
                let mut f = file.clone();
                crate::formats::mutate(&mut f, &mut seed, 4);
                let _ = read(&f, &budget());
            }
        }
    }
}
