//! Encoding a [`PointCloud`] into `.pct` bytes and back (spec §8, §10).
//!
//! The encoder quantises positions to a grid of `step` metres anchored at the bounding-box minimum,
//! groups the cells into voxels of `voxel_cells` steps, orders voxels by Morton key, cuts the voxel
//! sequence into chunks of about `chunk_points` points, and codes each chunk independently (in
//! parallel; the bytes do not depend on the thread count).

pub mod direct;
pub mod learned;
pub mod refine;
pub mod region;
pub mod scan;

use crate::cloud::PointCloud;
use crate::container::raw::IndexEntry;
use crate::container::{
    self, ContainerError, Header, LearnedQuant, ATTR_CLASSIFICATION, ATTR_COLOUR, ATTR_FLAGS, ATTR_INTENSITY,
    ATTR_INTENSITY_BY_CELL, ATTR_RETURNS, MAX_VOXEL_CELLS, MAX_VOXEL_COORD, PARTITION_GRID, PARTITION_SCAN,
};
use crate::entropy::{BitModel, Decoder, Encoder, IntModel, UIntModel};
use crate::learned::Model;
use crate::limits::{Budget, Limits, SharedReserve};
use std::sync::Arc;

/// Precisions (metres) from which `pct-enc` offers voxels to the learned transform by default. On
/// KITTI `val`, at equal rate, it gains ~1.5 dB D1 over direct coding at 15 cm and ~2 dB at 20-30
/// cm, but only ~0.3 dB at 10 cm (not worth 25x the encoding time) and nothing at 5 cm or finer.
pub const LEARNED_DEFAULT_MIN_STEP: f64 = 0.15;
/// The shipped model `pct-enc` uses by default: l = 9 did best on `val` (longer codes cost more
/// bits than they save).
pub const LEARNED_DEFAULT_CODE_LEN: usize = 9;

/// How to encode.
#[derive(Debug, Clone)]
pub struct EncodeOptions {
    /// Quantisation step in metres (`--precision`): every coordinate of a direct voxel is within
    /// step / 2 of the input.
    pub step: f64,
    /// Voxel edge lengths in metres, rounded to whole steps; `None`: when voxels are offered to a
    /// model, [`OFFERED_VOXEL_SIZE`] with a refinement filter and [`LEARNED_VOXEL_SIZE`] without,
    /// else [`DIRECT_VOXEL_SIZE`].
    pub voxel_size: Option<[f64; 3]>,
    /// Target points per chunk (the unit of parallelism and of random access).
    pub chunk_points: usize,
    /// Code intensity when the cloud has it.
    pub intensity: bool,
    /// Worker threads; 0 = all cores. Output bytes do not depend on it.
    pub threads: usize,
    /// Informative source-format code for the header (spec §3 `source_format`).
    pub source_format: u8,
    /// The learned transform: when set, each voxel is coded in the mode (direct or learned) of
    /// lower rate-distortion cost, and the model's hash goes into the header.
    pub learned: Option<Arc<Model>>,
    /// Rate-distortion trade-off of the mode decision, in units of step² per bit (spec §8.2).
    pub rd_lambda: f64,
    /// Quantisation of learned pieces; `None`: [`learned::default_quant`] for the grid step.
    pub learned_quant: Option<LearnedQuant>,
    /// Keep one point per occupied cell (at the mean of the cell's input points, with their mean
    /// intensity), as G-PCC does by default, instead of coding how many points share each cell.
    /// The file then holds fewer points than the input; D1 and Chamfer do not change for direct
    /// voxels, and at coarse steps most points are duplicates (74 % at 20 cm on KITTI).
    pub merge_duplicates: bool,
    /// The refinement filter (spec §10.1) to name when it brings the direct voxels' points closer
    /// to the input than their cells' centres do (measured by the encoder on this cloud); `None`:
    /// never refine. Default: [`DEFAULT_REFINE_FILTER`] (filter 3).
    pub refine: Option<u8>,
    /// With `merge_duplicates` and filter 3 named, write a density table (spec §10.3) so that each
    /// merged cell decodes to about as many points as it merged, spread over its plane: D1 weighs
    /// every input point, so the decoded cloud should be as dense as the input where it was dense.
    pub density: bool,
    /// Code intensities by cell (spec §8.4, attribute bit 2, format 1.4); off: as 1.3 did, so
    /// that a 1.3 reader can read the file.
    pub intensity_by_cell: bool,
    /// Code classification when the cloud has it (spec §8.6, attribute bit 3, format 1.5); off:
    /// drop it, so that a 1.4 reader can read the file.
    pub classification: bool,
    /// Code LAS returns when the cloud has them (spec §8.7, attribute bit 4, format 1.5).
    pub returns: bool,
    /// Code LAS classification flags when the cloud has them (spec §8.8, attribute bit 5).
    pub flags: bool,
    /// Code colours when the cloud has them (spec §8.9, attribute bit 6).
    pub colour: bool,
    /// Also try scan order (spec §8.10, partition 1, format 1.7): the points in the input's own
    /// order, in spherical coordinates about the sensor, each predicted from the one before; kept
    /// when that file's D + λ R (`rd_lambda`) is lower than the grid file's, D the squared
    /// distances of the input points to where they decode. Only for clouds whose coded
    /// attributes are at most an intensity, without merging, and where no voxel chose the learned
    /// transform.
    pub scan: bool,
}

impl EncodeOptions {
    /// The voxel edge lengths `encode` uses: `voxel_size`, or the default for the mode.
    pub fn voxel_metres(&self) -> [f64; 3] {
        let offered = if self.refine.is_some() { OFFERED_VOXEL_SIZE } else { LEARNED_VOXEL_SIZE };
        self.voxel_size.unwrap_or(if self.learned.is_some() { offered } else { DIRECT_VOXEL_SIZE })
    }
}

