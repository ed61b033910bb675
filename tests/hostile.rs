//! Hostile `.pct` input: every truncation, every flipped byte (with and without re-sealed
//! checksums), and absurd counts give an error or a valid decode, never a panic or a huge allocation.
#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

use pct::codec::{decode, encode, DecodeOptions, EncodeOptions};
use pct::container::raw::{FILE_HEADER_SIZE, SECTION_HEADER_SIZE};
use pct::{Limits, PointCloud};

fn small_file() -> Vec<u8> {
    let mut seed = 11u64;
    let mut r = || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let positions: Vec<[f64; 3]> = (0..150).map(|_| [r() * 6.0, r() * 6.0, r() * 2.0]).collect();
    let intensity = Some((0..150).map(|i| (i % 7) as f32).collect());
    // Classes (spec §8.6) by height, with some odd ones.
    let classification = Some(
        positions.iter().enumerate().map(|(i, p)| if i % 9 == 0 { 200 } else { 2 + (p[2] > 1.0) as u8 * 4 }).collect(),
    );
    let returns = Some((0..150).map(|i| [1 + (i % 3) as u8, 3]).collect());
    let flags = Some((0..150).map(|i| [0, 0, 4, 1][i % 4]).collect());
    // Colours (spec §8.9) across the 16-bit range.
    let colour = Some((0..150u32).map(|i| [i * 437 % 65536, i * 97, 65535 - i * 300].map(|v| v as u16)).collect());
    let cloud =
        PointCloud { positions, intensity, las: None, las_fields: None, classification, returns, flags, colour };
    encode(&cloud, &EncodeOptions { step: 0.05, chunk_points: 40, ..Default::default() }).unwrap()
}

/// A LAS tile of 172 points (spec §8.11, format 1.11): four scan lines of pulses across two
/// chunks, some of two returns, with GPS times and scan angles, each chunk with its acquisition
/// order (§8.11.9).
fn las_file() -> Vec<u8> {
    let cloud = las_tile();
    let opts =
        EncodeOptions { step: 0.01, chunk_points: 90, las_fields: true, keep_order: Some(false), ..Default::default() };
    let file = encode(&cloud, &opts).unwrap();
    let without = encode(&cloud, &EncodeOptions { las_order: false, ..opts }).unwrap();
    assert!(file.len() < without.len(), "the chunks code their order: {} bytes, {} without", file.len(), without.len());
    file
}

/// The same tile in the records layout (spec §8.12), in two chunks: with its lean models (§8.12.1,
/// format 1.16).
fn records_file() -> Vec<u8> {
    let opts = EncodeOptions { step: 0.01, chunk_points: 90, las_fields: true, ..Default::default() };
    encode(&las_tile(), &opts).unwrap()
}

/// The same with the models of format 1.14.
fn records_file_1_14() -> Vec<u8> {
    let opts =
        EncodeOptions { step: 0.01, chunk_points: 90, las_fields: true, records_lean: false, ..Default::default() };
    encode(&las_tile(), &opts).unwrap()
}

fn las_tile() -> PointCloud {
    use pct::las_fields::Record;
    let (mut positions, mut returns) = (Vec::new(), Vec::new());
    let mut fields = pct::LasFields::new(1, 0);
    for line in 0..4 {
        for pulse in 0..32 {
            let x = if line % 2 == 0 { pulse } else { 31 - pulse } as f64 * 0.3;
            let count = if pulse % 3 == 0 { 2 } else { 1 };
            for r in 1..=count {
                positions.push([
                    x + 0.1 * r as f64,
                    line as f64 * 0.8,
                    10.0 - 4.0 * (r - 1) as f64 + (pulse % 5) as f64 * 0.2,
                ]);
                returns.push([r, count]);
                let time = 1000.0 + (line * 32 + pulse) as f64 * 1e-5;
                fields.push(&Record { gps_time: time.to_bits(), scan_angle: pulse as i16 - 16, ..Record::default() });
            }
        }
    }
    let n = positions.len();
    PointCloud {
        positions,
        intensity: Some((0..n).map(|i| (i % 11) as f32).collect()),
        // Classes and colours too, which the records layout codes point after point.
        classification: Some((0..n).map(|i| [2, 5, 5, 1][i % 4]).collect()),
        colour: Some((0..n).map(|i| [(i * 300) as u16, 7, 65535 - i as u16]).collect()),
        returns: Some(returns),
        las: Some(pct::LasMetadata { version: (1, 2), point_format: 1, scale: [0.01; 3], ..Default::default() }),
        las_fields: Some(fields),
        ..PointCloud::default()
    }
}

