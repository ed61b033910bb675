//! The refinement filters of spec §10.1: where inside its cell a direct-mode point is put back.
//!
//! A cell's input points rarely sit at its centre: LiDAR points lie on surfaces, and which of a
//! cell's neighbours are occupied says on which side of the cell the surface passes. A filter
//! predicts that in-cell offset from the occupancy of the 124 cells around it (5 × 5 × 5), with
//! weights fixed by a table of the spec (`spec/tables/`), fitted once on KITTI `train`:
//! - filter 1, linear, integer weights (`examples/fit_refine.rs`);
//! - filter 2, a small multilayer perceptron in f32 with a fixed order of operations
//!   (`examples/train_refine.rs`), which gains about twice as much.
//!
//! It costs no bits: the file only names the filter (an ancillary `rfin` section), and a reader that
//! ignores the section still gets every point within step / 2 of its cell's centre.

use std::sync::OnceLock;

/// The filters an `rfin` payload names (spec §10.1).
pub const FILTER_LINEAR_1: u8 = 1;
pub const FILTER_MLP_2: u8 = 2;

/// Neighbourhood radius in cells: offsets -R..=R on each axis.
const R: i32 = 2;
const SIDE: usize = (2 * R + 1) as usize;
/// Table rows: one per offset, the centre row being the constant term.
const ROWS: usize = SIDE * SIDE * SIDE;
/// Row of the centre, d = (0, 0, 0).
const CENTRE: usize = ROWS / 2;
/// Offsets are in units of 2^-16 cell and clamped to half a cell either way.
pub const OFFSET_ONE: i64 = 1 << 16;
const OFFSET_MAX: i64 = OFFSET_ONE / 2;

const TABLE_1: &str = include_str!("../../spec/tables/rfin-1.txt");
const TABLE_2: &str = include_str!("../../spec/tables/rfin-2.txt");

/// A refinement filter (spec §10.1).
#[derive(Debug, Clone)]
pub enum Filter {
    /// Filter 1: for each neighbour offset d (row from [`row`]), the integer weights it adds to the
    /// x, y and z offset of a cell when the cell at d is occupied.
    Linear(Vec<[i32; 3]>),
    /// Filter 2: a perceptron over the occupied neighbours.
    Mlp(Mlp),
}

/// Filter 2's hidden widths (its table's header must say so).
const H1: usize = 48;
const H2: usize = 16;

/// Filter 2's network: h1 = relu(sum of the rows of `w1` of the occupied neighbours and the
/// centre row), h2 = relu(w2 h1 + b2), offset = w3 h2 + b3, in f32, in the order of spec §10.1.
/// Fixed widths let the compiler keep the layers in registers.
#[derive(Debug, Clone)]
pub struct Mlp {
    /// One row per neighbour offset, the centre row being the bias.
    w1: Vec<[f32; H1]>,
    w2: Vec<[f32; H2]>,
    b2: [f32; H2],
    w3: Vec<[f32; 3]>,
    b3: [f32; 3],
}

/// Row of offset d: z slowest, x fastest, as the tables list them.
fn row(d: [i32; 3]) -> usize {
    (((d[2] + R) as usize * SIDE) + (d[1] + R) as usize) * SIDE + (d[0] + R) as usize
}

/// The data lines of a table: without `#` comments and blank lines.
fn data_lines(text: &str) -> impl Iterator<Item = &str> {
    text.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty())
}

impl Filter {
    /// Parses filter 1's table: `ROWS` lines `dx dy dz wx wy wz` in row order. `None` if it is not
    /// exactly that.
    fn parse_linear(text: &str) -> Option<Filter> {
        let mut weights = Vec::with_capacity(ROWS);
        for line in data_lines(text) {
            let v: Vec<i32> = line.split_whitespace().map(|t| t.parse().ok()).collect::<Option<_>>()?;
            let [dx, dy, dz, wx, wy, wz] = v[..] else { return None };
            if [dx, dy, dz].iter().any(|c| c.abs() > R) || row([dx, dy, dz]) != weights.len() {
                return None;
            }
            weights.push([wx, wy, wz]);
        }
        (weights.len() == ROWS).then_some(Filter::Linear(weights))
    }

