//! The model file format (`.pctm`, version 1): a small fixed header with the architecture
//! configuration, then named little-endian f32 tensors in a fixed order.
//!
//! ```text
//! offset size  field
//! 0      8     magic "PCTMODL\0"
//! 8      2     version (u16, = 1)
//! 10     2     code_len l            (1..=1024)
//! 12     2     hidden width H        (1..=1024)  h and g widths of the GIN layers
//! 14     2     layers                (1..=8)     graph inception layers
//! 16     2     norm_hidden           (0 when normalization is off, else 1..=1024)
//! 18     2     dec_hidden[0]         (1..=4096)
//! 20     2     dec_hidden[1]         (1..=4096)  unused by FoldingNet, must still be valid
//! 22     2     decoder_points M      (1..=4096)
//! 24     1     k_count               (1..=8)
//! 25     k     K values              (each 1..=64, strictly increasing)
//! ..     1     aggregation           0 = mean, 1 = max
//! ..     1     normalization         0 = off, 1 = on
//! ..     1     decoder               0 = fully connected, 1 = FoldingNet
//! ..     1     flags                 bit 0: the decoder takes the point-count feature n / M; others 0
//! ..     4     tensor_count          (u32, must equal what the configuration needs)
//! then per tensor:
//!        1     name length (1..=64), then the ASCII name
//!        1     rank (1..=2), then rank x u32 dimensions
//!        4*len f32 values, little endian, row major; all finite
//! ```
//! The file ends right after the last tensor: trailing bytes are an error. The names, order and
//! shapes must be exactly [`expected_tensors`] of the configuration, so a parsed model can be
//! evaluated without any further bounds checks. Linear layers are stored as `<name>.w` with shape
//! `[d_in, d_out]` (burn's layout) and `<name>.b` with shape `[d_out]`.
//!
//! The parser never panics and never allocates more than the input holds: every count is range
//! checked before it is used, and every error names the field or tensor that is wrong.

use std::fmt;

/// First 8 bytes of every model file.
pub const MAGIC: &[u8; 8] = b"PCTMODL\0";
/// The only version this parser reads.
pub const VERSION: u16 = 1;

/// Pooling of point features into the voxel code (the paper's mean-agg switch).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Aggregation {
    Mean,
    Max,
}

/// Voxel decoder (the paper's FC vs FoldingNet switch).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecoderKind {
    FullyConnected,
    FoldingNet,
}

/// Architecture of a model: everything needed to know the tensor shapes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelConfig {
    /// Code length l (numbers per voxel).
    pub code_len: usize,
    /// Width of h and of g's output in the first `layers - 1` GIN layers.
    pub hidden: usize,
    /// Number of graph inception layers (the paper uses 3).
    pub layers: usize,
    /// Width of the normalization network; ignored when `normalization` is false.
    pub norm_hidden: usize,
    /// Hidden widths of the FC decoder; FoldingNet uses `dec_hidden[0]` for its folding MLPs.
    pub dec_hidden: [usize; 2],
    /// Points the decoder emits (M); voxels with more points are split first (see `split`).
    pub decoder_points: usize,
    /// The K of the kNN graphs, increasing: `[1, 4, 8, 16]` with inception, `[1]` without.
    pub k_set: Vec<usize>,
    pub aggregation: Aggregation,
    /// Normalization networks on (learned scale and rotation) or off (centring only).
    pub normalization: bool,
    pub decoder: DecoderKind,
    /// The decoder's input includes n / M, the voxel's point count (stored by the codec anyway),
    /// so that the first n of its M points are a good n-point reconstruction.
    pub count_input: bool,
}

impl ModelConfig {
    /// The paper's best configuration (Table 1, last-but-one row) at code length `code_len`.
    pub fn paper(code_len: usize) -> Self {
        ModelConfig {
            code_len,
            hidden: 32,
            layers: 3,
            norm_hidden: 32,
            dec_hidden: [256, 512],
            decoder_points: 128,
            k_set: vec![1, 4, 8, 16],
            aggregation: Aggregation::Mean,
            normalization: true,
            decoder: DecoderKind::FullyConnected,
            count_input: true,
        }
    }

