//! The acquisition order of a chunk's points (spec §8.11.9, 1.11): a path over the chunk's decoded
//! cells, so that the LAS fields, which follow the scanner (GPS time, scan angle, scan flags), are
//! coded in the order the scanner made the points, and the points decode in that order.
//!
//! The path goes pulse after pulse, using the points' returns (which the decoder has before the
//! LAS fields): after return r of n < r comes return r + 1 of n of the same pulse, predicted from
//! its previous return by the last offset between returns; otherwise a first return, predicted
//! from the previous two first returns, `f1 + (f1 - f0)`. The next point is coded as its rank
//! among the points not yet on the path of the return wanted, ordered by integer squared distance
//! to the prediction, then by their place in the chunk (its decoding order). Along a scan line the
//! rank is mostly 0. Ranks count only the points in the cube of `(2 RINGS + 1)^3` cells of a
//! spatial hash around the prediction, and from [`RANK_CAP`] on, outside that cube or of another
//! return, the point is coded instead by its place among the points not yet on the path (a
//! Fenwick tree), as a difference from the previous point's place. The work per point is
//! bounded: at most `(2 RINGS + 1)^3` cells of at most [`MAX_CELL_POINTS`] points each.

use crate::codec::fold_hash::FoldHash;
use crate::entropy::{Coder, IntModel, UIntModel};
use std::collections::HashMap;

/// Ranks from this on are coded as a place among the points not yet on the path.
pub const RANK_CAP: u64 = 64;
/// Rings of cells searched around the prediction's cell.
const RINGS: i64 = 2;
/// The most points a cell of the spatial hash may hold: bounds the decoder's work per point.
pub const MAX_CELL_POINTS: usize = 256;
/// The most a cell's side may be, as a power of two of grid steps.
const MAX_SHIFT: u32 = 31;
/// Points per cell the encoder aims its cell size at, over the chunk's horizontal extent: larger
/// cells find more next points within the rings searched, at more work a point.
const TARGET_CELL_POINTS: u64 = 16;

/// A candidate's distance from a prediction: squared horizontal distance, then vertical (the
/// heights of consecutive pulses vary most, over vegetation).
type Distance = (u64, u64);

/// The most a chunk's cells may span on an axis for a path (squared distances then fit 64 bits).
const MAX_EXTENT: u64 = 1 << 30;

/// Bytes a chunk's path takes to decode, per point, at most: the cells (global and relative),
/// the spatial hash (its members, visited flags, Fenwick tree, index), the path and the
/// reordering of the chunk's points and values (spec §9.2).
pub const SCRATCH_BYTES_PER_POINT: u64 = 24 + 12 + 4 + 1 + 4 + 40 + 4 + 8 + 24 + 16;

/// A chunk's global grid cells relative to their lowest corner, `None` when they span
/// [`MAX_EXTENT`] or more on an axis (such a chunk has no path).
pub fn chunk_cells(global: &[[u64; 3]]) -> Option<Vec<[u32; 3]>> {
    let lo: [u64; 3] = std::array::from_fn(|a| global.iter().map(|c| c[a]).min().unwrap_or(0));
    let fits = global.iter().all(|c| (0..3).all(|a| c[a] - lo[a] < MAX_EXTENT));
    fits.then(|| global.iter().map(|c| std::array::from_fn(|a| (c[a] - lo[a]) as u32)).collect())
}

/// Why a path could not be decoded.
pub type OrderError = String;

/// The contexts of a chunk's path: the rank in contexts of what is wanted (a first return or a
/// later one) and of the previous rank (0, other, escape); the escapes' places.
#[derive(Default)]
struct Models {
    rank: [[UIntModel; 3]; 2],
    place: IntModel,
}

/// The points a step of the path looks for: of return number `number`, and of `of` returns when given.
#[derive(Clone, Copy, PartialEq, Eq)]
struct Want {
    number: u8,
    of: Option<u8>,
}

