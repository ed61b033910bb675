//! The `.pct` container (spec §2–§6): file header, sections, LAS metadata and the chunk index.
//! Chunk payloads are opaque here; [`crate::codec`] decodes them.

pub mod raw;
pub mod version;

use crate::cloud::{Attribute, LasMetadata, LasVlr};
use crate::limits::{check, Budget, LimitExceeded};
use raw::{FileHeader, IndexEntry, SectionHeader, FILE_HEADER_SIZE, INDEX_ENTRY_SIZE, SECTION_HEADER_SIZE};
use version::{Feature, FeatureSet};

/// Why a `.pct` file could not be read. Offsets are bytes from the start of the file.
#[derive(Debug, thiserror::Error)]
pub enum ContainerError {
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
    #[error("not a .pct file: magic bytes are {found:02x?}, expected 89 50 43 54 0d 0a 1a 0a")]
    BadMagic { found: [u8; 8] },
    #[error("unsupported .pct version {major}.{minor} (this reader knows 1.x)")]
    UnsupportedVersion { major: u16, minor: u16 },
    #[error("truncated: {what} at byte {offset} needs {needed} bytes, {available} are left")]
    Truncated { what: &'static str, offset: u64, needed: u64, available: u64 },
    #[error("malformed .pct at byte {offset}, field {field}: {reason}")]
    Malformed { offset: u64, field: &'static str, reason: String },
    #[error("checksum mismatch in {what} at byte {offset}: stored {stored:08x}, computed {computed:08x}")]
    Checksum { what: String, offset: u64, stored: u32, computed: u32 },
    #[error(transparent)]
    Limit(#[from] LimitExceeded),
    #[error("the file was made with model {hash}, which is neither embedded in this build nor the model given")]
    UnknownModel { hash: String },
}

impl ContainerError {
    pub(crate) fn malformed(offset: u64, field: &'static str, reason: impl Into<String>) -> Self {
        ContainerError::Malformed { offset, field, reason: reason.into() }
    }
}

/// Attribute flag bits of the file header (spec §3).
pub const ATTR_INTENSITY: u8 = 1;
pub const ATTR_LAS_METADATA: u8 = 2;
/// Since 1.4: a direct point that shares its cell with the point before it codes its intensity
/// with contexts of its own (spec §8.4). Only with [`ATTR_INTENSITY`].
pub const ATTR_INTENSITY_BY_CELL: u8 = 4;
/// Since 1.5: every point carries a classification, 0..=255 (spec §8.6).
pub const ATTR_CLASSIFICATION: u8 = 8;
/// Since 1.5: every point carries its LAS return number and number of returns (spec §8.7).
pub const ATTR_RETURNS: u8 = 16;
/// Since 1.5: every point carries its LAS classification flags (spec §8.8).
pub const ATTR_FLAGS: u8 = 32;
/// Since 1.6: every point carries a colour (spec §8.9), of the depth in `colour_bits`.
pub const ATTR_COLOUR: u8 = 64;
/// Since 1.8: every point carries the rest of its LAS point record (GPS time, scan angle, point
/// source id, ..., extra bytes), coded at the end of its chunk (spec §8.11).
pub const ATTR_LAS_FIELDS: u8 = 128;

/// Each per-point attribute's header bit (spec §3); [`version`] says which version brought it.
pub const ATTRIBUTE_BITS: [(Attribute, u8); 5] = [
    (Attribute::Intensity, ATTR_INTENSITY),
    (Attribute::Classification, ATTR_CLASSIFICATION),
    (Attribute::Returns, ATTR_RETURNS),
    (Attribute::Flags, ATTR_FLAGS),
    (Attribute::Colour, ATTR_COLOUR),
];

/// Section tags (spec §4).
/// Spec §3 `partition` 0: a uniform voxel grid, chunks of voxels in Morton order (§8).
pub const PARTITION_GRID: u8 = 0;
/// Spec §3 `partition` 1 (1.7): scan order, chunks of points in the sensor's order in spherical
/// coordinates (§8.10).
pub const PARTITION_SCAN: u8 = 1;
/// Spec §3 `partition` 2 (1.14): the records layout, chunks of consecutive input points in their
/// order, each point predicted from the ones before it (§8.12).
pub const PARTITION_RECORDS: u8 = 2;
/// The minor version of the records layout.
pub const RECORDS_MINOR: u16 = 14;
const _: () = assert!(raw::VERSION_MINOR >= RECORDS_MINOR);
/// The records layout's lean models (spec §8.12.1).
pub const RECORDS_LEAN_MINOR: u16 = 16;
const _: () = assert!(raw::VERSION_MINOR >= RECORDS_LEAN_MINOR);
/// Spec §3 `partition` 3 (1.15): scan order as partition 1, the points in the order of the
/// sensor's beams (beam after beam, each by azimuth, §8.10.3) rather than the input's.
pub const PARTITION_SCAN_SENSOR_ORDER: u8 = 3;
/// The minor version from which each scan-order chunk names its layout (spec §8.10): a
/// [`write`] caller asks for it with this `version_minor` in a partition 1 header.
pub const SCAN_LAYOUTS_MINOR: u16 = 9;
const _: () = assert!(raw::VERSION_MINOR >= SCAN_LAYOUTS_MINOR);
/// The minor version from which a scan-order chunk may code its points' cells exactly (spec
/// §8.10, §10.4): asked for as [`SCAN_LAYOUTS_MINOR`] is.
pub const SCAN_CELLS_MINOR: u16 = 10;
const _: () = assert!(raw::VERSION_MINOR >= SCAN_CELLS_MINOR);
/// The minor version from which each chunk of a file with LAS fields codes its acquisition order
/// (spec §8.11.9): a [`write`] caller asks for it with this `version_minor`.
pub const LAS_ORDER_MINOR: u16 = 11;
const _: () = assert!(raw::VERSION_MINOR >= LAS_ORDER_MINOR);
/// The minor version from which a scan-order chunk may take the shot layout (spec §8.10.2):
/// asked for as [`SCAN_LAYOUTS_MINOR`] is.
pub const SCAN_SHOTS_MINOR: u16 = 12;
const _: () = assert!(raw::VERSION_MINOR >= SCAN_SHOTS_MINOR);
/// The minor version from which a scan-order file's `rfin` section may name ring filter 1 (spec
/// §10.5); [`write`] stamps it for a scan-order file with a refinement filter.
pub const SCAN_REFINEMENT_MINOR: u16 = 13;
const _: () = assert!(raw::VERSION_MINOR >= SCAN_REFINEMENT_MINOR);
/// The minor version that brought [`PARTITION_SCAN_SENSOR_ORDER`].
pub const SCAN_SENSOR_ORDER_MINOR: u16 = 15;
const _: () = assert!(raw::VERSION_MINOR >= SCAN_SENSOR_ORDER_MINOR);
/// The minor version whose scan-order files apply a density table to their points (spec §10.3).
pub const SCAN_DENSITY_MINOR: u16 = 18;
const _: () = assert!(raw::VERSION_MINOR >= SCAN_DENSITY_MINOR);

pub const TAG_LAS_METADATA: [u8; 4] = *b"LASM";
pub const TAG_INDEX: [u8; 4] = *b"CIDX";
pub const TAG_CHUNK: [u8; 4] = *b"CHNK";
/// Ancillary: the refinement filter of direct-mode points (spec §10.1), since 1.2.
pub const TAG_REFINE: [u8; 4] = *b"rfin";
/// Ancillary: the density table of merged direct-mode cells (spec §10.3), since 1.3.
pub const TAG_DENSITY: [u8; 4] = *b"dens";
/// Critical: the table of trained initial contexts a grid file's direct voxels start from (spec
/// §8.3.8), since 1.17. Critical, since the chunks decode only with it.
pub const TAG_CONTEXTS: [u8; 4] = *b"CTXP";
/// The context tables this build knows (spec §8.3.8): table 1, `spec/tables/ctx-1.txt`.
pub const KNOWN_CONTEXT_TABLES: [u8; 1] = [1];

/// The `dens` payload's only kind so far (spec §10.3): a table of point counts by range bin.
pub const DENSITY_KIND_RANGE: u8 = 1;
/// Bytes of a kind-1 `dens` payload before its counts: kind, centre (3 × f64), half side, bin count.
pub const DENSITY_FIXED_BYTES: usize = 1 + 24 + 1 + 1;
/// Largest `half_side` of a `dens` payload, in hundredths of a cell (spec §10.3).
pub const DENSITY_MAX_HALF_SIDE: u8 = 50;

/// A `dens` section of kind 1 (spec §10.3): how many points a direct cell decodes to, by its range
/// bin around `centre`.
#[derive(Debug, Clone, PartialEq)]
pub struct Density {
    /// The point ranges are measured from, in the file's coordinates (metres); finite.
    pub centre: [f64; 3],
    /// Half the side of filter 3's square (spec §10.1) in this file, in hundredths of a cell,
    /// 1..=[`DENSITY_MAX_HALF_SIDE`].
    pub half_side: u8,
    /// `counts[b]`: the points of a cell in range bin b (the last entry for every later bin);
    /// 1 to 255 entries, each at least 1.
    pub counts: Vec<u8>,
}

impl Density {
    /// The payload bytes (spec §10.3).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = vec![DENSITY_KIND_RANGE];
        self.centre.iter().for_each(|c| out.extend_from_slice(&c.to_le_bytes()));
        out.push(self.half_side);
        out.push(self.counts.len() as u8);
        out.extend_from_slice(&self.counts);
        out
    }

    /// Parses a payload found at byte `at`: `Ok(None)` for a kind this reader does not know
    /// (ignored like an unknown ancillary section), an error for a malformed kind 1.
    pub fn parse(p: &[u8], at: u64) -> Result<Option<Density>, ContainerError> {
        match p.first() {
            None => return Err(ContainerError::malformed(at, "dens", "empty payload")),
            Some(&DENSITY_KIND_RANGE) => {}
            Some(_) => return Ok(None),
        }
        let Some(&n) = p.get(DENSITY_FIXED_BYTES - 1) else {
            return Err(ContainerError::malformed(at, "dens", format!("{} bytes, too short for kind 1", p.len())));
        };
        if n == 0 || p.len() != DENSITY_FIXED_BYTES + n as usize {
            return Err(ContainerError::malformed(
                at + 26,
                "dens bin_count",
                format!("{n} bins in a payload of {} bytes (expected {})", p.len(), DENSITY_FIXED_BYTES + n as usize),
            ));
        }
        let centre: [f64; 3] =
            std::array::from_fn(|a| f64::from_le_bytes(p[1 + 8 * a..9 + 8 * a].try_into().unwrap_or_default()));
        if !centre.iter().all(|c| c.is_finite()) {
            return Err(ContainerError::malformed(at + 1, "dens centre", format!("{centre:?} is not finite")));
        }
        let half_side = p[25];
        if !(1..=DENSITY_MAX_HALF_SIDE).contains(&half_side) {
            return Err(ContainerError::malformed(
                at + 25,
                "dens half_side",
                format!("{half_side} hundredths of a cell, expected 1..={DENSITY_MAX_HALF_SIDE}"),
            ));
        }
        let counts = p[DENSITY_FIXED_BYTES..].to_vec();
        if let Some(b) = counts.iter().position(|&c| c == 0) {
            return Err(ContainerError::malformed(
                at + (DENSITY_FIXED_BYTES + b) as u64,
                "dens counts",
                format!("bin {b} has count 0"),
            ));
        }
        Ok(Some(Density { centre, half_side, counts }))
    }
}

/// Largest voxel edge in grid steps (spec §3): keeps in-voxel coordinates within 20 bits.
pub const MAX_VOXEL_CELLS: u32 = 1 << 20;
/// Largest voxel coordinate + 1 on each axis (spec §8.1): voxel keys interleave 21 bits per axis.
pub const MAX_VOXEL_COORD: u32 = 1 << 21;

/// The validated file header (spec §3).
#[derive(Debug, Clone, PartialEq)]
pub struct Header {
    pub version_minor: u16,
    pub point_count: u64,
    pub voxel_count: u64,
    pub chunk_count: u32,
    /// How the chunks code their points (spec §3 offset 36): [`PARTITION_GRID`],
    /// [`PARTITION_SCAN`], [`PARTITION_RECORDS`] or [`PARTITION_SCAN_SENSOR_ORDER`].
    pub partition: u8,
    pub attributes: u8,
    pub source_format: u8,
    pub origin: [f64; 3],
    pub bbox_min: [f64; 3],
    pub bbox_max: [f64; 3],
    pub step: f64,
    pub voxel_cells: [u32; 3],
    pub intensity_min: f64,
    pub intensity_step: f64,
    /// Bits per colour channel (spec §3 offset 39): 8 or 16 with attribute bit 6, else 0.
    pub colour_bits: u8,
    pub model_hash: [u8; 32],
    /// How the learned mode's parameters are quantised; `None` iff `model_hash` is zero.
    pub learned_quant: Option<LearnedQuant>,
    /// The table of trained initial contexts the file's `CTXP` section names (spec §8.3.8), one
    /// of [`KNOWN_CONTEXT_TABLES`]; `None`: every context starts as spec §7.2 says. Not part of
    /// the 160-byte header: [`parse`] sets it, [`write_with_contexts`] writes the section.
    pub context_table: Option<u8>,
}

/// Quantisation of the learned mode's piece parameters (spec §3, offset 132; used by §8.5.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LearnedQuant {
    /// Piece centres are coded in units of step x 2^centre_log2 (-12..=12).
    pub centre_log2: i8,
    /// Log-scales are coded in units of 2^-log_scale_bits (0..=15).
    pub log_scale_bits: u8,
    /// Quaternion x, y, z are coded in units of 2^-quat_bits (0..=15).
    pub quat_bits: u8,
    /// Code components are coded in units of 2^-code_bits (0..=15).
    pub code_bits: u8,
}

/// Largest `*_bits` of [`LearnedQuant`].
pub const MAX_LEARNED_QUANT_BITS: u8 = 15;
/// Largest magnitude of [`LearnedQuant::centre_log2`].
pub const MAX_CENTRE_LOG2: i8 = 12;

impl LearnedQuant {
    /// The centre step in metres for a grid of `step` metres.
    pub fn centre_step(&self, step: f64) -> f64 {
        step * (self.centre_log2 as f64).exp2()
    }
    pub fn log_scale_step(&self) -> f32 {
        (-(self.log_scale_bits as f32)).exp2()
    }
    pub fn quat_step(&self) -> f32 {
        (-(self.quat_bits as f32)).exp2()
    }
    pub fn code_step(&self) -> f32 {
        (-(self.code_bits as f32)).exp2()
    }
    fn to_bytes(self) -> [u8; 4] {
        [self.centre_log2 as u8, self.log_scale_bits, self.quat_bits, self.code_bits]
    }
}

impl Header {
    /// Whether every point carries attribute `a`.
    pub fn has(&self, a: Attribute) -> bool {
        ATTRIBUTE_BITS.iter().any(|&(b, bit)| b == a && self.attributes & bit != 0)
    }

