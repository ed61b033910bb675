//! The LAS point fields of a chunk ([`LasFields`]: GPS time, scan angle, point source id, user
//! data, scan flags, NIR, wave packets, extra bytes), each with context models of its own, coded
//! point after point in the order the chunk's points decode in. Every value comes back exactly.
//!
//! The models follow LASzip's (`LASreadItemCompressed_POINT10_v2`, `GPSTIME11_v2`,
//! `WAVEPACKET13_v1`, `BYTE_v2`), adapted to a chunk's spatial order, where neighbouring points
//! mostly come from one of a few flight lines: the chunk keeps its last [`LINES`] point source
//! ids, most recent first, and each line its own last scan flags, scan angle and GPS-time state, so
//! a point is predicted from the last point of its own flight line.
//! - point source id: the same as the last point's, one of the other lines (its rank), or a new
//!   id (its difference from the last point's);
//! - scan flags (scan direction, edge of flight line, scanner channel): a binary tree whose
//!   contexts are the line's last flags;
//! - scan angle: its difference from the line's last, whether it is zero in contexts of the scan
//!   direction;
//! - user data: whether it is the last point's, else a binary tree;
//! - GPS time, as the integer bits of its f64: LASzip's `gpstime11` in each line, four time
//!   sequences with their last time and last difference; a time is the same as the sequence's
//!   last, or its last plus a multiple (-10 to 500) of the last difference plus a residual, or a
//!   switch to another sequence within 2^31, or a new sequence;
//! - NIR: its difference from the last point's, in contexts of the size of the last difference;
//! - wave packets: the descriptor index as user data is, the byte offset the same as the last, the
//!   last plus the last packet size, within 2^31 of that, or in full; the packet size, return
//!   point location and x(t), y(t), z(t) (as the integer bits of their f32) their differences from
//!   the last point's;
//! - extra bytes: split into the fields of the file's Extra Bytes VLR (1, 2, 4 or 8 bytes; bytes
//!   it does not describe one by one), each the same as the last point's or its difference from it.
//!
//! The stream of a chunk opens with the point format, the number of extra bytes and their fields'
//! widths, so that a chunk decodes on its own.

use crate::cloud::LasVlr;
use crate::entropy::{BitModel, Coder, Decoder, Encoder, UIntModel};
use crate::las_fields::{LasFields, Layout, Record, WAVE_LEN};

/// Flight lines (point source ids) a chunk keeps state for.
pub const LINES: usize = 4;

/// The fields whose bits [`cost`] reports, in this order.
pub const FIELD_NAMES: [&str; 8] =
    ["point source id", "scan flags", "scan angle", "user data", "GPS time", "NIR", "wave packet", "extra bytes"];
const F_PSID: usize = 0;
const F_SCAN: usize = 1;
const F_ANGLE: usize = 2;
const F_USER: usize = 3;
const F_GPS: usize = 4;
const F_NIR: usize = 5;
const F_WAVE: usize = 6;
const F_EXTRA: usize = 7;

/// LASzip's GPS-time symbols: multiples 1..`MULTI` of the last difference, `MULTI - MINUS` the
/// negative ones down to `MINUS`, then "unchanged", then "full" and the switches to sequence 1 - 3.
const MULTI: u32 = 500;
const MINUS: i64 = -10;
const UNCHANGED: u32 = (MULTI as i64 - MINUS + 1) as u32;
const CODE_FULL: u32 = UNCHANGED + 1;
/// In a sequence without a difference yet: 0 unchanged, 1 a 32-bit difference, 2 full, 3 - 5 switch.
const ZERO_FULL: u32 = 2;

/// Which models code a chunk's LAS fields and records (spec §8.11, §8.12).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelSet {
    /// Every value decision by decision, the bits at 1/2 one by one (format 1.8 to 1.15).
    Bitwise,
    /// The records layout's models of format 1.16 (spec §8.12.1): the common cases first, one
    /// decision each (a GPS time from the line's last, one pulse period on; unchanged scan
    /// flags), fewer mantissa bits with contexts, and the rest in steps of
    /// [`crate::entropy::UNIFORM_BITS`].
    Lean,
}

/// A field of the extra bytes: its width in bytes (1, 2, 4 or 8).
pub type ExtraWidths = Vec<u8>;

/// The widths of the extra-bytes fields that `vlrs`' Extra Bytes VLR (LASF_Spec 4) describes, for
/// records with `extra_len` extra bytes: 192 bytes a field, its data type at byte 2 (1 - 10:
/// u8, i8, u16, i16, u32, i32, u64, i64, f32, f64; 11 - 30 the deprecated arrays of two and three;
/// 0 `options` bytes of no type). Integers are fields of their width; floats, and bytes it does
/// not describe, fields of one byte.
pub fn extra_widths(vlrs: &[LasVlr], extra_len: usize) -> ExtraWidths {
    let mut widths = Vec::new();
    let described = vlrs.iter().find(|v| v.user_id == "LASF_Spec" && v.record_id == 4);
    for d in described.map_or(&[][..], |v| &v.data[..]).chunks_exact(192) {
        let (data_type, options) = (d[2], d[3]);
        let base = |t: u8| [1u8, 1, 2, 2, 4, 4, 8, 8, 4, 8][usize::from(t - 1)];
        let (width, count) = match data_type {
            0 => (1, usize::from(options)),
            1..=10 => (base(data_type), 1),
            11..=30 => (base((data_type - 11) % 10 + 1), usize::from((data_type - 11) / 10 + 2)),
            _ => (1, 0),
        };
        // Floats byte by byte: their integer differences are as wide as their mantissas, while
        // their sign and exponent bytes hardly change.
        let float = matches!(data_type, 9 | 10 | 19 | 20 | 29 | 30);
        let (width, count) = if float { (1, count * usize::from(width)) } else { (width, count) };
        widths.extend(std::iter::repeat_n(width, count));
    }
    let mut total = 0;
    widths.retain(|&w| {
        total += usize::from(w);
        total <= extra_len
    });
    let used: usize = widths.iter().map(|&w| usize::from(w)).sum();
    widths.extend(std::iter::repeat_n(1, extra_len - used));
    widths
}

