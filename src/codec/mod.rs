//! Encoding a [`PointCloud`] into `.pct` bytes and back (spec §8, §10).
//!
//! The encoder quantises positions to a grid of `step` metres anchored at the bounding-box minimum,
//! groups the cells into voxels of `voxel_cells` steps, orders voxels by Morton key, cuts the voxel
//! sequence into chunks of about `chunk_points` points, and codes each chunk independently (in
//! parallel; the bytes do not depend on the thread count).

pub mod direct;

use crate::cloud::PointCloud;
use crate::container::raw::IndexEntry;
use crate::container::{self, ContainerError, Header, ATTR_INTENSITY, MAX_VOXEL_CELLS, MAX_VOXEL_COORD};
use crate::entropy::{Decoder, Encoder, IntModel, UIntModel};
use crate::limits::{Budget, Limits};

/// How to encode.
#[derive(Debug, Clone)]
pub struct EncodeOptions {
    /// Quantisation step in metres (`--precision`): every coordinate is within step / 2 of the input.
    pub step: f64,
    /// Voxel edge lengths in metres; rounded to whole steps.
    pub voxel_size: [f64; 3],
    /// Target points per chunk (the unit of parallelism and of random access).
    pub chunk_points: usize,
    /// Code intensity when the cloud has it.
    pub intensity: bool,
    /// Worker threads; 0 = all cores. Output bytes do not depend on it.
    pub threads: usize,
    /// Informative source-format code for the header (spec §3 `source_format`).
    pub source_format: u8,
}

impl Default for EncodeOptions {
    fn default() -> Self {
        EncodeOptions {
            step: 0.01,
            voxel_size: [1.0, 1.0, 10.0],
            chunk_points: 32768,
            intensity: true,
            threads: 0,
            source_format: 0,
        }
    }
}

/// Why a cloud could not be encoded.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    #[error("point {index} has a non-finite coordinate {value:?}; drop such points first")]
    NonFinite { index: usize, value: [f64; 3] },
    #[error("invalid option {option}: {reason}")]
    InvalidOption { option: &'static str, reason: String },
    #[error("the cloud spans {extent:.1} m on axis {axis}, too much for a {step} m step (at most {max_cells} steps); raise --precision or --voxel-size")]
    TooLarge { axis: char, extent: f64, step: f64, max_cells: u64 },
    #[error("{0} points is more than a .pct file holds (2^32 - 1 per chunk voxel run)")]
    TooManyPoints(usize),
}

/// Why a `.pct` file could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    #[error(transparent)]
    Container(#[from] ContainerError),
    #[error("corrupt chunk {chunk} (section at byte {offset}): {what}")]
    Chunk { chunk: usize, offset: u64, what: String },
}

impl From<crate::limits::LimitExceeded> for DecodeError {
    fn from(e: crate::limits::LimitExceeded) -> Self {
        DecodeError::Container(ContainerError::Limit(e))
    }
}

/// Voxel mode codes (spec §8.2).
const MODE_DIRECT: u64 = 0;

/// Interleaves the low 21 bits of x, y, z into a Morton key (x lowest), spec §8.1.
pub fn morton(v: [u32; 3]) -> u64 {
    fn spread(x: u32) -> u64 {
        let mut x = (x as u64) & 0x1f_ffff;
        x = (x | (x << 32)) & 0x1f00000000ffff;
        x = (x | (x << 16)) & 0x1f0000ff0000ff;
        x = (x | (x << 8)) & 0x100f00f00f00f00f;
        x = (x | (x << 4)) & 0x10c30c30c30c30c3;
        x = (x | (x << 2)) & 0x1249249249249249;
        x
    }
    spread(v[0]) | (spread(v[1]) << 1) | (spread(v[2]) << 2)
}

/// Inverse of [`morton`].
pub fn unmorton(k: u64) -> [u32; 3] {
    fn compact(mut x: u64) -> u32 {
        x &= 0x1249249249249249;
        x = (x | (x >> 2)) & 0x10c30c30c30c30c3;
        x = (x | (x >> 4)) & 0x100f00f00f00f00f;
        x = (x | (x >> 8)) & 0x1f0000ff0000ff;
        x = (x | (x >> 16)) & 0x1f00000000ffff;
        x = (x | (x >> 32)) & 0x1f_ffff;
        x as u32
    }
    [compact(k), compact(k >> 1), compact(k >> 2)]
}