impl Default for EncodeOptions {
    fn default() -> Self {
        EncodeOptions {
            step: 0.01,
            voxel_size: None,
            chunk_points: 32768,
            intensity: true,
            threads: 0,
            source_format: 0,
            learned: None,
            rd_lambda: LAMBDA_PER_STEP2,
            learned_quant: None,
            merge_duplicates: false,
            refine: Some(DEFAULT_REFINE_FILTER),
            density: true,
            intensity_by_cell: true,
            classification: true,
            returns: true,
            flags: true,
            colour: true,
            scan: true,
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
    #[error("point {index}: return {number} of {count} is outside 0..=15 (spec §8.7)")]
    InvalidReturns { index: usize, number: u8, count: u8 },
    #[error("point {index}: classification flags {flags:#04x} use bits above the four of spec §8.8")]
    InvalidFlags { index: usize, flags: u8 },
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

/// The paper's voxel (1 x 1 x 10 m), which the shipped models were trained on, and the voxel the
/// encoder offers them without refinement.
pub const LEARNED_VOXEL_SIZE: [f64; 3] = [1.0, 1.0, 10.0];
/// The voxel the encoder offers the models with a refinement filter: a voxel costs its key and its
/// trie's top levels however it is coded, and with refined direct coding so close to the learned
/// mode that overhead decides. On KITTI `val` with the l = 9 model and filter 3, at 15 / 20 / 30 /
/// 40 cm against direct coding at equal rate: -0.1 / -0.1 / +0.1 / +0.0 dB, where 1 x 1 x 10 m
/// voxels give -0.2 / -0.2 / +0.0 / +0.0 dB (doc/learned.md). Larger ones leave the models few
/// voxels (4 x 4 x 10 m: 27 of 6 000 at 20 cm).
pub const OFFERED_VOXEL_SIZE: [f64; 3] = [2.0, 2.0, 10.0];
/// The voxel for direct coding alone: larger voxels spend fewer bits on voxel keys and on the
/// top levels of each trie (KITTI `val`: -1.3 % at 1 cm, -4.5 % at 20 cm, -10 to -13 % merged
/// at 20-40 cm against 1 x 1 x 10 m; 32 m voxels gain under 1 % more), while a voxel stays small
/// enough that a chunk, which holds whole voxels, stays near `chunk_points`.
pub const DIRECT_VOXEL_SIZE: [f64; 3] = [8.0, 8.0, 40.0];

/// Squared error of refined direct points (filter 2, spec §10.1) relative to their cells' centres,
/// for the mode decision of merged files (elsewhere it measures the refined points themselves):
/// 0.78 to 0.79 on KITTI `val` at 15, 20 and 40 cm.
const REFINED_DIRECT_ERROR: f64 = 0.78;
/// The same for filter 3, which also spreads duplicates: 0.53 / 0.40 / 0.30 at 10 / 20 / 40 cm.
const SPREAD_DIRECT_ERROR: f64 = 0.4;

/// The refinement filter the encoder offers by default (spec §10.1).
pub const DEFAULT_REFINE_FILTER: u8 = refine::FILTER_SPREAD_3;

/// The encoder measures the refinement on every this many chunks (the first included): the
/// decision needs a sample, not the whole cloud, and the measurement costs as much as the filter.
const REFINE_SAMPLE_CHUNKS: usize = 4;
/// The encoder names a refinement filter only when it cuts the measured squared error by this
/// much: below it (fine steps, where cells hold single points: 2.5 % at 1 cm on KITTI) the gain
/// (0.1 dB) is not worth the decoding time (+30 ms a sweep) and a file that needs 1.2.
const REFINE_MIN_GAIN: f64 = 0.05;

/// Voxel mode codes (spec §8.2).
const MODE_DIRECT: u64 = 0;
const MODE_LEARNED: u64 = 1;

/// Rate-distortion trade-off of the mode decision (spec §8.2, informative): a bit is worth
/// `LAMBDA_PER_STEP2 * step²` m² of summed squared error, the slope of the direct mode's own
/// rate-distortion curve at that step (uniform quantiser, 3 dimensions: 2 ln 2 / 3 * step² / 4).
pub const LAMBDA_PER_STEP2: f64 = 0.1155;
/// Voxels with fewer points stay direct: the model was not trained on them and side information
/// alone costs more than direct coding.
const LEARNED_MIN_POINTS: usize = 8;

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
    for (cell, &size) in cells.iter_mut().zip(&opts.voxel_metres()) {
        let c = (size / opts.step).round();
        if !(c >= 1.0 && c <= MAX_VOXEL_CELLS as f64) {
            return Err(EncodeError::InvalidOption {
                option: "voxel-size",
                reason: format!(
                    "{} m is {} steps of {} m; it must be 1 to {} steps",
                    size, c, opts.step, MAX_VOXEL_CELLS
                ),
            });
        }
        *cell = c as u32;
    }
    if let Some(index) = cloud.positions.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(EncodeError::NonFinite { index, value: cloud.positions[index] });
    }
    if cloud.len() > u32::MAX as usize {
        return Err(EncodeError::TooManyPoints(cloud.len()));
    }
    let coded_returns = cloud.returns.iter().filter(|_| opts.returns).flatten();
    if let Some((index, r)) = coded_returns.enumerate().find(|(_, r)| r[0] > 15 || r[1] > 15) {
        return Err(EncodeError::InvalidReturns { index, number: r[0], count: r[1] });
    }
    let coded_flags = cloud.flags.iter().filter(|_| opts.flags).flatten();
    if let Some((index, &flags)) = coded_flags.enumerate().find(|(_, &f)| f > 15) {
        return Err(EncodeError::InvalidFlags { index, flags });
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
    let intensity = cloud.intensity.as_ref().filter(|v| opts.intensity && v.len() == cloud.len());
    let (int_min, int_step) = intensity.map_or((0.0, 0.0), |v| intensity_quantiser(v));
    let mut values = Quantised {
        intensity: intensity.map(|v| v.iter().map(|&x| quantise_intensity(int_min, int_step, x)).collect()),
        class: cloud.classification.as_ref().filter(|v| opts.classification && v.len() == cloud.len()).cloned(),
        // Spec §8.7: number of returns × 16 + return number.
        returns: cloud
            .returns
            .as_ref()
            .filter(|v| opts.returns && v.len() == cloud.len())
            .map(|v| v.iter().map(|r| r[1] << 4 | r[0]).collect()),
        flags: cloud.flags.as_ref().filter(|v| opts.flags && v.len() == cloud.len()).cloned(),
        colour: None,
    };
    // Spec §8.9: 8-bit colours (each channel a multiple of 257, as 8-bit sources are read) are
    // coded divided by 257.
    let colour = cloud.colour.as_ref().filter(|v| opts.colour && v.len() == cloud.len());
    let colour_bits = match colour {
        None => 0,
        Some(c) if c.iter().flatten().all(|&x| x % 257 == 0) => 8,
        Some(_) => 16,
    };
    let colour_unit = if colour_bits == 8 { 257 } else { 1 };
    values.colour = colour.map(|c| c.iter().map(|rgb| rgb.map(|x| x / colour_unit)).collect());
    // Attribute bit 2 (spec §8.4) whenever intensity is coded, unless the caller needs a 1.3 file.
    let attributes = Attributes {
        intensity: values.intensity.is_some(),
        by_cell: values.intensity.is_some() && opts.intensity_by_cell,
        class: values.class.is_some(),
        returns: values.returns.is_some(),
        flags: values.flags.is_some(),
        colour: values.colour.is_some(),
        colour_max: if colour_bits == 8 { 255 } else { u16::MAX },
    };
    // A cell's points in increasing intensity, then class, returns, flags, colour (spec §8.4,
    // §8.6 - §8.9):
    // which of them had which value is lost anyway (they decode to one cell), and their intensity
    // deltas are then small and never negative, their other values mostly the previous one's.
    order.sort_unstable();
    if attributes.any() {
        for run in order.chunk_by_mut(|a, b| (a.0, a.1) == (b.0, b.1)).filter(|r| r.len() > 1) {
            run.sort_unstable_by_key(|&(_, _, i)| {
                let v = values.at(i);
                (v.intensity, v.class, v.returns, v.flags, v.colour, i)
            });
        }
    }
    // Merging: direct voxels code the merged cells, learned offers still see every input point
    // (a learned piece costs the same whatever its point count, and the model was trained on raw
    // sweeps), so keep the unmerged order too.
    let mut unmerged: Option<(Vec<Sorted>, Quantised)> = None;
    let merged;
    // With merging: each kept point's first input point and how many it merged.
    let mut merged_runs: Vec<(u32, u32)> = Vec::new();
    let positions: &[[f64; 3]] = if opts.merge_duplicates {
        if opts.learned.is_some() {
            unmerged = Some((order.clone(), values.clone()));
        }
        let m = merge_duplicates(&mut order, &cloud.positions, &values);
        merged = m.positions;
        values = m.values;
        merged_runs = m.runs;
        &merged
    } else {
        &cloud.positions
    };

    let (chunks, voxel_count) = cut_chunks(&order, opts.chunk_points);
    if chunks.iter().any(|c| c.1 - c.0 > u32::MAX as usize) {
        return Err(EncodeError::TooManyPoints(cloud.len()));
    }

    let geometry = Geometry { origin: lo, step: opts.step, cells };
    let learned = opts.learned.as_deref();
    let quant = opts.learned_quant.unwrap_or_else(|| learned::default_quant(opts.step));
    let indexed: Vec<(usize, (usize, usize))> = chunks.iter().copied().enumerate().collect();
    let refine_threads = (worker_count(opts.threads, usize::MAX) / chunks.len().max(1)).max(1);
    let coded = parallel_map(&indexed, opts.threads, |&(k, (s, e))| {
        let model = learned.map(|m| (m, quant));
        let input = ChunkInput { points: &order[s..e], positions, values: &values, attributes };
        let unmerged = unmerged.as_ref().map(|(raw, raw_values)| {
            // The same voxels' points before merging: both orders sort by voxel key first.
            let from = raw.partition_point(|p| p.0 < order[s].0);
            let to = raw.partition_point(|p| p.0 <= order[e - 1].0);
            ChunkInput { points: &raw[from..to], positions: &cloud.positions, values: raw_values, attributes }
        });
        // Measure on every fourth chunk, on the threads the chunks leave idle.
        let measure = (k % REFINE_SAMPLE_CHUNKS == 0).then_some(refine_threads);
        let filter = opts.refine.and_then(refine::Filter::get).map(|f| (f, measure));
        encode_chunk(&input, unmerged.as_ref(), &shape, &geometry, model, opts.rd_lambda, filter)
    });
    // Spec §10.1: refine when, over the chunks measured, the refined positions of the coded points
    // are clearly closer to them than their cells' centres.
    let (centre_sse, refined_sse) = coded.iter().fold((0.0, 0.0), |(c, r), x| (c + x.3[0], r + x.3[1]));
    let helps = refined_sse < (1.0 - REFINE_MIN_GAIN) * centre_sse;
    let refine = opts.refine.filter(|&id| refine::Filter::get(id).is_some() && helps);
    let any_learned = learned.is_some() && coded.iter().any(|c| c.2[1] > 0);
    let header = Header {
        version_minor: 0,
        // Learned voxels of a merged file decode to their unmerged point count.
        point_count: coded.iter().map(|c| c.0.point_count as u64).sum(),
        voxel_count,
        chunk_count: chunks.len() as u32,
        partition: PARTITION_GRID,
        attributes: if attributes.intensity { ATTR_INTENSITY } else { 0 }
            | if attributes.by_cell { ATTR_INTENSITY_BY_CELL } else { 0 }
            | if attributes.class { ATTR_CLASSIFICATION } else { 0 }
            | if attributes.returns { ATTR_RETURNS } else { 0 }
            | if attributes.flags { ATTR_FLAGS } else { 0 }
            | if attributes.colour { ATTR_COLOUR } else { 0 },
        source_format: opts.source_format,
        origin: lo,
        bbox_min: lo,
        bbox_max: hi,
        step: opts.step,
        voxel_cells: cells,
        intensity_min: int_min,
        intensity_step: int_step,
        colour_bits,
        // Only a file that holds learned voxels needs (and names) the model: a decoder without it
        // can still read a file where every voxel chose direct coding.
        model_hash: learned.filter(|_| any_learned).map_or([0; 32], |m| m.hash()),
        learned_quant: any_learned.then_some(quant),
    };
    let coded: Vec<(IndexEntry, Vec<u8>)> = coded.into_iter().map(|(e, b, _, _)| (e, b)).collect();
    let spreads = refine.and_then(refine::Filter::get).is_some_and(|f| f.spreads());
    let density = (opts.density && spreads && !merged_runs.is_empty())
        .then(|| density_table(&cloud.positions, &merged_runs, lo, hi, opts.step))
        .flatten();
    let grid = container::write(&header, cloud.las.as_ref(), refine, density.as_ref(), &coded);
    let scan_eligible = opts.scan
        && !any_learned
        && !opts.merge_duplicates
        && !attributes.class
        && !attributes.returns
        && !attributes.flags
        && !attributes.colour;
    if scan_eligible {
        let intensity = values.intensity.as_deref();
        if let Some((scan, scan_sse)) = encode_scan(cloud, opts, &header, grid.len(), intensity) {
            // Spec §8.10 (informative): the file of lower D + λ R, D the summed squared distance
            // of each input point to where it decodes (on the grid its cell's centre, times what
            // the measured chunks say the filter saves when one is named), R its bits.
            let d2 = |p: &[f64; 3], q: [f64; 3]| (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f64>();
            let centres: f64 = cloud
                .positions
                .iter()
                .map(|p| d2(p, std::array::from_fn(|a| lo[a] + ((p[a] - lo[a]) / opts.step).round() * opts.step)))
                .sum();
            let grid_sse =
                if refine.is_some() && centre_sse > 0.0 { centres * refined_sse / centre_sse } else { centres };
            let lambda = opts.rd_lambda * opts.step * opts.step * 8.0;
            // Only a smaller file: the grid's D is an estimate, and it overstates a refined
            // grid's error against D1, which takes nearest neighbours.
            if scan.len() < grid.len()
                && scan_sse + lambda * (scan.len() as f64) < grid_sse + lambda * (grid.len() as f64)
            {
                return Ok(scan);
            }
        }
    }
    Ok(grid)
}

/// The cloud in scan order (spec §8.10): chunks of `chunk_points` consecutive input points, each
/// indexed with the box of the grid cells its decoded points fall in (clamped to the grid, which
/// a decoded point may leave by up to 0.87 step: the region rule's margin of one step, §6.1,
/// covers it). `None` when a point lies 2^24 steps or more from the centre.
fn encode_scan(
    cloud: &PointCloud,
    opts: &EncodeOptions,
    grid: &Header,
    grid_bytes: usize,
    intensity: Option<&[u16]>,
) -> Option<(Vec<u8>, f64)> {
    // A sample first: 8 runs of 4096 consecutive points spread over the cloud, each coded on its
    // own about the search's best start. Where they need 30 % more bits a point than the grid file
    // (coarse steps, where a cell stands for many points), neither the search for the sensor nor
    // the rest is worth its time.
    let search = scan::CentreSearch::new(&cloud.positions, (grid.bbox_min, grid.bbox_max), opts.step);
    let quantise = |p: &[[f64; 3]], c: [f64; 3]| {
        p.iter()
            .map(|&p| scan::quantise([p[0] - c[0], p[1] - c[1], p[2] - c[2]], opts.step))
            .collect::<Option<Vec<_>>>()
    };
    const RUN: usize = 4096;
    // A sweep not written ring after ring searches by the beam layout's cost, and is sampled about
    // the centre that search ends at: its starts may be metres from the sensor. Where its best
    // start costs twice the grid's bits a point (no rings, as a Livox's sweep), it keeps the grid.
    let n = cloud.len();
    let beam_centre = match search.beam_ordered() {
        true if search.beam_bits_per_point() > 2.0 * grid_bytes as f64 * 8.0 / n as f64 => return None,
        true => Some(search.refine()),
        false => None,
    };
    let sensor = beam_centre.and_then(|c| scan::sensor::find(&cloud.positions, c));
    if n >= 16 * RUN {
        let rough = beam_centre.unwrap_or_else(|| search.rough());
        let mut sample_bytes = 0;
        for i in 0..8 {
            let s = i * (n - RUN) / 7;
            let run = quantise(&cloud.positions[s..s + RUN], rough)?;
            let values = intensity.map(|v| &v[s..s + RUN]);
            let by_lag = scan::encode_chunk_lag(rough, &run, values, false).len();
            let by_beams = sensor.as_ref().map(|b| scan::encode_chunk_beams(rough, &run, values, b.chunk(s, s + RUN)));
            sample_bytes += by_beams.map_or(by_lag, |b| b.len().min(by_lag));
        }
        if sample_bytes as f64 / (8 * RUN) as f64 > 1.3 * grid_bytes as f64 / n as f64 {
            return None;
        }
    }
    let centre = beam_centre.unwrap_or_else(|| search.refine());
    let points = quantise(&cloud.positions, centre)?;
    let size = opts.chunk_points.max(1);
    let ranges: Vec<(usize, usize)> =
        (0..points.len()).step_by(size).map(|s| (s, (s + size).min(points.len()))).collect();
    let cells = grid.voxel_cells;
    let coded = parallel_map(&ranges, opts.threads, |&(s, e)| {
        let (chunk, values) = (&points[s..e], intensity.map(|v| &v[s..e]));
        let by_lag = scan::encode_chunk_lag(centre, chunk, values, false);
        // The beam layout where it is smaller, counting the byte a 1.9 chunk may spend on its layout.
        let by_beams = sensor
            .as_ref()
            .map(|b| scan::encode_chunk_beams(centre, chunk, values, b.chunk(s, e)))
            .filter(|b| b.len() < by_lag.len());
        let (mut lo, mut hi) = ([u32::MAX; 3], [0u32; 3]);
        let mut sse = 0.0;
        for (i, &p) in points.iter().enumerate().take(e).skip(s) {
            let x = scan::position(centre, p, opts.step);
            sse += (0..3).map(|a| (x[a] - cloud.positions[i][a]).powi(2)).sum::<f64>();
            for a in 0..3 {
                let q = ((x[a] - grid.origin[a]) / opts.step).floor().max(0.0) as u64;
                let v = (q / cells[a] as u64).min(MAX_VOXEL_COORD as u64 - 1) as u32;
                lo[a] = lo[a].min(v);
                hi[a] = hi[a].max(v);
            }
        }
        let entry =
            IndexEntry { section_offset: 0, voxel_count: 1, point_count: (e - s) as u32, voxel_min: lo, voxel_max: hi };
        (entry, by_lag, by_beams, sse)
    });
    let sse: f64 = coded.iter().map(|c| c.3).sum();
    // A 1.9 file when any chunk takes the beam layout: then every chunk names its layout.
    let layouts = coded.iter().any(|c| c.2.is_some());
    let coded: Vec<(IndexEntry, Vec<u8>)> = coded
        .into_iter()
        .zip(&ranges)
        .map(|((entry, by_lag, by_beams, _), &(s, e))| match by_beams {
            Some(bytes) => (entry, bytes),
            None if layouts => {
                (entry, scan::encode_chunk_lag(centre, &points[s..e], intensity.map(|v| &v[s..e]), true))
            }
            None => (entry, by_lag),
        })
        .collect();
    let header = Header {
        version_minor: if layouts { container::SCAN_LAYOUTS_MINOR } else { 0 },
        voxel_count: coded.len() as u64,
        chunk_count: coded.len() as u32,
        partition: PARTITION_SCAN,
        attributes: if intensity.is_some() { ATTR_INTENSITY } else { 0 },
        ..grid.clone()
    };
    Some((container::write(&header, cloud.las.as_ref(), None, None, &coded), sse))
}

/// Cuts the sorted points into chunks of whole voxels of about `chunk_points` points (spec §6,
/// informative); returns each chunk's range of `order` and the number of voxels. Of the voxel
/// boundaries that leave a chunk between half and one and a half times `chunk_points`, it cuts at
/// the one between the largest aligned Morton blocks (the highest bit in which the keys on either
/// side differ), nearest `chunk_points` among those: a chunk then covers few whole blocks of the
/// octree, so its indexed box stays compact and a region query (§6.1) decodes few chunks. Where
/// no boundary qualifies (a voxel larger than that), it cuts after the first voxel that brings the
/// chunk to `chunk_points`.
fn cut_chunks(order: &[Sorted], chunk_points: usize) -> (Vec<(usize, usize)>, u64) {
    let mut starts = Vec::new();
    let mut i = 0;
    while i < order.len() {
        starts.push(i);
        let key = order[i].0;
        while i < order.len() && order[i].0 == key {
            i += 1;
        }
    }
    let target = chunk_points.max(1);
    let (low, high) = (target.div_ceil(2), target + target / 2);
    let end_of = |v: usize| starts.get(v).copied().unwrap_or(order.len());
    let mut chunks = Vec::new();
    let mut first = 0;
    while first < starts.len() {
        let begin = starts[first];
        // (level, distance from the target, end voxel) of the best boundary so far.
        let mut best: Option<(u32, usize, usize)> = None;
        let mut fallback = None;
        for v in first + 1..=starts.len() {
            let count = end_of(v) - begin;
            if fallback.is_none() && count >= target {
                fallback = Some(v);
            }
            if count > high {
                break;
            }
            if count >= low {
                // The end of the cloud counts as the highest level.
                let level = match starts.get(v) {
                    Some(&s) => 64 - (order[s - 1].0 ^ order[s].0).leading_zeros(),
                    None => 65,
                };
                let distance = count.abs_diff(target);
                if best.is_none_or(|(l, d, _)| level > l || (level == l && distance < d)) {
                    best = Some((level, distance, v));
                }
            }
        }
        let end = best.map(|b| b.2).or(fallback).unwrap_or(starts.len());
        chunks.push((begin, end_of(end)));
        first = end;
    }
    (chunks, starts.len() as u64)
}

/// Spec §10.3: the density table of the merged cells (`runs`: each one's first input point and
/// count; the cells of learned voxels count too, they are few and merge like their neighbours).
/// Ranges are measured from the centre that predicts the counts best of: the coordinates' origin,
/// where a sweep in its sensor's frame has its sensor; the middle of the bounding box; and the
/// centroid of the densest 1 % of cells, which for a sweep moved into a map frame lie around the
/// sensor.
fn density_table(
    positions: &[[f64; 3]],
    runs: &[(u32, u32)],
    lo: [f64; 3],
    hi: [f64; 3],
    step: f64,
) -> Option<container::Density> {
    let cell = |i: u32| -> [u64; 3] {
        let p = &positions[i as usize];
        std::array::from_fn(|a| ((p[a] - lo[a]) / step).round() as u32 as u64)
    };
    let cells: Vec<([u64; 3], u64)> = runs.iter().map(|&(i, n)| (cell(i), n as u64)).collect();
    let mut counts: Vec<u64> = cells.iter().map(|c| c.1).collect();
    let top = counts.len() - 1 - (counts.len() - 1) / 100;
    let threshold = *counts.select_nth_unstable(top).1;
    let (mut sum, mut n) = ([0.0; 3], 0.0);
    for &(i, count) in runs {
        if count as u64 >= threshold {
            (0..3).for_each(|a| sum[a] += positions[i as usize][a]);
            n += 1.0;
        }
    }
    let dense = sum.map(|s| s / n);
    let middle = std::array::from_fn(|a| (lo[a] + hi[a]) / 2.0);
    refine::choose_density(&cells, &[[0.0; 3], middle, dense], lo, step)
}

/// The points `encode` keeps with [`EncodeOptions::merge_duplicates`] at this `step`: one per
/// occupied cell of the grid anchored at the bounding-box minimum, at the mean of the cell's points
/// (summed in input order, as the encoder does), in increasing cell order. Training uses it to
/// see the pieces the encoder will offer the model.
pub fn merged_positions(positions: &[[f64; 3]], step: f64) -> Vec<[f64; 3]> {
    let Some(&first) = positions.first() else { return Vec::new() };
    let lo = positions.iter().fold(first, |lo, p| std::array::from_fn(|a| lo[a].min(p[a])));
    let cell = |p: &[f64; 3], a: usize| ((p[a] - lo[a]) / step).round() as u32 as u64;
    // Any key that is equal exactly for equal cells will do: the cell itself.
    let mut order: Vec<Sorted> =
        positions.iter().enumerate().map(|(i, p)| (cell(p, 0) << 32 | cell(p, 1), cell(p, 2), i as u32)).collect();
    order.sort_unstable();
    merge_duplicates(&mut order, positions, &Quantised::default()).positions
}

/// Per-point attribute values as the encoder codes them (spec §8.4, §8.6, §8.7), each `None` when
/// not coded.
#[derive(Clone, Default)]
struct Quantised {
    intensity: Option<Vec<u16>>,
    class: Option<Vec<u8>>,
    /// Spec §8.7 symbols: number of returns × 16 + return number.
    returns: Option<Vec<u8>>,
    flags: Option<Vec<u8>>,
    /// Spec §8.9: coded colours (divided by 257 in an 8-bit file).
    colour: Option<Vec<[u16; 3]>>,
}

impl Quantised {
    /// Point `i`'s values, 0 for attributes not coded.
    fn at(&self, i: u32) -> PointValues {
        let i = i as usize;
        PointValues {
            intensity: self.intensity.as_ref().map_or(0, |v| v[i]),
            class: self.class.as_ref().map_or(0, |v| v[i]),
            returns: self.returns.as_ref().map_or(0, |v| v[i]),
            flags: self.flags.as_ref().map_or(0, |v| v[i]),
            colour: self.colour.as_ref().map_or([0; 3], |v| v[i]),
        }
    }
}

/// Merged points, which the merged `order`'s indices refer to.
struct Merged {
    positions: Vec<[f64; 3]>,
    values: Quantised,
    /// For each merged point, its first input point and how many input points it merged.
    runs: Vec<(u32, u32)>,
}

/// The most frequent of `values` (the smallest of those tied); `votes` is all zero before and after.
fn most_frequent(values: impl Iterator<Item = u8> + Clone, votes: &mut [u32; 256]) -> u8 {
    values.clone().for_each(|k| votes[k as usize] += 1);
    let most = values.clone().max_by_key(|&k| (votes[k as usize], std::cmp::Reverse(k)));
    values.for_each(|k| votes[k as usize] = 0);
    most.unwrap_or(0)
}

/// Replaces each run of points in one cell (equal voxel and in-voxel key in the sorted `order`) by
/// one point at their mean position with their mean quantised intensity and colour and their most
/// frequent class, returns and flags (the smallest of the most frequent).
fn merge_duplicates(order: &mut Vec<Sorted>, positions: &[[f64; 3]], values: &Quantised) -> Merged {
    let mut runs = Vec::new();
    let mut merged_positions = Vec::new();
    let mut merged = Quantised {
        intensity: values.intensity.as_ref().map(|_| Vec::new()),
        class: values.class.as_ref().map(|_| Vec::new()),
        returns: values.returns.as_ref().map(|_| Vec::new()),
        flags: values.flags.as_ref().map(|_| Vec::new()),
        colour: values.colour.as_ref().map(|_| Vec::new()),
    };
    let mut votes = [0u32; 256];
    let mut kept = 0;
    let mut i = 0;
    while i < order.len() {
        let mut j = i + 1;
        while j < order.len() && order[j].0 == order[i].0 && order[j].1 == order[i].1 {
            j += 1;
        }
        let run = &order[i..j];
        let n = run.len() as f64;
        let mut mean = [0.0; 3];
        for p in run {
            for (m, c) in mean.iter_mut().zip(&positions[p.2 as usize]) {
                *m += c / n;
            }
        }
        // The mean of points that round to one cell rounds to it too, up to the last bit; the cell
        // is taken from the key, so that bit cannot move the point to another cell.
        merged_positions.push(mean);
        runs.push((run[0].2, run.len() as u32));
        if let (Some(q), Some(out)) = (&values.intensity, merged.intensity.as_mut()) {
            let sum: u64 = run.iter().map(|p| q[p.2 as usize] as u64).sum();
            out.push(((sum + run.len() as u64 / 2) / run.len() as u64) as u16);
        }
        if let (Some(c), Some(out)) = (&values.class, merged.class.as_mut()) {
            out.push(most_frequent(run.iter().map(|p| c[p.2 as usize]), &mut votes));
        }
        if let (Some(r), Some(out)) = (&values.returns, merged.returns.as_mut()) {
            out.push(most_frequent(run.iter().map(|p| r[p.2 as usize]), &mut votes));
        }
        if let (Some(f), Some(out)) = (&values.flags, merged.flags.as_mut()) {
            out.push(most_frequent(run.iter().map(|p| f[p.2 as usize]), &mut votes));
        }
        if let (Some(c), Some(out)) = (&values.colour, merged.colour.as_mut()) {
            out.push(std::array::from_fn(|k| {
                let sum: u64 = run.iter().map(|p| c[p.2 as usize][k] as u64).sum();
                ((sum + run.len() as u64 / 2) / run.len() as u64) as u16
            }));
        }
        order[kept] = (order[i].0, order[i].1, kept as u32);
        kept += 1;
        i = j;
    }
    order.truncate(kept);
    Merged { positions: merged_positions, values: merged, runs }
}

/// How many threads [`parallel_map`] uses for `items` items when asked for `threads` (0 = all cores).
fn worker_count(threads: usize, items: usize) -> usize {
    let threads = if threads == 0 { std::thread::available_parallelism().map_or(1, |n| n.get()) } else { threads };
    threads.min(items).max(1)
}

/// Runs `f` over `items` on up to `threads` threads (0 = all cores), keeping the order.
fn parallel_map<T: Sync, R: Send>(items: &[T], threads: usize, f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let threads = worker_count(threads, items.len());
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
#[derive(Default, Clone)]
struct ChunkModels {
    /// Voxel key deltas (spec §8.1).
    key_delta: UIntModel,
    /// Voxel modes (spec §8.2).
    mode: UIntModel,
    /// The direct mode's contexts and the cells coded so far (spec §8.3).
    direct: direct::Models,
    /// Intensity deltas (spec §8.4).
    intensity: IntensityModels,
    /// Classes (spec §8.6).
    class: SymbolModels,
    /// Returns (spec §8.7).
    returns: SymbolModels,
    /// Classification flags (spec §8.8).
    flags: SymbolModels,
    /// Colours (spec §8.9).
    colour: ColourModels,
    /// The chunk's last direct points, which predict a starting point's attributes (§8.4, §8.6, §8.7).
    window: Window,
    /// The learned mode's contexts (spec §8.5), when the file has a model.
    learned: Option<learned::Models>,
}

/// What a point's attributes are predicted from (spec §8.4, §8.6, §8.7).
#[derive(Clone, Copy, PartialEq, Eq)]
enum PointKind {
    /// A learned point: from the previous point.
    Plain,
    /// A direct point in the same cell as the voxel's point before it: from that point, in
    /// contexts of its own (the encoder sorts a cell's points by intensity, class and returns, so
    /// such a point's intensity delta is small and not negative, its other values mostly the same).
    Continues,
    /// Any other direct point: from its nearest neighbours among the chunk's last direct points.
    Starts,
}

/// The direct points a cell-starting point is predicted from: the chunk's last ones (spec §8.4).
const INTENSITY_WINDOW: usize = 32;
const _: () = assert!(INTENSITY_WINDOW == 32, "the prediction keys hold an age in 5 bits");
/// Spec §8.4: a larger per-axis cell difference counts as this, so that a distance (three squares,
/// under 2^42) and an age (under 32) fit one u64 key.
const MAX_AXIS_DISTANCE: u64 = (1 << 20) - 1;

/// The chunk's last direct points (spec §8.4, §8.6, §8.7): global cell, quantised intensity,
/// class and returns symbol, a ring buffer whose newest entry is at
/// `(next + INTENSITY_WINDOW - 1) % INTENSITY_WINDOW`.
#[derive(Clone)]
struct Window {
    cells: [[u64; 3]; INTENSITY_WINDOW],
    intensity: [u16; INTENSITY_WINDOW],
    class: [u8; INTENSITY_WINDOW],
    returns: [u8; INTENSITY_WINDOW],
    flags: [u8; INTENSITY_WINDOW],
    colour: [[u16; 3]; INTENSITY_WINDOW],
    len: usize,
    next: usize,
}

impl Default for Window {
    fn default() -> Self {
        Window {
            cells: [[0; 3]; INTENSITY_WINDOW],
            intensity: [0; INTENSITY_WINDOW],
            class: [0; INTENSITY_WINDOW],
            returns: [0; INTENSITY_WINDOW],
            flags: [0; INTENSITY_WINDOW],
            colour: [[0; 3]; INTENSITY_WINDOW],
            len: 0,
            next: 0,
        }
    }
}

/// The (up to) three entries of the window nearest a point, nearest first, as slot indices.
#[derive(Clone, Copy, Default)]
struct Nearest {
    found: usize,
    slots: [usize; 3],
}

impl Nearest {
    /// The first three values, a missing one repeating the one before it (spec §8.4); `None`
    /// without neighbours.
    fn values<T: Copy>(&self, of: &[T; INTENSITY_WINDOW]) -> Option<[T; 3]> {
        let n1 = of[*self.slots.first().filter(|_| self.found > 0)?];
        let n2 = if self.found > 1 { of[self.slots[1]] } else { n1 };
        let n3 = if self.found > 2 { of[self.slots[2]] } else { n2 };
        Some([n1, n2, n3])
    }
}

impl Window {
    fn slot(&self, age: usize) -> usize {
        (self.next + INTENSITY_WINDOW - 1 - age) % INTENSITY_WINDOW
    }

    /// The three nearest by squared distance in cells (each axis's difference capped at 2^20 - 1),
    /// ties to the newer: the three smallest keys D × 32 + age, which are distinct, kept sorted
    /// without branches.
    fn nearest(&self, cell: [u64; 3]) -> Nearest {
        let mut k = [u64::MAX; 3];
        for age in 0..self.len {
            let c = &self.cells[self.slot(age)];
            let axis = |a: usize| c[a].abs_diff(cell[a]).min(MAX_AXIS_DISTANCE);
            let (dx, dy, dz) = (axis(0), axis(1), axis(2));
            let key = (dx * dx + dy * dy + dz * dz) << 5 | age as u64;
            k = [k[0].min(key), k[1].min(k[0].max(key)), k[2].min(k[1].max(key))];
        }
        let found = k.iter().filter(|&&x| x != u64::MAX).count();
        Nearest { found, slots: k.map(|key| self.slot((key & 31) as usize)) }
    }

    fn push(&mut self, cell: [u64; 3], v: PointValues) {
        let i = self.next;
        (self.cells[i], self.intensity[i], self.class[i]) = (cell, v.intensity, v.class);
        (self.returns[i], self.flags[i], self.colour[i]) = (v.returns, v.flags, v.colour);
        self.next = (self.next + 1) % INTENSITY_WINDOW;
        self.len = (self.len + 1).min(INTENSITY_WINDOW);
    }
}

/// Context classes (spec §8.4): the previous delta (its magnitude's bit length, 0 to 5) and value
/// (half its bit length, 0 to 3) for plain and continuing points; the neighbours' spread (its
/// bit length, 0 to 7, or 8 without neighbours) and the prediction (half its bit length) for
/// starting points.
const DELTA_CLASSES: usize = 6;
const LEVEL_CLASSES: usize = 4;
const SPREAD_CLASSES: usize = 9;
const CONTINUES_BASE: usize = DELTA_CLASSES * LEVEL_CLASSES;
const STARTS_BASE: usize = 2 * CONTINUES_BASE;
const INTENSITY_MODELS: usize = STARTS_BASE + SPREAD_CLASSES * LEVEL_CLASSES;

/// The intensity models of a chunk and what they predict from (spec §8.4).
#[derive(Clone)]
struct IntensityModels {
    models: Vec<IntModel>,
    prev: i64,
    prev_delta: i64,
}

impl Default for IntensityModels {
    fn default() -> Self {
        IntensityModels { models: vec![IntModel::default(); INTENSITY_MODELS], prev: 0, prev_delta: 0 }
    }
}

fn bit_length(v: u64) -> usize {
    (64 - v.leading_zeros()) as usize
}

impl IntensityModels {
    /// The prediction and the model index of a point (spec §8.4); `near` and `window` are used
    /// for a starting point only.
    fn predict(&self, kind: PointKind, near: &Nearest, window: &Window) -> (i64, usize) {
        let level = |v: i64| (bit_length(v.unsigned_abs()) / 2).min(LEVEL_CLASSES - 1);
        let d = bit_length(self.prev_delta.unsigned_abs()).min(DELTA_CLASSES - 1);
        let by_prev = d * LEVEL_CLASSES + level(self.prev);
        match kind {
            PointKind::Plain => (self.prev, by_prev),
            PointKind::Continues => (self.prev, CONTINUES_BASE + by_prev),
            PointKind::Starts => {
                let Some([n1, n2, n3]) = near.values(&window.intensity).map(|v| v.map(i64::from)) else {
                    return (self.prev, STARTS_BASE + (SPREAD_CLASSES - 1) * LEVEL_CLASSES + level(self.prev));
                };
                let median = n1.max(n2).min(n1.min(n2).max(n3));
                let spread = n1.abs_diff(n2).max(n1.abs_diff(n3));
                let s = bit_length(spread).min(SPREAD_CLASSES - 2);
                (median, STARTS_BASE + s * LEVEL_CLASSES + level(median))
            }
        }
    }

    fn update(&mut self, v: u16) {
        (self.prev, self.prev_delta) = (v as i64, v as i64 - self.prev);
    }

    fn encode(&mut self, enc: &mut Encoder, v: u16, kind: PointKind, near: &Nearest, window: &Window) {
        let (pred, i) = self.predict(kind, near, window);
        self.models[i].encode(enc, v as i64 - pred);
        self.update(v);
    }

    /// `None` when the decoded value leaves 0..=65535 (corrupt input).
    fn decode(&mut self, dec: &mut Decoder, kind: PointKind, near: &Nearest, window: &Window) -> Option<u16> {
        let (pred, i) = self.predict(kind, near, window);
        let v = u16::try_from(pred.checked_add(self.models[i].decode(dec))?).ok()?;
        self.update(v);
        Some(v)
    }
}

/// Context groups of the `same` flag (spec §8.6): plain, continuing, starting without neighbours,
/// and starting with one, two or three distinct values among the three nearest.
const CLASS_GROUPS: usize = 6;
/// Spec §8.6: where a starting point lies against its nearest neighbours in z (below all, between,
/// above all); 1 for the other points.
const CLASS_HEIGHTS: usize = 3;

/// The models of a byte-valued attribute of a chunk, the class (spec §8.6) or the returns symbol
/// (§8.7): whether a point's value is the predicted one, by context group, height class and
/// predicted value, and otherwise the value as 8 bits down a binary tree of contexts, one tree per
/// predicted value (a miss is mostly the other value of a pair, such as ground beside vegetation).
#[derive(Clone)]
struct SymbolModels {
    same: Vec<BitModel>,
    tree: Vec<BitModel>,
    prev: u8,
}

impl Default for SymbolModels {
    fn default() -> Self {
        SymbolModels {
            same: vec![BitModel::default(); CLASS_GROUPS * CLASS_HEIGHTS * 256],
            tree: vec![BitModel::default(); 256 * 255],
            prev: 0,
        }
    }
}

impl SymbolModels {
    /// The predicted value and the context group of a point (spec §8.6), `of` the window's
    /// values of this attribute.
    fn predict(&self, kind: PointKind, near: &Nearest, of: &[u8; INTENSITY_WINDOW]) -> (u8, usize) {
        match kind {
            PointKind::Plain => (self.prev, 0),
            PointKind::Continues => (self.prev, 1),
            PointKind::Starts => match near.values(of) {
                None => (self.prev, 2),
                // The majority of the three nearest, else the nearest.
                Some([n1, n2, n3]) => {
                    let distinct = 1 + (n2 != n1) as usize + (n3 != n1 && n3 != n2) as usize;
                    (if n2 == n3 { n2 } else { n1 }, 2 + distinct)
                }
            },
        }
    }

    /// The index of the `same` context (spec §8.6): a starting point's height class counts how
    /// many of the neighbours found lie in a lower z cell (none: 0, all: 2, some: 1).
    fn context(kind: PointKind, group: usize, pred: u8, near: &Nearest, window: &Window, cell: [u64; 3]) -> usize {
        let height = if kind == PointKind::Starts && near.found > 0 {
            let below = near.slots[..near.found].iter().filter(|&&s| window.cells[s][2] < cell[2]).count();
            if below == 0 {
                0
            } else if below == near.found {
                2
            } else {
                1
            }
        } else {
            1
        };
        (group * CLASS_HEIGHTS + height) * 256 + pred as usize
    }

    fn encode(&mut self, enc: &mut Encoder, c: u8, kind: PointKind, near: &Nearest, window: &Window, of: Values) {
        let (pred, g) = self.predict(kind, near, of.1);
        let cell = of.0;
        enc.bit(&mut self.same[Self::context(kind, g, pred, near, window, cell)], c == pred);
        if c != pred {
            let tree = &mut self.tree[pred as usize * 255..][..255];
            let mut node = 1usize;
            for b in (0..8).rev() {
                let bit = (c >> b) & 1 == 1;
                enc.bit(&mut tree[node - 1], bit);
                node = 2 * node + bit as usize;
            }
        }
        self.prev = c;
    }

    fn decode(&mut self, dec: &mut Decoder, kind: PointKind, near: &Nearest, window: &Window, of: Values) -> u8 {
        let (pred, g) = self.predict(kind, near, of.1);
        let cell = of.0;
        let c = if dec.bit(&mut self.same[Self::context(kind, g, pred, near, window, cell)]) {
            pred
        } else {
            let tree = &mut self.tree[pred as usize * 255..][..255];
            let mut node = 1usize;
            for _ in 0..8 {
                node = 2 * node + dec.bit(&mut tree[node - 1]) as usize;
            }
            (node - 256) as u8
        };
        self.prev = c;
        c
    }
}

/// Spec §8.9 context classes: for green, a plain or continuing point by the bit length of its
/// predecessor's green residual (0 to 8), a starting point by the bit length of its neighbours'
/// green spread (0 to 8) or 9 without neighbours; for red and blue, by kind (plain, continuing,
/// starting) and the bit length of the point's own green residual (0 to 9).
const GREEN_CLASSES: usize = 10;
const CHROMA_CLASSES: usize = 10;

/// The colour models of a chunk and what they predict from (spec §8.9).
#[derive(Clone)]
struct ColourModels {
    green: Vec<IntModel>,
    red: Vec<IntModel>,
    blue: Vec<IntModel>,
    prev: [u16; 3],
    prev_green_residual: i64,
}

impl Default for ColourModels {
    fn default() -> Self {
        ColourModels {
            green: vec![IntModel::default(); 3 * GREEN_CLASSES],
            red: vec![IntModel::default(); 3 * CHROMA_CLASSES],
            blue: vec![IntModel::default(); 3 * CHROMA_CLASSES],
            prev: [0; 3],
            prev_green_residual: 0,
        }
    }
}

impl ColourModels {
    /// The prediction (red, green, blue), the kind's index (plain 0, continuing 1, starting 2)
    /// and the green model's index of a point (spec §8.9).
    fn predict(&self, kind: PointKind, near: &Nearest, window: &Window) -> ([i64; 3], usize, usize) {
        let by_prev = bit_length(self.prev_green_residual.unsigned_abs()).min(GREEN_CLASSES - 2);
        let prev = self.prev.map(i64::from);
        match kind {
            PointKind::Plain => (prev, 0, by_prev),
            PointKind::Continues => (prev, 1, GREEN_CLASSES + by_prev),
            PointKind::Starts => {
                let Some([n1, n2, n3]) = near.values(&window.colour) else {
                    return (prev, 2, 2 * GREEN_CLASSES + GREEN_CLASSES - 1);
                };
                let median = |k: usize| {
                    let (a, b, c) = (n1[k] as i64, n2[k] as i64, n3[k] as i64);
                    a.max(b).min(a.min(b).max(c))
                };
                let g = [n1[1], n2[1], n3[1]].map(i64::from);
                let spread = g[0].abs_diff(g[1]).max(g[0].abs_diff(g[2]));
                let s = bit_length(spread).min(GREEN_CLASSES - 2);
                ([median(0), median(1), median(2)], 2, 2 * GREEN_CLASSES + s)
            }
        }
    }

    fn chroma_model(kind: usize, green_residual: i64) -> usize {
        kind * CHROMA_CLASSES + bit_length(green_residual.unsigned_abs()).min(CHROMA_CLASSES - 1)
    }

    fn encode(&mut self, enc: &mut Encoder, c: [u16; 3], kind: PointKind, near: &Nearest, window: &Window) {
        let (p, k, g) = self.predict(kind, near, window);
        let d = [0, 1, 2].map(|i| c[i] as i64 - p[i]);
        self.green[g].encode(enc, d[1]);
        let m = Self::chroma_model(k, d[1]);
        self.red[m].encode(enc, d[0] - d[1]);
        self.blue[m].encode(enc, d[2] - d[1]);
        (self.prev, self.prev_green_residual) = (c, d[1]);
    }

    /// `None` when a decoded channel leaves 0..=`max` (corrupt input).
    fn decode(
        &mut self,
        dec: &mut Decoder,
        kind: PointKind,
        near: &Nearest,
        window: &Window,
        max: u16,
    ) -> Option<[u16; 3]> {
        let (p, k, g) = self.predict(kind, near, window);
        let dg = self.green[g].decode(dec);
        let m = Self::chroma_model(k, dg);
        let dr = self.red[m].decode(dec).checked_add(dg)?;
        let db = self.blue[m].decode(dec).checked_add(dg)?;
        let channel = |p: i64, d: i64| p.checked_add(d).and_then(|v| u16::try_from(v).ok()).filter(|&v| v <= max);
        let c = [channel(p[0], dr)?, channel(p[1], dg)?, channel(p[2], db)?];
        (self.prev, self.prev_green_residual) = (c, dg);
        Some(c)
    }
}

/// A point's global cell and the window's values of the attribute being coded.
type Values<'a> = ([u64; 3], &'a [u8; INTENSITY_WINDOW]);

/// Which per-point attributes a chunk codes (spec §3 attribute bits 0, 2, 3 and 4).
#[derive(Clone, Copy)]
struct Attributes {
    intensity: bool,
    /// Attribute bit 2: direct points' intensities are predicted by cell and neighbours.
    by_cell: bool,
    class: bool,
    returns: bool,
    flags: bool,
    colour: bool,
    /// Spec §8.9: the largest coded colour channel value (255 or 65535).
    colour_max: u16,
}

impl Attributes {
    /// Whether the chunk keeps the window of its last direct points (spec §8.4, §8.6).
    fn window(self) -> bool {
        (self.intensity && self.by_cell) || self.class || self.returns || self.flags || self.colour
    }

    fn any(self) -> bool {
        self.intensity || self.class || self.returns || self.flags || self.colour
    }
}

/// One point's attribute values as coded: quantised intensity, class, returns symbol (spec
/// §8.7: number of returns × 16 + return number); 0 for those the file does not have.
#[derive(Clone, Copy, Default)]
struct PointValues {
    intensity: u16,
    class: u8,
    returns: u8,
    flags: u8,
    /// Coded red, green, blue (spec §8.9).
    colour: [u16; 3],
}

/// Codes one point's attributes (spec §8, step 4): its intensity, class and returns; `cell` is
/// the global cell of a direct point (`kind` not plain).
fn encode_attributes(
    enc: &mut Encoder,
    m: &mut ChunkModels,
    a: Attributes,
    kind: PointKind,
    cell: [u64; 3],
    v: PointValues,
) {
    let near = if kind == PointKind::Starts && a.window() { m.window.nearest(cell) } else { Nearest::default() };
    let w = &m.window;
    if a.intensity {
        let k = if a.by_cell { kind } else { PointKind::Plain };
        m.intensity.encode(enc, v.intensity, k, &near, w);
    }
    if a.class {
        m.class.encode(enc, v.class, kind, &near, w, (cell, &w.class));
    }
    if a.returns {
        m.returns.encode(enc, v.returns, kind, &near, w, (cell, &w.returns));
    }
    if a.flags {
        m.flags.encode(enc, v.flags, kind, &near, w, (cell, &w.flags));
    }
    if a.colour {
        m.colour.encode(enc, v.colour, kind, &near, w);
    }
    if kind != PointKind::Plain && a.window() {
        m.window.push(cell, v);
    }
}

/// Decodes one point's attributes (see [`encode_attributes`]); `None` for an intensity outside
/// 0..=65535 or a colour channel outside its range (corrupt input).
fn decode_attributes(
    dec: &mut Decoder,
    m: &mut ChunkModels,
    a: Attributes,
    kind: PointKind,
    cell: [u64; 3],
) -> Option<PointValues> {
    let near = if kind == PointKind::Starts && a.window() { m.window.nearest(cell) } else { Nearest::default() };
    let w = &m.window;
    let mut v = PointValues::default();
    if a.intensity {
        let k = if a.by_cell { kind } else { PointKind::Plain };
        v.intensity = m.intensity.decode(dec, k, &near, w)?;
    }
    if a.class {
        v.class = m.class.decode(dec, kind, &near, w, (cell, &w.class));
    }
    if a.returns {
        v.returns = m.returns.decode(dec, kind, &near, w, (cell, &w.returns));
    }
    if a.flags {
        v.flags = m.flags.decode(dec, kind, &near, w, (cell, &w.flags));
    }
    if a.colour {
        v.colour = m.colour.decode(dec, kind, &near, w, a.colour_max)?;
    }
    if kind != PointKind::Plain && a.window() {
        m.window.push(cell, v);
    }
    Some(v)
}

/// The grid a chunk's voxels sit on.
struct Geometry {
    origin: [f64; 3],
    step: f64,
    cells: [u32; 3],
}

impl Geometry {
    fn corner(&self, v: [u32; 3]) -> [f64; 3] {
        std::array::from_fn(|a| self.origin[a] + (v[a] as u64 * self.cells[a] as u64) as f64 * self.step)
    }
    fn voxel_size(&self) -> [f32; 3] {
        std::array::from_fn(|a| (self.cells[a] as f64 * self.step) as f32)
    }
}

/// Sum of squared distances from each point of `a` to its nearest point of `b` (brute force: a
/// piece holds at most the model's M points).
fn nn_sse(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    a.iter()
        .map(|p| {
            b.iter().map(|q| (0..3).map(|k| ((p[k] - q[k]) as f64).powi(2)).sum::<f64>()).fold(f64::INFINITY, f64::min)
        })
        .sum()
}

/// Half the summed squared nearest-neighbour distances both ways between `a` and `b`, the
/// distortion a voxel pays in the mode decision (spec §8.2, informative): brute force for small
/// sets, a k-d tree for large ones.
fn symmetric_sse(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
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
struct LearnedOffer {
    pieces: Vec<learned::AnalysedPiece>,
    quant: Vec<learned::QuantPiece>,
    cost: f64,
}

/// Closed loop: what the decoder would reconstruct in learned mode, its bits (estimated from the
/// chunk's contexts, as the direct offer's are) and its distortion, as J = D + lambda R.
fn learned_offer(
    model: &Model,
    m: &ChunkModels,
    voxel_points: &[[f32; 3]],
    geometry: &Geometry,
    lambda: f64,
) -> Option<LearnedOffer> {
    let lm = m.learned.as_ref()?;
    let pieces = learned::analyse(model, voxel_points, geometry.voxel_size(), geometry.step, &lm.quant())?;
    let quant: Vec<learned::QuantPiece> = pieces.iter().map(|p| p.quant.clone()).collect();
    let bits = learned::cost(lm, &quant) + m.mode.cost(MODE_LEARNED);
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

/// The points of one chunk: sorted entries whose indices refer to `positions` and `values`.
#[derive(Clone, Copy)]
struct ChunkInput<'a> {
    points: &'a [Sorted],
    positions: &'a [[f64; 3]],
    values: &'a Quantised,
    attributes: Attributes,
}

/// Codes one chunk; also returns how many voxels went to each mode and, with a refinement
/// `filter` (offered, and the threads to measure it with here, if at all), the summed squared
/// distance of its direct points to their cells' centres and to their refined positions (spec
/// §10.1). With merged duplicates, `unmerged` holds the same voxels' input points, which the
/// learned offers code instead.
fn encode_chunk(
    input: &ChunkInput,
    unmerged: Option<&ChunkInput>,
    shape: &direct::Shape,
    geometry: &Geometry,
    model: Option<(&Model, LearnedQuant)>,
    rd_lambda: f64,
    filter: Option<(&refine::Filter, Option<usize>)>,
) -> (IndexEntry, Vec<u8>, [u64; 2], [f64; 2]) {
    let (points, positions) = (input.points, input.positions);
    let mut enc = Encoder::new();
    let mut m =
        ChunkModels { learned: model.map(|(mo, q)| learned::Models::new(mo.code_len(), q)), ..Default::default() };
    let model = model.map(|(mo, _)| mo);
    let mut entry =
        IndexEntry { section_offset: 0, voxel_count: 0, point_count: 0, voxel_min: [u32::MAX; 3], voxel_max: [0; 3] };
    let lambda = rd_lambda * geometry.step * geometry.step;
    let mut modes = [0u64; 2];
    let mut prev_key: Option<u64> = None;
    let mut keys = Vec::new();
    // The direct points' grid cells and input indices, for the refinement's measurement.
    let (mut direct_cells, mut direct_inputs): (Vec<[u64; 3]>, Vec<u32>) = (Vec::new(), Vec::new());
    // With a model and a refinement filter (and every point kept): where each point of the chunk
    // would decode if every voxel were direct, so that the mode decision weighs a direct voxel by
    // its refined points (spec §10.1) as it weighs a learned one by its decoded pieces. (A voxel's
    // neighbours may go learned instead, which moves its refined points a little.)
    let refined_all: Option<Vec<[f64; 3]>> = match (model, filter) {
        (Some(_), Some((f, _))) if unmerged.is_none() => {
            let cells: Vec<[u64; 3]> = points
                .iter()
                .map(|p| {
                    let v = unmorton(p.0);
                    let c = shape.cell(p.1).unwrap_or([0; 3]);
                    std::array::from_fn(|a| v[a] as u64 * geometry.cells[a] as u64 + c[a] as u64)
                })
                .collect();
            Some(refined_positions(f, &cells, geometry.origin, geometry.step, 1))
        }
        _ => None,
    };
    let mut i = 0;
    // Cursor into `unmerged`, which holds the same voxels in the same order.
    let mut r = 0;
    while i < points.len() {
        let vkey = points[i].0;
        let mut j = i + 1;
        while j < points.len() && points[j].0 == vkey {
            j += 1;
        }
        // Spec §8.1: the first key, then each key minus its predecessor minus 1.
        m.key_delta.encode(&mut enc, prev_key.map_or(vkey, |p| vkey - p - 1));
        prev_key = Some(vkey);
        let v = unmorton(vkey);
        entry.voxel_min = std::array::from_fn(|a| entry.voxel_min[a].min(v[a]));
        entry.voxel_max = std::array::from_fn(|a| entry.voxel_max[a].max(v[a]));
        entry.voxel_count += 1;
        let voxel = &points[i..j];
        // The points a learned offer codes: the voxel's unmerged input points when merging.
        let offered = match unmerged {
            Some(u) => {
                while r < u.points.len() && u.points[r].0 < vkey {
                    r += 1;
                }
                let from = r;
                while r < u.points.len() && u.points[r].0 == vkey {
                    r += 1;
                }
                ChunkInput { points: &u.points[from..r], ..*u }
            }
            None => ChunkInput { points: voxel, ..*input },
        };
        let offer = match model {
            Some(model) if offered.points.len() >= LEARNED_MIN_POINTS => {
                let corner = geometry.corner(v);
                let local: Vec<[f32; 3]> = offered
                    .points
                    .iter()
                    .map(|p| std::array::from_fn(|a| (offered.positions[p.2 as usize][a] - corner[a]) as f32))
                    .collect();
                keys.clear();
                keys.extend(voxel.iter().map(|p| p.1));
                // Direct cost: what its cells would cost now, and its distortion.
                let bits = direct::cost(&mut m.direct, shape, v, &keys) + m.mode.cost(MODE_DIRECT);
                let d_direct = match &refined_all {
                    // The voxel's refined points against its input points, both ways.
                    Some(all) => {
                        let decoded: Vec<[f32; 3]> =
                            all[i..j].iter().map(|p| std::array::from_fn(|a| (p[a] - corner[a]) as f32)).collect();
                        symmetric_sse(&local, &decoded)
                    }
                    None => {
                        // The exact quantisation error (input points to their cells' centres; with
                        // merged cells both directions, as for the learned offer: also each cell's
                        // point to its nearest input point).
                        let err: Vec<f64> = offered
                            .points
                            .iter()
                            .zip(&local)
                            .map(|(p, l)| {
                                let c = shape.cell(p.1).unwrap_or([0; 3]);
                                (0..3).map(|a| (l[a] as f64 - c[a] as f64 * geometry.step).powi(2)).sum::<f64>()
                            })
                            .collect();
                        let d: f64 = if unmerged.is_some() {
                            let to_cells: f64 = err.iter().sum();
                            let mut from_cells = 0.0;
                            let mut k = 0;
                            while k < err.len() {
                                let key = offered.points[k].1;
                                let mut nearest = f64::INFINITY;
                                while k < err.len() && offered.points[k].1 == key {
                                    nearest = nearest.min(err[k]);
                                    k += 1;
                                }
                                from_cells += nearest;
                            }
                            0.5 * (to_cells + from_cells)
                        } else {
                            err.iter().sum()
                        };
                        // A refined merged voxel will be closer than its cells' centres (spec
                        // §10.1), but the density table that gives its cells their points back is
                        // not known yet: count the typical gain.
                        let refined = match filter {
                            Some((f, _)) if f.spreads() => SPREAD_DIRECT_ERROR,
                            Some(_) => REFINED_DIRECT_ERROR,
                            None => 1.0,
                        };
                        d * refined
                    }
                };
                let j_direct = d_direct + lambda * bits;
                learned_offer(model, &m, &local, geometry, lambda).filter(|o| o.cost < j_direct).map(|o| (o, local))
            }
            _ => None,
        };
        if let (Some((offer, local)), Some(lm)) = (offer, m.learned.as_mut()) {
            // Spec §8.5.
            m.mode.encode(&mut enc, MODE_LEARNED);
            learned::encode(&mut enc, lm, &offer.quant);
            modes[1] += 1;
            entry.point_count += local.len() as u32;
            if input.attributes.any() {
                // Each decoded point takes the attributes of its piece's nearest input point.
                for piece in &offer.pieces {
                    for d in &piece.decoded {
                        let d2 = |i: usize| -> f32 { (0..3).map(|k| (local[i][k] - d[k]).powi(2)).sum() };
                        let nearest = piece.indices.iter().copied().min_by(|&a, &b| d2(a).total_cmp(&d2(b)));
                        let i = offered.points[nearest.unwrap_or(0)].2;
                        let v = offered.values.at(i);
                        encode_attributes(&mut enc, &mut m, input.attributes, PointKind::Plain, [0; 3], v);
                    }
                }
            }
        } else {
            m.mode.encode(&mut enc, MODE_DIRECT);
            keys.clear();
            keys.extend(voxel.iter().map(|p| p.1));
            direct::encode(&mut enc, &mut m.direct, shape, v, &keys);
            if let Some((_, Some(_))) = filter {
                let corner: [u64; 3] = std::array::from_fn(|a| v[a] as u64 * geometry.cells[a] as u64);
                for p in voxel {
                    let c = shape.cell(p.1).unwrap_or([0; 3]);
                    direct_cells.push(std::array::from_fn(|a| corner[a] + c[a] as u64));
                    direct_inputs.push(p.2);
                }
            }
            modes[0] += 1;
            entry.point_count += voxel.len() as u32;
            // Spec §8.4, §8.6: the voxel's attributes, in its points' order (sorted by key, as
            // decoded).
            if input.attributes.any() {
                let corner: [u64; 3] = std::array::from_fn(|a| v[a] as u64 * geometry.cells[a] as u64);
                for (k, p) in voxel.iter().enumerate() {
                    let c = shape.cell(p.1).unwrap_or([0; 3]);
                    let cell = std::array::from_fn(|a| corner[a] + c[a] as u64);
                    let kind = if k > 0 && voxel[k - 1].1 == p.1 { PointKind::Continues } else { PointKind::Starts };
                    let v = input.values.at(p.2);
                    encode_attributes(&mut enc, &mut m, input.attributes, kind, cell, v);
                }
            }
        }
        i = j;
    }
    let sse = match filter {
        Some((f, Some(threads))) => refine_sse(f, &direct_cells, &direct_inputs, positions, geometry, threads),
        _ => [0.0; 2],
    };
    (entry, enc.finish(), modes, sse)
}

/// The squared distance of the points in `cells` (their grid cells) and `inputs` (their indices
/// into `positions`) to their cells' centres and to their refined positions (spec §10.1): with
/// duplicates spread, each point's distance to the nearest of its cell's first 32 decoded points
/// (D1 pairs points by distance, not by order).
fn refine_sse(
    filter: &refine::Filter,
    cells: &[[u64; 3]],
    inputs: &[u32],
    positions: &[[f64; 3]],
    g: &Geometry,
    threads: usize,
) -> [f64; 2] {
    let decoded = refined_positions(filter, cells, g.origin, g.step, threads);
    let d2 = |x: &[f64; 3], y: &[f64; 3]| (0..3).map(|a| (x[a] - y[a]).powi(2)).sum::<f64>();
    let mut sse = [0.0; 2];
    let mut start = 0;
    while start < cells.len() {
        let cell = cells[start];
        let end = start + cells[start..].iter().take_while(|&&c| c == cell).count();
        let centre: [f64; 3] = std::array::from_fn(|a| refine::coordinate(g.origin[a], cell[a], 0, g.step));
        let near = &decoded[start..end.min(start + 32)];
        for &i in &inputs[start..end] {
            let x = &positions[i as usize];
            sse[0] += d2(x, &centre);
            sse[1] += near.iter().map(|r| d2(x, r)).fold(f64::INFINITY, f64::min);
        }
        start = end;
    }
    sse
}

/// Spec §10.1 and §10.3 for a chunk's direct points, given their grid cells in decoding order
/// (the points of a cell adjacent): each cell's refined offset and plane, its coded point count
/// and the count it decodes to (raised by a density table).
struct Placement {
    distinct: Vec<[u64; 3]>,
    of_point: Vec<usize>,
    refined: Vec<refine::Refined>,
    count: Vec<u64>,
    target: Vec<u64>,
    /// Points the density table adds to the coded ones.
    extra: u64,
    /// Filter 3's half side, in cells.
    half_side: f64,
}

impl Placement {
    /// `threads` may compute the offsets (the result is the same).
    fn new(filter: &refine::Filter, cells: &[[u64; 3]], threads: usize, expansion: Option<&refine::Expansion>) -> Self {
        let (distinct, of_point) = distinct_cells(cells.iter().copied());
        let refined = filter.offsets_on(&distinct, threads);
        let mut count = vec![0u64; distinct.len()];
        of_point.iter().for_each(|&k| count[k] += 1);
        let target = match expansion {
            Some(x) => distinct.iter().zip(&count).map(|(&q, &c)| x.target(q, c)).collect(),
            None => count.clone(),
        };
        let extra = target.iter().zip(&count).map(|(t, c)| t - c).sum();
        let half_side = expansion.map_or(refine::SPREAD_HALF_SIDE, |x| x.half_side);
        Placement { distinct, of_point, refined, count, target, extra, half_side }
    }

    /// Where the points go: each coded point at its cell's refined position, or spread over a
    /// square in the cell's plane with filter 3, and after a cell's last coded point the points
    /// the density table adds to it. Also, for each coded point followed by added ones, its
    /// index and how many follow.
    fn positions(&self, origin: [f64; 3], step: f64) -> (Vec<[f64; 3]>, Vec<(usize, u32)>) {
        let place = |k: usize, j: u64| -> [f64; 3] {
            let (q, r) = (self.distinct[k], self.refined[k]);
            match r.plane {
                Some(plane) if self.target[k] >= 2 => {
                    let (u, v) = refine::plane_basis(plane);
                    let xy = refine::lattice(j, self.target[k], self.half_side);
                    std::array::from_fn(|a| {
                        refine::spread_coordinate(origin[a], q[a], r.offset[a], step, xy, [u[a], v[a]])
                    })
                }
                _ => std::array::from_fn(|a| refine::coordinate(origin[a], q[a], r.offset[a], step)),
            }
        };
        let mut out = Vec::with_capacity(self.of_point.len() + self.extra as usize);
        let mut added = Vec::new();
        let mut seen = vec![0u64; self.distinct.len()];
        for (i, &k) in self.of_point.iter().enumerate() {
            out.push(place(k, seen[k]));
            seen[k] += 1;
            if seen[k] == self.count[k] && self.target[k] > self.count[k] {
                out.extend((self.count[k]..self.target[k]).map(|j| place(k, j)));
                added.push((i, (self.target[k] - self.count[k]) as u32));
            }
        }
        (out, added)
    }
}

/// Spec §10.1: where a chunk's direct points go, given their grid cells in decoding order: each
/// at its cell's refined position, or with filter 3 a cell's points spread over a square in its
/// plane. `threads` may compute the offsets (the result is the same).
fn refined_positions(
    filter: &refine::Filter,
    cells: &[[u64; 3]],
    origin: [f64; 3],
    step: f64,
    threads: usize,
) -> Vec<[f64; 3]> {
    Placement::new(filter, cells, threads, None).positions(origin, step).0
}

/// The distinct cells of a sequence in which equal cells are adjacent (a chunk's direct points in
/// decoding order), and the index of each point's cell among them.
fn distinct_cells(cells: impl Iterator<Item = [u64; 3]>) -> (Vec<[u64; 3]>, Vec<usize>) {
    let mut distinct: Vec<[u64; 3]> = Vec::new();
    let of_point = cells
        .map(|c| {
            if distinct.last() != Some(&c) {
                distinct.push(c);
            }
            distinct.len() - 1
        })
        .collect();
    (distinct, of_point)
}

/// How to decode.
#[derive(Debug, Clone, Default)]
pub struct DecodeOptions {
    pub limits: Limits,
    /// Worker threads; 0 = all cores.
    pub threads: usize,
    /// A model to use when the file's model hash is not one of the embedded models (`--model`).
    pub model: Option<Arc<Model>>,
    /// Ignore the file's refinement filter (spec §10.1): direct points at their cells' centres,
    /// as a 1.1 decoder gives them, and faster.
    pub skip_refinement: bool,
    /// Decode only the points in this box (spec §6.1): the chunks that cannot hold any are
    /// skipped; the points kept are exactly those of the whole file's decoding that lie inside.
    pub region: Option<region::Region>,
}

/// A decoded file: the cloud and the header it came with.
#[derive(Debug)]
pub struct Decoded {
    pub cloud: PointCloud,
    pub header: Header,
    /// Voxels per mode: [direct, learned].
    pub modes: [u64; 2],
    /// Pieces of the learned voxels (spec §8.5): the number of codes in the file.
    pub learned_pieces: u64,
    /// Chunks decoded: all of the file's, or those a region may hold points of.
    pub chunks_decoded: usize,
}

/// Decodes a whole `.pct` file, or the part of it in `opts.region`.
pub fn decode(bytes: &[u8], opts: &DecodeOptions) -> Result<Decoded, DecodeError> {
    let DecodedChunks { header, las, parts } = decode_chunks(bytes, opts)?;
    let mut modes = [0u64; 2];
    let mut learned_pieces = 0;
    let chunks_decoded = parts.len();
    let mut parts: Vec<ChunkPoints> = parts.into_iter().map(|(_, p)| p).collect();
    if let Some(r) = &opts.region {
        parts.iter_mut().for_each(|p| p.retain_in(r));
    }
    let total: usize = parts.iter().map(|p| p.positions.len()).sum();
    let mut positions = Vec::with_capacity(total);
    let mut values = DecodedValues::with_capacity(&header, total);
    for part in parts {
        let m = part.modes;
        modes = [modes[0] + m[0], modes[1] + m[1]];
        learned_pieces += m[2];
        positions.extend_from_slice(&part.positions);
        values.append(part.values);
    }
    let DecodedValues { intensity, class: classification, returns, flags, colour } = values;
    let cloud = PointCloud { positions, intensity, classification, returns, flags, colour, las };
    Ok(Decoded { cloud, header, modes, learned_pieces, chunks_decoded })
}

/// The decoded chunks of a file, each with its index, in file order.
struct DecodedChunks {
    header: Header,
    las: Option<crate::LasMetadata>,
    parts: Vec<(usize, ChunkPoints)>,
}

/// Decodes the chunks of a file that `opts.region` may hold points of (all without a region).
fn decode_chunks(bytes: &[u8], opts: &DecodeOptions) -> Result<DecodedChunks, DecodeError> {
    let budget = Budget::new(opts.limits);
    let file = container::parse(bytes, &budget)?;
    let h = &file.header;
    // Spec §6.1: a region query decodes the chunks whose box may hold its points.
    let chunks: Vec<(usize, container::Chunk)> = file
        .chunks
        .iter()
        .copied()
        .enumerate()
        .filter(|(_, c)| opts.region.as_ref().is_none_or(|r| r.may_hold(h, &c.entry)))
        .collect();
    let point_count: u64 = chunks.iter().map(|(_, c)| u64::from(c.entry.point_count)).sum();
    budget.charge_points(point_count)?;
    if h.has_intensity() {
        budget.charge("intensity", point_count, 4)?;
    }
    if h.has_classification() {
        budget.charge("classification", point_count, 1)?;
    }
    if h.has_returns() {
        budget.charge("returns", point_count, 2)?;
    }
    if h.has_flags() {
        budget.charge("classification flags", point_count, 1)?;
    }
    if h.has_colour() {
        budget.charge("colours", point_count, 6)?;
    }
    // Per chunk being decoded: its positions, intensities, classes, returns, flags, colours, one voxel's
    // cells and the coded cells (12 bytes each), and the direct mode's neighbourhood lists (spec
    // §8.3.3).
    let shape = direct::Shape::new(h.voxel_cells);
    let largest = chunks.iter().map(|(_, c)| c.entry.point_count as u64).max().unwrap_or(0);
    // Spec §10.1: a filter this build does not know is ignored, as the ancillary section may be.
    let filter = file.refine.filter(|_| !opts.skip_refinement).and_then(refine::Filter::get);
    // Spec §10.3: the density table applies with filter 3 only.
    let density = file.density.as_ref().filter(|_| filter.is_some_and(|f| f.spreads()));
    // With a filter, also each direct point's cell and position index (32 bytes), the distinct
    // cells (24), each point's cell number (8), the per-cell counts coded, decoded and placed so
    // far (24), the decoded position (24), and the filter's scratch: 270 bytes in all; with a
    // density table the chunk's points and attributes are copied once more (38): 308 (spec §9.2).
    let refine_bytes = if filter.is_some() { 32 + 24 + 8 + 24 + 24 + refine::SCRATCH_BYTES_PER_CELL } else { 0 }
        + if density.is_some() { 24 + 4 + 1 + 2 + 1 + 6 } else { 0 };
    let per_chunk = largest
        .saturating_mul(24 + 4 + 1 + 2 + 1 + 6 + 12 + 12 + refine_bytes)
        .saturating_add(shape.scratch_cells(largest).saturating_mul(12));
    budget.charge("chunk scratch", per_chunk, worker_count(opts.threads, chunks.len()) as u64)?;
    let model = resolve_model(&h.model_hash, opts.model.as_ref())?;
    // The points a density table adds are known chunk by chunk, so each chunk reserves them from
    // what the limits leave.
    let expansion = density.map(|d| refine::Expansion::new(d, h.origin, h.step));
    let reserve =
        SharedReserve::left_by(&budget, point_count, "points, with those the density table adds", ADDED_POINT_BYTES);
    // Fewer chunks than threads (a merged sweep is often one chunk): the refinement of each chunk
    // gets the threads its chunk-level parallelism leaves idle.
    let refine_threads = (worker_count(opts.threads, usize::MAX) / chunks.len().max(1)).max(1);
    let refinement = filter.map(|f| ChunkRefinement { filter: f, expansion: expansion.as_ref(), reserve: &reserve });
    let parts = parallel_map(&chunks, opts.threads, |(i, c)| {
        let part = decode_chunk(*i, c, h, &shape, model.as_deref(), refinement.as_ref(), refine_threads)?;
        Ok::<_, DecodeError>(part.map(|p| (*i, p)))
    });
    // A chunk that found no room for its added points stopped early; whether any did does not
    // depend on the order they ran in, and the error names the whole file's total, so the outcome
    // is the same for any thread count. Corrupt chunks (found in chunk order) come first.
    let parts: Vec<(usize, ChunkPoints)> = parts.into_iter().filter_map(Result::transpose).collect::<Result<_, _>>()?;
    if let Some(e) = reserve.exceeded() {
        return Err(e.into());
    }
    Ok(DecodedChunks { header: file.header.clone(), las: file.las, parts })
}

/// The model a file names (spec §3 `model_hash`): none for a zero hash, else the `--model` one if
/// its hash matches, else an embedded one, else an error naming the hash.
pub fn resolve_model(hash: &[u8; 32], given: Option<&Arc<Model>>) -> Result<Option<Arc<Model>>, DecodeError> {
    if hash.iter().all(|&b| b == 0) {
        return Ok(None);
    }
    if let Some(m) = given.filter(|m| &m.hash() == hash) {
        return Ok(Some(m.clone()));
    }
    let unknown = || ContainerError::UnknownModel { hash: crate::learned::hash_hex(hash) };
    let embedded = crate::learned::find_embedded(hash).ok_or_else(unknown)?;
    let model = embedded.load().map_err(|_| unknown())?;
    Ok(Some(Arc::new(model)))
}

/// A chunk's decoded points.
#[derive(Debug)]
struct ChunkPoints {
    positions: Vec<[f64; 3]>,
    values: DecodedValues,
    /// [direct voxels, learned voxels, learned pieces].
    modes: [u64; 3],
}

impl ChunkPoints {
    /// Keeps the points in `region`, with their values.
    fn retain_in(&mut self, region: &region::Region) {
        let keep: Vec<bool> = self.positions.iter().map(|p| region.contains(p)).collect();
        crate::cloud::retain_mask(&mut self.positions, &keep);
        let v = &mut self.values;
        crate::cloud::retain_kept(&mut v.intensity, &keep);
        crate::cloud::retain_kept(&mut v.class, &keep);
        crate::cloud::retain_kept(&mut v.returns, &keep);
        crate::cloud::retain_kept(&mut v.flags, &keep);
        crate::cloud::retain_kept(&mut v.colour, &keep);
    }
}

/// How a chunk's direct points are placed (spec §10.1, §10.3).
struct ChunkRefinement<'a> {
    filter: &'a refine::Filter,
    expansion: Option<&'a refine::Expansion<'a>>,
    /// What the limits leave for the points the density table adds.
    reserve: &'a SharedReserve,
}

/// Spec §8.10, §10.4: a scan-order chunk's points, placed about its centre, with their intensities.
fn decode_scan_chunk(chunk: &container::Chunk, h: &Header) -> Result<ChunkPoints, String> {
    let n = chunk.entry.point_count as usize;
    let layouts = h.version_minor >= container::SCAN_LAYOUTS_MINOR;
    let (c, points, intensity) = scan::decode_chunk(chunk.payload, n, h.has_intensity(), layouts)?;
    let positions = points.iter().map(|&p| scan::position(c, p, h.step)).collect();
    let mut values = DecodedValues::with_capacity(h, 0);
    values.intensity =
        intensity.map(|v| v.into_iter().map(|q| dequantise_intensity(h.intensity_min, h.intensity_step, q)).collect());
    Ok(ChunkPoints { positions, values, modes: [0; 3] })
}

/// Bytes a point added by the density table costs while its chunk is placed: its position in
/// the placement, in the chunk's new list and in the output (24 each), its intensity (4 each),
/// class (1 each), returns (2 each), flags (1 each) and colour (6 each) in the chunk's list and
/// the output.
const ADDED_POINT_BYTES: u64 = 3 * 24 + 2 * 4 + 2 + 2 * 2 + 2 + 2 * 6;

/// Decodes chunk `index`: its points, or `None` when the points its density table adds find no
/// room in `refinement.reserve` (the caller reports the limit).
fn decode_chunk(
    index: usize,
    chunk: &container::Chunk,
    h: &Header,
    shape: &direct::Shape,
    model: Option<&Model>,
    refinement: Option<&ChunkRefinement>,
    refine_threads: usize,
) -> Result<Option<ChunkPoints>, DecodeError> {
    let offset = chunk.entry.section_offset;
    let err = |what: String| DecodeError::Chunk { chunk: index, offset, what };
    let e = &chunk.entry;
    let n = e.point_count as usize;
    if h.partition == PARTITION_SCAN {
        return decode_scan_chunk(chunk, h).map(Some).map_err(err);
    }
    let mut dec = Decoder::new(chunk.payload);
    let learned_models = match (model, h.learned_quant) {
        (Some(mo), Some(q)) => Some(learned::Models::new(mo.code_len(), q)),
        _ => None,
    };
    let mut m = ChunkModels { learned: learned_models, ..Default::default() };
    let geometry = Geometry { origin: h.origin, step: h.step, cells: h.voxel_cells };
    let mut modes = [0u64; 3];
    let mut learned_points = Vec::new();
    let mut positions = Vec::with_capacity(n);
    let mut values = DecodedValues::with_capacity(h, n);
    let attributes = Attributes {
        intensity: h.has_intensity(),
        by_cell: h.intensity_by_cell(),
        class: h.has_classification(),
        returns: h.has_returns(),
        flags: h.has_flags(),
        colour: h.has_colour(),
        colour_max: if h.colour_bits == 8 { 255 } else { u16::MAX },
    };
    let mut cells = Vec::new();
    // With a refinement filter: each direct point's grid cell and its index in `positions`.
    let (mut direct_cells, mut direct_at): (Vec<[u64; 3]>, Vec<usize>) = (Vec::new(), Vec::new());
    let mut prev_key: Option<u64> = None;
    for voxel in 0..e.voxel_count {
        // Spec §8.1.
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
        // Spec §8.2.
        let mode = m.mode.decode(&mut dec);
        // Every later voxel of the chunk holds at least one point.
        let voxels_left = (e.voxel_count - voxel - 1) as u64;
        let max_points = ((n - positions.len()) as u64).saturating_sub(voxels_left);
        let count = if mode == MODE_LEARNED {
            // Spec §8.5.
            let (Some(model), Some(lm)) = (model, m.learned.as_mut()) else {
                return Err(err(format!("voxel {voxel}: learned voxel in a file without a model hash")));
            };
            learned_points.clear();
            modes[2] += learned::decode(&mut dec, lm, model, h.step, max_points, &mut learned_points)
                .map_err(|d| err(format!("voxel {voxel}: learned mode: {d:?}")))?;
            // Hostile parameters (huge steps, codes or scales) can overflow f32: refuse, never emit.
            if let Some(i) = learned_points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
                return Err(err(format!("voxel {voxel}: learned mode: decoded point {i} is not finite")));
            }
            let corner = geometry.corner(v);
            positions.extend(
                learned_points.iter().map(|p| -> [f64; 3] { std::array::from_fn(|a| corner[a] + p[a] as f64) }),
            );
            modes[1] += 1;
            learned_points.len()
        } else if mode == MODE_DIRECT {
            // Spec §8.3.
            cells.clear();
            direct::decode(&mut dec, &mut m.direct, shape, v, max_points, &mut cells).map_err(|d| match d {
                direct::DirectError::TooManyPoints { left } => {
                    err(format!("voxel {voxel}: more points than the chunk's {n} allow ({left} were left for it)"))
                }
            })?;
            if refinement.is_some() {
                let at = positions.len();
                direct_at.extend(at..at + cells.len());
                direct_cells.extend(cells.iter().map(|c| -> [u64; 3] {
                    std::array::from_fn(|a| v[a] as u64 * h.voxel_cells[a] as u64 + c[a] as u64)
                }));
            }
            positions.extend(cells.iter().map(|c| -> [f64; 3] {
                std::array::from_fn(|a| {
                    // Spec §10.
                    let q = v[a] as u64 * h.voxel_cells[a] as u64 + c[a] as u64;
                    h.origin[a] + q as f64 * h.step
                })
            }));
            modes[0] += 1;
            cells.len()
        } else {
            return Err(err(format!("voxel {voxel}: unsupported voxel mode {mode}")));
        };
        // Spec §8.4, §8.6, §8.7: the voxel's attributes, one set per decoded point.
        if attributes.any() {
            // `cells` holds this voxel's direct points, none for a learned voxel.
            let corner: [u64; 3] = std::array::from_fn(|a| v[a] as u64 * h.voxel_cells[a] as u64);
            for k in 0..count {
                let (kind, cell) = if mode == MODE_DIRECT {
                    let cell = std::array::from_fn(|a| corner[a] + cells[k][a] as u64);
                    let same = k > 0 && cells[k - 1] == cells[k];
                    (if same { PointKind::Continues } else { PointKind::Starts }, cell)
                } else {
                    (PointKind::Plain, [0; 3])
                };
                let v = decode_attributes(&mut dec, &mut m, attributes, kind, cell)
                    .ok_or_else(|| err(format!("voxel {voxel}: intensity or colour outside its range")))?;
                values.push(h, v);
            }
        }
        if dec.overrun() {
            return Err(err(format!("voxel {voxel}: the range-coded stream ends early")));
        }
    }
    if positions.len() != n {
        return Err(err(format!("decoded {} points, the index says {n}", positions.len())));
    }
    if let Some(r) = refinement {
        // Spec §10.1: every direct point moves by its cell's offset (and filter 3 spreads a cell's
        // points); spec §10.3: a density table adds points to cells after their last coded one.
        let placement = Placement::new(r.filter, &direct_cells, refine_threads, r.expansion);
        let extra = placement.extra;
        if extra > 0 && !r.reserve.reserve(extra) {
            return Ok(None);
        }
        let (refined, added) = placement.positions(h.origin, h.step);
        drop(placement);
        if added.is_empty() {
            for (p, &i) in refined.into_iter().zip(&direct_at) {
                positions[i] = p;
            }
        } else {
            (positions, values) = with_added_points(&positions, &values, &direct_at, &refined, &added);
        }
    }
    Ok(Some(ChunkPoints { positions, values, modes }))
}

/// A chunk's points with its direct points replaced by their placement (`refined`, coded and
/// added points in order) and each point listed in `added` followed by the points added after it,
/// which take its intensity and class.
fn with_added_points(
    positions: &[[f64; 3]],
    values: &DecodedValues,
    direct_at: &[usize],
    refined: &[[f64; 3]],
    added: &[(usize, u32)],
) -> (Vec<[f64; 3]>, DecodedValues) {
    let mut out = Vec::with_capacity(refined.len() + positions.len() - direct_at.len());
    let mut out_values = values.empty_with_capacity(out.capacity());
    let (mut next_direct, mut next_added, mut r) = (0, 0, 0);
    for (i, p) in positions.iter().enumerate() {
        let mut copies = 1;
        if direct_at.get(next_direct) == Some(&i) {
            let after = added.get(next_added).filter(|a| a.0 == next_direct).map_or(0, |a| a.1 as usize);
            next_added += (after > 0) as usize;
            out.extend_from_slice(&refined[r..r + 1 + after]);
            r += 1 + after;
            copies += after;
            next_direct += 1;
        } else {
            out.push(*p);
        }
        out_values.repeat(values, i, copies);
    }
    (out, out_values)
}

/// Per-point attributes as decoded (spec §10.2), each `None` when the file has none.
#[derive(Debug, Default)]
struct DecodedValues {
    intensity: Option<Vec<f32>>,
    class: Option<Vec<u8>>,
    returns: Option<Vec<[u8; 2]>>,
    flags: Option<Vec<u8>>,
    colour: Option<Vec<[u16; 3]>>,
}

impl DecodedValues {
    /// Empty lists, with room for `n` points, for the attributes of `h`'s file.
    fn with_capacity(h: &Header, n: usize) -> Self {
        DecodedValues {
            intensity: h.has_intensity().then(|| Vec::with_capacity(n)),
            class: h.has_classification().then(|| Vec::with_capacity(n)),
            returns: h.has_returns().then(|| Vec::with_capacity(n)),
            flags: h.has_flags().then(|| Vec::with_capacity(n)),
            colour: h.has_colour().then(|| Vec::with_capacity(n)),
        }
    }

    /// Empty lists for the same attributes as `self`.
    fn empty_with_capacity(&self, n: usize) -> Self {
        DecodedValues {
            intensity: self.intensity.as_ref().map(|_| Vec::with_capacity(n)),
            class: self.class.as_ref().map(|_| Vec::with_capacity(n)),
            returns: self.returns.as_ref().map(|_| Vec::with_capacity(n)),
            flags: self.flags.as_ref().map(|_| Vec::with_capacity(n)),
            colour: self.colour.as_ref().map(|_| Vec::with_capacity(n)),
        }
    }

    /// Appends one point's coded values (spec §10.2; §8.7: the returns symbol's low four bits are
    /// the return number, its high four the number of returns).
    fn push(&mut self, h: &Header, v: PointValues) {
        if let Some(int) = &mut self.intensity {
            int.push(dequantise_intensity(h.intensity_min, h.intensity_step, v.intensity));
        }
        if let Some(class) = &mut self.class {
            class.push(v.class);
        }
        if let Some(returns) = &mut self.returns {
            returns.push([v.returns & 15, v.returns >> 4]);
        }
        if let Some(flags) = &mut self.flags {
            flags.push(v.flags);
        }
        if let Some(colour) = &mut self.colour {
            // Spec §10.2: an 8-bit file's colours times 257.
            let unit = if h.colour_bits == 8 { 257 } else { 1 };
            colour.push(v.colour.map(|c| c * unit));
        }
    }

    /// Appends `copies` copies of point `i` of `from`.
    fn repeat(&mut self, from: &DecodedValues, i: usize, copies: usize) {
        if let (Some(all), Some(v)) = (&mut self.intensity, &from.intensity) {
            all.extend(std::iter::repeat_n(v[i], copies));
        }
        if let (Some(all), Some(v)) = (&mut self.class, &from.class) {
            all.extend(std::iter::repeat_n(v[i], copies));
        }
        if let (Some(all), Some(v)) = (&mut self.returns, &from.returns) {
            all.extend(std::iter::repeat_n(v[i], copies));
        }
        if let (Some(all), Some(v)) = (&mut self.flags, &from.flags) {
            all.extend(std::iter::repeat_n(v[i], copies));
        }
        if let (Some(all), Some(v)) = (&mut self.colour, &from.colour) {
            all.extend(std::iter::repeat_n(v[i], copies));
        }
    }

    /// Appends another chunk's values.
    fn append(&mut self, other: DecodedValues) {
        if let (Some(all), Some(v)) = (&mut self.intensity, other.intensity) {
            all.extend_from_slice(&v);
        }
        if let (Some(all), Some(v)) = (&mut self.class, other.class) {
            all.extend_from_slice(&v);
        }
        if let (Some(all), Some(v)) = (&mut self.returns, other.returns) {
            all.extend_from_slice(&v);
        }
        if let (Some(all), Some(v)) = (&mut self.flags, other.flags) {
            all.extend_from_slice(&v);
        }
        if let (Some(all), Some(v)) = (&mut self.colour, other.colour) {
            all.extend_from_slice(&v);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_cut_between_the_largest_blocks_near_the_target_size() {
        // 64 voxels of 10 points, keys 0..64: with a target of 160 points (16 voxels), every
        // boundary from 8 to 24 voxels qualifies, and the one between the largest blocks is at
        // 16 (key 15 | key 16 differ in bit 4), then 32, 48.
        let order: Vec<Sorted> = (0..640).map(|i| ((i / 10) as u64, 0, i as u32)).collect();
        let (chunks, voxels) = cut_chunks(&order, 160);
        assert_eq!(voxels, 64);
        assert_eq!(chunks, vec![(0, 160), (160, 320), (320, 480), (480, 640)]);
        // Target 200 (20 voxels): boundaries 10 to 30 voxels on qualify. From 0 the best is 16
        // (keys 15 | 16 differ in bit 4); from 16, 32 (bit 5); from 32, 48 (the end, 32 voxels
        // on, is too far); from 48 the end.
        let (chunks, _) = cut_chunks(&order, 200);
        assert_eq!(chunks, vec![(0, 160), (160, 320), (320, 480), (480, 640)]);
        // Sparse keys: the cut follows the largest block boundary, not the count.
        let keys = [0u64, 1, 2, 3, 4, 5, 6, 7, 64, 65, 66, 67];
        let order: Vec<Sorted> = keys.iter().enumerate().map(|(i, &k)| (k, 0, i as u32)).collect();
        let (chunks, _) = cut_chunks(&order, 6);
        assert_eq!(chunks, vec![(0, 8), (8, 12)], "7 | 64 differ in bit 6");
        // A voxel larger than one and a half targets is a chunk of its own; the chunks cover
        // every point in order.
        let order: Vec<Sorted> =
            (0..1000).map(|i| (if i < 900 { 0 } else { 1 + (i as u64 - 900) / 10 }, 0, i)).collect();
        let (chunks, voxels) = cut_chunks(&order, 100);
        assert_eq!((chunks[0], voxels), ((0, 900), 11));
        assert!(chunks.windows(2).all(|w| w[0].1 == w[1].0) && chunks.last().unwrap().1 == 1000);
        assert!(chunks[1..].iter().all(|c| c.1 - c.0 <= 150), "{chunks:?}");
        assert_eq!(cut_chunks(&[], 100), (vec![], 0));
    }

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
        PointCloud { positions, intensity, las: None, classification: None, returns: None, flags: None, colour: None }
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

    /// A point's grid cell, intensity bits, class, returns, flags and colour.
    type PointKey = ([i64; 3], u32, u8, [u8; 2], u8, [u16; 3]);

    /// The multiset of the [`PointKey`]s of a cloud's points.
    fn cells_and_intensities(cloud: &PointCloud, origin: [f64; 3], step: f64) -> Vec<PointKey> {
        let mut v: Vec<_> = cloud
            .positions
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let c = std::array::from_fn(|a| ((p[a] - origin[a]) / step).round() as i64);
                let class = cloud.classification.as_ref().map_or(0, |v| v[i]);
                let returns = cloud.returns.as_ref().map_or([0; 2], |v| v[i]);
                let flags = cloud.flags.as_ref().map_or(0, |v| v[i]);
                let colour = cloud.colour.as_ref().map_or([0; 3], |v| v[i]);
                (c, cloud.intensity.as_ref().map_or(0, |v| v[i].to_bits()), class, returns, flags, colour)
            })
            .collect();
        v.sort_unstable();
        v
    }

    /// `cloud` with classes that follow its height (2 ground, 5 vegetation, 6 building), and on
    /// every 53rd point an odd one (12 overlap, 200, 0); and returns: the higher the point, the
    /// earlier its return, of one to five, with every 31st point's at the extremes 0 and 15.
    fn classified(mut cloud: PointCloud) -> PointCloud {
        let returns = cloud.positions.iter().enumerate().map(|(i, p)| {
            let of = 1 + (i % 5) as u8;
            match i {
                _ if i % 31 == 0 => [[0, 0], [15, 15], [0, 15]][i % 3],
                _ => [(of as f64 * (1.0 - p[2] / 3.0)).clamp(1.0, of as f64) as u8, of],
            }
        });
        cloud.returns = Some(returns.collect());
        // Classification flags: mostly none, some withheld (4), now and then any of the four bits.
        let flags = (0..cloud.len()).map(|i| if i % 11 == 0 { (i / 11 % 16) as u8 } else { 4 * (i % 5 == 0) as u8 });
        cloud.flags = Some(flags.collect());
        let classes = cloud.positions.iter().enumerate().map(|(i, p)| match i {
            _ if i % 53 == 0 => [12, 200, 0][i % 3],
            _ if p[2] < 1.0 => 2,
            _ if p[2] < 2.0 => 5,
            _ => 6,
        });
        cloud.classification = Some(classes.collect());
        cloud.colour = Some(coloured(&cloud.positions, 1));
        cloud
    }

    /// Colours in units of `unit` (1: 16-bit, 257: 8-bit on LAS's scale) that follow the position,
    /// with every 37th point at an extreme (black, white, pure red, blue).
    fn coloured(positions: &[[f64; 3]], unit: u16) -> Vec<[u16; 3]> {
        let max = u16::MAX / unit;
        let wave = |x: f64| ((x.sin() * 0.5 + 0.5) * max as f64) as u16;
        let extremes = [[0, 0, 0], [max, max, max], [max, 0, 0], [0, 0, max]];
        let colours = positions.iter().enumerate().map(|(i, p)| match i {
            _ if i % 37 == 0 => extremes[i / 37 % 4],
            _ => [wave(p[0] + p[2]), wave(p[1] * 0.7 + p[2]), wave(p[0] * 0.3 - p[1])],
        });
        colours.map(|c| c.map(|v| v * unit)).collect()
    }

    #[test]
    fn odd_voxel_shapes_duplicates_intensity_and_classes_round_trip() {
        let mut cloud = sample();
        // Exact duplicates with their own intensities, and a tight cluster.
        for i in 0..300 {
            cloud.positions.push(cloud.positions[i % 7]);
            cloud.positions.push([1.0 + (i % 3) as f64 * 0.001, 2.0, 0.5]);
            let int = cloud.intensity.as_mut().unwrap();
            int.push((i % 100) as f32 / 100.0);
            int.push(((i * 7) % 100) as f32 / 100.0);
        }
        let cloud = classified(cloud);
        let step = 0.01;
        // Voxels of [1,1,1], [2,1,1], [1000,3,1], [100,100,1000] and [2^20; 3] cells.
        for voxel_size in [[0.01; 3], [0.02, 0.01, 0.01], [10.0, 0.03, 0.01], [1.0, 1.0, 10.0], [10485.76; 3]] {
            let opts = EncodeOptions { step, voxel_size: Some(voxel_size), chunk_points: 900, ..Default::default() };
            let bytes = encode(&cloud, &opts).unwrap();
            let d = decode(&bytes, &DecodeOptions::default()).unwrap();
            assert_eq!(d.cloud.len(), cloud.len(), "voxel {voxel_size:?}");
            let o = d.header.origin;
            assert_eq!(
                cells_and_intensities(&d.cloud, o, step),
                cells_and_intensities(&cloud, o, step),
                "voxel {voxel_size:?}"
            );
        }
    }

    #[test]
    fn intensity_prediction_follows_the_spec_ranking() {
        // Spec §8.4 as written: rank the window by (D, age), take three, repeat the last if short.
        fn spec(window: &[([u64; 3], u16)], cell: [u64; 3], prev: i64) -> (i64, usize) {
            let lv = |v: i64| ((64 - v.unsigned_abs().leading_zeros()) as usize >> 1).min(3);
            if window.is_empty() {
                return (prev, 48 + 8 * 4 + lv(prev));
            }
            let mut ranked: Vec<(u64, usize, i64)> = window
                .iter()
                .rev()
                .enumerate()
                .map(|(age, (c, v))| {
                    let d: u64 = (0..3).map(|a| c[a].abs_diff(cell[a]).min((1 << 20) - 1).pow(2)).sum();
                    (d, age, *v as i64)
                })
                .collect();
            ranked.sort();
            let n: Vec<i64> = (0..3).map(|k| ranked[k.min(ranked.len() - 1)].2).collect();
            let mut m = n.clone();
            m.sort();
            let spread = n[0].abs_diff(n[1]).max(n[0].abs_diff(n[2]));
            let s = ((64 - spread.leading_zeros()) as usize).min(7);
            (m[1], 48 + s * 4 + lv(m[1]))
        }
        let mut r = below(11);
        let mut models = IntensityModels::default();
        let mut w = Window::default();
        let mut all: Vec<([u64; 3], u16)> = Vec::new();
        for i in 0..3000 {
            // Small coordinates (many ties), sometimes far ones (the 2^31 cap).
            let far = if i % 97 == 0 { 1 << 40 } else { 0 };
            let cell = [r(6) + far, r(6), r(3)];
            let window = &all[all.len().saturating_sub(INTENSITY_WINDOW)..];
            let got = models.predict(PointKind::Starts, &w.nearest(cell), &w);
            assert_eq!(got, spec(window, cell, models.prev), "point {i}");
            let v = r(300) as u16;
            models.update(v);
            w.push(cell, PointValues { intensity: v, ..Default::default() });
            all.push((cell, v));
        }
    }

    #[test]
    fn a_cells_points_come_in_increasing_intensity_whatever_the_input_order() {
        let cloud = sample();
        // 2 m cells: about six points a cell. Unrefined, so a cell's points decode to one position.
        let opts = EncodeOptions { step: 2.0, refine: None, chunk_points: 700, ..Default::default() };
        let bytes = encode(&cloud, &opts).unwrap();
        let mut reversed = cloud.clone();
        reversed.positions.reverse();
        reversed.intensity.as_mut().unwrap().reverse();
        assert_eq!(encode(&reversed, &opts).unwrap(), bytes, "the file does not depend on the input's order");
        let d = decode(&bytes, &DecodeOptions::default()).unwrap();
        assert!(d.header.intensity_by_cell());
        assert_eq!(d.header.version_minor, 4);
        let (p, int) = (&d.cloud.positions, d.cloud.intensity.as_ref().unwrap());
        let mut continued = 0;
        for i in 1..p.len() {
            if p[i] == p[i - 1] {
                continued += 1;
                assert!(int[i] >= int[i - 1], "point {i}: {} after {} in one cell", int[i], int[i - 1]);
            }
        }
        assert!(continued * 2 > p.len(), "{continued} of {} points continue a cell", p.len());
        let o = d.header.origin;
        assert_eq!(cells_and_intensities(&d.cloud, o, 2.0), cells_and_intensities(&cloud, o, 2.0));
        // Bit 2 goes with intensity, merged or not; without intensity the file stays 1.1.
        let header =
            |opts: &EncodeOptions| decode(&encode(&cloud, opts).unwrap(), &DecodeOptions::default()).unwrap().header;
        let merged = header(&EncodeOptions { merge_duplicates: true, ..opts.clone() });
        assert!(merged.intensity_by_cell() && merged.version_minor == 4);
        let plain = header(&EncodeOptions { intensity: false, ..opts.clone() });
        assert!(!plain.intensity_by_cell() && plain.version_minor == 1);
    }

    #[test]
    fn classes_and_returns_make_a_1_5_file_unless_dropped_and_follow_intensity_in_a_cell() {
        let cloud = PointCloud { colour: None, ..classified(sample()) };
        let opts = EncodeOptions { step: 2.0, voxel_size: Some([8.0, 8.0, 10.0]), refine: None, ..Default::default() };
        let d = decode(&encode(&cloud, &opts).unwrap(), &DecodeOptions::default()).unwrap();
        assert!(d.header.has_classification() && d.header.version_minor == 5);
        let o = d.header.origin;
        assert_eq!(cells_and_intensities(&d.cloud, o, 2.0), cells_and_intensities(&cloud, o, 2.0));
        // Within a cell: by intensity, then class.
        let (p, int, class) =
            (&d.cloud.positions, d.cloud.intensity.as_ref().unwrap(), d.cloud.classification.as_ref().unwrap());
        for i in 1..p.len() {
            if p[i] == p[i - 1] {
                assert!((int[i - 1], class[i - 1]) <= (int[i], class[i]), "point {i}");
            }
        }
        // The same cloud in reverse order gives the same file.
        let mut reversed = cloud.clone();
        reversed.positions.reverse();
        reversed.intensity.as_mut().unwrap().reverse();
        reversed.classification.as_mut().unwrap().reverse();
        reversed.returns.as_mut().unwrap().reverse();
        reversed.flags.as_mut().unwrap().reverse();
        assert_eq!(encode(&reversed, &opts).unwrap(), encode(&cloud, &opts).unwrap());
        // Classes alone (no intensity), and dropped on request: then the file is what 1.4 made.
        let no_int = decode(
            &encode(&cloud, &EncodeOptions { intensity: false, ..opts.clone() }).unwrap(),
            &DecodeOptions::default(),
        )
        .unwrap();
        assert!(!no_int.header.has_intensity() && no_int.header.version_minor == 5);
        assert_eq!(cells_and_intensities(&no_int.cloud, o, 2.0), {
            let mut c = cloud.clone();
            c.intensity = None;
            cells_and_intensities(&c, o, 2.0)
        });
        let dropped = EncodeOptions { classification: false, returns: false, flags: false, ..opts.clone() };
        let without = PointCloud { classification: None, returns: None, flags: None, ..cloud.clone() };
        assert_eq!(encode(&cloud, &dropped).unwrap(), encode(&without, &opts).unwrap());
        let header = decode(&encode(&cloud, &dropped).unwrap(), &DecodeOptions::default()).unwrap().header;
        assert!(!header.has_classification() && !header.has_returns() && !header.has_flags());
        assert_eq!(header.version_minor, 4);
        // Flags over four bits and returns over 15 have no symbol.
        let mut bad = cloud.clone();
        bad.flags.as_mut().unwrap()[3] = 16;
        let e = encode(&bad, &opts).unwrap_err().to_string();
        assert!(e.contains("point 3: classification flags 0x10"), "{e}");
        let mut bad = cloud.clone();
        bad.returns.as_mut().unwrap()[7] = [16, 16];
        let e = encode(&bad, &opts).unwrap_err().to_string();
        assert!(e.contains("point 7: return 16 of 16 is outside 0..=15"), "{e}");
        // Either alone.
        for (classification, returns, flags) in [(true, false, false), (false, true, false), (false, false, true)] {
            let o = EncodeOptions { classification, returns, flags, ..opts.clone() };
            let d = decode(&encode(&cloud, &o).unwrap(), &DecodeOptions::default()).unwrap();
            let h = &d.header;
            assert_eq!((h.has_classification(), h.has_returns(), h.has_flags()), (classification, returns, flags));
            assert_eq!(d.header.version_minor, 5);
            let mut want = cloud.clone();
            want.classification = want.classification.filter(|_| classification);
            want.returns = want.returns.filter(|_| returns);
            want.flags = want.flags.filter(|_| flags);
            assert_eq!(
                cells_and_intensities(&d.cloud, d.header.origin, 2.0),
                cells_and_intensities(&want, d.header.origin, 2.0)
            );
        }
    }

    #[test]
    fn colours_make_a_1_6_file_unless_dropped_and_8_bit_ones_are_coded_so() {
        let cloud = classified(sample());
        let opts = EncodeOptions { step: 2.0, voxel_size: Some([8.0, 8.0, 10.0]), refine: None, ..Default::default() };
        let file = encode(&cloud, &opts).unwrap();
        let d = decode(&file, &DecodeOptions::default()).unwrap();
        assert!(d.header.has_colour() && d.header.version_minor == 6 && d.header.colour_bits == 16);
        let o = d.header.origin;
        assert_eq!(cells_and_intensities(&d.cloud, o, 2.0), cells_and_intensities(&cloud, o, 2.0));
        // Input order does not matter (a cell's points are sorted by their values, colour last).
        let mut reversed = cloud.clone();
        reversed.positions.reverse();
        reversed.intensity.as_mut().unwrap().reverse();
        reversed.classification.as_mut().unwrap().reverse();
        reversed.returns.as_mut().unwrap().reverse();
        reversed.flags.as_mut().unwrap().reverse();
        reversed.colour.as_mut().unwrap().reverse();
        assert_eq!(encode(&reversed, &opts).unwrap(), file);
        // Dropped on request, the file is what 1.5 made.
        let without = PointCloud { colour: None, ..cloud.clone() };
        assert_eq!(
            encode(&cloud, &EncodeOptions { colour: false, ..opts.clone() }).unwrap(),
            encode(&without, &opts).unwrap()
        );
        // Colour alone.
        let alone = PointCloud { intensity: None, classification: None, returns: None, flags: None, ..cloud.clone() };
        let d = decode(&encode(&alone, &opts).unwrap(), &DecodeOptions::default()).unwrap();
        assert_eq!(d.header.attributes & !2, ATTR_COLOUR);
        assert_eq!(cells_and_intensities(&d.cloud, o, 2.0), cells_and_intensities(&alone, o, 2.0));
        // 8-bit colours (multiples of 257) are coded as 8 bits and come back exactly, in fewer bytes
        // than the same colours one step off the 8-bit grid.
        let eight = PointCloud { colour: Some(coloured(&cloud.positions, 257)), ..alone.clone() };
        let file8 = encode(&eight, &opts).unwrap();
        let d = decode(&file8, &DecodeOptions::default()).unwrap();
        assert_eq!(d.header.colour_bits, 8);
        assert_eq!(cells_and_intensities(&d.cloud, o, 2.0), cells_and_intensities(&eight, o, 2.0));
        let mut off = eight.clone();
        off.colour.as_mut().unwrap()[5][1] += 1;
        let file16 = encode(&off, &opts).unwrap();
        assert_eq!(decode(&file16, &DecodeOptions::default()).unwrap().header.colour_bits, 16);
        assert!(file8.len() < file16.len(), "{} against {}", file8.len(), file16.len());
        // With merging a cell keeps its points' mean colour.
        let merged = decode(
            &encode(&eight, &EncodeOptions { merge_duplicates: true, ..opts.clone() }).unwrap(),
            &DecodeOptions::default(),
        )
        .unwrap();
        let mut sums: std::collections::BTreeMap<[i64; 3], ([u64; 3], u64)> = Default::default();
        for (p, c) in eight.positions.iter().zip(eight.colour.as_ref().unwrap()) {
            let e = sums.entry(std::array::from_fn(|a| ((p[a] - o[a]) / 2.0).round() as i64)).or_default();
            (0..3).for_each(|k| e.0[k] += c[k] as u64 / 257);
            e.1 += 1;
        }
        let got: Vec<[u16; 3]> = merged.cloud.colour.clone().unwrap();
        let want: Vec<[u16; 3]> = sums.values().map(|(s, n)| s.map(|v| ((v + n / 2) / n) as u16 * 257)).collect();
        let mut sorted = got.clone();
        sorted.sort();
        let mut want_sorted = want.clone();
        want_sorted.sort();
        assert_eq!(sorted, want_sorted);
    }

    /// A seeded generator of integers below its argument (an LCG: the tests need no better).
    fn below(mut seed: u64) -> impl FnMut(u64) -> u64 {
        move |m| {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 33) % m
        }
    }

    #[test]
    fn class_prediction_follows_the_spec() {
        // Spec §8.6 as written: the majority of the three nearest (missing ones repeat the one
        // before), else the nearest; the group by how many distinct classes they hold.
        let mut r = below(5);
        let mut models = SymbolModels::default();
        let mut w = Window::default();
        let mut all: Vec<([u64; 3], u8)> = Vec::new();
        let mut heights = [0; 3];
        for i in 0..2000 {
            let cell = [r(5), r(5), r(3)];
            let window = &all[all.len().saturating_sub(INTENSITY_WINDOW)..];
            // The prediction, the group and the `same` context.
            let want = if window.is_empty() {
                (models.prev, 2, (2 * 3 + 1) * 256 + models.prev as usize)
            } else {
                let mut ranked: Vec<(u64, usize, u8, u64)> = window
                    .iter()
                    .rev()
                    .enumerate()
                    .map(|(age, (c, v))| ((0..3).map(|a| c[a].abs_diff(cell[a]).pow(2)).sum(), age, *v, c[2]))
                    .collect();
                ranked.sort();
                let n: Vec<u8> = (0..3).map(|k| ranked[k.min(ranked.len() - 1)].2).collect();
                let mut distinct = n.clone();
                distinct.sort();
                distinct.dedup();
                let majority = if n[1] == n[2] { n[1] } else { n[0] };
                let found = ranked.len().min(3);
                let below = ranked[..found].iter().filter(|e| e.3 < cell[2]).count();
                let height = if below == 0 {
                    0
                } else if below == found {
                    2
                } else {
                    1
                };
                heights[height] += 1;
                let group = 2 + distinct.len();
                (majority, group, (group * 3 + height) * 256 + majority as usize)
            };
            let near = w.nearest(cell);
            let (pred, group) = models.predict(PointKind::Starts, &near, &w.class);
            let context = SymbolModels::context(PointKind::Starts, group, pred, &near, &w, cell);
            assert_eq!((pred, group, context), want, "point {i}");
            let c = [1u8, 2, 2, 6, 200][r(5) as usize];
            models.prev = c;
            w.push(cell, PointValues { class: c, ..Default::default() });
            all.push((cell, c));
        }
        assert!(heights.iter().all(|&h| h > 20), "every height class is exercised: {heights:?}");
        assert_eq!(models.predict(PointKind::Continues, &Nearest::default(), &w.class), (models.prev, 1));
        assert_eq!(models.predict(PointKind::Plain, &Nearest::default(), &w.class), (models.prev, 0));
        // Other points take height class 1.
        let prev = models.prev as usize;
        let near = w.nearest([0, 0, 9]);
        assert_eq!(
            SymbolModels::context(PointKind::Continues, 1, models.prev, &near, &w, [0, 0, 9]),
            (3 + 1) * 256 + prev
        );
    }

    #[test]
    fn merging_keeps_one_point_per_cell_with_the_mean_intensity() {
        let cloud = sample();
        let (step, voxel_size) = (2.0, Some([8.0, 8.0, 10.0]));
        let plain =
            encode(&cloud, &EncodeOptions { step, voxel_size, chunk_points: 400, ..Default::default() }).unwrap();
        let opts = EncodeOptions { step, voxel_size, chunk_points: 400, merge_duplicates: true, ..Default::default() };
        let merged = encode(&cloud, &opts).unwrap();
        assert_eq!(merged, encode(&cloud, &EncodeOptions { threads: 1, ..opts.clone() }).unwrap());
        let d = decode(&merged, &DecodeOptions::default()).unwrap();
        let o = d.header.origin;
        let cell = |p: &[f64; 3]| -> [i64; 3] { std::array::from_fn(|a| ((p[a] - o[a]) / step).round() as i64) };
        let mut want: Vec<[i64; 3]> = cloud.positions.iter().map(cell).collect();
        want.sort_unstable();
        want.dedup();
        let mut got: Vec<[i64; 3]> = d.cloud.positions.iter().map(cell).collect();
        got.sort_unstable();
        assert_eq!(got, want, "one decoded point per occupied input cell");
        assert!(want.len() < cloud.len() / 2, "the sample must have duplicates to merge");
        assert_eq!(merged_positions(&cloud.positions, step).len(), want.len());
        assert!(merged.len() * 2 < plain.len(), "{} vs {} bytes", merged.len(), plain.len());
        // Each kept point carries its cell's mean intensity, up to the intensity quantiser.
        let (ints, got_ints) = (cloud.intensity.as_ref().unwrap(), d.cloud.intensity.as_ref().unwrap());
        let mut sums: std::collections::HashMap<[i64; 3], (f64, f64)> = Default::default();
        for (p, &i) in cloud.positions.iter().zip(ints) {
            let e = sums.entry(cell(p)).or_default();
            *e = (e.0 + i as f64, e.1 + 1.0);
        }
        for (p, &i) in d.cloud.positions.iter().zip(got_ints) {
            let (sum, n) = sums[&cell(p)];
            assert!((i as f64 - sum / n).abs() <= d.header.intensity_step + 1e-6, "{i} vs {}", sum / n);
        }
    }

    #[test]
    fn merging_keeps_each_cells_most_frequent_class_and_returns() {
        let cloud = classified(sample());
        let (step, voxel_size) = (2.0, Some([8.0, 8.0, 10.0]));
        let opts = EncodeOptions { step, voxel_size, merge_duplicates: true, refine: None, ..Default::default() };
        let d = decode(&encode(&cloud, &opts).unwrap(), &DecodeOptions::default()).unwrap();
        let o = d.header.origin;
        let cell = |p: &[f64; 3]| -> [i64; 3] { std::array::from_fn(|a| ((p[a] - o[a]) / step).round() as i64) };
        // Classes, and returns as their spec §8.7 symbols.
        let symbol = |r: &[u8; 2]| (r[1] << 4 | r[0]) as usize;
        let input: [Vec<usize>; 3] = [
            cloud.classification.as_ref().unwrap().iter().map(|&c| c as usize).collect(),
            cloud.returns.as_ref().unwrap().iter().map(symbol).collect(),
            cloud.flags.as_ref().unwrap().iter().map(|&f| f as usize).collect(),
        ];
        let output: [Vec<usize>; 3] = [
            d.cloud.classification.as_ref().unwrap().iter().map(|&c| c as usize).collect(),
            d.cloud.returns.as_ref().unwrap().iter().map(symbol).collect(),
            d.cloud.flags.as_ref().unwrap().iter().map(|&f| f as usize).collect(),
        ];
        for (input, output) in input.iter().zip(&output) {
            let mut votes: std::collections::HashMap<[i64; 3], [u32; 256]> = Default::default();
            for (p, &c) in cloud.positions.iter().zip(input) {
                votes.entry(cell(p)).or_insert([0; 256])[c] += 1;
            }
            let mut mixed = 0;
            for (p, &c) in d.cloud.positions.iter().zip(output) {
                let v = &votes[&cell(p)];
                let best = (0..256).max_by_key(|&k| (v[k], std::cmp::Reverse(k))).unwrap();
                assert_eq!(c, best, "cell {:?}", cell(p));
                mixed += (v.iter().filter(|&&n| n > 0).count() > 1) as usize;
            }
            assert!(mixed > 10, "only {mixed} cells hold more than one value");
        }
    }

    /// A file of several small chunks whose payloads the tests below tamper with.
    fn one_file() -> Vec<u8> {
        encode(&sample(), &EncodeOptions { step: 0.05, chunk_points: 300, threads: 1, ..Default::default() }).unwrap()
    }

    /// Decodes `payload` as chunk `i` of `file`; must not panic.
    fn decode_tampered(file: &[u8], i: usize, payload: &[u8]) -> Result<ChunkPoints, DecodeError> {
        let budget = Budget::new(Limits::default());
        let c = container::parse(file, &budget).unwrap();
        let shape = direct::Shape::new(c.header.voxel_cells);
        let chunk = container::Chunk { entry: c.chunks[i].entry, payload };
        let reserve = SharedReserve::left_by(&budget, c.header.point_count, "added points", ADDED_POINT_BYTES);
        let refinement = c.refine.and_then(refine::Filter::get).map(|filter| ChunkRefinement {
            filter,
            expansion: None,
            reserve: &reserve,
        });
        // No density table here, so no chunk runs out of room.
        decode_chunk(i, &chunk, &c.header, &shape, None, refinement.as_ref(), 1).map(|p| p.unwrap())
    }

    #[test]
    fn truncated_chunk_payloads_are_errors() {
        let file = one_file();
        let budget = Budget::new(Limits::default());
        let c = container::parse(&file, &budget).unwrap();
        assert!(c.chunks.len() >= 3);
        for (i, chunk) in c.chunks.iter().enumerate() {
            let full = chunk.payload;
            let points = decode_tampered(&file, i, full).unwrap().positions;
            assert_eq!(points.len(), chunk.entry.point_count as usize);
            // Cutting the flush bytes and more must be noticed (over-read or wrong counts).
            for cut in [1usize, 5, 6, 10, full.len() / 2, full.len()] {
                let r = decode_tampered(&file, i, &full[..full.len() - cut.min(full.len())]);
                if cut > 4 {
                    assert!(matches!(r, Err(DecodeError::Chunk { .. })), "chunk {i} cut {cut}: {r:?}");
                }
            }
        }
    }

    #[test]
    fn corrupt_chunk_payloads_are_errors_or_exact_counts() {
        let file = one_file();
        let budget = Budget::new(Limits::default());
        let c = container::parse(&file, &budget).unwrap();
        let (n, payload) = (c.chunks[1].entry.point_count as usize, c.chunks[1].payload.to_vec());
        let mut errors = 0;
        for i in 0..payload.len() {
            for mask in [0x01u8, 0x80, 0xFF] {
                let mut p = payload.clone();
                p[i] ^= mask;
                match decode_tampered(&file, 1, &p) {
                    Ok(ChunkPoints { positions, values, .. }) => {
                        assert_eq!(positions.len(), n);
                        assert_eq!(values.intensity.map(|v| v.len()), Some(n));
                    }
                    Err(e) => {
                        assert!(matches!(e, DecodeError::Chunk { chunk: 1, .. }), "{e}");
                        errors += 1;
                    }
                }
            }
        }
        assert!(errors > payload.len(), "{errors} errors");
        // Random bytes in place of the payload.
        let mut seed = 17u64;
        for len in [0usize, 3, 40, 400, 4000] {
            let p: Vec<u8> = (0..len)
                .map(|_| {
                    seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    (seed >> 56) as u8
                })
                .collect();
            assert!(decode_tampered(&file, 0, &p).is_err(), "random payload of {len} bytes");
        }
    }
}
