//! The grid (spec §8.1): points quantised to cells, grouped into voxels in Morton order, sorted,
//! merged per cell, and cut into chunks.

use super::attributes::Quantised;
use super::direct;
use std::ops::Range;

/// Interleaves the low 21 bits of x, y, z into a Morton key (x lowest), spec §8.1.
pub fn morton(v: [u32; 3]) -> u64 {
    fn spread(x: u32) -> u64 {
        let mut x = (x as u64) & 0x1f_ffff;
        x = (x | (x << 32)) & 0x1f00000000ffff;
        x = (x | (x << 16)) & 0x1f0000ff0000ff;
        x = (x | (x << 8)) & 0x100f00f00f00f00f;
        x = (x | (x << 4)) & 0x10c30c30c30c30c3;
        x = (x | (x << 2)) & 0x1249249249249249;
        x
    }
    spread(v[0]) | (spread(v[1]) << 1) | (spread(v[2]) << 2)
}

/// Inverse of [`morton`].
pub fn unmorton(k: u64) -> [u32; 3] {
    fn compact(mut x: u64) -> u32 {
        x &= 0x1249249249249249;
        x = (x | (x >> 2)) & 0x10c30c30c30c30c3;
        x = (x | (x >> 4)) & 0x100f00f00f00f00f;
        x = (x | (x >> 8)) & 0x1f0000ff0000ff;
        x = (x | (x >> 16)) & 0x1f00000000ffff;
        x = (x | (x >> 32)) & 0x1f_ffff;
        x as u32
    }
    [compact(k), compact(k >> 1), compact(k >> 2)]
}

/// One point ready for coding; the encoder sorts them (voxel, then cell, then index).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(super) struct SortedPoint {
    /// The voxel's Morton key (spec §8.1).
    pub(super) voxel: u64,
    /// The in-voxel key of the point's cell ([`direct::Shape::key`]).
    pub(super) cell: u64,
    /// The point's index in the input (or among the merged points).
    pub(super) index: u32,
}

impl SortedPoint {
    /// Whether `other` lies in the same cell.
    pub(super) fn same_cell(&self, other: &SortedPoint) -> bool {
        (self.voxel, self.cell) == (other.voxel, other.cell)
    }
}

/// The points of `positions` on the grid anchored at `lo` with `step` metre cells and voxels of
/// `shape`'s cells, in coding order: by voxel, then cell, and within a cell by their attribute
/// values (spec §8.4, §8.6 - §8.9: intensity, class, returns, flags, colour), then input order.
/// Which of a cell's points had which value is lost anyway (they decode to one cell), and their
/// intensity deltas are then small and never negative, their other values mostly the previous
/// one's.
pub(super) fn sorted_points(
    positions: &[[f64; 3]],
    lo: [f64; 3],
    step: f64,
    shape: &direct::Shape,
    values: &Quantised,
    any_attribute: bool,
    threads: usize,
) -> Vec<SortedPoint> {
    let cells = shape.cells();
    let keys = CellKeys::new(shape);
    let point = |(i, p): (usize, &[f64; 3])| {
        let q: [u32; 3] = std::array::from_fn(|a| ((p[a] - lo[a]) / step).round() as u32);
        let v = std::array::from_fn(|a| q[a] / cells[a]);
        let local = std::array::from_fn(|a| q[a] % cells[a]);
        SortedPoint { voxel: morton(v), cell: keys.key(local), index: i as u32 }
    };
    // Two halves on two threads, then merged: the order is total (indices differ), so the same.
    let half = positions.len() / 2;
    let mut order = if threads > 1 && half >= PARALLEL_SORT_POINTS {
        let sorted_half = |range: std::ops::Range<usize>| {
            let mut part: Vec<SortedPoint> =
                positions[range.clone()].iter().enumerate().map(|(i, p)| point((range.start + i, p))).collect();
            part.sort_unstable();
            part
        };
        let (a, b) = std::thread::scope(|s| {
            let first = s.spawn(|| sorted_half(0..half));
            let second = sorted_half(half..positions.len());
            (first.join(), second)
        });
        match a {
            Ok(a) => merge(&a, &b),
            Err(e) => std::panic::resume_unwind(e),
        }
    } else {
        let mut order: Vec<SortedPoint> = positions.iter().enumerate().map(point).collect();
        order.sort_unstable();
        order
    };
    if any_attribute {
        for run in order.chunk_by_mut(|a, b| a.same_cell(b)).filter(|r| r.len() > 1) {
            run.sort_unstable_by_key(|p| {
                let v = values.at(p.index);
                (v.intensity, v.class, v.returns, v.flags, v.colour, p.index)
            });
        }
    }
    order
}

/// Below this many points a half, [`sorted_points`] sorts on one thread.
const PARALLEL_SORT_POINTS: usize = 1 << 14;