    /// The attributes every point carries.
    pub fn attribute_list(&self) -> impl Iterator<Item = Attribute> + '_ {
        Attribute::ALL.into_iter().filter(|&a| self.has(a))
    }

    /// Whether a direct point in the same cell as the point before it has intensity contexts of
    /// its own (spec §8.4, attribute bit 2).
    pub fn intensity_by_cell(&self) -> bool {
        self.attributes & ATTR_INTENSITY_BY_CELL != 0
    }

    // Shorthands for `has` (spec §8.4, §8.6 - §8.9; attribute bits 0 and 3 to 6).
    pub fn has_intensity(&self) -> bool {
        self.has(Attribute::Intensity)
    }
    pub fn has_classification(&self) -> bool {
        self.has(Attribute::Classification)
    }
    pub fn has_returns(&self) -> bool {
        self.has(Attribute::Returns)
    }
    pub fn has_flags(&self) -> bool {
        self.has(Attribute::Flags)
    }
    /// Attribute bit 7: the rest of each LAS point record (spec §8.11).
    pub fn has_las_fields(&self) -> bool {
        self.attributes & ATTR_LAS_FIELDS != 0
    }

    pub fn has_colour(&self) -> bool {
        self.has(Attribute::Colour)
    }

    /// The features a file with this header uses, given whether it names a refinement filter and
    /// holds a density table (spec §10.1, §10.3).
    pub fn features(&self, refined: bool, density: bool) -> FeatureSet {
        let a = |bit: u8| self.attributes & bit != 0;
        FeatureSet::default()
            .with_if(Feature::ContextPriors, self.context_table.is_some())
            .with_if(Feature::Refinement, refined)
            .with_if(Feature::DensityTable, density)
            .with_if(Feature::IntensityByCell, a(ATTR_INTENSITY_BY_CELL))
            .with_if(Feature::Classification, a(ATTR_CLASSIFICATION))
            .with_if(Feature::Returns, a(ATTR_RETURNS))
            .with_if(Feature::Flags, a(ATTR_FLAGS))
            .with_if(Feature::Colour, a(ATTR_COLOUR))
            .with_if(Feature::ScanOrder, self.is_scan())
            .with_if(Feature::LasFields, a(ATTR_LAS_FIELDS))
            .with_if(Feature::ScanLayouts, self.is_scan() && self.version_minor >= SCAN_LAYOUTS_MINOR)
            .with_if(Feature::ScanCells, self.is_scan() && self.version_minor >= SCAN_CELLS_MINOR)
            .with_if(Feature::ScanSensorOrder, self.partition == PARTITION_SCAN_SENSOR_ORDER)
            .with_if(Feature::LasOrder, a(ATTR_LAS_FIELDS) && self.version_minor >= LAS_ORDER_MINOR)
            .with_if(Feature::ScanShots, self.is_scan() && self.version_minor >= SCAN_SHOTS_MINOR)
            .with_if(Feature::ScanRefinement, self.is_scan() && refined)
            .with_if(Feature::Records, self.partition == PARTITION_RECORDS)
            .with_if(
                Feature::RecordsLean,
                self.partition == PARTITION_RECORDS && self.version_minor >= RECORDS_LEAN_MINOR,
            )
            .with_if(Feature::ScanDensity, self.is_scan() && density)
    }