/// Codes points `order` of `fields` (a chunk's, in the order they decode in) with fresh models;
/// `gps_ordered`: the file's points were in [`gps_order`] in the source, so that a decoder can
/// put them back in that order.
pub fn encode(
    enc: &mut Encoder,
    fields: &LasFields,
    widths: &[u8],
    gps_ordered: bool,
    order: impl Iterator<Item = usize>,
) {
    encode_with(enc, fields, widths, gps_ordered, order, ModelSet::Bitwise);
}

/// [`encode`] with the models `models`.
pub fn encode_with(
    enc: &mut Encoder,
    fields: &LasFields,
    widths: &[u8],
    gps_ordered: bool,
    order: impl Iterator<Item = usize>,
    models: ModelSet,
) {
    prologue(enc, fields.point_format, fields.extra_len, widths);
    enc.uint(&mut UIntModel::default(), u64::from(gps_ordered));
    let mut w = Walk::new(enc, fields.point_format, widths.to_vec(), models);
    for i in order {
        w.point(&fields.record(i));
    }
}

/// Bits each field of [`FIELD_NAMES`] would take coded by [`encode`].
pub fn cost(fields: &LasFields, widths: &[u8], order: impl Iterator<Item = usize>) -> [f64; FIELD_NAMES.len()] {
    cost_with(fields, widths, order, ModelSet::Bitwise)
}

/// [`cost`] with the models `models`.
pub fn cost_with(
    fields: &LasFields,
    widths: &[u8],
    order: impl Iterator<Item = usize>,
    models: ModelSet,
) -> [f64; FIELD_NAMES.len()] {
    let mut io = FieldCost::new();
    let mut w = Walk::new(&mut io, fields.point_format, widths.to_vec(), models);
    for i in order {
        w.point(&fields.record(i));
    }
    io.bits
}

/// Decodes the `n` points of a chunk coded by [`encode`], and whether the source had the file's
/// points in [`gps_order`]; `max_extra_bytes`: the most bytes their extra bytes may take.
pub fn decode(dec: &mut Decoder, n: usize, max_extra_bytes: u64) -> Result<(LasFields, bool), String> {
    decode_with(dec, n, max_extra_bytes, ModelSet::Bitwise)
}

/// [`decode`] of what [`encode_with`] coded with `models`.
pub fn decode_with(
    dec: &mut Decoder,
    n: usize,
    max_extra_bytes: u64,
    models: ModelSet,
) -> Result<(LasFields, bool), String> {
    let (point_format, extra_len, widths) = read_prologue(dec)?;
    if (n as u64).saturating_mul(extra_len as u64) > max_extra_bytes {
        return Err(format!("{n} points of {extra_len} extra bytes exceed the limit of {max_extra_bytes} bytes"));
    }
    let gps_ordered = match UIntModel::default().decode(dec) {
        0 => false,
        1 => true,
        other => return Err(format!("source order {other}, not 0 or 1")),
    };
    let mut out = LasFields::new(point_format, extra_len);
    out.reserve(n);
    let mut w = Walk::new(dec, point_format, widths, models);
    for _ in 0..n {
        let r = w.point(&Record::default());
        out.push(&Record { extra: &w.extra, ..r });
        if w.io.overrun() {
            return Err("LAS fields run past the end of the chunk".into());
        }
    }
    Ok((out, gps_ordered))
}

/// A GPS time's place in the order of `f64::total_cmp`, from its bits.
fn time_key(bits: u64) -> u64 {
    if bits >> 63 == 1 {
        !bits
    } else {
        bits | 1 << 63
    }
}

/// The points in order of GPS time, then return number, then their order here; `None` without
/// GPS times. `returns` has one value per point (or is `None`).
pub fn gps_order(fields: &LasFields, returns: Option<&[[u8; 2]]>) -> Option<Vec<usize>> {
    if fields.gps_time.len() != fields.len() || fields.is_empty() {
        return None;
    }
    let key = |i: usize| (time_key(fields.gps_time[i]), returns.and_then(|r| r.get(i)).map_or(0, |r| r[0]));
    let mut order: Vec<usize> = (0..fields.len()).collect();
    order.sort_by_key(|&i| key(i));
    Some(order)
}

/// Whether the points are in strictly increasing GPS time, then return number, so that
/// [`gps_order`] of any of their reorderings gives them back in this order.
pub fn is_gps_ordered(fields: &LasFields, returns: Option<&[[u8; 2]]>) -> bool {
    let key = |i: usize| (time_key(fields.gps_time[i]), returns.and_then(|r| r.get(i)).map_or(0, |r| r[0]));
    fields.gps_time.len() == fields.len() && (1..fields.len()).all(|i| key(i - 1) < key(i))
}

/// The chunks' fields one after another, and whether the source had them in [`gps_order`]; an
/// error names the first chunk (counted in `parts`) whose point format, extra bytes or source
/// order differ from the first's.
pub fn concatenate(
    parts: impl Iterator<Item = (LasFields, bool)>,
) -> Result<Option<(LasFields, bool)>, (usize, String)> {
    let mut all: Option<(LasFields, bool)> = None;
    for (k, (part, ordered)) in parts.enumerate() {
        match &mut all {
            None => all = Some((part, ordered)),
            Some((a, o)) if (a.point_format, a.extra_len, *o) == (part.point_format, part.extra_len, ordered) => {
                a.append(part)
            }
            Some((a, o)) => {
                return Err((
                    k,
                    format!(
                        "LAS fields of point format {} with {} extra bytes (source order by GPS time: {ordered}), \
                         after chunks of format {} with {} ({o})",
                        part.point_format, part.extra_len, a.point_format, a.extra_len
                    ),
                ))
            }
        }
    }
    Ok(all)
}

