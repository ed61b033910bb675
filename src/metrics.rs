//! Geometry distortion between an original and a reconstructed cloud, as MPEG's `pc_error`
//! measures it: point-to-point ("D1") and point-to-plane ("D2"), plus Chamfer and Hausdorff
//! distances.
//!
//! The PSNR of both is pc_error's, 10 log10(3 p² / mse), with the peak p given as pc_error's
//! `-r` option: this project uses [`KITTI_PSNR_PEAK`] for every sweep, as the peers' published
//! KITTI numbers do, so that PSNRs of different files and codecs compare.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use std::num::NonZeroUsize;

/// Peak value of MPEG's D1 PSNR for KITTI-sized sweeps (pc_error `-r 59.70`, the peers' numbers).
pub const KITTI_PSNR_PEAK: f64 = 59.70;

/// Neighbours of an original point, itself included, whose covariance gives its normal for D2.
pub const NORMAL_NEIGHBOURS: usize = 12;

/// Distortion of `reconstructed` against `original`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Distortion {
    /// Mean squared distance from each original point to the nearest reconstructed point (m²);
    /// the paper's "MSE".
    pub mse_orig_to_rec: f64,
    /// Mean squared distance from each reconstructed point to the nearest original point (m²).
    pub mse_rec_to_orig: f64,
    /// Largest nearest-neighbour distance in either direction (m).
    pub hausdorff: f64,
}

impl Distortion {
    /// D1 mean squared error: the worse of the two directions.
    pub fn d1_mse(&self) -> f64 {
        self.mse_orig_to_rec.max(self.mse_rec_to_orig)
    }

    /// D1 PSNR in dB: 10 log10(3 p² / mse); infinite for a lossless reconstruction.
    pub fn d1_psnr(&self, peak: f64) -> f64 {
        psnr(peak, self.d1_mse())
    }

    /// Chamfer distance: the sum of both directions' mean squared distances (m²).
    pub fn chamfer(&self) -> f64 {
        self.mse_orig_to_rec + self.mse_rec_to_orig
    }
}

/// Point-to-plane ("D2") distortion: each nearest-neighbour error projected on the normal of
/// the original point of the pair (m²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointToPlane {
    /// Mean squared projected error from each original point to its nearest reconstructed point.
    pub mse_orig_to_rec: f64,
    /// Mean squared projected error from each reconstructed point to its nearest original point.
    pub mse_rec_to_orig: f64,
}

impl PointToPlane {
    /// D2 PSNR in dB: of the worse direction's mean squared error, with D1's peak convention.
    pub fn d2_psnr(&self, peak: f64) -> f64 {
        psnr(peak, self.mse_orig_to_rec.max(self.mse_rec_to_orig))
    }
}

fn psnr(peak: f64, mse: f64) -> f64 {
    10.0 * (3.0 * peak * peak / mse).log10()
}

/// Squared distance and index of the nearest point of `tree` to each point of `from`.
fn nearest(from: &[[f64; 3]], tree: &ImmutableKdTree<f64, 3>) -> Vec<(f64, usize)> {
    tree.query_batch(from)
        .nearest_one::<SquaredEuclidean<f64>>()
        .execute()
        .iter()
        .map(|r| (r.distance, r.item as usize))
        .collect()
}

/// Mean and max of the squared distances.
fn mean_max(found: &[(f64, usize)]) -> (f64, f64) {
    let (sum, max) = found.iter().fold((0.0, 0.0f64), |(s, m), r| (s + r.0, m.max(r.0)));
    (sum / found.len().max(1) as f64, max)
}

/// Shifts `v` by `-o`, so that georeferenced (UTM) coordinates keep their precision in the
/// squared distances.
fn shifted(v: &[[f64; 3]], o: [f64; 3]) -> Vec<[f64; 3]> {
    v.iter().map(|p| [p[0] - o[0], p[1] - o[1], p[2] - o[2]]).collect()
}