    /// Whether the chunks are in scan order (spec §8.10: partition 1 or 3).
    pub fn is_scan(&self) -> bool {
        matches!(self.partition, PARTITION_SCAN | PARTITION_SCAN_SENSOR_ORDER)
    }

    fn to_raw(&self) -> FileHeader {
        FileHeader {
            magic: raw::MAGIC,
            version_major: raw::VERSION_MAJOR,
            version_minor: self.version_minor,
            header_size: FILE_HEADER_SIZE as u32,
            point_count: self.point_count,
            voxel_count: self.voxel_count,
            chunk_count: self.chunk_count,
            partition: self.partition,
            attributes: self.attributes,
            source_format: self.source_format,
            colour_bits: self.colour_bits,
            learned_quant: self.learned_quant.map_or([0; 4], LearnedQuant::to_bytes),
            origin: self.origin,
            bbox_min: self.bbox_min,
            bbox_max: self.bbox_max,
            step: self.step,
            voxel_cells: self.voxel_cells,
            intensity_min: self.intensity_min,
            intensity_step: self.intensity_step,
            model_hash: self.model_hash,
            crc: 0,
        }
    }

    /// Validates the raw header against spec §3's ranges and the limits.
    fn from_raw(r: &FileHeader, budget: &Budget) -> Result<Header, ContainerError> {
        let bad = |offset, field, reason: String| Err(ContainerError::malformed(offset, field, reason));
        let learned_quant = if r.model_hash == [0; 32] {
            if r.learned_quant != [0; 4] {
                return bad(132, "learned_quant", "must be 0 in a file without a model".into());
            }
            None
        } else {
            if r.version_minor == 0 {
                // Learned voxels changed before the first release: only pre-release encoders wrote them as 1.0.
                return bad(10, "version_minor", "learned voxels of format 1.0 (pre-release) are not supported".into());
            }
            let [centre, log_scale_bits, quat_bits, code_bits] = r.learned_quant;
            let centre_log2 = centre as i8;
            if centre_log2.unsigned_abs() > MAX_CENTRE_LOG2 as u8 {
                let reason = format!("{centre_log2} is outside -{MAX_CENTRE_LOG2}..={MAX_CENTRE_LOG2}");
                return bad(132, "learned_quant.centre_log2", reason);
            }
            for (i, b) in [log_scale_bits, quat_bits, code_bits].into_iter().enumerate() {
                if b > MAX_LEARNED_QUANT_BITS {
                    let field =
                        ["learned_quant.log_scale_bits", "learned_quant.quat_bits", "learned_quant.code_bits"][i];
                    return bad(133 + i as u64, field, format!("{b} is outside 0..={MAX_LEARNED_QUANT_BITS}"));
                }
            }
            Some(LearnedQuant { centre_log2, log_scale_bits, quat_bits, code_bits })
        };
        match r.partition {
            PARTITION_GRID => {}
            PARTITION_SCAN_SENSOR_ORDER if r.version_minor < Feature::ScanSensorOrder.since() => {
                let since = Feature::ScanSensorOrder.since();
                let reason = format!(
                    "3 (scan order, the sensor's order) in a 1.{} file; it came with 1.{since}",
                    r.version_minor
                );
                return bad(36, "partition", reason);
            }
            PARTITION_SCAN if r.version_minor < Feature::ScanOrder.since() => {
                let since = Feature::ScanOrder.since();
                return bad(
                    36,
                    "partition",
                    format!("1 (scan order) in a 1.{} file; it came with 1.{since}", r.version_minor),
                );
            }
            PARTITION_SCAN | PARTITION_SCAN_SENSOR_ORDER if r.model_hash != [0; 32] => {
                return bad(
                    152,
                    "model_hash",
                    format!("must be zero with partition {} (scan order has no learned voxels)", r.partition),
                );
            }
            PARTITION_SCAN | PARTITION_SCAN_SENSOR_ORDER
                if r.attributes & !(ATTR_INTENSITY | ATTR_LAS_METADATA) != 0 =>
            {
                let reason = format!(
                    "{:#04x}: partition {} (scan order) carries intensity only (bits 0, 1)",
                    r.attributes, r.partition
                );
                return bad(37, "attributes", reason);
            }
            PARTITION_SCAN | PARTITION_SCAN_SENSOR_ORDER => {}
            PARTITION_RECORDS if r.version_minor < Feature::Records.since() => {
                let since = Feature::Records.since();
                return bad(
                    36,
                    "partition",
                    format!("2 (records) in a 1.{} file; it came with 1.{since}", r.version_minor),
                );
            }
            PARTITION_RECORDS if r.model_hash != [0; 32] => {
                return bad(152, "model_hash", "must be zero with partition 2 (records have no learned voxels)".into());
            }
            PARTITION_RECORDS => {}
            other => return bad(36, "partition", format!("unknown partition kind {other}")),
        }
        let known = ATTR_INTENSITY
            | ATTR_LAS_METADATA
            | ATTR_INTENSITY_BY_CELL
            | ATTR_CLASSIFICATION
            | ATTR_RETURNS
            | ATTR_FLAGS
            | ATTR_COLOUR
            | ATTR_LAS_FIELDS;
        if r.attributes & !known != 0 {
            return bad(37, "attributes", format!("unknown attribute bits {:#04x}", r.attributes));
        }
        if r.attributes & ATTR_LAS_FIELDS != 0 && r.version_minor < Feature::LasFields.since() {
            let since = Feature::LasFields.since();
            let reason = format!("bit 7 (LAS fields) in a 1.{} file; it came with 1.{since}", r.version_minor);
            return bad(37, "attributes", reason);
        }
        if r.attributes & (ATTR_INTENSITY | ATTR_INTENSITY_BY_CELL) == ATTR_INTENSITY_BY_CELL {
            return bad(
                37,
                "attributes",
                format!("bit 2 (intensities by cell) without bit 0 (intensity): {:#04x}", r.attributes),
            );
        }
        let coloured = r.attributes & ATTR_COLOUR != 0;
        if coloured != matches!(r.colour_bits, 8 | 16) || !matches!(r.colour_bits, 0 | 8 | 16) {
            let want = if coloured { "8 or 16 with attribute bit 6" } else { "0 without attribute bit 6" };
            return bad(39, "colour_bits", format!("{} is not {want}", r.colour_bits));
        }
        if !(r.step.is_finite() && r.step > 0.0) {
            return bad(112, "step", format!("{} is not a positive finite number", r.step));
        }
        for (i, &c) in r.voxel_cells.iter().enumerate() {
            if c == 0 || c > MAX_VOXEL_CELLS {
                return bad(120 + 4 * i as u64, "voxel_cells", format!("{c} is outside 1..={MAX_VOXEL_CELLS}"));
            }
        }
        let all = r.origin.iter().chain(&r.bbox_min).chain(&r.bbox_max);
        if !all.clone().all(|v| v.is_finite()) {
            return bad(40, "origin/bbox", "a coordinate is not finite".into());
        }
        if r.attributes & ATTR_INTENSITY != 0 && !(r.intensity_min.is_finite() && r.intensity_step.is_finite()) {
            return bad(136, "intensity_min/intensity_step", "not finite".into());
        }
        check("points", r.point_count, budget.limits.max_points)?;
        check("voxels", r.voxel_count, budget.limits.max_voxels)?;
        if r.voxel_count > r.point_count || (r.point_count > 0 && r.voxel_count == 0) {
            return bad(24, "voxel_count", format!("{} voxels for {} points", r.voxel_count, r.point_count));
        }
        if r.chunk_count as u64 > r.voxel_count || (r.voxel_count > 0 && r.chunk_count == 0) {
            return bad(32, "chunk_count", format!("{} chunks for {} voxels", r.chunk_count, r.voxel_count));
        }
        Ok(Header {
            version_minor: r.version_minor,
            point_count: r.point_count,
            voxel_count: r.voxel_count,
            chunk_count: r.chunk_count,
            partition: r.partition,
            attributes: r.attributes,
            source_format: r.source_format,
            origin: r.origin,
            bbox_min: r.bbox_min,
            bbox_max: r.bbox_max,
            step: r.step,
            voxel_cells: r.voxel_cells,
            intensity_min: r.intensity_min,
            intensity_step: r.intensity_step,
            colour_bits: r.colour_bits,
            model_hash: r.model_hash,
            learned_quant,
            context_table: None,
        })
    }
}

