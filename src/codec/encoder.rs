//! The encoder's pipeline (spec §8, §10): validate, quantise, sort, merge, cut into chunks, code
//! the chunks in parallel ([`ChunkCoder`]), decide the refinement, write the header; and the
//! scan-order file (spec §8.10) when it is better.

use super::attribute_coder::{code_attributes, PointKind};
use super::attributes::{Attributes, PointValues, Quantisation, Quantised};
use super::chunk::ChunkModels;
use super::grid::{cut_chunks, merge_duplicates, sorted_points, unmorton, Geometry, SortedPoint};
use super::mode::{
    choose_mode, quantisation_sse, symmetric_sse, DirectOffer, LearnedOffer, LEARNED_MIN_POINTS, MODE_DIRECT,
    MODE_LEARNED,
};
use super::parallel::{parallel_map, worker_count};
use super::records_encoder::encode_records;
use super::refine::density::density_table;
use super::refine::placement::{refine_sse, refined_positions, RefineSse};
use super::{direct, las_fields, las_order, learned, priors, refine, scan, EncodeError, EncodeOptions};
use crate::cloud::PointCloud;
use crate::container::raw::IndexEntry;
use crate::container::{
    self, Header, LearnedQuant, ATTR_INTENSITY, MAX_VOXEL_CELLS, MAX_VOXEL_COORD, PARTITION_GRID, PARTITION_SCAN,
    PARTITION_SCAN_SENSOR_ORDER,
};
use crate::entropy::{Cost, Encoder};
use crate::learned::Model;

/// The encoder measures the refinement on every this many chunks (the first included): the
/// decision needs a sample, not the whole cloud, and the measurement costs as much as the filter.
pub(super) const REFINE_SAMPLE_CHUNKS: usize = 4;
/// The encoder names a refinement filter only when it cuts the measured squared error by this
/// much: below it (fine steps, where cells hold single points) the gain is not worth the decoding
/// time and a file that needs 1.2.
pub(super) const REFINE_MIN_GAIN: f64 = 0.05;
/// How far the grid file's size estimated from its sampled chunks may be off for the other chunks:
/// a choice of scan order that holds whether their bytes are this fraction lower or higher is
/// made without coding them.
const GRID_ESTIMATE_MARGIN: f64 = 0.2;
/// The sweep in its sensor's order (spec §8.10.3) is kept without coding the file in the input's
/// order where it costs under this fraction of the bits a point of the input's order's sample
/// (whose short runs cost a little more than a whole file's chunks).
const SENSOR_ORDER_SURE: f64 = 0.9;

/// Scan order with merged duplicates is tried where merging the grid's cells kept at least this
/// fraction of the points (measured on KITTI `val`, Ouster and an HDL-32E sweep: where fewer, the
/// merged grid won on every file).
const MERGED_SCAN_MIN_KEPT: f64 = 0.3;

