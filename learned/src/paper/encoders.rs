//! The learned voxel encoders of the paper's Fig. 4, all behind the same FC decoder:
//! PCT-GIN (the project's [`PctModel`], any Table 1 switch), PointNet (a shared point-wise MLP
//! and a max over points, the autoencoder of [Achlioptas et al. 2018]) and DGCNN (EdgeConv
//! layers on a kNN graph recomputed in feature space [Wang et al. 2019], then a max over
//! points). PointNet and DGCNN are given GIN's sizes (width 32, three layers, code length l)
//! and no normalization networks, so the comparison is of the encoder only.

use crate::model::{HostBatch, Lin, PctModel};
use burn::module::{Module, Param, ParamId};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Int, Tensor, TensorData};
use pct::learned::format::{ModelConfig, ModelFile};
use pct::learned::SplitMix64;

/// Which encoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EncoderKind {
    Gin,
    PointNet,
    Dgcnn,
}

impl EncoderKind {
    pub fn name(self) -> &'static str {
        match self {
            EncoderKind::Gin => "PCT-GIN",
            EncoderKind::PointNet => "PointNet",
            EncoderKind::Dgcnn => "DGCNN",
        }
    }
}

/// Neighbours per point in DGCNN's EdgeConv layers (its paper uses 20; 16 is GIN's largest K).
pub const DGCNN_K: usize = 16;

/// PointNet or DGCNN encoder plus the FC decoder of [`PctModel`] (`[code, n / M] -> d1 -> d2 -> 3M`).
#[derive(Module, Debug)]
pub struct PointSetAe {
    /// PointNet: three point-wise layers. DGCNN: two EdgeConv layers (weights `[2 d_in, h]` on
    /// `[x_i, x_j - x_i]`) and the point-wise output layer on their concatenation.
    pub enc: Vec<Lin>,
    pub dec: Vec<Lin>,
}

/// A network of Fig. 4 with its configuration (the decoder's sizes are `config`'s for all).
#[derive(Module, Debug)]
pub enum Net {
    Gin(PctModel),
    PointNet(PointSetAe),
    Dgcnn(PointSetAe),
}

fn random_lin(rng: &mut SplitMix64, d_in: usize, d_out: usize, device: &Device) -> Lin {
    // Uniform in +-1/sqrt(d_in), as `ModelFile::random` initialises GIN.
    let bound = 1.0 / (d_in as f32).sqrt();
    let mut draw = |n: usize| -> Vec<f32> { (0..n).map(|_| (rng.next_f32() * 2.0 - 1.0) * bound).collect() };
    let w = Tensor::<2>::from_data(TensorData::new(draw(d_in * d_out), [d_in, d_out]), device);
    let b = Tensor::<1>::from_data(TensorData::new(draw(d_out), [d_out]), device);
    Lin {
        w: Param::initialized(ParamId::new(), w).set_require_grad(true),
        b: Param::initialized(ParamId::new(), b).set_require_grad(true),
    }
}

impl Net {
    /// A freshly initialised network (deterministic in `seed`).
    pub fn new(kind: EncoderKind, config: &ModelConfig, seed: u64, device: &Device) -> Net {
        if kind == EncoderKind::Gin {
            return Net::Gin(PctModel::from_file(&ModelFile::random(config.clone(), seed), device));
        }
        let mut rng = SplitMix64(seed ^ 0x5054_4e45_545f_4447);
        let (h, l) = (config.hidden, config.code_len);
        let enc = match kind {
            EncoderKind::PointNet => {
                vec![
                    random_lin(&mut rng, 3, h, device),
                    random_lin(&mut rng, h, h, device),
                    random_lin(&mut rng, h, l, device),
                ]
            }
            _ => vec![
                random_lin(&mut rng, 6, h, device),
                random_lin(&mut rng, 2 * h, h, device),
                random_lin(&mut rng, 2 * h, l, device),
            ],
        };
        let [d1, d2] = config.dec_hidden;
        let m = config.decoder_points;
        let dec = vec![
            random_lin(&mut rng, l + 1, d1, device),
            random_lin(&mut rng, d1, d2, device),
            random_lin(&mut rng, d2, 3 * m, device),
        ];
        let ae = PointSetAe { enc, dec };
        if kind == EncoderKind::PointNet {
            Net::PointNet(ae)
        } else {
            Net::Dgcnn(ae)
        }
    }

