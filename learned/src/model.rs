//! The burn model: the same architecture as `pct::learned`'s lean path, batched over padded
//! voxels, differentiable for training. Tensor names, order and layouts are those of the model
//! file (`pct::learned::format::expected_tensors`), so export is a straight copy.

use burn::module::{Module, Param, ParamId};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Int, Tensor, TensorData};
use pct::learned::format::{self, Aggregation, DecoderKind, ModelConfig, ModelFile, NamedTensor};
use pct::learned::{folding_grid, LOG_SCALE_RANGE, QUAT_EPS};

/// A linear layer `y = x W + b` with W `[d_in, d_out]`.
#[derive(Module, Debug)]
pub struct Lin {
    pub w: Param<Tensor<2>>,
    pub b: Param<Tensor<1>>,
}

impl Lin {
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let d_out = self.b.val().dims()[0];
        x.matmul(self.w.val()) + self.b.val().reshape([1, d_out])
    }
}

/// One graph inception layer: h's point-wise weight, edge-weight weight and bias, and g.
#[derive(Module, Debug)]
pub struct Gin {
    pub hw: Param<Tensor<2>>,
    pub ha: Param<Tensor<1>>,
    pub hb: Param<Tensor<1>>,
    pub g: Lin,
}

/// The whole model. `norm` is empty without normalization networks; `dec` holds the FC layers
/// (fc1, fc2, out) or the FoldingNet layers (f1a, f1b, f1c, f2a, f2b, f2c).
#[derive(Module, Debug)]
pub struct PctModel {
    pub norm: Vec<Lin>,
    pub layers: Vec<Gin>,
    pub dec: Vec<Lin>,
}

/// A batch of voxels padded to `np` points, as host data.
#[derive(Debug, Clone)]
pub struct HostBatch {
    pub b: usize,
    pub np: usize,
    pub k_max: usize,
    /// `b * np * 3` centred points (padding rows are zero).
    pub points: Vec<f32>,
    /// Points per voxel.
    pub counts: Vec<usize>,
    /// `b * np * k_max` neighbour rows, indices into the flattened `b * np` rows.
    pub idx: Vec<i64>,
    /// `b * np * k_max`: 1 for a real neighbour slot of a real point.
    pub edge_mask: Vec<f32>,
}

impl HostBatch {
    /// Pads voxels (centred points and their graphs) into one batch.
    pub fn new(voxels: &[(&[[f32; 3]], &pct::learned::graph::Graph)], k_max: usize) -> HostBatch {
        let b = voxels.len();
        let np = voxels.iter().map(|v| v.0.len()).max().unwrap_or(1).max(1);
        let mut points = vec![0f32; b * np * 3];
        let mut idx = Vec::with_capacity(b * np * k_max);
        let mut edge_mask = vec![0f32; b * np * k_max];
        let mut counts = Vec::with_capacity(b);
        for (v, (pts, g)) in voxels.iter().enumerate() {
            counts.push(pts.len());
            for (i, p) in pts.iter().enumerate() {
                points[(v * np + i) * 3..(v * np + i) * 3 + 3].copy_from_slice(p);
            }
            for i in 0..np {
                let row = (v * np + i) as i64;
                for s in 0..k_max {
                    if i < pts.len() && s < g.valid {
                        idx.push(v as i64 * np as i64 + g.idx[i * g.k_max + s] as i64);
                        edge_mask[(v * np + i) * k_max + s] = 1.0;
                    } else {
                        idx.push(row);
                    }
                }
            }
        }
        HostBatch { b, np, k_max, points, counts, idx, edge_mask }
    }
}

/// What the forward pass returns.
pub struct Forward {
    /// `[b, l]`.
    pub code: Tensor<2>,
    /// `[b, 3]` per-axis scale (ones without normalization).
    pub scale: Tensor<2>,
    /// `[b, 4]` unit quaternion (not sign-canonicalised).
    pub quat: Tensor<2>,
    /// `[b, m, 3]` decoded points in the centred metric frame.
    pub recon: Tensor<3>,
}