    /// Largest K: how many neighbours each point's graph row holds.
    pub fn k_max(&self) -> usize {
        self.k_set.last().copied().unwrap_or(1)
    }

    /// Input width of the decoder: the code plus the optional count feature.
    pub fn decoder_input(&self) -> usize {
        self.code_len + usize::from(self.count_input)
    }

    /// Channel widths entering and leaving each GIN layer: `(c_in, c_out)`.
    pub fn layer_dims(&self) -> Vec<(usize, usize)> {
        (0..self.layers)
            .map(|t| {
                let c_in = if t == 0 { 3 } else { self.hidden };
                let c_out = if t + 1 == self.layers { self.code_len } else { self.hidden };
                (c_in, c_out)
            })
            .collect()
    }

    fn validate(&self) -> Result<(), ModelError> {
        let range = |field: &'static str, v: usize, lo: usize, hi: usize| {
            if v < lo || v > hi {
                Err(ModelError::BadField { field, value: v as u64, expected: format!("{lo}..={hi}") })
            } else {
                Ok(())
            }
        };
        range("code_len", self.code_len, 1, 1024)?;
        range("hidden", self.hidden, 1, 1024)?;
        range("layers", self.layers, 1, 8)?;
        if self.normalization {
            range("norm_hidden", self.norm_hidden, 1, 1024)?;
        } else {
            range("norm_hidden", self.norm_hidden, 0, 0)?;
        }
        range("dec_hidden[0]", self.dec_hidden[0], 1, 4096)?;
        range("dec_hidden[1]", self.dec_hidden[1], 1, 4096)?;
        range("decoder_points", self.decoder_points, 1, 4096)?;
        range("k_count", self.k_set.len(), 1, 8)?;
        for (i, &k) in self.k_set.iter().enumerate() {
            range("K value", k, 1, 64)?;
            if i > 0 && k <= self.k_set[i - 1] {
                return Err(ModelError::BadField {
                    field: "K values",
                    value: k as u64,
                    expected: format!("strictly increasing, after {}", self.k_set[i - 1]),
                });
            }
        }
        Ok(())
    }
}

/// Why a model file was rejected.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelError {
    /// The file is not a model file.
    BadMagic,
    /// A version this build cannot read.
    UnsupportedVersion(u16),
    /// The file ended inside `what`.
    Truncated { what: String, offset: usize },
    /// A header field out of range.
    BadField { field: &'static str, value: u64, expected: String },
    /// A tensor whose name, rank or shape differs from what the configuration needs.
    BadTensor { index: usize, name: String, problem: String },
    /// Bytes after the last tensor.
    TrailingBytes(usize),
    /// A decode request the model cannot serve (e.g. more points than the decoder emits).
    BadRequest(String),
}

impl fmt::Display for ModelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ModelError::BadMagic => write!(f, "not a PCT model file (bad magic)"),
            ModelError::UnsupportedVersion(v) => {
                write!(f, "model file version {v} is not supported (this build reads {VERSION})")
            }
            ModelError::Truncated { what, offset } => {
                write!(f, "model file truncated in {what} at byte {offset}")
            }
            ModelError::BadField { field, value, expected } => {
                write!(f, "model header field {field} is {value}, expected {expected}")
            }
            ModelError::BadTensor { index, name, problem } => {
                write!(f, "model tensor #{index} ({name:?}): {problem}")
            }
            ModelError::TrailingBytes(n) => write!(f, "{n} bytes after the last model tensor"),
            ModelError::BadRequest(why) => write!(f, "{why}"),
        }
    }
}

impl std::error::Error for ModelError {}

/// One named tensor of a model file.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedTensor {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// A parsed model file: configuration plus tensors in [`expected_tensors`] order.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelFile {
    pub config: ModelConfig,
    pub tensors: Vec<NamedTensor>,
}

