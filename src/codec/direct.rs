//! The `direct` voxel mode (spec §8.3): the points of one voxel as integer grid cells inside it,
//! coded as an octree whose nodes carry point counts, so every point (duplicates included) survives.
//!
//! A node holding one point codes the rest of that point's bits directly (the common case for sparse
//! LiDAR, where a 1 cm grid leaves most points alone in their 4 cm neighbourhood); a node holding more
//! codes which children are occupied and, when the count exceeds the occupied children, how the
//! points split among them.

use crate::entropy::{BitModel, Decoder, Encoder, UIntModel};

/// Deepest octree: in-voxel coordinates have at most 20 bits per axis (spec §3 `voxel_cells`).
pub const MAX_LEVELS: usize = 21;

/// The octree shape shared by all voxels of a file, derived from `voxel_cells` (spec §8.3.1).
#[derive(Debug, Clone)]
pub struct Shape {
    cells: [u32; 3],
    /// Bits per axis: the smallest b with 2^b >= cells.
    bits: [u32; 3],
    /// Number of levels, the largest of `bits`.
    depth: usize,
    /// For level l (0 = root), which axes it splits (bit a set for axis a).
    split: [u8; MAX_LEVELS],
    /// For level l, how far the level's child index is shifted inside a local key.
    shift: [u32; MAX_LEVELS],
}

impl Shape {
    pub fn new(cells: [u32; 3]) -> Shape {
        let bits = cells.map(|c| 32 - (c.max(1) - 1).leading_zeros());
        let depth = *bits.iter().max().unwrap_or(&0) as usize;
        let mut split = [0u8; MAX_LEVELS];
        let mut shift = [0u32; MAX_LEVELS];
        let mut below = 0;
        for l in (0..depth).rev() {
            for a in 0..3 {
                if l + bits[a] as usize >= depth {
                    split[l] |= 1 << a;
                }
            }
            shift[l] = below;
            below += split[l].count_ones();
        }
        Shape { cells, bits, depth, split, shift }
    }

    /// The local key of an in-voxel cell: the child indices from root to leaf, concatenated, so that
    /// sorting by key is the octree's depth-first order. Within a level, x is the lowest bit.
    pub fn key(&self, c: [u32; 3]) -> u64 {
        let mut key = 0u64;
        for l in 0..self.depth {
            let bit = (self.depth - 1 - l) as u32;
            let mut child = 0u64;
            let mut slot = 0;
            for a in 0..3 {
                if self.split[l] & (1 << a) != 0 {
                    child |= (((c[a] >> bit) & 1) as u64) << slot;
                    slot += 1;
                }
            }
            key |= child << self.shift[l];
        }
        key
    }

    /// Inverse of [`Shape::key`]; `None` when the cell lies outside the voxel (corrupt input).
    pub fn cell(&self, key: u64) -> Option<[u32; 3]> {
        let mut c = [0u32; 3];
        for l in 0..self.depth {
            let bit = (self.depth - 1 - l) as u32;
            let child = key >> self.shift[l];
            let mut slot = 0;
            for (a, ca) in c.iter_mut().enumerate() {
                if self.split[l] & (1 << a) != 0 {
                    *ca |= (((child >> slot) & 1) as u32) << bit;
                    slot += 1;
                }
            }
        }
        (0..3).all(|a| c[a] < self.cells[a]).then_some(c)
    }

    fn arity_bits(&self, level: usize) -> u32 {
        self.split[level].count_ones()
    }

    pub fn bits(&self) -> [u32; 3] {
        self.bits
    }
}

/// Adaptive contexts of the direct mode, shared by all voxels of one chunk (spec §8.3.2).
#[derive(Debug, Clone)]
pub struct Models {
    count: UIntModel,
    /// [levels from leaf][node holds 2 points, or more][child-prefix tree node 1..256]
    occupancy: Vec<[[BitModel; 256]; 2]>,
    /// [levels from leaf][count bucket]: extra points of an occupied child.
    split: Vec<[UIntModel; 2]>,
    /// [levels from leaf][slot]: the bits of a lone point.
    lone: [[BitModel; 3]; MAX_LEVELS],
}