    /// Decoded points `[b, M, 3]` in the centred frame of each piece.
    pub fn forward(&self, config: &ModelConfig, batch: &HostBatch, device: &Device) -> Tensor<3> {
        match self {
            Net::Gin(m) => m.forward(config, batch, device).recon,
            Net::PointNet(ae) => ae.decode(config, ae.pointnet_code(batch, device), batch, device),
            Net::Dgcnn(ae) => ae.decode(config, ae.dgcnn_code(batch, device), batch, device),
        }
    }

    /// Parameters, for reports.
    pub fn num_params(&self) -> usize {
        match self {
            Net::Gin(m) => m.num_params(),
            Net::PointNet(ae) | Net::Dgcnn(ae) => ae.num_params(),
        }
    }
}

/// `[b, np, 1]`: 1 on real points, 0 on padding.
fn point_mask(batch: &HostBatch, device: &Device) -> Tensor<3> {
    let mut m = vec![0f32; batch.b * batch.np];
    for (v, &n) in batch.counts.iter().enumerate() {
        m[v * batch.np..v * batch.np + n].fill(1.0);
    }
    Tensor::from_data(TensorData::new(m, [batch.b, batch.np, 1]), device)
}

/// Max over each piece's real points of `x` (`[rows, d]`) -> `[b, d]`.
fn max_over_points(x: Tensor<2>, batch: &HostBatch, device: &Device) -> Tensor<2> {
    let d = x.dims()[1];
    let pm = point_mask(batch, device);
    (x.reshape([batch.b, batch.np, d]) + pm.sub_scalar(1.0).mul_scalar(1e9)).max_dim(1).reshape([batch.b, d])
}

/// One EdgeConv layer: `max_j relu([x_i, x_j - x_i] W + b)` over the `k` neighbour slots of
/// each row (`idx` `[rows * k]` flattened rows, `mask` `[rows, k, 1]`). Written as
/// `x_i (W_a - W_b) + x_j W_b`, so W is applied once per point.
fn edge_conv(lin: &Lin, x: Tensor<2>, idx: Tensor<1, Int>, mask: Tensor<3>, k: usize) -> Tensor<2> {
    let [rows, d] = x.dims();
    let w = lin.w.val();
    let h = w.dims()[1];
    let (wa, wb) = (w.clone().narrow(0, 0, d), w.narrow(0, d, d));
    let centre = x.clone().matmul(wa - wb.clone()) + lin.b.val().reshape([1, h]);
    let pj = x.matmul(wb).select(0, idx).reshape([rows, k, h]);
    // ReLU outputs are >= 0, so zeroing masked slots leaves the max over real ones.
    (relu(pj + centre.reshape([rows, 1, h])) * mask).max_dim(1).reshape([rows, h])
}

impl PointSetAe {
    fn pointnet_code(&self, batch: &HostBatch, device: &Device) -> Tensor<2> {
        let x = Tensor::<2>::from_data(TensorData::new(batch.points.clone(), [batch.b * batch.np, 3]), device);
        let x = relu(self.enc[0].forward(x));
        let x = relu(self.enc[1].forward(x));
        max_over_points(self.enc[2].forward(x), batch, device)
    }

