//! The kNN graph of one voxel, shared by inference and by training (`pct-learned` builds its
//! batches with this same function, so both see identical neighbour lists).
//!
//! Each point's row lists its `k_max` nearest other points, nearest first, ties broken by the
//! lower index. A point has `min(k_max, n - 1)` real neighbours (the same for every point of a
//! voxel); the remaining slots hold the point's own index and are never read by the model.
//! The K = k graph of the paper is the first k slots of the row (kNN sets are nested).

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use std::num::NonZeroUsize;

/// Up to this many points the graph is built by brute force: for the decoder sizes used here
/// (voxels are split to at most M = 128 points before coding) that is faster than building a
/// k-d tree, and its (distance, index) order is canonical even when points coincide.
const BRUTE_FORCE_MAX: usize = 192;

/// Neighbour lists of one voxel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Graph {
    /// Points in the voxel.
    pub n: usize,
    /// Slots per row.
    pub k_max: usize,
    /// Real neighbours per row: `min(k_max, n - 1)`.
    pub valid: usize,
    /// `n * k_max` indices, row major.
    pub idx: Vec<u32>,
}

/// Builds the kNN graph of `points` (any frame: distances are invariant to translation and rotation).
pub fn knn(points: &[[f32; 3]], k_max: usize) -> Graph {
    let n = points.len();
    let valid = k_max.min(n.saturating_sub(1));
    let mut idx = vec![0u32; n * k_max];
    for (i, row) in idx.chunks_exact_mut(k_max.max(1)).enumerate() {
        row.fill(i as u32);
    }
    if valid == 0 {
        return Graph { n, k_max, valid, idx };
    }
    let d2 = |a: &[f32; 3], b: &[f32; 3]| {
        let (x, y, z) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
        x * x + y * y + z * z
    };
    if n <= BRUTE_FORCE_MAX {
        let mut cand: Vec<(f32, u32)> = Vec::with_capacity(n);
        for i in 0..n {
            cand.clear();
            cand.extend((0..n).filter(|&j| j != i).map(|j| (d2(&points[i], &points[j]), j as u32)));
            let key = |a: &(f32, u32), b: &(f32, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
            if valid < cand.len() {
                cand.select_nth_unstable_by(valid - 1, key);
                cand.truncate(valid);
            }
            cand.sort_unstable_by(key);
            for (s, &(_, j)) in cand.iter().enumerate() {
                idx[i * k_max + s] = j;
            }
        }
        return Graph { n, k_max, valid, idx };
    }
    // Large voxels: kiddo. Query valid + 1 and drop the point itself; with coincident points the
    // point may not come first, so drop it wherever it is (or the farthest result if absent).
    let Ok(tree) = ImmutableKdTree::<f32, 3>::new_from_slice(points) else {
        return Graph { n, k_max, valid: 0, idx };
    };
    let want = NonZeroUsize::new(valid + 1).unwrap_or(NonZeroUsize::MIN);
    for (i, p) in points.iter().enumerate() {
        let mut found: Vec<(f32, u32)> = tree
            .query(p)
            .nearest_n::<SquaredEuclidean<f32>>(want)
            .execute()
            .into_iter()
            .map(|r| (r.distance, r.item))
            .collect();
        found.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        match found.iter().position(|r| r.1 as usize == i) {
            Some(s) => {
                found.remove(s);
            }
            None => {
                found.pop();
            }
        }
        for (s, &(_, j)) in found.iter().take(valid).enumerate() {
            idx[i * k_max + s] = j;
        }
    }
    Graph { n, k_max, valid, idx }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(n: usize) -> Vec<[f32; 3]> {
        (0..n).map(|i| [i as f32 * 0.1, 0.0, 0.0]).collect()
    }

    #[test]
    fn nearest_first_self_excluded() {
        let g = knn(&line(5), 4);
        assert_eq!(g.valid, 4);
        assert_eq!(&g.idx[0..4], &[1, 2, 3, 4]);
        // Point 2: neighbours 1 and 3 tie, lower index first.
        assert_eq!(&g.idx[8..12], &[1, 3, 0, 4]);
    }

    #[test]
    fn small_voxels_pad_with_self() {
        let g = knn(&line(3), 16);
        assert_eq!(g.valid, 2);
        assert_eq!(&g.idx[16..20], &[0, 2, 1, 1]);
        let single = knn(&line(1), 16);
        assert_eq!(single.valid, 0);
        assert!(single.idx.iter().all(|&j| j == 0));
    }

    #[test]
    fn kd_tree_path_matches_brute_force() {
        // A jittered grid without exact ties, larger than the brute-force limit.
        let pts: Vec<[f32; 3]> = (0..300)
            .map(|i| {
                let f = i as f32;
                [(f * 0.37).sin() * 2.0, (f * 0.11).cos() * 1.5, f * 0.013]
            })
            .collect();
        let fast = knn(&pts, 16);
        // Brute-force reference.
        for i in [0usize, 17, 150, 299] {
            let mut d: Vec<(f32, u32)> = (0..pts.len())
                .filter(|&j| j != i)
                .map(|j| {
                    let (a, b) = (pts[i], pts[j]);
                    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2), j as u32)
                })
                .collect();
            d.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let want: Vec<u32> = d.iter().take(16).map(|x| x.1).collect();
            assert_eq!(&fast.idx[i * 16..i * 16 + 16], &want[..], "point {i}");
        }
    }
}
