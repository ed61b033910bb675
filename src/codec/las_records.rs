//! The records layout (spec §8.12, 1.14): a chunk is a run of consecutive source points, coded
//! point after point in the source's order, so that a LAS tile decodes to its records in their
//! own order and a chunk codes no path. The models follow LASzip's `point10` (x and y from the
//! median of recent differences, z from the last height of the same kind of return, contexts
//! from the bit lengths of the other axes' residuals) and add two predictions of their own:
//! - a later return of a pulse lies on the ray of its earlier returns: its height difference
//!   from the previous return comes first, and its x and y differences are predicted from it by
//!   the ray of the last later return (the ratio of its x, y to its z difference, in integers);
//! - a pulse's first return is predicted from the previous pulse's first return, by the median
//!   of the last five such steps; its height from the last first return of a pulse with as many
//!   returns (one, or more: ground and roofs, or canopy).
//!
//! Then the attributes (returns before the positions, as they pick the prediction), each from
//! the previous point's or the last of its kind of return, and the LAS fields (spec §8.11) in
//! the same order. Every value is an integer: the decoder computes exactly what the encoder did.

use super::attributes::{Attributes, PointValues};
use super::las_fields::{tree, FieldIo, ModelSet};
use crate::cloud::Attribute;
use crate::entropy::{BitModel, Coder, UIntModel};
use crate::symbol_coder::Symbols16;

/// The fields whose bits [`RecordWalk`] reports to a [`FieldIo`], in this order (the LAS fields
/// follow).
pub const FIELD_NAMES: [&str; 8] = ["x", "y", "z", "intensity", "returns", "class", "flags", "colour"];
const F_X: usize = 0;
const F_Y: usize = 1;
const F_Z: usize = 2;
const F_INTENSITY: usize = 3;
const F_RETURNS: usize = 4;
const F_CLASS: usize = 5;
const F_FLAGS: usize = 6;
const F_COLOUR: usize = 7;

/// Residuals lie below this: positions lie below 2^41 cells (spec §3), and every residual is a
/// difference of two values below 2^42 (lengths up to 63 are coded).
const MAX_RESIDUAL: u64 = 1 << 62;
/// Mantissa bits below a residual's leading one coded with contexts (the rest at 1/2), by
/// [`ModelSet`]: the lean models code fewer, and the rest in one step.
const MANTISSA_CONTEXT_BITS: u32 = 8;
const LEAN_MANTISSA_CONTEXT_BITS: u32 = 1;
/// Bit lengths whose mantissas have contexts of their own; longer ones share the last.
const MANTISSA_LENGTHS: usize = 24;
/// Context classes of a residual's bit length (per model).
const LENGTH_CONTEXTS: usize = 32;

/// A signed residual: its bit length (0 for zero; a tree of four binary decisions in one of
/// [`LENGTH_CONTEXTS`] contexts, whose 15 is followed by a tree of six for the length less 15), its sign, then the bits below its leading one, the top
/// [`MANTISSA_CONTEXT_BITS`] of them in a binary tree per bit length.
#[derive(Clone)]
struct Residual {
    /// Per context: the short tree's nodes (1..16), then the long one's (16 + 1..64).
    length: Vec<[BitModel; 80]>,
    /// The lean models: the short tree's length as one symbol, per context.
    lean_length: Vec<Symbols16>,
    sign: [BitModel; 64],
    mantissa: Vec<[BitModel; 1 << MANTISSA_CONTEXT_BITS]>,
}

impl Default for Residual {
    fn default() -> Self {
        Residual {
            length: vec![[BitModel::default(); 80]; LENGTH_CONTEXTS],
            lean_length: vec![Symbols16::default(); LENGTH_CONTEXTS],
            sign: [BitModel::default(); 64],
            mantissa: vec![[BitModel::default(); 1 << MANTISSA_CONTEXT_BITS]; MANTISSA_LENGTHS],
        }
    }
}

/// A bit length as a context class below 16.
fn class(k: u32) -> usize {
    k.min(15) as usize
}

