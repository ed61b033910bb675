//! The refinement filters of spec §10.1: where inside its cell a direct-mode point is put back.
//!
//! A cell's input points rarely sit at its centre: LiDAR points lie on surfaces, and which of a
//! cell's neighbours are occupied says on which side of the cell the surface passes. A filter
//! predicts that in-cell offset from the occupancy of the 124 cells around it (5 × 5 × 5), with
//! weights fixed by a table of the spec (`spec/tables/`), fitted once on KITTI `train`:
//! - filter 1, linear, integer weights (`examples/fit_refine.rs`);
//! - filter 2, a small multilayer perceptron in f32 with a fixed order of operations
//!   (`examples/train_refine.rs`), which gains about twice as much;
//! - filter 3 (the encoder's default), filter 2's offsets plus a fixed rule for duplicates: a
//!   cell's k points are spread over a small square in the plane of its neighbourhood instead of
//!   stacked, since D1 pairs each input point with its nearest decoded one.
//!
//! It costs no bits: the file only names the filter (an ancillary `rfin` section), and a reader that
//! ignores the section still gets every point within step / 2 of its cell's centre.

use std::sync::OnceLock;

pub(super) mod density;
pub(super) mod placement;

pub use density::{
    centre_cell, choose_density, fit_density, range_bin, scan_copies, scan_density, Expansion, DENSITY_HALF_SIDE,
};

/// The filters an `rfin` payload names (spec §10.1).
pub const FILTER_LINEAR_1: u8 = 1;
pub const FILTER_MLP_2: u8 = 2;
pub const FILTER_SPREAD_3: u8 = 3;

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

const TABLE_1: &str = include_str!("../../../spec/tables/rfin-1.txt");
const TABLE_2: &str = include_str!("../../../spec/tables/rfin-2.txt");

/// A refinement filter (spec §10.1).
#[derive(Debug, Clone)]
pub enum Filter {
    /// Filter 1: for each neighbour offset d (row from [`row`]), the integer weights it adds to the
    /// x, y and z offset of a cell when the cell at d is occupied.
    Linear(Vec<[i32; 3]>),
    /// Filter 2: a perceptron over the occupied neighbours.
    Mlp(Mlp),
    /// Filter 3: filter 2's offsets, and a cell's duplicate points spread over a small square in
    /// the plane its neighbourhood lies in.
    Spread(Mlp),
}

/// What a filter does to one cell: its offset (2^-16 cell units) and, for filter 3, the plane
/// (index into [`NORMALS`]) its duplicate points are spread in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Refined {
    pub offset: [i32; 3],
    pub plane: Option<u8>,
}

/// Filter 3's candidate plane normals (spec §10.1), in this order: the axes, the face diagonals,
/// the body diagonals.
pub const NORMALS: [[i64; 3]; 13] = [
    [1, 0, 0],
    [0, 1, 0],
    [0, 0, 1],
    [1, 1, 0],
    [1, -1, 0],
    [1, 0, 1],
    [1, 0, -1],
    [0, 1, 1],
    [0, 1, -1],
    [1, 1, 1],
    [1, 1, -1],
    [1, -1, 1],
    [-1, 1, 1],
];

/// Half the side of filter 3's square, in cells.
pub const SPREAD_HALF_SIDE: f64 = 0.3;

/// The golden ratio's fractional part, filter 3's second lattice coordinate step.
const GOLDEN_FRACTION: f64 = 0.6180339887498949;

/// The orthonormal basis (u, v) of the plane of normal `NORMALS[i]` (spec §10.1): n the unit
/// normal, e the x axis if |n_x| < 0.5 else the y axis, u = (n × e) / |n × e|, v = n × u.
pub fn plane_basis(i: u8) -> ([f64; 3], [f64; 3]) {
    static BASES: OnceLock<Vec<([f64; 3], [f64; 3])>> = OnceLock::new();
    BASES.get_or_init(|| (0..NORMALS.len() as u8).map(compute_basis).collect())[i as usize % NORMALS.len()]
}

