//! The learned voxel transform of the paper (PCT with graph inception networks), inference side.
//!
//! Pure Rust, no neural-network framework: a model file (see [`format`]) holds the weights that
//! `pct-learned`'s `pct-train` exported from burn, and this module evaluates them with plain f32
//! loops (the "lean path"). Per voxel:
//!
//! 1. **Normalization** ([`Normalization`]): centre c = mean of the points; with the
//!    normalization networks on, an MLP over the centred points predicts a per-axis scale s and
//!    a unit quaternion (rotation R); model-frame points are `q = S^-1 R^T (p - c)`. Off, s = 1
//!    and R = I (the centre is always removed: the encoder is translation invariant, so the code
//!    cannot carry position).
//! 2. **GIN encoder**: kNN graph of the centred points ([`graph::knn`], K in the model's K set,
//!    nested prefixes of one k_max list), edge weight `A_ij = exp(-|q_i - q_j|^2)`, and per layer
//!    `x'_i = g([sum_{j in N_K(i)} relu(W x_j - W x_i + a A_ij + b)]_K)`. W is applied per point
//!    once (the per-point trick: `W (x_j - x_i) = W x_j - W x_i`), so the per-edge work is one
//!    subtraction, one multiply-add and a ReLU per channel. ReLU after g in every layer but the
//!    last, whose output is the code's per-point features; mean (or max) over points gives the
//!    code of length l.
//! 3. **Decoder**: FC layers (or FoldingNet) from `[code, n / M]` to M points in the model
//!    frame; the reconstruction of an n-point voxel is the first n of them, mapped back with
//!    `p = c + R (s * q)`.
//!
//! Point-count rule (for the codec): a voxel with n <= M points decodes to exactly n points (the
//! first n decoder outputs; training optimises exactly that prefix). A voxel with n > M points
//! must first be cut with [`split::split`] into pieces of at most M points, each coded on its own.

pub mod format;
pub mod graph;
pub mod split;

pub use format::{Aggregation, DecoderKind, ModelConfig, ModelError, ModelFile, NamedTensor};

use sha2::{Digest, Sha256};

/// How one voxel's points were normalised: what the codec stores (quantised) per voxel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Normalization {
    /// Centroid of the voxel's points, in the caller's frame.
    pub centre: [f32; 3],
    /// Per-axis scale (metres per model unit), applied after the rotation.
    pub scale: [f32; 3],
    /// Rotation as a unit quaternion `[w, x, y, z]` with w >= 0.
    pub rotation: [f32; 4],
}

impl Normalization {
    /// Centring only: what a model without normalization networks uses.
    pub fn centred(centre: [f32; 3]) -> Self {
        Normalization { centre, scale: [1.0; 3], rotation: [1.0, 0.0, 0.0, 0.0] }
    }

    /// The rotation matrix of the (re-normalised) quaternion, row major.
    pub fn rotation_matrix(&self) -> [[f32; 3]; 3] {
        quaternion_matrix(self.rotation)
    }

    /// `S^-1 R^T (p - c)`: caller frame to model frame.
    pub fn to_model_frame(&self, p: [f32; 3]) -> [f32; 3] {
        let r = self.rotation_matrix();
        let d = [p[0] - self.centre[0], p[1] - self.centre[1], p[2] - self.centre[2]];
        std::array::from_fn(|a| (r[0][a] * d[0] + r[1][a] * d[1] + r[2][a] * d[2]) / self.scale[a])
    }

    /// `c + R (s * q)`: model frame back to the caller's frame.
    pub fn from_model_frame(&self, q: [f32; 3]) -> [f32; 3] {
        let r = self.rotation_matrix();
        let sq = [q[0] * self.scale[0], q[1] * self.scale[1], q[2] * self.scale[2]];
        std::array::from_fn(|a| self.centre[a] + r[a][0] * sq[0] + r[a][1] * sq[1] + r[a][2] * sq[2])
    }
}