/// One chunk: its index entry and its payload bytes within the file.
#[derive(Debug, Clone, Copy)]
pub struct Chunk<'a> {
    pub entry: IndexEntry,
    pub payload: &'a [u8],
}

/// A parsed `.pct` file: everything but the decoding of chunk payloads.
#[derive(Debug)]
pub struct Container<'a> {
    pub header: Header,
    pub las: Option<LasMetadata>,
    pub chunks: Vec<Chunk<'a>>,
    /// The refinement filter an `rfin` section names (spec §10.1), known to this build or not.
    pub refine: Option<u8>,
    /// The density table of a `dens` section of a kind this build knows (spec §10.3).
    pub density: Option<Density>,
    /// (tag, stored bytes including section header) of every section, in file order, for `pct-info`.
    pub sections: Vec<([u8; 4], u64)>,
}

/// A section tag as a person reads it: its four characters when they are printable ASCII
/// (`"LASM"`), else its bytes in hex (`0x2e 0xa0 0x52 0x9c`), never raw bytes.
fn tag_name(tag: &[u8; 4]) -> String {
    if tag.iter().all(|b| b.is_ascii_graphic()) {
        format!("\"{}\"", tag.iter().map(|&b| b as char).collect::<String>())
    } else {
        tag.iter().map(|b| format!("0x{b:02x}")).collect::<Vec<_>>().join(" ")
    }
}