/// Encodes a cloud. All coordinates must be finite (see [`PointCloud::drop_non_finite`]).
pub fn encode(cloud: &PointCloud, opts: &EncodeOptions) -> Result<Vec<u8>, EncodeError> {
    let untrained;
    let opts = match opts.trained {
        true => opts,
        false => {
            untrained = EncodeOptions { refine: None, learned: None, ..opts.clone() };
            &untrained
        }
    };
    // Kept in the input's order: in scan order or the records layout, neither with learned voxels.
    let keep = opts.keep_order == Some(true);
    let unlearned;
    let opts = match keep && opts.learned.is_some() {
        false => opts,
        true => {
            unlearned = EncodeOptions { learned: None, ..opts.clone() };
            &unlearned
        }
    };
    let cells = check(cloud, opts)?;
    let (lo, hi) = cloud.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
    check_extent(lo, hi, cells, opts.step)?;
    if records_layout(cloud, opts)? {
        return encode_records(cloud, &EncodeOptions { learned: None, ..opts.clone() }, lo, hi, cells);
    }
    let shape = direct::Shape::new(cells);
    let (mut values, quantisation, attributes) = Quantised::of(cloud, opts);
    let las = LasCoding::of(cloud, opts, values.returns.is_some())?;
    // Scan order codes positions and at most an intensity, point by point (spec §8.10), and no
    // learned voxel: with a model offered, only coding every chunk tells whether any is learned.
    // With merged duplicates, scan order drops repeated cells instead (spec §10.3, 1.18).
    let scan_possible =
        opts.scan && (!opts.merge_duplicates || opts.scan_merge) && !attributes.beyond_intensity() && las.is_none();
    if keep && !scan_possible {
        return encode_records(cloud, opts, lo, hi, cells);
    }
    let mut order = sorted_points(
        &cloud.positions,
        lo,
        opts.step,
        &shape,
        &values,
        attributes.any(),
        worker_count(opts.threads, 2),
    );
    // Merging: direct voxels code the merged cells, learned offers still see every input point
    // (a learned piece costs the same whatever its point count, and the model was trained on raw
    // sweeps), so keep the unmerged order too.
    let mut unmerged: Option<(Vec<SortedPoint>, Quantised)> = None;
    let merged;
    // With merging: each kept point's first input point and how many it merged.
    let mut merged_runs: Vec<(u32, u32)> = Vec::new();
    // Scan order codes the input's points (and their intensities) in its own order, merged or not.
    let scan_intensity = match opts.merge_duplicates && scan_possible {
        true => values.intensity.clone(),
        false => None,
    };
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
    if chunks.iter().any(|c| c.len() > u32::MAX as usize) {
        return Err(EncodeError::TooManyPoints(cloud.len()));
    }
    let quant = opts.learned_quant.unwrap_or_else(|| learned::default_quant(opts.step));
    // Spec §8.3.8: the direct voxels start from trained contexts where their table may be named:
    // not with LAS fields coded without their acquisition order, which a 1.11 or later file has.
    let named = opts.trained && opts.context_priors && las.as_ref().is_none_or(|l| l.order);
    let contexts = named.then(|| priors::Table::get(priors::TABLE_1)).flatten();
    let coder = ChunkCoder {
        shape,
        geometry: Geometry { origin: lo, step: opts.step, cells },
        model: opts.learned.as_deref().map(|m| (m, quant)),
        lambda: opts.rd_lambda * opts.step * opts.step,
        filter: opts.refine.and_then(refine::Filter::get),
        attributes,
        las: las.as_ref(),
        contexts,
    };
    // Merged, scan order is tried only where merging kept enough points: where cells hold several
    // points each, the grid's merged cells cost far less than points along rings.
    let scan_possible = scan_possible
        && (!opts.merge_duplicates || positions.len() as f64 >= MERGED_SCAN_MIN_KEPT * cloud.len() as f64);
    let lazy = scan_possible && opts.learned.is_none();
    // Where scan order is tried, the refinement is measured on the sampled chunks only when the
    // file needs it: a sweep whose scan-order file wins whatever the grid's D never measures it.
    let code = |k: usize, refine_threads: usize| {
        let points = &order[chunks[k].clone()];
        let input = ChunkInput { points, positions, values: &values };
        let unmerged = unmerged.as_ref().map(|(raw, raw_values)| {
            // The same voxels' points before merging: both orders sort by voxel key first.
            let from = raw.partition_point(|p| p.voxel < points[0].voxel);
            let to = raw.partition_point(|p| p.voxel <= points[points.len() - 1].voxel);
            ChunkInput { points: &raw[from..to], positions: &cloud.positions, values: raw_values }
        });
        let measure = (k % REFINE_SAMPLE_CHUNKS == 0 && !lazy).then_some(refine_threads);
        coder.encode(&input, unmerged.as_ref(), measure)
    };
    // The chunks the refinement is measured on come first: they decide the refinement, and they
    // estimate the grid file's size, so that a sweep whose scan-order file clearly wins never
    // codes the others. The measurement runs on the threads these chunks leave idle.
    let (sampled, others): (Vec<usize>, Vec<usize>) = (0..chunks.len()).partition(|k| k % REFINE_SAMPLE_CHUNKS == 0);
    let refine_threads = (worker_count(opts.threads, usize::MAX) / sampled.len().max(1)).max(1);
    // The search for the sensor needs no grid: it runs beside the sampled chunks (its result is
    // the same on any thread, and wasted only where scan order is not tried).
    let (sampled_coded, search) = std::thread::scope(|s| {
        let search =
            (lazy && worker_count(opts.threads, 2) > 1).then(|| s.spawn(|| search_sensor(cloud, (lo, hi), opts, true)));
        let coded = parallel_map(&sampled, opts.threads, |&k| code(k, refine_threads));
        (coded, search.and_then(|h| h.join().ok()))
    });
    let code_others = || parallel_map(&others, opts.threads, |&k| code(k, 1));
    // Spec §10.1: refine when, over the chunks measured, the refined positions of the coded points
    // are clearly closer to them than their cells' centres.
    let measured_now = sampled_coded.iter().fold(RefineSse::default(), |s, c| s.plus(c.refine_sse));
    let measured_later = std::cell::OnceCell::new();
    let sse = || match (lazy, coder.filter) {
        (true, Some(f)) => *measured_later.get_or_init(|| {
            // Without a model every voxel is direct: the measured points are the chunk's.
            let measure = |&k: &usize| {
                let points = &order[chunks[k].clone()];
                let cells: Vec<[u64; 3]> = points.iter().map(|p| coder.global_cell(p)).collect();
                let inputs: Vec<u32> = points.iter().map(|p| p.index).collect();
                refine_sse(f, &cells, &inputs, positions, &coder.geometry, refine_threads)
            };
            parallel_map(&sampled, opts.threads, measure).into_iter().fold(RefineSse::default(), RefineSse::plus)
        }),
        _ => measured_now,
    };
    // A grid as fine as a LAS source's scale holds every point exactly: refining can only move them.
    let exact = cloud.las.as_ref().is_some_and(|m| opts.step <= m.finest_scale());
    let offered = opts.refine.filter(|&id| refine::Filter::get(id).is_some() && !exact);
    let refine = || {
        offered.filter(|_| {
            let sse = sse();
            sse.refined < (1.0 - REFINE_MIN_GAIN) * sse.centres
        })
    };
    let others_coded = (!lazy).then(code_others);
    let any_learned = sampled_coded.iter().chain(others_coded.iter().flatten()).any(|c| c.modes[1] > 0);
    let model = opts.learned.as_deref().filter(|_| any_learned);
    let header = Header {
        // Spec §8.11.9: the chunks' acquisition orders came with 1.11.
        version_minor: if las.as_ref().is_some_and(|l| l.order) { container::LAS_ORDER_MINOR } else { 0 },
        // Learned voxels of a merged file decode to their unmerged point count; without a model
        // every chunk decodes its points.
        point_count: match &others_coded {
            Some(o) => sampled_coded.iter().chain(o).map(|c| c.entry.point_count as u64).sum(),
            None => order.len() as u64,
        },
        voxel_count,
        chunk_count: chunks.len() as u32,
        // Only a file that holds learned voxels needs (and names) the model: a decoder without it
        // can still read a file where every voxel chose direct coding.
        model_hash: model.map_or([0; 32], |m| m.hash()),
        learned_quant: model.map(|_| quant),
        context_table: contexts.map(|_| priors::TABLE_1),
        ..cloud_header(opts, (lo, hi), cells, &quantisation, attributes, las.is_some())
    };
    let spreads = || refine().and_then(refine::Filter::get).is_some_and(|f| f.spreads());
    let density = (opts.density && !merged_runs.is_empty() && spreads())
        .then(|| density_table(&cloud.positions, &merged_runs, lo, hi, opts.step))
        .flatten();
    let sampled_bytes: usize = sampled_coded.iter().map(|c| c.bytes.len()).sum();
    let sampled_points: usize = sampled.iter().map(|&k| chunks[k].len()).sum();
    let write_grid = |others_coded: Vec<CodedChunk>| {
        let mut sampled_coded = sampled_coded.into_iter();
        let mut others_coded = others_coded.into_iter();
        let coded: Vec<(IndexEntry, Vec<u8>)> = (0..chunks.len())
            .filter_map(|k| if k % REFINE_SAMPLE_CHUNKS == 0 { sampled_coded.next() } else { others_coded.next() })
            .map(|c| (c.entry, c.bytes))
            .collect();
        container::write_with_contexts(&header, cloud.las.as_ref(), refine(), density.as_ref(), &coded)
    };
    let mut grid = match others_coded {
        Some(o) => GridFile::Coded(write_grid(o)),
        None => {
            let entry =
                IndexEntry { section_offset: 0, voxel_count: 0, point_count: 0, voxel_min: [0; 3], voxel_max: [0; 3] };
            let empty = vec![(entry, Vec::new()); chunks.len()];
            // The framing as if the refinement were named (its section's few bytes), which it is
            // where steps are coarse enough for the choice to be close.
            let framing =
                container::write_with_contexts(&header, cloud.las.as_ref(), offered, density.as_ref(), &empty).len();
            let known = (framing + sampled_bytes) as f64;
            // A voxel's points cost fewer bits each the more of them it holds (they lie closer
            // together on its surfaces): n (k - log2 n) bits for n points, k fitted to the
            // sampled chunks.
            let log_sizes = |k: usize| voxel_log_sizes(&order[chunks[k].clone()]);
            let sampled_log: f64 = sampled.iter().map(|&k| log_sizes(k)).sum();
            let k_bits = (8 * sampled_bytes) as f64 + sampled_log;
            let k_bits = k_bits / sampled_points.max(1) as f64;
            let others_bits: f64 =
                others.iter().map(|&k| (k_bits * chunks[k].len() as f64 - log_sizes(k)).max(0.0)).sum();
            GridFile::Sampled {
                known,
                estimate: known + others_bits / 8.0,
                finish: Box::new(move || write_grid(code_others())),
            }
        }
    };
    if !scan_possible || any_learned {
        return Ok(grid.into_file());
    }
    let intensity = if opts.merge_duplicates { scan_intensity.as_deref() } else { values.intensity.as_deref() };
    let Some((scan, scan_sse)) = encode_scan(cloud, opts, &header, &mut grid, intensity, search) else {
        // A point 2^24 steps or more from the sensor: scan order cannot code the sweep.
        return match keep {
            true => encode_records(cloud, opts, lo, hi, cells),
            false => Ok(grid.into_file()),
        };
    };
    if keep {
        return Ok(scan);
    }
    // Spec §8.10 (informative): the file of lower D + λ R, D the summed squared distance of each
    // input point to where it decodes (on the grid its cell's centre, times what the measured
    // chunks say the filter saves when one is named), R its bits.
    let d2 = |p: &[f64; 3], q: [f64; 3]| (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f64>();
    let centres: f64 = cloud
        .positions
        .iter()
        .map(|p| d2(p, std::array::from_fn(|a| lo[a] + ((p[a] - lo[a]) / opts.step).round() * opts.step)))
        .sum();
    let grid_sse = || match (refine(), sse()) {
        (Some(_), sse) if sse.centres > 0.0 => centres * sse.refined / sse.centres,
        _ => centres,
    };
    let lambda = opts.rd_lambda * opts.step * opts.step * 8.0;
    // Only a smaller file: the grid's D is an estimate, and it overstates a refined grid's error
    // against D1, which takes nearest neighbours.
    let wins = |grid_bytes: f64, grid_sse: f64| {
        (scan.len() as f64) < grid_bytes && scan_sse + lambda * (scan.len() as f64) < grid_sse + lambda * grid_bytes
    };
    // The grid's D lies between 0 and its cells' centres' (a named filter cuts it): the
    // refinement is measured only where the choice depends on it.
    let scan_wins =
        |grid_bytes: f64| wins(grid_bytes, centres) && (wins(grid_bytes, 0.0) || wins(grid_bytes, grid_sse()));
    Ok(if grid.scan_passes(scan_wins) { scan } else { grid.into_file() })
}

/// What a grid file's header and a records file's share: the cloud's box, grid and attributes
/// (with its LAS fields where `las`), no points, chunks or model yet.
pub(super) fn cloud_header(
    opts: &EncodeOptions,
    (lo, hi): ([f64; 3], [f64; 3]),
    cells: [u32; 3],
    quantisation: &Quantisation,
    attributes: Attributes,
    las: bool,
) -> Header {
    Header {
        version_minor: 0,
        point_count: 0,
        voxel_count: 0,
        chunk_count: 0,
        partition: PARTITION_GRID,
        attributes: attributes.header_bits() | if las { container::ATTR_LAS_FIELDS } else { 0 },
        source_format: opts.source_format,
        origin: lo,
        bbox_min: lo,
        bbox_max: hi,
        step: opts.step,
        voxel_cells: cells,
        intensity_min: quantisation.intensity_min,
        intensity_step: quantisation.intensity_step,
        colour_bits: quantisation.colour_bits,
        model_hash: [0; 32],
        learned_quant: None,
        context_table: None,
    }
}

/// Whether `opts` put `cloud` in the records layout (spec §8.12; see [`EncodeOptions::keep_order`]).
fn records_layout(cloud: &PointCloud, opts: &EncodeOptions) -> Result<bool, EncodeError> {
    match opts.keep_order {
        Some(true) if opts.merge_duplicates => Err(EncodeError::InvalidOption {
            option: "keep_order",
            reason: "merged duplicates have no input order to keep".into(),
        }),
        // A sweep that scan order can code keeps its order in scan order; which one it is shows
        // once its attributes are known (see `encode`).
        Some(true) => Ok(!opts.scan),
        Some(false) => Ok(false),
        None => Ok(!opts.merge_duplicates
            && opts.learned.is_none()
            && opts.las_fields
            && cloud.las_fields.is_some()
            && cloud.las.as_ref().is_some_and(|m| opts.step <= m.finest_scale())),
    }
}

/// Sum over the voxels of `points` (sorted) of n log2 n, n the voxel's points.
fn voxel_log_sizes(points: &[SortedPoint]) -> f64 {
    points.chunk_by(|a, b| a.voxel == b.voxel).map(|v| v.len() as f64 * (v.len() as f64).log2()).sum()
}

/// The grid file while only its sampled chunks may be coded: its size as the choice of scan order
/// (spec §8.10) needs it, and the file, whose other chunks are coded when that choice needs their
/// bytes or keeps the grid.
enum GridFile<'a> {
    Coded(Vec<u8>),
    Sampled {
        /// Bytes sure to be in the file: framing (header, sections, index) and the sampled chunks.
        known: f64,
        /// The file's size if the other chunks take the sampled ones' bytes a point.
        estimate: f64,
        /// Codes the other chunks and writes the file.
        finish: Box<dyn FnOnce() -> Vec<u8> + 'a>,
    },
}