/// Chooses the intensity quantiser (spec §8.4): exact when the values sit on a common grid that
/// fits 16 bits (integer LAS intensities, Ouster's 0..255, KITTI's hundredths), else 65535 levels.
fn intensity_quantiser(values: &[f32]) -> (f64, f64) {
    let finite = || values.iter().copied().filter(|v| v.is_finite());
    let lo = finite().fold(f32::INFINITY, f32::min);
    let hi = finite().fold(f32::NEG_INFINITY, f32::max);
    if !lo.is_finite() || hi <= lo {
        return (if lo.is_finite() { lo as f64 } else { 0.0 }, 1.0);
    }
    let lo = lo as f64;
    let range = hi as f64 - lo;
    for step in [1.0, 0.5, 0.25, 0.1, 0.01, 1.0 / 255.0, 1.0 / 256.0, 0.001, 1.0 / 4096.0, 1.0 / 65535.0] {
        if range / step > 65535.0 {
            continue;
        }
        if finite().all(|v| dequantise_intensity(lo, step, quantise_intensity(lo, step, v)) == v) {
            return (lo, step);
        }
    }
    (lo, range / 65535.0)
}

fn quantise_intensity(lo: f64, step: f64, v: f32) -> u16 {
    if !v.is_finite() {
        return 0;
    }
    ((v as f64 - lo) / step).round().clamp(0.0, 65535.0) as u16
}

/// Spec §10: intensity = f32(min + q * step), computed in f64.
pub fn dequantise_intensity(lo: f64, step: f64, q: u16) -> f32 {
    (lo + q as f64 * step) as f32
}

/// One point ready for coding: voxel Morton key, in-voxel key, input index.
type Sorted = (u64, u64, u32);

/// Encodes a cloud. All coordinates must be finite (see [`PointCloud::drop_non_finite`]).
pub fn encode(cloud: &PointCloud, opts: &EncodeOptions) -> Result<Vec<u8>, EncodeError> {
    if !(opts.step.is_finite() && opts.step > 0.0) {
        return Err(EncodeError::InvalidOption {
            option: "precision",
            reason: format!("{} is not a positive number", opts.step),
        });
    }
    let mut cells = [0u32; 3];
    for a in 0..3 {
        let c = (opts.voxel_size[a] / opts.step).round();
        if !(c >= 1.0 && c <= MAX_VOXEL_CELLS as f64) {
            return Err(EncodeError::InvalidOption {
                option: "voxel-size",
                reason: format!(
                    "{} m is {} steps of {} m; it must be 1 to {} steps",
                    opts.voxel_size[a], c, opts.step, MAX_VOXEL_CELLS
                ),
            });
        }
        cells[a] = c as u32;
    }
    if let Some(index) = cloud.positions.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(EncodeError::NonFinite { index, value: cloud.positions[index] });
    }
    if cloud.len() > u32::MAX as usize {
        return Err(EncodeError::TooManyPoints(cloud.len()));
    }
    let (lo, hi) = cloud.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
    for a in 0..3 {
        let max_cells = cells[a] as u64 * MAX_VOXEL_COORD as u64;
        if ((hi[a] - lo[a]) / opts.step).round() >= max_cells as f64 {
            return Err(EncodeError::TooLarge {
                axis: ['x', 'y', 'z'][a],
                extent: hi[a] - lo[a],
                step: opts.step,
                max_cells,
            });
        }
    }
    let shape = direct::Shape::new(cells);
    let mut order: Vec<Sorted> = cloud
        .positions
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let q: [u32; 3] = std::array::from_fn(|a| ((p[a] - lo[a]) / opts.step).round() as u32);
            let v = std::array::from_fn(|a| q[a] / cells[a]);
            let local = std::array::from_fn(|a| q[a] % cells[a]);
            (morton(v), shape.key(local), i as u32)
        })
        .collect();
    order.sort_unstable();

    let intensity = cloud.intensity.as_ref().filter(|v| opts.intensity && v.len() == cloud.len());
    let (int_min, int_step) = intensity.map_or((0.0, 0.0), |v| intensity_quantiser(v));
    let int_q: Option<Vec<u16>> =
        intensity.map(|v| v.iter().map(|&x| quantise_intensity(int_min, int_step, x)).collect());

    // Voxel runs, then chunks of whole voxels.
    let mut chunks: Vec<(usize, usize)> = Vec::new();
    let mut voxel_count = 0u64;
    let mut start = 0;
    let mut i = 0;
    while i < order.len() {
        let mut j = i + 1;
        while j < order.len() && order[j].0 == order[i].0 {
            j += 1;
        }
        voxel_count += 1;
        if j - start >= opts.chunk_points.max(1) {
            chunks.push((start, j));
            start = j;
        }
        i = j;
    }
    if start < order.len() {
        chunks.push((start, order.len()));
    }
    if chunks.iter().any(|c| c.1 - c.0 > u32::MAX as usize) {
        return Err(EncodeError::TooManyPoints(cloud.len()));
    }

    let coded = parallel_map(&chunks, opts.threads, |&(s, e)| encode_chunk(&order[s..e], &shape, int_q.as_deref()));
    let header = Header {
        version_minor: 0,
        point_count: cloud.len() as u64,
        voxel_count,
        chunk_count: chunks.len() as u32,
        attributes: if int_q.is_some() { ATTR_INTENSITY } else { 0 },
        source_format: opts.source_format,
        origin: lo,
        bbox_min: lo,
        bbox_max: hi,
        step: opts.step,
        voxel_cells: cells,
        intensity_min: int_min,
        intensity_step: int_step,
        model_hash: [0; 32],
    };
    Ok(container::write(&header, cloud.las.as_ref(), &coded))
}

