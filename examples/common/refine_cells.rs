#![allow(dead_code)] // each of the two examples uses part of it
//! What the refinement filters of spec §10.1 learn from, shared by `fit_refine` and `train_refine`:
//! the occupied cells of a sweep quantised as the encoder does, each with its occupied neighbours
//! and where its points lie in it.

use std::collections::HashMap;

/// Neighbourhood radius in cells (spec §10.1: offsets -2..=2).
pub const R: i32 = 2;

/// One occupied grid cell of a sweep at a step.
pub struct CellSample {
    /// The grid cell (the grid anchored at the sweep's bounding-box minimum, as the encoder's).
    pub cell: [i32; 3],
    /// The offsets d ≠ 0 of its occupied neighbours, z slowest and x fastest (spec §10.1's row
    /// order).
    pub neighbours: Vec<[i32; 3]>,
    /// The mean of its points minus its centre, in cells.
    pub target: [f64; 3],
}

/// The occupied cells of `pts` at `step`, in cell order (a HashMap's own order differs from run to
/// run), and the grid's origin.
pub fn cell_samples(pts: &[[f64; 3]], step: f64) -> ([f64; 3], Vec<CellSample>) {
    let lo = pts.iter().fold(pts[0], |l, p| std::array::from_fn(|a| l[a].min(p[a])));
    let mut cells: HashMap<[i32; 3], ([f64; 3], u32)> = HashMap::new();
    for p in pts {
        let c: [i32; 3] = std::array::from_fn(|a| ((p[a] - lo[a]) / step).round() as i32);
        let e = cells.entry(c).or_insert(([0.0; 3], 0));
        (0..3).for_each(|a| e.0[a] += p[a]);
        e.1 += 1;
    }
    let mut keys: Vec<[i32; 3]> = cells.keys().copied().collect();
    keys.sort_unstable();
    let samples = keys
        .iter()
        .map(|c| {
            let e = &cells[c];
            let mut neighbours = Vec::new();
            for dz in -R..=R {
                for dy in -R..=R {
                    for dx in -R..=R {
                        if (dx, dy, dz) != (0, 0, 0) && cells.contains_key(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                            neighbours.push([dx, dy, dz]);
                        }
                    }
                }
            }
            let target = std::array::from_fn(|a| (e.0[a] / e.1 as f64 - lo[a]) / step - c[a] as f64);
            CellSample { cell: *c, neighbours, target }
        })
        .collect();
    (lo, samples)
}
