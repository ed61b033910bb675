//! The `direct` voxel mode (spec §8.3): the points of one voxel as integer grid cells inside it,
//! coded as a binary trie over the bits of the cells' keys, so every point (duplicates included)
//! survives.
//!
//! Each trie node halves its box along one axis. Nodes carry no point counts (coding exact counts
//! cost more than it saved); a node is only known to hold exactly one point (a lone node), at least
//! two (`Many`), or at least one (`Unknown`: the voxel's root and both halves of a node whose points
//! fall on both sides). An `Unknown` node codes one flag, "a single point?"; a lone node codes the
//! rest of its point's bits one by one; a `Many` node codes whether both halves hold points and, if
//! not, which one does. A leaf cell codes how many points share it. Every decision is one adaptive
//! binary context (spec §7), chosen by the axis, the scale and a neighbourhood feature: on which side
//! of the split the cells already coded just beside and below the node lie (spec §8.3.3). Those cells
//! are exact (depth-first order codes the whole -x/-y/-z side of a node first) and reach into the
//! neighbouring voxels, so a small voxel costs little more than a large one.

use crate::entropy::{BitModel, Coder, Cost, Decoder, UIntModel};
use std::ops::Range;

/// Deepest trie: in-voxel coordinates have at most 20 bits per axis (spec §3 `voxel_cells`).
pub const MAX_DEPTH: usize = 60;

/// The trie shape shared by all voxels of a file, derived from `voxel_cells` (spec §8.3.1).
#[derive(Debug, Clone)]
pub struct Shape {
    cells: [u32; 3],
    /// Bits per axis: the smallest b with 2^b >= cells.
    bits: [u32; 3],
    /// Number of trie levels: bits[0] + bits[1] + bits[2].
    depth: usize,
    /// For trie level t (0 = root), the axis it halves and which bit of that axis it decides.
    axis: [u8; MAX_DEPTH],
    bit: [u8; MAX_DEPTH],
}

impl Shape {
    pub fn new(cells: [u32; 3]) -> Shape {
        let bits = cells.map(|c| 32 - (c.max(1) - 1).leading_zeros());
        let top = bits.iter().copied().max().unwrap_or(0);
        let mut axis = [0u8; MAX_DEPTH];
        let mut bit = [0u8; MAX_DEPTH];
        let mut t = 0;
        // Most significant bits first; at each bit position z, then y, then x (spec §8.3.1).
        for b in (0..top).rev() {
            for a in (0..3).rev() {
                if bits[a] > b {
                    axis[t] = a as u8;
                    bit[t] = b as u8;
                    t += 1;
                }
            }
        }
        Shape { cells, bits, depth: t, axis, bit }
    }

    /// The key of an in-voxel cell: its coordinate bits in trie order, so that sorting by key is
    /// the trie's depth-first order, which is the decoder's output order (spec §8.3.6).
    pub fn key(&self, c: [u32; 3]) -> u64 {
        let mut key = 0u64;
        for t in 0..self.depth {
            key = (key << 1) | ((c[self.axis[t] as usize] >> self.bit[t]) & 1) as u64;
        }
        key
    }

    /// Inverse of [`Shape::key`]; `None` when the cell lies outside the voxel.
    pub fn cell(&self, key: u64) -> Option<[u32; 3]> {
        let mut c = [0u32; 3];
        for t in 0..self.depth {
            let b = (key >> (self.depth - 1 - t)) & 1;
            c[self.axis[t] as usize] |= (b as u32) << self.bit[t];
        }
        (0..3).all(|a| c[a] < self.cells[a]).then_some(c)
    }

    /// Cells per voxel on each axis (spec §3 `voxel_cells`).
    pub fn cells(&self) -> [u32; 3] {
        self.cells
    }

    pub fn bits(&self) -> [u32; 3] {
        self.bits
    }

    /// An upper bound on the cells the neighbourhood lists of one chunk of `n` points can hold at
    /// once: the lists kept along one root-to-leaf path, where a level-t list holds distinct cells
    /// of a box of 8 times the node's volume, and at most `n` (spec §8.3.3).
    pub fn scratch_cells(&self, n: u64) -> u64 {
        (0..=self.depth).map(|t| n.min(8u64 << (self.depth - t).min(56))).fold(0, u64::saturating_add)
    }
}

