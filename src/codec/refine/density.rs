//! The density table (spec §10.3): how many points each merged cell decodes to, by its range
//! from a centre; the decoder's [`Expansion`] and the encoder's fit.

use crate::container::Density;

/// Spec §10.3: the range bin of grid cell `q` around the centre cell `centre` (from
/// [`centre_cell`]): with D the squared distance in cells (at least 1) and b its bit length,
/// 2 (b − 1) plus D's bit below the leading one, so four bins per doubling of the range.
pub fn range_bin(q: [u64; 3], centre: [i64; 3]) -> usize {
    // |q - c| < 2^63 (q < 2^41, |c| <= 2^62): each square < 2^126, the sum < 2^128.
    squared_range_bin((0..3).map(|a| (q[a] as i128 - centre[a] as i128).unsigned_abs().pow(2)).sum::<u128>())
}

/// Spec §10.3: the range bin of a squared distance `d2` (in cells or steps): with D = max(1, d2)
/// and b its bit length, 2 (b − 1) plus D's bit below the leading one.
pub fn squared_range_bin(d2: u128) -> usize {
    let d2 = d2.max(1);
    let b = 128 - d2.leading_zeros() as usize;
    let below = if b >= 2 { (d2 >> (b - 2)) as usize & 1 } else { 0 };
    2 * (b - 1) + below
}

/// Spec §10.3 (1.18): how many points a scan-order point at `range` steps from its chunk's centre
/// decodes to in a file whose density table has `counts` (at least one).
pub fn scan_copies(counts: &[u8], range: i64) -> u8 {
    let bin = squared_range_bin((range.unsigned_abs() as u128).pow(2)).min(counts.len().saturating_sub(1));
    counts.get(bin).copied().unwrap_or(1).max(1)
}

/// Spec §10.3: the density centre's grid cell, round((centre − origin) / step) clamped to ±2^62.
pub fn centre_cell(centre: [f64; 3], origin: [f64; 3], step: f64) -> [i64; 3] {
    const MAX: f64 = (1u64 << 62) as f64;
    std::array::from_fn(|a| ((centre[a] - origin[a]) / step).round().clamp(-MAX, MAX) as i64)
}

/// A file's density table (spec §10.3) on its grid: how many points a direct cell decodes to.
#[derive(Debug, Clone, Copy)]
pub struct Expansion<'a> {
    counts: &'a [u8],
    centre: [i64; 3],
    /// Filter 3's half side in this file, in cells.
    pub half_side: f64,
}

impl<'a> Expansion<'a> {
    pub fn new(d: &'a Density, origin: [f64; 3], step: f64) -> Self {
        let half_side = d.half_side as f64 / 100.0;
        Expansion { counts: &d.counts, centre: centre_cell(d.centre, origin, step), half_side }
    }

    /// The points a cell of `coded` decoded points becomes: at least its table count.
    #[inline]
    pub fn target(&self, q: [u64; 3], coded: u64) -> u64 {
        let bin = range_bin(q, self.centre).min(self.counts.len().saturating_sub(1));
        coded.max(self.counts.get(bin).map_or(1, |&c| c as u64))
    }
}

/// The half side the encoder writes in a density table, in hundredths of a cell: spreading a
/// cell's points less than filter 3 does balances D1's two directions once cells hold their full
/// counts (measured against 0.15, 0.25, 0.3 and scaled counts in doc/learned.md, "Density tables").
pub const DENSITY_HALF_SIDE: u8 = 20;

/// The density table the encoder writes (spec §10.3, informative): [`fit_density`] around each of
/// the `centres`, keeping the one whose table predicts the cells' counts best (least squared error;
/// the first of equals). A sweep in its sensor's frame has the sensor at the origin, but one moved
/// into a map frame does not; the caller offers a few guesses.
pub fn choose_density(cells: &[([u64; 3], u64)], centres: &[[f64; 3]], origin: [f64; 3], step: f64) -> Option<Density> {
    let error = |d: &Density| {
        let x = Expansion::new(d, origin, step);
        cells.iter().map(|&(q, n)| (n as f64 - x.target(q, 1) as f64).powi(2)).sum::<f64>()
    };
    centres
        .iter()
        .filter_map(|&c| fit_density(cells.iter().copied(), c, origin, step))
        .map(|d| (error(&d), d))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, d)| d)
}

/// The density table the encoder writes for merged cells around one centre: for each
/// range bin around `centre`, the mean number of input points its cells merged, rounded, 1 to 255;
/// bins without cells repeat the bin before (1 before the first). `None` when every bin says 1,
/// where the table would change nothing.
pub fn fit_density(
    cells: impl Iterator<Item = ([u64; 3], u64)>,
    centre: [f64; 3],
    origin: [f64; 3],
    step: f64,
) -> Option<Density> {
    let c = centre_cell(centre, origin, step);
    let counts = fit_counts(cells.map(|(q, n)| (range_bin(q, c), n)))?;
    Some(Density { centre, half_side: DENSITY_HALF_SIDE, counts })
}

/// A density table's counts (spec §10.3, informative) from `(range bin, points merged)` pairs: for
/// each bin the mean number of points, rounded half up, 1 to 255; bins without any repeat the bin
/// before (1 before the first). `None` when every bin says 1, where the table would change nothing.
pub fn fit_counts(merged: impl Iterator<Item = (usize, u64)>) -> Option<Vec<u8>> {
    let mut sums = [(0u64, 0u64); 256];
    for (bin, n) in merged {
        let s = &mut sums[bin.min(255)];
        *s = (s.0 + n, s.1 + 1);
    }
    let used = sums.iter().rposition(|s| s.1 > 0)? + 1;
    let mut counts = Vec::with_capacity(used);
    let mut last = 1u8;
    for &(sum, cells) in &sums[..used] {
        if cells > 0 {
            last = ((2 * sum + cells) / (2 * cells)).clamp(1, 255) as u8;
        }
        counts.push(last);
    }
    counts.iter().any(|&n| n > 1).then_some(counts)
}