/// The point format, the number of extra bytes and their fields' widths, which open a chunk's stream.
fn prologue<I: Coder>(io: &mut I, point_format: u8, extra_len: usize, widths: &[u8]) {
    let mut m = UIntModel::default();
    io.uint(&mut m, u64::from(point_format));
    io.uint(&mut m, extra_len as u64);
    io.uint(&mut m, widths.len() as u64);
    for &w in widths {
        io.uint(&mut m, u64::from(w.trailing_zeros()));
    }
}

/// Reads what [`prologue`] wrote: the point format, the number of extra bytes and the widths.
fn read_prologue(dec: &mut Decoder) -> Result<(u8, usize, Vec<u8>), String> {
    let mut m = UIntModel::default();
    let point_format = m.decode(dec);
    let extra_len = m.decode(dec);
    let fields = m.decode(dec);
    if point_format > 10 || extra_len > 65535 || fields > extra_len {
        return Err(format!(
            "LAS fields of point format {point_format} with {extra_len} extra bytes in {fields} fields"
        ));
    }
    let mut widths = Vec::with_capacity(fields as usize);
    for _ in 0..fields {
        let log = m.decode(dec);
        if log > 3 {
            return Err(format!("an extra-bytes field of 2^{log} bytes"));
        }
        widths.push(1u8 << log);
    }
    let total: u64 = widths.iter().map(|&w| u64::from(w)).sum();
    if total != extra_len {
        return Err(format!("extra-bytes fields of {total} bytes for {extra_len} extra bytes"));
    }
    Ok((point_format as u8, extra_len as usize, widths))
}

/// What a field coder needs beyond [`Coder`]: the field the next decisions belong to (for [`cost`]).
pub(crate) trait FieldIo: Coder {
    fn field(&mut self, _field: usize) {}
}

impl FieldIo for Encoder {}

impl FieldIo for Decoder<'_> {}

/// A [`Coder`] that adds up, field by field, what each decision costs, adapting the models as
/// coding does (by coding each bit into a scratch encoder whose bytes are dropped).
pub(crate) struct FieldCost<const N: usize> {
    pub(crate) bits: [f64; N],
    field: usize,
    scratch: Encoder,
}

impl<const N: usize> FieldCost<N> {
    pub(crate) fn new() -> Self {
        FieldCost { bits: [0.0; N], field: 0, scratch: Encoder::new() }
    }
}

impl<const N: usize> Coder for FieldCost<N> {
    fn bit(&mut self, m: &mut BitModel, value: bool) -> bool {
        self.bits[self.field] += m.cost(value);
        self.scratch.bit(m, value);
        value
    }

    fn raw_bit(&mut self, value: bool) -> bool {
        self.bits[self.field] += 1.0;
        value
    }

    fn uniform(&mut self, value: u64, n: u32) -> u64 {
        self.bits[self.field] += f64::from(n);
        value
    }

    fn symbol(&mut self, cum: &[u32], value: usize) -> usize {
        self.bits[self.field] += crate::entropy::symbol_cost(cum, value);
        value
    }
}

impl<const N: usize> FieldIo for FieldCost<N> {
    fn field(&mut self, field: usize) {
        self.field = field;
    }
}

/// `bits`-bit value `v` as a binary tree, most significant bit first, node contexts `m[1..2^bits]`.
pub(crate) fn tree<I: Coder>(io: &mut I, m: &mut [BitModel], bits: u32, v: u32) -> u32 {
    let mut node = 1usize;
    for b in (0..bits).rev() {
        let bit = io.bit(&mut m[node], v >> b & 1 != 0);
        node = node << 1 | bit as usize;
    }
    (node - (1 << bits)) as u32
}

/// A signed integer, zig-zag mapped onto `m`.
fn int<I: Coder>(io: &mut I, m: &mut UIntModel, v: i64) -> i64 {
    let u = io.uint(m, ((v << 1) ^ (v >> 63)) as u64);
    ((u >> 1) as i64) ^ -((u & 1) as i64)
}

/// A value that is usually the last one: a flag in `same`, else its difference in `delta`
/// (zig-zag mapped, less one: it is not zero, so that every i64 difference has a code).
fn same_or_delta<I: Coder>(io: &mut I, same: &mut BitModel, delta: &mut UIntModel, last: i64, v: i64) -> i64 {
    if io.bit(same, v == last) {
        return last;
    }
    let d = v.wrapping_sub(last);
    let u = io.uint(delta, ((d << 1) ^ (d >> 63)) as u64 - u64::from(d != 0)).wrapping_add(1);
    last.wrapping_add(((u >> 1) as i64) ^ -((u & 1) as i64))
}

/// One flight line's state (see the module documentation).
#[derive(Clone, Copy, Default)]
struct Line {
    psid: u16,
    scan: u8,
    angle: i16,
    gps: GpsState,
    /// The line's last distinct GPS times, most recent first, `known` of them so far, and the
    /// scan flags and scan angle of the last point at each.
    recent: [i64; RECENT],
    recent_scan: [(u8, i16); RECENT],
    known: usize,
    /// The pulse period the line's time differences are multiples of (0: none yet), and how many
    /// differences in a row were well below it.
    period: i64,
    below: u8,
    /// The fewest trailing zero bits of the line's time differences so far: many GPS clocks tick
    /// in steps of a power of two of the f64's last bit.
    grain: Option<u32>,
}