/// Rotation matrix of a quaternion `[w, x, y, z]`, normalised first (a zero quaternion gives I).
/// `pct-learned` builds the same matrix from the same formula in burn.
pub fn quaternion_matrix(q: [f32; 4]) -> [[f32; 3]; 3] {
    let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3] + QUAT_EPS).sqrt();
    let [w, x, y, z] = q.map(|v| v / norm);
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

/// Added to |q|^2 before the square root so a degenerate network output cannot divide by zero.
pub const QUAT_EPS: f32 = 1e-12;
/// The normalization network's log-scale outputs are clamped to this range (s in ~[2.5 mm, 20 m]).
pub const LOG_SCALE_RANGE: (f32, f32) = (-6.0, 3.0);

/// A linear layer `y = x W + b`, W stored `[d_in, d_out]` row major.
#[derive(Debug, Clone)]
struct Linear {
    w: Vec<f32>,
    b: Vec<f32>,
    d_in: usize,
    d_out: usize,
}

/// Output columns one pass of [`Linear::forward`] keeps in registers.
const COLUMN_BLOCK: usize = 32;

impl Linear {
    /// `x` is `n x d_in`; returns `n x d_out`.
    ///
    /// Each output is `b[o]` plus `x[k] * w[k][o]` summed in increasing k, skipping zero inputs;
    /// the column blocks only keep 32 running sums in registers instead of memory, and leave that
    /// order (so the results) unchanged.
    fn forward(&self, x: &[f32], n: usize, relu: bool) -> Vec<f32> {
        let mut out = vec![0f32; n * self.d_out];
        for (xi, row) in x.chunks_exact(self.d_in).zip(out.chunks_exact_mut(self.d_out)).take(n) {
            let mut o0 = 0;
            while o0 + COLUMN_BLOCK <= self.d_out {
                let mut acc = [0f32; COLUMN_BLOCK];
                acc.copy_from_slice(&self.b[o0..o0 + COLUMN_BLOCK]);
                for (k, &xv) in xi.iter().enumerate() {
                    if xv == 0.0 {
                        continue; // ReLU outputs are often zero: skip their rows of W
                    }
                    let wk = &self.w[k * self.d_out + o0..k * self.d_out + o0 + COLUMN_BLOCK];
                    for (a, &wv) in acc.iter_mut().zip(wk) {
                        *a += xv * wv;
                    }
                }
                row[o0..o0 + COLUMN_BLOCK].copy_from_slice(&acc);
                o0 += COLUMN_BLOCK;
            }
            if o0 < self.d_out {
                // The last columns (d_out not a multiple of the block, e.g. 3 coordinates).
                let tail = &mut row[o0..];
                tail.copy_from_slice(&self.b[o0..]);
                for (k, &xv) in xi.iter().enumerate() {
                    if xv == 0.0 {
                        continue;
                    }
                    for (a, &wv) in tail.iter_mut().zip(&self.w[k * self.d_out + o0..(k + 1) * self.d_out]) {
                        *a += xv * wv;
                    }
                }
            }
            if relu {
                for o in row.iter_mut() {
                    *o = o.max(0.0);
                }
            }
        }
        out
    }
}

#[derive(Debug, Clone)]
struct GinLayer {
    /// h's point-wise weight, `[c_in, H]`, with a zero bias (h's bias is `hb`, added per edge).
    hw: Linear,
    /// h's weight of the edge weight A, `[H]`.
    ha: Vec<f32>,
    /// h's bias, `[H]`.
    hb: Vec<f32>,
    /// The inception combiner g: `[|K| * H] -> c_out`.
    g: Linear,
}

#[derive(Debug, Clone)]
struct NormNet {
    p1: Linear,
    p2: Linear,
    f1: Linear,
    out: Linear,
}

#[derive(Debug, Clone)]
enum Decoder {
    Fc { fc1: Linear, fc2: Linear, out: Linear },
    Folding { f1: [Linear; 3], f2: [Linear; 3] },
}

/// A loaded, validated model.
#[derive(Debug, Clone)]
pub struct Model {
    config: ModelConfig,
    hash: [u8; 32],
    norm: Option<NormNet>,
    layers: Vec<GinLayer>,
    decoder: Decoder,
}