/// Runs `f` over `items` on up to `threads` threads (0 = all cores), keeping the order.
fn parallel_map<T: Sync, R: Send>(items: &[T], threads: usize, f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let threads = if threads == 0 { std::thread::available_parallelism().map_or(1, |n| n.get()) } else { threads };
    let threads = threads.min(items.len()).max(1);
    if threads == 1 {
        return items.iter().map(f).collect();
    }
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut results: Vec<Option<R>> = (0..items.len()).map(|_| None).collect();
    let slots = std::sync::Mutex::new(&mut results);
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(item) = items.get(i) else { break };
                let r = f(item);
                if let Ok(mut slots) = slots.lock() {
                    slots[i] = Some(r);
                }
            });
        }
    });
    results.into_iter().flatten().collect()
}

/// Contexts of one chunk (spec §8): reset at every chunk so chunks decode independently.
#[derive(Default)]
struct ChunkModels {
    key_delta: UIntModel,
    mode: UIntModel,
    direct: direct::Models,
    intensity: IntModel,
}

fn encode_chunk(points: &[Sorted], shape: &direct::Shape, intensity: Option<&[u16]>) -> (IndexEntry, Vec<u8>) {
    let mut enc = Encoder::new();
    let mut m = ChunkModels::default();
    let mut entry = IndexEntry {
        section_offset: 0,
        voxel_count: 0,
        point_count: points.len() as u32,
        voxel_min: [u32::MAX; 3],
        voxel_max: [0; 3],
    };
    let mut prev_key: Option<u64> = None;
    let mut prev_int = 0i64;
    let mut keys = Vec::new();
    let mut i = 0;
    while i < points.len() {
        let vkey = points[i].0;
        let mut j = i + 1;
        while j < points.len() && points[j].0 == vkey {
            j += 1;
        }
        m.key_delta.encode(&mut enc, prev_key.map_or(vkey, |p| vkey - p - 1));
        prev_key = Some(vkey);
        let v = unmorton(vkey);
        for a in 0..3 {
            entry.voxel_min[a] = entry.voxel_min[a].min(v[a]);
            entry.voxel_max[a] = entry.voxel_max[a].max(v[a]);
        }
        entry.voxel_count += 1;
        m.mode.encode(&mut enc, MODE_DIRECT);
        keys.clear();
        keys.extend(points[i..j].iter().map(|p| p.1));
        direct::encode(&mut enc, &mut m.direct, shape, &keys);
        if let Some(q) = intensity {
            for p in &points[i..j] {
                let v = q[p.2 as usize] as i64;
                m.intensity.encode(&mut enc, v - prev_int);
                prev_int = v;
            }
        }
        i = j;
    }
    (entry, enc.finish())
}

/// How to decode.
#[derive(Debug, Clone, Default)]
pub struct DecodeOptions {
    pub limits: Limits,
    /// Worker threads; 0 = all cores.
    pub threads: usize,
}

/// A decoded file: the cloud and the header it came with.
#[derive(Debug)]
pub struct Decoded {
    pub cloud: PointCloud,
    pub header: Header,
}

