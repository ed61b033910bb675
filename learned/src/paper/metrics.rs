//! The five metrics of the paper's Table 1, per voxel piece: EMD, CD, Mean, Variance, MSE.
//!
//! - EMD: the exact minimum-cost perfect matching between two sets of equal size (Hungarian
//!   algorithm with potentials, the shortest-augmenting-path form of Jonker and Volgenant,
//!   O(n^3), f64 costs), reported as the *sum* of the matched Euclidean distances, the
//!   convention of the paper's reference [Achlioptas et al. 2018], whose scale (tens) the paper's
//!   EMD column has.
//! - CD: the paper's formula, mean squared nearest-neighbour distance in both directions, summed.
//! - Mean, Variance, MSE: of the one-way nearest-neighbour distance original -> reconstruction
//!   (d_i = min_j |p_i - q_j|): mean of d_i, population variance of d_i, mean of d_i^2. So
//!   Mean^2 + Variance = MSE exactly for one piece; averaged over pieces, (mean Mean)^2 + mean
//!   Variance <= mean MSE, the 0.99 the paper's rows show.

/// The metrics of one piece (or their means over pieces).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PieceMetrics {
    pub emd: f64,
    pub cd: f64,
    pub mean: f64,
    pub variance: f64,
    pub mse: f64,
}