    /// Parses filter 2's table: a line `mlp 125 48 16 3`, then the rows of w1 (125 lines of 48
    /// numbers), of w2 and b2 (49 lines of 16), of w3 and b3 (17 lines of 3). `None` if it is not
    /// exactly that.
    fn parse_mlp(text: &str) -> Option<Filter> {
        fn rows<const W: usize>(lines: &mut dyn Iterator<Item = &str>, n: usize) -> Option<Vec<[f32; W]>> {
            (0..n)
                .map(|_| {
                    let r: Vec<f32> =
                        lines.next()?.split_whitespace().map(|t| t.parse().ok()).collect::<Option<_>>()?;
                    r.iter().all(|x| x.is_finite()).then_some(())?;
                    r.try_into().ok()
                })
                .collect()
        }
        let mut lines = data_lines(text);
        let head: Vec<&str> = lines.next()?.split_whitespace().collect();
        if head != ["mlp", "125", "48", "16", "3"] {
            return None;
        }
        let w1 = rows::<H1>(&mut lines, ROWS)?;
        let mut w2 = rows::<H2>(&mut lines, H1 + 1)?;
        let b2 = w2.pop()?;
        let mut w3 = rows::<3>(&mut lines, H2 + 1)?;
        let b3 = w3.pop()?;
        lines.next().is_none().then_some(Filter::Mlp(Mlp { w1, w2, b2, w3, b3 }))
    }

    /// The filter an `rfin` section names; `None` for a filter this build does not know, which a
    /// decoder then ignores (spec §10.1).
    pub fn get(id: u8) -> Option<&'static Filter> {
        static LINEAR_1: OnceLock<Option<Filter>> = OnceLock::new();
        static MLP_2: OnceLock<Option<Filter>> = OnceLock::new();
        match id {
            FILTER_LINEAR_1 => LINEAR_1.get_or_init(|| Filter::parse_linear(TABLE_1)).as_ref(),
            FILTER_MLP_2 => MLP_2.get_or_init(|| Filter::parse_mlp(TABLE_2)).as_ref(),
            _ => None,
        }
    }

    /// The offset of a cell whose occupied neighbours' rows are the set bits of `mask`, in units
    /// of 2^-16 cell, each component within ±1/2 cell.
    fn offset(&self, mask: u128) -> [i32; 3] {
        // Set bits in increasing order: the row order in which spec §10.1 sums.
        let occupied = SetBits(mask);
        match self {
            Filter::Linear(w) => {
                let mut s = w[CENTRE].map(i64::from);
                for r in occupied {
                    (0..3).for_each(|a| s[a] += w[r][a] as i64);
                }
                s.map(|v| v.clamp(-OFFSET_MAX, OFFSET_MAX) as i32)
            }
            Filter::Mlp(m) => {
                let mut h1 = m.w1[CENTRE];
                for r in occupied {
                    for (acc, w) in h1.iter_mut().zip(&m.w1[r]) {
                        *acc += *w;
                    }
                }
                let mut h2 = m.b2;
                // ReLU: units at or below zero add nothing (spec §10.1 skips them).
                for (x, w) in h1.iter().zip(&m.w2).filter(|(&x, _)| x > 0.0) {
                    for (acc, w) in h2.iter_mut().zip(w) {
                        *acc += x * *w;
                    }
                }
                let mut o = m.b3;
                for (x, w) in h2.iter().zip(&m.w3).filter(|(&x, _)| x > 0.0) {
                    (0..3).for_each(|a| o[a] += x * w[a]);
                }
                // f32 to 2^-16 cell: clamp, scale by a power of two (exact), round half away.
                o.map(|v| (v.clamp(-0.5, 0.5) * OFFSET_ONE as f32).round() as i32)
            }
        }
    }

    /// The offset of every cell of `cells` (distinct grid cells of one chunk's direct voxels), in
    /// units of 2^-16 cell, each component within ±1/2 cell (spec §10.1).
    pub fn offsets(&self, cells: &[[u64; 3]]) -> Vec<[i32; 3]> {
        // Cells sorted by (x, y, z) form columns of equal (x, y), and columns of equal x form
        // slabs sorted by y. Walking one slab's columns in y order, a cursor per neighbouring slab
        // (x - 2 ..= x + 2) only moves forward, so each column finds its up to 25 neighbouring
        // columns without a lookup; each of its cells then finds its neighbours by z.
        let mut order: Vec<u32> = (0..cells.len() as u32).collect();
        order.sort_unstable_by_key(|&i| cells[i as usize]);
        let z: Vec<u64> = order.iter().map(|&i| cells[i as usize][2]).collect();
        // Columns as (x, y, range in `order`); slabs as (x, range in `columns`).
        let mut columns: Vec<(u64, u64, std::ops::Range<usize>)> = Vec::new();
        for (k, &i) in order.iter().enumerate() {
            let c = cells[i as usize];
            match columns.last_mut() {
                Some(col) if (col.0, col.1) == (c[0], c[1]) => col.2.end = k + 1,
                _ => columns.push((c[0], c[1], k..k + 1)),
            }
        }
        let mut slabs: Vec<(u64, std::ops::Range<usize>)> = Vec::new();
        for (k, col) in columns.iter().enumerate() {
            match slabs.last_mut() {
                Some(slab) if slab.0 == col.0 => slab.1.end = k + 1,
                _ => slabs.push((col.0, k..k + 1)),
            }
        }
        let mut out = vec![[0i32; 3]; cells.len()];
        let mut near: Vec<(i32, i32, &[u64])> = Vec::with_capacity(SIDE * SIDE);
        // Neighbourhoods repeat (flat ground, walls, empty space): each is evaluated once per call.
        let mut known: std::collections::HashMap<u128, [i32; 3], MaskHash> = Default::default();
        for (s, slab) in slabs.iter().enumerate() {
            // The neighbouring slabs (dx, cursor, end); they lie within two places of this one.
            let mut cursors: Vec<(i32, usize, usize)> = slabs[s.saturating_sub(2)..(s + 3).min(slabs.len())]
                .iter()
                .filter(|n| n.0.abs_diff(slab.0) <= R as u64)
                .map(|n| ((n.0 as i64 - slab.0 as i64) as i32, n.1.start, n.1.end))
                .collect();
            for col in &columns[slab.1.clone()] {
                near.clear();
                for (dx, cursor, end) in cursors.iter_mut() {
                    while *cursor < *end && columns[*cursor].1 + (R as u64) < col.1 {
                        *cursor += 1;
                    }
                    for n in columns[*cursor..*end].iter().take_while(|n| n.1 <= col.1 + R as u64) {
                        near.push((*dx, (n.1 as i64 - col.1 as i64) as i32, &z[n.2.clone()]));
                    }
                }
                let (start, end) = (col.2.start, col.2.end);
                for k in start..end {
                    let cz = z[k];
                    let mut mask = 0u128;
                    for &(dx, dy, col) in &near {
                        let from = col.partition_point(|&v| v + (R as u64) < cz);
                        for &nz in col[from..].iter().take_while(|&&v| v <= cz + R as u64) {
                            let dz = (nz as i64 - cz as i64) as i32;
                            if (dx, dy, dz) != (0, 0, 0) {
                                mask |= 1 << row([dx, dy, dz]);
                            }
                        }
                    }
                    out[order[k] as usize] = *known.entry(mask).or_insert_with(|| self.offset(mask));
                }
            }
        }
        out
    }
}