/// Training-time noise standing in for the codec's quantisation of what the decoder receives
/// (the additive uniform-noise proxy): host data, one draw per voxel of the batch. The encoder
/// still sees the clean normalization; only the decoder side (code, and the scale and rotation
/// that map the decoder's points back) gets the noise, as in the codec, which encodes, quantises,
/// then decodes the quantised values.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Noise {
    /// `[b * l]` added to the code.
    pub code: Option<Vec<f32>>,
    /// `[b * 3]` added to the (clamped) log scale.
    pub log_scale: Option<Vec<f32>>,
    /// `[b * 3]` added to the quaternion's x, y, z before renormalising.
    pub quat: Option<Vec<f32>>,
}

/// Widths of the training noise: uniform in `[-w/2, w/2]`, `w = 0` off.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct NoiseWidths {
    pub code: f32,
    pub log_scale: f32,
    pub quat: f32,
}

impl NoiseWidths {
    pub fn is_off(&self) -> bool {
        self.code == 0.0 && self.log_scale == 0.0 && self.quat == 0.0
    }

    /// Draws the noise for `b` voxels with `code_len` code components (code first, then log
    /// scale, then quaternion, voxel by voxel). Normalization noise is only drawn when the
    /// model has normalization networks (without them nothing of it is transmitted).
    pub fn draw(&self, b: usize, config: &ModelConfig, rng: &mut pct::learned::SplitMix64) -> Noise {
        let mut uniform = |w: f32, n: usize| -> Option<Vec<f32>> {
            (w > 0.0).then(|| (0..n).map(|_| (rng.next_f32() - 0.5) * w).collect())
        };
        let code = uniform(self.code, b * config.code_len);
        let (ls, qw) = if config.normalization { (self.log_scale, self.quat) } else { (0.0, 0.0) };
        let log_scale = uniform(ls, b * 3);
        let quat = uniform(qw, b * 3);
        Noise { code, log_scale, quat }
    }
}

fn tensor2(data: Vec<f32>, shape: [usize; 2], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data, shape), device)
}

/// Turns a model file's tensors, in file order, into parameters with ids 1, 2, ... (so a
/// resumed run's Adam state, keyed by id, matches the rebuilt model).
struct Loader<'a> {
    tensors: &'a [NamedTensor],
    pos: usize,
    device: &'a Device,
}

impl Loader<'_> {
    fn next(&mut self) -> (Vec<f32>, Vec<usize>) {
        // `ModelFile`s come from `format::parse` or `ModelFile::random`, which both hold exactly
        // `expected_tensors(config)`; a shorter list would be a bug, and yields zeros here.
        let t = self.tensors.get(self.pos);
        self.pos += 1;
        t.map_or((vec![0.0], vec![1]), |t| (t.data.clone(), t.shape.clone()))
    }
    fn id(&self) -> ParamId {
        ParamId::from(self.pos as u64)
    }
    fn p2(&mut self) -> Param<Tensor<2>> {
        let (data, shape) = self.next();
        let shape = [shape[0], shape.get(1).copied().unwrap_or(1)];
        Param::initialized(self.id(), tensor2(data, shape, self.device)).set_require_grad(true)
    }
    fn p1(&mut self) -> Param<Tensor<1>> {
        let (data, shape) = self.next();
        let t = Tensor::from_data(TensorData::new(data, [shape[0]]), self.device);
        Param::initialized(self.id(), t).set_require_grad(true)
    }
    fn lin(&mut self) -> Lin {
        Lin { w: self.p2(), b: self.p1() }
    }
}

impl PctModel {
    /// Builds the model from a model file (weights in file order).
    pub fn from_file(file: &ModelFile, device: &Device) -> PctModel {
        let c = &file.config;
        let mut ld = Loader { tensors: &file.tensors, pos: 0, device };
        let norm = if c.normalization { (0..4).map(|_| ld.lin()).collect() } else { Vec::new() };
        let layers = (0..c.layers).map(|_| Gin { hw: ld.p2(), ha: ld.p1(), hb: ld.p1(), g: ld.lin() }).collect();
        let n_dec = match c.decoder {
            DecoderKind::FullyConnected => 3,
            DecoderKind::FoldingNet => 6,
        };
        let dec = (0..n_dec).map(|_| ld.lin()).collect();
        PctModel { norm, layers, dec }
    }

