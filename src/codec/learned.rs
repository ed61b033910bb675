//! The `learned` voxel mode (spec §8.5): a voxel cut into pieces of at most M points
//! ([`crate::learned::split`]), each coded as its quantised normalisation (centre, log-scale,
//! rotation) and its quantised GIN code, which the model's decoder turns back into points.

use crate::entropy::{Decoder, Encoder, IntModel, UIntModel};
use crate::learned::{split, Model, Normalization};

/// Quantisation of the learned-mode parameters (spec §8.5.2). The centre uses the file's grid step.
pub const LOG_SCALE_STEP: f32 = 1.0 / 16.0;
/// Quaternion x, y, z components are coded in units of 1/128; w = sqrt(1 - x² - y² - z²).
pub const QUAT_STEP: f32 = 1.0 / 128.0;
/// Code values are coded in units of 1/32.
pub const CODE_STEP: f32 = 1.0 / 32.0;

/// Contexts of the learned mode, shared by the voxels of one chunk (spec §8.5.3).
#[derive(Debug, Clone)]
pub struct Models {
    pieces: UIntModel,
    count: UIntModel,
    centre: [IntModel; 3],
    log_scale: [IntModel; 3],
    quat: [IntModel; 3],
    code: Vec<IntModel>,
}

impl Models {
    pub fn new(code_len: usize) -> Self {
        Models {
            pieces: UIntModel::default(),
            count: UIntModel::default(),
            centre: Default::default(),
            log_scale: Default::default(),
            quat: Default::default(),
            code: vec![IntModel::default(); code_len],
        }
    }
}

/// One piece's parameters as integers (what the bitstream holds).
#[derive(Debug, Clone, PartialEq)]
pub struct QuantPiece {
    pub count: u32,
    pub centre: [i64; 3],
    pub log_scale: [i64; 3],
    pub quat: [i64; 3],
    pub code: Vec<i64>,
}

fn q(v: f32, step: f32) -> i64 {
    (v / step).round().clamp(-1e9, 1e9) as i64
}

impl QuantPiece {
    fn from_float(n: usize, norm: &Normalization, code: &[f32], grid_step: f64) -> QuantPiece {
        QuantPiece {
            count: n as u32,
            centre: norm.centre.map(|c| (c as f64 / grid_step).round().clamp(-1e9, 1e9) as i64),
            log_scale: norm.scale.map(|s| q(s.max(1e-30).ln(), LOG_SCALE_STEP)),
            quat: [q(norm.rotation[1], QUAT_STEP), q(norm.rotation[2], QUAT_STEP), q(norm.rotation[3], QUAT_STEP)],
            code: code.iter().map(|&c| q(c, CODE_STEP)).collect(),
        }
    }

    /// Spec §8.5.4: the normalisation and code a decoder uses.
    pub fn dequantise(&self, grid_step: f64) -> (Normalization, Vec<f32>) {
        let xyz = self.quat.map(|v| (v as f32 * QUAT_STEP).clamp(-1.0, 1.0));
        let w = (1.0 - xyz.iter().map(|v| v * v).sum::<f32>()).max(0.0).sqrt();
        let norm = Normalization {
            centre: self.centre.map(|c| (c as f64 * grid_step) as f32),
            scale: self.log_scale.map(|l| (l as f32 * LOG_SCALE_STEP).clamp(-30.0, 30.0).exp()),
            rotation: [w, xyz[0], xyz[1], xyz[2]],
        };
        (norm, self.code.iter().map(|&c| c as f32 * CODE_STEP).collect())
    }
}

/// Encoder side of one voxel: the pieces, quantised, and the points the decoder will produce
/// (voxel frame, metres), for the rate-distortion decision. `points` are in the voxel frame.
pub fn analyse(
    model: &Model,
    points: &[[f32; 3]],
    voxel_size: [f32; 3],
    grid_step: f64,
) -> Option<(Vec<QuantPiece>, Vec<[f32; 3]>)> {
    let pieces = split::split(points, [0.0; 3], voxel_size, model.max_points());
    let mut quant = Vec::with_capacity(pieces.len());
    let mut decoded = Vec::with_capacity(points.len());
    for piece in pieces {
        let pts: Vec<[f32; 3]> = piece.indices.iter().map(|&i| points[i]).collect();
        let (norm, code) = model.encode_voxel(&pts).ok()?;
        let qp = QuantPiece::from_float(pts.len(), &norm, &code, grid_step);
        let (dn, dc) = qp.dequantise(grid_step);
        decoded.extend(model.decode_voxel(&dn, &dc, pts.len()).ok()?);
        quant.push(qp);
    }
    Some((quant, decoded))
}

/// Codes one learned voxel (spec §8.5.3).
pub fn encode(enc: &mut Encoder, m: &mut Models, pieces: &[QuantPiece]) {
    m.pieces.encode(enc, pieces.len() as u64 - 1);
    let mut prev = QuantPiece { count: 0, centre: [0; 3], log_scale: [0; 3], quat: [0; 3], code: Vec::new() };
    for p in pieces {
        m.count.encode(enc, p.count as u64 - 1);
        for a in 0..3 {
            m.centre[a].encode(enc, p.centre[a] - prev.centre[a]);
            m.log_scale[a].encode(enc, p.log_scale[a] - prev.log_scale[a]);
            m.quat[a].encode(enc, p.quat[a]);
        }
        for (k, &c) in p.code.iter().enumerate() {
            m.code[k].encode(enc, c);
        }
        prev = p.clone();
    }
}

/// Why a learned voxel could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LearnedError {
    TooManyPoints { claimed: u64, left: u64 },
    PieceTooLarge { claimed: u64, max: usize },
    Model(String),
}

/// Decodes one learned voxel into points in the voxel frame (metres), at most `max_points`.
pub fn decode(
    dec: &mut Decoder,
    m: &mut Models,
    model: &Model,
    grid_step: f64,
    max_points: u64,
    out: &mut Vec<[f32; 3]>,
) -> Result<(), LearnedError> {
    let pieces = m.pieces.decode(dec).saturating_add(1);
    if pieces > max_points {
        return Err(LearnedError::TooManyPoints { claimed: pieces, left: max_points });
    }
    let mut left = max_points;
    let mut prev = QuantPiece { count: 0, centre: [0; 3], log_scale: [0; 3], quat: [0; 3], code: Vec::new() };
    for _ in 0..pieces {
        let n = m.count.decode(dec).saturating_add(1);
        if n > model.max_points() as u64 {
            return Err(LearnedError::PieceTooLarge { claimed: n, max: model.max_points() });
        }
        if n > left {
            return Err(LearnedError::TooManyPoints { claimed: n, left });
        }
        left -= n;
        let mut p = QuantPiece { count: n as u32, centre: [0; 3], log_scale: [0; 3], quat: [0; 3], code: Vec::new() };
        for a in 0..3 {
            p.centre[a] = prev.centre[a].saturating_add(m.centre[a].decode(dec)).clamp(-(1 << 40), 1 << 40);
            p.log_scale[a] = prev.log_scale[a].saturating_add(m.log_scale[a].decode(dec)).clamp(-1 << 20, 1 << 20);
            p.quat[a] = m.quat[a].decode(dec).clamp(-1 << 20, 1 << 20);
        }
        p.code = m.code.iter_mut().map(|c| c.decode(dec).clamp(-(1 << 30), 1 << 30)).collect();
        let (norm, code) = p.dequantise(grid_step);
        let pts = model.decode_voxel(&norm, &code, n as usize).map_err(|e| LearnedError::Model(e.to_string()))?;
        out.extend(pts);
        prev = p;
    }
    Ok(())
}
