//! The refinement filter of spec §10.1: where inside its cell a direct-mode point is put back.
//!
//! A cell's input points rarely sit at its centre: LiDAR points lie on surfaces, and which of a
//! cell's neighbours are occupied says on which side of the cell the surface passes. Filter 1 is a
//! linear prediction of that in-cell offset from the occupancy of the 124 cells around it
//! (5 × 5 × 5), fitted once on KITTI `train` (`examples/fit_refine.rs`) and fixed by the table
//! `spec/tables/rfin-1.txt`, in integers so every decoder computes the same offsets. It costs no
//! bits: the file only names the filter (an ancillary `rfin` section), and a reader that ignores
//! the section still gets every point within step / 2 of its cell's centre.

use std::sync::OnceLock;

/// The filter the `rfin` payload names (spec §10.1).
pub const FILTER_LINEAR_1: u8 = 1;

/// Neighbourhood radius in cells: offsets -R..=R on each axis.
const R: i32 = 2;
const SIDE: usize = (2 * R + 1) as usize;
/// Table rows: one per offset, the centre row being the constant term.
const ROWS: usize = SIDE * SIDE * SIDE;
/// Offsets are in units of 2^-16 cell and clamped to half a cell either way.
pub const OFFSET_ONE: i64 = 1 << 16;
const OFFSET_MAX: i64 = OFFSET_ONE / 2;

const TABLE_1: &str = include_str!("../../spec/tables/rfin-1.txt");

/// A refinement filter: for each neighbour offset d (row index from [`row`]), the weight it adds
/// to the x, y and z offset of a cell when the cell at d is occupied.
#[derive(Debug, Clone)]
pub struct Filter {
    weights: Vec<[i32; 3]>,
}

/// Row of offset d: z slowest, x fastest, as the table lists them.
fn row(d: [i32; 3]) -> usize {
    (((d[2] + R) as usize * SIDE) + (d[1] + R) as usize) * SIDE + (d[0] + R) as usize
}

impl Filter {
    /// Parses a table of spec §10.1: `#` comment lines, then `ROWS` lines `dx dy dz wx wy wz` in
    /// row order. `None` if it is not exactly that.
    fn parse(text: &str) -> Option<Filter> {
        let mut weights = Vec::with_capacity(ROWS);
        for line in text.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty()) {
            let v: Vec<i32> = line.split_whitespace().map(|t| t.parse().ok()).collect::<Option<_>>()?;
            let [dx, dy, dz, wx, wy, wz] = v[..] else { return None };
            if row([dx, dy, dz]) != weights.len() || [dx, dy, dz].iter().any(|c| c.abs() > R) {
                return None;
            }
            weights.push([wx, wy, wz]);
        }
        (weights.len() == ROWS).then_some(Filter { weights })
    }

    /// The filter a `rfin` section names; `None` for a filter this build does not know, which a
    /// decoder then ignores (spec §10.1).
    pub fn get(id: u8) -> Option<&'static Filter> {
        static LINEAR_1: OnceLock<Option<Filter>> = OnceLock::new();
        match id {
            FILTER_LINEAR_1 => LINEAR_1.get_or_init(|| Filter::parse(TABLE_1)).as_ref(),
            _ => None,
        }
    }

    /// The offset of every cell of `cells` (distinct grid cells of one chunk's direct voxels), in
    /// units of 2^-16 cell, each component within ±1/2 cell (spec §10.1).
    pub fn offsets(&self, cells: &[[u64; 3]]) -> Vec<[i32; 3]> {
        // Cells sorted by (x, y, z) form columns of equal (x, y); each column looks up its 25
        // neighbouring columns once and then finds the neighbours of each of its cells by z.
        let mut order: Vec<u32> = (0..cells.len() as u32).collect();
        order.sort_unstable_by_key(|&i| cells[i as usize]);
        let z: Vec<u64> = order.iter().map(|&i| cells[i as usize][2]).collect();
        let columns = ColumnMap::new(cells, &order);
        let centre = self.weights[row([0, 0, 0])].map(i64::from);
        let mut out = vec![[0i32; 3]; cells.len()];
        let mut near: Vec<(i32, i32, &[u64])> = Vec::with_capacity(SIDE * SIDE);
        let mut start = 0;
        while start < order.len() {
            let c = cells[order[start] as usize];
            let mut end = start + 1;
            while end < order.len() && cells[order[end] as usize][..2] == c[..2] {
                end += 1;
            }
            near.clear();
            for dy in -R..=R {
                for dx in -R..=R {
                    let (x, y) = (c[0] as i64 + dx as i64, c[1] as i64 + dy as i64);
                    if x < 0 || y < 0 {
                        continue;
                    }
                    if let Some(r) = columns.get([x as u64, y as u64]) {
                        near.push((dx, dy, &z[r]));
                    }
                }
            }
            for k in start..end {
                let cz = z[k];
                let mut s = centre;
                for &(dx, dy, col) in &near {
                    let from = col.partition_point(|&v| v + (R as u64) < cz);
                    for &nz in col[from..].iter().take_while(|&&v| v <= cz + R as u64) {
                        let dz = (nz as i64 - cz as i64) as i32;
                        if (dx, dy, dz) != (0, 0, 0) {
                            let w = self.weights[row([dx, dy, dz])];
                            (0..3).for_each(|a| s[a] += w[a] as i64);
                        }
                    }
                }
                out[order[k] as usize] = s.map(|v| v.clamp(-OFFSET_MAX, OFFSET_MAX) as i32);
            }
            start = end;
        }
        out
    }
}