impl Residual {
    /// Codes `v` (the encoder's value; its magnitude below 2^62) in context `ctx` (below
    /// [`LENGTH_CONTEXTS`]); returns the value coded and its bit length.
    fn code<C: Coder>(&mut self, c: &mut C, set: ModelSet, ctx: usize, v: i64) -> (i64, u32) {
        let magnitude = v.unsigned_abs();
        debug_assert!(magnitude < MAX_RESIDUAL, "residual {v}");
        // Lengths below 15 in four decisions, 15 and above (rare: far jumps) in six more.
        let length = 64 - magnitude.leading_zeros();
        let models = &mut self.length[ctx];
        let short = match set {
            ModelSet::Lean => self.lean_length[ctx].code(c, length.min(15) as usize) as u32,
            ModelSet::Bitwise => tree(c, &mut models[..16], 4, length.min(15)),
        };
        let k = if short < 15 { short } else { 15 + tree(c, &mut models[16..], 6, length - 15).min(48) };
        if k == 0 {
            return (0, 0);
        }
        let negative = c.bit(&mut self.sign[k as usize], v < 0);
        let below = k - 1;
        let contexts = if set == ModelSet::Lean { LEAN_MANTISSA_CONTEXT_BITS } else { MANTISSA_CONTEXT_BITS };
        let top = below.min(contexts);
        let models = &mut self.mantissa[(k as usize - 1).min(MANTISSA_LENGTHS - 1)];
        let mut m = 1u64;
        let mut node = 1usize;
        for b in (below - top..below).rev() {
            let bit = c.bit(&mut models[node], magnitude >> b & 1 != 0);
            node = node << 1 | bit as usize;
            m = m << 1 | bit as u64;
        }
        let rest = below - top;
        if set == ModelSet::Lean {
            m = m << rest | c.uniform(magnitude, rest);
        } else {
            for b in (0..rest).rev() {
                m = m << 1 | c.raw_bit(magnitude >> b & 1 != 0) as u64;
            }
        }
        let v = m as i64;
        (if negative { v.wrapping_neg() } else { v }, k)
    }
}

/// An 8-bit value that mostly repeats: whether it is the previous one (in one of 64 contexts),
/// else a binary tree in the context of the previous value.
#[derive(Clone)]
struct Symbol {
    same: [BitModel; 64],
    trees: Vec<Option<Box<[BitModel; 256]>>>,
}

impl Default for Symbol {
    fn default() -> Self {
        Symbol { same: [BitModel::default(); 64], trees: vec![None; 256] }
    }
}

impl Symbol {
    fn code<C: Coder>(&mut self, c: &mut C, ctx: usize, last: u8, v: u8) -> u8 {
        if c.bit(&mut self.same[ctx], v == last) {
            return last;
        }
        self.other(c, last, v)
    }

    /// [`Symbol::code`] with a second guess: whether it is `next` (in context `next_model`),
    /// before the tree.
    fn code_or_next<C: Coder>(&mut self, c: &mut C, ctx: usize, last: u8, next: (u8, &mut BitModel), v: u8) -> u8 {
        if c.bit(&mut self.same[ctx], v == last) {
            return last;
        }
        if c.bit(next.1, v == next.0) {
            return next.0;
        }
        self.other(c, last, v)
    }

    /// A value other than `last`: a binary tree in the context of `last`.
    fn other<C: Coder>(&mut self, c: &mut C, last: u8, v: u8) -> u8 {
        let t = self.trees[usize::from(last)].get_or_insert_with(|| Box::new([BitModel::default(); 256]));
        tree(c, &mut t[..], 8, u32::from(v)) as u8
    }
}

/// Median of five.
fn median5(h: &[i64; 5]) -> i64 {
    let mut s = *h;
    s.sort_unstable();
    s[2]
}

/// A history of the last five steps of one kind, for their median.
#[derive(Clone, Copy, Default)]
struct Steps {
    last: [i64; 5],
    next: usize,
}

impl Steps {
    fn median(&self) -> i64 {
        median5(&self.last)
    }

    fn push(&mut self, d: i64) {
        self.last[self.next] = d;
        self.next = (self.next + 1) % 5;
    }
}

/// One point of a chunk as the records layout codes it: its grid cell (relative to the file's
/// origin) and its attribute values.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RecordPoint {
    pub cell: [i64; 3],
    pub(super) values: PointValues,
}

/// The models and state of one chunk's points (spec §8.12), fresh at each chunk.
pub(super) struct RecordWalk {
    attributes: Attributes,
    models: ModelSet,
    first: UIntModel,
    /// Pulse starts: x, y and z.
    start: [Residual; 3],
    start_steps: [Steps; 2],
    /// Later returns: z, then x and y from the ray.
    later: [Residual; 3],
    later_z_steps: [Steps; 4],
    intensity: Residual,
    returns: Symbol,
    /// The lean models: a return other than the last point's is the next of its pulse (or the
    /// first of the next pulse, with as many returns), in the same contexts.
    returns_next: [BitModel; 64],
    class: Symbol,
    flags: Symbol,
    colour: Residual,
    /// The previous point, the last pulse start, its residuals' bit lengths, the last start's
    /// height by kind (one return, more), the last later return's ray (x, y, z differences).
    last: Option<RecordPoint>,
    last_start: [i64; 3],
    start_bits: [u32; 3],
    start_height: [Option<i64>; 2],
    later_bits: [u32; 3],
    ray: [i64; 3],
    /// The last intensity by kind of return (see [`kind`]).
    last_intensity: [u16; 4],
}

