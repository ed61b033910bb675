//! The encoder of the records layout (spec §8.12): a cloud's consecutive points cut into chunks,
//! each coded by [`las_records::RecordWalk`] in the source's order and then its LAS fields, in
//! parallel; the grid and scan-order files are `encoder.rs`'s.

use super::attributes::Quantised;
use super::encoder::{cloud_header, LasCoding};
use super::parallel::parallel_map;
use super::{las_fields, las_records, EncodeError, EncodeOptions};
use crate::cloud::PointCloud;
use crate::container::raw::IndexEntry;
use crate::container::{self, Header, PARTITION_RECORDS};
use crate::entropy::Encoder;

/// The models of the records layout `opts` asks for (spec §8.12.1).
pub(super) fn records_models(opts: &EncodeOptions) -> las_fields::ModelSet {
    if opts.records_lean {
        las_fields::ModelSet::Lean
    } else {
        las_fields::ModelSet::Bitwise
    }
}

/// Bytes a point reserved for a records chunk's output (map tiles take about 4 with their LAS fields).
const RECORD_BYTES_RESERVED: usize = 8;

/// Spec §8.12: the cloud in the records layout, chunks of `opts.chunk_points` consecutive
/// points, each indexed with the box of the voxels its points lie in, coded in parallel (the
/// bytes do not depend on the threads).
pub(super) fn encode_records(
    cloud: &PointCloud,
    opts: &EncodeOptions,
    lo: [f64; 3],
    hi: [f64; 3],
    cells: [u32; 3],
) -> Result<Vec<u8>, EncodeError> {
    let (values, quantisation, mut attributes) = Quantised::of(cloud, opts);
    // Intensities by cell (attribute bit 2) are the grid's: a record's is predicted from the records before it.
    attributes.by_cell = false;
    let las = LasCoding::of(cloud, opts, values.returns.is_some())?;
    // `lo` is the cloud's bounds' lowest corner (`encode`), as `CellGrid::of` takes it.
    let grid = las_records::CellGrid::from(lo, opts.step);
    let n = cloud.len();
    let size = opts.chunk_points.clamp(1, u32::MAX as usize);
    let runs: Vec<std::ops::Range<usize>> = (0..n).step_by(size).map(|s| s..(s + size).min(n)).collect();
    let models = records_models(opts);
    let coded = parallel_map(&runs, opts.threads, |run| {
        // Room for the usual few bytes a point: the output does not grow and copy itself.
        let mut enc = Encoder::with_capacity(run.len() * RECORD_BYTES_RESERVED);
        let mut walk = las_records::RecordWalk::new(attributes, models);
        let mut entry = IndexEntry {
            section_offset: 0,
            voxel_count: 1,
            point_count: run.len() as u32,
            voxel_min: [u32::MAX; 3],
            voxel_max: [0; 3],
        };
        let (mut cell_min, mut cell_max) = ([i64::MAX; 3], [0i64; 3]);
        for i in run.clone() {
            let point = las_records::RecordPoint { cell: grid.cell(&cloud.positions[i]), values: values.at(i as u32) };
            let coded = walk.point(&mut enc, &point);
            debug_assert_eq!(coded, point, "the encoder's values are in range");
            cell_min = std::array::from_fn(|a| cell_min[a].min(point.cell[a]));
            cell_max = std::array::from_fn(|a| cell_max[a].max(point.cell[a]));
        }
        // Cells lie in 0..2^41 (`check_extent`): their voxels fit u32. A voxel rises with its
        // cell: the box of the voxels is that of the cells, divided once.
        if !run.is_empty() {
            entry.voxel_min = std::array::from_fn(|a| (cell_min[a] / i64::from(cells[a])) as u32);
            entry.voxel_max = std::array::from_fn(|a| (cell_max[a] / i64::from(cells[a])) as u32);
        }
        if let Some(l) = &las {
            // In the records' own order: nothing for the decoder to reorder.
            las_fields::encode_with(&mut enc, l.fields, &l.widths, false, run.clone(), models);
        }
        (entry, enc.finish())
    });
    let header = Header {
        version_minor: match models {
            las_fields::ModelSet::Lean => container::RECORDS_LEAN_MINOR,
            las_fields::ModelSet::Bitwise => container::RECORDS_MINOR,
        },
        point_count: n as u64,
        voxel_count: runs.len() as u64,
        chunk_count: runs.len() as u32,
        partition: PARTITION_RECORDS,
        ..cloud_header(opts, (lo, hi), cells, &quantisation, attributes, las.is_some())
    };
    Ok(container::write(&header, cloud.las.as_ref(), None, None, &coded))
}