impl GridFile<'_> {
    fn into_file(self) -> Vec<u8> {
        match self {
            GridFile::Coded(file) => file,
            GridFile::Sampled { finish, .. } => finish(),
        }
    }

    /// `passes(size)` for a test of scan order that passes for a large enough grid file: from the
    /// estimate where the test holds with the uncoded chunks' bytes GRID_ESTIMATE_MARGIN lower, or
    /// fails with them that much higher; else from the file, its other chunks coded now.
    fn scan_passes(&mut self, passes: impl Fn(f64) -> bool) -> bool {
        if let GridFile::Sampled { known, estimate, .. } = *self {
            let spread = (estimate - known) * GRID_ESTIMATE_MARGIN;
            if passes(estimate - spread) {
                return true;
            }
            if !passes(estimate + spread) {
                return false;
            }
        }
        let file = std::mem::replace(self, GridFile::Coded(Vec::new())).into_file();
        let pass = passes(file.len() as f64);
        *self = GridFile::Coded(file);
        pass
    }
}

/// Checks the options and the points; returns the voxel's cells per axis.
pub(super) fn check(cloud: &PointCloud, opts: &EncodeOptions) -> Result<[u32; 3], EncodeError> {
    if !(opts.step.is_finite() && opts.step > 0.0) {
        return Err(EncodeError::InvalidOption {
            option: "step",
            reason: format!("{} is not a positive number", opts.step),
        });
    }
    let mut cells = [0u32; 3];
    for (cell, &size) in cells.iter_mut().zip(&opts.voxel_metres()) {
        let c = (size / opts.step).round();
        if !(c >= 1.0 && c <= MAX_VOXEL_CELLS as f64) {
            return Err(EncodeError::InvalidOption {
                option: "voxel_size",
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
    Ok(cells)
}

/// Checks that the bounding box `lo..hi` fits 2^21 voxels of `cells` steps on each axis (spec §8.1).
fn check_extent(lo: [f64; 3], hi: [f64; 3], cells: [u32; 3], step: f64) -> Result<(), EncodeError> {
    for a in 0..3 {
        let max_cells = cells[a] as u64 * MAX_VOXEL_COORD as u64;
        if ((hi[a] - lo[a]) / step).round() >= max_cells as f64 {
            return Err(EncodeError::TooLarge { axis: ['x', 'y', 'z'][a], extent: hi[a] - lo[a], step, max_cells });
        }
    }
    Ok(())
}

/// Points in each of the 8 runs that sample a sweep in scan order before it is coded whole.
const SAMPLE_RUN: usize = 4096;
/// A sweep not written ring after ring keeps the grid, before the sensor search moves, where the
/// 8-run sample about the search's best start costs this many times the grid file's bytes a
/// point: the sample overstated the scan-order file by at most 16 % (over doc/speed.md's 165
/// cases), and scan order is kept only when its file is smaller.
const START_SAMPLE_MAX: f64 = 1.2;

/// A sweep whose input order is not searched also searches the centre for its sensor's order
/// where that order about the search's starts costs more than this fraction of the grid file's
/// bytes (the starts then miss the sensor: a vehicle or map frame).
const OFF_FRAME_SORTED_MAX: f64 = 0.8;

/// ... and only up to this step (metres): above it the grid wins such sweeps anyway, and a
/// ring-major sweep whose coarse sample looks column-major would pay the search's moves for nothing
/// (they doubled the encode time of KITTI sweeps at 20 cm).
const OFF_FRAME_STEP_MAX: f64 = 0.05;

/// The sensor search (spec §8.10, informative), and what it tells before the grid is known.
struct Searched {
    search: scan::CentreSearch,
    /// The centre the search ends at, when already run.
    centre: Option<[f64; 3]>,
}

/// The sensor search's start about the cloud of `bounds`; with `eager`, also its moves for a sweep written ring after ring
/// (cheap: lag 1's cost on 2048 points), where for one that is not they find the beams and code
/// runs at every move, which the grid may tell are not worth it.
fn search_sensor(cloud: &PointCloud, bounds: ([f64; 3], [f64; 3]), opts: &EncodeOptions, eager: bool) -> Searched {
    let search = scan::CentreSearch::new(&cloud.positions, bounds, opts.step).with_threads(opts.threads);
    let centre = (eager && !(opts.scan_layouts && search.beam_ordered())).then(|| search.refine());
    Searched { search, centre }
}

/// Bytes of 8 runs of SAMPLE_RUN consecutive points spread over `cloud` (at least 16 runs long),
/// each coded on its own in scan order about `centre`, in the beam layout where `sensor` is given
/// and that is smaller; `None` where a point lies 2^24 steps or more from the centre. The runs are
/// coded on up to `threads` threads (each on its own, so the sums are the same on any).
#[allow(clippy::too_many_arguments)] // each is one fact about the sample; a struct would only rename them
fn sample_bytes(
    cloud: &PointCloud,
    intensity: Option<&[u16]>,
    centre: [f64; 3],
    sensor: Option<&scan::sensor::Beams>,
    step: f64,
    with_shots: bool,
    threads: usize,
    merge: bool,
) -> Option<SampleBytes> {
    let n = cloud.len();
    let runs: Vec<usize> = (0..8).collect();
    let coded = parallel_map(&runs, threads, |&i| {
        let s = i * (n - SAMPLE_RUN) / 7;
        let run = scan_quantise(&cloud.positions[s..s + SAMPLE_RUN], centre, step)?;
        // With merging, each run of repeated points as its first.
        let kept: Vec<usize> = match merge {
            true => scan::run_starts(&run).split_last().map_or(vec![], |(_, k)| k.to_vec()),
            false => (0..SAMPLE_RUN).collect(),
        };
        let (run, positions) = (picked(&run, &kept), picked(&cloud.positions[s..s + SAMPLE_RUN], &kept));
        let values = intensity.map(|v| picked(&v[s..s + SAMPLE_RUN], &kept));
        let values = values.as_deref();
        let by_lag = scan::encode_chunk_lag(centre, &run, values, false).len();
        // Every other run in the shot layout, against the same runs in the lag layout.
        let by_shots = (with_shots && i % 2 == 0)
            .then(|| shot_chunk(&positions, centre, scan::Source::Points(&run, values, None)).0.len());
        let by_scan = by_shots.map_or(by_lag, |b| b.min(by_lag));
        let by_beams = sensor.map(|b| {
            let beam_of = picked(&b.beam_of[s..s + SAMPLE_RUN], &kept);
            scan::encode_chunk_beams(centre, &run, values, scan::ChunkBeams { beam_of: &beam_of, ..b.chunk(s, s) })
        });
        let best = by_beams.map_or(by_scan, |b| b.len().min(by_scan));
        Some(SampleBytes { best, lag: by_shots.map_or(0, |_| by_lag), shots: by_shots.unwrap_or(0) })
    });
    let coded: Vec<SampleBytes> = coded.into_iter().collect::<Option<_>>()?;
    Some(coded.iter().fold(SampleBytes { best: 0, lag: 0, shots: 0 }, |a, b| SampleBytes {
        best: a.best + b.best,
        lag: a.lag + b.lag,
        shots: a.shots + b.shots,
    }))
}

/// The items of `v` at `at`, in that order.
fn picked<T: Copy>(v: &[T], at: &[usize]) -> Vec<T> {
    at.iter().map(|&i| v[i]).collect()
}

/// The chunk of input points `positions` (their quantised points and what else `src` has) in the
/// shot layout about `centre`, its step measured on the input (spec §8.10.2).
fn shot_chunk(positions: &[[f64; 3]], centre: [f64; 3], src: scan::Source) -> (Vec<u8>, scan::ring_filter::Rings) {
    let lag = scan::lag::choose_lag(src.points().unwrap_or_default());
    scan::encode_chunk_shots(centre, src, Some((lag, &scan::input_steps(positions, centre, lag))))
}

/// What [`sample_bytes`] measured: the sample in the smallest layout of each run, and the runs
/// coded in both the lag and the shot layouts in each of them.
struct SampleBytes {
    best: usize,
    lag: usize,
    shots: usize,
}

/// Points in spherical coordinates about `centre` (spec §8.10); `None` where one lies 2^24 steps
/// or more from it.
fn scan_quantise(points: &[[f64; 3]], centre: [f64; 3], step: f64) -> Option<Vec<scan::Spherical>> {
    points.iter().map(|&p| scan::quantise([p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]], step)).collect()
}

/// The cloud in scan order (spec §8.10): in the input's order, or (partition 3, §8.10.3) in the
/// order of the sensor's beams where that file is smaller and `opts` allows it. `None` when a
/// point lies 2^24 steps or more from the centre, or where the checks against `grid_file` say
/// scan order does not pay (never with `keep_order == Some(true)`). `searched`: the sensor
/// search, when already run.
fn encode_scan(
    cloud: &PointCloud,
    opts: &EncodeOptions,
    grid: &Header,
    grid_file: &mut GridFile,
    intensity: Option<&[u16]>,
    searched: Option<Searched>,
) -> Option<(Vec<u8>, f64)> {
    // A sample first: 8 runs of SAMPLE_RUN consecutive points spread over the cloud, each coded
    // on its own about the search's best start. Where they need 30 % more bits a point than the
    // grid file (coarse steps, where a cell stands for many points), neither the search for the
    // sensor nor the rest is worth its time.
    let Searched { search, centre: refined } =
        searched.unwrap_or_else(|| search_sensor(cloud, (grid.bbox_min, grid.bbox_max), opts, false));
    let refine = || refined.unwrap_or_else(|| search.refine());
    let keep = opts.keep_order == Some(true);
    let merge = opts.merge_duplicates;
    let sensor_order = opts.scan_sensor_order && opts.scan_layouts && !keep;
    // A sweep not written ring after ring searches by the beam layout's cost, and is sampled about
    // the centre that search ends at: its starts may be metres from the sensor. Where its best
    // start costs twice the grid's bits a point in the input's order (no rings, as a Livox's
    // sweep, or no order, a shuffled one), or the sample about that start START_SAMPLE_MAX times
    // the grid's bytes a point, the input's order is not searched (the search's moves find the
    // beams and code runs at every move): only the sensor's order is tried, about that start and
    // the origin (a sweep in its sensor's frame).
    let n = cloud.len();
    // The 8-run sample costs at most `times` the grid file's bytes a point.
    let sample_within =
        |bytes: usize, times: f64| move |g: f64| bytes as f64 / (8 * SAMPLE_RUN) as f64 <= times * g / n as f64;
    let beam_ordered = opts.scan_layouts && search.beam_ordered();
    // The beams about the search's best start: sampled about below, and the start of the
    // sensor's order where the input's is not searched.
    let rough_beams = std::cell::OnceCell::new();
    let beams_at_rough = || rough_beams.get_or_init(|| scan::sensor::find(&cloud.positions, search.rough())).as_ref();
    let input_order = keep
        || !beam_ordered
        || (grid_file.scan_passes(|g| search.beam_bits_per_point() <= 2.0 * g * 8.0 / n as f64)
            && !(n >= 16 * SAMPLE_RUN && {
                // A point too far from the start may not be from the centre the search ends at.
                sample_bytes(cloud, intensity, search.rough(), beams_at_rough(), opts.step, false, opts.threads, merge)
                    .is_some_and(|b| !grid_file.scan_passes(sample_within(b.best, START_SAMPLE_MAX)))
            }));
    if !input_order && !sensor_order {
        return None;
    }
    let beam_centre = (beam_ordered && input_order).then(refine);
    let sensor = beam_centre.and_then(|c| scan::sensor::find(&cloud.positions, c));
    // The shot layout (1.12) where it is smaller: tried on every chunk of a small cloud (or one
    // whose input order is not sampled), and on a large one decided by half the sample's runs
    // (both layouts on every chunk would double the time).
    let mut shots = if opts.scan_shots { Shots::Both } else { Shots::Never };
    // Bits a point of the sample in the input's order, where it is coded.
    let mut input_sample_bits = None;
    if input_order && n >= 16 * SAMPLE_RUN {
        let rough = beam_centre.unwrap_or_else(|| search.rough());
        let with_shots = shots == Shots::Both;
        let bytes = sample_bytes(cloud, intensity, rough, sensor.as_ref(), opts.step, with_shots, opts.threads, merge)?;
        if !keep && !grid_file.scan_passes(sample_within(bytes.best, 1.3)) {
            return None;
        }
        // One layout for every chunk: the shot layout where it is 1 % smaller.
        if with_shots {
            let smaller = bytes.shots as f64 <= 0.99 * bytes.lag as f64;
            shots = if smaller { Shots::Only } else { Shots::Never };
        }
        input_sample_bits = Some((8 * bytes.best) as f64 / (8 * SAMPLE_RUN) as f64);
    }
    let centre = match input_order {
        true => beam_centre.unwrap_or_else(refine),
        false => search.rough(),
    };
    let in_sensor_order = |centre: [f64; 3], b: &scan::sensor::Beams| {
        let order = b.sensor_order(&cloud.positions, centre);
        let positions: Vec<[f64; 3]> = order.iter().map(|&i| cloud.positions[i]).collect();
        let values: Option<Vec<u16>> = intensity.map(|v| order.iter().map(|&i| v[i]).collect());
        let beams = b.permuted(&order);
        let coding = ScanCoding { sensor: Some(&beams), shots, sorted: true, merge };
        scan_file(&positions, values.as_deref(), cloud, centre, coding, opts, grid)
    };
    let mut sorted: Option<(Vec<u8>, f64)> = None;
    let starts: &[[f64; 3]] = match input_order {
        true => &[centre],
        false if centre == [0.0; 3] => &[centre],
        false => &[centre, [0.0; 3]],
    };
    for &start in starts.iter().filter(|_| sensor_order) {
        let found_here;
        let found = match input_order {
            true => None,
            false if start == search.rough() => beams_at_rough(),
            false => {
                found_here = scan::sensor::find(&cloud.positions, start);
                found_here.as_ref()
            }
        };
        let Some(beams) = found.or(sensor.as_ref().filter(|_| input_order)) else { continue };
        let other = in_sensor_order(start, beams);
        if other.as_ref().is_some_and(|o| sorted.as_ref().is_none_or(|s| o.0.len() < s.0.len())) {
            sorted = other;
        }
    }
    // Where the input's order was not searched and the sensor's order about the starts is not
    // clearly under the grid (a sweep off its sensor's frame: the starts miss the sensor by a
    // metre or more), the search's moves are worth their time: the sensor's order about where
    // they end, from the columns' axis where the sweep has one.
    let off_frame = !input_order
        && sensor_order
        && opts.step <= OFF_FRAME_STEP_MAX
        && search.start_has_beams()
        && !sorted.as_ref().is_some_and(|s| grid_file.scan_passes(|g| s.0.len() as f64 <= OFF_FRAME_SORTED_MAX * g));
    if off_frame {
        // Written column after column, the columns' lines meet at the sensor's axis: the moves
        // start there (at the start's height), else from the search's start.
        let moved = match scan::sensor::column_axis(&cloud.positions) {
            Some((c, miss)) if miss <= scan::sensor::COLUMN_FIT_MAX => search.refine_about([c[0], c[1], centre[2]]),
            _ => refine(),
        };
        let found = (!starts.contains(&moved)).then(|| scan::sensor::find(&cloud.positions, moved)).flatten();
        if let Some(other) = found.and_then(|b| in_sensor_order(moved, &b)) {
            if sorted.as_ref().is_none_or(|s| other.0.len() < s.0.len()) {
                sorted = Some(other);
            }
        }
    }
    // The file in the input's order is coded only where the sample leaves it a chance.
    let sorted_bits = sorted.as_ref().map(|s| (8 * s.0.len()) as f64 / n as f64);
    let sure = sorted_bits.zip(input_sample_bits).is_some_and(|(s, i)| s < SENSOR_ORDER_SURE * i);
    let kept = match input_order && !sure {
        true => {
            let coding = ScanCoding { sensor: sensor.as_ref(), shots, sorted: false, merge };
            Some(scan_file(&cloud.positions, intensity, cloud, centre, coding, opts, grid)?)
        }
        false => None,
    };
    match (kept, sorted) {
        (Some(k), Some(s)) if s.0.len() < k.0.len() => Some(s),
        (Some(k), _) => Some(k),
        (None, s) => s,
    }
}

/// How [`scan_file`] codes its chunks.
#[derive(Clone, Copy)]
struct ScanCoding<'a> {
    /// The beams, for the beam layout where it is smaller.
    sensor: Option<&'a scan::sensor::Beams>,
    shots: Shots,
    /// The points are in the sensor's order, not the input's (partition 3).
    sorted: bool,
    /// Drop each point whose cell repeats the point's before it, with a density table (1.18).
    merge: bool,
}

/// The scan-order file of the points at `positions` (in the order coded), with their quantised
/// `intensity`, about `centre`: chunks of `chunk_points` consecutive points, each indexed with the
/// box of the grid cells its decoded points fall in (clamped to the grid, which a decoded point may
/// leave by up to 0.87 step: the region rule's margin of one step, §6.1, covers it), each in the
/// layout `coding` allows that is smallest, and ring filter 1 named where it lowers the error.
/// Returns the file and the summed squared distance of each point to where it decodes; `None`
/// when a point lies 2^24 steps or more from the centre.
fn scan_file(
    positions: &[[f64; 3]],
    intensity: Option<&[u16]>,
    cloud: &PointCloud,
    centre: [f64; 3],
    coding: ScanCoding,
    opts: &EncodeOptions,
    grid: &Header,
) -> Option<(Vec<u8>, f64)> {
    let ScanCoding { sensor, shots, sorted, merge } = coding;
    // On the input's own grid, each point's cell exactly (spec §10.4): its spherical coordinates
    // are then those of the cell.
    let cells = opts.scan_cells.then(|| scan::grid_cells(positions, opts.step)).flatten();
    let centre_cell = scan::centre_cell(centre, opts.step).ok()?;
    let cells: Option<Vec<[i64; 3]>> =
        cells.map(|c| c.iter().map(|k| std::array::from_fn(|a| k[a] - centre_cell[a])).collect());
    let points = match &cells {
        Some(cells) => cells
            .iter()
            .map(|k| scan::quantise(k.map(|v| v as f64 * opts.step), opts.step))
            .collect::<Option<Vec<_>>>()?,
        None => scan_quantise(positions, centre, opts.step)?,
    };
    // Spec §10.3 (1.18): with merging, each run of points in one cell (the same coded point) as
    // its first, and a density table of the runs' lengths by range.
    let runs = merge.then(|| match &cells {
        Some(cells) => scan::run_starts(cells),
        None => scan::run_starts(&points),
    });
    let input = positions;
    let kept_beams;
    let (points, cells, positions, intensity, sensor, density) = match &runs {
        None => (points, cells, positions.to_vec(), intensity.map(<[u16]>::to_vec), sensor, None),
        Some(starts) => {
            let kept = &starts[..starts.len() - 1];
            let lengths = starts.windows(2).map(|w| (w[1] - w[0]) as u64);
            let density = (opts.density && opts.refine.is_some() && opts.trained)
                .then(|| refine::scan_density(kept.iter().map(|&i| points[i].range).zip(lengths), centre))
                .flatten();
            kept_beams = sensor.map(|b| b.permuted(kept));
            let cells = cells.as_deref().map(|c| picked(c, kept));
            let intensity = intensity.map(|v| picked(v, kept));
            (picked(&points, kept), cells, picked(positions, kept), intensity, kept_beams.as_ref(), density)
        }
    };
    // The input points each coded point stands for.
    let members = |i: usize| runs.as_ref().map_or(i..i + 1, |r| r[i]..r[i + 1]);
    let (positions, intensity) = (&positions[..], intensity.as_deref());
    let size = opts.chunk_points.max(1);
    let ranges: Vec<(usize, usize)> =
        (0..points.len()).step_by(size).map(|s| (s, (s + size).min(points.len()))).collect();
    let grid_cells = grid.voxel_cells;
    // Spec §10.5: ring filter 1, where it brings the decoded points closer to the input (cells
    // chunks decode to the input's own cells, which it would only move).
    let ring_filter = (opts.trained && opts.refine.is_some() && opts.scan_refine && cells.is_none())
        .then(scan::ring_filter::RingFilter::get)
        .flatten();
    // A file that names the filter is a 1.13 file, and one in the sensor's order a 1.15 file,
    // whose chunks name their layout: lag chunks are coded so at once where the filter may be
    // named (it nearly always is) or always are.
    let (lag_frame, beam_frame) = match cells {
        Some(_) => (scan::Frame::Cells, scan::Frame::Cells),
        None if sorted || ring_filter.is_some() => (scan::Frame::Layouts, scan::Frame::Layouts),
        None => (scan::Frame::Unframed, scan::Frame::Layouts),
    };
    let coded = parallel_map(&ranges, opts.threads, |&(s, e)| {
        let values = intensity.map(|v| &v[s..e]);
        let src = scan::Source::Points(&points[s..e], values, cells.as_ref().map(|c| &c[s..e]));
        let by_shots = (shots != Shots::Never).then(|| shot_chunk(&positions[s..e], centre, src));
        let by_lag = (shots != Shots::Only).then(|| scan::encode_chunk_as(centre, src, lag_frame, None));
        // The smaller of the two (the lag layout at a tie), then the beam layout where it is
        // smaller still, counting the byte a 1.9 chunk may spend on its layout.
        let (layout, (bytes, rings)) = match (by_lag, by_shots) {
            (Some(l), Some(t)) if t.0.len() < l.0.len() => (scan::Layout::Shots, t),
            (Some(l), _) => (scan::Layout::Lag, l),
            (None, Some(t)) => (scan::Layout::Shots, t),
            (None, None) => (scan::Layout::Lag, scan::encode_chunk_as(centre, src, lag_frame, None)),
        };
        let by_beams = sensor
            .map(|b| scan::encode_chunk_as(centre, src, beam_frame, Some(b.chunk(s, e))))
            .filter(|b| b.0.len() < bytes.len());
        let (layout, (bytes, rings)) = by_beams.map_or((layout, (bytes, rings)), |b| (scan::Layout::Beams, b));
        // Spec §10.3 (1.18): the decoder follows each point by its copies, before the ring filter.
        let copies = density.as_ref().map_or_else(|| vec![1; e - s], |d| scan::copies(&points[s..e], &d.counts));
        let plain: Vec<[f64; 3]> = (s..e)
            .zip(&copies)
            .flat_map(|(i, &c)| {
                let at = match &cells {
                    Some(cells) => scan::cell_position(centre_cell, cells[i], opts.step),
                    None => scan::position(centre, points[i], opts.step),
                };
                std::iter::repeat_n(at, c as usize)
            })
            .collect();
        let filtered = ring_filter.map(|f| match density {
            Some(_) => {
                let (expanded, rings) = scan::expand(&points[s..e], &rings, &copies);
                f.positions(centre, &expanded, &rings, opts.step)
            }
            None => f.positions(centre, &points[s..e], &rings, opts.step),
        });
        let measure = |decoded: &[[f64; 3]]| {
            let (mut lo, mut hi) = ([u32::MAX; 3], [0u32; 3]);
            let mut sse = 0.0;
            // Each input point against its run's copy of its place (the last copy for the rest).
            let mut first = 0;
            for (i, &c) in (s..e).zip(&copies) {
                let at = &decoded[first..first + c as usize];
                for (j, p) in input[members(i)].iter().enumerate() {
                    let x = at[j.min(at.len() - 1)];
                    sse += (0..3).map(|a| (x[a] - p[a]).powi(2)).sum::<f64>();
                }
                first += c as usize;
            }
            for x in decoded {
                for a in 0..3 {
                    let q = ((x[a] - grid.origin[a]) / opts.step).floor().max(0.0) as u64;
                    let v = (q / grid_cells[a] as u64).min(MAX_VOXEL_COORD as u64 - 1) as u32;
                    lo[a] = lo[a].min(v);
                    hi[a] = hi[a].max(v);
                }
            }
            let entry = IndexEntry {
                section_offset: 0,
                voxel_count: 1,
                point_count: (e - s) as u32,
                voxel_min: lo,
                voxel_max: hi,
            };
            (entry, sse)
        };
        (measure(&plain), filtered.map(|f| measure(&f)), layout, bytes)
    });
    // Named for the whole file when it lowers the summed squared error of the points to their input.
    let plain_sse: f64 = coded.iter().map(|c| c.0 .1).sum();
    let ring_sse: Option<f64> = coded.iter().map(|c| c.1.map(|m| m.1)).sum();
    let ring = ring_sse.is_some_and(|r| r < plain_sse);
    let sse = if ring { ring_sse.unwrap_or(plain_sse) } else { plain_sse };
    // A 1.9 file when any chunk takes another layout than lag (1.12 for the shot layout, 1.13 with
    // the ring filter): then every chunk names its layout (as every chunk of a 1.10 file with
    // cells, or of a 1.15 file in the sensor's order, does).
    let with_shots = coded.iter().any(|c| c.2 == scan::Layout::Shots);
    let layouts = coded.iter().any(|c| c.2 != scan::Layout::Lag);
    let framed = layouts || ring || sorted || density.is_some();
    let coded: Vec<(IndexEntry, Vec<u8>)> = coded
        .into_iter()
        .zip(&ranges)
        .map(|((plain, filtered, layout, bytes), &(s, e))| {
            let entry = match filtered {
                Some((entry, _)) if ring => entry,
                _ => plain.0,
            };
            match layout {
                scan::Layout::Lag if cells.is_none() && framed != (lag_frame == scan::Frame::Layouts) => {
                    (entry, scan::encode_chunk_lag(centre, &points[s..e], intensity.map(|v| &v[s..e]), framed))
                }
                _ => (entry, bytes),
            }
        })
        .collect();
    let header = Header {
        version_minor: match (&cells, layouts) {
            _ if sorted => container::SCAN_SENSOR_ORDER_MINOR,
            _ if ring => container::SCAN_REFINEMENT_MINOR,
            _ if with_shots => container::SCAN_SHOTS_MINOR,
            (Some(_), _) => container::SCAN_CELLS_MINOR,
            (None, true) => container::SCAN_LAYOUTS_MINOR,
            (None, false) => 0,
        },
        point_count: points.len() as u64,
        voxel_count: coded.len() as u64,
        chunk_count: coded.len() as u32,
        partition: if sorted { PARTITION_SCAN_SENSOR_ORDER } else { PARTITION_SCAN },
        attributes: if intensity.is_some() { ATTR_INTENSITY } else { 0 },
        ..grid.clone()
    };
    let refine = ring.then_some(scan::ring_filter::FILTER_RING_1);
    Some((container::write(&header, cloud.las.as_ref(), refine, density.as_ref(), &coded), sse))
}

/// Where a scan-order file tries the shot layout (spec §8.10.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Shots {
    Never,
    /// On every chunk beside the lag layout.
    Both,
    /// Instead of the lag layout (the sample found it smaller).
    Only,
}

/// The points of one chunk: sorted entries whose indices refer to `positions` and `values`.
#[derive(Clone, Copy)]
struct ChunkInput<'a> {
    points: &'a [SortedPoint],
    positions: &'a [[f64; 3]],
    values: &'a Quantised,
}