/// The density table of a scan-order file whose points each stand for a run of consecutive
/// duplicates (spec §10.3, 1.18): `(range in steps, run length)` of each kept point. Its centre
/// (which scan-order points do not use: they are ranged from their chunk's) is `centre`.
pub fn scan_density(runs: impl Iterator<Item = (i64, u64)>, centre: [f64; 3]) -> Option<Density> {
    let counts = fit_counts(runs.map(|(r, n)| (squared_range_bin((r.unsigned_abs() as u128).pow(2)), n)))?;
    Some(Density { centre, half_side: DENSITY_HALF_SIDE, counts })
}

/// Spec §10.3: the density table of the merged cells (`runs`: each one's first input point and
/// count; the cells of learned voxels count too, they are few and merge like their neighbours).
/// Ranges are measured from the centre that predicts the counts best of: the coordinates' origin,
/// where a sweep in its sensor's frame has its sensor; the middle of the bounding box; and the
/// centroid of the densest 1 % of cells, which for a sweep moved into a map frame lie around the
/// sensor.
pub(in crate::codec) fn density_table(
    positions: &[[f64; 3]],
    runs: &[(u32, u32)],
    lo: [f64; 3],
    hi: [f64; 3],
    step: f64,
) -> Option<Density> {
    let cell = |i: u32| -> [u64; 3] {
        let p = &positions[i as usize];
        std::array::from_fn(|a| ((p[a] - lo[a]) / step).round() as u32 as u64)
    };
    let cells: Vec<([u64; 3], u64)> = runs.iter().map(|&(i, n)| (cell(i), n as u64)).collect();
    let mut counts: Vec<u64> = cells.iter().map(|c| c.1).collect();
    let top = counts.len() - 1 - (counts.len() - 1) / 100;
    let threshold = *counts.select_nth_unstable(top).1;
    let (mut sum, mut n) = ([0.0; 3], 0.0);
    for &(i, count) in runs {
        if count as u64 >= threshold {
            (0..3).for_each(|a| sum[a] += positions[i as usize][a]);
            n += 1.0;
        }
    }
    let dense = sum.map(|s| s / n);
    let middle = std::array::from_fn(|a| (lo[a] + hi[a]) / 2.0);
    choose_density(&cells, &[[0.0; 3], middle, dense], lo, step)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_bins_are_four_per_doubling_of_the_range() {
        let bin = |d2: u64| range_bin([d2, 0, 0], [0; 3]);
        // D = q² here: q = 0, 1 → D 1 → bin 0; q = 2 → D 4 → bin 4; q = 3 → D 9 (1001b) → 6.
        assert_eq!([0, 1, 2, 3, 4, 6, 8].map(bin), [0, 0, 4, 6, 8, 10, 12]);
        assert_eq!(range_bin([1, 1, 0], [0; 3]), 2, "D = 2");
        assert_eq!(range_bin([1, 1, 1], [0; 3]), 3, "D = 3 (11b)");
        assert_eq!(range_bin([5, 5, 5], [5, 5, 6]), 0);
        // The extremes: no overflow, and at most bin 255.
        let far = range_bin([(1 << 41) - 1; 3], [-(1 << 62); 3]);
        assert!(far <= 255 && far > 200, "{far}");
        assert_eq!(centre_cell([0.0; 3], [-1.0, 2.0, 1e300], 0.5), [2, -4, -(1 << 62)]);
    }

    #[test]
    fn density_tables_hold_rounded_means_and_repeat_across_gaps() {
        // Bins 0 (D = 1), 8 (D = 16..=23) and 12 (D = 64..=95); none between.
        let cells = [([1, 0, 0], 3), ([0, 1, 0], 4), ([4, 0, 0], 2), ([8, 0, 0], 1), ([0, 8, 0], 2)];
        let d = fit_density(cells.into_iter(), [0.0; 3], [0.0; 3], 1.0).unwrap();
        // 3.5 rounds half up to 4; 1.5 to 2.
        assert_eq!(d.counts, [4, 4, 4, 4, 4, 4, 4, 4, 2, 2, 2, 2, 2]);
        assert!(fit_density([([3, 0, 0], 1)].into_iter(), [0.0; 3], [0.0; 3], 1.0).is_none(), "all ones");
        let x = Expansion::new(&d, [0.0; 3], 1.0);
        assert_eq!((x.target([1, 0, 0], 1), x.target([4, 0, 0], 1), x.target([1000, 0, 0], 1)), (4, 2, 2));
        assert_eq!(x.target([1, 0, 0], 9), 9, "never fewer than coded");
    }

    #[test]
    fn scan_points_take_the_count_of_their_range_bin() {
        // Ranges 1 (bin 0), 3 (D 9: bin 6) and 100 (D 10000: bit length 14, next bit 0: bin 26).
        let d = scan_density([(1, 3), (1, 4), (3, 2), (100, 1)].into_iter(), [0.0; 3]).unwrap();
        assert_eq!(&d.counts[..7], [4, 4, 4, 4, 4, 4, 2]);
        assert_eq!(d.counts.len(), 27);
        assert_eq!(d.counts[26], 1);
        assert_eq!([0, 1, 3, 100, 1 << 23].map(|r| scan_copies(&d.counts, r)), [4, 4, 2, 1, 1]);
        assert_eq!(scan_copies(&[], 5), 1, "an empty table adds nothing");
        assert!(scan_density([(5, 1), (9, 1)].into_iter(), [0.0; 3]).is_none(), "all ones");
    }
}
