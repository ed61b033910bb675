//! The paper's experimental protocol as this project runs it: the voxel and piece rule that
//! gives the paper's compression ratio, training on `kitti/train` pieces, and evaluation of a
//! network on `kitti/val` with the five Table 1 metrics per voxel and the whole-sweep MSE.
//!
//! **Ratio.** The paper's "compression ratio" is counted as code numbers over input numbers
//! per sweep: l x (codes per sweep) / (3 x points). 3.19 % at l = 18 means ~188 points per code.
//! **Voxel/piece rule that reaches it.** 3 x 3 x 10 m voxels (grid anchored at the sweep's
//! bounding-box minimum), one code per non-empty voxel, no split. One code per voxel gives, at
//! l = 18 (`pct-paper voxels`): 1 x 1 x 10 m 12.8 % on `train` and 14.9 % on `val`, 2 x 2 x 10 m
//! 5.2 / 6.0 %, 3 x 3 x 10 m 3.09 / 3.42 % (~190 points per voxel). The paper says 1 x 1 x 10 m,
//! which cannot give 3.19 % with one code per voxel on these sweeps; 3 x 3 x 10 m is the rule here
//! that matches the ratio (each run reports the ratio it measured).
//! The normalization (centre, and with Norm the scale and rotation: 3 + 7 numbers per voxel) is
//! not counted, as the paper's 3.19 % implies; `Ratio::with_normalization` gives the ratio with it.
//! **Lossy choices.** The decoder emits at most M = [`DECODER_POINTS`] points: a voxel of n <= M
//! points is encoded whole and decodes to n points; a voxel of n > M points is encoded from a
//! seeded uniform subsample of M of its points and decodes to M points (one code cannot give
//! more points at this decoder size). Mean, Variance, MSE and CD compare the decoded points with
//! *all* n original points; EMD, which needs equal sizes, matches them with the encoder's input.

use super::encoders::{EncoderKind, Net};
use super::metrics::{piece_metrics, PieceMetrics};
use crate::data::{read_sweep, sweep_files, training_piece, Piece};
use crate::model::{chamfer, HostBatch};
use crate::train::{augment, epoch_batches};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::Device;
use pct::learned::format::{Aggregation, DecoderKind, ModelConfig};
use pct::learned::SplitMix64;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// The voxel that gives the paper's ratio (see the module documentation).
pub const PAPER_VOXEL: [f64; 3] = [3.0, 3.0, 10.0];
/// Points the decoder emits; voxels with more are encoded from a subsample of this many.
pub const DECODER_POINTS: usize = 128;
/// Salt of the subsample of large voxels (fixed, so every model sees the same encoder inputs).
const SUBSAMPLE_SEED: u64 = 0x5045_5250_4150_4552;

/// One voxel of a sweep: all its points and the encoder's input, both relative to `min`.
pub struct PaperVoxel {
    pub min: [f64; 3],
    pub points: Vec<[f32; 3]>,
    /// The points themselves when there are at most M, else a seeded subsample of M of them.
    pub input: Vec<[f32; 3]>,
}

/// A sweep cut by the paper rule.
pub struct PaperSweep {
    pub positions: Vec<[f64; 3]>,
    pub voxels: Vec<PaperVoxel>,
}

/// `m` of `points` chosen uniformly without replacement (seeded), in their input order.
pub fn subsample<T: Copy>(points: &[T], m: usize, seed: u64) -> Vec<T> {
    if points.len() <= m {
        return points.to_vec();
    }
    let mut rng = SplitMix64(seed);
    let mut idx: Vec<usize> = (0..points.len()).collect();
    for i in 0..m {
        let j = i + rng.below(points.len() - i);
        idx.swap(i, j);
    }
    idx.truncate(m);
    idx.sort_unstable();
    idx.into_iter().map(|i| points[i]).collect()
}