fn empty_distortion(original: &[[f64; 3]], reconstructed: &[[f64; 3]]) -> Distortion {
    let d = if original.len() == reconstructed.len() { 0.0 } else { f64::INFINITY };
    Distortion { mse_orig_to_rec: d, mse_rec_to_orig: d, hausdorff: d }
}

/// Compares two clouds, point to point. Both are shifted by the original's first point first.
pub fn distortion(original: &[[f64; 3]], reconstructed: &[[f64; 3]]) -> Distortion {
    if original.is_empty() || reconstructed.is_empty() {
        return empty_distortion(original, reconstructed);
    }
    let (a, b) = (shifted(original, original[0]), shifted(reconstructed, original[0]));
    let (Ok(tree_a), Ok(tree_b)) = (ImmutableKdTree::new_from_slice(&a), ImmutableKdTree::new_from_slice(&b)) else {
        return empty_distortion(original, &[]);
    };
    let (m1, x1) = mean_max(&nearest(&a, &tree_b));
    let (m2, x2) = mean_max(&nearest(&b, &tree_a));
    Distortion { mse_orig_to_rec: m1, mse_rec_to_orig: m2, hausdorff: x1.max(x2).sqrt() }
}

/// An original cloud prepared for comparisons: its k-d tree and the normal of every point, so
/// that several reconstructions of it (one per precision) are measured without redoing them.
pub struct Reference {
    origin: [f64; 3],
    points: Vec<[f64; 3]>,
    tree: Option<ImmutableKdTree<f64, 3>>,
    /// Unit normal of each point; `None` where its neighbourhood has no spread at all (then its
    /// D2 error is the whole point-to-point error, as pc_error does for a point without one).
    normals: Vec<Option<[f64; 3]>>,
}

impl Reference {
    /// Normals as pc_error expects them with its input: the direction of least spread (the
    /// eigenvector of the smallest eigenvalue of the covariance) of each point's
    /// [`NORMAL_NEIGHBOURS`] nearest original points, itself included.
    pub fn new(original: &[[f64; 3]]) -> Reference {
        let origin = original.first().copied().unwrap_or_default();
        let points = shifted(original, origin);
        let tree = ImmutableKdTree::new_from_slice(&points).ok().filter(|_| !points.is_empty());
        let k = NonZeroUsize::new(NORMAL_NEIGHBOURS.min(points.len()).max(1)).unwrap_or(NonZeroUsize::MIN);
        let normals = match &tree {
            None => Vec::new(),
            Some(tree) => points
                .iter()
                .map(|p| {
                    let found = tree.query(p).nearest_n::<SquaredEuclidean<f64>>(k).execute();
                    least_spread(found.iter().map(|r| points[r.item as usize]))
                })
                .collect(),
        };
        Reference { origin, points, tree, normals }
    }

    /// Unit normal of original point `i` (in the order given to [`Reference::new`]).
    pub fn normal(&self, i: usize) -> Option<[f64; 3]> {
        self.normals.get(i).copied().flatten()
    }

