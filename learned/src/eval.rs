//! Evaluation of a model file through the lean inference path (`pct::learned`), exactly as the
//! codec will run it: every piece of every sweep is encoded and decoded (no quantisation here),
//! then the reconstruction is compared with the original sweep.

use crate::data::{read_sweep, sweep_pieces};
use pct::learned::Model;
use std::path::PathBuf;
use std::time::Instant;

/// Averages over the evaluated sweeps.
#[derive(Debug, Clone, Default)]
pub struct EvalResult {
    pub sweeps: usize,
    pub points: usize,
    pub pieces: usize,
    /// Whole sweep: mean squared NN distance original -> reconstruction (the paper's MSE), m^2.
    pub mse_orig_to_rec: f64,
    /// Whole sweep: reconstruction -> original, m^2.
    pub mse_rec_to_orig: f64,
    /// Whole sweep Hausdorff distance, m (mean over sweeps).
    pub hausdorff: f64,
    /// Per piece symmetric Chamfer distance, averaged over pieces (the paper's per-voxel CD), m^2.
    pub piece_cd: f64,
    /// Per piece original -> reconstruction MSE averaged over pieces, m^2.
    pub piece_mse: f64,
    /// Lean-path seconds per sweep (single thread), encoder and decoder.
    pub encode_s: f64,
    pub decode_s: f64,
    /// D1 PSNR (p = 59.70) from the worse direction, mean over sweeps.
    pub d1_psnr: f64,
    /// The paper's ratio: code numbers / (3 x points).
    pub ratio: f64,
}

impl EvalResult {
    /// Whole-sweep symmetric Chamfer distance (sum of both directions), m^2.
    pub fn chamfer(&self) -> f64 {
        self.mse_orig_to_rec + self.mse_rec_to_orig
    }
}

fn one_way(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    let mut sum = 0f64;
    for p in a {
        let mut best = f32::INFINITY;
        for q in b {
            let d = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
            best = best.min(d);
        }
        sum += best as f64;
    }
    sum / a.len().max(1) as f64
}

/// Evaluates `model` on `files` with `voxel`-metre voxels.
pub fn evaluate(model: &Model, files: &[PathBuf], voxel: [f64; 3]) -> Result<EvalResult, String> {
    let mut r = EvalResult::default();
    let mut code_numbers = 0usize;
    for path in files {
        let positions = read_sweep(path)?;
        let lo = positions.iter().copied().reduce(|a, b| std::array::from_fn(|k| a[k].min(b[k]))).unwrap_or([0.0; 3]);
        let pieces = sweep_pieces(&positions, voxel, model.max_points());
        let mut original = Vec::with_capacity(positions.len());
        let mut recon = Vec::with_capacity(positions.len());
        let mut codes = Vec::with_capacity(pieces.len());
        let t0 = Instant::now();
        for p in &pieces {
            codes.push(model.encode_voxel(&p.points).map_err(|e| e.to_string())?);
        }
        r.encode_s += t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let mut decoded = Vec::with_capacity(pieces.len());
        for (p, (norm, code)) in pieces.iter().zip(&codes) {
            decoded.push(model.decode_voxel(norm, code, p.points.len()).map_err(|e| e.to_string())?);
        }
        r.decode_s += t1.elapsed().as_secs_f64();
        for (p, dec) in pieces.iter().zip(&decoded) {
            r.piece_mse += one_way(&p.points, dec);
            r.piece_cd += one_way(&p.points, dec) + one_way(dec, &p.points);
            let to_sweep = |q: &[f32; 3]| -> [f64; 3] { std::array::from_fn(|k| lo[k] + p.offset[k] + q[k] as f64) };
            original.extend(p.points.iter().map(to_sweep));
            recon.extend(dec.iter().map(to_sweep));
        }
        code_numbers += pieces.len() * model.code_len();
        let d = pct::metrics::distortion(&original, &recon);
        r.mse_orig_to_rec += d.mse_orig_to_rec;
        r.mse_rec_to_orig += d.mse_rec_to_orig;
        r.hausdorff += d.hausdorff;
        r.d1_psnr += d.d1_psnr(pct::metrics::KITTI_PSNR_PEAK);
        r.sweeps += 1;
        r.points += positions.len();
        r.pieces += pieces.len();
    }
    let s = r.sweeps.max(1) as f64;
    for v in [
        &mut r.mse_orig_to_rec,
        &mut r.mse_rec_to_orig,
        &mut r.hausdorff,
        &mut r.d1_psnr,
        &mut r.encode_s,
        &mut r.decode_s,
    ] {
        *v /= s;
    }
    r.piece_cd /= r.pieces.max(1) as f64;
    r.piece_mse /= r.pieces.max(1) as f64;
    r.ratio = code_numbers as f64 / (3.0 * r.points.max(1) as f64);
    Ok(r)
}