impl Default for Models {
    fn default() -> Self {
        Models {
            count: UIntModel::default(),
            occupancy: vec![[[BitModel::default(); 256]; 2]; MAX_LEVELS],
            split: vec![[UIntModel::default(), UIntModel::default()]; MAX_LEVELS],
            lone: [[BitModel::default(); 3]; MAX_LEVELS],
        }
    }
}

/// Codes one voxel's points given as sorted local keys (duplicates adjacent).
pub fn encode(enc: &mut Encoder, m: &mut Models, shape: &Shape, keys: &[u64]) {
    debug_assert!(!keys.is_empty() && keys.windows(2).all(|w| w[0] <= w[1]));
    m.count.encode(enc, keys.len() as u64 - 1);
    encode_node(enc, m, shape, 0, keys);
}

fn encode_node(enc: &mut Encoder, m: &mut Models, shape: &Shape, level: usize, keys: &[u64]) {
    if level == shape.depth {
        return; // a leaf cell: all its points are the same cell
    }
    let lf = shape.depth - 1 - level;
    if keys.len() == 1 {
        for l in level..shape.depth {
            let lf = shape.depth - 1 - l;
            let child = keys[0] >> shape.shift[l];
            for slot in 0..shape.arity_bits(l) {
                enc.bit(&mut m.lone[lf][slot as usize], (child >> slot) & 1 != 0);
            }
        }
        return;
    }
    let arity = 1usize << shape.arity_bits(level);
    let mask = arity as u64 - 1;
    // Split the sorted keys into runs per child.
    let mut runs = [(0usize, 0usize); 8];
    let mut start = 0;
    while start < keys.len() {
        let c = ((keys[start] >> shape.shift[level]) & mask) as usize;
        let mut end = start + 1;
        while end < keys.len() && ((keys[end] >> shape.shift[level]) & mask) as usize == c {
            end += 1;
        }
        runs[c] = (start, end);
        start = end;
    }
    let nb = usize::from(keys.len() > 2);
    let ctx = &mut m.occupancy[lf][nb];
    let mut prefix = 1usize;
    for (c, run) in runs.iter().enumerate().take(arity) {
        let occupied = run.1 > run.0;
        // The last child of a node with nothing occupied so far must be occupied: not coded.
        if !(c == arity - 1 && prefix == 1 << c) {
            enc.bit(&mut ctx[prefix.min(255)], occupied);
        }
        prefix = (prefix << 1) | occupied as usize;
        if prefix >= 256 {
            prefix = 255;
        }
    }
    let occupied: Vec<(usize, usize)> = runs[..arity].iter().copied().filter(|r| r.1 > r.0).collect();
    let k = occupied.len();
    if keys.len() > k {
        let mut left = keys.len() - k; // extra points beyond one per occupied child
        let bucket = usize::from(left > 1);
        for r in &occupied[..k - 1] {
            if left == 0 {
                break;
            }
            let extra = r.1 - r.0 - 1;
            m.split[lf][bucket].encode(enc, extra as u64);
            left -= extra;
        }
    }
    for r in occupied {
        encode_node(enc, m, shape, level + 1, &keys[r.0..r.1]);
    }
}

/// Why a direct-mode voxel could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DirectError {
    /// The voxel claims more points than its chunk has left.
    TooManyPoints { claimed: u64, left: u64 },
    /// A child's share of points exceeds its node's.
    BadSplit,
    /// A decoded cell lies outside the voxel.
    OutsideVoxel,
}

/// Decodes one voxel's keys into `out` (sorted, duplicates repeated); at most `max_points`.
pub fn decode(
    dec: &mut Decoder,
    m: &mut Models,
    shape: &Shape,
    max_points: u64,
    out: &mut Vec<u64>,
) -> Result<(), DirectError> {
    let n = m.count.decode(dec).saturating_add(1);
    if n > max_points {
        return Err(DirectError::TooManyPoints { claimed: n, left: max_points });
    }
    decode_node(dec, m, shape, 0, 0, n as usize, out)
}