/// The kind of return: 0 single, 1 first of several, 2 intermediate, 3 last of several (from a
/// returns symbol: number × 16 + return number).
fn kind(returns: u8) -> usize {
    let (r, n) = (returns & 15, returns >> 4);
    if n <= 1 {
        0
    } else if r <= 1 {
        1
    } else if r < n {
        2
    } else {
        3
    }
}

/// `a * b / c` rounded to the nearest (ties away from zero), in 128 bits; 0 where `c` is 0.
fn scaled(a: i64, b: i64, c: i64) -> i64 {
    if c == 0 {
        return 0;
    }
    let (p, c) = (i128::from(a) * i128::from(b), i128::from(c));
    let q = (p.abs() + c.abs() / 2) / c.abs();
    let q = if (p < 0) != (c < 0) { -q } else { q };
    q.clamp(-(1 << 42), 1 << 42) as i64
}

/// The smallest height difference between two returns of a pulse whose ray predicts the next.
const MIN_RAY_HEIGHT: i64 = 4;

impl RecordWalk {
    pub(super) fn new(attributes: Attributes, models: ModelSet) -> RecordWalk {
        RecordWalk {
            attributes,
            models,
            first: UIntModel::default(),
            start: Default::default(),
            start_steps: Default::default(),
            later: Default::default(),
            later_z_steps: Default::default(),
            intensity: Residual::default(),
            returns: Symbol::default(),
            returns_next: [BitModel::default(); 64],
            class: Symbol::default(),
            flags: Symbol::default(),
            colour: Residual::default(),
            last: None,
            last_start: [0; 3],
            start_bits: [0; 3],
            start_height: [None; 2],
            later_bits: [0; 3],
            ray: [0; 3],
            last_intensity: [0; 4],
        }
    }

    /// Codes point `p` (the encoder's; a decoder passes anything) and returns the point coded.
    pub(super) fn point<C: FieldIo>(&mut self, c: &mut C, p: &RecordPoint) -> RecordPoint {
        let a = self.attributes;
        let last = self.last.unwrap_or_default();
        let mut out = RecordPoint::default();
        let v = &mut out.values;
        if a.has(Attribute::Returns) {
            c.field(F_RETURNS);
            let ctx = usize::from((last.values.returns & 7) | (last.values.returns >> 4).min(7) << 3);
            let (lr, ln) = (last.values.returns & 15, last.values.returns >> 4);
            v.returns = match self.models {
                ModelSet::Lean => {
                    let next = (if lr < ln { lr + 1 } else { 1 }) | ln << 4;
                    let next = (next, &mut self.returns_next[ctx]);
                    self.returns.code_or_next(c, ctx, last.values.returns, next, p.values.returns)
                }
                ModelSet::Bitwise => self.returns.code(c, ctx, last.values.returns, p.values.returns),
            };
        }
        let (r, n) = (v.returns & 15, v.returns >> 4);
        let later = a.has(Attribute::Returns) && r >= 2 && self.last.is_some();
        out.cell = match self.last {
            None => {
                c.field(F_X);
                let cell = std::array::from_fn(|k| c.uint(&mut self.first, p.cell[k].max(0) as u64) as i64);
                self.last_start = cell;
                cell
            }
            Some(_) if later => self.later_cell(c, &last.cell, p.cell, r),
            Some(_) => self.start_cell(c, p.cell, n > 1),
        };
        let k = kind(v.returns);
        if a.has(Attribute::Intensity) {
            c.field(F_INTENSITY);
            let predicted = i64::from(self.last_intensity[k]);
            let ctx = k * 8 + class(self.later_bits[2].max(self.start_bits[2])).min(7);
            let d = self.intensity.code(c, self.models, ctx, i64::from(p.values.intensity) - predicted).0;
            v.intensity = predicted.wrapping_add(d) as u16;
            self.last_intensity[k] = v.intensity;
        }
        if a.has(Attribute::Classification) {
            c.field(F_CLASS);
            v.class =
                self.class.code(c, k * 16 + usize::from(last.values.class).min(15), last.values.class, p.values.class);
        }
        if a.has(Attribute::Flags) {
            c.field(F_FLAGS);
            v.flags = self.flags.code(c, usize::from(last.values.flags).min(15), last.values.flags, p.values.flags);
        }
        if a.has(Attribute::Colour) {
            c.field(F_COLOUR);
            for ch in 0..3 {
                let prev = i64::from(last.values.colour[ch]);
                let d = self.colour.code(c, self.models, ch, i64::from(p.values.colour[ch]) - prev).0;
                v.colour[ch] = prev.wrapping_add(d) as u16;
            }
        }
        self.last = Some(out);
        out
    }