/// Decodes a whole `.pct` file.
pub fn decode(bytes: &[u8], opts: &DecodeOptions) -> Result<Decoded, DecodeError> {
    let budget = Budget::new(opts.limits);
    let file = container::parse(bytes, &budget)?;
    let h = &file.header;
    budget.charge_points(h.point_count)?;
    if h.has_intensity() {
        budget.charge("intensity", h.point_count, 4)?;
    }
    // Per chunk: keys (8 bytes) and cells while decoding.
    let largest = file.chunks.iter().map(|c| c.entry.point_count as u64).max().unwrap_or(0);
    budget.charge("chunk scratch", largest, 16 * opts.threads.max(1) as u64)?;
    let shape = direct::Shape::new(h.voxel_cells);
    let indexed: Vec<(usize, container::Chunk)> = file.chunks.iter().copied().enumerate().collect();
    let parts = parallel_map(&indexed, opts.threads, |(i, c)| decode_chunk(*i, c, h, &shape));
    let mut positions = Vec::with_capacity(h.point_count as usize);
    let mut intensity = h.has_intensity().then(|| Vec::with_capacity(h.point_count as usize));
    for part in parts {
        let (p, int) = part?;
        positions.extend_from_slice(&p);
        if let (Some(all), Some(int)) = (&mut intensity, int) {
            all.extend_from_slice(&int);
        }
    }
    let header = file.header.clone();
    Ok(Decoded { cloud: PointCloud { positions, intensity, las: file.las }, header })
}

type ChunkPoints = (Vec<[f64; 3]>, Option<Vec<f32>>);