impl PieceMetrics {
    pub const NAMES: [&'static str; 5] = ["EMD", "CD", "Mean", "Variance", "MSE"];

    pub fn values(&self) -> [f64; 5] {
        [self.emd, self.cd, self.mean, self.variance, self.mse]
    }

    pub fn from_values(v: [f64; 5]) -> PieceMetrics {
        PieceMetrics { emd: v[0], cd: v[1], mean: v[2], variance: v[3], mse: v[4] }
    }
}

fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f64 {
    (0..3).map(|k| (a[k] as f64 - b[k] as f64).powi(2)).sum()
}

/// Squared distance from each point of `a` to its nearest point of `b` (brute force: pieces
/// hold at most a few thousand points). Empty `b`: infinite.
pub fn nn_dist2(a: &[[f32; 3]], b: &[[f32; 3]]) -> Vec<f64> {
    a.iter().map(|p| b.iter().map(|q| dist2(p, q)).fold(f64::INFINITY, f64::min)).collect()
}

/// The paper's Chamfer distance: mean of `nn_dist2(a, b)` plus mean of `nn_dist2(b, a)`.
pub fn chamfer(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    let mean = |v: Vec<f64>| v.iter().sum::<f64>() / v.len().max(1) as f64;
    mean(nn_dist2(a, b)) + mean(nn_dist2(b, a))
}

/// Mean, population variance and mean square of the one-way distances original -> reconstruction.
pub fn one_way_stats(original: &[[f32; 3]], recon: &[[f32; 3]]) -> (f64, f64, f64) {
    let d2 = nn_dist2(original, recon);
    let n = d2.len().max(1) as f64;
    let mean = d2.iter().map(|v| v.sqrt()).sum::<f64>() / n;
    let variance = d2.iter().map(|v| (v.sqrt() - mean).powi(2)).sum::<f64>() / n;
    let mse = d2.iter().sum::<f64>() / n;
    (mean, variance, mse)
}

/// Minimum-cost perfect matching of a square cost matrix (row-major, `n x n`): returns, for
/// each row, its column. Exact (Hungarian method with row and column potentials: each row is
/// added by a Dijkstra-like shortest augmenting path over reduced costs).
pub fn assignment(cost: &[f64], n: usize) -> Vec<usize> {
    debug_assert_eq!(cost.len(), n * n);
    // 1-based arrays with a virtual column 0, as in the classical formulation.
    let mut u = vec![0f64; n + 1];
    let mut v = vec![0f64; n + 1];
    let mut row_of = vec![0usize; n + 1]; // row matched to column j (0 = none)
    let mut way = vec![0usize; n + 1];
    for i in 1..=n {
        row_of[0] = i;
        let mut j0 = 0usize;
        let mut minv = vec![f64::INFINITY; n + 1];
        let mut used = vec![false; n + 1];
        loop {
            used[j0] = true;
            let i0 = row_of[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0usize;
            for j in 1..=n {
                if !used[j] {
                    let cur = cost[(i0 - 1) * n + (j - 1)] - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=n {
                if used[j] {
                    u[row_of[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if row_of[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            row_of[j0] = row_of[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut col_of = vec![0usize; n];
    for j in 1..=n {
        if row_of[j] > 0 {
            col_of[row_of[j] - 1] = j - 1;
        }
    }
    col_of
}

/// Earth mover's distance of two sets of equal size: the sum of Euclidean distances of the
/// exact optimal matching. `None` when the sizes differ.
pub fn emd(a: &[[f32; 3]], b: &[[f32; 3]]) -> Option<f64> {
    if a.len() != b.len() {
        return None;
    }
    let n = a.len();
    let cost: Vec<f64> = a.iter().flat_map(|p| b.iter().map(move |q| dist2(p, q).sqrt())).collect();
    let m = assignment(&cost, n);
    Some((0..n).map(|i| cost[i * n + m[i]]).sum())
}

/// All five metrics of one piece. `original` is every input point of the piece (CD, Mean,
/// Variance, MSE are against it); `matched` is the set of `recon.len()` points the EMD matches
/// the reconstruction with (the encoder's input: the piece itself, or its subsample when it
/// has more points than the decoder emits).
pub fn piece_metrics(original: &[[f32; 3]], matched: &[[f32; 3]], recon: &[[f32; 3]]) -> Option<PieceMetrics> {
    let emd = emd(matched, recon)?;
    let cd = chamfer(original, recon);
    let (mean, variance, mse) = one_way_stats(original, recon);
    Some(PieceMetrics { emd, cd, mean, variance, mse })
}

#[cfg(test)]
mod tests {
    use super::*;
    use pct::learned::SplitMix64;

    fn cloud(n: usize, rng: &mut SplitMix64) -> Vec<[f32; 3]> {
        (0..n).map(|_| [rng.next_f32(), rng.next_f32(), 2.0 * rng.next_f32()]).collect()
    }

    /// Every permutation of 0..n (Heap's algorithm).
    fn permutations(n: usize) -> Vec<Vec<usize>> {
        let mut a: Vec<usize> = (0..n).collect();
        let mut out = vec![a.clone()];
        let mut c = vec![0usize; n];
        let mut i = 0;
        while i < n {
            if c[i] < i {
                if i % 2 == 0 {
                    a.swap(0, i);
                } else {
                    a.swap(c[i], i);
                }
                out.push(a.clone());
                c[i] += 1;
                i = 0;
            } else {
                c[i] = 0;
                i += 1;
            }
        }
        out
    }

    #[test]
    fn emd_equals_the_best_permutation() {
        let mut rng = SplitMix64(11);
        for n in 1..=7 {
            for _ in 0..5 {
                let (a, b) = (cloud(n, &mut rng), cloud(n, &mut rng));
                let brute = permutations(n)
                    .iter()
                    .map(|p| (0..n).map(|i| dist2(&a[i], &b[p[i]]).sqrt()).sum::<f64>())
                    .fold(f64::INFINITY, f64::min);
                let got = emd(&a, &b).expect("equal sizes");
                assert!((got - brute).abs() < 1e-9 * brute.max(1.0), "n {n}: {got} vs {brute}");
            }
        }
        assert_eq!(emd(&cloud(3, &mut rng), &cloud(4, &mut rng)), None);
        // Identical sets in another order cost nothing.
        let a = cloud(30, &mut rng);
        let rev: Vec<_> = a.iter().rev().copied().collect();
        assert!(emd(&a, &rev).expect("sizes") < 1e-12);
    }

    #[test]
    fn assignment_is_a_permutation_on_larger_sets() {
        let mut rng = SplitMix64(5);
        let n = 60;
        let cost: Vec<f64> = (0..n * n).map(|_| rng.next_f32() as f64).collect();
        let m = assignment(&cost, n);
        let mut seen = vec![false; n];
        for &j in &m {
            assert!(!seen[j]);
            seen[j] = true;
        }
        // No improving swap of two rows' columns (a necessary condition of optimality).
        let total = |m: &[usize]| (0..n).map(|i| cost[i * n + m[i]]).sum::<f64>();
        let best = total(&m);
        for i in 0..n {
            for k in i + 1..n {
                let mut s = m.clone();
                s.swap(i, k);
                assert!(total(&s) >= best - 1e-12);
            }
        }
    }

    #[test]
    fn chamfer_and_one_way_stats_match_brute_force() {
        let mut rng = SplitMix64(3);
        let (a, b) = (cloud(9, &mut rng), cloud(5, &mut rng));
        let nn = |p: &[f32; 3], set: &[[f32; 3]]| set.iter().map(|q| dist2(p, q)).fold(f64::INFINITY, f64::min);
        let ab: Vec<f64> = a.iter().map(|p| nn(p, &b)).collect();
        let ba: Vec<f64> = b.iter().map(|p| nn(p, &a)).collect();
        let want_cd = ab.iter().sum::<f64>() / 9.0 + ba.iter().sum::<f64>() / 5.0;
        assert!((chamfer(&a, &b) - want_cd).abs() < 1e-12);
        let (mean, var, mse) = one_way_stats(&a, &b);
        let d: Vec<f64> = ab.iter().map(|v| v.sqrt()).collect();
        let want_mean = d.iter().sum::<f64>() / 9.0;
        assert!((mean - want_mean).abs() < 1e-12);
        assert!((mse - ab.iter().sum::<f64>() / 9.0).abs() < 1e-12);
        // Mean^2 + Variance = MSE for one piece.
        assert!((mean * mean + var - mse).abs() < 1e-12);
        assert!(var > 0.0);
        // A perfect reconstruction scores zero everywhere.
        let m = piece_metrics(&a, &a, &a).expect("sizes");
        assert_eq!(m.values(), [0.0; 5]);
    }
}