/// GPS times a line keeps to predict from.
const RECENT: usize = 32;

/// LASzip's `gpstime11` state: four time sequences (as the i64 bits of the f64), the last
/// difference in each (0: none yet) and how often a time was far off it.
#[derive(Clone, Copy, Default)]
struct GpsState {
    last: [i64; 4],
    diff: [i64; 4],
    extreme: [u8; 4],
    current: usize,
    next: usize,
}

#[derive(Clone)]
struct GpsModels {
    multi: Vec<BitModel>,
    zero: [BitModel; 8],
    residual: [UIntModel; 9],
    low: UIntModel,
    reference: [BitModel; 64],
    near_multi: Vec<BitModel>,
    near_residual: [UIntModel; 4],
    near_low: UIntModel,
    /// The lean models' first decisions: the nearest time is the most recent, by whether the
    /// last point's was; and the time is that one (symbol 0), or one period on (symbol 1), in
    /// the context of the last point's symbol (0, 1, other).
    lean_first_reference: [BitModel; 2],
    lean_near: [[BitModel; 2]; 3],
    last_reference_first: bool,
    last_near: usize,
}

struct Models {
    psid_same: [BitModel; 2],
    psid_known: BitModel,
    psid_rank: [BitModel; 4],
    psid_new: UIntModel,
    scan: [[BitModel; 16]; 16],
    /// The lean models: the scan flags are the reference's (by the reference's flags).
    scan_same: [BitModel; 16],
    angle_same: [BitModel; 2],
    angle: [UIntModel; 2],
    user_same: [BitModel; 2],
    user: [BitModel; 256],
    gps: GpsModels,
    nir: [UIntModel; 4],
    wave_index_same: BitModel,
    wave_index: [BitModel; 256],
    wave_offset: [BitModel; 4],
    wave_offset_delta: UIntModel,
    wave_offset_low: UIntModel,
    wave_ints: [UIntModel; 5],
    extra_same: Vec<BitModel>,
    extra: Vec<UIntModel>,
    extra_byte: Vec<[BitModel; 256]>,
}

struct Walk<'a, I> {
    io: &'a mut I,
    models: ModelSet,
    layout: Layout,
    widths: Vec<u8>,
    m: Box<Models>,
    /// Most recent first.
    lines: [Line; LINES],
    user_was_same: bool,
    psid_was_same: bool,
    user: u8,
    nir: u16,
    nir_class: usize,
    wave: [u8; WAVE_LEN],
    /// The last point's extra-bytes fields, and (decoder) the bytes of the point just decoded.
    extra_last: Vec<u64>,
    extra: Vec<u8>,
}

impl<'a, I: FieldIo> Walk<'a, I> {
    fn new(io: &'a mut I, point_format: u8, widths: Vec<u8>, models: ModelSet) -> Self {
        let m = Box::new(Models {
            psid_same: Default::default(),
            psid_known: BitModel::default(),
            psid_rank: Default::default(),
            psid_new: UIntModel::default(),
            scan: [[BitModel::default(); 16]; 16],
            scan_same: [BitModel::default(); 16],
            angle_same: Default::default(),
            angle: Default::default(),
            user_same: Default::default(),
            user: [BitModel::default(); 256],
            gps: GpsModels {
                multi: vec![BitModel::default(); 1024],
                zero: Default::default(),
                residual: Default::default(),
                low: UIntModel::default(),
                reference: [BitModel::default(); 64],
                near_multi: vec![BitModel::default(); 1024],
                near_residual: Default::default(),
                near_low: UIntModel::default(),
                lean_first_reference: Default::default(),
                lean_near: Default::default(),
                last_reference_first: false,
                last_near: 0,
            },
            nir: Default::default(),
            wave_index_same: BitModel::default(),
            wave_index: [BitModel::default(); 256],
            wave_offset: Default::default(),
            wave_offset_delta: UIntModel::default(),
            wave_offset_low: UIntModel::default(),
            wave_ints: Default::default(),
            extra_same: vec![BitModel::default(); widths.len()],
            extra: vec![UIntModel::default(); widths.len()],
            extra_byte: vec![[BitModel::default(); 256]; widths.len()],
        });
        let extra_len = widths.iter().map(|&w| usize::from(w)).sum();
        Walk {
            io,
            models,
            layout: Layout::of(point_format).unwrap_or(Layout {
                extended: false,
                gps_time: false,
                nir: false,
                wave: false,
            }),
            extra_last: vec![0; widths.len()],
            extra: vec![0; extra_len],
            widths,
            m,
            lines: [Line::default(); LINES],
            user_was_same: false,
            psid_was_same: false,
            user: 0,
            nir: 0,
            nir_class: 0,
            wave: [0; WAVE_LEN],
        }
    }