/// Reads a section at `offset`: checks its header, payload CRC and limits, and returns the
/// header, the payload (decompressed when needed, borrowed when stored) and the next offset.
fn read_section<'a>(
    file: &'a [u8],
    offset: u64,
    budget: &Budget,
) -> Result<(SectionHeader, std::borrow::Cow<'a, [u8]>, u64), ContainerError> {
    let start =
        usize::try_from(offset).map_err(|_| ContainerError::malformed(offset, "section offset", "too large"))?;
    let rest = file.get(start..).unwrap_or(&[]);
    let h = SectionHeader::parse(rest, offset)?;
    let tag = tag_name(&h.tag);
    if h.reserved != [0; 3] {
        return Err(ContainerError::malformed(offset + 5, "section reserved", format!("{tag}: must be 0")));
    }
    let limit = budget.limits.max_section_bytes;
    check("bytes of one section", h.stored_len, limit)?;
    check("decompressed bytes of one section", h.raw_len, limit)?;
    let body = &rest[SECTION_HEADER_SIZE..];
    if (body.len() as u64) < h.stored_len {
        return Err(ContainerError::Truncated {
            what: "section payload",
            offset: offset + SECTION_HEADER_SIZE as u64,
            needed: h.stored_len,
            available: body.len() as u64,
        });
    }
    let stored = &body[..h.stored_len as usize];
    let computed = crc32fast::hash(stored);
    if computed != h.payload_crc && !cfg!(fuzzing) {
        return Err(ContainerError::Checksum {
            what: format!("{tag} section payload"),
            offset: offset + SECTION_HEADER_SIZE as u64,
            stored: h.payload_crc,
            computed,
        });
    }
    let payload = match h.compression {
        0 => {
            if h.raw_len != h.stored_len {
                return Err(ContainerError::malformed(
                    offset + 16,
                    "raw_len",
                    "differs from stored_len in a stored section",
                ));
            }
            std::borrow::Cow::Borrowed(stored)
        }
        1 => {
            budget.charge("decompressed section", h.raw_len, 1)?;
            let data = zstd::bulk::decompress(stored, h.raw_len as usize).map_err(|e| {
                ContainerError::malformed(offset + SECTION_HEADER_SIZE as u64, "zstd payload", format!("{tag}: {e}"))
            })?;
            if data.len() as u64 != h.raw_len {
                return Err(ContainerError::malformed(
                    offset + 16,
                    "raw_len",
                    format!("{tag}: says {} bytes, zstd gave {}", h.raw_len, data.len()),
                ));
            }
            std::borrow::Cow::Owned(data)
        }
        c => return Err(ContainerError::malformed(offset + 4, "compression", format!("{tag}: unknown method {c}"))),
    };
    let next = offset + SECTION_HEADER_SIZE as u64 + h.stored_len;
    Ok((h, payload, next))
}