    /// Exports the weights as a model file (same order as [`PctModel::from_file`]).
    pub fn to_file(&self, config: &ModelConfig) -> Result<ModelFile, String> {
        let mut values: Vec<(Vec<f32>, Vec<usize>)> = Vec::new();
        let mut push = |t: Tensor<2>| -> Result<(), String> {
            let shape = t.dims().to_vec();
            let data = t.into_data().try_into_vec::<f32>().map_err(|e| format!("{e:?}"))?;
            values.push((data, shape));
            Ok(())
        };
        let lin = |l: &Lin, push: &mut dyn FnMut(Tensor<2>) -> Result<(), String>| -> Result<(), String> {
            push(l.w.val())?;
            let b = l.b.val();
            let n = b.dims()[0];
            push(b.reshape([1, n]))
        };
        for l in &self.norm {
            lin(l, &mut push)?;
        }
        for g in &self.layers {
            push(g.hw.val())?;
            for v in [&g.ha, &g.hb] {
                let n = v.val().dims()[0];
                push(v.val().reshape([1, n]))?;
            }
            lin(&g.g, &mut push)?;
        }
        for l in &self.dec {
            lin(l, &mut push)?;
        }
        let expected = format::expected_tensors(config);
        if expected.len() != values.len() {
            return Err(format!("model has {} tensors, the configuration needs {}", values.len(), expected.len()));
        }
        let tensors = expected
            .into_iter()
            .zip(values)
            .map(|((name, shape), (data, _))| NamedTensor { name, shape, data })
            .collect();
        Ok(ModelFile { config: config.clone(), tensors })
    }

    /// Forward pass over a padded batch (see the lean path in `pct::learned` for the maths).
    pub fn forward(&self, config: &ModelConfig, batch: &HostBatch, device: &Device) -> Forward {
        self.forward_noisy(config, batch, device, None)
    }