/// SHA-256 of a model file's bytes: the model's identity in `.pct` headers.
pub fn model_hash(bytes: &[u8]) -> [u8; 32] {
    Sha256::digest(bytes).into()
}

/// Lower-case hex of a hash, as printed by the tools and listed in `models/README.md`; "none" for
/// the all-zero hash, which in a `.pct` header means "no model" (spec §3 `model_hash`).
pub fn hash_hex(hash: &[u8; 32]) -> String {
    if hash.iter().all(|&b| b == 0) {
        return "none".into();
    }
    hash.iter().map(|b| format!("{b:02x}")).collect()
}

/// The FoldingNet grid: M points on [-1, 1]^2, row by row, g = ceil(sqrt(M)) columns.
pub fn folding_grid(m: usize) -> Vec<[f32; 2]> {
    let cols = (1..=m).find(|c| c * c >= m).unwrap_or(1);
    let rows = m.div_ceil(cols);
    let coord = |i: usize, count: usize| if count > 1 { -1.0 + 2.0 * i as f32 / (count - 1) as f32 } else { 0.0 };
    (0..m).map(|i| [coord(i % cols, cols), coord(i / cols, rows)]).collect()
}

impl Model {
    /// Parses and validates a model file (never panics on bad input).
    pub fn from_bytes(bytes: &[u8]) -> Result<Model, ModelError> {
        let file = format::parse(bytes)?;
        Ok(Model::from_file(file, model_hash(bytes)))
    }

    fn from_file(file: ModelFile, hash: [u8; 32]) -> Model {
        let config = file.config;
        // `parse` guarantees the tensors are exactly `expected_tensors(config)`, in order.
        let mut it = file.tensors.into_iter().map(|t| t.data);
        let mut next = || it.next().unwrap_or_default();
        let lin = |d_in: usize, d_out: usize, next: &mut dyn FnMut() -> Vec<f32>| Linear {
            w: next(),
            b: next(),
            d_in,
            d_out,
        };
        let norm = config.normalization.then(|| {
            let nh = config.norm_hidden;
            NormNet {
                p1: lin(3, nh, &mut next),
                p2: lin(nh, nh, &mut next),
                f1: lin(nh, nh, &mut next),
                out: lin(nh, 7, &mut next),
            }
        });
        let layers = config
            .layer_dims()
            .into_iter()
            .map(|(c_in, c_out)| GinLayer {
                hw: Linear { w: next(), b: vec![0.0; config.hidden], d_in: c_in, d_out: config.hidden },
                ha: next(),
                hb: next(),
                g: lin(config.k_set.len() * config.hidden, c_out, &mut next),
            })
            .collect();
        let d_in = config.decoder_input();
        let decoder = match config.decoder {
            DecoderKind::FullyConnected => Decoder::Fc {
                fc1: lin(d_in, config.dec_hidden[0], &mut next),
                fc2: lin(config.dec_hidden[0], config.dec_hidden[1], &mut next),
                out: lin(config.dec_hidden[1], 3 * config.decoder_points, &mut next),
            },
            DecoderKind::FoldingNet => {
                let fh = config.dec_hidden[0];
                Decoder::Folding {
                    f1: [lin(d_in + 2, fh, &mut next), lin(fh, fh, &mut next), lin(fh, 3, &mut next)],
                    f2: [lin(d_in + 3, fh, &mut next), lin(fh, fh, &mut next), lin(fh, 3, &mut next)],
                }
            }
        };
        Model { config, hash, norm, layers, decoder }
    }

    /// SHA-256 of the model file.
    pub fn hash(&self) -> [u8; 32] {
        self.hash
    }

    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Code length l.
    pub fn code_len(&self) -> usize {
        self.config.code_len
    }

    /// Most points one voxel may have for [`Model::decode_voxel`] (M); split larger voxels.
    pub fn max_points(&self) -> usize {
        self.config.decoder_points
    }