    /// Codes one point's fields (the decoder passes a default record and gets the decoded one,
    /// its extra bytes in `self.extra`).
    fn point(&mut self, r: &Record) -> Record<'static> {
        let psid = self.point_source_id(r.point_source_id);
        let io = &mut *self.io;
        let m = &mut *self.m;
        let line = &mut self.lines[0];
        // The GPS time first: the point it is predicted from is mostly on the same scan line,
        // with the same scan direction and nearly the same angle.
        let (gps_time, reference) = if self.layout.gps_time {
            io.field(F_GPS);
            let (t, reference) = gps_near(io, &mut m.gps, line, r.gps_time as i64, self.models);
            (t as u64, reference)
        } else {
            (0, None)
        };
        let (last_scan, last_angle) = reference.unwrap_or((line.scan, line.angle));
        io.field(F_SCAN);
        let scan_bits = if self.layout.extended { 4 } else { 2 };
        let lean = self.models == ModelSet::Lean;
        let scan = if lean && io.bit(&mut m.scan_same[usize::from(last_scan)], r.scan == last_scan) {
            last_scan
        } else {
            tree(io, &mut m.scan[usize::from(last_scan)], scan_bits, u32::from(r.scan)) as u8
        };
        line.scan = scan;
        io.field(F_ANGLE);
        let dir = usize::from(scan & 1);
        let angle =
            same_or_delta(io, &mut m.angle_same[dir], &mut m.angle[dir], last_angle.into(), r.scan_angle.into());
        // Legacy ranks are i8, extended angles i16: a corrupt stream's value is cut to fit.
        let angle = if self.layout.extended { angle as i16 } else { i16::from(angle as i8) };
        line.angle = angle;
        if self.layout.gps_time {
            line.recent_scan[0] = (scan, angle);
        }
        io.field(F_USER);
        let was = usize::from(self.user_was_same);
        self.user_was_same = io.bit(&mut m.user_same[was], r.user_data == self.user);
        if !self.user_was_same {
            self.user = tree(io, &mut m.user, 8, u32::from(r.user_data)) as u8;
        }
        let nir = if self.layout.nir {
            io.field(F_NIR);
            let d = int(io, &mut m.nir[self.nir_class], i64::from(r.nir) - i64::from(self.nir));
            self.nir_class = (64 - d.unsigned_abs().leading_zeros() as usize).div_ceil(4).min(3);
            self.nir = (i64::from(self.nir).wrapping_add(d)) as u16;
            self.nir
        } else {
            0
        };
        if self.layout.wave {
            io.field(F_WAVE);
            self.wave = wave(io, m, &self.wave, &r.wave);
        }
        io.field(F_EXTRA);
        let mut at = 0;
        for (k, &w) in self.widths.iter().enumerate() {
            let w = usize::from(w);
            let v = r.extra.get(at..at + w).map_or(0, |b| b.iter().rev().fold(0u64, |v, &b| v << 8 | u64::from(b)));
            // The difference as a signed value of the field's width.
            let shift = 64 - 8 * w as u32;
            let last = self.extra_last[k];
            let d = (v.wrapping_sub(last) << shift) as i64 >> shift;
            // A byte's difference (mod 256) as a tree of its own, as LASzip codes extra bytes; a
            // wider field's as an integer.
            let got = if w == 1 {
                i64::from(tree(io, &mut m.extra_byte[k], 8, d as u32 & 0xff))
            } else {
                same_or_delta(io, &mut m.extra_same[k], &mut m.extra[k], 0, d)
            };
            let v = last.wrapping_add(got as u64) & (u64::MAX >> shift);
            self.extra_last[k] = v;
            self.extra[at..at + w].copy_from_slice(&v.to_le_bytes()[..w]);
            at += w;
        }
        Record {
            gps_time,
            scan_angle: angle,
            user_data: self.user,
            point_source_id: psid,
            scan,
            nir,
            wave: if self.layout.wave { self.wave } else { [0; WAVE_LEN] },
            extra: &[],
        }
    }

    /// The point source id: the last point's, another line's, or a new one; its line moves to the front.
    fn point_source_id(&mut self, psid: u16) -> u16 {
        let io = &mut *self.io;
        let m = &mut *self.m;
        io.field(F_PSID);
        let was = usize::from(self.psid_was_same);
        self.psid_was_same = io.bit(&mut m.psid_same[was], psid == self.lines[0].psid);
        if self.psid_was_same {
            return self.lines[0].psid;
        }
        let rank = (1..LINES).find(|&k| self.lines[k].psid == psid);
        let k = if io.bit(&mut m.psid_known, rank.is_some()) {
            1 + tree(io, &mut m.psid_rank, 2, rank.map_or(0, |k| k as u32 - 1)).min(LINES as u32 - 2) as usize
        } else {
            let d = int(io, &mut m.psid_new, i64::from(psid) - i64::from(self.lines[0].psid));
            // A new line takes the place of the least recent one.
            let last = self.lines[0].psid;
            self.lines[LINES - 1] = Line { psid: (i64::from(last).wrapping_add(d)) as u16, ..Line::default() };
            LINES - 1
        };
        self.lines[..=k].rotate_right(1);
        self.lines[0].psid
    }
}