fn decode_chunk(
    index: usize,
    chunk: &container::Chunk,
    h: &Header,
    shape: &direct::Shape,
) -> Result<ChunkPoints, DecodeError> {
    let offset = chunk.entry.section_offset;
    let err = |what: String| DecodeError::Chunk { chunk: index, offset, what };
    let e = &chunk.entry;
    let n = e.point_count as usize;
    let mut dec = Decoder::new(chunk.payload);
    let mut m = ChunkModels::default();
    let mut positions = Vec::with_capacity(n);
    let mut intensity = h.has_intensity().then(|| Vec::with_capacity(n));
    let mut keys = Vec::new();
    let mut prev_key: Option<u64> = None;
    let mut prev_int = 0i64;
    for voxel in 0..e.voxel_count {
        let delta = m.key_delta.decode(&mut dec);
        let vkey = match prev_key {
            None => Some(delta),
            Some(p) => p.checked_add(delta).and_then(|k| k.checked_add(1)),
        }
        .filter(|&k| k < 1 << 63)
        .ok_or_else(|| err(format!("voxel {voxel}: key overflows 63 bits")))?;
        prev_key = Some(vkey);
        let v = unmorton(vkey);
        if (0..3).any(|a| v[a] < e.voxel_min[a] || v[a] > e.voxel_max[a]) {
            return Err(err(format!("voxel {voxel} at {v:?} lies outside the chunk's indexed box")));
        }
        let mode = m.mode.decode(&mut dec);
        if mode != MODE_DIRECT {
            return Err(err(format!("voxel {voxel}: unsupported voxel mode {mode}")));
        }
        let voxels_left = (e.voxel_count - voxel - 1) as u64;
        let max_points = (n - positions.len()) as u64 - voxels_left;
        keys.clear();
        direct::decode(&mut dec, &mut m.direct, shape, max_points, &mut keys)
            .map_err(|d| err(format!("voxel {voxel}: {d:?}")))?;
        for &k in &keys {
            let c = shape.cell(k).ok_or_else(|| err(format!("voxel {voxel}: a point lies outside the voxel")))?;
            positions.push(std::array::from_fn(|a| {
                let q = v[a] as u64 * h.voxel_cells[a] as u64 + c[a] as u64;
                h.origin[a] + q as f64 * h.step
            }));
        }
        if let Some(int) = &mut intensity {
            for _ in 0..keys.len() {
                let q = prev_int.saturating_add(m.intensity.decode(&mut dec));
                if !(0..=65535).contains(&q) {
                    return Err(err(format!("voxel {voxel}: intensity {q} outside 0..65535")));
                }
                prev_int = q;
                int.push(dequantise_intensity(h.intensity_min, h.intensity_step, q as u16));
            }
        }
        if dec.overrun() {
            return Err(err(format!("voxel {voxel}: the range-coded stream ends early")));
        }
    }
    if positions.len() != n {
        return Err(err(format!("decoded {} points, the index says {n}", positions.len())));
    }
    Ok((positions, intensity))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn morton_inverts() {
        for v in [[0, 0, 0], [1, 2, 3], [(1 << 21) - 1, 0, 12345], [777, (1 << 21) - 1, (1 << 21) - 1]] {
            assert_eq!(unmorton(morton(v)), v);
        }
        assert_eq!(morton([1, 0, 0]), 1);
        assert_eq!(morton([0, 0, 1]), 4);
    }

    #[test]
    fn intensity_quantiser_is_exact_on_grids() {
        let ints: Vec<f32> = (0..300).map(|i| (i * 7 % 256) as f32).collect();
        let (lo, step) = intensity_quantiser(&ints);
        assert_eq!(step, 1.0);
        assert!(ints.iter().all(|&v| dequantise_intensity(lo, step, quantise_intensity(lo, step, v)) == v));
        let hundredths: Vec<f32> = (0..100).map(|i| i as f32 / 100.0).collect();
        let (lo, step) = intensity_quantiser(&hundredths);
        assert!(hundredths.iter().all(|&v| dequantise_intensity(lo, step, quantise_intensity(lo, step, v)) == v));
        let odd = [0.123_456_7f32, 1e6, -5.0];
        let (lo, step) = intensity_quantiser(&odd);
        for v in odd {
            let back = dequantise_intensity(lo, step, quantise_intensity(lo, step, v));
            assert!(((back - v).abs() as f64) <= step, "{v} -> {back}");
        }
    }

    fn sample() -> PointCloud {
        let mut seed = 3u64;
        let mut r = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let positions: Vec<[f64; 3]> = (0..5000).map(|_| [r() * 40.0 - 20.0, r() * 40.0 - 20.0, r() * 3.0]).collect();
        let intensity = Some((0..5000).map(|i| (i % 100) as f32 / 100.0).collect());
        PointCloud { positions, intensity, las: None }
    }

    #[test]
    fn round_trip_within_half_a_step_and_keeps_every_point() {
        let cloud = sample();
        for step in [0.001, 0.01, 0.1] {
            let opts = EncodeOptions { step, chunk_points: 1000, ..Default::default() };
            let bytes = encode(&cloud, &opts).unwrap();
            let d = decode(&bytes, &DecodeOptions::default()).unwrap();
            let o = d.header.origin;
            let cell = |p: &[f64; 3]| -> [i64; 3] { std::array::from_fn(|a| ((p[a] - o[a]) / step).round() as i64) };
            // The decoded points are exactly the input's grid cells, as a multiset.
            let mut want: Vec<_> = cloud.positions.iter().map(cell).collect();
            let mut got: Vec<_> = d.cloud.positions.iter().map(cell).collect();
            want.sort();
            got.sort();
            assert_eq!(want, got, "step {step}");
            // And each cell centre is within step / 2 of its input point.
            for p in &cloud.positions {
                let c = cell(p);
                for a in 0..3 {
                    assert!((o[a] + c[a] as f64 * step - p[a]).abs() <= step / 2.0 + 1e-9);
                }
            }
        }
    }

    #[test]
    fn output_is_identical_for_any_thread_count() {
        let cloud = sample();
        let one = encode(&cloud, &EncodeOptions { threads: 1, chunk_points: 700, ..Default::default() }).unwrap();
        let four = encode(&cloud, &EncodeOptions { threads: 4, chunk_points: 700, ..Default::default() }).unwrap();
        assert_eq!(one, four);
        let a = decode(&one, &DecodeOptions { threads: 1, ..Default::default() }).unwrap();
        let b = decode(&one, &DecodeOptions { threads: 3, ..Default::default() }).unwrap();
        assert_eq!(a.cloud, b.cloud);
    }

    #[test]
    fn empty_cloud_round_trips() {
        let bytes = encode(&PointCloud::default(), &EncodeOptions::default()).unwrap();
        let d = decode(&bytes, &DecodeOptions::default()).unwrap();
        assert!(d.cloud.is_empty());
    }

    #[test]
    fn non_finite_is_rejected_with_its_index() {
        let mut cloud = sample();
        cloud.positions[42][1] = f64::NAN;
        let e = encode(&cloud, &EncodeOptions::default()).unwrap_err();
        assert!(e.to_string().contains("point 42"), "{e}");
    }
}