/// What a trie node is known to hold (spec §8.3.2); a node known to hold exactly one point is
/// coded by [`Walk::lone`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// At least one point.
    Unknown,
    /// At least two points.
    Many,
}

/// Scale classes: the bit of the axis being decided, 0 (the finest) to 11 and above (spec §8.3.4).
const SCALES: usize = 12;
/// Values of the neighbourhood feature (spec §8.3.4).
const FEATURES: usize = 8;
/// Contexts per decision kind: [axis][scale][feature].
pub const CONTEXTS: usize = 3 * SCALES * FEATURES;

/// The direct mode's adaptive contexts and the cells coded so far: one per chunk, shared by its
/// voxels, created fresh for every chunk so that chunks decode independently (spec §8.3.4).
#[derive(Debug, Clone)]
pub struct Models {
    /// Does this `Unknown` node hold a single point?
    single: Vec<BitModel>,
    /// The next bit of a lone node's point: is it in the upper half?
    lone: Vec<BitModel>,
    /// Do both halves of this `Many` node hold points?
    both: Vec<BitModel>,
    /// Only one half of this `Many` node holds points: is it the upper one?
    side: Vec<BitModel>,
    /// Points in a leaf cell reached as `Unknown`, minus 1.
    dup_unknown: UIntModel,
    /// Points in a leaf cell reached as `Many`, minus 2.
    dup_many: UIntModel,
    /// Voxels coded so far, in coding (Morton) order: Morton key and range in `cells`.
    voxels: Vec<(u64, Range<usize>)>,
    /// The distinct cells of the voxels coded so far, in in-voxel coordinates.
    cells: Vec<[u32; 3]>,
    /// The neighbourhood lists of the nodes on the current path, in the current voxel's coordinates.
    stack: Vec<[i32; 3]>,
}

impl Default for Models {
    fn default() -> Self {
        Models {
            single: vec![BitModel::default(); CONTEXTS],
            lone: vec![BitModel::default(); CONTEXTS],
            both: vec![BitModel::default(); CONTEXTS],
            side: vec![BitModel::default(); CONTEXTS],
            dup_unknown: UIntModel::default(),
            dup_many: UIntModel::default(),
            voxels: Vec::new(),
            cells: Vec::new(),
            stack: Vec::new(),
        }
    }
}

impl Models {
    /// Models whose contexts start as `initial` gives them, in the order of a table of trained
    /// contexts (spec §8.3.8: single, lone, both, side, then the two integer models').
    pub fn from_initial(initial: &[BitModel]) -> Models {
        assert_eq!(initial.len(), super::priors::ENTRIES, "one initial state per context");
        let kind = |k: usize| initial[k * CONTEXTS..(k + 1) * CONTEXTS].to_vec();
        let integers = &initial[4 * CONTEXTS..];
        let count = integers.len() / 2;
        Models {
            single: kind(0),
            lone: kind(1),
            both: kind(2),
            side: kind(3),
            dup_unknown: UIntModel::with_priors(|i| integers[i]),
            dup_many: UIntModel::with_priors(|i| integers[count + i]),
            ..Models::default()
        }
    }
}

/// Why a direct-mode voxel could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DirectError {
    /// The voxel holds more points than its chunk has left for it.
    TooManyPoints { left: u64 },
}

/// Codes the points of the voxel at `voxel` (voxel coordinates), given as sorted in-voxel keys
/// (duplicates adjacent). A chunk's voxels must come in increasing Morton order.
pub fn encode<C: Coder>(enc: &mut C, m: &mut Models, shape: &Shape, voxel: [u32; 3], keys: &[u64]) {
    debug_assert!(!keys.is_empty() && keys.windows(2).all(|w| w[0] <= w[1]));
    let mut walk = Walk { io: enc, m, shape, keys, out: None, left: keys.len() as u64 };
    // Valid keys never exceed their own count, so this cannot fail.
    let coded = walk.voxel(voxel);
    debug_assert!(coded.is_ok());
}

