//! Encoding a [`PointCloud`] into `.pct` bytes and back (spec §8, §10).
//!
//! The encoder quantises positions to a grid of `step` metres anchored at the bounding-box minimum,
//! groups the cells into voxels of `voxel_cells` steps, orders voxels by Morton key, cuts the voxel
//! sequence into chunks of about `chunk_points` points, and codes each chunk independently (in
//! parallel; the bytes do not depend on the thread count). `doc/STRUCTURE.md` says which file
//! holds which job.

mod attribute_coder;
mod attributes;
mod chunk;
mod decoder;
pub mod direct;
mod encoder;
mod fold_hash;
mod grid;
pub mod las_fields;
pub mod las_order;
pub mod las_records;
pub mod learned;
mod mode;
mod parallel;
pub mod priors;
mod records_encoder;
pub mod refine;
pub mod region;
pub mod scan;
#[cfg(test)]
mod tests;

pub use attributes::dequantise_intensity;
pub use decoder::{decode, resolve_model};
pub use encoder::encode;
pub use grid::{merged_positions, morton, unmorton};

use crate::cloud::PointCloud;
use crate::container::version::{Feature, FeatureSet};
use crate::container::{ContainerError, Header, LearnedQuant};
use crate::learned::Model;
use crate::limits::Limits;
use std::sync::Arc;

/// Precisions (metres) from which `pct-enc` offers voxels to the learned transform by default:
/// at finer steps what it gains over direct coding at equal rate is not worth its encoding time
/// (measured in doc/learned.md, "In the codec").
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
    /// voxels, and at coarse steps most points are duplicates (doc/learned.md, "Merged duplicates").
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
    /// Code the rest of each LAS point record (GPS time, scan angle, ..., extra bytes: spec §8.11,
    /// attribute bit 7, format 1.8) when the cloud has them, exactly; not with a learned model
    /// or merged duplicates, whose points are not the input's. Off by default so that a caller
    /// asking for an older format gets one; `pct-enc` turns it on unless `--max-version` is below 1.8.
    pub las_fields: bool,
    /// With `las_fields`: each chunk codes its points' acquisition order as a path, and the LAS
    /// fields in that order, where that is smaller (spec §8.11.9, 1.11); the decoder gives the
    /// points of such a chunk in that order. Off: the fields in chunk order, as 1.8 codes them.
    pub las_order: bool,
    /// Decode in the input's order. The records layout (spec §8.12, partition 2, format 1.14):
    /// chunks of consecutive input points, each coded in the input's order (every point decodes
    /// where it was: the source order kept at no cost). `None` (the default): the records layout
    /// for a cloud whose LAS fields are coded at its own scale or finer (an exact LAS archive),
    /// the grid or scan order for the others; `Some(true)` (`pct-enc --keep-order`): a sweep that
    /// scan order can code (`scan` on, attributes at most an intensity, every point under 2^24
    /// steps from the sensor) in scan order with its points in the input's order, whatever the
    /// grid or the sensor's order would cost; any other cloud in the records layout (positions on
    /// the grid of `step`, no learned voxels, no refinement); `Some(false)`: never the records
    /// layout. An error with `merge_duplicates`.
    pub keep_order: Option<bool>,
    /// In scan order, let a chunk take the beam layout (spec §8.10.1, format 1.9) where that is
    /// smaller: each point predicted from its own beam's previous shot, for sweeps not written
    /// ring after ring. Off: every chunk in the lag layout, as 1.7 codes it.
    pub scan_layouts: bool,
    /// In scan order, where every input coordinate lies on the grid of `step` (within step /
    /// 1000), code each point's cell exactly (spec §10.4, format 1.10): the decoded points are
    /// then the input's (lossless at the input's own grid). Off: spherical reconstruction, as 1.9.
    pub scan_cells: bool,
    /// In scan order, also try the sweep in its sensor's order (spec §8.10.3, partition 3, format
    /// 1.15): the points beam after beam, each beam's by azimuth, as the encoder finds the beams
    /// in a sweep not written ring after ring; kept where that file is smaller. The decoded points
    /// then come in that order, not the input's. Off (and with `keep_order == Some(true)`): scan
    /// order keeps the input's order, as 1.14.
    pub scan_sensor_order: bool,
    /// In scan order, let a chunk take the shot layout (spec §8.10.2, format 1.12) where that is
    /// smaller: each point's azimuth as a whole number of shot steps plus a residual, its range in
    /// contexts of the recent range residuals. Off: the lag and beam layouts, as 1.10 codes them.
    pub scan_shots: bool,
    /// In scan order, name ring filter 1 (spec §10.5, format 1.13) where it brings the decoded
    /// points closer to the input: the decoder moves each point within its spherical cell by a
    /// trained function of its ring neighbours, for no bits. Also needs `trained` and `refine`.
    pub scan_refine: bool,
    /// In scan order with `merge_duplicates`, drop each point whose cell repeats the point's
    /// before it and write a density table (spec §10.3, format 1.18) so that each kept point
    /// decodes to its range's mean run of duplicates. Off: `merge_duplicates` keeps the grid, as
    /// 1.15 does.
    pub scan_merge: bool,
    /// Use the parts whose weights were fitted on training data: the refinement filters (spec
    /// §10.1, their tables fitted on KITTI `train`; the density table, §10.3, comes with filter 3),
    /// scan order's ring filter (§10.5, `scan_refine`), the direct mode's initial contexts (§8.3.8,
    /// `context_priors`) and, when `learned` is set, the learned transform. Off (`pct-enc
    /// --no-learned`): none of them, whatever `refine`, `scan_refine`, `context_priors` and
    /// `learned` say, so that what they gain is measured against it.
    pub trained: bool,
    /// In the records layout, the lean models of format 1.16 (spec §8.12.1: fewer decisions a
    /// point, for speed); off, the models of 1.14.
    pub records_lean: bool,
    /// With `trained`: a grid file's direct voxels start from the trained contexts of
    /// `spec/tables/ctx-1.txt` (spec §8.3.8, a `CTXP` section, format 1.17). Off: fresh contexts
    /// (§7.2), as 1.16 codes them.
    pub context_priors: bool,
}