/// 300 points of two rings around a sensor at the origin, with intensities, in scan order (spec
/// §8.10), in three chunks.
fn scan_file() -> Vec<u8> {
    let positions: Vec<[f64; 3]> = (0..300)
        .map(|i| {
            let (a, r) = (0.021 * i as f64, 6.0 + (i % 13) as f64 * 0.07);
            [r * a.cos(), r * a.sin(), if i < 150 { -1.5 } else { 0.3 }]
        })
        .collect();
    let intensity = Some((0..300).map(|i| (i * 7 % 40) as f32).collect());
    let cloud = PointCloud { positions, intensity, ..Default::default() };
    let bytes = encode(&cloud, &EncodeOptions { step: 0.01, chunk_points: 100, ..Default::default() }).unwrap();
    assert_eq!(bytes[36], pct::container::PARTITION_SCAN, "scan order");
    bytes
}

/// 160 points of a sloping patch, several a 5 cm cell.
fn slope_patch() -> Vec<[f64; 3]> {
    (0..160)
        .map(|i| {
            let (x, y) = (0.021 * (i % 16) as f64, 0.021 * (i / 16) as f64);
            [x, y, 0.3 * x + 0.1 * y]
        })
        .collect()
}

/// A small file whose direct points are refined with filter 3 (spec §10.1): the sloping patch in
/// chunks of 40 points.
fn refined_file() -> Vec<u8> {
    let cloud = PointCloud { positions: slope_patch(), ..Default::default() };
    let bytes = encode(&cloud, &EncodeOptions { step: 0.05, chunk_points: 40, ..Default::default() }).unwrap();
    let file = pct::container::parse(&bytes, &pct::Budget::new(Limits::default())).unwrap();
    assert_eq!(file.refine, Some(3), "the fixture must exercise the refinement");
    bytes
}

/// A merged file with a density table (spec §10.3): the same patch, several points a cell merged.
fn dense_file() -> Vec<u8> {
    let intensity = Some((0..160).map(|i| (i % 5) as f32).collect());
    let classification = Some((0..160).map(|i| [2, 2, 3, 12][i % 4]).collect());
    let cloud = PointCloud {
        positions: slope_patch(),
        intensity,
        las: None,
        las_fields: None,
        classification,
        returns: None,
        flags: None,
        colour: None,
    };
    let o = EncodeOptions { step: 0.05, chunk_points: 10, merge_duplicates: true, ..Default::default() };
    let bytes = encode(&cloud, &o).unwrap();
    let file = pct::container::parse(&bytes, &pct::Budget::new(Limits::default())).unwrap();
    assert!(file.density.is_some(), "the fixture must exercise the density table");
    bytes
}

/// An error message a person can read: not empty, no Rust `Debug` structs (`Name { field: .. }`)
/// and no raw control or replacement characters from the file's bytes.
fn assert_readable(e: &impl std::fmt::Display) {
    let m = e.to_string();
    assert!(!m.is_empty());
    assert!(!m.contains(" { ") && !m.contains(": Some(") && !m.contains("\\u{"), "Debug output in: {m}");
    assert!(!m.chars().any(|c| c.is_control() || c == char::REPLACEMENT_CHARACTER), "raw bytes in: {m:?}");
}

