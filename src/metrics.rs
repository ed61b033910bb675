//! Geometry distortion between an original and a reconstructed cloud, as MPEG's `pc_error`
//! measures it (point-to-point, "D1"), plus Chamfer and Hausdorff distances.

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// Peak value of MPEG's D1 PSNR for KITTI-sized sweeps (the peers' numbers use p = 59.70).
pub const KITTI_PSNR_PEAK: f64 = 59.70;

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
        10.0 * (3.0 * peak * peak / self.d1_mse()).log10()
    }

    /// Chamfer distance: the sum of both directions' mean squared distances (m²).
    pub fn chamfer(&self) -> f64 {
        self.mse_orig_to_rec + self.mse_rec_to_orig
    }
}

/// Mean and max squared nearest-neighbour distance from each point of `from` to `to`.
fn one_way(from: &[[f64; 3]], to: &[[f64; 3]]) -> (f64, f64) {
    let Ok(tree) = ImmutableKdTree::<f64, 3>::new_from_slice(to) else {
        return (f64::INFINITY, f64::INFINITY);
    };
    let results = tree.query_batch(from).nearest_one::<SquaredEuclidean<f64>>().execute();
    let (sum, max) = results.iter().fold((0.0, 0.0f64), |(s, m), r| (s + r.distance, m.max(r.distance)));
    (sum / from.len().max(1) as f64, max)
}

/// Compares two clouds. Both are shifted by the original's first point first, so that
/// georeferenced (UTM) coordinates keep their precision in the squared distances.
pub fn distortion(original: &[[f64; 3]], reconstructed: &[[f64; 3]]) -> Distortion {
    if original.is_empty() || reconstructed.is_empty() {
        let d = if original.len() == reconstructed.len() { 0.0 } else { f64::INFINITY };
        return Distortion { mse_orig_to_rec: d, mse_rec_to_orig: d, hausdorff: d };
    }
    let o = original[0];
    let shift =
        |v: &[[f64; 3]]| -> Vec<[f64; 3]> { v.iter().map(|p| [p[0] - o[0], p[1] - o[1], p[2] - o[2]]).collect() };
    let (a, b) = (shift(original), shift(reconstructed));
    let (m1, x1) = one_way(&a, &b);
    let (m2, x2) = one_way(&b, &a);
    Distortion { mse_orig_to_rec: m1, mse_rec_to_orig: m2, hausdorff: x1.max(x2).sqrt() }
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
    fn utm_scale_coordinates_keep_millimetres() {
        let a = vec![[500_000.123, 4_000_000.456, 100.0], [500_001.0, 4_000_001.0, 101.0]];
        let b: Vec<_> = a.iter().map(|p| [p[0] + 0.001, p[1], p[2]]).collect();
        let d = distortion(&a, &b);
        assert!((d.hausdorff - 0.001).abs() < 1e-7, "{}", d.hausdorff);
    }
}