impl EncodeOptions {
    /// These options kept to what a file of the `allowed` features may use (`pct-enc
    /// --max-version`: [`crate::container::version::features_allowed`]): an attribute the file
    /// may not carry is dropped (the caller says so), intensities are coded as before bit 2, and
    /// no refinement, density table or scan order is written where they are not allowed.
    pub fn within(mut self, allowed: FeatureSet) -> EncodeOptions {
        let has = |f| allowed.contains(f);
        self.refine = self.refine.filter(|_| has(Feature::Refinement));
        self.density &= has(Feature::DensityTable);
        self.intensity_by_cell &= has(Feature::IntensityByCell);
        self.classification &= has(Feature::Classification);
        self.returns &= has(Feature::Returns);
        self.flags &= has(Feature::Flags);
        self.colour &= has(Feature::Colour);
        self.scan &= has(Feature::ScanOrder);
        self.las_fields &= has(Feature::LasFields);
        self.scan_layouts &= has(Feature::ScanLayouts);
        self.scan_cells &= has(Feature::ScanCells);
        self.scan_sensor_order &= has(Feature::ScanSensorOrder);
        self.scan_shots &= has(Feature::ScanShots);
        self.las_order &= has(Feature::LasOrder);
        self.scan_refine &= has(Feature::ScanRefinement);
        self.records_lean &= has(Feature::RecordsLean);
        self.scan_merge &= has(Feature::ScanDensity);
        self.context_priors &= has(Feature::ContextPriors);
        if !has(Feature::Records) {
            self.keep_order = Some(false);
        }
        self
    }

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
            las_fields: false,
            scan_layouts: true,
            scan_cells: true,
            scan_sensor_order: true,
            scan_shots: true,
            scan_refine: true,
            scan_merge: true,
            trained: true,
            records_lean: true,
            context_priors: true,
            las_order: true,
            keep_order: None,
        }
    }
}

/// Why a cloud could not be encoded.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    #[error("point {index} has a non-finite coordinate {value:?}; drop such points first")]
    NonFinite { index: usize, value: [f64; 3] },
    /// `option` names the [`EncodeOptions`] field.
    #[error("invalid {option}: {reason}")]
    InvalidOption { option: &'static str, reason: String },
    #[error("the cloud spans {} m on axis {axis}, more than {max_cells} steps of {step} m (2^21 voxels); a coarser step or larger voxels would hold it", metres(*.extent))]
    TooLarge { axis: char, extent: f64, step: f64, max_cells: u64 },
    #[error("{0} points is more than a .pct file holds (2^32 - 1 per chunk voxel run)")]
    TooManyPoints(usize),
    #[error("point {index}: return {number} of {count} is outside 0..=15 (spec §8.7)")]
    InvalidReturns { index: usize, number: u8, count: u8 },
    #[error("point {index}: classification flags {flags:#04x} use bits above the four of spec §8.8")]
    InvalidFlags { index: usize, flags: u8 },
    #[error("LAS fields: {0}")]
    InvalidLasFields(String),
}

/// A length for a message: to the decimetre below a thousand kilometres, else in scientific
/// notation (a corrupt LAS scale can make it hundreds of digits long).
fn metres(x: f64) -> String {
    if x.abs() < 1e6 {
        format!("{x:.1}")
    } else {
        format!("{x:.3e}")
    }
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
/// mode that overhead decides; larger ones leave the models few voxels (measured against both in
/// doc/learned.md, "Offering 2 x 2 x 10 m voxels").
pub const OFFERED_VOXEL_SIZE: [f64; 3] = [2.0, 2.0, 10.0];
/// The voxel for direct coding alone: larger voxels spend fewer bits on voxel keys and on the
/// top levels of each trie (doc/learned.md, "Offering 2 x 2 x 10 m voxels"), while a voxel stays
/// small enough that a chunk, which holds whole voxels, stays near `chunk_points`.
pub const DIRECT_VOXEL_SIZE: [f64; 3] = [8.0, 8.0, 40.0];

/// The refinement filter the encoder offers by default (spec §10.1).
pub const DEFAULT_REFINE_FILTER: u8 = refine::FILTER_SPREAD_3;

/// Rate-distortion trade-off of the mode decision (spec §8.2, informative): a bit is worth
/// `LAMBDA_PER_STEP2 * step²` m² of summed squared error, the slope of the direct mode's own
/// rate-distortion curve at that step (uniform quantiser, 3 dimensions: 2 ln 2 / 3 * step² / 4).
pub const LAMBDA_PER_STEP2: f64 = 0.1155;

/// How to decode.
#[derive(Debug, Clone, Default)]
pub struct DecodeOptions {
    pub limits: Limits,
    /// Worker threads; 0 = all cores.
    pub threads: usize,
    /// A model to use when the file's model hash is not one of the embedded models (`--model`).
    pub model: Option<Arc<Model>>,
    /// Ignore the file's refinement filter (spec §10.1) or ring filter (§10.5): direct points at
    /// their cells' centres, scan-order points where §10.4 puts them, as a 1.1 decoder gives them,
    /// and faster.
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