    /// Point-to-point and point-to-plane distortion of `reconstructed` against this original.
    pub fn compare(&self, reconstructed: &[[f64; 3]]) -> (Distortion, PointToPlane) {
        let rec = shifted(reconstructed, self.origin);
        let tree_b = ImmutableKdTree::new_from_slice(&rec).ok().filter(|_| !rec.is_empty());
        let (Some(tree_a), Some(tree_b)) = (&self.tree, tree_b) else {
            let d = empty_distortion(&self.points, reconstructed);
            return (d, PointToPlane { mse_orig_to_rec: d.mse_orig_to_rec, mse_rec_to_orig: d.mse_rec_to_orig });
        };
        let a_to_b = nearest(&self.points, &tree_b);
        let b_to_a = nearest(&rec, tree_a);
        let (m1, x1) = mean_max(&a_to_b);
        let (m2, x2) = mean_max(&b_to_a);
        let projected = |from: &[f64; 3], to: &[f64; 3], sq: f64, normal: Option<[f64; 3]>| match normal {
            Some(n) => {
                let e = (from[0] - to[0]) * n[0] + (from[1] - to[1]) * n[1] + (from[2] - to[2]) * n[2];
                e * e
            }
            None => sq,
        };
        let p1: f64 = a_to_b
            .iter()
            .zip(&self.points)
            .enumerate()
            .map(|(i, (&(sq, j), a))| projected(a, &rec[j], sq, self.normals[i]))
            .sum();
        let p2: f64 =
            b_to_a.iter().zip(&rec).map(|(&(sq, j), b)| projected(b, &self.points[j], sq, self.normals[j])).sum();
        (
            Distortion { mse_orig_to_rec: m1, mse_rec_to_orig: m2, hausdorff: x1.max(x2).sqrt() },
            PointToPlane { mse_orig_to_rec: p1 / self.points.len() as f64, mse_rec_to_orig: p2 / rec.len() as f64 },
        )
    }
}

/// The unit direction in which `points` spread least, or `None` if they all coincide.
fn least_spread(points: impl Iterator<Item = [f64; 3]> + Clone) -> Option<[f64; 3]> {
    let n = points.clone().count() as f64;
    let mut mean = [0.0; 3];
    for p in points.clone() {
        (0..3).for_each(|i| mean[i] += p[i] / n);
    }
    let mut cov = [[0.0; 3]; 3];
    for p in points {
        let d = [p[0] - mean[0], p[1] - mean[1], p[2] - mean[2]];
        for i in 0..3 {
            for j in 0..3 {
                cov[i][j] += d[i] * d[j];
            }
        }
    }
    if cov[0][0] + cov[1][1] + cov[2][2] <= 0.0 {
        return None;
    }
    let (values, vectors) = symmetric_eigen(cov);
    let smallest = (0..3).min_by(|&a, &b| values[a].total_cmp(&values[b])).unwrap_or(0);
    Some([vectors[0][smallest], vectors[1][smallest], vectors[2][smallest]])
}

/// Eigenvalues and eigenvectors (the columns of the second result) of a symmetric 3x3 matrix,
/// by cyclic Jacobi rotations.
fn symmetric_eigen(mut a: [[f64; 3]; 3]) -> ([f64; 3], [[f64; 3]; 3]) {
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _sweep in 0..32 {
        let off = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
        let scale = a[0][0] * a[0][0] + a[1][1] * a[1][1] + a[2][2] * a[2][2];
        if off <= 1e-30 * scale {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q] == 0.0 {
                continue;
            }
            // The rotation that zeroes a[p][q] (Numerical Recipes' stable form).
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            let mut r = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
            r[p][p] = c;
            r[q][q] = c;
            r[p][q] = s;
            r[q][p] = -s;
            a = mul(mul(transpose(r), a), r);
            v = mul(v, r);
        }
    }
    ([a[0][0], a[1][1], a[2][2]], v)
}

fn mul(x: [[f64; 3]; 3], y: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| x[i][k] * y[k][j]).sum()))
}

