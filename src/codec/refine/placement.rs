//! Where a chunk's direct points go (spec §10.1, §10.3): each cell's refined offset and plane,
//! the points a density table adds; and the encoder's measurement of what refining gains.

use super::super::grid::Geometry;
use crate::codec::refine;

/// The squared distance of the points in `cells` (their grid cells) and `inputs` (their indices
/// into `positions`) to their cells' centres and to their refined positions (spec §10.1): with
/// duplicates spread, each point's distance to the nearest of its cell's first 32 decoded points
/// (D1 pairs points by distance, not by order).
pub(in crate::codec) fn refine_sse(
    filter: &refine::Filter,
    cells: &[[u64; 3]],
    inputs: &[u32],
    positions: &[[f64; 3]],
    g: &Geometry,
    threads: usize,
) -> RefineSse {
    let decoded = refined_positions(filter, cells, g.origin, g.step, threads);
    let d2 = |x: &[f64; 3], y: &[f64; 3]| (0..3).map(|a| (x[a] - y[a]).powi(2)).sum::<f64>();
    let mut sse = RefineSse::default();
    let mut start = 0;
    while start < cells.len() {
        let cell = cells[start];
        let end = start + cells[start..].iter().take_while(|&&c| c == cell).count();
        let centre: [f64; 3] = std::array::from_fn(|a| refine::coordinate(g.origin[a], cell[a], 0, g.step));
        let near = &decoded[start..end.min(start + 32)];
        for &i in &inputs[start..end] {
            let x = &positions[i as usize];
            sse.centres += d2(x, &centre);
            sse.refined += near.iter().map(|r| d2(x, r)).fold(f64::INFINITY, f64::min);
        }
        start = end;
    }
    sse
}

/// Summed squared distances of input points to their cells' centres and to their refined
/// positions: what refining gains (spec §10.1).
#[derive(Debug, Clone, Copy, Default)]
pub(in crate::codec) struct RefineSse {
    pub(in crate::codec) centres: f64,
    pub(in crate::codec) refined: f64,
}

impl RefineSse {
    pub(in crate::codec) fn plus(self, o: RefineSse) -> RefineSse {
        RefineSse { centres: self.centres + o.centres, refined: self.refined + o.refined }
    }
}

/// Spec §10.1 and §10.3 for a chunk's direct points, given their grid cells in decoding order
/// (the points of a cell adjacent): each cell's refined offset and plane, its coded point count
/// and the count it decodes to (raised by a density table).
pub(in crate::codec) struct Placement {
    pub(in crate::codec) distinct: Vec<[u64; 3]>,
    pub(in crate::codec) of_point: Vec<usize>,
    pub(in crate::codec) refined: Vec<refine::Refined>,
    pub(in crate::codec) count: Vec<u64>,
    pub(in crate::codec) target: Vec<u64>,
    /// Points the density table adds to the coded ones.
    pub(in crate::codec) extra: u64,
    /// Filter 3's half side, in cells.
    pub(in crate::codec) half_side: f64,
}

impl Placement {
    /// `threads` may compute the offsets (the result is the same).
    pub(in crate::codec) fn new(
        filter: &refine::Filter,
        cells: &[[u64; 3]],
        threads: usize,
        expansion: Option<&refine::Expansion>,
    ) -> Self {
        let (distinct, of_point) = distinct_cells(cells.iter().copied());
        let refined = filter.offsets_on(&distinct, threads);
        let mut count = vec![0u64; distinct.len()];
        of_point.iter().for_each(|&k| count[k] += 1);
        let target = match expansion {
            Some(x) => distinct.iter().zip(&count).map(|(&q, &c)| x.target(q, c)).collect(),
            None => count.clone(),
        };
        let extra = target.iter().zip(&count).map(|(t, c)| t - c).sum();
        let half_side = expansion.map_or(refine::SPREAD_HALF_SIDE, |x| x.half_side);
        Placement { distinct, of_point, refined, count, target, extra, half_side }
    }

    /// Where the points go: each coded point at its cell's refined position, or spread over a
    /// square in the cell's plane with filter 3, and after a cell's last coded point the points
    /// the density table adds to it. Also, for each coded point followed by added ones, its
    /// index and how many follow.
    pub(in crate::codec) fn positions(&self, origin: [f64; 3], step: f64) -> (Vec<[f64; 3]>, Vec<(usize, u32)>) {
        let place = |k: usize, j: u64| -> [f64; 3] {
            let (q, r) = (self.distinct[k], self.refined[k]);
            match r.plane {
                Some(plane) if self.target[k] >= 2 => {
                    let (u, v) = refine::plane_basis(plane);
                    let xy = refine::lattice(j, self.target[k], self.half_side);
                    std::array::from_fn(|a| {
                        refine::spread_coordinate(origin[a], q[a], r.offset[a], step, xy, [u[a], v[a]])
                    })
                }
                _ => std::array::from_fn(|a| refine::coordinate(origin[a], q[a], r.offset[a], step)),
            }
        };
        let mut out = Vec::with_capacity(self.of_point.len() + self.extra as usize);
        let mut added = Vec::new();
        let mut seen = vec![0u64; self.distinct.len()];
        for (i, &k) in self.of_point.iter().enumerate() {
            out.push(place(k, seen[k]));
            seen[k] += 1;
            if seen[k] == self.count[k] && self.target[k] > self.count[k] {
                out.extend((self.count[k]..self.target[k]).map(|j| place(k, j)));
                added.push((i, (self.target[k] - self.count[k]) as u32));
            }
        }
        (out, added)
    }
}

/// Spec §10.1: where a chunk's direct points go, given their grid cells in decoding order: each
/// at its cell's refined position, or with filter 3 a cell's points spread over a square in its
/// plane. `threads` may compute the offsets (the result is the same).
pub(in crate::codec) fn refined_positions(
    filter: &refine::Filter,
    cells: &[[u64; 3]],
    origin: [f64; 3],
    step: f64,
    threads: usize,
) -> Vec<[f64; 3]> {
    Placement::new(filter, cells, threads, None).positions(origin, step).0
}

/// The distinct cells of a sequence in which equal cells are adjacent (a chunk's direct points in
/// decoding order), and the index of each point's cell among them.
pub(in crate::codec) fn distinct_cells(cells: impl Iterator<Item = [u64; 3]>) -> (Vec<[u64; 3]>, Vec<usize>) {
    let mut distinct: Vec<[u64; 3]> = Vec::new();
    let of_point = cells
        .map(|c| {
            if distinct.last() != Some(&c) {
                distinct.push(c);
            }
            distinct.len() - 1
        })
        .collect();
    (distinct, of_point)
}
