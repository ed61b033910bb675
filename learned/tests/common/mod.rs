//! What the burn-side tests share: a small model configuration, random voxels, and the
//! lean-versus-burn comparison with its tolerance.
#![allow(dead_code)] // each test binary uses its own subset

use pct::learned::format::{Aggregation, DecoderKind, ModelConfig};
use pct::learned::SplitMix64;

/// The paper's architecture, narrowed so that tests run in milliseconds.
pub fn small_config(
    k_set: Vec<usize>,
    aggregation: Aggregation,
    normalization: bool,
    decoder: DecoderKind,
) -> ModelConfig {
    ModelConfig {
        code_len: 9,
        hidden: 8,
        layers: 3,
        norm_hidden: if normalization { 8 } else { 0 },
        dec_hidden: [16, 12],
        decoder_points: 24,
        k_set,
        aggregation,
        normalization,
        decoder,
        count_input: true,
    }
}

/// `n` random points in a 0.8 x 0.6 x 2 m box.
pub fn voxel(n: usize, rng: &mut SplitMix64) -> Vec<[f32; 3]> {
    (0..n).map(|_| [rng.next_f32() * 0.8, rng.next_f32() * 0.6, rng.next_f32() * 2.0]).collect()
}

/// The points minus their (f64) centroid, as the normalisation's centring does.
pub fn centred(p: &[[f32; 3]]) -> Vec<[f32; 3]> {
    let n = p.len() as f64;
    let c: [f32; 3] = std::array::from_fn(|k| (p.iter().map(|v| v[k] as f64).sum::<f64>() / n) as f32);
    p.iter().map(|v| [v[0] - c[0], v[1] - c[1], v[2] - c[2]]).collect()
}

/// Asserts `a` and `b` agree to 1e-4 of the larger magnitude (f32 sums in a different order).
pub fn close(what: &str, a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let scale = a.iter().chain(b).fold(1e-3f32, |m, v| m.max(v.abs()));
    let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
    assert!(worst <= 1e-4 * scale, "{what}: max difference {worst} (scale {scale})\na {a:?}\nb {b:?}");
}