fn compute_basis(i: u8) -> ([f64; 3], [f64; 3]) {
    let cross =
        |a: [f64; 3], b: [f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let unit = |a: [f64; 3]| {
        let l = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
        [a[0] / l, a[1] / l, a[2] / l]
    };
    let n = unit(NORMALS[i as usize % NORMALS.len()].map(|c| c as f64));
    let e = if n[0].abs() < 0.5 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
    let u = unit(cross(n, e));
    (u, cross(n, u))
}

/// Where the j-th of a cell's k points (k ≥ 2) goes in its plane, in cells along (u, v): a
/// lattice over the square of half side `half` ([`SPREAD_HALF_SIDE`], or a density table's,
/// spec §10.1 and §10.3).
pub fn lattice(j: u64, k: u64, half: f64) -> [f64; 2] {
    let x = half * (2.0 * (j as f64 + 0.5) / k as f64 - 1.0);
    let t = j as f64 * GOLDEN_FRACTION;
    let y = half * (2.0 * (t - t.floor()) - 1.0);
    [x, y]
}

/// A spread point's coordinate on one axis (spec §10.1), `uv` being (u_a, v_a).
#[inline]
pub fn spread_coordinate(origin: f64, q: u64, offset: i32, step: f64, xy: [f64; 2], uv: [f64; 2]) -> f64 {
    let mut c = q as f64 + offset as f64 / OFFSET_ONE as f64;
    c += xy[0] * uv[0];
    c += xy[1] * uv[1];
    origin + c * step
}

/// Filter 3's plane for a neighbourhood: the candidate normal along which the offsets of the
/// occupied neighbours and of the cell itself vary least; none with fewer than 3 such cells.
fn spread_plane(mask: u128) -> Option<u8> {
    // First and second moments of the offsets (the cell's own, 0, adds nothing but its count):
    // sum of c·d is c·S and sum of (c·d)² is c^T M c, so each candidate costs a few products.
    let n = 1 + mask.count_ones() as i64;
    let mut sums = [0i32; 9];
    for r in SetBits(mask) {
        for (sum, v) in sums.iter_mut().zip(&MOMENTS[r]) {
            *sum += *v;
        }
    }
    let [s0, s1, s2, m00, m01, m02, m11, m12, m22] = sums.map(i64::from);
    let s = [s0, s1, s2];
    let m = [[m00, m01, m02], [m01, m11, m12], [m02, m12, m22]];
    if n < 3 {
        return None;
    }
    // n × the variance along c, times |c|²: exact in i64, compared by cross-multiplication.
    let score = |c: &[i64; 3]| -> (i64, i64) {
        let cs = c[0] * s[0] + c[1] * s[1] + c[2] * s[2];
        let cmc: i64 = (0..3).map(|i| (0..3).map(|j| c[i] * m[i][j] * c[j]).sum::<i64>()).sum();
        (n * cmc - cs * cs, c.iter().map(|x| x * x).sum())
    };
    let mut best = 0usize;
    let mut best_score = score(&NORMALS[0]);
    for (i, c) in NORMALS.iter().enumerate().skip(1) {
        let sc = score(c);
        if sc.0 * best_score.1 < best_score.0 * sc.1 {
            best = i;
            best_score = sc;
        }
    }
    Some(best as u8)
}

/// Each table row's offset d and its products d0 d0, d0 d1, d0 d2, d1 d1, d1 d2, d2 d2: what
/// [`spread_plane`] sums over the occupied neighbours, an add an entry.
const MOMENTS: [[i32; 9]; ROWS] = {
    let mut t = [[0; 9]; ROWS];
    let mut r = 0;
    while r < ROWS {
        let d = offset_of_row(r);
        let (x, y, z) = (d[0] as i32, d[1] as i32, d[2] as i32);
        t[r] = [x, y, z, x * x, x * y, x * z, y * y, y * z, z * z];
        r += 1;
    }
    t
};

/// The offset d of a table row (inverse of [`row`]).
const fn offset_of_row(r: usize) -> [i64; 3] {
    let s = SIDE as i64;
    let r = r as i64;
    [r % s - R as i64, (r / s) % s - R as i64, r / (s * s) - R as i64]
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

impl Mlp {
    /// h1 before its ReLU: the centre row plus the rows of `occupied`, in its order. A function of
    /// its own: there the compiler adds the rows with vector adds (each lane the same f32 addition
    /// as a scalar one), where inlined into the filter's walk it added 48 scalars a row.
    #[inline(never)]
    fn first_layer(&self, occupied: SetBits) -> [f32; H1] {
        let mut h1 = self.w1[CENTRE];
        for r in occupied {
            for (acc, w) in h1.iter_mut().zip(&self.w1[r]) {
                *acc += *w;
            }
        }
        h1
    }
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

    /// Whether the filter spreads a cell's duplicate points (filter 3).
    pub fn spreads(&self) -> bool {
        matches!(self, Filter::Spread(_))
    }

    /// The filter an `rfin` section names; `None` for a filter this build does not know, which a
    /// decoder then ignores (spec §10.1).
    pub fn get(id: u8) -> Option<&'static Filter> {
        static LINEAR_1: OnceLock<Option<Filter>> = OnceLock::new();
        static MLP_2: OnceLock<Option<Filter>> = OnceLock::new();
        static SPREAD_3: OnceLock<Option<Filter>> = OnceLock::new();
        match id {
            FILTER_LINEAR_1 => LINEAR_1.get_or_init(|| Filter::parse_linear(TABLE_1)).as_ref(),
            FILTER_MLP_2 => MLP_2.get_or_init(|| Filter::parse_mlp(TABLE_2)).as_ref(),
            FILTER_SPREAD_3 => SPREAD_3
                .get_or_init(|| match Filter::parse_mlp(TABLE_2) {
                    Some(Filter::Mlp(m)) => Some(Filter::Spread(m)),
                    _ => None,
                })
                .as_ref(),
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
            Filter::Mlp(m) | Filter::Spread(m) => {
                let h1 = m.first_layer(occupied);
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
    /// units of 2^-16 cell, each component within ±1/2 cell, and its plane for filter 3 (spec
    /// §10.1).
    pub fn offsets(&self, cells: &[[u64; 3]]) -> Vec<Refined> {
        self.offsets_on(cells, 1)
    }

    /// [`Filter::offsets`] on up to `threads` threads; the result is the same.
    pub fn offsets_on(&self, cells: &[[u64; 3]], threads: usize) -> Vec<Refined> {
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
        // Slabs in groups of about equal cell counts, one group a thread; each group's cells are a
        // contiguous run of `order`, and every cell's result depends only on its neighbourhood,
        // so the output does not depend on the thread count.
        let threads = threads.clamp(1, slabs.len().max(1));
        let per = cells.len().div_ceil(threads).max(1);
        let mut groups: Vec<std::ops::Range<usize>> = Vec::new();
        let mut first = 0;
        for (s, slab) in slabs.iter().enumerate() {
            let last_k = columns[slab.1.end - 1].2.end;
            let first_k = columns[slabs[first].1.start].2.start;
            if last_k - first_k >= per || s + 1 == slabs.len() {
                groups.push(first..s + 1);
                first = s + 1;
            }
        }
        let parts: Vec<Vec<Refined>> = if groups.len() <= 1 {
            groups.iter().map(|g| self.refine_slabs(&slabs, &columns, &z, g.clone())).collect()
        } else {
            std::thread::scope(|scope| {
                let handles: Vec<_> = groups
                    .iter()
                    .map(|g| {
                        let (slabs, columns, z) = (&slabs, &columns, &z);
                        scope.spawn(move || self.refine_slabs(slabs, columns, z, g.clone()))
                    })
                    .collect();
                // A worker only panics on a bug; then so does the caller, as with one thread.
                handles.into_iter().map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e))).collect()
            })
        };
        let mut out = vec![Refined { offset: [0; 3], plane: None }; cells.len()];
        for (k, r) in parts.into_iter().flatten().enumerate() {
            out[order[k] as usize] = r;
        }
        out
    }

    /// The results of the cells of `slabs[range]`, in their order in the sorted cells.
    fn refine_slabs(
        &self,
        slabs: &[(u64, std::ops::Range<usize>)],
        columns: &[(u64, u64, std::ops::Range<usize>)],
        z: &[u64],
        range: std::ops::Range<usize>,
    ) -> Vec<Refined> {
        let spreads = matches!(self, Filter::Spread(_));
        let mut out = Vec::new();
        // The neighbouring columns (dx, dy, their z, a cursor into them): a column's cells come in
        // increasing z, so each cursor only moves forward.
        let mut near: Vec<(i32, i32, &[u64], usize)> = Vec::with_capacity(SIDE * SIDE);
        // Neighbourhoods repeat (flat ground, walls, empty space): each is evaluated once per call.
        let mut known: std::collections::HashMap<u128, Refined, crate::codec::fold_hash::FoldHash> = Default::default();
        for s in range {
            let slab = &slabs[s];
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
                        near.push((*dx, (n.1 as i64 - col.1 as i64) as i32, &z[n.2.clone()], 0));
                    }
                }
                for &cz in &z[col.2.clone()] {
                    let mut mask = 0u128;
                    for (dx, dy, col, from) in near.iter_mut() {
                        let (dx, dy, col) = (*dx, *dy, *col);
                        while *from < col.len() && col[*from] + (R as u64) < cz {
                            *from += 1;
                        }
                        for &nz in col[*from..].iter().take_while(|&&v| v <= cz + R as u64) {
                            let dz = (nz as i64 - cz as i64) as i32;
                            if (dx, dy, dz) != (0, 0, 0) {
                                mask |= 1 << row([dx, dy, dz]);
                            }
                        }
                    }
                    out.push(*known.entry(mask).or_insert_with(|| Refined {
                        offset: self.offset(mask),
                        plane: if spreads { spread_plane(mask) } else { None },
                    }));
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

/// A point's coordinate from its grid cell and refinement offset (spec §10.1): exact in f64 up
/// to the final multiply and add, and equal to the unrefined §10 coordinate for a zero offset.
#[inline]
pub fn coordinate(origin: f64, q: u64, offset: i32, step: f64) -> f64 {
    origin + (q as f64 + offset as f64 / OFFSET_ONE as f64) * step
}

/// Bytes per cell [`Filter::offsets`] holds while it runs, for the allocation budget: the sorted
/// order (4) and z values (8), the columns and slabs (at most one of each a cell, 40 + 24 bytes),
/// the memo of neighbourhoods (at most one a cell, 32 bytes and a control byte, at most twice
/// over) and the results (16).
pub const SCRATCH_BYTES_PER_CELL: u64 = 4 + 8 + 40 + 24 + 2 * 33 + 16;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_parses_and_is_symmetric_in_x_and_y() {
        let Some(Filter::Linear(w)) = Filter::get(FILTER_LINEAR_1) else { panic!("the shipped table parses") };
        assert!(matches!(Filter::get(FILTER_MLP_2), Some(Filter::Mlp(_))), "so does filter 2's");
        assert!(Filter::get(0).is_none() && Filter::get(4).is_none());
        assert!(matches!(Filter::get(FILTER_SPREAD_3), Some(Filter::Spread(_))));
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
            let o: Vec<[i32; 3]> = Filter::get(id).unwrap().offsets(&cells).iter().map(|r| r.offset).collect();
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
    fn filter_3_spreads_in_the_plane_of_the_neighbourhood() {
        // Neighbours in the z = 0 layer only: the plane is horizontal (normal z, index 2).
        let flat: u128 = [[-1, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]].iter().fold(0, |m, d| m | 1 << row(*d));
        assert_eq!(spread_plane(flat), Some(2));
        // A wall x = 0: normal x.
        let wall: u128 = [[0, 1, 0], [0, -1, 1], [0, 2, -1], [0, 0, 1]].iter().fold(0, |m, d| m | 1 << row(*d));
        assert_eq!(spread_plane(wall), Some(0));
        assert_eq!(spread_plane(1 << row([1, 0, 0])), None, "two cells make no plane");
        for i in 0..NORMALS.len() as u8 {
            let (u, v) = plane_basis(i);
            let n = NORMALS[i as usize].map(|c| c as f64);
            let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
            assert!((dot(u, u) - 1.0).abs() < 1e-12 && (dot(v, v) - 1.0).abs() < 1e-12);
            assert!(dot(u, v).abs() < 1e-12 && dot(u, n).abs() < 1e-12 && dot(v, n).abs() < 1e-12);
        }
        for k in 2..40 {
            let pts: Vec<[f64; 2]> = (0..k).map(|j| lattice(j, k, SPREAD_HALF_SIDE)).collect();
            assert!(pts.iter().all(|p| p.iter().all(|c| c.abs() <= SPREAD_HALF_SIDE)));
            let mut xs: Vec<u64> = pts.iter().map(|p| p[0].to_bits()).collect();
            xs.dedup();
            assert_eq!(xs.len(), k as usize, "k = {k}: distinct positions");
        }
        assert_eq!(offset_of_row(row([-2, 1, 2])), [-2, 1, 2]);
    }

    #[test]
    fn the_thread_count_changes_nothing() {
        // A wavy surface of cells with gaps, over many slabs.
        let mut cells: Vec<[u64; 3]> = Vec::new();
        for x in 0..60u64 {
            for y in 0..40u64 {
                if (x * 7 + y * 3) % 11 != 0 {
                    cells.push([x, y, 20 + (x / 7 + y / 5) % 3]);
                }
            }
        }
        for id in [FILTER_LINEAR_1, FILTER_MLP_2, FILTER_SPREAD_3] {
            let f = Filter::get(id).unwrap();
            let one = f.offsets(&cells);
            for threads in [2, 3, 7, 1000] {
                assert_eq!(f.offsets_on(&cells, threads), one, "filter {id}, {threads} threads");
            }
        }
        assert!(Filter::get(FILTER_MLP_2).unwrap().offsets_on(&[], 4).is_empty());
    }

    #[test]
    fn cells_at_the_grid_edge_have_no_outside_neighbours() {
        // Two lone cells, one at the far corner of the grid, and a pair at the origin whose
        // neighbourhoods reach below 0.
        let cells = [[0, 0, 0], [1 << 41, 1 << 41, 1 << 41], [1, 0, 0], [50, 50, 50]];
        for id in [FILTER_LINEAR_1, FILTER_MLP_2, FILTER_SPREAD_3] {
            let o: Vec<[i32; 3]> = Filter::get(id).unwrap().offsets(&cells).iter().map(|r| r.offset).collect();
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