    /// A pulse's first return (or a point without returns): from the last pulse start.
    fn start_cell<C: FieldIo>(&mut self, c: &mut C, p: [i64; 3], several: bool) -> [i64; 3] {
        let s = usize::from(several);
        let from = self.last_start;
        c.field(F_X);
        let px = from[0].wrapping_add(self.start_steps[0].median());
        let (dx, kx) = self.start[0].code(c, self.models, s * 16 + class(self.start_bits[0]), p[0].wrapping_sub(px));
        c.field(F_Y);
        let py = from[1].wrapping_add(self.start_steps[1].median());
        let (dy, ky) = self.start[1].code(c, self.models, s * 16 + class(kx), p[1].wrapping_sub(py));
        c.field(F_Z);
        let pz = self.start_height[s].unwrap_or(from[2]);
        let (dz, kz) = self.start[2].code(c, self.models, s * 16 + class((kx + ky) / 2), p[2].wrapping_sub(pz));
        let cell = [px.wrapping_add(dx), py.wrapping_add(dy), pz.wrapping_add(dz)];
        self.start_steps[0].push(cell[0].wrapping_sub(from[0]));
        self.start_steps[1].push(cell[1].wrapping_sub(from[1]));
        self.start_height[s] = Some(cell[2]);
        self.start_bits = [kx, ky, kz];
        self.last_start = cell;
        cell
    }

    /// Return `r` > 1 of a pulse: its height from the previous point's, then x and y on the ray.
    fn later_cell<C: FieldIo>(&mut self, c: &mut C, from: &[i64; 3], p: [i64; 3], r: u8) -> [i64; 3] {
        let steps = &mut self.later_z_steps[usize::from(r.min(5) - 2)];
        c.field(F_Z);
        let pz = from[2].wrapping_add(steps.median());
        let ctx = usize::from(r.min(5) - 2) * 8 + class(self.later_bits[2]).min(7);
        let (dz, kz) = self.later[2].code(c, self.models, ctx, p[2].wrapping_sub(pz));
        let z = pz.wrapping_add(dz);
        let height = z.wrapping_sub(from[2]);
        steps.push(height);
        let [rx, ry, rz] = self.ray;
        c.field(F_X);
        let px = from[0].wrapping_add(scaled(height, rx, rz));
        let (dx, kx) = self.later[0].code(c, self.models, class(kz), p[0].wrapping_sub(px));
        c.field(F_Y);
        let py = from[1].wrapping_add(scaled(height, ry, rz));
        let (dy, ky) = self.later[1].code(c, self.models, 16 + class(kx), p[1].wrapping_sub(py));
        let cell = [px.wrapping_add(dx), py.wrapping_add(dy), z];
        if height.abs() >= MIN_RAY_HEIGHT {
            self.ray = [cell[0].wrapping_sub(from[0]), cell[1].wrapping_sub(from[1]), height];
        }
        self.later_bits = [kx, ky, kz];
        cell
    }
}

/// A cloud's grid at `step` from its lowest corner, as the encoder quantises its points (per
/// point, so that each chunk does its own on its thread).
#[derive(Clone, Copy)]
pub(super) struct CellGrid {
    lo: [f64; 3],
    step: f64,
}

impl CellGrid {
    pub(super) fn of(cloud: &crate::PointCloud, step: f64) -> CellGrid {
        CellGrid::from(cloud.bounds().map_or([0.0; 3], |b| b.0), step)
    }

    /// The grid from the cloud's lowest corner `lo`, where the caller has it (one pass less).
    pub(super) fn from(lo: [f64; 3], step: f64) -> CellGrid {
        CellGrid { lo, step }
    }

    pub(super) fn cell(&self, p: &[f64; 3]) -> [i64; 3] {
        std::array::from_fn(|a| ((p[a] - self.lo[a]) / self.step).round() as i64)
    }
}

/// Bits each of [`FIELD_NAMES`] takes in the records layout of `cloud` with `opts` (chunks of
/// `opts.chunk_points` consecutive points), the LAS fields not included.
pub fn cost(cloud: &crate::PointCloud, opts: &super::EncodeOptions) -> [f64; FIELD_NAMES.len()] {
    let (values, _, attributes) = super::attributes::Quantised::of(cloud, opts);
    let grid = CellGrid::of(cloud, opts.step);
    let mut io = super::las_fields::FieldCost::<{ FIELD_NAMES.len() }>::new();
    for run in (0..cloud.len()).collect::<Vec<_>>().chunks(opts.chunk_points.max(1)) {
        let mut walk = RecordWalk::new(attributes, super::records_encoder::records_models(opts));
        for &i in run {
            walk.point(&mut io, &RecordPoint { cell: grid.cell(&cloud.positions[i]), values: values.at(i as u32) });
        }
    }
    io.bits
}