fn opts() -> DecodeOptions {
    DecodeOptions { limits: Limits::fuzzing(), threads: 1, ..Default::default() }
}

/// Recomputes every CRC so that a corruption reaches the parsers behind the checksums.
fn reseal(bytes: &mut [u8]) {
    if bytes.len() < FILE_HEADER_SIZE {
        return;
    }
    let crc = crc32fast::hash(&bytes[..184]);
    bytes[184..188].copy_from_slice(&crc.to_le_bytes());
    let mut pos = FILE_HEADER_SIZE;
    while pos + SECTION_HEADER_SIZE <= bytes.len() {
        let stored = u64::from_le_bytes(bytes[pos + 8..pos + 16].try_into().unwrap());
        let end = (pos + SECTION_HEADER_SIZE).saturating_add(stored as usize);
        if end <= bytes.len() {
            let payload_crc = crc32fast::hash(&bytes[pos + SECTION_HEADER_SIZE..end]);
            bytes[pos + 24..pos + 28].copy_from_slice(&payload_crc.to_le_bytes());
        }
        let header_crc = crc32fast::hash(&bytes[pos..pos + 28]);
        bytes[pos + 28..pos + 32].copy_from_slice(&header_crc.to_le_bytes());
        pos = end;
    }
}

#[test]
fn valid_file_decodes() {
    let d = decode(&small_file(), &opts()).unwrap();
    assert_eq!(d.cloud.len(), 150);
    assert_eq!(d.cloud.classification.map(|c| c.len()), Some(150));
    assert_eq!(d.cloud.returns.map(|r| r.len()), Some(150));
    let dense = decode(&dense_file(), &opts()).unwrap();
    assert_eq!(dense.cloud.classification.map(|c| c.len()), Some(dense.cloud.positions.len()));
    assert_eq!(decode(&scan_file(), &opts()).unwrap().cloud.intensity.map(|i| i.len()), Some(300));
    let las = decode(&las_file(), &opts()).unwrap();
    // 1.11 for the acquisition order, 1.17 for the trained direct contexts (spec §8.3.8).
    assert_eq!((las.header.version_minor, las.cloud.las_fields.map(|f| f.len())), (17, Some(172)));
    for (file, minor) in
        [(records_file(), pct::container::RECORDS_LEAN_MINOR), (records_file_1_14(), pct::container::RECORDS_MINOR)]
    {
        let records = decode(&file, &opts()).unwrap();
        assert_eq!((records.header.version_minor, records.header.chunk_count), (minor, 2));
        // The records in their order, each on its 1 cm cell.
        let near = |p: &[f64; 3], q: &[f64; 3]| (0..3).all(|a| (p[a] - q[a]).abs() <= 0.005 + 1e-9);
        assert!(records.cloud.positions.iter().zip(&las_tile().positions).all(|(p, q)| near(p, q)));
    }
}

#[test]
fn every_truncation_is_an_error() {
    for bytes in
        [small_file(), refined_file(), dense_file(), scan_file(), las_file(), records_file(), records_file_1_14()]
    {
        for n in 0..bytes.len() {
            let e = decode(&bytes[..n], &opts()).expect_err(&format!("prefix of {n} bytes decoded"));
            assert_readable(&e);
        }
    }
}

#[test]
fn every_flipped_byte_is_caught_by_a_checksum() {
    let bytes = small_file();
    for i in 0..bytes.len() {
        let mut b = bytes.clone();
        b[i] ^= 0x10;
        assert!(decode(&b, &opts()).is_err(), "flip at byte {i} went unnoticed");
    }
}

#[test]
fn every_flipped_byte_behind_resealed_checksums_is_an_error_or_a_valid_decode() {
    for bytes in
        [small_file(), refined_file(), dense_file(), scan_file(), las_file(), records_file(), records_file_1_14()]
    {
        flips_behind_resealed_checksums(&bytes);
    }
}