    /// Normalization of a voxel's points (step 1 of the module docs).
    pub fn normalize(&self, points: &[[f32; 3]]) -> Normalization {
        let n = points.len().max(1) as f64;
        let mut sum = [0f64; 3];
        for p in points {
            for a in 0..3 {
                sum[a] += p[a] as f64;
            }
        }
        let centre = sum.map(|s| (s / n) as f32);
        let Some(net) = &self.norm else {
            return Normalization::centred(centre);
        };
        let d: Vec<f32> = points.iter().flat_map(|p| [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]]).collect();
        let h = net.p2.forward(&net.p1.forward(&d, points.len(), true), points.len(), true);
        let pooled = mean_rows(&h, points.len(), net.p2.d_out);
        let o = net.out.forward(&net.f1.forward(&pooled, 1, true), 1, false);
        let scale = std::array::from_fn(|a| o[a].clamp(LOG_SCALE_RANGE.0, LOG_SCALE_RANGE.1).exp());
        let mut q = [o[3] + 1.0, o[4], o[5], o[6]];
        let norm = (q.iter().map(|v| v * v).sum::<f32>() + QUAT_EPS).sqrt();
        q = q.map(|v| v / norm);
        if q[0] < 0.0 {
            q = q.map(|v| -v); // q and -q are the same rotation; store the w >= 0 one
        }
        Normalization { centre, scale, rotation: q }
    }

    /// Encodes one voxel (points in any frame, typically the voxel's): its normalization and
    /// code of length l. Errors on an empty voxel or a non-finite coordinate.
    pub fn encode_voxel(&self, points: &[[f32; 3]]) -> Result<(Normalization, Vec<f32>), ModelError> {
        if points.is_empty() {
            return Err(ModelError::BadRequest("cannot encode an empty voxel".into()));
        }
        if let Some(i) = points.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(ModelError::BadRequest(format!("point {i} has a non-finite coordinate")));
        }
        let norm = self.normalize(points);
        let q: Vec<[f32; 3]> = points.iter().map(|&p| norm.to_model_frame(p)).collect();
        let centred: Vec<[f32; 3]> =
            points.iter().map(|p| [p[0] - norm.centre[0], p[1] - norm.centre[1], p[2] - norm.centre[2]]).collect();
        let g = graph::knn(&centred, self.config.k_max());
        Ok((norm, self.encode_normalized(&q, &g)))
    }

    /// The GIN encoder on model-frame points `q` with graph `g` (exposed for `pct-learned`'s
    /// lean-versus-burn test).
    pub fn encode_normalized(&self, q: &[[f32; 3]], g: &graph::Graph) -> Vec<f32> {
        let n = q.len();
        let h = self.config.hidden;
        let ks = &self.config.k_set;
        // Edge weights, shared by all layers.
        let mut a = vec![0f32; n * g.k_max];
        for i in 0..n {
            for s in 0..g.valid {
                let j = g.idx[i * g.k_max + s] as usize;
                let d = [q[j][0] - q[i][0], q[j][1] - q[i][1], q[j][2] - q[i][2]];
                a[i * g.k_max + s] = (-(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])).exp();
            }
        }
        let mut x: Vec<f32> = q.iter().flatten().copied().collect();
        let last = self.layers.len() - 1;
        for (t, layer) in self.layers.iter().enumerate() {
            // Per-point trick: P = x W once per point.
            let p = layer.hw.forward(&x, n, false);
            let mut y = vec![0f32; n * ks.len() * h];
            let mut acc = vec![0f32; h];
            for i in 0..n {
                acc.fill(0.0);
                let pi = &p[i * h..(i + 1) * h];
                let yi = &mut y[i * ks.len() * h..(i + 1) * ks.len() * h];
                let mut next_k = 0;
                for s in 0..g.valid {
                    let j = g.idx[i * g.k_max + s] as usize;
                    let pj = &p[j * h..(j + 1) * h];
                    let aij = a[i * g.k_max + s];
                    for c in 0..h {
                        acc[c] += (pj[c] - pi[c] + layer.ha[c] * aij + layer.hb[c]).max(0.0);
                    }
                    while next_k < ks.len() && ks[next_k] == s + 1 {
                        yi[next_k * h..(next_k + 1) * h].copy_from_slice(&acc);
                        next_k += 1;
                    }
                }
                // K larger than the voxel's neighbour count: the sum over all real neighbours.
                for k in next_k..ks.len() {
                    yi[k * h..(k + 1) * h].copy_from_slice(&acc);
                }
            }
            x = layer.g.forward(&y, n, t != last);
        }
        let l = self.config.code_len;
        match self.config.aggregation {
            Aggregation::Mean => mean_rows(&x, n, l),
            Aggregation::Max => {
                (0..l).map(|c| (0..n).map(|i| x[i * l + c]).fold(f32::NEG_INFINITY, f32::max)).collect()
            }
        }
    }

    /// The decoder's M points in the model frame for a code and a point count n (1..=M).
    pub fn decode_normalized(&self, code: &[f32], n: usize) -> Vec<[f32; 3]> {
        let m = self.config.decoder_points;
        let mut input = code.to_vec();
        if self.config.count_input {
            input.push(n as f32 / m as f32);
        }
        let flat = match &self.decoder {
            Decoder::Fc { fc1, fc2, out } => {
                out.forward(&fc2.forward(&fc1.forward(&input, 1, true), 1, true), 1, false)
            }
            Decoder::Folding { f1, f2 } => {
                let grid = folding_grid(m);
                let mut x1 = Vec::with_capacity(m * (input.len() + 2));
                for g in &grid {
                    x1.extend_from_slice(&input);
                    x1.extend_from_slice(g);
                }
                let fold1 = f1[2].forward(&f1[1].forward(&f1[0].forward(&x1, m, true), m, true), m, false);
                let mut x2 = Vec::with_capacity(m * (input.len() + 3));
                for pt in fold1.chunks_exact(3) {
                    x2.extend_from_slice(&input);
                    x2.extend_from_slice(pt);
                }
                f2[2].forward(&f2[1].forward(&f2[0].forward(&x2, m, true), m, true), m, false)
            }
        };
        flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
    }

    /// Decodes exactly `n` points (1..=M) of one voxel in the caller's frame.
    pub fn decode_voxel(&self, norm: &Normalization, code: &[f32], n: usize) -> Result<Vec<[f32; 3]>, ModelError> {
        if code.len() != self.config.code_len {
            return Err(ModelError::BadRequest(format!(
                "code has {} numbers, the model's code length is {}",
                code.len(),
                self.config.code_len
            )));
        }
        if n == 0 {
            return Ok(Vec::new());
        }
        if n > self.config.decoder_points {
            return Err(ModelError::BadRequest(format!(
                "{n} points requested, the decoder emits at most {}; split the voxel first",
                self.config.decoder_points
            )));
        }
        let mut pts = self.decode_normalized(code, n);
        pts.truncate(n);
        Ok(pts.into_iter().map(|q| norm.from_model_frame(q)).collect())
    }
}