    /// [`PctModel::forward`] with optional training noise on the decoder side (see [`Noise`]);
    /// `None` is exactly the clean forward. The returned code, scale and quaternion are the
    /// encoder's (clean) ones.
    pub fn forward_noisy(
        &self,
        config: &ModelConfig,
        batch: &HostBatch,
        device: &Device,
        noise: Option<&Noise>,
    ) -> Forward {
        let (b, np, kmax) = (batch.b, batch.np, batch.k_max);
        let rows = b * np;
        let h = config.hidden;
        let d = Tensor::<3>::from_data(TensorData::new(batch.points.clone(), [b, np, 3]), device);
        let mut pm_host = vec![0f32; rows];
        for (v, &n) in batch.counts.iter().enumerate() {
            pm_host[v * np..v * np + n].fill(1.0);
        }
        let pm = Tensor::<3>::from_data(TensorData::new(pm_host, [b, np, 1]), device);
        let counts: Vec<f32> = batch.counts.iter().map(|&n| n.max(1) as f32).collect();
        let n_t = tensor2(counts.clone(), [b, 1], device);

        // Normalization networks.
        // The decoder side's scale and rotation: the encoder's, or noisy ones.
        let (scale, quat, rot, dec_scale, dec_rot) = if self.norm.is_empty() {
            let scale = Tensor::<2>::ones([b, 3], device);
            let quat = tensor2([1.0, 0.0, 0.0, 0.0].repeat(b), [b, 4], device);
            let rot = rotation(quat.clone());
            (scale.clone(), quat, rot.clone(), scale, rot)
        } else {
            let x = d.clone().reshape([rows, 3]);
            let x = relu(self.norm[0].forward(x));
            let x = relu(self.norm[1].forward(x));
            let nh = x.dims()[1];
            let pooled = (x.reshape([b, np, nh]) * pm.clone()).sum_dim(1).reshape([b, nh]) / n_t.clone();
            let o = self.norm[3].forward(relu(self.norm[2].forward(pooled)));
            let log_scale = o.clone().narrow(1, 0, 3).clamp(LOG_SCALE_RANGE.0, LOG_SCALE_RANGE.1);
            let scale = log_scale.clone().exp();
            let bias = tensor2([1.0, 0.0, 0.0, 0.0].repeat(b), [b, 4], device);
            let raw = o.narrow(1, 3, 4) + bias;
            let norm = (raw.clone() * raw.clone()).sum_dim(1).add_scalar(QUAT_EPS).sqrt();
            let quat = raw / norm;
            let rot = rotation(quat.clone());
            let dec_scale = match noise.and_then(|n| n.log_scale.clone()) {
                Some(u) => (log_scale + tensor2(u, [b, 3], device)).exp(),
                None => scale.clone(),
            };
            let dec_rot = match noise.and_then(|n| n.quat.clone()) {
                Some(u) => {
                    let u = Tensor::cat(vec![Tensor::<2>::zeros([b, 1], device), tensor2(u, [b, 3], device)], 1);
                    let noisy = quat.clone() + u;
                    let len = (noisy.clone() * noisy.clone()).sum_dim(1).add_scalar(QUAT_EPS).sqrt();
                    rotation(noisy / len)
                }
                None => rot.clone(),
            };
            (scale, quat, rot, dec_scale, dec_rot)
        };
        // q = S^-1 R^T d, as rows: (d R) / s.
        let q = d.matmul(rot) / scale.clone().reshape([b, 1, 3]);
        let qf = q.reshape([rows, 3]);
        let idx = Tensor::<1, Int>::from_data(TensorData::new(batch.idx.clone(), [rows * kmax]), device);
        let emask = Tensor::<3>::from_data(TensorData::new(batch.edge_mask.clone(), [rows, kmax, 1]), device);
        let qj = qf.clone().select(0, idx.clone()).reshape([rows, kmax, 3]);
        let diff = qj - qf.clone().reshape([rows, 1, 3]);
        let a = (diff.clone() * diff).sum_dim(2).neg().exp(); // [rows, kmax, 1]

        let mut x = qf;
        let last = self.layers.len() - 1;
        for (t, layer) in self.layers.iter().enumerate() {
            let p = x.matmul(layer.hw.val()); // per-point trick
            let pj = p.clone().select(0, idx.clone()).reshape([rows, kmax, h]);
            let pre = pj - p.reshape([rows, 1, h])
                + a.clone() * layer.ha.val().reshape([1, 1, h])
                + layer.hb.val().reshape([1, 1, h]);
            let e = relu(pre) * emask.clone();
            let mut ys = Vec::with_capacity(config.k_set.len());
            let mut prev = 0;
            let mut acc: Option<Tensor<2>> = None;
            for &k in &config.k_set {
                let k = k.min(kmax);
                let mut y = acc.clone().unwrap_or_else(|| Tensor::zeros([rows, h], device));
                if k > prev {
                    y = y + e.clone().narrow(1, prev, k - prev).sum_dim(1).reshape([rows, h]);
                }
                prev = prev.max(k);
                acc = Some(y.clone());
                ys.push(y);
            }
            let y = Tensor::cat(ys, 1);
            x = layer.g.forward(y);
            if t != last {
                x = relu(x);
            }
        }
        let l = config.code_len;
        let x = x.reshape([b, np, l]);
        let code = match config.aggregation {
            Aggregation::Mean => (x * pm).sum_dim(1).reshape([b, l]) / n_t.clone(),
            Aggregation::Max => (x + pm.sub_scalar(1.0).mul_scalar(1e9)).max_dim(1).reshape([b, l]),
        };

        // Decoder.
        let m = config.decoder_points;
        let dec_code = match noise.and_then(|n| n.code.clone()) {
            Some(u) => code.clone() + tensor2(u, [b, l], device),
            None => code.clone(),
        };
        let input = if config.count_input {
            let f: Vec<f32> = batch.counts.iter().map(|&n| n as f32 / m as f32).collect();
            Tensor::cat(vec![dec_code, tensor2(f, [b, 1], device)], 1)
        } else {
            dec_code
        };
        let din = input.dims()[1];
        let qhat = match config.decoder {
            DecoderKind::FullyConnected => {
                let y = relu(self.dec[0].forward(input));
                let y = relu(self.dec[1].forward(y));
                self.dec[2].forward(y).reshape([b, m, 3])
            }
            DecoderKind::FoldingNet => {
                let grid: Vec<f32> = folding_grid(m).into_iter().flatten().collect();
                let grid = Tensor::<3>::from_data(TensorData::new(grid.repeat(b), [b, m, 2]), device);
                let rep = input.reshape([b, 1, din]).repeat_dim(1, m);
                let x1 = Tensor::cat(vec![rep.clone(), grid], 2).reshape([b * m, din + 2]);
                let f1 = self.dec[2].forward(relu(self.dec[1].forward(relu(self.dec[0].forward(x1)))));
                let x2 = Tensor::cat(vec![rep, f1.reshape([b, m, 3])], 2).reshape([b * m, din + 3]);
                let f2 = self.dec[5].forward(relu(self.dec[4].forward(relu(self.dec[3].forward(x2)))));
                f2.reshape([b, m, 3])
            }
        };
        // p = R (s * q) as rows: (q * s) R^T.
        let recon = (qhat * dec_scale.reshape([b, 1, 3])).matmul(dec_rot.swap_dims(1, 2));
        Forward { code, scale, quat, recon }
    }
}