/// The set bits of a mask, lowest first.
struct SetBits(u128);

impl Iterator for SetBits {
    type Item = usize;

    #[inline]
    fn next(&mut self) -> Option<usize> {
        (self.0 != 0).then(|| {
            let r = self.0.trailing_zeros() as usize;
            self.0 &= self.0 - 1;
            r
        })
    }
}

/// Hashes a neighbourhood mask for [`Filter::offsets`]' memo: a multiply-fold, enough for keys
/// that are not chosen against it (a hostile file can at worst slow its own decoding).
#[derive(Default, Clone, Copy)]
struct MaskHasher(u64);

impl std::hash::Hasher for MaskHasher {
    fn finish(&self) -> u64 {
        self.0
    }

    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0.rotate_left(8) ^ b as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        }
    }

    fn write_u128(&mut self, v: u128) {
        let folded = (v as u64) ^ ((v >> 64) as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        self.0 = (folded ^ folded >> 29).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    }
}

type MaskHash = std::hash::BuildHasherDefault<MaskHasher>;

/// A point's coordinate from its grid cell and refinement offset (spec §10.1): exact in f64 up
/// to the final multiply and add, and equal to the unrefined §10 coordinate for a zero offset.
#[inline]
pub fn coordinate(origin: f64, q: u64, offset: i32, step: f64) -> f64 {
    origin + (q as f64 + offset as f64 / OFFSET_ONE as f64) * step
}

