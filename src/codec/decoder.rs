//! The decoder's pipeline (spec §8, §10): parse, pick the chunks (a region's, spec §6.1), charge
//! the budget, decode the chunks in parallel, place their direct points (spec §10.1, §10.3).

use super::attribute_coder::{code_attributes, PointKind};
use super::attributes::PointValues;
use super::attributes::{dequantise_intensity, Attributes, DecodedValues};
use super::chunk::ChunkModels;
use super::grid::{unmorton, Geometry};
use super::mode::{MODE_DIRECT, MODE_LEARNED};
use super::parallel::{parallel_map, worker_count};
use super::refine::placement::Placement;
use super::{
    direct, las_fields, las_order, las_records, learned, priors, refine, region, scan, DecodeError, DecodeOptions,
    Decoded,
};
use crate::cloud::{PointCloud, ALL_ATTRIBUTE_BYTES, POSITION_BYTES};
use crate::container::{self, ContainerError, Header, PARTITION_GRID, PARTITION_RECORDS};
use crate::entropy::Decoder;
use crate::learned::Model;
use crate::limits::{Budget, SharedReserve};
use std::sync::Arc;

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
    let las_parts = las_fields::concatenate(parts.iter_mut().filter_map(|p| p.las_fields.take()));
    for part in parts {
        let m = part.modes;
        modes = [modes[0] + m[0], modes[1] + m[1]];
        learned_pieces += m[2];
        positions.extend_from_slice(&part.positions);
        values.append(&part.values);
    }
    let DecodedValues { intensity, class: classification, returns, flags, colour } = values;
    let las_fields = las_parts.map_err(|(chunk, what)| DecodeError::Chunk { chunk, offset: 0, what })?;
    let (las_fields, gps_ordered) = las_fields.map_or((None, false), |(f, o)| (Some(f), o));
    let mut cloud = PointCloud { positions, intensity, classification, returns, flags, colour, las, las_fields };
    // Spec §8.11: the source's order, where it was that of GPS time.
    let fields = cloud.las_fields.as_ref().filter(|_| gps_ordered);
    if let Some(order) = fields.and_then(|f| las_fields::gps_order(f, cloud.returns.as_deref())) {
        cloud.permute(&order);
    }
    Ok(Decoded { cloud, header, modes, learned_pieces, chunks_decoded })
}

/// The decoded chunks of a file, each with its index, in file order.
pub(super) struct DecodedChunks {
    pub(super) header: Header,
    pub(super) las: Option<crate::LasMetadata>,
    pub(super) parts: Vec<(usize, ChunkPoints)>,
}