/// A point's coordinate from its grid cell and refinement offset (spec §10.1): exact in f64 up
/// to the final multiply and add, and equal to the unrefined §10 coordinate for a zero offset.
#[inline]
pub fn coordinate(origin: f64, q: u64, offset: i32, step: f64) -> f64 {
    origin + (q as f64 + offset as f64 / OFFSET_ONE as f64) * step
}

/// Bytes per cell [`Filter::offsets`] holds while it runs, for the allocation budget: the sorted
/// order (4) and z values (8), the column map (at most four slots a cell, 40 bytes each) and the
/// offsets (12).
pub const SCRATCH_BYTES_PER_CELL: u64 = 4 + 8 + 4 * 40 + 12;

/// Open-addressing map from a column (x, y) to its range in the (x, y, z)-sorted cells, sized to
/// twice the cells.
struct ColumnMap {
    slots: Vec<Option<([u64; 2], std::ops::Range<usize>)>>,
    mask: usize,
}

impl ColumnMap {
    fn new(cells: &[[u64; 3]], order: &[u32]) -> ColumnMap {
        let size = (cells.len() * 2).next_power_of_two().max(16);
        let mut map = ColumnMap { slots: vec![None; size], mask: size - 1 };
        let mut start = 0;
        while start < order.len() {
            let c = cells[order[start] as usize];
            let mut end = start + 1;
            while end < order.len() && cells[order[end] as usize][..2] == c[..2] {
                end += 1;
            }
            // Columns are distinct, so each takes the first free slot of its probe sequence.
            let mut i = map.slot([c[0], c[1]]);
            while map.slots[i].is_some() {
                i = (i + 1) & map.mask;
            }
            map.slots[i] = Some(([c[0], c[1]], start..end));
            start = end;
        }
        map
    }

    #[inline]
    fn slot(&self, c: [u64; 2]) -> usize {
        let h = c[0].wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ c[1].wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        (h >> 32) as usize & self.mask
    }

    #[inline]
    fn get(&self, c: [u64; 2]) -> Option<std::ops::Range<usize>> {
        let mut i = self.slot(c);
        while let Some((k, r)) = &self.slots[i] {
            if *k == c {
                return Some(r.clone());
            }
            i = (i + 1) & self.mask;
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_parses_and_is_symmetric_in_x_and_y() {
        let f = Filter::get(FILTER_LINEAR_1).expect("the shipped table parses");
        assert!(Filter::get(0).is_none() && Filter::get(2).is_none());
        // Fitted with every mirroring and swap of x and y: mirroring x negates wx, keeps wy, wz.
        for dz in -R..=R {
            for dy in -R..=R {
                for dx in -R..=R {
                    let w = f.weights[row([dx, dy, dz])];
                    let m = f.weights[row([-dx, dy, dz])];
                    assert_eq!([w[0], w[1], w[2]], [-m[0], m[1], m[2]], "d = {:?}", [dx, dy, dz]);
                    let s = f.weights[row([dy, dx, dz])];
                    assert_eq!([w[0], w[2]], [s[1], s[2]], "swap at d = {:?}", [dx, dy, dz]);
                }
            }
        }
        assert!(Filter::parse("0 0 0 1 2 3").is_none(), "too few rows");
        assert!(Filter::parse(&TABLE_1.replace("-2 -2 -2", "-2 -2 -3")).is_none());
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
        let f = Filter::get(FILTER_LINEAR_1).unwrap();
        let o = f.offsets(&cells);
        let at = |c: [u64; 3]| o[cells.iter().position(|&x| x == c).unwrap()];
        assert!(at([5, 5, 11])[2] < 0, "{:?}", at([5, 5, 11]));
        assert!(at([5, 5, 10])[2] > 0, "{:?}", at([5, 5, 10]));
        assert!(o.iter().all(|v| v.iter().all(|&c| (c as i64).abs() <= OFFSET_MAX)));
        // The upper layer ends at x = 9: its last cells lean back towards it.
        assert!(at([9, 5, 11])[0] < 0, "{:?}", at([9, 5, 11]));
        assert_eq!(coordinate(1.5, 7, 0, 0.25), 1.5 + 7.0 * 0.25);
        assert_eq!(coordinate(0.0, 4, -(OFFSET_ONE as i32) / 2, 1.0), 3.5);
    }

    #[test]
    fn cells_at_the_grid_edge_have_no_outside_neighbours() {
        let cells = [[0, 0, 0], [1 << 41, 1 << 41, 1 << 41], [1, 0, 0]];
        let f = Filter::get(FILTER_LINEAR_1).unwrap();
        let o = f.offsets(&cells);
        assert_eq!(o.len(), 3);
        assert!(o[1][0] == o[1][1], "a lone cell only gets the constant term: {:?}", o[1]);
    }
}