/// Rate estimate for the mode decision: the bits [`encode`] would spend on this voxel with the
/// contexts as they are now (not adapting within the voxel). Leaves `m` as it was.
pub fn cost(m: &mut Models, shape: &Shape, voxel: [u32; 3], keys: &[u64]) -> f64 {
    let (voxels, cells) = (m.voxels.len(), m.cells.len());
    let bits = Cost::of(|io| {
        let coded = Walk { io, m: &mut *m, shape, keys, out: None, left: keys.len() as u64 }.voxel(voxel);
        debug_assert!(coded.is_ok());
    });
    m.voxels.truncate(voxels);
    m.cells.truncate(cells);
    bits
}

/// Decodes one voxel's points, appending their in-voxel cells to `out` in the order of spec §8.3.6
/// (duplicates repeated); fails rather than produce more than `max_points`.
pub fn decode(
    dec: &mut Decoder,
    m: &mut Models,
    shape: &Shape,
    voxel: [u32; 3],
    max_points: u64,
    out: &mut Vec<[u32; 3]>,
) -> Result<(), DirectError> {
    Walk { io: dec, m, shape, keys: &[], out: Some(out), left: max_points }.voxel(voxel)
}

/// The state of coding one voxel.
struct Walk<'a, I> {
    io: &'a mut I,
    m: &'a mut Models,
    shape: &'a Shape,
    /// Encoder: the voxel's sorted keys (empty when decoding).
    keys: &'a [u64],
    /// Decoder: where the points go.
    out: Option<&'a mut Vec<[u32; 3]>>,
    /// Points the voxel may still produce.
    left: u64,
}