/// Bytes per cell [`Filter::offsets`] holds while it runs, for the allocation budget: the sorted
/// order (4) and z values (8), the columns and slabs (at most one of each a cell, 40 + 24 bytes),
/// the memo of neighbourhoods (at most one a cell, 28 bytes and a control byte, at most twice
/// over) and the offsets (12).
pub const SCRATCH_BYTES_PER_CELL: u64 = 4 + 8 + 40 + 24 + 2 * 32 + 12;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_parses_and_is_symmetric_in_x_and_y() {
        let Some(Filter::Linear(w)) = Filter::get(FILTER_LINEAR_1) else { panic!("the shipped table parses") };
        assert!(matches!(Filter::get(FILTER_MLP_2), Some(Filter::Mlp(_))), "so does filter 2's");
        assert!(Filter::get(0).is_none() && Filter::get(3).is_none());
        // Fitted with every mirroring and swap of x and y: mirroring x negates wx, keeps wy, wz.
        for dz in -R..=R {
            for dy in -R..=R {
                for dx in -R..=R {
                    let (m, s) = (w[row([-dx, dy, dz])], w[row([dy, dx, dz])]);
                    let w = w[row([dx, dy, dz])];
                    assert_eq!([w[0], w[1], w[2]], [-m[0], m[1], m[2]], "d = {:?}", [dx, dy, dz]);
                    assert_eq!([w[0], w[2]], [s[1], s[2]], "swap at d = {:?}", [dx, dy, dz]);
                }
            }
        }
        assert!(Filter::parse_linear("0 0 0 1 2 3").is_none(), "too few rows");
        assert!(Filter::parse_linear(&TABLE_1.replace("-2 -2 -2", "-2 -2 -3")).is_none());
        assert!(Filter::parse_mlp(&TABLE_2.replacen("\nmlp 125 ", "\nmlp 124 ", 1)).is_none());
        assert!(Filter::parse_mlp(&TABLE_2.replacen("\nmlp 125 48", "\nmlp 125 47", 1)).is_none(), "wrong width");
        assert!(Filter::parse_mlp(&format!("{TABLE_2}\n1 2 3")).is_none(), "a line too many");
    }

    #[test]
    fn a_cell_on_the_edge_of_a_layer_moves_towards_it() {
        // A flat layer of cells at z = 10 and another at z = 11, only under half the area: a cell
        // of the upper layer has occupied neighbours below, so its points lie low in the cell.
        let mut cells: Vec<[u64; 3]> = Vec::new();
        for x in 0..20 {
            for y in 0..20 {
                cells.push([x, y, 10]);
                if x < 10 {
                    cells.push([x, y, 11]);
                }
            }
        }
        for id in [FILTER_LINEAR_1, FILTER_MLP_2] {
            let o = Filter::get(id).unwrap().offsets(&cells);
            let at = |c: [u64; 3]| o[cells.iter().position(|&x| x == c).unwrap()];
            assert!(at([5, 5, 11])[2] < 0, "filter {id}: {:?}", at([5, 5, 11]));
            assert!(at([5, 5, 10])[2] > 0, "filter {id}: {:?}", at([5, 5, 10]));
            assert!(o.iter().all(|v| v.iter().all(|&c| (c as i64).abs() <= OFFSET_MAX)));
            // The upper layer ends at x = 9: its last cells lean back towards it.
            assert!(at([9, 5, 11])[0] < 0, "filter {id}: {:?}", at([9, 5, 11]));
        }
        assert_eq!(coordinate(1.5, 7, 0, 0.25), 1.5 + 7.0 * 0.25);
        assert_eq!(coordinate(0.0, 4, -(OFFSET_ONE as i32) / 2, 1.0), 3.5);
    }

    #[test]
    fn cells_at_the_grid_edge_have_no_outside_neighbours() {
        // Two lone cells, one at the far corner of the grid, and a pair at the origin whose
        // neighbourhoods reach below 0.
        let cells = [[0, 0, 0], [1 << 41, 1 << 41, 1 << 41], [1, 0, 0], [50, 50, 50]];
        for id in [FILTER_LINEAR_1, FILTER_MLP_2] {
            let o = Filter::get(id).unwrap().offsets(&cells);
            assert_eq!(o.len(), 4);
            assert_eq!(o[1], o[3], "filter {id}: lone cells get the same offset wherever they are");
            assert_ne!(o[0], o[1], "filter {id}: a neighbour changes the offset");
            // The pair is mirrored in x: their x offsets point at each other.
            assert!(o[0][0] > 0 && o[2][0] < 0, "filter {id}: {:?}", [o[0], o[2]]);
        }
        let Some(Filter::Linear(w)) = Filter::get(FILTER_LINEAR_1) else { panic!() };
        assert_eq!(w[CENTRE][0], w[CENTRE][1], "filter 1 is symmetric in x and y");
    }
}