/// Cuts `positions` into `voxel`-metre voxels (anchored at the bounding-box minimum), voxels in
/// (x, y, z) index order, each with its encoder input of at most `max_points` points.
pub fn cut_sweep(positions: Vec<[f64; 3]>, voxel: [f64; 3], max_points: usize) -> PaperSweep {
    let Some(lo) = positions.iter().copied().reduce(|a, b| std::array::from_fn(|k| a[k].min(b[k]))) else {
        return PaperSweep { positions, voxels: Vec::new() };
    };
    let mut cells: BTreeMap<[i64; 3], Vec<usize>> = BTreeMap::new();
    for (i, p) in positions.iter().enumerate() {
        cells.entry(std::array::from_fn(|k| ((p[k] - lo[k]) / voxel[k]).floor() as i64)).or_default().push(i);
    }
    let voxels = cells
        .into_iter()
        .enumerate()
        .map(|(vi, (key, members))| {
            let min: [f64; 3] = std::array::from_fn(|k| lo[k] + key[k] as f64 * voxel[k]);
            let points: Vec<[f32; 3]> =
                members.iter().map(|&i| std::array::from_fn(|k| (positions[i][k] - min[k]) as f32)).collect();
            let seed = SUBSAMPLE_SEED ^ (vi as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            let input = subsample(&points, max_points, seed);
            PaperVoxel { min, points, input }
        })
        .collect();
    PaperSweep { positions, voxels }
}

/// The first `count` sweeps of `dir`, cut by the paper rule.
pub fn load_sweeps(dir: &Path, count: usize) -> Result<Vec<PaperSweep>, String> {
    let mut out = Vec::new();
    for path in sweep_files(dir)?.into_iter().take(count) {
        out.push(cut_sweep(read_sweep(&path)?, PAPER_VOXEL, DECODER_POINTS));
    }
    Ok(out)
}

/// Training pieces: every voxel's encoder input with at least `min_points` points, centred, with
/// its graph.
pub fn training_pieces(sweeps: &[PaperSweep], min_points: usize, k_max: usize) -> Vec<Piece> {
    sweeps
        .iter()
        .flat_map(|s| &s.voxels)
        .filter(|v| v.input.len() >= min_points)
        .map(|v| training_piece(&v.input, k_max))
        .collect()
}

/// A Table 1 row's switches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Switches {
    pub inception: bool,
    pub mean_agg: bool,
    pub norm: bool,
    pub folding: bool,
}

/// The seven rows of Table 1, in the paper's order (cumulative as the paper's table combines them).
pub const TABLE1_ROWS: [Switches; 7] = [
    Switches { inception: false, mean_agg: false, norm: false, folding: false },
    Switches { inception: true, mean_agg: false, norm: false, folding: false },
    Switches { inception: true, mean_agg: false, norm: false, folding: true },
    Switches { inception: true, mean_agg: true, norm: false, folding: false },
    Switches { inception: true, mean_agg: true, norm: false, folding: true },
    Switches { inception: true, mean_agg: true, norm: true, folding: false },
    Switches { inception: true, mean_agg: true, norm: true, folding: true },
];

/// The paper's Table 1 numbers (EMD, CD, Mean, Variance, MSE), row by row.
pub const TABLE1_PAPER: [[f64; 5]; 7] = [
    [2.947e1, 2.689e-2, 4.531e-2, 1.832e-3, 3.933e-3],
    [2.552e1, 2.342e-2, 4.220e-2, 1.842e-3, 3.668e-3],
    [2.707e1, 2.489e-2, 4.354e-2, 1.930e-3, 3.871e-3],
    [2.429e1, 2.296e-2, 4.164e-2, 1.716e-3, 3.489e-3],
    [2.606e1, 2.464e-2, 4.321e-2, 1.792e-3, 3.699e-3],
    [2.237e1, 1.88e-2, 3.982e-2, 1.706e-3, 3.335e-3],
    [2.328e1, 1.936e-2, 4.051e-2, 1.784e-3, 3.468e-3],
];

