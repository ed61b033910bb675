//! The `learned` voxel mode (spec §8.5): a voxel cut into pieces of at most M points
//! ([`crate::learned::split`]), each coded as its quantised normalisation (centre, log-scale,
//! rotation) and its quantised GIN code, which the model's decoder turns back into points.

use crate::container::LearnedQuant;
use crate::entropy::{Coder, Cost, Decoder, Encoder, IntModel, UIntModel};
use crate::learned::{split, Model, Normalization};

/// The reference encoder's quantisation for a grid of `step` metres (spec §3 `learned_quant`):
/// centres on a lattice of about 10 cm (finer costs more than it saves: the shipped models' own
/// error is ~10 cm RMS), log-scales in 1/4, codes in 1/2, quaternion components in 1/8. Chosen
/// on KITTI `val` by the mixed codec's rate and D1 (`pct-eval --learned-quant`, doc/learned.md).
pub fn default_quant(step: f64) -> LearnedQuant {
    let max = crate::container::MAX_CENTRE_LOG2 as f64;
    LearnedQuant {
        centre_log2: (0.1 / step).log2().round().clamp(-max, max) as i8,
        log_scale_bits: 2,
        quat_bits: 3,
        code_bits: 1,
    }
}

/// Contexts of the learned mode, shared by the voxels of one chunk (spec §8.5), and the state
/// they predict from.
#[derive(Debug, Clone)]
pub struct Models {
    quant: LearnedQuant,
    /// Centre z of the chunk's last learned piece: the prediction of a voxel's first piece.
    last_z: i64,
    pieces: UIntModel,
    count: UIntModel,
    /// Centre deltas: [the voxel's first piece, a later piece][axis].
    centre: [[IntModel; 3]; 2],
    log_scale: [IntModel; 3],
    quat: [IntModel; 3],
    /// Code components: `CODE_CLASSES` per component, by the piece's point count.
    code: Vec<IntModel>,
}

/// Code contexts per component: pieces of under 16, under 48, and more points.
pub const CODE_CLASSES: usize = 3;

/// The code context class of a piece of `n` points (spec §8.5.1).
pub fn code_class(n: u32) -> usize {
    match n {
        0..16 => 0,
        16..48 => 1,
        _ => 2,
    }
}

impl Models {
    pub fn quant(&self) -> LearnedQuant {
        self.quant
    }