/// One coded chunk.
struct CodedChunk {
    entry: IndexEntry,
    bytes: Vec<u8>,
    /// Voxels per mode: [direct, learned].
    modes: [u64; 2],
    /// With a refinement filter, on a measured chunk: what refining its direct points gains.
    refine_sse: RefineSse,
}

/// What every chunk of a file is coded with, set once per file.
struct ChunkCoder<'a> {
    shape: direct::Shape,
    geometry: Geometry,
    /// The learned transform and its quantisation, when voxels are offered to it.
    model: Option<(&'a Model, LearnedQuant)>,
    /// Rate-distortion trade-off in m² per bit (spec §8.2).
    lambda: f64,
    /// The refinement filter offered (spec §10.1).
    filter: Option<&'static refine::Filter>,
    attributes: Attributes,
    /// The cloud's LAS fields (spec §8.11), coded after each chunk's last voxel.
    las: Option<&'a LasCoding<'a>>,
    /// The trained contexts the direct voxels start from (spec §8.3.8), when the file names them.
    contexts: Option<&'static priors::Table>,
}

/// How a cloud's LAS fields are coded (spec §8.11).
pub(super) struct LasCoding<'a> {
    pub(super) fields: &'a crate::LasFields,
    /// The widths of the extra-bytes fields.
    pub(super) widths: Vec<u8>,
    /// The cloud is in order of GPS time, which the decoder restores.
    gps_ordered: bool,
    /// Each chunk codes its acquisition order (spec §8.11.9).
    order: bool,
}