/// Parses a whole `.pct` file (spec §2): header, optional `LASM`, `CIDX`, then the `CHNK`s it
/// indexes. Ancillary sections (tag starting with a lowercase letter) are skipped.
pub fn parse<'a>(file: &'a [u8], budget: &Budget) -> Result<Container<'a>, ContainerError> {
    let raw = FileHeader::parse(file)?;
    let header = Header::from_raw(&raw, budget)?;
    let mut offset = raw.header_size as u64;
    let mut las = None;
    let mut index: Option<Vec<IndexEntry>> = None;
    let mut chunks = Vec::new();
    let mut refine = None;
    let mut density_seen = false;
    let mut density = None;
    let mut contexts = None;
    let mut sections = Vec::new();
    while (offset as usize) < file.len() {
        let (h, payload, next) = read_section(file, offset, budget)?;
        sections.push((h.tag, next - offset));
        match h.tag {
            TAG_LAS_METADATA if las.is_none() && index.is_none() => {
                if header.attributes & ATTR_LAS_METADATA == 0 {
                    return Err(ContainerError::malformed(offset, "LASM", "present but attribute bit 1 is clear"));
                }
                las = Some(decode_las_metadata(&payload, offset + SECTION_HEADER_SIZE as u64)?);
            }
            TAG_INDEX if index.is_none() => {
                index = Some(decode_index(&payload, &header, offset + SECTION_HEADER_SIZE as u64, budget)?);
            }
            TAG_CHUNK => {
                let Some(idx) = &index else {
                    return Err(ContainerError::malformed(offset, "section tag", "CHNK before CIDX"));
                };
                let Some(entry) = idx.get(chunks.len()) else {
                    return Err(ContainerError::malformed(
                        offset,
                        "section tag",
                        "more CHNK sections than chunk_count",
                    ));
                };
                if entry.section_offset != offset {
                    return Err(ContainerError::malformed(
                        offset,
                        "CIDX section_offset",
                        format!("chunk {} is indexed at byte {}", chunks.len(), entry.section_offset),
                    ));
                }
                if h.compression != 0 {
                    return Err(ContainerError::malformed(offset + 4, "compression", "CHNK must be stored (0)"));
                }
                let start = offset as usize + SECTION_HEADER_SIZE;
                chunks.push(Chunk { entry: *entry, payload: &file[start..start + h.stored_len as usize] });
            }
            TAG_REFINE => {
                let at = offset + SECTION_HEADER_SIZE as u64;
                if refine.is_some() || index.is_some() {
                    return Err(ContainerError::malformed(offset, "section tag", "rfin repeated or after CIDX"));
                }
                let [id] = payload[..] else {
                    return Err(ContainerError::malformed(at, "rfin", format!("{} bytes, expected 1", payload.len())));
                };
                refine = Some(id);
            }
            TAG_CONTEXTS => {
                contexts = Some(parse_contexts(&header, &payload, offset, contexts.is_some() || index.is_some())?);
            }
            TAG_DENSITY => {
                if density_seen || index.is_some() {
                    return Err(ContainerError::malformed(offset, "section tag", "dens repeated or after CIDX"));
                }
                density_seen = true;
                density = Density::parse(&payload, offset + SECTION_HEADER_SIZE as u64)?;
            }
            tag if tag[0].is_ascii_lowercase() => {}
            tag => {
                return Err(ContainerError::malformed(
                    offset,
                    "section tag",
                    format!("unexpected section {}", tag_name(&tag)),
                ))
            }
        }
        offset = next;
    }
    if header.attributes & ATTR_LAS_METADATA != 0 && las.is_none() {
        return Err(ContainerError::Truncated { what: "LASM section", offset, needed: 1, available: 0 });
    }
    // Without the index there is nothing to check the header's counts against (found by
    // fuzz/decode: a header claiming 40 points, no CIDX and no chunks decoded to 0 points).
    if index.is_none() {
        return Err(ContainerError::Truncated {
            what: "CIDX section (file ends before it)",
            offset,
            needed: 1,
            available: 0,
        });
    }
    if chunks.len() != header.chunk_count as usize {
        return Err(ContainerError::Truncated {
            what: "CHNK sections (file ends early)",
            offset,
            needed: header.chunk_count as u64,
            available: chunks.len() as u64,
        });
    }
    let header = Header { context_table: contexts, ..header };
    Ok(Container { header, las, chunks, refine, density, sections })
}

/// Spec §8.3.8: a `CTXP` section at `offset` (`late`: repeated or after `CIDX`), one byte naming a
/// table this build knows, in a grid file of 1.17 or later.
fn parse_contexts(header: &Header, payload: &[u8], offset: u64, late: bool) -> Result<u8, ContainerError> {
    let at = offset + SECTION_HEADER_SIZE as u64;
    if late {
        return Err(ContainerError::malformed(offset, "section tag", "CTXP repeated or after CIDX"));
    }
    let since = Feature::ContextPriors.since();
    if header.version_minor < since {
        let reason = format!("in a 1.{} file; it came with 1.{since}", header.version_minor);
        return Err(ContainerError::malformed(offset, "CTXP", reason));
    }
    if header.partition != PARTITION_GRID {
        return Err(ContainerError::malformed(offset, "CTXP", format!("in a file of partition {}", header.partition)));
    }
    let [id] = payload[..] else {
        return Err(ContainerError::malformed(at, "CTXP", format!("{} bytes, expected 1", payload.len())));
    };
    if !KNOWN_CONTEXT_TABLES.contains(&id) {
        return Err(ContainerError::malformed(at, "CTXP", format!("unknown context table {id}; this build knows 1")));
    }
    Ok(id)
}