impl<I: Coder> Walk<'_, I> {
    fn voxel(&mut self, voxel: [u32; 3]) -> Result<(), DirectError> {
        let shape = self.shape;
        let m = &mut *self.m;
        // The root's list (spec §8.3.3): every cell of the voxels at -x, -y, -z and their diagonals
        // that this chunk has coded; they precede this voxel in Morton order, so they are complete.
        m.stack.clear();
        for d in 1..8u32 {
            let off = [d & 1, (d >> 1) & 1, d >> 2];
            if (0..3).any(|a| voxel[a] < off[a]) {
                continue;
            }
            let key = super::morton(std::array::from_fn(|a| voxel[a] - off[a]));
            if let Ok(i) = m.voxels.binary_search_by_key(&key, |v| v.0) {
                let shift: [i32; 3] = std::array::from_fn(|a| (off[a] * shape.cells[a]) as i32);
                let (cells, stack) = (&m.cells, &mut m.stack);
                stack.extend(
                    cells[m.voxels[i].1.clone()].iter().map(|c| std::array::from_fn(|a| c[a] as i32 - shift[a])),
                );
            }
        }
        let start = m.cells.len();
        self.node(0, [0; 3], Kind::Unknown, 0..self.keys.len(), 0)?;
        let m = &mut *self.m;
        m.voxels.push((super::morton(voxel), start..m.cells.len()));
        Ok(())
    }

    /// Outputs `count` points in `cell` and records the cell for later lists.
    fn emit(&mut self, cell: [u32; 3], count: u64) -> Result<(), DirectError> {
        if count > self.left {
            return Err(DirectError::TooManyPoints { left: self.left });
        }
        self.left -= count;
        self.m.cells.push(cell);
        if let Some(out) = self.out.as_deref_mut() {
            out.extend(std::iter::repeat_n(cell, count as usize));
        }
        Ok(())
    }

    /// The context index of a decision at level `t` of a node starting at `lo`, whose list is
    /// `stack[ls..]` (spec §8.3.4).
    fn context(&self, t: usize, lo: [u32; 3], ls: usize) -> usize {
        let a = self.shape.axis[t] as usize;
        let b = self.shape.bit[t] as usize;
        let f = feature(&self.m.stack[ls..], a, lo[a] as i32, (lo[a] + (1 << b)) as i32);
        (a * SCALES + b.min(SCALES - 1)) * FEATURES + f
    }

    /// Codes the node at trie level `t` whose box starts at `lo` (spec §8.3.2). `keys` indexes its
    /// points' keys (encoder; the decoder passes an empty range); its list is `stack[ls..]`, which it
    /// consumes. Returns with the stack truncated to `ls`.
    fn node(&mut self, t: usize, lo: [u32; 3], kind: Kind, keys: Range<usize>, ls: usize) -> Result<(), DirectError> {
        let shape = self.shape;
        let n = keys.len() as u64;
        if t == shape.depth {
            // A leaf cell: how many points it holds (spec §8.3.5).
            self.m.stack.truncate(ls);
            let count = match kind {
                Kind::Unknown => self.io.uint(&mut self.m.dup_unknown, n.wrapping_sub(1)).saturating_add(1),
                Kind::Many => self.io.uint(&mut self.m.dup_many, n.wrapping_sub(2)).saturating_add(2),
            };
            return self.emit(lo, count);
        }
        let ctx = self.context(t, lo, ls);
        if kind == Kind::Unknown && self.io.bit(&mut self.m.single[ctx], n == 1) {
            return self.lone(t, lo, keys.start, ls);
        }
        // A Many node: which halves hold points.
        let a = shape.axis[t] as usize;
        let half = 1u32 << shape.bit[t];
        let mid = lo[a] + half;
        let bit = 1u64 << (shape.depth - 1 - t);
        let split = keys.start + self.keys[keys.clone()].partition_point(|&k| k & bit == 0);
        let (n0, n1) = (split - keys.start, keys.end - split);
        let (low, high) = if mid >= shape.cells[a] {
            (true, false) // the upper half lies outside the voxel: nothing to code
        } else if self.io.bit(&mut self.m.both[ctx], n0 > 0 && n1 > 0) {
            (true, true)
        } else {
            let up = self.io.bit(&mut self.m.side[ctx], n0 == 0);
            (!up, up)
        };
        let mut upper = lo;
        upper[a] = mid;
        let (lo_a, mid_a, half_a) = (lo[a] as i32, mid as i32, half as i32);
        if !(low && high) {
            // One child, holding all the points: its list is the part of ours in its band.
            let (child, k) = if low { (lo, keys.start..split) } else { (upper, split..keys.end) };
            let c = child[a] as i32;
            self.narrow(ls, a, c - half_a..c + half_a);
            return self.node(t + 1, child, Kind::Many, k, ls);
        }
        // Both halves. The lower child's list is a copy of the part of ours in its band...
        let end = self.m.stack.len();
        self.m.stack.extend_from_within(ls..end);
        self.narrow(end, a, lo_a - half_a..mid_a);
        let mark = self.m.cells.len();
        self.node(t + 1, lo, Kind::Unknown, keys.start..split, end)?;
        // ...then ours shrinks to the upper child's band and gains the cells the lower child coded.
        self.narrow(ls, a, lo_a..mid_a + half_a);
        for i in mark..self.m.cells.len() {
            let c = self.m.cells[i];
            self.m.stack.push(c.map(|x| x as i32));
        }
        self.node(t + 1, upper, Kind::Unknown, split..keys.end, ls)
    }

    /// The remaining bits of a node at level `t0` known to hold one point, `keys[k]` (spec §8.3.5).
    fn lone(&mut self, t0: usize, lo: [u32; 3], k: usize, ls: usize) -> Result<(), DirectError> {
        let shape = self.shape;
        let key = self.keys.get(k).copied().unwrap_or(0);
        let mut lo = lo;
        for t in t0..shape.depth {
            let a = shape.axis[t] as usize;
            let half = 1u32 << shape.bit[t];
            let mid = lo[a] + half;
            // An upper half outside the voxel cannot hold the point: nothing to code.
            if mid < shape.cells[a] {
                let ctx = self.context(t, lo, ls);
                if self.io.bit(&mut self.m.lone[ctx], (key >> (shape.depth - 1 - t)) & 1 != 0) {
                    lo[a] = mid;
                }
            }
            let c = lo[a] as i32;
            self.narrow(ls, a, c - half as i32..c + half as i32);
        }
        self.m.stack.truncate(ls);
        self.emit(lo, 1)
    }

    /// Keeps in `stack[ls..]` the cells whose coordinate on axis `a` lies in `band` (spec §8.3.3).
    fn narrow(&mut self, ls: usize, a: usize, band: Range<i32>) {
        let s = &mut self.m.stack;
        let mut kept = ls;
        for i in ls..s.len() {
            let p = s[i];
            if band.contains(&p[a]) {
                s[kept] = p;
                kept += 1;
            }
        }
        s.truncate(kept);
    }
}