/// The merge of two sorted runs.
fn merge(a: &[SortedPoint], b: &[SortedPoint]) -> Vec<SortedPoint> {
    let mut out = Vec::with_capacity(a.len() + b.len());
    let (mut i, mut j) = (0, 0);
    while i < a.len() && j < b.len() {
        if b[j] < a[i] {
            out.push(b[j]);
            j += 1;
        } else {
            out.push(a[i]);
            i += 1;
        }
    }
    out.extend_from_slice(&a[i..]);
    out.extend_from_slice(&b[j..]);
    out
}

/// [`direct::Shape::key`] by table: each key bit is one bit of one coordinate, so a key is the OR
/// of what each byte of each coordinate contributes.
struct CellKeys {
    /// Per axis, per byte of the coordinate (a cell's coordinates have at most 21 bits), per value.
    bytes: Box<[[[u64; 256]; 3]; 3]>,
}

impl CellKeys {
    fn new(shape: &direct::Shape) -> CellKeys {
        let mut bytes = Box::new([[[0u64; 256]; 3]; 3]);
        for (a, axis) in bytes.iter_mut().enumerate() {
            for (j, byte) in axis.iter_mut().enumerate() {
                let bits: [u64; 8] = std::array::from_fn(|k| {
                    let mut c = [0u32; 3];
                    c[a] = 1 << (8 * j + k);
                    shape.key(c)
                });
                for (v, key) in byte.iter_mut().enumerate() {
                    *key = (0..8).filter(|k| v >> k & 1 == 1).fold(0, |key, k| key | bits[k]);
                }
            }
        }
        CellKeys { bytes }
    }

    fn key(&self, c: [u32; 3]) -> u64 {
        let mut key = 0;
        for (axis, &v) in self.bytes.iter().zip(&c) {
            for (j, byte) in axis.iter().enumerate() {
                key |= byte[(v >> (8 * j)) as usize & 0xff];
            }
        }
        key
    }
}

/// Cuts the sorted points into chunks of whole voxels of about `chunk_points` points (spec §6,
/// informative); returns each chunk's range of `order` and the number of voxels. Of the voxel
/// boundaries that leave a chunk between half and one and a half times `chunk_points`, it cuts at
/// the one between the largest aligned Morton blocks (the highest bit in which the keys on either
/// side differ), nearest `chunk_points` among those: a chunk then covers few whole blocks of the
/// octree, so its indexed box stays compact and a region query (§6.1) decodes few chunks. Where
/// no boundary qualifies (a voxel larger than that), it cuts after the first voxel that brings the
/// chunk to `chunk_points`.
pub(super) fn cut_chunks(order: &[SortedPoint], chunk_points: usize) -> (Vec<Range<usize>>, u64) {
    let mut starts = Vec::new();
    let mut i = 0;
    while i < order.len() {
        starts.push(i);
        let key = order[i].voxel;
        while i < order.len() && order[i].voxel == key {
            i += 1;
        }
    }
    let target = chunk_points.max(1);
    let (low, high) = (target.div_ceil(2), target + target / 2);
    let end_of = |v: usize| starts.get(v).copied().unwrap_or(order.len());
    let mut chunks = Vec::new();
    let mut first = 0;
    while first < starts.len() {
        let begin = starts[first];
        // (level, distance from the target, end voxel) of the best boundary so far.
        let mut best: Option<(u32, usize, usize)> = None;
        let mut fallback = None;
        for v in first + 1..=starts.len() {
            let count = end_of(v) - begin;
            if fallback.is_none() && count >= target {
                fallback = Some(v);
            }
            if count > high {
                break;
            }
            if count >= low {
                // The end of the cloud counts as the highest level.
                let level = match starts.get(v) {
                    Some(&s) => 64 - (order[s - 1].voxel ^ order[s].voxel).leading_zeros(),
                    None => 65,
                };
                let distance = count.abs_diff(target);
                if best.is_none_or(|(l, d, _)| level > l || (level == l && distance < d)) {
                    best = Some((level, distance, v));
                }
            }
        }
        let end = best.map(|b| b.2).or(fallback).unwrap_or(starts.len());
        chunks.push(begin..end_of(end));
        first = end;
    }
    (chunks, starts.len() as u64)
}