/// Names and shapes of the tensors a configuration needs, in file order.
pub fn expected_tensors(c: &ModelConfig) -> Vec<(String, Vec<usize>)> {
    let mut out = Vec::new();
    let linear = |name: &str, d_in: usize, d_out: usize, out: &mut Vec<(String, Vec<usize>)>| {
        out.push((format!("{name}.w"), vec![d_in, d_out]));
        out.push((format!("{name}.b"), vec![d_out]));
    };
    if c.normalization {
        let nh = c.norm_hidden;
        linear("norm.p1", 3, nh, &mut out);
        linear("norm.p2", nh, nh, &mut out);
        linear("norm.f1", nh, nh, &mut out);
        linear("norm.out", nh, 7, &mut out);
    }
    for (t, (c_in, c_out)) in c.layer_dims().into_iter().enumerate() {
        // h(A, dx) = relu(W dx + a A + b): W is applied per point (W x_j - W x_i), so it has no bias
        // of its own; `.a` weighs the edge weight and `.b` is h's bias.
        out.push((format!("enc.{t}.h.w"), vec![c_in, c.hidden]));
        out.push((format!("enc.{t}.h.a"), vec![c.hidden]));
        out.push((format!("enc.{t}.h.b"), vec![c.hidden]));
        linear(&format!("enc.{t}.g"), c.k_set.len() * c.hidden, c_out, &mut out);
    }
    let d_in = c.decoder_input();
    match c.decoder {
        DecoderKind::FullyConnected => {
            linear("dec.fc1", d_in, c.dec_hidden[0], &mut out);
            linear("dec.fc2", c.dec_hidden[0], c.dec_hidden[1], &mut out);
            linear("dec.out", c.dec_hidden[1], 3 * c.decoder_points, &mut out);
        }
        DecoderKind::FoldingNet => {
            let fh = c.dec_hidden[0];
            linear("dec.f1a", d_in + 2, fh, &mut out);
            linear("dec.f1b", fh, fh, &mut out);
            linear("dec.f1c", fh, 3, &mut out);
            linear("dec.f2a", d_in + 3, fh, &mut out);
            linear("dec.f2b", fh, fh, &mut out);
            linear("dec.f2c", fh, 3, &mut out);
        }
    }
    out
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], ModelError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.bytes.len());
        match end {
            Some(end) => {
                let s = &self.bytes[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => Err(ModelError::Truncated { what: what.to_string(), offset: self.bytes.len() }),
        }
    }
    fn u8(&mut self, what: &str) -> Result<u8, ModelError> {
        Ok(self.take(1, what)?[0])
    }
    fn u16(&mut self, what: &str) -> Result<u16, ModelError> {
        let b = self.take(2, what)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self, what: &str) -> Result<u32, ModelError> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
}

fn flag(field: &'static str, v: u8) -> Result<bool, ModelError> {
    match v {
        0 => Ok(false),
        1 => Ok(true),
        _ => Err(ModelError::BadField { field, value: v as u64, expected: "0 or 1".into() }),
    }
}