fn decode_node(
    dec: &mut Decoder,
    m: &mut Models,
    shape: &Shape,
    level: usize,
    prefix_key: u64,
    n: usize,
    out: &mut Vec<u64>,
) -> Result<(), DirectError> {
    if level == shape.depth {
        out.extend(std::iter::repeat_n(prefix_key, n));
        return Ok(());
    }
    let lf = shape.depth - 1 - level;
    if n == 1 {
        let mut key = prefix_key;
        for l in level..shape.depth {
            let lf = shape.depth - 1 - l;
            let mut child = 0u64;
            for slot in 0..shape.arity_bits(l) {
                child |= (dec.bit(&mut m.lone[lf][slot as usize]) as u64) << slot;
            }
            key |= child << shape.shift[l];
        }
        out.push(key);
        return Ok(());
    }
    let arity = 1usize << shape.arity_bits(level);
    let nb = usize::from(n > 2);
    let ctx = &mut m.occupancy[lf][nb];
    let mut prefix = 1usize;
    let mut children = [0usize; 8];
    let mut k = 0;
    for c in 0..arity {
        let occupied = if c == arity - 1 && prefix == 1 << c { true } else { dec.bit(&mut ctx[prefix.min(255)]) };
        if occupied {
            children[k] = c;
            k += 1;
        }
        prefix = ((prefix << 1) | occupied as usize).min(255);
    }
    if k > n {
        return Err(DirectError::BadSplit);
    }
    let mut counts = [1usize; 8];
    if n > k {
        let mut left = n - k;
        let bucket = usize::from(left > 1);
        for count in counts.iter_mut().take(k - 1) {
            if left == 0 {
                break;
            }
            let extra = m.split[lf][bucket].decode(dec);
            if extra > left as u64 {
                return Err(DirectError::BadSplit);
            }
            *count += extra as usize;
            left -= extra as usize;
        }
        counts[k - 1] += left;
    }
    for i in 0..k {
        let key = prefix_key | ((children[i] as u64) << shape.shift[level]);
        decode_node(dec, m, shape, level + 1, key, counts[i], out)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_invert_and_sort_depth_first() {
        let shape = Shape::new([100, 100, 1000]);
        assert_eq!(shape.bits(), [7, 7, 10]);
        for c in [[0, 0, 0], [99, 0, 999], [5, 77, 512], [64, 63, 1]] {
            assert_eq!(shape.cell(shape.key(c)), Some(c));
        }
        assert_eq!(shape.cell(shape.key([127, 0, 0])), None, "outside the voxel");
        // z's top bit is the root split: every z >= 512 sorts after every z < 512.
        assert!(shape.key([99, 99, 511]) < shape.key([0, 0, 512]));
    }

    #[test]
    fn voxel_round_trip_with_duplicates_and_flat_shapes() {
        for cells in [[100, 100, 1000], [1, 1, 1], [2, 1, 1], [1000, 3, 1], [1 << 20, 1 << 20, 1 << 20]] {
            let shape = Shape::new(cells);
            let mut seed = 1u64;
            let mut next = |m: u32| {
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((seed >> 33) % m as u64) as u32
            };
            let mut voxels = Vec::new();
            for n in [1usize, 2, 3, 17, 300] {
                let mut keys: Vec<u64> =
                    (0..n).map(|_| shape.key([next(cells[0]), next(cells[1]), next(cells[2])])).collect();
                keys.push(keys[0]); // a duplicate point
                keys.sort_unstable();
                voxels.push(keys);
            }
            let mut enc = Encoder::new();
            let mut m = Models::default();
            for v in &voxels {
                encode(&mut enc, &mut m, &shape, v);
            }
            let bytes = enc.finish();
            let mut dec = Decoder::new(&bytes);
            let mut m = Models::default();
            for v in &voxels {
                let mut out = Vec::new();
                decode(&mut dec, &mut m, &shape, 1000, &mut out).unwrap();
                assert_eq!(&out, v, "cells {cells:?}");
            }
            assert!(!dec.overrun());
        }
    }
}