/// One GPS time of a line: from the nearest of its recent times, as a multiple of its pulse
/// period and a residual, or, far from all of them, by LASzip's `gpstime11` (see [`gps`]).
/// Also returns the scan flags and angle kept with the time it was predicted from, if any.
fn gps_near<I: FieldIo>(
    io: &mut I,
    m: &mut GpsModels,
    line: &mut Line,
    t: i64,
    models: ModelSet,
) -> (i64, Option<(u8, i16)>) {
    let far = |d: i64| i32::try_from(d).is_err();
    let best = (0..line.known)
        .filter(|&r| !far(t.wrapping_sub(line.recent[r])))
        .min_by_key(|&r| t.wrapping_sub(line.recent[r]).unsigned_abs());
    let lean = models == ModelSet::Lean;
    let r = if lean && {
        let ctx = usize::from(m.last_reference_first);
        m.last_reference_first = io.bit(&mut m.lean_first_reference[ctx], best == Some(0));
        m.last_reference_first
    } {
        0
    } else {
        tree(io, &mut m.reference, 6, best.map_or(RECENT as u32, |r| r as u32)) as usize
    };
    let reference = (r < line.known).then(|| line.recent_scan[r]);
    let t = if r >= line.known {
        gps(io, m, &mut line.gps, t)
    } else {
        let base = line.recent[r];
        let d = t.wrapping_sub(base);
        let p = line.period;
        let k = if d == 0 || p == 0 { 0 } else { multiple(d, p).clamp(MINUS, i64::from(MULTI)) };
        let sym = if d == 0 {
            0
        } else if k > 0 {
            k as u32
        } else if k < 0 {
            (i64::from(MULTI) - k) as u32
        } else {
            UNCHANGED
        };
        let sym = if lean {
            let near = &mut m.lean_near[m.last_near];
            let sym = if io.bit(&mut near[0], sym == 0) {
                0
            } else if io.bit(&mut near[1], sym == 1) {
                1
            } else {
                tree(io, &mut m.near_multi, 10, sym)
            };
            m.last_near = sym.min(2) as usize;
            sym
        } else {
            tree(io, &mut m.near_multi, 10, sym)
        };
        let k = match sym {
            0 => None,
            1..=MULTI => Some(i64::from(sym)),
            s_ if s_ < UNCHANGED => Some(i64::from(MULTI) - i64::from(s_)),
            _ => Some(0),
        };
        let d = k.map_or(0, |k| {
            let predicted = p.wrapping_mul(k);
            let ctx = match k {
                1 => 0,
                0 => 3,
                2..=9 => 1,
                _ => 2,
            };
            // The residual above the line's grain, then its bits below it (zero, where the grain holds).
            let g = line.grain.unwrap_or(0).min(40);
            let residual = d.wrapping_sub(predicted);
            let high = int(io, &mut m.near_residual[ctx], residual >> g);
            let low =
                if g > 0 { io.uint(&mut m.near_low, residual as u64 & ((1 << g) - 1)) & ((1 << g) - 1) } else { 0 };
            predicted.wrapping_add(high.wrapping_shl(g) | low as i64)
        });
        if d != 0 {
            line.grain = Some(line.grain.map_or(d.trailing_zeros(), |g| g.min(d.trailing_zeros())));
        }
        // The period: the first difference, then any difference well below it seen thrice running.
        let size = d.unsigned_abs().min(1 << 40) as i64;
        if size > 0 {
            if p == 0 {
                line.period = size;
            } else if 2 * size < p {
                line.below += 1;
                if line.below > 2 {
                    line.period = size;
                    line.below = 0;
                }
            } else {
                line.below = 0;
            }
        }
        base.wrapping_add(d)
    };
    // Most recent first: the time moves (or comes) to the front.
    let at = line.recent[..line.known].iter().position(|&x| x == t).unwrap_or_else(|| {
        line.known = (line.known + 1).min(RECENT);
        line.known - 1
    });
    line.recent[..=at].rotate_right(1);
    line.recent_scan[..=at].rotate_right(1);
    line.recent[0] = t;
    let g = &mut line.gps;
    g.last[g.current] = t;
    (t, reference)
}

/// One GPS time of a line (LASzip's `gpstime11`, see the module documentation).
fn gps<I: FieldIo>(io: &mut I, m: &mut GpsModels, s: &mut GpsState, t: i64) -> i64 {
    let fits = |d: i64| i32::try_from(d).is_ok();
    // A switch to another sequence is followed by the time's code in that one; a corrupt stream
    // that keeps switching gets the sequence's last time.
    for _ in 0..4 {
        let c = s.current;
        let (last, diff) = (s.last[c], s.diff[c]);
        let d = t.wrapping_sub(last);
        let other = (1..4).find(|&i| fits(t.wrapping_sub(s.last[(c + i) & 3])));
        if diff == 0 {
            let sym = if d == 0 {
                0
            } else if fits(d) {
                1
            } else {
                other.map_or(ZERO_FULL, |i| ZERO_FULL + i as u32)
            };
            let sym = tree(io, &mut m.zero, 3, sym);
            match sym {
                0 => return last,
                1 => {
                    let d = int(io, &mut m.residual[0], d);
                    s.diff[c] = d;
                    s.extreme[c] = 0;
                    s.last[c] = last.wrapping_add(d);
                    return s.last[c];
                }
                ZERO_FULL => return full(io, m, s, t),
                _ => s.current = (c + (sym - ZERO_FULL) as usize) & 3,
            }
            continue;
        }
        let multi = if d == 0 || !fits(d) { 0 } else { multiple(d, diff) };
        let sym = if d == 0 {
            UNCHANGED
        } else if !fits(d) {
            other.map_or(CODE_FULL, |i| CODE_FULL + i as u32)
        } else if multi >= 1 {
            multi.min(i64::from(MULTI)) as u32
        } else if multi < 0 {
            (i64::from(MULTI) - multi.max(MINUS)) as u32
        } else {
            0
        };
        let sym = tree(io, &mut m.multi, 10, sym);
        match sym {
            UNCHANGED => return last,
            CODE_FULL => return full(io, m, s, t),
            s_ if s_ > CODE_FULL => {
                s.current = (c + (s_ - CODE_FULL) as usize) & 3;
                continue;
            }
            _ => {}
        }
        // A multiple of the last difference and the residual from it.
        let (multi, ctx) = match sym {
            0 => (0, 7),
            1 => (1, 1),
            2..=9 => (i64::from(sym), 2),
            s_ if s_ < MULTI => (i64::from(s_), 3),
            MULTI => (i64::from(MULTI), 4),
            s_ if i64::from(s_) < i64::from(MULTI) - MINUS => (i64::from(MULTI) - i64::from(s_), 5),
            _ => (MINUS, 6),
        };
        let predicted = diff.wrapping_mul(multi);
        let d = predicted.wrapping_add(int(io, &mut m.residual[ctx], d.wrapping_sub(predicted)));
        if ctx == 1 {
            s.extreme[c] = 0;
        } else if matches!(ctx, 4 | 6 | 7) {
            s.extreme[c] += 1;
            if s.extreme[c] > 3 {
                s.diff[c] = d;
                s.extreme[c] = 0;
            }
        }
        s.last[c] = last.wrapping_add(d);
        return s.last[c];
    }
    s.last[s.current]
}