    fn dgcnn_code(&self, batch: &HostBatch, device: &Device) -> Tensor<2> {
        let (b, np, kmax) = (batch.b, batch.np, batch.k_max);
        let rows = b * np;
        let x = Tensor::<2>::from_data(TensorData::new(batch.points.clone(), [rows, 3]), device);
        // Layer 1: the kNN graph of the coordinates (the batch's precomputed graph).
        let idx = Tensor::<1, Int>::from_data(TensorData::new(batch.idx.clone(), [rows * kmax]), device);
        let mask = Tensor::<3>::from_data(TensorData::new(batch.edge_mask.clone(), [rows, kmax, 1]), device);
        let x1 = edge_conv(&self.enc[0], x, idx, mask, kmax);
        // Layer 2: kNN in layer 1's feature space (DGCNN's dynamic graph), self and padding excluded.
        let k = DGCNN_K.min(np.saturating_sub(1)).max(1);
        let h = x1.dims()[1];
        let f = x1.clone().detach().reshape([b, np, h]);
        let sq = (f.clone() * f.clone()).sum_dim(2); // [b, np, 1]
        let d2 = sq.clone() + sq.reshape([b, 1, np]) - f.clone().matmul(f.swap_dims(1, 2)).mul_scalar(2.0);
        let mut excluded = vec![0f32; b * np * np];
        for (v, &n) in batch.counts.iter().enumerate() {
            for i in 0..np {
                for j in 0..np {
                    if i == j || j >= n {
                        excluded[(v * np + i) * np + j] = 1e9;
                    }
                }
            }
        }
        let excluded = Tensor::<3>::from_data(TensorData::new(excluded, [b, np, np]), device);
        let (neg, nidx) = (d2 + excluded).neg().topk_with_indices(k, 2);
        let offsets: Vec<i64> = (0..b).map(|v| (v * np) as i64).collect();
        let offsets = Tensor::<3, Int>::from_data(TensorData::new(offsets, [b, 1, 1]), device);
        let nidx = (nidx + offsets).reshape([rows * k]);
        let pm = point_mask(batch, device).reshape([rows, 1, 1]);
        let emask = neg.greater_elem(-1e8).float().reshape([rows, k, 1]) * pm;
        let x2 = edge_conv(&self.enc[1], x1.clone(), nidx, emask, k);
        let x3 = self.enc[2].forward(Tensor::cat(vec![x1, x2], 1));
        max_over_points(x3, batch, device)
    }

    fn decode(&self, config: &ModelConfig, code: Tensor<2>, batch: &HostBatch, device: &Device) -> Tensor<3> {
        let m = config.decoder_points;
        let f: Vec<f32> = batch.counts.iter().map(|&n| n as f32 / m as f32).collect();
        let input = Tensor::cat(vec![code, Tensor::from_data(TensorData::new(f, [batch.b, 1]), device)], 1);
        let y = relu(self.dec[0].forward(input));
        let y = relu(self.dec[1].forward(y));
        self.dec[2].forward(y).reshape([batch.b, m, 3])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::paper::protocol::BEST_ROW;
    use pct::learned::graph::knn;

    fn voxel(n: usize, rng: &mut SplitMix64) -> Vec<[f32; 3]> {
        (0..n).map(|_| [rng.next_f32() - 0.5, rng.next_f32() - 0.5, 0.3 * rng.next_f32()]).collect()
    }

    fn decode(net: &Net, config: &ModelConfig, voxels: &[Vec<[f32; 3]>], device: &Device) -> Vec<f32> {
        let graphs: Vec<_> = voxels.iter().map(|p| knn(p, config.k_max())).collect();
        let views: Vec<_> = voxels.iter().zip(&graphs).map(|(p, g)| (p.as_slice(), g)).collect();
        let batch = HostBatch::new(&views, config.k_max());
        net.forward(config, &batch, device).into_data().try_into_vec().expect("recon")
    }

    /// A piece decodes to the same points alone, padded beside a larger piece, and with its
    /// points in another order: padding and order must not leak into the code.
    #[test]
    fn codes_ignore_padding_and_point_order() {
        let device = Device::flex();
        let config = BEST_ROW.config(9);
        let m = config.decoder_points;
        let mut rng = SplitMix64(21);
        let small = voxel(12, &mut rng);
        let big = voxel(40, &mut rng);
        let mut shuffled = small.clone();
        shuffled.reverse();
        shuffled.swap(0, 5);
        for kind in [EncoderKind::Gin, EncoderKind::PointNet, EncoderKind::Dgcnn] {
            let net = Net::new(kind, &config, 3, &device);
            let alone = decode(&net, &config, std::slice::from_ref(&small), &device);
            let padded = decode(&net, &config, &[big.clone(), small.clone()], &device);
            let reordered = decode(&net, &config, std::slice::from_ref(&shuffled), &device);
            let scale = alone.iter().fold(0f32, |a, v| a.max(v.abs())).max(1e-6);
            for (what, other) in [("padded", &padded[3 * m..6 * m]), ("reordered", &reordered[..])] {
                let worst = alone.iter().zip(other).fold(0f32, |a, (x, y)| a.max((x - y).abs()));
                assert!(worst <= 1e-4 * scale, "{kind:?} {what}: differs by {worst} (scale {scale})");
            }
        }
    }
}
