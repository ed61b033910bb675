//! Byte-exact records of the `.pct` container (spec §3, §4, §6). These structs mirror the bytes
//! one to one; [`super`] turns them into validated values. All integers are little-endian.

use super::ContainerError;
use byteorder::{ByteOrder, LittleEndian as LE};

/// `\x89PCT\r\n\x1a\n`: the high byte catches 7-bit transfers, CR LF and ^Z catch text-mode mangling (spec §3).
pub const MAGIC: [u8; 8] = [0x89, b'P', b'C', b'T', b'\r', b'\n', 0x1a, b'\n'];
pub const VERSION_MAJOR: u16 = 1;
pub const VERSION_MINOR: u16 = 18;
/// Size of the v1 file header, CRC included (spec §3).
pub const FILE_HEADER_SIZE: usize = 188;
/// Size of a section header (spec §4).
pub const SECTION_HEADER_SIZE: usize = 32;
/// Size of one chunk-index entry (spec §6).
pub const INDEX_ENTRY_SIZE: usize = 40;

/// Spec §3: the file header, field by field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FileHeader {
    /// Offset 0: [`MAGIC`].
    pub magic: [u8; 8],
    /// Offset 8: major version; a reader rejects any it does not know.
    pub version_major: u16,
    /// Offset 10: minor version; additions that old readers may ignore.
    pub version_minor: u16,
    /// Offset 12: bytes in this header including the CRC; 188 in v1.0.
    pub header_size: u32,
    /// Offset 16: points in the file.
    pub point_count: u64,
    /// Offset 24: voxels in the file.
    pub voxel_count: u64,
    /// Offset 32: `CHNK` sections in the file.
    pub chunk_count: u32,
    /// Offset 36: 0 = uniform voxel grid.
    pub partition: u8,
    /// Offset 37: bit 0 intensity present, bit 1 `LASM` section present; other bits 0.
    pub attributes: u8,
    /// Offset 38: format of the encoder's input, informative (0 unknown, 1 KITTI, 2 PLY, 3 PCD, 4 LAS, 5 LAZ).
    pub source_format: u8,
    /// Offset 39 (1.6; `reserved`, 0, before): bits per colour channel, 8 or 16 with attribute
    /// bit 6, else 0.
    pub colour_bits: u8,
    /// Offset 40: f64 x, y, z of grid cell (0, 0, 0), metres.
    pub origin: [f64; 3],
    /// Offset 64: f64 minimum of the input points.
    pub bbox_min: [f64; 3],
    /// Offset 88: f64 maximum of the input points.
    pub bbox_max: [f64; 3],
    /// Offset 112: f64 quantisation step of the grid, metres.
    pub step: f64,
    /// Offset 120: u32 x3 voxel edge lengths in grid steps.
    pub voxel_cells: [u32; 3],
    /// Offset 132: u8 x4 quantisation of the learned mode (1.1): centre log2 (i8), log-scale bits,
    /// quaternion bits, code bits; all 0 when `model_hash` is zero (and always in 1.0).
    pub learned_quant: [u8; 4],
    /// Offset 136: f64 intensity of quantised value 0.
    pub intensity_min: f64,
    /// Offset 144: f64 intensity step: intensity = f32(min + q * step).
    pub intensity_step: f64,
    /// Offset 152: SHA-256 of the model whose codes this file holds; all zero when none.
    pub model_hash: [u8; 32],
    /// Offset 184: CRC-32 (ISO-HDLC) of bytes 0..184.
    pub crc: u32,
}

fn f64s<const N: usize>(b: &[u8]) -> [f64; N] {
    std::array::from_fn(|i| LE::read_f64(&b[8 * i..]))
}

