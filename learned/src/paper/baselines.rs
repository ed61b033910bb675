//! The non-learned competitors of the paper's Fig. 4, each keeping points (3 numbers each):
//!
//! - G-Random: `k` points drawn uniformly without replacement from the whole sweep.
//! - V-Random: `per_voxel` points drawn uniformly in each voxel (all of a voxel with fewer).
//! - V-Kmeans: `per_voxel` k-means centres in each voxel (k-means++ seeding, Lloyd iterations
//!   until no assignment changes or [`KMEANS_MAX_ITERS`]; all points of a voxel with fewer).
//!
//! The reconstruction is the kept points; the whole-sweep MSE is original -> kept points.

use super::protocol::{subsample, PaperSweep};
use pct::learned::SplitMix64;

/// Lloyd iterations at most (they usually stop earlier: no assignment changes).
pub const KMEANS_MAX_ITERS: usize = 30;

/// The points kept by a competitor, in sweep coordinates.
pub type Kept = Vec<[f64; 3]>;

pub fn g_random(sweep: &PaperSweep, k: usize, seed: u64) -> Kept {
    subsample(&sweep.positions, k, seed)
}

fn absolute(min: [f64; 3], p: &[f32; 3]) -> [f64; 3] {
    std::array::from_fn(|k| min[k] + p[k] as f64)
}

pub fn v_random(sweep: &PaperSweep, per_voxel: usize, seed: u64) -> Kept {
    let mut out = Vec::new();
    for (i, v) in sweep.voxels.iter().enumerate() {
        let s = seed ^ (i as u64).wrapping_mul(0xD1B5_4A32_D192_ED03);
        out.extend(subsample(&v.points, per_voxel, s).iter().map(|p| absolute(v.min, p)));
    }
    out
}

fn d2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum()
}

/// k-means of `points` with `k` centres (deterministic in `seed`); all points when there are
/// at most `k`.
pub fn kmeans(points: &[[f64; 3]], k: usize, seed: u64) -> Vec<[f64; 3]> {
    if points.len() <= k {
        return points.to_vec();
    }
    let mut rng = SplitMix64(seed);
    // k-means++: each next centre drawn with probability proportional to the squared distance.
    let mut centres = vec![points[rng.below(points.len())]];
    let mut near: Vec<f64> = points.iter().map(|p| d2(p, &centres[0])).collect();
    while centres.len() < k {
        let total: f64 = near.iter().sum();
        let pick = if total > 0.0 {
            let mut r = rng.next_f32() as f64 * total;
            near.iter()
                .position(|&w| {
                    r -= w;
                    r < 0.0
                })
                .unwrap_or(points.len() - 1)
        } else {
            rng.below(points.len())
        };
        centres.push(points[pick]);
        for (n, p) in near.iter_mut().zip(points) {
            *n = n.min(d2(p, &points[pick]));
        }
    }
    let mut assign = vec![usize::MAX; points.len()];
    for _ in 0..KMEANS_MAX_ITERS {
        let mut changed = false;
        for (a, p) in assign.iter_mut().zip(points) {
            let best = (0..k).min_by(|&i, &j| d2(p, &centres[i]).total_cmp(&d2(p, &centres[j]))).unwrap_or(0);
            changed |= *a != best;
            *a = best;
        }
        if !changed {
            break;
        }
        let mut sums = vec![[0f64; 4]; k];
        for (&a, p) in assign.iter().zip(points) {
            for d in 0..3 {
                sums[a][d] += p[d];
            }
            sums[a][3] += 1.0;
        }
        for (c, s) in centres.iter_mut().zip(&sums) {
            if s[3] > 0.0 {
                *c = [s[0] / s[3], s[1] / s[3], s[2] / s[3]];
            }
        }
    }
    centres
}

pub fn v_kmeans(sweep: &PaperSweep, per_voxel: usize, seed: u64) -> Kept {
    let mut out = Vec::new();
    for (i, v) in sweep.voxels.iter().enumerate() {
        let pts: Vec<[f64; 3]> = v.points.iter().map(|p| absolute(v.min, p)).collect();
        out.extend(kmeans(&pts, per_voxel, seed ^ (i as u64).wrapping_mul(0xD1B5_4A32_D192_ED03)));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::paper::protocol::{cut_sweep, PAPER_VOXEL};

    fn sweep() -> PaperSweep {
        let mut rng = SplitMix64(4);
        let pos = (0..2000).map(|_| [6.0 * rng.next_f32() as f64, 2.0 * rng.next_f32() as f64, rng.next_f32() as f64]);
        cut_sweep(pos.collect(), PAPER_VOXEL, 128)
    }

    #[test]
    fn random_competitors_keep_the_promised_points_of_the_sweep() {
        let s = sweep();
        let g = g_random(&s, 50, 1);
        assert_eq!(g.len(), 50);
        assert!(g.iter().all(|p| s.positions.contains(p)));
        let mut sorted = g.clone();
        sorted.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
        sorted.dedup();
        assert_eq!(sorted.len(), 50, "without replacement");
        let v = v_random(&s, 6, 1);
        assert_eq!(v.len(), 6 * s.voxels.len());
        // Each voxel's kept points lie in that voxel.
        for (i, vox) in s.voxels.iter().enumerate() {
            for p in &v[6 * i..6 * i + 6] {
                assert!((0..3).all(|k| p[k] >= vox.min[k] - 1e-6 && p[k] <= vox.min[k] + PAPER_VOXEL[k] + 1e-6));
            }
        }
        assert_eq!(v_random(&s, 6, 1), v);
        assert_ne!(v_random(&s, 6, 2), v);
    }

    #[test]
    fn kmeans_finds_separated_clusters_and_beats_random_points() {
        let mut rng = SplitMix64(8);
        let truth = [[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [0.0, 5.0, 1.0]];
        let mut pts = Vec::new();
        for c in truth {
            for _ in 0..40 {
                pts.push(std::array::from_fn(|k| c[k] + 0.1 * (rng.next_f32() as f64 - 0.5)));
            }
        }
        let centres = kmeans(&pts, 3, 1);
        assert_eq!(centres.len(), 3);
        // Every true cluster centre has a found centre within 0.1 m (so one each: they are 5 m apart).
        for t in truth {
            let near = centres.iter().map(|c| d2(c, &t)).fold(f64::INFINITY, f64::min);
            assert!(near < 0.01, "{t:?}: {centres:?}");
        }
        assert_eq!(kmeans(&pts[..2], 3, 1).len(), 2);
        // On the sweep, k-means centres are a better summary than random points.
        let s = sweep();
        let mse = |kept: &Kept| pct::metrics::distortion(&s.positions, kept).mse_orig_to_rec;
        assert!(mse(&v_kmeans(&s, 6, 1)) < mse(&v_random(&s, 6, 1)));
    }
}