/// A chunk's cells in a spatial hash of cubes of `2^shift` grid steps, with the points not yet on
/// the path.
struct Unvisited<'a> {
    cells: &'a [[u32; 3]],
    returns: Option<&'a [[u8; 2]]>,
    shift: u32,
    /// [`cell_key`] to the range of `members` of the cell's points of that return number.
    index: HashMap<u64, (u32, u32), FoldHash>,
    /// The points of each cell, cell after cell, in chunk order within a cell.
    members: Vec<u32>,
    visited: Vec<bool>,
    /// Fenwick tree of the points not yet visited, by chunk order.
    fenwick: Vec<u32>,
    left: usize,
    /// Scratch: candidates (distance, point).
    found: Vec<(Distance, u32)>,
}

impl<'a> Unvisited<'a> {
    fn new(cells: &'a [[u32; 3]], returns: Option<&'a [[u8; 2]]>, shift: u32) -> Result<Unvisited<'a>, OrderError> {
        let n = cells.len();
        let key = |i: u32| -> u64 {
            let c = cells[i as usize];
            let number = returns.map_or(0, |r| r[i as usize][0]);
            cell_key([c[0] >> shift, c[1] >> shift].map(i64::from), number).unwrap_or(u64::MAX)
        };
        let mut sorted: Vec<u32> = (0..n as u32).collect();
        sorted.sort_by_key(|&i| (key(i), i));
        let mut index = HashMap::default();
        let mut start = 0;
        while start < n {
            let k = key(sorted[start]);
            let mut end = start + 1;
            while end < n && key(sorted[end]) == k {
                end += 1;
            }
            if end - start > MAX_CELL_POINTS {
                return Err(format!(
                    "acquisition order: a cell of 2^{shift} steps holds {} points, more than {MAX_CELL_POINTS}",
                    end - start
                ));
            }
            index.insert(k, (start as u32, end as u32));
            start = end;
        }
        // Fenwick tree with every point present: node i holds the count of (i - lowbit(i), i].
        let fenwick = (1..=n).map(|i| (i & i.wrapping_neg()) as u32).collect();
        Ok(Unvisited {
            cells,
            returns,
            shift,
            index,
            members: sorted,
            visited: vec![false; n],
            fenwick,
            left: n,
            found: Vec::new(),
        })
    }

    /// The points not visited before point `i` in chunk order.
    fn place(&self, i: usize) -> u64 {
        let (mut k, mut sum) = (i, 0u64);
        while k > 0 {
            sum += u64::from(self.fenwick[k - 1]);
            k &= k - 1;
        }
        sum
    }

    /// The unvisited point at `place` (0-based) in chunk order.
    fn at_place(&self, place: u64) -> Option<usize> {
        if place >= self.left as u64 {
            return None;
        }
        let n = self.fenwick.len();
        let (mut pos, mut rest) = (0usize, place);
        let mut step = if n == 0 { 0 } else { 1usize << (usize::BITS - 1 - n.leading_zeros()) };
        while step > 0 {
            let next = pos + step;
            if next <= n && u64::from(self.fenwick[next - 1]) <= rest {
                pos = next;
                rest -= u64::from(self.fenwick[next - 1]);
            }
            step >>= 1;
        }
        Some(pos)
    }

    fn visit(&mut self, i: usize) {
        self.visited[i] = true;
        self.left -= 1;
        let mut k = i + 1;
        while k <= self.fenwick.len() {
            self.fenwick[k - 1] -= 1;
            k += k & k.wrapping_neg();
        }
    }

    fn distance(&self, i: u32, pred: [i64; 3]) -> Distance {
        let c = self.cells[i as usize];
        // Cells below MAX_EXTENT and predictions within twice that of them: each square fits.
        let d = |a: usize| (i64::from(c[a]) - pred[a]).unsigned_abs();
        (d(0).pow(2).saturating_add(d(1).pow(2)), d(2))
    }

    /// Adds the unvisited points of the cells at Chebyshev distance `r` from `centre` to `found`,
    /// and returns the squared horizontal distance below which every unvisited point within the
    /// square of `r` rings is now in `found`.
    fn ring(&mut self, centre: [i64; 2], r: i64, pred: [i64; 3], want: Want) -> u64 {
        for dx in -r..=r {
            // Inside the ring only its two cells of this column (r > 0 there).
            for dy in (-r..=r).filter(|dy| dx.abs() == r || dy.abs() == r) {
                let key = cell_key([centre[0] + dx, centre[1] + dy], want.number);
                if let Some(&(from, to)) = key.and_then(|k| self.index.get(&k)) {
                    for k in from..to {
                        let i = self.members[k as usize];
                        if !self.visited[i as usize] && self.is_wanted(i, want) {
                            let d = self.distance(i, pred);
                            self.found.push((d, i));
                        }
                    }
                }
            }
        }
        // The nearest grid point outside the square, along x or y.
        let side = 1i64 << self.shift;
        let margin = (0..2)
            .map(|a| {
                let lo = (centre[a] - r) * side;
                let hi = (centre[a] + r + 1) * side - 1;
                (pred[a] - lo).min(hi - pred[a]) + 1
            })
            .min()
            .unwrap_or(0);
        (margin.max(0) as u64).pow(2)
    }

    fn is_wanted(&self, i: u32, want: Want) -> bool {
        let r = self.returns.map_or([0, 0], |r| r[i as usize]);
        r[0] == want.number && want.of.is_none_or(|of| r[1] == of)
    }

    fn centre(&self, pred: [i64; 3]) -> [i64; 2] {
        std::array::from_fn(|a| pred[a] >> self.shift)
    }

    /// The rank of point `target` among the unvisited points near `pred`, if below [`RANK_CAP`].
    fn rank(&mut self, pred: [i64; 3], want: Want, target: u32) -> Option<u64> {
        let centre = self.centre(pred);
        let d = self.distance(target, pred);
        let within = |c: &[u32; 3]| (0..2).all(|a| ((i64::from(c[a]) >> self.shift) - centre[a]).abs() <= RINGS);
        if !within(&self.cells[target as usize]) || !self.is_wanted(target, want) {
            return None;
        }
        self.found.clear();
        for r in 0..=RINGS {
            let bound = self.ring(centre, r, pred, want);
            if d.0 < bound || r == RINGS {
                let rank = self.found.iter().filter(|&&(e, i)| (e, i) < (d, target)).count() as u64;
                return (rank < RANK_CAP).then_some(rank);
            }
            if self.found.iter().filter(|&&(e, _)| e.0 < bound).count() as u64 >= RANK_CAP {
                return None;
            }
        }
        None
    }

    /// The unvisited point of rank `rank` near `pred` (see [`Self::rank`]).
    fn nth(&mut self, pred: [i64; 3], want: Want, rank: u64) -> Option<u32> {
        let centre = self.centre(pred);
        self.found.clear();
        for r in 0..=RINGS {
            let bound = self.ring(centre, r, pred, want);
            // The candidates closer than `bound` are the first ones in order; the rank-th of all
            // is then one of them.
            let sure = match r == RINGS {
                true => self.found.len() as u64,
                false => self.found.iter().filter(|&&(e, _)| e.0 < bound).count() as u64,
            };
            if sure > rank {
                return Some(self.found.select_nth_unstable(rank as usize).1 .1);
            }
        }
        None
    }
}

