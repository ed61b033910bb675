//! The encoder's pipeline (spec §8, §10): validate, quantise, sort, merge, cut into chunks, code
//! the chunks in parallel, decide the refinement, write the header; and the scan-order file
//! (spec §8.10) when it is smaller.

use super::attribute_coder::{code_attributes, PointKind};
use super::attributes::{intensity_quantiser, quantise_intensity, Attributes, Quantised};
use super::chunk::ChunkModels;
use super::grid::{cut_chunks, merge_duplicates, morton, unmorton, Geometry, Sorted};
use super::mode::*;
use super::parallel::{parallel_map, worker_count};
use super::refine::density::density_table;
use super::refine::placement::{refine_sse, refined_positions};
use super::{direct, learned, refine, scan, EncodeError, EncodeOptions};
use crate::cloud::PointCloud;
use crate::container::raw::IndexEntry;
use crate::container::{
    self, Header, LearnedQuant, ATTR_CLASSIFICATION, ATTR_COLOUR, ATTR_FLAGS, ATTR_INTENSITY, ATTR_INTENSITY_BY_CELL,
    ATTR_RETURNS, MAX_VOXEL_CELLS, MAX_VOXEL_COORD, PARTITION_GRID, PARTITION_SCAN,
};
use crate::entropy::Encoder;
use crate::learned::Model;

/// The encoder measures the refinement on every this many chunks (the first included): the
/// decision needs a sample, not the whole cloud, and the measurement costs as much as the filter.
pub(super) const REFINE_SAMPLE_CHUNKS: usize = 4;
/// The encoder names a refinement filter only when it cuts the measured squared error by this
/// much: below it (fine steps, where cells hold single points: 2.5 % at 1 cm on KITTI) the gain
/// (0.1 dB) is not worth the decoding time (+30 ms a sweep) and a file that needs 1.2.
pub(super) const REFINE_MIN_GAIN: f64 = 0.05;

/// Encodes a cloud. All coordinates must be finite (see [`PointCloud::drop_non_finite`]).
pub fn encode(cloud: &PointCloud, opts: &EncodeOptions) -> Result<Vec<u8>, EncodeError> {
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
pub(super) fn encode_scan(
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
    let n = cloud.len();
    if n >= 16 * RUN {
        let rough = search.rough();
        let mut sample_bytes = 0;
        for i in 0..8 {
            let s = i * (n - RUN) / 7;
            let run = quantise(&cloud.positions[s..s + RUN], rough)?;
            sample_bytes += scan::encode_chunk(rough, &run, intensity.map(|v| &v[s..s + RUN])).len();
        }
        if sample_bytes as f64 / (8 * RUN) as f64 > 1.3 * grid_bytes as f64 / n as f64 {
            return None;
        }
    }
    let centre = search.refine();
    let points = quantise(&cloud.positions, centre)?;
    let size = opts.chunk_points.max(1);
    let ranges: Vec<(usize, usize)> =
        (0..points.len()).step_by(size).map(|s| (s, (s + size).min(points.len()))).collect();
    let cells = grid.voxel_cells;
    let coded = parallel_map(&ranges, opts.threads, |&(s, e)| {
        let bytes = scan::encode_chunk(centre, &points[s..e], intensity.map(|v| &v[s..e]));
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
        (entry, bytes, sse)
    });
    let sse: f64 = coded.iter().map(|c| c.2).sum();
    let coded: Vec<(IndexEntry, Vec<u8>)> = coded.into_iter().map(|(e, b, _)| (e, b)).collect();
    let header = Header {
        voxel_count: coded.len() as u64,
        chunk_count: coded.len() as u32,
        partition: PARTITION_SCAN,
        attributes: if intensity.is_some() { ATTR_INTENSITY } else { 0 },
        ..grid.clone()
    };
    Some((container::write(&header, cloud.las.as_ref(), None, None, &coded), sse))
}

/// The points of one chunk: sorted entries whose indices refer to `positions` and `values`.
#[derive(Clone, Copy)]
pub(super) struct ChunkInput<'a> {
    pub(super) points: &'a [Sorted],
    pub(super) positions: &'a [[f64; 3]],
    pub(super) values: &'a Quantised,
    pub(super) attributes: Attributes,
}

/// Codes one chunk; also returns how many voxels went to each mode and, with a refinement
/// `filter` (offered, and the threads to measure it with here, if at all), the summed squared
/// distance of its direct points to their cells' centres and to their refined positions (spec
/// §10.1). With merged duplicates, `unmerged` holds the same voxels' input points, which the
/// learned offers code instead.
pub(super) fn encode_chunk(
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
                learned_offer(model, &mut m, &local, geometry, lambda).filter(|o| o.cost < j_direct).map(|o| (o, local))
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
                        code_attributes(&mut enc, &mut m, input.attributes, PointKind::Plain, [0; 3], v);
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
                    code_attributes(&mut enc, &mut m, input.attributes, kind, cell, v);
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