/// The points `encode` keeps with [`EncodeOptions::merge_duplicates`] at this `step`: one per
/// occupied cell of the grid anchored at the bounding-box minimum, at the mean of the cell's points
/// (summed in input order, as the encoder does), in increasing cell order. Training uses it to
/// see the pieces the encoder will offer the model.
pub fn merged_positions(positions: &[[f64; 3]], step: f64) -> Vec<[f64; 3]> {
    let Some(&first) = positions.first() else { return Vec::new() };
    let lo = positions.iter().fold(first, |lo, p| std::array::from_fn(|a| lo[a].min(p[a])));
    let cell = |p: &[f64; 3], a: usize| ((p[a] - lo[a]) / step).round() as u32 as u64;
    // Any key that is equal exactly for equal cells will do: the cell itself.
    let mut order: Vec<SortedPoint> = positions
        .iter()
        .enumerate()
        .map(|(i, p)| SortedPoint { voxel: cell(p, 0) << 32 | cell(p, 1), cell: cell(p, 2), index: i as u32 })
        .collect();
    order.sort_unstable();
    merge_duplicates(&mut order, positions, &Quantised::default()).positions
}

/// Merged points, which the merged `order`'s indices refer to.
pub(super) struct Merged {
    pub(super) positions: Vec<[f64; 3]>,
    pub(super) values: Quantised,
    /// For each merged point, its first input point and how many input points it merged.
    pub(super) runs: Vec<(u32, u32)>,
}

/// The most frequent of `values` (the smallest of those tied); `votes` is all zero before and after.
pub(super) fn most_frequent(values: impl Iterator<Item = u8> + Clone, votes: &mut [u32; 256]) -> u8 {
    values.clone().for_each(|k| votes[k as usize] += 1);
    let most = values.clone().max_by_key(|&k| (votes[k as usize], std::cmp::Reverse(k)));
    values.for_each(|k| votes[k as usize] = 0);
    most.unwrap_or(0)
}

/// Replaces each run of points in one cell (equal voxel and in-voxel key in the sorted `order`) by
/// one point at their mean position with their mean quantised intensity and colour and their most
/// frequent class, returns and flags (the smallest of the most frequent).
pub(super) fn merge_duplicates(order: &mut Vec<SortedPoint>, positions: &[[f64; 3]], values: &Quantised) -> Merged {
    let mut runs = Vec::new();
    let mut merged_positions = Vec::new();
    let mut merged = values.empty_like(0);
    let mut votes = [0u32; 256];
    let mut kept = 0;
    let mut i = 0;
    while i < order.len() {
        let mut j = i + 1;
        while j < order.len() && order[j].same_cell(&order[i]) {
            j += 1;
        }
        let run = &order[i..j];
        let n = run.len() as f64;
        let mut mean = [0.0; 3];
        for p in run {
            for (m, c) in mean.iter_mut().zip(&positions[p.index as usize]) {
                *m += c / n;
            }
        }
        // The mean of points that round to one cell rounds to it too, up to the last bit; the cell
        // is taken from the key, so that bit cannot move the point to another cell.
        merged_positions.push(mean);
        runs.push((run[0].index, run.len() as u32));
        if let (Some(q), Some(out)) = (&values.intensity, merged.intensity.as_mut()) {
            let sum: u64 = run.iter().map(|p| q[p.index as usize] as u64).sum();
            out.push(((sum + run.len() as u64 / 2) / run.len() as u64) as u16);
        }
        if let (Some(c), Some(out)) = (&values.class, merged.class.as_mut()) {
            out.push(most_frequent(run.iter().map(|p| c[p.index as usize]), &mut votes));
        }
        if let (Some(r), Some(out)) = (&values.returns, merged.returns.as_mut()) {
            out.push(most_frequent(run.iter().map(|p| r[p.index as usize]), &mut votes));
        }
        if let (Some(f), Some(out)) = (&values.flags, merged.flags.as_mut()) {
            out.push(most_frequent(run.iter().map(|p| f[p.index as usize]), &mut votes));
        }
        if let (Some(c), Some(out)) = (&values.colour, merged.colour.as_mut()) {
            out.push(std::array::from_fn(|k| {
                let sum: u64 = run.iter().map(|p| c[p.index as usize][k] as u64).sum();
                ((sum + run.len() as u64 / 2) / run.len() as u64) as u16
            }));
        }
        order[kept] = SortedPoint { index: kept as u32, ..order[i] };
        kept += 1;
        i = j;
    }
    order.truncate(kept);
    Merged { positions: merged_positions, values: merged, runs }
}

/// The grid a chunk's voxels sit on.
pub(super) struct Geometry {
    pub(super) origin: [f64; 3],
    pub(super) step: f64,
    pub(super) cells: [u32; 3],
}

impl Geometry {
    pub(super) fn corner(&self, v: [u32; 3]) -> [f64; 3] {
        std::array::from_fn(|a| self.origin[a] + (v[a] as u64 * self.cells[a] as u64) as f64 * self.step)
    }
    /// The global grid cell of in-voxel cell `c` of voxel `v`.
    pub(super) fn global_cell(&self, v: [u32; 3], c: [u32; 3]) -> [u64; 3] {
        std::array::from_fn(|a| v[a] as u64 * self.cells[a] as u64 + c[a] as u64)
    }