    pub fn new(code_len: usize, quant: LearnedQuant) -> Self {
        Models {
            quant,
            last_z: 0,
            pieces: UIntModel::default(),
            count: UIntModel::default(),
            centre: Default::default(),
            log_scale: Default::default(),
            quat: Default::default(),
            code: vec![IntModel::default(); code_len * CODE_CLASSES],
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
    fn from_float(n: usize, norm: &Normalization, code: &[f32], grid_step: f64, quant: &LearnedQuant) -> QuantPiece {
        let cs = quant.centre_step(grid_step);
        let (qs, cds) = (quant.quat_step(), quant.code_step());
        QuantPiece {
            count: n as u32,
            centre: norm.centre.map(|c| (c as f64 / cs).round().clamp(-1e9, 1e9) as i64),
            log_scale: norm.scale.map(|s| q(s.max(1e-30).ln(), quant.log_scale_step())),
            quat: [q(norm.rotation[1], qs), q(norm.rotation[2], qs), q(norm.rotation[3], qs)],
            code: code.iter().map(|&c| q(c, cds)).collect(),
        }
    }

    /// Spec §8.5.2: the normalisation and code a decoder uses.
    pub fn dequantise(&self, grid_step: f64, quant: &LearnedQuant) -> (Normalization, Vec<f32>) {
        let xyz = self.quat.map(|v| (v as f32 * quant.quat_step()).clamp(-1.0, 1.0));
        let w = (1.0 - xyz.iter().map(|v| v * v).sum::<f32>()).max(0.0).sqrt();
        let cs = quant.centre_step(grid_step);
        let norm = Normalization {
            centre: self.centre.map(|c| (c as f64 * cs) as f32),
            scale: self.log_scale.map(|l| (l as f32 * quant.log_scale_step()).clamp(-30.0, 30.0).exp()),
            rotation: [w, xyz[0], xyz[1], xyz[2]],
        };
        (norm, self.code.iter().map(|&c| c as f32 * quant.code_step()).collect())
    }
}

/// One piece as the encoder sees it: its quantised parameters, which of the voxel's points it
/// holds, and the points the decoder will make of it (voxel frame, metres).
#[derive(Debug, Clone)]
pub struct AnalysedPiece {
    pub quant: QuantPiece,
    pub indices: Vec<usize>,
    pub decoded: Vec<[f32; 3]>,
}

/// Encoder side of one voxel (`points` in the voxel frame): its pieces, for the rate-distortion
/// decision and for coding.
pub fn analyse(
    model: &Model,
    points: &[[f32; 3]],
    voxel_size: [f32; 3],
    grid_step: f64,
    quant: &LearnedQuant,
) -> Option<Vec<AnalysedPiece>> {
    let pieces = split::split(points, [0.0; 3], voxel_size, model.max_points());
    let mut out = Vec::with_capacity(pieces.len());
    for piece in pieces {
        let pts: Vec<[f32; 3]> = piece.indices.iter().map(|&i| points[i]).collect();
        let (norm, code) = model.encode_voxel(&pts).ok()?;
        let qp = QuantPiece::from_float(pts.len(), &norm, &code, grid_step, quant);
        let (dn, dc) = qp.dequantise(grid_step, quant);
        let decoded = model.decode_voxel(&dn, &dc, pts.len()).ok()?;
        out.push(AnalysedPiece { quant: qp, indices: piece.indices, decoded });
    }
    Some(out)
}

/// Rate estimate for the mode decision: the bits [`encode`] would spend on these pieces with the
/// contexts as they are now (not adapting within the voxel). Leaves `m` as it was.
pub fn cost(m: &mut Models, pieces: &[QuantPiece]) -> f64 {
    let last_z = m.last_z;
    let bits = Cost::of(|c| {
        let coded = code(c, m, pieces, Bounds::NONE, |_| Ok(()));
        debug_assert!(coded.is_ok());
    });
    m.last_z = last_z;
    bits
}

/// Codes one learned voxel (spec §8.5.1).
pub fn encode(enc: &mut Encoder, m: &mut Models, pieces: &[QuantPiece]) {
    let coded = code(enc, m, pieces, Bounds::NONE, |_| Ok(()));
    debug_assert!(coded.is_ok());
}

/// Why a learned voxel could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LearnedError {
    #[error("{claimed} pieces or points claimed where the chunk has {left} points left")]
    TooManyPoints { claimed: u64, left: u64 },
    #[error("a piece of {claimed} points, more than the model's {max}")]
    PieceTooLarge { claimed: u64, max: usize },
    #[error("{0}")]
    Model(String),
}

/// Decodes one learned voxel into points in the voxel frame (metres), at most `max_points`;
/// returns its number of pieces.
pub fn decode(
    dec: &mut Decoder,
    m: &mut Models,
    model: &Model,
    grid_step: f64,
    max_points: u64,
    out: &mut Vec<[f32; 3]>,
) -> Result<u64, LearnedError> {
    let quant = m.quant;
    let bounds = Bounds { points: max_points, piece: model.max_points() };
    code(dec, m, &[], bounds, |p| {
        let (norm, code) = p.dequantise(grid_step, &quant);
        let pts = model.decode_voxel(&norm, &code, p.count as usize).map_err(|e| LearnedError::Model(e.to_string()))?;
        out.extend(pts);
        Ok(())
    })
}

/// What a decoded voxel may hold: points in all, and points a piece.
#[derive(Clone, Copy)]
struct Bounds {
    points: u64,
    piece: usize,
}

impl Bounds {
    /// The encoder's pieces are valid.
    const NONE: Bounds = Bounds { points: u64::MAX, piece: usize::MAX };
}

/// Spec §8.5.1, one walk for the encoder (`given` the voxel's pieces), the rate estimate and the
/// decoder (`given` empty): the number of pieces, then each piece's point count, centre delta,
/// log-scales, quaternion and code; `piece` takes each piece as coded. Returns the number of
/// pieces.
fn code<C: Coder>(
    c: &mut C,
    m: &mut Models,
    given: &[QuantPiece],
    bounds: Bounds,
    mut piece: impl FnMut(&QuantPiece) -> Result<(), LearnedError>,
) -> Result<u64, LearnedError> {
    let pieces = c.uint(&mut m.pieces, (given.len() as u64).wrapping_sub(1)).saturating_add(1);
    if pieces > bounds.points {
        return Err(LearnedError::TooManyPoints { claimed: pieces, left: bounds.points });
    }
    let mut left = bounds.points;
    let mut prev = [0, 0, m.last_z];
    let code_len = m.code.len() / CODE_CLASSES;
    for i in 0..pieces {
        let g = given.get(i as usize);
        let n = c.uint(&mut m.count, g.map_or(0, |g| g.count as u64 - 1)).saturating_add(1);
        if n > bounds.piece as u64 {
            return Err(LearnedError::PieceTooLarge { claimed: n, max: bounds.piece });
        }
        if n > left {
            return Err(LearnedError::TooManyPoints { claimed: n, left });
        }
        left -= n;
        let mut p = QuantPiece { count: n as u32, centre: [0; 3], log_scale: [0; 3], quat: [0; 3], code: Vec::new() };
        let centre = &mut m.centre[usize::from(i > 0)];
        for a in 0..3 {
            let delta = c.int(&mut centre[a], g.map_or(0, |g| g.centre[a] - prev[a]));
            p.centre[a] = prev[a].saturating_add(delta).clamp(-(1 << 40), 1 << 40);
            p.log_scale[a] = c.int(&mut m.log_scale[a], g.map_or(0, |g| g.log_scale[a])).clamp(-1 << 20, 1 << 20);
            p.quat[a] = c.int(&mut m.quat[a], g.map_or(0, |g| g.quat[a])).clamp(-1 << 20, 1 << 20);
        }
        let class = code_class(n as u32);
        p.code = c.group(|c| {
            (0..code_len)
                .map(|k| {
                    let v = g.map_or(0, |g| g.code[k]);
                    c.int(&mut m.code[k * CODE_CLASSES + class], v).clamp(-(1 << 30), 1 << 30)
                })
                .collect()
        });
        piece(&p)?;
        m.last_z = p.centre[2];
        prev = p.centre;
    }
    Ok(pieces)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cost_estimates_the_bits_and_quantisation_inverts() {
        let quant = default_quant(0.2);
        assert_eq!(quant.centre_log2, -1, "10 cm centres on a 20 cm grid");
        let mut m = Models::new(9, quant);
        let mut enc = Encoder::new();
        let mut estimate = 0.0;
        let mut seed = 1u64;
        let mut next = |r: i64| {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 33) as i64 % (2 * r + 1)) - r
        };
        for voxel in 0..200 {
            let pieces: Vec<QuantPiece> = (0..1 + voxel % 3)
                .map(|_| QuantPiece {
                    count: 8 + next(5).unsigned_abs() as u32,
                    centre: [next(5), next(5), 20 + next(3)],
                    log_scale: [next(2), next(2), next(2)],
                    quat: [next(3), next(3), next(3)],
                    code: (0..9).map(|_| next(4)).collect(),
                })
                .collect();
            estimate += cost(&mut m, &pieces);
            encode(&mut enc, &mut m, &pieces);
        }
        let actual = enc.finish().len() as f64 * 8.0;
        assert!((estimate / actual - 1.0).abs() < 0.1, "estimate {estimate} bits, coded {actual}");

        let p =
            QuantPiece { count: 9, centre: [3, -2, 40], log_scale: [-1, 0, 2], quat: [4, -3, 1], code: vec![1, -2] };
        let (norm, code) = p.dequantise(0.2, &quant);
        assert_eq!(code, vec![0.5, -1.0]);
        assert!((norm.centre[2] - 4.0).abs() < 1e-6);
        assert_eq!(QuantPiece::from_float(9, &norm, &code, 0.2, &quant), p);
    }
}