impl FileHeader {
    /// Parses the first [`FILE_HEADER_SIZE`] bytes; checks only sizes and the CRC.
    pub fn parse(bytes: &[u8]) -> Result<FileHeader, ContainerError> {
        if bytes.len() < 16 {
            return Err(ContainerError::Truncated {
                what: "file header",
                offset: 0,
                needed: FILE_HEADER_SIZE as u64,
                available: bytes.len() as u64,
            });
        }
        let mut magic = [0u8; 8];
        magic.copy_from_slice(&bytes[..8]);
        if magic != MAGIC {
            return Err(ContainerError::BadMagic { found: magic });
        }
        let version_major = LE::read_u16(&bytes[8..]);
        let version_minor = LE::read_u16(&bytes[10..]);
        if version_major != VERSION_MAJOR {
            return Err(ContainerError::UnsupportedVersion { major: version_major, minor: version_minor });
        }
        let header_size = LE::read_u32(&bytes[12..]);
        if (header_size as usize) < FILE_HEADER_SIZE {
            return Err(ContainerError::malformed(12, "header_size", format!("{header_size} < {FILE_HEADER_SIZE}")));
        }
        if bytes.len() < FILE_HEADER_SIZE {
            return Err(ContainerError::Truncated {
                what: "file header",
                offset: 0,
                needed: FILE_HEADER_SIZE as u64,
                available: bytes.len() as u64,
            });
        }
        let b = &bytes[..FILE_HEADER_SIZE];
        let crc = LE::read_u32(&b[184..]);
        let computed = crc32fast::hash(&b[..184]);
        if crc != computed && !cfg!(fuzzing) {
            return Err(ContainerError::Checksum { what: "file header".into(), offset: 0, stored: crc, computed });
        }
        let mut model_hash = [0u8; 32];
        model_hash.copy_from_slice(&b[152..184]);
        Ok(FileHeader {
            magic,
            version_major,
            version_minor,
            header_size,
            point_count: LE::read_u64(&b[16..]),
            voxel_count: LE::read_u64(&b[24..]),
            chunk_count: LE::read_u32(&b[32..]),
            partition: b[36],
            attributes: b[37],
            source_format: b[38],
            colour_bits: b[39],
            origin: f64s(&b[40..]),
            bbox_min: f64s(&b[64..]),
            bbox_max: f64s(&b[88..]),
            step: LE::read_f64(&b[112..]),
            voxel_cells: [LE::read_u32(&b[120..]), LE::read_u32(&b[124..]), LE::read_u32(&b[128..])],
            learned_quant: [b[132], b[133], b[134], b[135]],
            intensity_min: LE::read_f64(&b[136..]),
            intensity_step: LE::read_f64(&b[144..]),
            model_hash,
            crc,
        })
    }

    /// Serialises the header, computing its CRC (the `crc` field is ignored).
    pub fn to_bytes(&self) -> [u8; FILE_HEADER_SIZE] {
        let mut b = [0u8; FILE_HEADER_SIZE];
        b[..8].copy_from_slice(&self.magic);
        LE::write_u16(&mut b[8..], self.version_major);
        LE::write_u16(&mut b[10..], self.version_minor);
        LE::write_u32(&mut b[12..], self.header_size);
        LE::write_u64(&mut b[16..], self.point_count);
        LE::write_u64(&mut b[24..], self.voxel_count);
        LE::write_u32(&mut b[32..], self.chunk_count);
        b[36] = self.partition;
        b[37] = self.attributes;
        b[38] = self.source_format;
        b[39] = self.colour_bits;
        for i in 0..3 {
            LE::write_f64(&mut b[40 + 8 * i..], self.origin[i]);
            LE::write_f64(&mut b[64 + 8 * i..], self.bbox_min[i]);
            LE::write_f64(&mut b[88 + 8 * i..], self.bbox_max[i]);
            LE::write_u32(&mut b[120 + 4 * i..], self.voxel_cells[i]);
        }
        LE::write_f64(&mut b[112..], self.step);
        b[132..136].copy_from_slice(&self.learned_quant);
        LE::write_f64(&mut b[136..], self.intensity_min);
        LE::write_f64(&mut b[144..], self.intensity_step);
        b[152..184].copy_from_slice(&self.model_hash);
        let crc = crc32fast::hash(&b[..184]);
        LE::write_u32(&mut b[184..], crc);
        b
    }
}