    pub(super) fn voxel_size(&self) -> [f32; 3] {
        std::array::from_fn(|a| (self.cells[a] as f64 * self.step) as f32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(voxel: u64, index: u32) -> SortedPoint {
        SortedPoint { voxel, cell: 0, index }
    }

    #[test]
    fn cell_keys_by_table_are_the_shapes_keys() {
        let mut x = 0x2545_f491_4f6c_dd1du64;
        for cells in [[1, 1, 1], [100, 100, 1000], [800, 800, 4000], [3, 1 << 20, 77], [1 << 20; 3]] {
            let shape = direct::Shape::new(cells);
            let keys = CellKeys::new(&shape);
            for _ in 0..2000 {
                let c: [u32; 3] = std::array::from_fn(|a| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    (x % cells[a] as u64) as u32
                });
                assert_eq!(keys.key(c), shape.key(c), "cells {cells:?}, cell {c:?}");
            }
        }
    }

    #[test]
    fn points_sort_the_same_on_two_threads() {
        let positions: Vec<[f64; 3]> = (0..100_000u64)
            .map(|i| {
                let h = i.wrapping_mul(0x9E37_79B9_7F4A_7C15);
                // Many points share a cell: ties are broken by index.
                [(h % 97) as f64 * 0.3, (h >> 20) as f64 % 50.0, (i % 13) as f64 * 0.1]
            })
            .collect();
        let cloud = crate::PointCloud { positions, ..Default::default() };
        let opts = crate::codec::EncodeOptions::default();
        let values = Quantised::of(&cloud, &opts).0;
        let shape = direct::Shape::new([50, 50, 50]);
        let lo = cloud.bounds().map_or([0.0; 3], |b| b.0);
        let one = sorted_points(&cloud.positions, lo, 0.1, &shape, &values, false, 1);
        assert!(one.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(sorted_points(&cloud.positions, lo, 0.1, &shape, &values, false, 2), one);
    }

    #[test]
    fn chunks_cut_between_the_largest_blocks_near_the_target_size() {
        // 64 voxels of 10 points, keys 0..64: with a target of 160 points (16 voxels), every
        // boundary from 8 to 24 voxels qualifies, and the one between the largest blocks is at
        // 16 (key 15 | key 16 differ in bit 4), then 32, 48.
        let order: Vec<SortedPoint> = (0..640).map(|i| point((i / 10) as u64, i as u32)).collect();
        let (chunks, voxels) = cut_chunks(&order, 160);
        assert_eq!(voxels, 64);
        assert_eq!(chunks, vec![0..160, 160..320, 320..480, 480..640]);
        // Target 200 (20 voxels): boundaries 10 to 30 voxels on qualify. From 0 the best is 16
        // (keys 15 | 16 differ in bit 4); from 16, 32 (bit 5); from 32, 48 (the end, 32 voxels
        // on, is too far); from 48 the end.
        let (chunks, _) = cut_chunks(&order, 200);
        assert_eq!(chunks, vec![0..160, 160..320, 320..480, 480..640]);
        // Sparse keys: the cut follows the largest block boundary, not the count.
        let keys = [0u64, 1, 2, 3, 4, 5, 6, 7, 64, 65, 66, 67];
        let order: Vec<SortedPoint> = keys.iter().enumerate().map(|(i, &k)| point(k, i as u32)).collect();
        let (chunks, _) = cut_chunks(&order, 6);
        assert_eq!(chunks, vec![0..8, 8..12], "7 | 64 differ in bit 6");
        // A voxel larger than one and a half targets is a chunk of its own; the chunks cover
        // every point in order.
        let order: Vec<SortedPoint> =
            (0..1000).map(|i| point(if i < 900 { 0 } else { 1 + (i as u64 - 900) / 10 }, i)).collect();
        let (chunks, voxels) = cut_chunks(&order, 100);
        assert_eq!((chunks[0].clone(), voxels), (0..900, 11));
        assert!(chunks.windows(2).all(|w| w[0].end == w[1].start) && chunks.last().unwrap().end == 1000);
        assert!(chunks[1..].iter().all(|c| c.len() <= 150), "{chunks:?}");
        assert_eq!(cut_chunks(&[], 100), (vec![], 0));
    }

    #[test]
    fn morton_inverts() {
        for v in [[0, 0, 0], [1, 2, 3], [(1 << 21) - 1, 0, 12345], [777, (1 << 21) - 1, (1 << 21) - 1]] {
            assert_eq!(unmorton(morton(v)), v);
        }
        assert_eq!(morton([1, 0, 0]), 1);
        assert_eq!(morton([0, 0, 1]), 4);
    }
}