fn transpose(x: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| x[j][i]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_offsets() {
        let a = vec![[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]];
        let b = vec![[0.0, 0.0, 0.1], [10.0, 0.0, 0.0], [10.0, 0.0, 0.3]];
        let d = distortion(&a, &b);
        assert!((d.mse_orig_to_rec - 0.01 / 2.0).abs() < 1e-12);
        assert!((d.mse_rec_to_orig - (0.01 + 0.09) / 3.0).abs() < 1e-12);
        assert!((d.hausdorff - 0.3).abs() < 1e-12);
        let psnr = d.d1_psnr(KITTI_PSNR_PEAK);
        assert!((psnr - 10.0 * (3.0 * 59.7f64.powi(2) / (0.1 / 3.0)).log10()).abs() < 1e-9);
        assert_eq!(distortion(&a, &a).d1_mse(), 0.0);
    }

    #[test]
    fn eigenvectors_of_a_rotated_diagonal_matrix() {
        // R diag(3, 2, 0.5) R^T for a rotation about z by 30 degrees, then about x by 40.
        let (a, b) = (30f64.to_radians(), 40f64.to_radians());
        let rz = [[a.cos(), -a.sin(), 0.0], [a.sin(), a.cos(), 0.0], [0.0, 0.0, 1.0]];
        let rx = [[1.0, 0.0, 0.0], [0.0, b.cos(), -b.sin()], [0.0, b.sin(), b.cos()]];
        let r = mul(rx, rz);
        let m = mul(mul(r, [[3.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 0.5]]), transpose(r));
        let (values, vectors) = symmetric_eigen(m);
        let mut sorted = values;
        sorted.sort_by(f64::total_cmp);
        for (got, want) in sorted.iter().zip([0.5, 2.0, 3.0]) {
            assert!((got - want).abs() < 1e-12, "{values:?}");
        }
        // Each column is a unit eigenvector: m v = lambda v.
        for c in 0..3 {
            let v = [vectors[0][c], vectors[1][c], vectors[2][c]];
            for i in 0..3 {
                let mv: f64 = (0..3).map(|k| m[i][k] * v[k]).sum();
                assert!((mv - values[c] * v[i]).abs() < 1e-12);
            }
        }
        // Coincident points spread in no direction: no normal.
        assert!(least_spread([[1.0, 2.0, 3.0]; 4].into_iter()).is_none());
    }

    #[test]
    fn point_to_plane_ignores_errors_along_the_surface() {
        // A 20 x 20 grid on the plane z = 0, 10 cm apart.
        let plane: Vec<[f64; 3]> = (0..400).map(|i| [(i % 20) as f64 * 0.1, (i / 20) as f64 * 0.1, 0.0]).collect();
        let reference = Reference::new(&plane);
        for i in 0..plane.len() {
            let n = reference.normal(i).unwrap();
            assert!((n[2].abs() - 1.0).abs() < 1e-9, "{n:?}");
        }
        // Moved 1 cm along x: D1 sees it, D2 does not.
        let along: Vec<_> = plane.iter().map(|p| [p[0] + 0.01, p[1], p[2]]).collect();
        let (d, p) = reference.compare(&along);
        assert!((d.mse_orig_to_rec - 1e-4).abs() < 1e-9, "{d:?}");
        assert!(p.mse_orig_to_rec.max(p.mse_rec_to_orig) < 1e-20, "{p:?}");
        // Moved 1 cm along the normal: both see all of it.
        let across: Vec<_> = plane.iter().map(|p| [p[0], p[1], p[2] + 0.01]).collect();
        let (d, p) = reference.compare(&across);
        assert!((d.d1_mse() - 1e-4).abs() < 1e-12 && (p.mse_rec_to_orig - 1e-4).abs() < 1e-12, "{d:?} {p:?}");
        assert_eq!(d, distortion(&plane, &across));
        assert!(p.d2_psnr(KITTI_PSNR_PEAK) == d.d1_psnr(KITTI_PSNR_PEAK));
        // Nothing reconstructed: infinitely bad, no panic.
        let (d, p) = reference.compare(&[]);
        assert!(d.d1_mse().is_infinite() && p.d2_psnr(KITTI_PSNR_PEAK) == f64::NEG_INFINITY);
    }

    #[test]
    fn utm_scale_coordinates_keep_millimetres() {
        let a = vec![[500_000.123, 4_000_000.456, 100.0], [500_001.0, 4_000_001.0, 101.0]];
        let b: Vec<_> = a.iter().map(|p| [p[0] + 0.001, p[1], p[2]]).collect();
        let d = distortion(&a, &b);
        assert!((d.hausdorff - 0.001).abs() < 1e-7, "{}", d.hausdorff);
    }
}