/// Spec §4: the header in front of every section.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SectionHeader {
    /// Offset 0: four ASCII bytes naming the section.
    pub tag: [u8; 4],
    /// Offset 4: 0 = stored, 1 = zstd.
    pub compression: u8,
    /// Offset 5: 0.
    pub reserved: [u8; 3],
    /// Offset 8: bytes of payload that follow this header.
    pub stored_len: u64,
    /// Offset 16: bytes of payload after decompression (= stored_len when stored).
    pub raw_len: u64,
    /// Offset 24: CRC-32 of the stored payload bytes.
    pub payload_crc: u32,
    /// Offset 28: CRC-32 of bytes 0..28 of this header.
    pub header_crc: u32,
}

impl SectionHeader {
    /// Parses a section header at `offset` of the file; checks its own CRC.
    pub fn parse(b: &[u8], offset: u64) -> Result<SectionHeader, ContainerError> {
        if b.len() < SECTION_HEADER_SIZE {
            return Err(ContainerError::Truncated {
                what: "section header",
                offset,
                needed: SECTION_HEADER_SIZE as u64,
                available: b.len() as u64,
            });
        }
        let header_crc = LE::read_u32(&b[28..]);
        let computed = crc32fast::hash(&b[..28]);
        if header_crc != computed && !cfg!(fuzzing) {
            return Err(ContainerError::Checksum {
                what: "section header".into(),
                offset,
                stored: header_crc,
                computed,
            });
        }
        Ok(SectionHeader {
            tag: [b[0], b[1], b[2], b[3]],
            compression: b[4],
            reserved: [b[5], b[6], b[7]],
            stored_len: LE::read_u64(&b[8..]),
            raw_len: LE::read_u64(&b[16..]),
            payload_crc: LE::read_u32(&b[24..]),
            header_crc,
        })
    }

    pub fn to_bytes(&self) -> [u8; SECTION_HEADER_SIZE] {
        let mut b = [0u8; SECTION_HEADER_SIZE];
        b[..4].copy_from_slice(&self.tag);
        b[4] = self.compression;
        b[5..8].copy_from_slice(&self.reserved);
        LE::write_u64(&mut b[8..], self.stored_len);
        LE::write_u64(&mut b[16..], self.raw_len);
        LE::write_u32(&mut b[24..], self.payload_crc);
        let crc = crc32fast::hash(&b[..28]);
        LE::write_u32(&mut b[28..], crc);
        b
    }
}

/// Spec §6: one entry of the `CIDX` chunk index.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IndexEntry {
    /// Offset 0: byte offset of the chunk's section header from the start of the file.
    pub section_offset: u64,
    /// Offset 8: voxels in the chunk.
    pub voxel_count: u32,
    /// Offset 12: points in the chunk.
    pub point_count: u32,
    /// Offset 16: smallest voxel coordinate (x, y, z) in the chunk.
    pub voxel_min: [u32; 3],
    /// Offset 28: largest voxel coordinate (x, y, z) in the chunk, inclusive.
    pub voxel_max: [u32; 3],
}

impl IndexEntry {
    pub fn parse(b: &[u8]) -> IndexEntry {
        IndexEntry {
            section_offset: LE::read_u64(b),
            voxel_count: LE::read_u32(&b[8..]),
            point_count: LE::read_u32(&b[12..]),
            voxel_min: std::array::from_fn(|i| LE::read_u32(&b[16 + 4 * i..])),
            voxel_max: std::array::from_fn(|i| LE::read_u32(&b[28 + 4 * i..])),
        }
    }

    pub fn write(&self, out: &mut Vec<u8>) {
        let mut b = [0u8; INDEX_ENTRY_SIZE];
        LE::write_u64(&mut b, self.section_offset);
        LE::write_u32(&mut b[8..], self.voxel_count);
        LE::write_u32(&mut b[12..], self.point_count);
        for i in 0..3 {
            LE::write_u32(&mut b[16 + 4 * i..], self.voxel_min[i]);
            LE::write_u32(&mut b[28 + 4 * i..], self.voxel_max[i]);
        }
        out.extend_from_slice(&b);
    }
}