fn flips_behind_resealed_checksums(bytes: &[u8]) {
    let mut errors = 0;
    for i in 0..bytes.len() {
        for mask in [0x01u8, 0x80, 0xFF] {
            let mut b = bytes.to_vec();
            b[i] ^= mask;
            reseal(&mut b);
            match decode(&b, &opts()) {
                Ok(d) => {
                    // A density table (spec §10.3) adds points; nothing else may change the count.
                    let dens = pct::container::parse(&b, &pct::Budget::new(Limits::default())).unwrap().density;
                    let n = d.cloud.len() as u64;
                    match dens {
                        None => assert_eq!(n, d.header.point_count),
                        Some(_) => assert!(n >= d.header.point_count && n <= 255 * d.header.point_count),
                    }
                    assert_eq!(d.cloud.intensity.map_or(n as usize, |i| i.len()), n as usize);
                    assert_eq!(d.cloud.classification.map_or(n as usize, |c| c.len()), n as usize);
                    assert_eq!(d.cloud.returns.map_or(n as usize, |r| r.len()), n as usize);
                    assert_eq!(d.cloud.flags.map_or(n as usize, |f| f.len()), n as usize);
                    assert!(d.cloud.positions.iter().flatten().all(|c| c.is_finite()));
                }
                Err(e) => {
                    errors += 1;
                    assert_readable(&e);
                }
            }
        }
    }
    assert!(errors > 0);
}

#[test]
fn counts_claiming_gigabytes_hit_limits_before_allocating() {
    let mut bytes = small_file();
    // point_count = 2^40 (offset 16), voxel_count = 2^30 (offset 24).
    bytes[16..24].copy_from_slice(&(1u64 << 40).to_le_bytes());
    bytes[24..32].copy_from_slice(&(1u64 << 30).to_le_bytes());
    reseal(&mut bytes);
    let e = decode(&bytes, &opts()).unwrap_err();
    assert!(e.to_string().contains("limit exceeded"), "{e}");
    // A section claiming 2^62 stored bytes.
    let mut bytes = small_file();
    let at = FILE_HEADER_SIZE + 8;
    bytes[at..at + 8].copy_from_slice(&(1u64 << 62).to_le_bytes());
    reseal(&mut bytes);
    let e = decode(&bytes, &opts()).unwrap_err();
    assert!(e.to_string().contains("limit exceeded"), "{e}");
}

#[test]
fn a_density_table_claiming_too_many_points_hits_the_point_limit() {
    let bytes = dense_file();
    let file = pct::container::parse(&bytes, &pct::Budget::new(Limits::default())).unwrap();
    let n = file.header.point_count;
    // Every bin at 255 points a cell, against a limit of 20 points per coded one.
    let at = file.sections.iter().take_while(|s| s.0 != *b"dens").map(|s| s.1 as usize).sum::<usize>()
        + FILE_HEADER_SIZE
        + SECTION_HEADER_SIZE;
    let bins = bytes[at + 26] as usize;
    let mut b = bytes.clone();
    b[at + 27..at + 27 + bins].fill(255);
    reseal(&mut b);
    let limits = Limits { max_points: 20 * n, ..Limits::fuzzing() };
    let e = decode(&b, &DecodeOptions { limits, threads: 2, ..Default::default() }).unwrap_err();
    assert!(e.to_string().contains("density table") && e.to_string().contains("limit exceeded"), "{e}");
    // Within the limits the same file decodes, every cell at 255 points.
    let d =
        decode(&b, &DecodeOptions { limits: Limits { max_points: 300 * n, ..Limits::fuzzing() }, ..opts() }).unwrap();
    assert_eq!(d.cloud.len() as u64, 255 * n);
}

#[test]
fn random_garbage_after_a_valid_header_is_an_error() {
    let bytes = small_file();
    let mut seed = 5u64;
    for len in [1usize, 31, 32, 33, 100, 1000] {
        let mut b = bytes[..FILE_HEADER_SIZE].to_vec();
        for _ in 0..len {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            b.push((seed >> 56) as u8);
        }
        assert!(decode(&b, &opts()).is_err());
    }
}