/// Spec §6: the chunk index, checked against the header's totals.
fn decode_index(p: &[u8], header: &Header, at: u64, budget: &Budget) -> Result<Vec<IndexEntry>, ContainerError> {
    let n = header.chunk_count as usize;
    if p.len() != n * INDEX_ENTRY_SIZE {
        return Err(ContainerError::malformed(
            at,
            "CIDX length",
            format!("{} bytes for {} chunks of {} bytes", p.len(), n, INDEX_ENTRY_SIZE),
        ));
    }
    budget.charge("chunk index", n as u64, std::mem::size_of::<IndexEntry>() as u64)?;
    let entries: Vec<IndexEntry> = p.chunks_exact(INDEX_ENTRY_SIZE).map(IndexEntry::parse).collect();
    let (mut voxels, mut points) = (0u64, 0u64);
    for (i, e) in entries.iter().enumerate() {
        let at = at + (i * INDEX_ENTRY_SIZE) as u64;
        if header.partition != PARTITION_GRID && e.voxel_count != 1 {
            let kind = if header.is_scan() {
                "a scan-order chunk (partition 1 or 3)"
            } else {
                "a records chunk (partition 2)"
            };
            return Err(ContainerError::malformed(
                at + 8,
                "CIDX voxel_count",
                format!("chunk {i}: {} voxels; {kind} counts 1", e.voxel_count),
            ));
        }
        if e.voxel_count == 0 || e.point_count < e.voxel_count {
            return Err(ContainerError::malformed(
                at + 8,
                "CIDX voxel_count/point_count",
                format!("chunk {i}: {} voxels, {} points", e.voxel_count, e.point_count),
            ));
        }
        if (0..3).any(|a| e.voxel_min[a] > e.voxel_max[a] || e.voxel_max[a] >= MAX_VOXEL_COORD) {
            return Err(ContainerError::malformed(at + 16, "CIDX voxel_min/voxel_max", format!("chunk {i}")));
        }
        voxels += e.voxel_count as u64;
        points += e.point_count as u64;
    }
    if voxels != header.voxel_count || points != header.point_count {
        return Err(ContainerError::malformed(
            at,
            "CIDX totals",
            format!(
                "{voxels} voxels / {points} points, the header says {} / {}",
                header.voxel_count, header.point_count
            ),
        ));
    }
    Ok(entries)
}

/// Writes a complete file (spec §2) from its header, optional LAS metadata, optional refinement
/// filter (spec §10.1), optional density table (spec §10.3) and chunk payloads. `header.chunk_count` and the index offsets are filled in
/// here.
pub fn write(
    header: &Header,
    las: Option<&LasMetadata>,
    refine: Option<u8>,
    density: Option<&Density>,
    chunks: &[(IndexEntry, Vec<u8>)],
) -> Vec<u8> {
    let mut h = header.clone();
    h.context_table = None;
    write_with_contexts(&h, las, refine, density, chunks)
}

/// [`write`], with the `CTXP` section (spec §8.3.8) of `header.context_table` when it is set.
pub fn write_with_contexts(
    header: &Header,
    las: Option<&LasMetadata>,
    refine: Option<u8>,
    density: Option<&Density>,
    chunks: &[(IndexEntry, Vec<u8>)],
) -> Vec<u8> {
    let mut h = header.clone();
    h.chunk_count = chunks.len() as u32;
    // The oldest minor version that has everything the file uses, so a file without `rfin` is
    // byte for byte a 1.1 file, one without `dens` a 1.2 file, and so on (spec §3).
    h.version_minor = h.features(refine.is_some(), density.is_some()).oldest_minor();
    h.attributes = (h.attributes & !ATTR_LAS_METADATA) | if las.is_some() { ATTR_LAS_METADATA } else { 0 };
    let mut out = Vec::with_capacity(FILE_HEADER_SIZE + chunks.iter().map(|c| c.1.len() + 32).sum::<usize>() + 4096);
    out.extend_from_slice(&h.to_raw().to_bytes());
    if let Some(las) = las {
        let raw = encode_las_metadata(las);
        // zstd level 19 on a few KB of text-like VLRs; cannot fail on an in-memory buffer.
        let packed = zstd::bulk::compress(&raw, 19).unwrap_or_default();
        if packed.is_empty() || packed.len() >= raw.len() {
            push_section(&mut out, TAG_LAS_METADATA, 0, &raw, raw.len());
        } else {
            push_section(&mut out, TAG_LAS_METADATA, 1, &packed, raw.len());
        }
    }
    if let Some(id) = refine {
        push_section(&mut out, TAG_REFINE, 0, &[id], 1);
    }
    if let Some(d) = density {
        let payload = d.to_bytes();
        push_section(&mut out, TAG_DENSITY, 0, &payload, payload.len());
    }
    if let Some(id) = h.context_table {
        push_section(&mut out, TAG_CONTEXTS, 0, &[id], 1);
    }
    let index_start = out.len() + SECTION_HEADER_SIZE + chunks.len() * INDEX_ENTRY_SIZE;
    let mut index = Vec::with_capacity(chunks.len() * INDEX_ENTRY_SIZE);
    let mut pos = index_start as u64;
    for (entry, payload) in chunks {
        IndexEntry { section_offset: pos, ..*entry }.write(&mut index);
        pos += (SECTION_HEADER_SIZE + payload.len()) as u64;
    }
    push_section(&mut out, TAG_INDEX, 0, &index, index.len());
    for (_, payload) in chunks {
        push_section(&mut out, TAG_CHUNK, 0, payload, payload.len());
    }
    out
}

fn push_section(out: &mut Vec<u8>, tag: [u8; 4], compression: u8, stored: &[u8], raw_len: usize) {
    let h = SectionHeader {
        tag,
        compression,
        reserved: [0; 3],
        stored_len: stored.len() as u64,
        raw_len: raw_len as u64,
        payload_crc: crc32fast::hash(stored),
        header_crc: 0,
    };
    out.extend_from_slice(&h.to_bytes());
    out.extend_from_slice(stored);
}