fn mean_rows(x: &[f32], n: usize, width: usize) -> Vec<f32> {
    let mut out = vec![0f32; width];
    for row in x.chunks_exact(width).take(n) {
        for (o, v) in out.iter_mut().zip(row) {
            *o += v;
        }
    }
    let inv = 1.0 / n.max(1) as f32;
    out.iter_mut().for_each(|o| *o *= inv);
    out
}

impl ModelFile {
    /// A model with deterministic pseudo-random weights (uniform in +-1/sqrt(d_in)), for tests
    /// and as `pct-train`'s starting point. Not a trained model.
    pub fn random(config: ModelConfig, seed: u64) -> ModelFile {
        let mut rng = SplitMix64(seed);
        let tensors = format::expected_tensors(&config)
            .into_iter()
            .map(|(name, shape)| {
                let fan_in = if shape.len() == 2 { shape[0] } else { shape[0].max(1) };
                let bound = 1.0 / (fan_in as f32).sqrt();
                let len: usize = shape.iter().product();
                let data = (0..len).map(|_| (rng.next_f32() * 2.0 - 1.0) * bound).collect();
                NamedTensor { name, shape, data }
            })
            .collect();
        ModelFile { config, tensors }
    }
}

/// SplitMix64: a tiny, portable, seedable generator (the same numbers on every machine).
#[derive(Debug, Clone)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    /// Uniform in 0..n (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        (((self.next_u64() >> 32) * n as u64) >> 32) as usize
    }
}

