//! Voxel modes (spec §8.2): their codes, and the encoder's rate-distortion choice between them.

use super::chunk::ChunkModels;
use super::grid::Geometry;
use super::{learned, refine};
use crate::entropy::Cost;
use crate::learned::Model;

/// Squared error of refined direct points (filter 2, spec §10.1) relative to their cells' centres,
/// for the mode decision of merged files (elsewhere it measures the refined points themselves),
/// as measured on KITTI `val` (doc/learned.md).
pub(super) const REFINED_DIRECT_ERROR: f64 = 0.78;
/// The same for filter 3, which also spreads duplicates.
pub(super) const SPREAD_DIRECT_ERROR: f64 = 0.4;

/// Voxel mode codes (spec §8.2). A new mode adds its code here, its offer to [`choose_mode`], its
/// coding to `ChunkCoder::encode` (encoder) and `ChunkDecoder::decode` (decoder), and a spec section.
pub(super) const MODE_DIRECT: u64 = 0;
pub(super) const MODE_LEARNED: u64 = 1;

/// Voxels with fewer points stay direct: the model was not trained on them and side information
/// alone costs more than direct coding.
pub(super) const LEARNED_MIN_POINTS: usize = 8;

/// Sum of squared distances from each point of `a` to its nearest point of `b` (brute force: a
/// piece holds at most the model's M points).
pub(super) fn nn_sse(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    a.iter()
        .map(|p| {
            b.iter().map(|q| (0..3).map(|k| ((p[k] - q[k]) as f64).powi(2)).sum::<f64>()).fold(f64::INFINITY, f64::min)
        })
        .sum()
}

/// Half the summed squared nearest-neighbour distances both ways between `a` and `b`, the
/// distortion a voxel pays in the mode decision (spec §8.2, informative): brute force for small
/// sets, a k-d tree for large ones.
pub(super) fn symmetric_sse(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    if a.len() * b.len() <= 1 << 14 {
        return 0.5 * (nn_sse(a, b) + nn_sse(b, a));
    }
    let one_way = |from: &[[f32; 3]], to: &[[f32; 3]]| -> f64 {
        let Ok(tree) = kiddo::ImmutableKdTree::<f32, 3>::new_from_slice(to) else { return f64::INFINITY };
        let found = tree.query_batch(from).nearest_one::<kiddo::SquaredEuclidean<f32>>().execute();
        found.iter().map(|r| r.distance as f64).sum()
    };
    0.5 * (one_way(a, b) + one_way(b, a))
}

/// The learned mode's offer for one voxel: its pieces, their coded parameters, and cost J.
pub(super) struct LearnedOffer {
    pub(super) pieces: Vec<learned::AnalysedPiece>,
    pub(super) quant: Vec<learned::QuantPiece>,
    pub(super) cost: f64,
}

/// Closed loop: what the decoder would reconstruct in learned mode, its bits (estimated from the
/// chunk's contexts, as the direct offer's are) and its distortion, as J = D + lambda R.
pub(super) fn learned_offer(
    model: &Model,
    m: &mut ChunkModels,
    voxel_points: &[[f32; 3]],
    geometry: &Geometry,
    lambda: f64,
) -> Option<LearnedOffer> {
    let lm = m.learned.as_mut()?;
    let pieces = learned::analyse(model, voxel_points, geometry.voxel_size(), geometry.step, &lm.quant())?;
    let quant: Vec<learned::QuantPiece> = pieces.iter().map(|p| p.quant.clone()).collect();
    let bits = learned::cost(lm, &quant) + Cost::of(|c| m.mode.code(c, MODE_LEARNED));
    // Symmetric distortion, each direction weighted by half (D1 takes the worse of the two),
    // piece by piece: a voxel may hold thousands of points, a piece at most M.
    let d: f64 = pieces
        .iter()
        .map(|p| {
            let original: Vec<[f32; 3]> = p.indices.iter().map(|&i| voxel_points[i]).collect();
            0.5 * (nn_sse(&original, &p.decoded) + nn_sse(&p.decoded, &original))
        })
        .sum();
    Some(LearnedOffer { pieces, quant, cost: d + lambda * bits })
}

/// The direct mode's side of a voxel's decision: its rate and distortion.
pub(super) struct DirectOffer {
    /// Bits, the mode code's included.
    pub(super) bits: f64,
    /// Summed squared error (spec §8.2, informative).
    pub(super) sse: f64,
}

/// The encoder's mode decision for one voxel (spec §8.2, informative): the mode of lower
/// J = D + λ R, `local` the voxel's input points in its frame, `direct` what direct coding would
/// cost. `Some` when the learned offer wins (then it is coded), `None` for direct.
pub(super) fn choose_mode(
    model: &Model,
    m: &mut ChunkModels,
    local: &[[f32; 3]],
    direct: DirectOffer,
    geometry: &Geometry,
    lambda: f64,
) -> Option<LearnedOffer> {
    let j_direct = direct.sse + lambda * direct.bits;
    learned_offer(model, m, local, geometry, lambda).filter(|o| o.cost < j_direct)
}

/// The direct mode's distortion for a voxel without refined positions to compare: the exact
/// quantisation error, `errors` each input point's squared distance to its cell's centre, `cells`
/// their in-voxel keys (a cell's points adjacent). With merged cells both directions, as for the
/// learned offer: also each cell's point to its nearest input point. A refined voxel will be
/// closer than its cells' centres (spec §10.1), but in a merged file the density table that gives
/// its cells their points back is not known yet: `refined` scales by the typical gain.
pub(super) fn quantisation_sse(errors: &[f64], cells: &[u64], merged: bool, refined: Option<&refine::Filter>) -> f64 {
    let d: f64 = if merged {
        let to_cells: f64 = errors.iter().sum();
        let mut from_cells = 0.0;
        let mut k = 0;
        while k < errors.len() {
            let key = cells[k];
            let mut nearest = f64::INFINITY;
            while k < errors.len() && cells[k] == key {
                nearest = nearest.min(errors[k]);
                k += 1;
            }
            from_cells += nearest;
        }
        0.5 * (to_cells + from_cells)
    } else {
        errors.iter().sum()
    };
    let gain = match refined {
        Some(f) if f.spreads() => SPREAD_DIRECT_ERROR,
        Some(_) => REFINED_DIRECT_ERROR,
        None => 1.0,
    };
    d * gain
}