/// A horizontal cell and a return number (at most 15) as one key; `None` for a cell no point of
/// [`chunk_cells`] can be in.
fn cell_key(cell: [i64; 2], number: u8) -> Option<u64> {
    let inside = |c: i64| (0..MAX_EXTENT as i64).contains(&c);
    (inside(cell[0]) && inside(cell[1]))
        .then(|| (cell[0] as u64) << 34 | (cell[1] as u64) << 4 | u64::from(number & 15))
}

/// The cell side, as a power of two of grid steps, for the encoder: about [`TARGET_CELL_POINTS`]
/// points a cell over the chunk's horizontal extent (airborne tiles are surfaces seen from above),
/// made finer while a cell holds more than [`MAX_CELL_POINTS`].
fn choose_shift(cells: &[[u32; 3]], returns: Option<&[[u8; 2]]>) -> Option<u32> {
    let n = cells.len() as u64;
    let (mut lo, mut hi) = ([u32::MAX; 3], [0u32; 3]);
    for c in cells {
        for a in 0..3 {
            lo[a] = lo[a].min(c[a]);
            hi[a] = hi[a].max(c[a]);
        }
    }
    let area = (u64::from(hi[0] - lo[0]) + 1) * (u64::from(hi[1] - lo[1]) + 1);
    // side^2 = area * TARGET / n
    let side2 = area.saturating_mul(TARGET_CELL_POINTS) / n.max(1);
    let mut shift = ((64 - side2.leading_zeros()) / 2).min(MAX_SHIFT);
    loop {
        let number = |i: usize| returns.map_or(0, |r| r[i][0]);
        let mut keys: Vec<([u32; 2], u8)> =
            cells.iter().enumerate().map(|(i, c)| ([c[0] >> shift, c[1] >> shift], number(i))).collect();
        keys.sort_unstable();
        let fullest = keys.chunk_by(|a, b| a == b).map(<[_]>::len).max().unwrap_or(0);
        if fullest <= MAX_CELL_POINTS {
            return Some(shift);
        }
        shift = shift.checked_sub(1)?;
    }
}