/// Found by fuzz/decode: a header claiming points, followed by no `CIDX` and no chunks, decoded to
/// an empty cloud. Every regression input of the decode targets must now be an error or a decode
/// whose point count matches its header.
#[test]
fn fuzz_regressions_of_the_decoder() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/regressions");
    let mut seen = 0;
    for target in ["decode", "differential", "container"] {
        let Ok(entries) = std::fs::read_dir(root.join(target)) else { continue };
        for entry in entries {
            let path = entry.unwrap().path();
            let bytes = std::fs::read(&path).unwrap();
            if let Ok(d) = decode(&bytes, &opts()) {
                assert_eq!(d.cloud.len() as u64, d.header.point_count, "{}", path.display());
            }
            seen += 1;
        }
    }
    assert!(seen >= 1);
    // The original finding, with its checksums valid as a real file would have them.
    let mut b = std::fs::read(root.join("decode/missing-cidx-decodes-to-zero-points")).unwrap();
    reseal(&mut b);
    assert!(decode(&b, &opts()).is_err());
    // Found by fuzz/differential: a LASM offset of NaN decoded, and two decodings of the file then
    // compared unequal (NaN is not equal to itself). Such a scale or offset is now an error.
    let mut b = std::fs::read(root.join("differential/lasm-nan-offset-unequal-decodings")).unwrap();
    reseal(&mut b);
    let e = decode(&b, &opts()).unwrap_err().to_string();
    assert!(e.contains("LASM scale/offset"), "{e}");
}

/// A small file with learned voxels (l = 9, every voxel of 8+ points forced learned).
fn learned_file() -> Vec<u8> {
    let mut seed = 5u64;
    let mut r = || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    // A tilted plane over 2 x 2 m: 4 voxels of ~60 points.
    let positions: Vec<[f64; 3]> = (0..240)
        .map(|_| {
            let (x, y) = (r() * 2.0, r() * 2.0);
            [x, y, 0.3 * x + 0.1 * y + 0.02 * r()]
        })
        .collect();
    let cloud = PointCloud { positions, ..Default::default() };
    let model = std::sync::Arc::new(pct::learned::embedded_for_code_len(9).unwrap().load().unwrap());
    let voxel_size = Some(pct::codec::LEARNED_VOXEL_SIZE);
    let opts = EncodeOptions { step: 0.2, learned: Some(model), rd_lambda: 1e6, voxel_size, ..Default::default() };
    encode(&cloud, &opts).unwrap()
}

#[test]
fn hostile_learned_voxels_give_errors_or_finite_points() {
    let bytes = learned_file();
    let d = decode(&bytes, &opts()).unwrap();
    assert!(d.modes[1] >= 4, "{:?}", d.modes);
    let mut errors = 0;
    for i in 0..bytes.len() {
        for mask in [0x01u8, 0xFF] {
            let mut b = bytes.clone();
            b[i] ^= mask;
            reseal(&mut b);
            match decode(&b, &opts()) {
                Ok(d) => {
                    assert_eq!(d.cloud.len() as u64, d.header.point_count);
                    assert!(d.cloud.positions.iter().flatten().all(|c| c.is_finite()), "byte {i}");
                }
                Err(e) => {
                    errors += 1;
                    assert_readable(&e);
                }
            }
        }
    }
    assert!(errors > 0);
    // A valid but enormous step and centre unit make the centres overflow f32: an error naming
    // the voxel, not infinite coordinates.
    let mut b = bytes.clone();
    b[112..120].copy_from_slice(&1e36f64.to_le_bytes());
    b[132] = 12; // centre_log2
    reseal(&mut b);
    let e = decode(&b, &opts()).map(|d| d.modes).unwrap_err().to_string();
    assert!(e.contains("voxel") && e.contains("not finite"), "{e}");
}