/// `[b, 3, 3]` rotation matrices of unit quaternions `[b, 4]` (w, x, y, z), the formula of
/// `pct::learned::quaternion_matrix`.
fn rotation(q: Tensor<2>) -> Tensor<3> {
    let b = q.dims()[0];
    let c = |i: usize| q.clone().narrow(1, i, 1);
    let (w, x, y, z) = (c(0), c(1), c(2), c(3));
    let two = |t: Tensor<2>| t.mul_scalar(2.0);
    let one = || Tensor::<2>::ones([b, 1], &q.device());
    let entries = vec![
        one() - two(y.clone() * y.clone() + z.clone() * z.clone()),
        two(x.clone() * y.clone() - w.clone() * z.clone()),
        two(x.clone() * z.clone() + w.clone() * y.clone()),
        two(x.clone() * y.clone() + w.clone() * z.clone()),
        one() - two(x.clone() * x.clone() + z.clone() * z.clone()),
        two(y.clone() * z.clone() - w.clone() * x.clone()),
        two(x.clone() * z.clone() - w.clone() * y.clone()),
        two(y.clone() * z.clone() + w * x.clone()),
        one() - two(x.clone() * x + y.clone() * y),
    ];
    Tensor::cat(entries, 1).reshape([b, 3, 3])
}

/// Symmetric Chamfer distance of a batch, point weighted: returns `(sum over voxels of
/// n * CD_voxel, sum of original-to-reconstruction squared distances)`; divide by the batch's
/// point count for the mean CD / MSE in m^2. Reconstruction slot j counts when j < n.
pub fn chamfer(batch: &HostBatch, recon: Tensor<3>, device: &Device) -> (Tensor<1>, Tensor<1>) {
    let (b, np) = (batch.b, batch.np);
    let m = recon.dims()[1];
    let orig = Tensor::<3>::from_data(TensorData::new(batch.points.clone(), [b, np, 3]), device);
    let mut om = vec![0f32; b * np];
    let mut rm = vec![0f32; b * m];
    for (v, &n) in batch.counts.iter().enumerate() {
        om[v * np..v * np + n].fill(1.0);
        rm[v * m..v * m + n.min(m)].fill(1.0);
    }
    let om = Tensor::<3>::from_data(TensorData::new(om, [b, np, 1]), device);
    let rm = Tensor::<3>::from_data(TensorData::new(rm, [b, 1, m]), device);
    let o2 = (orig.clone() * orig.clone()).sum_dim(2); // [b, np, 1]
    let r2 = (recon.clone() * recon.clone()).sum_dim(2).reshape([b, 1, m]);
    let cross = orig.matmul(recon.swap_dims(1, 2)); // [b, np, m]
    let dist = (o2 + r2 - cross.mul_scalar(2.0)).clamp_min(0.0);
    let big = 1e6;
    let o_to_r = (dist.clone() + rm.clone().neg().add_scalar(1.0).mul_scalar(big)).min_dim(2) * om.clone();
    let r_to_o = (dist + om.neg().add_scalar(1.0).mul_scalar(big)).min_dim(1) * rm;
    let o_sum = o_to_r.sum();
    (o_sum.clone() + r_to_o.sum(), o_sum)
}