/// Codes the path `order` (every point of the chunk once, by its place in `cells`, the chunk's
/// cells from [`chunk_cells`], with their `returns` where the file has them), or decodes one;
/// returns the path. `None`: no path (the encoder's `order` is `None`, or it found no cell size
/// for the chunk), and the chunk keeps its decoding order.
pub fn code_path<C: Coder>(
    c: &mut C,
    cells: &[[u32; 3]],
    returns: Option<&[[u8; 2]]>,
    order: Option<&[u32]>,
) -> Result<Option<Vec<u32>>, OrderError> {
    let n = cells.len();
    // 0: no path; else the cell shift + 1.
    let shift = order.and_then(|_| choose_shift(cells, returns)).map_or(0, |s| u64::from(s) + 1);
    let shift = c.uint(&mut UIntModel::default(), shift);
    if shift == 0 {
        return Ok(None);
    }
    if shift > u64::from(MAX_SHIFT) + 1 {
        return Err(format!("acquisition order: cell shift {} above {MAX_SHIFT}", shift - 1));
    }
    let mut set = Unvisited::new(cells, returns, shift as u32 - 1)?;
    let mut m = Models::default();
    let mut path: Vec<u32> = Vec::with_capacity(n);
    let (mut previous, mut last_place) = (0usize, 0i64);
    let cell = |i: u32| cells[i as usize].map(i64::from);
    let returns_of = |i: u32| returns.map_or([0, 0], |r| r[i as usize]);
    // The last two first returns (without returns: the last two points), and the last offset
    // between two returns of a pulse.
    let (mut firsts, mut between): ([Option<u32>; 2], [i64; 3]) = ([None; 2], [0; 3]);
    for step in 0..n {
        let target = order.map(|o| o[step]);
        let last = path.last().copied();
        let (pred, want, kind) = match last.map(|i| (i, returns_of(i))) {
            Some((i, [r, of])) if returns.is_some() && r >= 1 && r < of => {
                let p = cell(i);
                (Some(std::array::from_fn(|a| p[a] + between[a])), Want { number: r + 1, of: Some(of) }, 1)
            }
            _ => {
                let number = if returns.is_some() { 1 } else { 0 };
                let pred = firsts[1].map(|f1| {
                    let (p1, p0) = (cell(f1), cell(firsts[0].unwrap_or(f1)));
                    [2 * p1[0] - p0[0], 2 * p1[1] - p0[1], p1[2]]
                });
                (pred, Want { number, of: None }, 0)
            }
        };
        let rank = match (pred, target) {
            (Some(p), Some(t)) => set.rank(p, want, t).unwrap_or(RANK_CAP),
            _ => RANK_CAP,
        };
        let rank = if pred.is_some() { c.uint(&mut m.rank[kind][previous], rank) } else { RANK_CAP };
        let next = match (rank, pred) {
            (r, Some(p)) if r < RANK_CAP => {
                set.nth(p, want, r).ok_or_else(|| format!("acquisition order: point {step}: rank {r} has no point"))?
            }
            (RANK_CAP, _) => {
                let place = target.map_or(0, |t| set.place(t as usize) as i64);
                let place = last_place.checked_add(c.int(&mut m.place, place - last_place));
                let at = place.and_then(|p| u64::try_from(p).ok()).and_then(|p| set.at_place(p));
                at.ok_or_else(|| {
                    format!("acquisition order: point {step}: place {place:?} of {} points left", set.left)
                })? as u32
            }
            (r, _) => return Err(format!("acquisition order: point {step}: rank {r} above {RANK_CAP}")),
        };
        previous = match rank {
            0 => 0,
            RANK_CAP => 2,
            _ => 1,
        };
        let [r, _] = returns_of(next);
        if returns.is_none() || r <= 1 {
            firsts = [firsts[1], Some(next)];
        } else if let Some(i) = last.filter(|&i| returns_of(i)[0] + 1 == r) {
            let (a, b) = (cell(i), cell(next));
            between = std::array::from_fn(|k| b[k] - a[k]);
        }
        last_place = set.place(next as usize) as i64;
        set.visit(next as usize);
        path.push(next);
    }
    Ok(Some(path))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::entropy::{Decoder, Encoder};

    fn round_trip(cells: &[[u32; 3]], order: &[u32]) -> usize {
        let mut enc = Encoder::new();
        let coded = code_path(&mut enc, cells, None, Some(order)).unwrap().unwrap();
        assert_eq!(coded, order);
        let bytes = enc.finish();
        let mut dec = Decoder::new(&bytes);
        assert_eq!(code_path(&mut dec, cells, None, None).unwrap().unwrap(), order);
        bytes.len()
    }

    #[test]
    fn scan_lines_cost_little_and_any_order_round_trips() {
        // Scan lines back and forth over a surface, two returns on some pulses.
        let mut cells = Vec::new();
        for line in 0..40u32 {
            for k in 0..100u32 {
                let x = if line % 2 == 0 { k * 30 } else { 2970 - k * 30 };
                cells.push([x + 1000, line * 40 + 1000, 500 + (k * 7) % 13]);
                if k % 9 == 0 {
                    cells.push([x + 1000, line * 40 + 1000, 300]);
                }
            }
        }
        // Chunk order: sorted; the path: the scan order.
        let mut sorted: Vec<u32> = (0..cells.len() as u32).collect();
        sorted.sort_by_key(|&i| cells[i as usize]);
        let chunk: Vec<[u32; 3]> = sorted.iter().map(|&i| cells[i as usize]).collect();
        let mut place = vec![0u32; cells.len()];
        for (k, &i) in sorted.iter().enumerate() {
            place[i as usize] = k as u32;
        }
        let bytes = round_trip(&chunk, &place);
        assert!(bytes * 8 < 2 * cells.len(), "{bytes} bytes for {} points", cells.len());
        // A shuffled order round-trips too, at a cost.
        let mut seed = 7u64;
        let mut shuffled = place.clone();
        for k in (1..shuffled.len()).rev() {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            shuffled.swap(k, (seed >> 33) as usize % (k + 1));
        }
        round_trip(&chunk, &shuffled);
        // Duplicates.
        round_trip(&[[5, 5, 5]; 10], &[3, 1, 4, 0, 5, 9, 2, 6, 8, 7]);
        round_trip(&[[0, 0, 0]], &[0]);
    }

    #[test]
    fn garbage_never_panics() {
        let cells: Vec<[u32; 3]> = (0..500u32).map(|i| [i % 17, i / 17, i % 5]).collect();
        for seed in 0..200u64 {
            let bytes: Vec<u8> =
                (0..64).map(|k| (seed.wrapping_mul(2654435761).wrapping_add(k * 97) >> 3) as u8).collect();
            let mut dec = Decoder::new(&bytes);
            let _ = code_path(&mut dec, &cells, None, None);
        }
    }
}
