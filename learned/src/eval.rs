//! Evaluation of a model file through the lean inference path (`pct::learned`), exactly as the
//! codec will run it: every piece of every sweep is encoded and decoded (no quantisation here),
//! then the reconstruction is compared with the original sweep. [`evaluate_quantised`] rounds
//! the centre, log scale, quaternion and code to the codec's steps first (as `pct-enc` does,
//! spec §8.5.2), so a model can be judged on what the decoder will really receive.

use crate::data::{read_sweep, sweep_pieces};
use pct::learned::{Model, Normalization};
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

/// Quantisation steps applied before decoding, mirroring the codec's `QuantPiece` (centre in the
/// voxel frame on a `centre` lattice, log scale, quaternion x, y, z with w = sqrt(1 - |xyz|^2),
/// code components). A step of 0 leaves that part unquantised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValQuant {
    pub code: f32,
    pub log_scale: f32,
    pub quat: f32,
    pub centre: f32,
}

impl ValQuant {
    /// The codec's default at 20 cm precision (`default_quant` in `src/codec/learned.rs`):
    /// code 1/2, log scale 1/4, quaternion 1/8, centre 10 cm.
    pub const CODEC: ValQuant = ValQuant { code: 0.5, log_scale: 0.25, quat: 1.0 / 8.0, centre: 0.1 };

    fn round(v: f32, step: f32) -> f32 {
        if step > 0.0 {
            (v / step).round() * step
        } else {
            v
        }
    }

    /// The normalization and code the decoder would receive.
    pub fn apply(&self, norm: &Normalization, code: &[f32]) -> (Normalization, Vec<f32>) {
        let r = &norm.rotation;
        let rotation = if self.quat > 0.0 {
            let xyz = [r[1], r[2], r[3]].map(|v| Self::round(v, self.quat).clamp(-1.0, 1.0));
            let w = (1.0 - xyz.iter().map(|v| v * v).sum::<f32>()).max(0.0).sqrt();
            [w, xyz[0], xyz[1], xyz[2]]
        } else {
            *r
        };
        let norm = Normalization {
            centre: norm.centre.map(|c| Self::round(c, self.centre)),
            scale: norm.scale.map(|s| {
                if self.log_scale > 0.0 {
                    Self::round(s.max(1e-30).ln(), self.log_scale).clamp(-30.0, 30.0).exp()
                } else {
                    s
                }
            }),
            rotation,
        };
        (norm, code.iter().map(|&c| Self::round(c, self.code)).collect())
    }
}

/// Evaluates `model` on `files` with `voxel`-metre voxels.
pub fn evaluate(model: &Model, files: &[PathBuf], voxel: [f64; 3]) -> Result<EvalResult, String> {
    evaluate_quantised(model, files, voxel, None)
}

/// [`evaluate`], with the decoder's inputs quantised by `quant` when given.
pub fn evaluate_quantised(
    model: &Model,
    files: &[PathBuf],
    voxel: [f64; 3],
    quant: Option<ValQuant>,
) -> Result<EvalResult, String> {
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
            let d = match quant {
                Some(q) => {
                    let (qn, qc) = q.apply(norm, code);
                    model.decode_voxel(&qn, &qc, p.points.len())
                }
                None => model.decode_voxel(norm, code, p.points.len()),
            };
            decoded.push(d.map_err(|e| e.to_string())?);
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
    r.average(code_numbers as f64);
    Ok(r)
}

impl EvalResult {
    /// Turns sums into means: per-sweep fields over sweeps, per-piece ones over pieces, and
    /// `code_numbers` (summed code components) into the paper's ratio over 3 x points.
    pub(crate) fn average(&mut self, code_numbers: f64) {
        let s = self.sweeps.max(1) as f64;
        for v in [
            &mut self.mse_orig_to_rec,
            &mut self.mse_rec_to_orig,
            &mut self.hausdorff,
            &mut self.d1_psnr,
            &mut self.encode_s,
            &mut self.decode_s,
        ] {
            *v /= s;
        }
        self.piece_cd /= self.pieces.max(1) as f64;
        self.piece_mse /= self.pieces.max(1) as f64;
        self.ratio = code_numbers / (3.0 * self.points.max(1) as f64);
    }
}