/// Decodes the chunks of a file that `opts.region` may hold points of (all without a region).
pub(super) fn decode_chunks(bytes: &[u8], opts: &DecodeOptions) -> Result<DecodedChunks, DecodeError> {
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
    crate::cloud::charge_cloud(&budget, point_count, h.attribute_list())?;
    // Spec §8.11: the LAS fields' fixed part here; each chunk's extra bytes, known from its stream,
    // within what the limits allow a chunk (`ChunkDecoder::las_extra_bytes`).
    if h.has_las_fields() {
        budget.charge("LAS fields", point_count, crate::LasFields::bytes_per_point(10, 0))?;
    }
    // Per chunk being decoded: its positions, intensities, classes, returns, flags, colours, one voxel's
    // cells and the coded cells (12 bytes each), and the direct mode's neighbourhood lists (spec
    // §8.3.3).
    let shape = direct::Shape::new(h.voxel_cells);
    let largest = chunks.iter().map(|(_, c)| c.entry.point_count as u64).max().unwrap_or(0);
    // Spec §10.1: a filter this build does not know is ignored, as the ancillary section may be.
    let filter = file.refine.filter(|_| !opts.skip_refinement).and_then(refine::Filter::get);
    // Spec §10.3: the density table applies with filter 3 only, or (1.18) to scan-order points
    // unless refinement is skipped.
    let scan_density = h.is_scan() && h.version_minor >= container::SCAN_DENSITY_MINOR && !opts.skip_refinement;
    let density = file.density.as_ref().filter(|_| filter.is_some_and(|f| f.spreads()) || scan_density);
    // With a filter, also each direct point's cell and position index (32 bytes), the distinct
    // cells (24), each point's cell number (8), the per-cell counts coded, decoded and placed so
    // far (24), the decoded position (24), and the filter's scratch: 270 bytes in all; with a
    // density table the chunk's points and attributes are copied once more (38): 308 (spec §9.2);
    // scan-order points also keep each one's count (1).
    let refine_bytes = if filter.is_some() { 32 + 24 + 8 + 24 + 24 + refine::SCRATCH_BYTES_PER_CELL } else { 0 }
        + if density.is_some() { POSITION_BYTES + ALL_ATTRIBUTE_BYTES + 1 } else { 0 };
    // Spec §8.11.9: a chunk's acquisition order.
    let order_bytes =
        if h.partition == PARTITION_GRID && h.has_las_fields() && h.version_minor >= container::LAS_ORDER_MINOR {
            las_order::SCRATCH_BYTES_PER_POINT
        } else {
            0
        };
    // Spec §10.5: ring filter 1 in a scan-order file of 1.13 or later (earlier, an unknown filter).
    let ring_filter = (h.is_scan()
        && h.version_minor >= container::SCAN_REFINEMENT_MINOR
        && file.refine == Some(scan::ring_filter::FILTER_RING_1)
        && !opts.skip_refinement)
        .then(scan::ring_filter::RingFilter::get)
        .flatten();
    let ring_bytes = if ring_filter.is_some() { scan::ring_filter::SCRATCH_BYTES_PER_POINT } else { 0 };
    let per_chunk = largest
        .saturating_mul(POSITION_BYTES + ALL_ATTRIBUTE_BYTES + 12 + 12 + refine_bytes + order_bytes + ring_bytes)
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
    let coder = ChunkDecoder {
        header: h,
        shape,
        model: model.as_deref(),
        refinement: filter.map(|f| ChunkRefinement { filter: f, expansion: expansion.as_ref(), reserve: &reserve }),
        refine_threads,
        ring_filter,
        scan_density: density.filter(|_| h.is_scan()).map(|d| (&d.counts[..], &reserve)),
        las_extra_bytes: opts.limits.max_alloc_bytes / worker_count(opts.threads, chunks.len()).max(1) as u64,
    };
    let parts = parallel_map(&chunks, opts.threads, |(i, c)| {
        let part = coder.decode(*i, c)?;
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
pub(super) struct ChunkPoints {
    pub(super) positions: Vec<[f64; 3]>,
    pub(super) values: DecodedValues,
    /// [direct voxels, learned voxels, learned pieces].
    pub(super) modes: [u64; 3],
    /// The points' LAS fields (spec §8.11) when the file has them, and whether the source had
    /// the file's points in order of GPS time.
    pub(super) las_fields: Option<(crate::LasFields, bool)>,
}

impl ChunkPoints {
    /// Keeps the points in `region`, with their values.
    pub(super) fn retain_in(&mut self, region: &region::Region) {
        let keep: Vec<bool> = self.positions.iter().map(|p| region.contains(p)).collect();
        crate::cloud::retain_mask(&mut self.positions, &keep);
        self.values.retain(&keep);
        if let Some((f, _)) = &mut self.las_fields {
            f.retain(&keep);
        }
    }
}

/// How a chunk's direct points are placed (spec §10.1, §10.3).
pub(super) struct ChunkRefinement<'a> {
    pub(super) filter: &'a refine::Filter,
    pub(super) expansion: Option<&'a refine::Expansion<'a>>,
    /// What the limits leave for the points the density table adds.
    pub(super) reserve: &'a SharedReserve,
}

/// Spec §8.10, §10.4: a scan-order chunk's points, placed about its centre, with their intensities.
/// With `ring_filter`, its points are moved within their cells (spec §10.5); with `density` (the
/// table's counts and what the limits leave for the points it adds), each point is followed by
/// the copies its range bin's count adds (spec §10.3, 1.18), before the ring filter: `None` when
/// they find no room.
pub(super) fn decode_scan_chunk(
    chunk: &container::Chunk,
    h: &Header,
    ring_filter: Option<&scan::ring_filter::RingFilter>,
    density: Option<(&[u8], &SharedReserve)>,
) -> Result<Option<ChunkPoints>, String> {
    let n = chunk.entry.point_count as usize;
    let frame = scan::Frame::of_minor(h.version_minor);
    let room = |added: u64| density.is_some_and(|(_, reserve)| reserve.reserve(added));
    let density = density.map(|(counts, _)| (counts, &room as &(dyn Fn(u64) -> bool + Sync)));
    let decoded = scan::decode_chunk(chunk.payload, n, h.has_intensity(), frame, h.step, ring_filter, density)?;
    let Some((positions, intensity)) = decoded else { return Ok(None) };
    let mut values = DecodedValues::with_capacity(h, 0);
    values.intensity =
        intensity.map(|v| v.into_iter().map(|q| dequantise_intensity(h.intensity_min, h.intensity_step, q)).collect());
    Ok(Some(ChunkPoints { positions, values, modes: [0; 3], las_fields: None }))
}

/// Spec §8.12: a records chunk's points in their order, each within the chunk's indexed box, with
/// their attributes and LAS fields; `max_extra_bytes`: the most its extra bytes may take.
pub(super) fn decode_records_chunk(
    chunk: &container::Chunk,
    h: &Header,
    max_extra_bytes: u64,
) -> Result<ChunkPoints, String> {
    let e = &chunk.entry;
    let n = e.point_count as usize;
    let mut dec = Decoder::new(chunk.payload);
    let attributes = Attributes::of_header(h);
    let models = match h.version_minor >= container::RECORDS_LEAN_MINOR {
        true => las_fields::ModelSet::Lean,
        false => las_fields::ModelSet::Bitwise,
    };
    let mut walk = las_records::RecordWalk::new(attributes, models);
    let mut positions = Vec::with_capacity(n);
    let mut values = DecodedValues::with_capacity(h, n);
    // The indexed box in cells, in 128 bits (voxels and cells below 2^32): a comparison a
    // point, no division.
    let cells = h.voxel_cells.map(i128::from);
    let lo: [i128; 3] = std::array::from_fn(|a| i128::from(e.voxel_min[a]) * cells[a]);
    let hi: [i128; 3] = std::array::from_fn(|a| (i128::from(e.voxel_max[a]) + 1) * cells[a]);
    for k in 0..n {
        let p = walk.point(&mut dec, &las_records::RecordPoint::default());
        let q = p.cell;
        if (0..3).any(|a| q[a] < 0 || i128::from(q[a]) < lo[a] || i128::from(q[a]) >= hi[a]) {
            return Err(format!(
                "point {k} at cell ({}, {}, {}) lies outside the chunk's indexed box",
                q[0], q[1], q[2]
            ));
        }
        if p.values.colour.iter().any(|&c| c > attributes.colour_max) {
            return Err(format!("point {k}: colour {:?} above {}", p.values.colour, attributes.colour_max));
        }
        if dec.overrun() {
            return Err(format!("point {k}: the range-coded stream ends early"));
        }
        positions.push(std::array::from_fn(|a| h.origin[a] + q[a] as f64 * h.step));
        values.push(h, p.values);
    }
    let las_fields = match h.has_las_fields() {
        true => match las_fields::decode_with(&mut dec, n, max_extra_bytes, models)? {
            (_, true) => return Err("LAS fields to reorder by GPS time in the records' own order".into()),
            fields => Some(fields),
        },
        false => None,
    };
    Ok(ChunkPoints { positions, values, modes: [0; 3], las_fields })
}

/// Bytes a point added by the density table costs while its chunk is placed: its position in
/// the placement, in the chunk's new list and in the output (24 each), its intensity (4 each),
/// class (1 each), returns (2 each), flags (1 each) and colour (6 each) in the chunk's list and
/// the output.
pub(super) const ADDED_POINT_BYTES: u64 = 3 * POSITION_BYTES + 2 * ALL_ATTRIBUTE_BYTES;

/// What every chunk of a file is decoded with, set once per file.
pub(super) struct ChunkDecoder<'a> {
    pub(super) header: &'a Header,
    pub(super) shape: direct::Shape,
    pub(super) model: Option<&'a Model>,
    /// How direct points are placed, when the file names a filter this build knows.
    pub(super) refinement: Option<ChunkRefinement<'a>>,
    /// Threads the refinement of one chunk may use (the result is the same).
    pub(super) refine_threads: usize,
    /// Ring filter 1, in a scan-order file that names it (spec §10.5).
    pub(super) ring_filter: Option<&'a scan::ring_filter::RingFilter>,
    /// In a scan-order file whose density table applies (spec §10.3, 1.18): its counts, and what
    /// the limits leave for the points it adds.
    pub(super) scan_density: Option<(&'a [u8], &'a SharedReserve)>,
    /// The most bytes of LAS extra bytes one chunk may decode to (spec §8.11, §9.2).
    pub(super) las_extra_bytes: u64,
}

impl ChunkDecoder<'_> {
    /// Decodes chunk `index`: its points, or `None` when the points its density table adds find
    /// no room in `refinement.reserve` (the caller reports the limit).
    pub(super) fn decode(&self, index: usize, chunk: &container::Chunk) -> Result<Option<ChunkPoints>, DecodeError> {
        let (h, shape, model, refinement) = (self.header, &self.shape, self.model, self.refinement.as_ref());
        let offset = chunk.entry.section_offset;
        let err = |what: String| DecodeError::Chunk { chunk: index, offset, what };
        let e = &chunk.entry;
        let n = e.point_count as usize;
        if h.is_scan() {
            return decode_scan_chunk(chunk, h, self.ring_filter, self.scan_density).map_err(err);
        }
        if h.partition == PARTITION_RECORDS {
            return decode_records_chunk(chunk, h, self.las_extra_bytes).map(Some).map_err(err);
        }
        let mut dec = Decoder::new(chunk.payload);
        let learned_models = match (model, h.learned_quant) {
            (Some(mo), Some(q)) => Some(learned::Models::new(mo.code_len(), q)),
            _ => None,
        };
        // Spec §8.3.8: the direct contexts start from the table the file names (the container
        // checked that this build has it).
        let direct = match h.context_table {
            None => direct::Models::default(),
            Some(id) => match priors::Table::get(id) {
                Some(t) => direct::Models::from_initial(t.initial()),
                None => return Err(err(format!("unknown context table {id}"))),
            },
        };
        let mut m = ChunkModels { learned: learned_models, direct, ..Default::default() };
        let geometry = Geometry { origin: h.origin, step: h.step, cells: h.voxel_cells };
        let mut modes = [0u64; 3];
        let mut learned_points = Vec::new();
        let mut positions = Vec::with_capacity(n);
        let mut values = DecodedValues::with_capacity(h, n);
        let attributes = Attributes::of_header(h);
        let mut cells = Vec::new();
        // With a refinement filter: each direct point's grid cell and its index in `positions`.
        let (mut direct_cells, mut direct_at): (Vec<[u64; 3]>, Vec<usize>) = (Vec::new(), Vec::new());
        // Spec §8.11.9: with an acquisition order, every point's grid cell.
        let las_order = h.has_las_fields() && h.version_minor >= container::LAS_ORDER_MINOR;
        let mut las_cells: Vec<[u64; 3]> = Vec::new();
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
                return Err(err(format!(
                    "voxel {voxel} at ({}, {}, {}) lies outside the chunk's indexed box",
                    v[0], v[1], v[2]
                )));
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
                    .map_err(|d| err(format!("voxel {voxel}: learned mode: {d}")))?;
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
                if las_order {
                    las_cells.extend(cells.iter().map(|&c| geometry.global_cell(v, c)));
                }
                if refinement.is_some() {
                    let at = positions.len();
                    direct_at.extend(at..at + cells.len());
                    direct_cells.extend(cells.iter().map(|&c| geometry.global_cell(v, c)));
                }
                // Spec §10.
                positions.extend(cells.iter().map(|&c| -> [f64; 3] {
                    let q = geometry.global_cell(v, c);
                    std::array::from_fn(|a| h.origin[a] + q[a] as f64 * h.step)
                }));
                modes[0] += 1;
                cells.len()
            } else {
                return Err(err(format!("voxel {voxel}: unsupported voxel mode {mode}")));
            };
            // Spec §8.4, §8.6, §8.7: the voxel's attributes, one set per decoded point.
            if attributes.any() {
                // `cells` holds this voxel's direct points, none for a learned voxel.
                for k in 0..count {
                    let (kind, cell) = if mode == MODE_DIRECT {
                        let cell = geometry.global_cell(v, cells[k]);
                        let same = k > 0 && cells[k - 1] == cells[k];
                        (if same { PointKind::Continues } else { PointKind::Starts }, cell)
                    } else {
                        (PointKind::Plain, [0; 3])
                    };
                    let v = code_attributes(&mut dec, &mut m, attributes, kind, cell, PointValues::default())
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
        // Spec §8.11.9: the chunk's acquisition order, then (§8.11) the LAS fields in it.
        let path = if las_order {
            let cells = las_order::chunk_cells(&las_cells).filter(|c| c.len() == n).unwrap_or_default();
            let path = las_order::code_path(&mut dec, &cells, values.returns.as_deref(), None).map_err(err)?;
            if let Some(p) = path.as_ref().filter(|p| p.len() != n) {
                return Err(err(format!("an acquisition order of {} points, the index says {n}", p.len())));
            }
            path
        } else {
            None
        };
        let las_fields = h
            .has_las_fields()
            .then(|| las_fields::decode(&mut dec, n, self.las_extra_bytes))
            .transpose()
            .map_err(err)?;
        if let Some(r) = refinement {
            // Spec §10.1: every direct point moves by its cell's offset (and filter 3 spreads a cell's
            // points); spec §10.3: a density table adds points to cells after their last coded one.
            let placement = Placement::new(r.filter, &direct_cells, self.refine_threads, r.expansion);
            let extra = placement.extra;
            if extra > 0 && !r.reserve.reserve(extra) {
                return Ok(None);
            }
            let (refined, added) = placement.positions(h.origin, h.step);
            drop(placement);
            if !added.is_empty() && las_fields.is_some() {
                return Err(err("a density table adds points to a file with LAS fields".into()));
            }
            if added.is_empty() {
                for (p, &i) in refined.into_iter().zip(&direct_at) {
                    positions[i] = p;
                }
            } else {
                (positions, values) = with_added_points(&positions, &values, &direct_at, &refined, &added);
            }
        }
        if let Some(path) = path {
            let order: Vec<usize> = path.into_iter().map(|i| i as usize).collect();
            crate::cloud::permute(&mut positions, &order);
            values.permute(&order);
        }
        Ok(Some(ChunkPoints { positions, values, modes, las_fields }))
    }
}

/// A chunk's points with its direct points replaced by their placement (`refined`, coded and
/// added points in order) and each point listed in `added` followed by the points added after it,
/// which take its intensity and class.
pub(super) fn with_added_points(
    positions: &[[f64; 3]],
    values: &DecodedValues,
    direct_at: &[usize],
    refined: &[[f64; 3]],
    added: &[(usize, u32)],
) -> (Vec<[f64; 3]>, DecodedValues) {
    let mut out = Vec::with_capacity(refined.len() + positions.len() - direct_at.len());
    let mut out_values = values.empty_like(out.capacity());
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::tests::sample;
    use crate::codec::{encode, EncodeOptions};
    use crate::limits::Limits;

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
        let coder = ChunkDecoder {
            header: &c.header,
            shape,
            model: None,
            refinement,
            refine_threads: 1,
            ring_filter: (c.refine == Some(scan::ring_filter::FILTER_RING_1))
                .then(scan::ring_filter::RingFilter::get)
                .flatten(),
            scan_density: None,
            las_extra_bytes: u64::MAX,
        };
        coder.decode(i, &chunk).map(|p| p.unwrap())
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