/// A model shipped inside the binaries.
#[derive(Debug, Clone, Copy)]
pub struct EmbeddedModel {
    /// File name under `models/`.
    pub name: &'static str,
    pub code_len: usize,
    /// SHA-256 of `bytes` as recorded in `models/README.md` (checked by a test).
    pub sha256_hex: &'static str,
    pub bytes: &'static [u8],
}

impl EmbeddedModel {
    pub fn load(&self) -> Result<Model, ModelError> {
        Model::from_bytes(self.bytes)
    }
    pub fn hash(&self) -> [u8; 32] {
        model_hash(self.bytes)
    }
}

/// The models shipped in `models/` (see `models/README.md` for how each was trained).
pub fn embedded_models() -> &'static [EmbeddedModel] {
    EMBEDDED
}

/// The shipped model with this hash, if any.
pub fn find_embedded(hash: &[u8; 32]) -> Option<&'static EmbeddedModel> {
    EMBEDDED.iter().find(|m| &m.hash() == hash)
}

/// The current shipped model of this code length, if any: the first listed. Models they replaced
/// stay embedded, so that files made with them still decode.
pub fn embedded_for_code_len(code_len: usize) -> Option<&'static EmbeddedModel> {
    EMBEDDED.iter().find(|m| m.code_len == code_len)
}

/// The shipped model with this file name under `models/`, if any.
pub fn embedded_named(name: &str) -> Option<&'static EmbeddedModel> {
    EMBEDDED.iter().find(|m| m.name == name)
}

static EMBEDDED: &[EmbeddedModel] = &[
    EmbeddedModel {
        name: "pct-gin-l9-v3.pctm",
        code_len: 9,
        sha256_hex: "ff0fc825bb6da4c3c45d612916c8d7dca04f24cfd0980487b06fb8ff2c34f450",
        bytes: include_bytes!("../../models/pct-gin-l9-v3.pctm"),
    },
    // Replaced by v3 (fine-tuned with the normalisation priced too): kept so that its files still
    // decode.
    EmbeddedModel {
        name: "pct-gin-l9-v2.pctm",
        code_len: 9,
        sha256_hex: "f24fa6989c7694bc602ee01893c19e35e12d77b54eac2b83e399b95be7a24b96",
        bytes: include_bytes!("../../models/pct-gin-l9-v2.pctm"),
    },
    // Replaced by v2 (trained 7x longer, then for rate): kept so that its files still decode.
    EmbeddedModel {
        name: "pct-gin-l9.pctm",
        code_len: 9,
        sha256_hex: "2b1554fb807e8d24c4a4970f81169760f7333ea1bd257c84895937427aa9b2cf",
        bytes: include_bytes!("../../models/pct-gin-l9.pctm"),
    },
    EmbeddedModel {
        name: "pct-gin-l18.pctm",
        code_len: 18,
        sha256_hex: "8e4f866b33570bd6a9d345b8295ef5667c96ae9b8b407d39ff66d3e01124c211",
        bytes: include_bytes!("../../models/pct-gin-l18.pctm"),
    },
    EmbeddedModel {
        name: "pct-gin-l36.pctm",
        code_len: 36,
        sha256_hex: "91be70088b709beedb531442f81029f42bca8dff79ceea562854c22d45a48f13",
        bytes: include_bytes!("../../models/pct-gin-l36.pctm"),
    },
    EmbeddedModel {
        name: "pct-gin-l72.pctm",
        code_len: 72,
        sha256_hex: "eef6789ec1cb4d0b41edfc0d4b8169eb4ad9a7b546c7645ed2bfbf9f5180f538",
        bytes: include_bytes!("../../models/pct-gin-l72.pctm"),
    },
];

#[cfg(test)]
mod tests;