/// Parses and validates a model file.
pub fn parse(bytes: &[u8]) -> Result<ModelFile, ModelError> {
    let mut r = Reader { bytes, pos: 0 };
    let magic = r.take(8, "magic").map_err(|_| ModelError::BadMagic)?;
    if magic != MAGIC {
        return Err(ModelError::BadMagic);
    }
    let version = r.u16("version")?;
    if version != VERSION {
        return Err(ModelError::UnsupportedVersion(version));
    }
    let code_len = r.u16("code_len")? as usize;
    let hidden = r.u16("hidden")? as usize;
    let layers = r.u16("layers")? as usize;
    let norm_hidden = r.u16("norm_hidden")? as usize;
    let dec_hidden = [r.u16("dec_hidden[0]")? as usize, r.u16("dec_hidden[1]")? as usize];
    let decoder_points = r.u16("decoder_points")? as usize;
    let k_count = r.u8("k_count")? as usize;
    if !(1..=8).contains(&k_count) {
        return Err(ModelError::BadField { field: "k_count", value: k_count as u64, expected: "1..=8".into() });
    }
    let k_set = r.take(k_count, "K values")?.iter().map(|&k| k as usize).collect();
    let aggregation = match r.u8("aggregation")? {
        0 => Aggregation::Mean,
        1 => Aggregation::Max,
        v => {
            return Err(ModelError::BadField {
                field: "aggregation",
                value: v as u64,
                expected: "0 (mean) or 1 (max)".into(),
            })
        }
    };
    let normalization = flag("normalization", r.u8("normalization")?)?;
    let decoder = match r.u8("decoder")? {
        0 => DecoderKind::FullyConnected,
        1 => DecoderKind::FoldingNet,
        v => {
            return Err(ModelError::BadField {
                field: "decoder",
                value: v as u64,
                expected: "0 (FC) or 1 (FoldingNet)".into(),
            })
        }
    };
    let flags = r.u8("flags")?;
    if flags & !1 != 0 {
        return Err(ModelError::BadField { field: "flags", value: flags as u64, expected: "only bit 0 set".into() });
    }
    let config = ModelConfig {
        code_len,
        hidden,
        layers,
        norm_hidden,
        dec_hidden,
        decoder_points,
        k_set,
        aggregation,
        normalization,
        decoder,
        count_input: flags & 1 != 0,
    };
    config.validate()?;
    let expected = expected_tensors(&config);
    let count = r.u32("tensor_count")? as usize;
    if count != expected.len() {
        return Err(ModelError::BadField {
            field: "tensor_count",
            value: count as u64,
            expected: format!("{} for this configuration", expected.len()),
        });
    }
    let mut tensors = Vec::with_capacity(expected.len());
    for (index, (want_name, want_shape)) in expected.into_iter().enumerate() {
        let what = format!("tensor #{index} ({want_name})");
        let name_len = r.u8(&what)? as usize;
        let name_bytes = r.take(name_len, &what)?;
        let bad = |problem: String| ModelError::BadTensor { index, name: want_name.clone(), problem };
        if name_bytes != want_name.as_bytes() {
            return Err(bad(format!("found name {:?}", String::from_utf8_lossy(name_bytes))));
        }
        let rank = r.u8(&what)? as usize;
        if rank != want_shape.len() {
            return Err(bad(format!("rank {rank}, expected {}", want_shape.len())));
        }
        let mut shape = Vec::with_capacity(rank);
        for _ in 0..rank {
            shape.push(r.u32(&what)? as usize);
        }
        if shape != want_shape {
            return Err(bad(format!("shape {shape:?}, expected {want_shape:?}")));
        }
        // The expected shapes are bounded by the validated configuration (at most 4096 x 12288),
        // so this product cannot overflow; `take` then checks the bytes are really there.
        let len: usize = shape.iter().product();
        let raw = r.take(len * 4, &what)?;
        let data: Vec<f32> = raw.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(bad(format!("value {i} is {}", data[i])));
        }
        tensors.push(NamedTensor { name: want_name, shape, data });
    }
    if r.pos != bytes.len() {
        return Err(ModelError::TrailingBytes(bytes.len() - r.pos));
    }
    Ok(ModelFile { config, tensors })
}

/// Serialises a model; the tensors must be exactly [`expected_tensors`] of the configuration
/// (checked by parsing the result back, so a written file always loads).
pub fn write(file: &ModelFile) -> Result<Vec<u8>, ModelError> {
    let c = &file.config;
    c.validate()?;
    let mut out = Vec::new();
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    for v in [c.code_len, c.hidden, c.layers, c.norm_hidden, c.dec_hidden[0], c.dec_hidden[1], c.decoder_points] {
        out.extend_from_slice(&(v as u16).to_le_bytes());
    }
    out.push(c.k_set.len() as u8);
    out.extend(c.k_set.iter().map(|&k| k as u8));
    out.push(match c.aggregation {
        Aggregation::Mean => 0,
        Aggregation::Max => 1,
    });
    out.push(u8::from(c.normalization));
    out.push(match c.decoder {
        DecoderKind::FullyConnected => 0,
        DecoderKind::FoldingNet => 1,
    });
    out.push(u8::from(c.count_input));
    out.extend_from_slice(&(file.tensors.len() as u32).to_le_bytes());
    for t in &file.tensors {
        if t.name.is_empty() || t.name.len() > 64 || t.shape.len() > 2 {
            return Err(ModelError::BadTensor {
                index: 0,
                name: t.name.clone(),
                problem: "unwritable name or rank".into(),
            });
        }
        out.push(t.name.len() as u8);
        out.extend_from_slice(t.name.as_bytes());
        out.push(t.shape.len() as u8);
        for &d in &t.shape {
            out.extend_from_slice(&(d as u32).to_le_bytes());
        }
        for v in &t.data {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    parse(&out)?;
    Ok(out)
}