/// Spec §5: LAS metadata record.
fn encode_las_metadata(m: &LasMetadata) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend_from_slice(&[m.version.0, m.version.1, m.point_format, 0]);
    for v in m.scale.iter().chain(&m.offset) {
        b.extend_from_slice(&v.to_le_bytes());
    }
    b.extend_from_slice(&m.file_source_id.to_le_bytes());
    b.extend_from_slice(&m.global_encoding.to_le_bytes());
    b.extend_from_slice(&m.guid);
    let (day, year) = m.creation.unwrap_or((0, 0));
    b.extend_from_slice(&day.to_le_bytes());
    b.extend_from_slice(&year.to_le_bytes());
    put_str(&mut b, &m.system_identifier, 32);
    put_str(&mut b, &m.generating_software, 32);
    for list in [&m.vlrs, &m.evlrs] {
        b.extend_from_slice(&(list.len() as u32).to_le_bytes());
        for v in list {
            put_str(&mut b, &v.user_id, 16);
            b.extend_from_slice(&v.record_id.to_le_bytes());
            put_str(&mut b, &v.description, 32);
            b.extend_from_slice(&(v.data.len() as u32).to_le_bytes());
            b.extend_from_slice(&v.data);
        }
    }
    b
}

/// Strings are a u8 length then that many UTF-8 bytes, at most `max` (LAS's fixed field widths).
fn put_str(b: &mut Vec<u8>, s: &str, max: usize) {
    let mut end = s.len().min(max);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    b.push(end as u8);
    b.extend_from_slice(&s.as_bytes()[..end]);
}

/// A bounds-checked reader over a payload that reports the file offset of anything it cannot read.
struct Cursor<'a> {
    data: &'a [u8],
    pos: usize,
    base: u64,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], ContainerError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len()).ok_or(ContainerError::Truncated {
            what: field,
            offset: self.base + self.pos as u64,
            needed: n as u64,
            available: (self.data.len() - self.pos) as u64,
        })?;
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u8(&mut self, f: &'static str) -> Result<u8, ContainerError> {
        Ok(self.take(1, f)?[0])
    }
    fn u16(&mut self, f: &'static str) -> Result<u16, ContainerError> {
        let b = self.take(2, f)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self, f: &'static str) -> Result<u32, ContainerError> {
        let b = self.take(4, f)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn f64(&mut self, f: &'static str) -> Result<f64, ContainerError> {
        let b = self.take(8, f)?;
        Ok(f64::from_le_bytes(std::array::from_fn(|i| b[i])))
    }
    fn string(&mut self, f: &'static str, max: usize) -> Result<String, ContainerError> {
        let at = self.base + self.pos as u64;
        let n = self.u8(f)? as usize;
        if n > max {
            return Err(ContainerError::malformed(at, f, format!("length {n} > {max}")));
        }
        let b = self.take(n, f)?;
        String::from_utf8(b.to_vec()).map_err(|_| ContainerError::malformed(at, f, "not UTF-8"))
    }
}

fn decode_las_metadata(p: &[u8], base: u64) -> Result<LasMetadata, ContainerError> {
    let mut c = Cursor { data: p, pos: 0, base };
    let version = (c.u8("LASM version")?, c.u8("LASM version")?);
    let point_format = c.u8("LASM point_format")?;
    c.u8("LASM reserved")?;
    if point_format > 10 {
        return Err(ContainerError::malformed(base + 2, "LASM point_format", format!("{point_format} > 10")));
    }
    let mut scale = [0.0; 3];
    let mut offset = [0.0; 3];
    for v in scale.iter_mut().chain(offset.iter_mut()) {
        *v = c.f64("LASM scale/offset")?;
    }
    // A LAS writer divides by the scale and subtracts the offset: both must be usable numbers.
    for (a, (&s, &o)) in scale.iter().zip(&offset).enumerate() {
        if !(s.is_finite() && s != 0.0 && o.is_finite()) {
            let at = base + 4 + 8 * a as u64;
            return Err(ContainerError::malformed(
                at,
                "LASM scale/offset",
                format!("scale {s}, offset {o}: not finite, or a zero scale"),
            ));
        }
    }
    let file_source_id = c.u16("LASM file_source_id")?;
    let global_encoding = c.u16("LASM global_encoding")?;
    let mut guid = [0u8; 16];
    guid.copy_from_slice(c.take(16, "LASM guid")?);
    let (day, year) = (c.u16("LASM creation day")?, c.u16("LASM creation year")?);
    let system_identifier = c.string("LASM system_identifier", 32)?;
    let generating_software = c.string("LASM generating_software", 32)?;
    let mut lists = [Vec::new(), Vec::new()];
    for list in &mut lists {
        let n = c.u32("LASM vlr_count")? as usize;
        // Each record takes at least 9 bytes, so the count cannot exceed what is left.
        if n > (p.len() - c.pos) / 9 {
            return Err(ContainerError::malformed(
                base + c.pos as u64 - 4,
                "LASM vlr_count",
                format!("{n} records cannot fit"),
            ));
        }
        for _ in 0..n {
            let user_id = c.string("LASM vlr user_id", 16)?;
            let record_id = c.u16("LASM vlr record_id")?;
            let description = c.string("LASM vlr description", 32)?;
            let len = c.u32("LASM vlr data_len")? as usize;
            let data = c.take(len, "LASM vlr data")?.to_vec();
            list.push(LasVlr { user_id, record_id, description, data });
        }
    }
    if c.pos != p.len() {
        return Err(ContainerError::malformed(base + c.pos as u64, "LASM", "trailing bytes"));
    }
    let [vlrs, evlrs] = lists;
    Ok(LasMetadata {
        version,
        point_format,
        scale,
        offset,
        file_source_id,
        global_encoding,
        guid,
        system_identifier,
        generating_software,
        creation: if (day, year) == (0, 0) { None } else { Some((day, year)) },
        vlrs,
        evlrs,
    })
}

#[cfg(test)]
mod tests;