impl Switches {
    /// The row's label from its checkmarks: "Inception+Mean-Agg+Norm / FC".
    pub fn label(&self) -> String {
        let mut enc: Vec<&str> = Vec::new();
        for (on, name) in [(self.inception, "Inception"), (self.mean_agg, "Mean-Agg"), (self.norm, "Norm")] {
            if on {
                enc.push(name);
            }
        }
        let enc = if enc.is_empty() { "-".to_string() } else { enc.join("+") };
        format!("{enc} / {}", if self.folding { "FoldingNet" } else { "FC" })
    }

    /// The model configuration of this row at code length `l` (the project's GIN sizes). The
    /// FoldingNet decoder is given width 128 instead of the project's 256: it runs its MLP once
    /// per output point, so at 256 it costs ~50x the FC decoder per step, which the CPU budget
    /// here cannot pay for three rows and three seeds (a handicap of this reproduction, said in
    /// `doc/paper/README.md`).
    pub fn config(&self, l: usize) -> ModelConfig {
        ModelConfig {
            code_len: l,
            hidden: 32,
            layers: 3,
            norm_hidden: if self.norm { 32 } else { 0 },
            dec_hidden: if self.folding { [FOLDING_WIDTH, 512] } else { [256, 512] },
            decoder_points: DECODER_POINTS,
            k_set: if self.inception { vec![1, 4, 8, 16] } else { vec![1] },
            aggregation: if self.mean_agg { Aggregation::Mean } else { Aggregation::Max },
            normalization: self.norm,
            decoder: if self.folding { DecoderKind::FoldingNet } else { DecoderKind::FullyConnected },
            count_input: true,
        }
    }
}

/// FoldingNet's MLP width in Table 1 (see [`Switches::config`]).
pub const FOLDING_WIDTH: usize = 128;

/// The paper's best row (all three encoder parts, FC): PCT-GIN in Fig. 4.
pub const BEST_ROW: Switches = TABLE1_ROWS[5];

/// The training budget, the same for every row and method.
#[derive(Debug, Clone, Copy)]
pub struct Budget {
    pub steps: u64,
    /// Padded points per batch.
    pub batch_points: usize,
    pub lr: f64,
}

/// What a training run did.
#[derive(Debug, Clone, Copy)]
pub struct TrainStats {
    pub seconds: f64,
    pub final_loss: f64,
    pub params: usize,
}

/// Trains `kind` with `config` on `pieces` for `budget` (Adam, cosine decay to 10 %, batches
/// grouped by size, rotation about z and mirror augmentation: the recipe of `pct-train`).
pub fn train_net(
    kind: EncoderKind,
    config: &ModelConfig,
    pieces: &[Piece],
    budget: Budget,
    seed: u64,
) -> Result<(Net, TrainStats), String> {
    if pieces.is_empty() {
        return Err("no training pieces".into());
    }
    let device = Device::flex().autodiff();
    let mut net = Net::new(kind, config, seed, &device);
    let params = net.num_params();
    let mut optim = AdamConfig::new().init();
    let mut rng = SplitMix64(seed ^ 0x5041_5045_525f_5452);
    let mut batches = epoch_batches(pieces, budget.batch_points, &mut rng).into_iter();
    let started = Instant::now();
    let mut window = Vec::new();
    for step in 0..budget.steps {
        let members = match batches.next() {
            Some(b) => b,
            None => {
                batches = epoch_batches(pieces, budget.batch_points, &mut rng).into_iter();
                batches.next().ok_or("no batches")?
            }
        };
        let augmented: Vec<Vec<[f32; 3]>> = members.iter().map(|&i| augment(&pieces[i].points, &mut rng)).collect();
        let views: Vec<_> = members.iter().zip(&augmented).map(|(&i, p)| (p.as_slice(), &pieces[i].graph)).collect();
        let batch = HostBatch::new(&views, config.k_max());
        let total: usize = batch.counts.iter().sum();
        let recon = net.forward(config, &batch, &device);
        let (cd_sum, _) = chamfer(&batch, recon, &device);
        let loss = cd_sum.div_scalar(total as f32);
        window.push(loss.clone().into_scalar::<f32>() as f64);
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        let frac = step as f64 / budget.steps.max(1) as f64;
        let lr = budget.lr * (0.1 + 0.45 * (1.0 + (std::f64::consts::PI * frac).cos()));
        net = optim.step(lr, net, grads);
    }
    let tail = &window[window.len().saturating_sub(20)..];
    let final_loss = tail.iter().sum::<f64>() / tail.len().max(1) as f64;
    Ok((net.valid(), TrainStats { seconds: started.elapsed().as_secs_f64(), final_loss, params }))
}