/// The neighbourhood feature of halving a box at `mid` on axis `a` (spec §8.3.4), from its list:
/// bit 0, a listed cell lies in the lower half's band [lo, mid); bit 1, in the upper half's band
/// [mid, ...); bit 2, below the box (< lo).
fn feature(list: &[[i32; 3]], a: usize, lo: i32, mid: i32) -> usize {
    let mut f = 0;
    for p in list {
        f |= if p[a] < lo {
            4
        } else if p[a] < mid {
            1
        } else {
            2
        };
        if f == 7 {
            break;
        }
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::entropy::Encoder;

    fn lcg(seed: &mut u64) -> u64 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        *seed >> 33
    }

    #[test]
    fn keys_invert_and_sort_depth_first() {
        let shape = Shape::new([100, 100, 1000]);
        assert_eq!(shape.bits(), [7, 7, 10]);
        assert_eq!(shape.depth, 24);
        for c in [[0, 0, 0], [99, 0, 999], [5, 77, 512], [64, 63, 1]] {
            assert_eq!(shape.cell(shape.key(c)), Some(c));
        }
        assert_eq!(shape.cell(shape.key([127, 0, 0])), None, "outside the voxel");
        // z's top bit is the root split: every z >= 512 sorts after every z < 512.
        assert!(shape.key([99, 99, 511]) < shape.key([0, 0, 512]));
        // Below z's three extra bits, levels go z, y, x.
        assert_eq!(shape.key([0, 0, 1]), 0b100);
        assert_eq!(shape.key([0, 1, 0]), 0b010);
        assert_eq!(shape.key([1, 0, 0]), 0b001);
    }

    /// Random voxels (with duplicates) of `cells` at the given voxel coordinates, as sorted keys.
    fn voxels(shape: &Shape, cells: [u32; 3], at: &[[u32; 3]], seed: &mut u64) -> Vec<([u32; 3], Vec<u64>)> {
        let sizes = [1usize, 2, 3, 17, 300];
        at.iter()
            .enumerate()
            .map(|(i, &v)| {
                let n = sizes[i % sizes.len()];
                // Half the voxels are clustered in a corner, so lists and duplicates are exercised.
                let span = |a: usize| if i % 2 == 0 { cells[a] } else { cells[a].min(4) };
                let mut keys: Vec<u64> =
                    (0..n).map(|_| shape.key(std::array::from_fn(|a| (lcg(seed) % span(a) as u64) as u32))).collect();
                keys.push(keys[0]); // a duplicate point
                keys.sort_unstable();
                (v, keys)
            })
            .collect()
    }

    fn code(shape: &Shape, voxels: &[([u32; 3], Vec<u64>)]) -> Vec<u8> {
        let mut enc = Encoder::new();
        let mut m = Models::default();
        for (v, keys) in voxels {
            encode(&mut enc, &mut m, shape, *v, keys);
        }
        enc.finish()
    }

    #[test]
    fn cost_estimates_the_bits_and_changes_nothing() {
        let shape = Shape::new([100, 100, 1000]);
        let at: Vec<[u32; 3]> = (0..40u32).map(|i| [i % 4, (i / 4) % 4, i / 16]).collect();
        let mut seed = 3;
        let voxels = voxels(&shape, shape.cells, &at, &mut seed);
        let mut enc = Encoder::new();
        let mut m = Models::default();
        let mut estimate = 0.0;
        for (v, keys) in &voxels {
            estimate += cost(&mut m, &shape, *v, keys);
            encode(&mut enc, &mut m, &shape, *v, keys);
        }
        let bytes = enc.finish();
        // The estimate does not adapt within a voxel, so it may be off a little either way.
        let actual = bytes.len() as f64 * 8.0;
        assert!((estimate / actual - 1.0).abs() < 0.1, "estimate {estimate} bits, coded {actual}");
        assert_eq!(bytes, code(&shape, &voxels), "estimating leaves the contexts as they were");
    }

    #[test]
    fn voxel_round_trip_with_duplicates_and_odd_shapes() {
        // Neighbouring voxels in Morton order, so the lists reach across voxel boundaries.
        let mut at: Vec<[u32; 3]> = (0..8u32).map(|d| [d & 1, (d >> 1) & 1, d >> 2]).collect();
        at.push([5, 0, 0]);
        at.sort_by_key(|&v| crate::codec::morton(v));
        for cells in [[100, 100, 1000], [1, 1, 1], [2, 1, 1], [1000, 3, 1], [5, 7, 3], [1 << 20, 1 << 20, 1 << 20]] {
            let shape = Shape::new(cells);
            let mut seed = 1;
            let voxels = voxels(&shape, cells, &at, &mut seed);
            let bytes = code(&shape, &voxels);
            let mut dec = Decoder::new(&bytes);
            let mut m = Models::default();
            for (v, keys) in &voxels {
                let mut out = Vec::new();
                decode(&mut dec, &mut m, &shape, *v, 1000, &mut out).unwrap();
                let want: Vec<[u32; 3]> = keys.iter().map(|&k| shape.cell(k).unwrap()).collect();
                assert_eq!(out, want, "cells {cells:?}, voxel {v:?}");
            }
            assert!(!dec.overrun(), "cells {cells:?}");
        }
    }

    #[test]
    fn spec_example_codes_the_listed_decisions() {
        // Spec §8.3.7: voxel_cells (2, 2, 1), two points at (1, 0, 0) and one at (0, 1, 0).
        let shape = Shape::new([2, 2, 1]);
        let mut sorted: Vec<u64> = [[0, 1, 0], [1, 0, 0], [1, 0, 0]].iter().map(|&c| shape.key(c)).collect();
        sorted.sort_unstable();
        let mut enc = Encoder::new();
        encode(&mut enc, &mut Models::default(), &shape, [0, 0, 0], &sorted);
        // The same decisions by hand. Each context is used once, so each starts fresh; a reused
        // context (e.g. single[0] for the upper child) would change the bytes.
        let mut want = Encoder::new();
        let mut bit = |v: bool| want.bit(&mut BitModel::default(), v);
        bit(false); // single[96]: root, y split, empty list
        bit(true); // both[96]
        bit(false); // single[0]: lower child, x split
        bit(false); // both[0]
        bit(true); // side[0]
        UIntModel::default().encode(&mut want, 0); // dup_many: 2 points
        want.bit(&mut BitModel::default(), true); // single[2]: the listed (1, 0, 0) is above mid
        want.bit(&mut BitModel::default(), false); // lone[2]
        let bytes = enc.finish();
        assert_eq!(bytes, want.finish());
        let mut out = Vec::new();
        decode(&mut Decoder::new(&bytes), &mut Models::default(), &shape, [0, 0, 0], 3, &mut out).unwrap();
        assert_eq!(out, vec![[1, 0, 0], [1, 0, 0], [0, 1, 0]]);
    }

    #[test]
    fn decoder_stops_at_the_point_limit() {
        let shape = Shape::new([16, 16, 16]);
        let mut seed = 2;
        let voxels = voxels(&shape, [16; 3], &[[0, 0, 0]], &mut seed);
        let bytes = code(&shape, &voxels);
        let mut out = Vec::new();
        let mut dec = Decoder::new(&bytes);
        let r = decode(&mut dec, &mut Models::default(), &shape, [0, 0, 0], 1, &mut out);
        assert!(matches!(r, Err(DirectError::TooManyPoints { .. })), "{r:?}");
        assert!(out.len() <= 1);
    }

    #[test]
    fn garbage_never_panics_and_stays_within_its_limit() {
        let mut seed = 9;
        for cells in [[100, 100, 1000], [1, 1, 1], [1000, 3, 1], [1 << 20, 1 << 20, 1 << 20]] {
            let shape = Shape::new(cells);
            for len in [0usize, 1, 7, 64, 1000] {
                let bytes: Vec<u8> = (0..len).map(|_| lcg(&mut seed) as u8).collect();
                let mut dec = Decoder::new(&bytes);
                let mut m = Models::default();
                let mut out = Vec::new();
                for v in 0..20u32 {
                    let before = out.len();
                    if decode(&mut dec, &mut m, &shape, [v, 0, 0], 500, &mut out).is_err() {
                        break;
                    }
                    assert!(out.len() - before <= 500);
                    assert!(out[before..].iter().all(|c| (0..3).all(|a| c[a] < cells[a])));
                }
            }
        }
    }
}