/// `d / diff` rounded to the nearest integer (`diff` is not zero; the encoder's choice only).
fn multiple(d: i64, diff: i64) -> i64 {
    let (d, diff) = if diff < 0 { (-i128::from(d), -i128::from(diff)) } else { (i128::from(d), i128::from(diff)) };
    (2 * d + diff).div_euclid(2 * diff).clamp(-1 << 40, 1 << 40) as i64
}

/// A time far from every sequence: a new sequence, in place of the oldest, with the time's high
/// 32 bits as a difference from the current sequence's and its low 32 bits as they are.
fn full<I: FieldIo>(io: &mut I, m: &mut GpsModels, s: &mut GpsState, t: i64) -> i64 {
    let last = s.last[s.current];
    let high = (last >> 32).wrapping_add(int(io, &mut m.residual[8], (t >> 32).wrapping_sub(last >> 32)));
    let low = io.uint(&mut m.low, t as u64 & 0xffff_ffff) & 0xffff_ffff;
    s.next = (s.next + 1) & 3;
    s.current = s.next;
    let c = s.current;
    s.last[c] = high << 32 | low as i64;
    s.diff[c] = 0;
    s.extreme[c] = 0;
    s.last[c]
}

/// A wave-packet descriptor (see the module documentation), from the last point's.
fn wave<I: FieldIo>(io: &mut I, m: &mut Models, last: &[u8; WAVE_LEN], w: &[u8; WAVE_LEN]) -> [u8; WAVE_LEN] {
    let mut out = [0u8; WAVE_LEN];
    let index = if io.bit(&mut m.wave_index_same, w[0] == last[0]) {
        last[0]
    } else {
        tree(io, &mut m.wave_index, 8, u32::from(w[0])) as u8
    };
    out[0] = index;
    let u64_at = |b: &[u8; WAVE_LEN], at: usize| u64::from_le_bytes(std::array::from_fn(|k| b[at + k]));
    let u32_at = |b: &[u8; WAVE_LEN], at: usize| u32::from_le_bytes(std::array::from_fn(|k| b[at + k]));
    let (offset, last_offset, last_size) = (u64_at(w, 1), u64_at(last, 1), u64::from(u32_at(last, 9)));
    let next = last_offset.wrapping_add(last_size);
    let d = offset.wrapping_sub(next) as i64;
    let sym = if offset == last_offset {
        0
    } else if offset == next {
        1
    } else if i32::try_from(d).is_ok() {
        2
    } else {
        3
    };
    let offset = match tree(io, &mut m.wave_offset, 2, sym) {
        0 => last_offset,
        1 => next,
        2 => next.wrapping_add(int(io, &mut m.wave_offset_delta, d) as u64),
        _ => {
            let high = io.uint(&mut m.wave_offset_delta, offset >> 32);
            let low = io.uint(&mut m.wave_offset_low, offset & 0xffff_ffff);
            high << 32 | low & 0xffff_ffff
        }
    };
    out[1..9].copy_from_slice(&offset.to_le_bytes());
    // Packet size, return point location, x(t), y(t), z(t): 32 bits each.
    for (k, at) in [9, 13, 17, 21, 25].into_iter().enumerate() {
        let (v, prev) = (u32_at(w, at), u32_at(last, at));
        let d = int(io, &mut m.wave_ints[k], i64::from(v.wrapping_sub(prev) as i32));
        out[at..at + 4].copy_from_slice(&prev.wrapping_add(d as u32).to_le_bytes());
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::*;

    /// The fields coded and decoded with each set of models; the decoded fields (the same with
    /// both, else it fails) and the bytes of the bitwise ones.
    fn round_trip(fields: &LasFields, widths: &[u8], order: &[usize]) -> (LasFields, usize) {
        let mut out: Option<(LasFields, usize)> = None;
        for models in [ModelSet::Bitwise, ModelSet::Lean] {
            let mut enc = Encoder::new();
            encode_with(&mut enc, fields, widths, true, order.iter().copied(), models);
            let bytes = enc.finish();
            let (back, ordered) = decode_with(&mut Decoder::new(&bytes), order.len(), u64::MAX, models).unwrap();
            assert!(ordered);
            match &out {
                None => out = Some((back, bytes.len())),
                Some((first, _)) => assert_eq!(&back, first, "{models:?}"),
            }
        }
        out.unwrap()
    }

    /// Fields of every kind a format holds, from a simple model of an airborne scan: two flight
    /// lines, pulses at a fixed rate with up to three returns, a mirror swinging back and forth.
    fn synthetic(point_format: u8, n: usize, widths: &[u8]) -> LasFields {
        let extra_len = widths.iter().map(|&w| usize::from(w)).sum();
        let mut f = LasFields::new(point_format, extra_len);
        let extended = point_format >= 6;
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut rand = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed
        };
        for i in 0..n {
            let line = (i / 700) % 2;
            let pulse = i / 2;
            let t = 3.1e8 + line as f64 * 600.0 + pulse as f64 * 1e-5;
            let phase = (pulse % 400) as i64 - 200;
            let angle = if extended { (phase * 37) as i16 } else { (phase / 7) as i16 };
            let mut extra = vec![0u8; extra_len];
            let mut at = 0;
            for &w in widths {
                let v = (i as u64 * 3 + rand() % 4).to_le_bytes();
                extra[at..at + usize::from(w)].copy_from_slice(&v[..usize::from(w)]);
                at += usize::from(w);
            }
            let channel = if extended { (rand() % 4) as u8 } else { 0 };
            let wave: [u8; WAVE_LEN] = std::array::from_fn(|k| if k == 0 { 1 } else { (rand() >> (k % 7)) as u8 });
            f.push(&Record {
                gps_time: if rand() % 50 == 0 { (rand() as f64).to_bits() } else { t.to_bits() },
                scan_angle: angle,
                user_data: if rand() % 10 == 0 { rand() as u8 } else { 7 },
                point_source_id: 100 + line as u16 + if rand() % 100 == 0 { 1000 } else { 0 },
                scan: ((phase > 0) as u8) | ((phase.abs() == 200) as u8) << 1 | channel << 2,
                nir: (20_000 + (rand() % 500) as i64 + phase * 3) as u16,
                wave,
                extra: &extra,
            });
        }
        f
    }

    #[test]
    fn every_point_format_round_trips_in_any_order() {
        for pf in 0..=10u8 {
            for widths in [vec![], vec![1, 2, 4, 8, 1]] {
                let f = synthetic(pf, 3000, &widths);
                let forward: Vec<usize> = (0..f.len()).collect();
                // Every third point, backwards: the decoded fields are the coded points' in that order.
                let scrambled: Vec<usize> = (0..f.len()).rev().step_by(3).collect();
                for order in [forward, scrambled] {
                    let (back, _) = round_trip(&f, &widths, &order);
                    back.check(order.len()).unwrap();
                    for (k, &i) in order.iter().enumerate() {
                        assert_eq!(back.record(k), f.record(i), "PF {pf}, widths {widths:?}, point {i}");
                    }
                }
            }
        }
    }

    #[test]
    fn extreme_values_round_trip() {
        let mut f = LasFields::new(10, 8);
        let values = [0u64, 1, u64::MAX, 1 << 63, (1 << 63) - 1, f64::NAN.to_bits(), 0x7ff8_dead_beef_0001];
        for (k, &v) in values.iter().chain(values.iter().rev()).enumerate() {
            let extra = v.to_le_bytes();
            f.push(&Record {
                gps_time: v,
                scan_angle: [i16::MIN, i16::MAX, 0, -1][k % 4],
                user_data: v as u8,
                point_source_id: v as u16,
                scan: (v % 16) as u8,
                nir: (v >> 7) as u16,
                wave: std::array::from_fn(|j| (v >> (j % 8 * 8)) as u8),
                extra: &extra,
            });
        }
        for widths in [vec![8], vec![1; 8], vec![4, 2, 1, 1]] {
            let order: Vec<usize> = (0..f.len()).collect();
            let (back, _) = round_trip(&f, &widths, &order);
            assert_eq!(back, f, "{widths:?}");
        }
    }

    #[test]
    fn costs_add_up_to_about_the_coded_size() {
        let widths = vec![2, 4];
        let f = synthetic(8, 20_000, &widths);
        let order: Vec<usize> = (0..f.len()).collect();
        let (_, bytes) = round_trip(&f, &widths, &order);
        let bits: f64 = cost(&f, &widths, order.iter().copied()).iter().sum();
        assert!((bits / 8.0 - bytes as f64).abs() < 0.01 * bytes as f64 + 16.0, "{bits} bits, {bytes} bytes");
        // Regular pulses in one of two lines: the GPS time costs a few bits a point, not 64.
        let per_field = cost(&f, &widths, order.iter().copied());
        assert!(per_field[F_GPS] < 8.0 * f.len() as f64, "{per_field:?}");
    }

    #[test]
    fn corrupt_streams_are_errors_or_values_never_panics() {
        let f = synthetic(10, 500, &[2, 1]);
        for models in [ModelSet::Bitwise, ModelSet::Lean] {
            let mut enc = Encoder::new();
            encode_with(&mut enc, &f, &[2, 1], false, 0..f.len(), models);
            let bytes = enc.finish();
            let mut seed = 1u64;
            for _ in 0..300 {
                let mut b = bytes.clone();
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
                let at = (seed >> 33) as usize % b.len();
                b[at] ^= 1 << (seed >> 60 & 7);
                if let Ok((out, _)) = decode_with(&mut Decoder::new(&b), f.len(), u64::MAX, models) {
                    out.check(f.len()).unwrap();
                }
            }
        }
    }

    #[test]
    fn the_lean_models_code_regular_pulses_in_as_few_bits() {
        let f = synthetic(3, 20_000, &[]);
        let order = || 0..f.len();
        let bits = |models| cost_with(&f, &[], order(), models).iter().sum::<f64>();
        let (bitwise, lean) = (bits(ModelSet::Bitwise), bits(ModelSet::Lean));
        assert!(lean < bitwise * 1.02, "lean {lean} bits, bitwise {bitwise}");
    }

    #[test]
    fn extra_bytes_vlr_gives_the_field_widths() {
        let descriptor = |data_type: u8, options: u8| {
            let mut d = vec![0u8; 192];
            d[2] = data_type;
            d[3] = options;
            d
        };
        let data = [descriptor(3, 0), descriptor(10, 0), descriptor(0, 3), descriptor(25, 0)].concat();
        let vlr = LasVlr { user_id: "LASF_Spec".into(), record_id: 4, description: String::new(), data };
        // u16, f64 (eight bytes), three untyped bytes, three u32 (type 25: an array of three of type 5).
        let ones = |n| vec![1u8; n];
        assert_eq!(extra_widths(std::slice::from_ref(&vlr), 25), [vec![2], ones(11), vec![4, 4, 4]].concat());
        // Fewer bytes than described: the fields that fit; more: one-byte fields for the rest.
        assert_eq!(extra_widths(std::slice::from_ref(&vlr), 11), [vec![2], ones(8), vec![1]].concat());
        assert_eq!(extra_widths(std::slice::from_ref(&vlr), 27), [vec![2], ones(11), vec![4, 4, 4, 1, 1]].concat());
        assert_eq!(extra_widths(&[], 3), vec![1, 1, 1]);
    }
}