/// Code numbers and input numbers of an evaluation, for the ratio.
#[derive(Debug, Clone, Copy, Default)]
pub struct Ratio {
    pub code_numbers: f64,
    pub input_numbers: f64,
    pub codes: f64,
}

impl Ratio {
    pub fn value(&self) -> f64 {
        self.code_numbers / self.input_numbers.max(1.0)
    }
    /// The ratio if each code also carried `extra` numbers (the centre: 3; with Norm, 10).
    pub fn with_normalization(&self, extra: usize) -> f64 {
        (self.code_numbers + extra as f64 * self.codes) / self.input_numbers.max(1.0)
    }
}

/// A learned network's result on the evaluation sweeps.
#[derive(Debug, Clone)]
pub struct LearnedEval {
    /// Means over all voxels of all sweeps (each voxel counts once, as the paper's per-voxel metrics).
    pub piece: PieceMetrics,
    /// Whole-sweep MSE original -> reconstruction, one per sweep (m^2).
    pub sweep_mse: Vec<f64>,
    pub ratio: Ratio,
}

/// Encodes and decodes every voxel of `sweeps` with `net` (an inference-mode network) and
/// measures the result.
pub fn evaluate_net(net: &Net, config: &ModelConfig, sweeps: &[PaperSweep], batch_points: usize) -> LearnedEval {
    let device = Device::flex();
    let mut sums = [0f64; 5];
    let mut voxels = 0usize;
    let mut sweep_mse = Vec::new();
    let mut ratio = Ratio::default();
    let m = config.decoder_points;
    for sweep in sweeps {
        let pieces: Vec<Piece> = sweep.voxels.iter().map(|v| training_piece(&v.input, config.k_max())).collect();
        // Batches of similar sizes, as in training.
        let mut order: Vec<usize> = (0..pieces.len()).collect();
        order.sort_by_key(|&i| pieces[i].points.len());
        let mut recon: Vec<Vec<[f32; 3]>> = vec![Vec::new(); pieces.len()];
        let mut start = 0;
        while start < order.len() {
            let np = pieces[order[start]].points.len().max(1);
            let mut end = start + 1;
            while end < order.len() && (end - start + 1) * pieces[order[end]].points.len() <= batch_points.max(np) {
                end += 1;
            }
            let members = &order[start..end];
            let views: Vec<_> = members.iter().map(|&i| (pieces[i].points.as_slice(), &pieces[i].graph)).collect();
            let batch = HostBatch::new(&views, config.k_max());
            let out: Vec<f32> = net.forward(config, &batch, &device).into_data().try_into_vec().unwrap_or_default();
            for (slot, &i) in members.iter().enumerate() {
                let n = pieces[i].points.len();
                recon[i] = (0..n.min(m)).map(|j| std::array::from_fn(|k| out[(slot * m + j) * 3 + k])).collect();
            }
            start = end;
        }
        let mut original = Vec::with_capacity(sweep.positions.len());
        let mut rec_all = Vec::with_capacity(sweep.positions.len());
        for (v, rec) in sweep.voxels.iter().zip(&recon) {
            // Back from the centred frame of the encoder's input to the voxel frame.
            let n = v.input.len().max(1) as f64;
            let c: [f32; 3] = std::array::from_fn(|k| (v.input.iter().map(|p| p[k] as f64).sum::<f64>() / n) as f32);
            let rec_local: Vec<[f32; 3]> = rec.iter().map(|q| std::array::from_fn(|k| q[k] + c[k])).collect();
            if let Some(pm) = piece_metrics(&v.points, &v.input, &rec_local) {
                for (s, x) in sums.iter_mut().zip(pm.values()) {
                    *s += x;
                }
                voxels += 1;
            }
            original.extend(v.points.iter().map(|p| std::array::from_fn(|k| v.min[k] + p[k] as f64)));
            rec_all.extend(rec_local.iter().map(|p| std::array::from_fn(|k| v.min[k] + p[k] as f64)));
        }
        sweep_mse.push(pct::metrics::distortion(&original, &rec_all).mse_orig_to_rec);
        ratio.code_numbers += (config.code_len * sweep.voxels.len()) as f64;
        ratio.codes += sweep.voxels.len() as f64;
        ratio.input_numbers += 3.0 * sweep.positions.len() as f64;
    }
    let piece = PieceMetrics::from_values(sums.map(|s| s / voxels.max(1) as f64));
    LearnedEval { piece, sweep_mse, ratio }
}