impl<'a> LasCoding<'a> {
    /// The cloud's LAS fields when `opts` codes them; `coded_returns`: whether the file has the
    /// returns (the decoder's order of GPS time breaks ties by return number).
    pub(super) fn of(
        cloud: &'a PointCloud,
        opts: &EncodeOptions,
        coded_returns: bool,
    ) -> Result<Option<Self>, EncodeError> {
        let Some(fields) =
            cloud.las_fields.as_ref().filter(|_| opts.las_fields && opts.learned.is_none() && !opts.merge_duplicates)
        else {
            return Ok(None);
        };
        fields.check(cloud.len()).map_err(EncodeError::InvalidLasFields)?;
        let vlrs = cloud.las.as_ref().map_or(&[][..], |m| &m.vlrs);
        let returns = cloud.returns.as_deref().filter(|_| coded_returns);
        Ok(Some(LasCoding {
            fields,
            widths: las_fields::extra_widths(vlrs, fields.extra_len),
            gps_ordered: las_fields::is_gps_ordered(fields, returns),
            order: opts.las_order,
        }))
    }
}

impl ChunkCoder<'_> {
    /// Codes one chunk. With merged duplicates, `unmerged` holds the same voxels' input points,
    /// which the learned offers code instead. `measure`: the threads to measure the refinement on
    /// this chunk with, if at all.
    fn encode(&self, input: &ChunkInput, unmerged: Option<&ChunkInput>, measure: Option<usize>) -> CodedChunk {
        let mut enc = Encoder::new();
        let mut m = ChunkModels {
            learned: self.model.map(|(mo, q)| learned::Models::new(mo.code_len(), q)),
            direct: self.contexts.map_or_else(direct::Models::default, |t| direct::Models::from_initial(t.initial())),
            ..Default::default()
        };
        let mut entry = IndexEntry {
            section_offset: 0,
            voxel_count: 0,
            point_count: 0,
            voxel_min: [u32::MAX; 3],
            voxel_max: [0; 3],
        };
        let mut modes = [0u64; 2];
        let mut prev_key: Option<u64> = None;
        // The direct points' grid cells and input indices, for the refinement's measurement.
        let mut measured = Measured::default();
        // With a model and a refinement filter (and every point kept): where each point of the
        // chunk would decode if every voxel were direct, so that the mode decision weighs a direct
        // voxel by its refined points (spec §10.1) as it weighs a learned one by its decoded
        // pieces. (A voxel's neighbours may go learned instead, which moves its refined points a
        // little.)
        let refined_all: Option<Vec<[f64; 3]>> = match (self.model, self.filter) {
            (Some(_), Some(f)) if unmerged.is_none() => {
                let cells: Vec<[u64; 3]> = input.points.iter().map(|p| self.global_cell(p)).collect();
                Some(refined_positions(f, &cells, self.geometry.origin, self.geometry.step, 1))
            }
            _ => None,
        };
        let mut start = 0;
        // Cursor into `unmerged`, which holds the same voxels in the same order.
        let mut r = 0;
        while start < input.points.len() {
            let vkey = input.points[start].voxel;
            let end = start + input.points[start..].iter().take_while(|p| p.voxel == vkey).count();
            // Spec §8.1: the first key, then each key minus its predecessor minus 1.
            m.key_delta.encode(&mut enc, prev_key.map_or(vkey, |p| vkey - p - 1));
            prev_key = Some(vkey);
            let v = unmorton(vkey);
            entry.voxel_min = std::array::from_fn(|a| entry.voxel_min[a].min(v[a]));
            entry.voxel_max = std::array::from_fn(|a| entry.voxel_max[a].max(v[a]));
            entry.voxel_count += 1;
            let voxel = &input.points[start..end];
            // The points a learned offer codes: the voxel's unmerged input points when merging.
            let offered = match unmerged {
                Some(u) => {
                    while r < u.points.len() && u.points[r].voxel < vkey {
                        r += 1;
                    }
                    let from = r;
                    while r < u.points.len() && u.points[r].voxel == vkey {
                        r += 1;
                    }
                    ChunkInput { points: &u.points[from..r], ..*u }
                }
                None => ChunkInput { points: voxel, ..*input },
            };
            let refined = refined_all.as_ref().map(|all| &all[start..end]);
            let offer = self.offer(&mut m, v, voxel, &offered, refined, unmerged.is_some());
            if let (Some((offer, local)), Some(lm)) = (offer, m.learned.as_mut()) {
                // Spec §8.5.
                m.mode.encode(&mut enc, MODE_LEARNED);
                learned::encode(&mut enc, lm, &offer.quant);
                modes[1] += 1;
                entry.point_count += local.len() as u32;
                if self.attributes.any() {
                    // Each decoded point takes the attributes of its piece's nearest input point.
                    for piece in &offer.pieces {
                        for d in &piece.decoded {
                            let d2 = |i: usize| -> f32 { (0..3).map(|k| (local[i][k] - d[k]).powi(2)).sum() };
                            let nearest = piece.indices.iter().copied().min_by(|&a, &b| d2(a).total_cmp(&d2(b)));
                            let v = offered.values.at(offered.points[nearest.unwrap_or(0)].index);
                            self.code_attributes(&mut enc, &mut m, PointKind::Plain, [0; 3], v);
                        }
                    }
                }
            } else {
                m.mode.encode(&mut enc, MODE_DIRECT);
                let keys: Vec<u64> = voxel.iter().map(|p| p.cell).collect();
                direct::encode(&mut enc, &mut m.direct, &self.shape, v, &keys);
                if self.filter.is_some() && measure.is_some() {
                    measured.cells.extend(voxel.iter().map(|p| self.global_cell(p)));
                    measured.inputs.extend(voxel.iter().map(|p| p.index));
                }
                modes[0] += 1;
                entry.point_count += voxel.len() as u32;
                // Spec §8.4, §8.6: the voxel's attributes, in its points' order (sorted by key, as
                // decoded).
                if self.attributes.any() {
                    for (k, p) in voxel.iter().enumerate() {
                        let same = k > 0 && voxel[k - 1].cell == p.cell;
                        let kind = if same { PointKind::Continues } else { PointKind::Starts };
                        self.code_attributes(&mut enc, &mut m, kind, self.global_cell(p), input.values.at(p.index));
                    }
                }
            }
            start = end;
        }
        let refine_sse = match (self.filter, measure) {
            (Some(f), Some(threads)) => {
                refine_sse(f, &measured.cells, &measured.inputs, input.positions, &self.geometry, threads)
            }
            _ => RefineSse::default(),
        };
        let bytes = match self.las {
            Some(l) => self.code_las_fields(enc, l, input),
            None => enc.finish(),
        };
        CodedChunk { entry, bytes, modes, refine_sse }
    }

    /// The learned offer for voxel `v` when it beats direct coding (spec §8.2), with the offered
    /// points in the voxel's frame; `None`: code it direct. `voxel` holds the points direct coding
    /// codes, `offered` those a learned offer codes, `refined` where direct coding's points would
    /// decode with refinement.
    fn offer(
        &self,
        m: &mut ChunkModels,
        v: [u32; 3],
        voxel: &[SortedPoint],
        offered: &ChunkInput,
        refined: Option<&[[f64; 3]]>,
        merged: bool,
    ) -> Option<(LearnedOffer, Vec<[f32; 3]>)> {
        let (model, _) = self.model?;
        if offered.points.len() < LEARNED_MIN_POINTS {
            return None;
        }
        let g = &self.geometry;
        let corner = g.corner(v);
        let local: Vec<[f32; 3]> = offered
            .points
            .iter()
            .map(|p| std::array::from_fn(|a| (offered.positions[p.index as usize][a] - corner[a]) as f32))
            .collect();
        let keys: Vec<u64> = voxel.iter().map(|p| p.cell).collect();
        // Direct cost: what its cells would cost now, and its distortion.
        let bits = direct::cost(&mut m.direct, &self.shape, v, &keys) + Cost::of(|c| m.mode.code(c, MODE_DIRECT));
        let sse = match refined {
            // The voxel's refined points against its input points, both ways.
            Some(refined) => {
                let decoded: Vec<[f32; 3]> =
                    refined.iter().map(|p| std::array::from_fn(|a| (p[a] - corner[a]) as f32)).collect();
                symmetric_sse(&local, &decoded)
            }
            None => {
                let errors: Vec<f64> = offered
                    .points
                    .iter()
                    .zip(&local)
                    .map(|(p, l)| {
                        let c = self.shape.cell(p.cell).unwrap_or([0; 3]);
                        (0..3).map(|a| (l[a] as f64 - c[a] as f64 * g.step).powi(2)).sum::<f64>()
                    })
                    .collect();
                let cells: Vec<u64> = offered.points.iter().map(|p| p.cell).collect();
                quantisation_sse(&errors, &cells, merged, self.filter)
            }
        };
        choose_mode(model, m, &local, DirectOffer { bits, sse }, g, self.lambda).map(|o| (o, local))
    }

    /// Spec §8.11: the chunk's LAS fields after its voxels (`enc`), and the chunk's bytes; from
    /// 1.11 (§8.11.9) after the chunk's acquisition order (its points in source order), a path
    /// over its cells, where the path and the fields in that order are smaller than the fields in
    /// chunk order.
    fn code_las_fields(&self, mut enc: Encoder, l: &LasCoding, input: &ChunkInput) -> Vec<u8> {
        let chunk: Vec<usize> = input.points.iter().map(|p| p.index as usize).collect();
        let with_path = l.order.then(|| {
            let global: Vec<[u64; 3]> = input.points.iter().map(|p| self.global_cell(p)).collect();
            let cells = las_order::chunk_cells(&global)?;
            let returns: Option<Vec<[u8; 2]>> = input.values.returns.as_ref().map(|r| {
                // Spec §8.7: number of returns × 16 + return number.
                chunk.iter().map(|&i| [r[i] & 15, r[i] >> 4]).collect()
            });
            let mut places: Vec<u32> = (0..chunk.len() as u32).collect();
            places.sort_by_key(|&k| chunk[k as usize]);
            let mut path = enc.clone();
            las_order::code_path(&mut path, &cells, returns.as_deref(), Some(&places)).ok()??;
            let order = places.iter().map(|&k| chunk[k as usize]);
            las_fields::encode(&mut path, l.fields, &l.widths, l.gps_ordered, order);
            Some(path.finish())
        });
        if l.order {
            // No path.
            let coded = las_order::code_path(&mut enc, &[], None, None);
            debug_assert!(matches!(coded, Ok(None)), "no path codes");
        }
        las_fields::encode(&mut enc, l.fields, &l.widths, l.gps_ordered, chunk.into_iter());
        let in_chunk_order = enc.finish();
        match with_path.flatten() {
            Some(path) if path.len() < in_chunk_order.len() => path,
            _ => in_chunk_order,
        }
    }

    /// A point's global grid cell.
    fn global_cell(&self, p: &SortedPoint) -> [u64; 3] {
        self.geometry.global_cell(unmorton(p.voxel), self.shape.cell(p.cell).unwrap_or([0; 3]))
    }

    fn code_attributes(&self, enc: &mut Encoder, m: &mut ChunkModels, kind: PointKind, cell: [u64; 3], v: PointValues) {
        let coded = code_attributes(enc, m, self.attributes, kind, cell, v);
        debug_assert!(coded == Some(v), "the encoder's values are in range");
    }
}

/// A chunk's direct points that the refinement is measured on: grid cells and input indices.
#[derive(Default)]
struct Measured {
    cells: Vec<[u64; 3]>,
    inputs: Vec<u32>,
}