/// Mean and sample standard deviation (0 for a single value).
pub fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / n;
    if v.len() < 2 {
        return (mean, 0.0);
    }
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn synthetic(n: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut rng = SplitMix64(seed);
        (0..n).map(|_| [6.0 * rng.next_f32() as f64, 4.0 * rng.next_f32() as f64, rng.next_f32() as f64]).collect()
    }

    #[test]
    fn cut_sweep_keeps_every_point_and_caps_the_input() {
        let pos = synthetic(3000, 1);
        let s = cut_sweep(pos.clone(), PAPER_VOXEL, 128);
        assert_eq!(s.voxels.len(), 4); // 2 x 2 columns of 3 x 3 m
        assert_eq!(s.voxels.iter().map(|v| v.points.len()).sum::<usize>(), 3000);
        for v in &s.voxels {
            assert_eq!(v.input.len(), v.points.len().min(128));
            // The input is a subset of the voxel's points, all inside the voxel.
            assert!(v.input.iter().all(|p| v.points.contains(p)));
            assert!(v.points.iter().all(|p| (0..3).all(|k| p[k] >= 0.0 && (p[k] as f64) <= PAPER_VOXEL[k])));
        }
        // Deterministic.
        let again = cut_sweep(pos, PAPER_VOXEL, 128);
        assert!(s.voxels.iter().zip(&again.voxels).all(|(a, b)| a.input == b.input));
        let sub = subsample(&(0..10).collect::<Vec<_>>(), 4, 9);
        assert_eq!(sub.len(), 4);
        assert!(sub.windows(2).all(|w| w[0] < w[1]));
    }

    /// A smoke test of the whole protocol: a few steps of each encoder on a tiny synthetic set,
    /// evaluated; it checks shapes, counts and finiteness, not quality (no real model is trained).
    #[test]
    fn every_encoder_trains_and_evaluates_on_a_tiny_set() {
        let sweeps = vec![cut_sweep(synthetic(900, 2), PAPER_VOXEL, 128)];
        let budget = Budget { steps: 2, batch_points: 512, lr: 1e-3 };
        for (kind, row) in [
            (EncoderKind::Gin, TABLE1_ROWS[0]),
            (EncoderKind::Gin, TABLE1_ROWS[6]),
            (EncoderKind::PointNet, BEST_ROW),
            (EncoderKind::Dgcnn, BEST_ROW),
        ] {
            let config = row.config(9);
            let pieces = training_pieces(&sweeps, 8, config.k_max());
            let (net, stats) = train_net(kind, &config, &pieces, budget, 1).expect("train");
            assert!(stats.final_loss.is_finite() && stats.params > 0);
            let e = evaluate_net(&net, &config, &sweeps, 512);
            assert!(e.piece.values().iter().all(|v| v.is_finite() && *v > 0.0), "{kind:?}: {:?}", e.piece);
            assert_eq!(e.sweep_mse.len(), 1);
            assert!((e.ratio.value() - 9.0 * sweeps[0].voxels.len() as f64 / 2700.0).abs() < 1e-12);
        }
    }
}
