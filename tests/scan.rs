//! Scan order (spec §8.10): a sweep's points in the input's order (partition 1) or in its
//! sensor's order (partition 3, §8.10.3), in spherical coordinates about the sensor.
#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

use pct::codec::{decode, encode, DecodeOptions, EncodeOptions};
use pct::container::{self, PARTITION_GRID, PARTITION_SCAN, PARTITION_SCAN_SENSOR_ORDER};
use pct::formats::{read, Format};
use pct::{Budget, Limits, PointCloud};

fn sweep() -> PointCloud {
    let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/testdata/ouster-os0-32.bin")).unwrap();
    read(&bytes, Format::Kitti, &Budget::new(Limits::default())).unwrap()
}

fn partition(file: &[u8]) -> u8 {
    container::parse(file, &Budget::new(Limits::default())).unwrap().header.partition
}

/// Unrefined, so that the encoder may choose scan order at any step.
fn opts(step: f64) -> EncodeOptions {
    EncodeOptions { step, refine: None, chunk_points: 4096, ..Default::default() }
}

#[test]
fn a_sweep_at_a_fine_step_is_coded_in_its_own_order_and_smaller() {
    let cloud = sweep();
    for step in [0.001, 0.01, 0.02] {
        let scan = encode(&cloud, &opts(step)).unwrap();
        let grid = encode(&cloud, &EncodeOptions { scan: false, ..opts(step) }).unwrap();
        assert_eq!(partition(&scan), PARTITION_SCAN, "step {step}");
        assert_eq!(partition(&grid), PARTITION_GRID);
        // Measured (`pct-eval testdata/ouster-os0-32.bin --precision 0.001,0.01,0.02 --no-refine
        // --chunk-points 4096 --intensity [--no-scan]`): 12.8 / 9.0 / 8.3 bits a point with
        // intensity, against 23.7 / 13.7 / 11.0 on the grid.
        assert!((scan.len() as f64) < 0.8 * grid.len() as f64, "step {step}: {} vs {} bytes", scan.len(), grid.len());
        let file = container::parse(&scan, &Budget::new(Limits::default())).unwrap();
        // The lag layout (1.7), or the shot layout (1.12) where that is smaller.
        assert!([7, container::SCAN_SHOTS_MINOR].contains(&file.header.version_minor), "step {step}");
        assert_eq!(file.header.chunk_count as usize, cloud.len().div_ceil(4096));
        assert!(file.chunks.iter().all(|c| c.entry.voxel_count == 1));

        // The points come back in the input's order, each within half a step along its ray and
        // half a step of arc across it (so within 0.87 step), plus the f32 rounding of .bin.
        let back = decode(&scan, &DecodeOptions::default()).unwrap().cloud;
        assert_eq!(back.len(), cloud.len());
        for (i, (p, q)) in cloud.positions.iter().zip(&back.positions).enumerate() {
            let d = (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f64>().sqrt();
            assert!(d <= step * 3f64.sqrt() / 2.0 + 1e-5, "step {step}, point {i}: {p:?} -> {q:?}");
        }
        // Reflectivity is integer: exact.
        assert_eq!(back.intensity, cloud.intensity);
    }
}

#[test]
fn scan_order_bytes_do_not_depend_on_the_thread_count() {
    let cloud = sweep();
    let one = encode(&cloud, &EncodeOptions { threads: 1, ..opts(0.01) }).unwrap();
    let three = encode(&cloud, &EncodeOptions { threads: 3, ..opts(0.01) }).unwrap();
    assert_eq!(partition(&one), PARTITION_SCAN);
    assert!(one == three);
    let a = decode(&one, &DecodeOptions { threads: 1, ..Default::default() }).unwrap().cloud;
    let b = decode(&one, &DecodeOptions { threads: 3, ..Default::default() }).unwrap().cloud;
    assert!(a == b);
}

#[test]
fn the_grid_is_kept_where_scan_order_does_not_apply() {
    let cloud = sweep();
    let grid = |o: &EncodeOptions, c: &PointCloud, why: &str| {
        assert_eq!(partition(&encode(c, o).unwrap()), PARTITION_GRID, "{why}");
    };
    // At 5 cm the refined grid file has a lower error than the unfiltered scan-order file, which
    // has the fewer bits (13 %): with no weight on rate the grid wins, by default scan order. With
    // ring filter 1 (spec §10.5) the scan-order file has the lower error too.
    let unfiltered = EncodeOptions { step: 0.05, rd_lambda: 0.0, scan_refine: false, ..Default::default() };
    grid(&unfiltered, &cloud, "refined, no weight on rate");
    let filtered = EncodeOptions { scan_refine: true, ..unfiltered };
    assert_eq!(partition(&encode(&cloud, &filtered).unwrap()), PARTITION_SCAN, "ring filter, no weight on rate");
    let refined = EncodeOptions { step: 0.05, ..Default::default() };
    assert_eq!(partition(&encode(&cloud, &refined).unwrap()), PARTITION_SCAN);
    let merged = EncodeOptions { merge_duplicates: true, ..opts(0.05) };
    grid(&EncodeOptions { scan_merge: false, ..merged.clone() }, &cloud, "merged, scan order may not drop points");
    let before = merged.within(container::version::features_allowed(container::SCAN_SENSOR_ORDER_MINOR));
    grid(&before, &cloud, "merged, at most 1.15");
    grid(&EncodeOptions { scan: false, ..opts(0.01) }, &cloud, "scan off");
    // Attributes scan order does not carry.
    let classified = PointCloud { classification: Some(vec![2; cloud.len()]), ..cloud.clone() };
    grid(&opts(0.01), &classified, "classes");
    let unclassified = encode(&classified, &EncodeOptions { classification: false, ..opts(0.01) }).unwrap();
    assert_eq!(partition(&unclassified), PARTITION_SCAN, "classes dropped");
    // Points over 2^24 steps apart (here 40 km at 1 mm): no centre keeps every range in bounds.
    let mut spread = cloud.clone();
    spread.positions.push([4.0e4, 0.0, 0.0]);
    spread.intensity.as_mut().unwrap().push(0.0);
    grid(&EncodeOptions { step: 0.001, ..opts(0.001) }, &spread, "points 40 km apart at 1 mm");
}

#[test]
fn a_sweep_away_from_its_sensor_frame_is_coded_about_its_sensor() {
    // A vehicle frame (the sensor 1.5 m ahead and 2 m up) and a map frame 400 km away: the encoder
    // finds the sensor (spec §8.10, informative) and the files cost about what the sensor-frame
    // one does (measured: 24 080 bytes each, against 24 296 in the sensor frame, at 1 cm).
    let cloud = sweep();
    let at = |d: [f64; 3]| PointCloud {
        positions: cloud.positions.iter().map(|p| [p[0] + d[0], p[1] + d[1], p[2] + d[2]]).collect(),
        ..cloud.clone()
    };
    let own = encode(&cloud, &opts(0.01)).unwrap();
    for d in [[1.5, 0.0, 2.0], [4.0e5, 5.0e6, 120.0]] {
        let moved = encode(&at(d), &opts(0.01)).unwrap();
        assert_eq!(partition(&moved), PARTITION_SCAN, "{d:?}");
        assert!((moved.len() as f64) < 1.05 * own.len() as f64, "{d:?}: {} vs {} bytes", moved.len(), own.len());
        let back = decode(&moved, &DecodeOptions::default()).unwrap().cloud;
        for (p, q) in at(d).positions.iter().zip(&back.positions) {
            let e = (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f64>().sqrt();
            assert!(e <= 0.01 * 0.75f64.sqrt() + 1e-6, "{p:?} -> {q:?}");
        }
    }
}

/// A one-chunk scan file of `n` points around a sensor at the origin, resealed after `edit`.
fn edited_scan_file(edit: impl Fn(&mut Vec<u8>)) -> Result<pct::codec::Decoded, pct::codec::DecodeError> {
    let cloud = PointCloud { positions: sweep().positions[..2000].to_vec(), ..Default::default() };
    let mut bytes = encode(&cloud, &EncodeOptions { chunk_points: 1 << 20, ..opts(0.01) }).unwrap();
    assert_eq!(partition(&bytes), PARTITION_SCAN);
    edit(&mut bytes);
    let crc = crc32fast::hash(&bytes[..184]);
    bytes[184..188].copy_from_slice(&crc.to_le_bytes());
    decode(&bytes, &DecodeOptions::default())
}

#[test]
fn scan_headers_are_checked() {
    assert!(edited_scan_file(|_| {}).is_ok());
    // Partition 1 came with 1.7.
    let e = edited_scan_file(|b| b[10] = 6).unwrap_err().to_string();
    assert!(e.contains("partition") && e.contains("1.7"), "{e}");
    // Partition 3 (the sensor's order) came with 1.15, partition 2 (records) with 1.14.
    let e = edited_scan_file(|b| b[36] = 3).unwrap_err().to_string();
    assert!(e.contains("partition") && e.contains("3 (scan order, the sensor's order)") && e.contains("1.15"), "{e}");
    let e = edited_scan_file(|b| b[36] = 4).unwrap_err().to_string();
    assert!(e.contains("unknown partition kind 4"), "{e}");
    let e = edited_scan_file(|b| b[36] = 2).unwrap_err().to_string();
    assert!(e.contains("2 (records) in a 1.7 file") && e.contains("1.14"), "{e}");
    // Scan order carries intensity only.
    let e = edited_scan_file(|b| b[37] |= 8).unwrap_err().to_string();
    assert!(e.contains("attributes") && e.contains("intensity only"), "{e}");
    let e = edited_scan_file(|b| b[152] = 1).unwrap_err().to_string();
    assert!(e.contains("model_hash"), "{e}");
}

/// The sample sweep (written ring after ring) rewritten column after column as a spinning
/// sensor's driver writes it: its rings told apart where the azimuth wraps round, each ring's
/// points binned into 1024 columns by azimuth, then column by column, each column's rings in
/// order; a point kept where `keep(index in that order)`.
fn column_major(cloud: &PointCloud, keep: impl Fn(usize) -> bool) -> PointCloud {
    firing(cloud, |ring| ring, |_| 0.0, keep)
}

/// The sample sweep rewritten column after column (1024 a turn), each column's rings by
/// `slot(ring)` (the order they fire in), a ring's shots `offset(ring)` radians ahead of its
/// column; a point kept where `keep(index in that order)`.
fn firing(
    cloud: &PointCloud,
    slot: impl Fn(u32) -> u32,
    offset: impl Fn(u32) -> f64,
    keep: impl Fn(usize) -> bool,
) -> PointCloud {
    let azimuth: Vec<f64> = cloud.positions.iter().map(|p| p[1].atan2(p[0])).collect();
    let mut ring = 0;
    let mut order: Vec<(i64, u32, usize)> = Vec::new();
    for i in 0..cloud.len() {
        ring += u32::from(i > 0 && (azimuth[i] - azimuth[i - 1]).abs() > std::f64::consts::PI);
        let column = (-(azimuth[i] - offset(ring)) / std::f64::consts::TAU * 1024.0).floor() as i64;
        order.push((column, slot(ring), i));
    }
    order.sort_unstable();
    let kept: Vec<usize> = order.iter().map(|o| o.2).enumerate().filter(|&(j, _)| keep(j)).map(|(_, i)| i).collect();
    let intensity = cloud.intensity.as_ref().map(|v| kept.iter().map(|&i| v[i]).collect());
    PointCloud { positions: kept.iter().map(|&i| cloud.positions[i]).collect(), intensity, ..Default::default() }
}

/// `cloud` turned `yaw` degrees about z and moved by `offset` (metres).
fn moved(cloud: &PointCloud, yaw: f64, offset: [f64; 3]) -> PointCloud {
    let (s, c) = yaw.to_radians().sin_cos();
    let turn = |p: &[f64; 3]| [c * p[0] - s * p[1] + offset[0], s * p[0] + c * p[1] + offset[1], p[2] + offset[2]];
    PointCloud { positions: cloud.positions.iter().map(turn).collect(), ..cloud.clone() }
}

/// Every point of `cloud` twice in a row (a dual-return sensor whose two returns are the same).
fn doubled(cloud: &PointCloud) -> PointCloud {
    PointCloud {
        positions: cloud.positions.iter().flat_map(|&p| [p, p]).collect(),
        intensity: cloud.intensity.as_ref().map(|v| v.iter().flat_map(|&i| [i, i]).collect()),
        ..Default::default()
    }
}

/// `cloud`'s points in a random order.
fn shuffled(cloud: &PointCloud) -> PointCloud {
    let mut seed = 5u64;
    let mut index: Vec<usize> = (0..cloud.len()).collect();
    for i in (1..index.len()).rev() {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        index.swap(i, (seed >> 33) as usize % (i + 1));
    }
    PointCloud {
        positions: index.iter().map(|&i| cloud.positions[i]).collect(),
        intensity: cloud.intensity.as_ref().map(|v| index.iter().map(|&i| v[i]).collect()),
        ..Default::default()
    }
}

fn version(file: &[u8]) -> u16 {
    container::parse(file, &Budget::new(Limits::default())).unwrap().header.version_minor
}

fn assert_in_order_within(cloud: &PointCloud, file: &[u8], step: f64) {
    let back = decode(file, &DecodeOptions::default()).unwrap().cloud;
    assert_eq!(back.len(), cloud.len());
    for (i, (p, q)) in cloud.positions.iter().zip(&back.positions).enumerate() {
        let d = (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f64>().sqrt();
        assert!(d <= step * 0.75f64.sqrt() + 1e-6, "point {i}: {p:?} -> {q:?}");
    }
    assert_eq!(back.intensity, cloud.intensity);
}

/// The sample sweep as other sensors and drivers write it (`examples/scan_orders.rs` makes the
/// same kinds from whole sweeps): column after column with a tenth of the returns dropped;
/// Pandar64-like, 15 % dropped, in a frame 1 m from the sensor and turned 25°; VLP-32C-like
/// staggered firing (the rings in the order 0, 16, 1, 17, ..., each at an azimuth offset of
/// -3°, -1°, 1° or 3°); every return doubled; shuffled.
fn other_orders() -> Vec<(&'static str, PointCloud)> {
    let cloud = sweep();
    let rings = 32;
    let slot = move |r: u32| if r < rings / 2 { 2 * r } else { 2 * (r - rings / 2) + 1 };
    let offset = move |r: u32| ((slot(r) % 4) as f64 - 1.5) * 2f64.to_radians();
    vec![
        ("dropped returns", column_major(&cloud, |j| j % 10 != 3)),
        ("Pandar64-like", moved(&column_major(&cloud, |j| j * 7 % 20 >= 3), 25.0, [0.8, -0.6, 0.3])),
        ("staggered firing", firing(&cloud, slot, offset, |_| true)),
        ("dual returns", doubled(&column_major(&cloud, |_| true))),
        ("shuffled", shuffled(&cloud)),
    ]
}

/// The decoded points of `file` are `cloud`'s in another order: as many, each input point within
/// 0.87 step of a decoded one and each decoded one of an input one, the same intensities.
fn assert_same_points_within(cloud: &PointCloud, file: &[u8], step: f64) {
    let back = decode(file, &DecodeOptions::default()).unwrap().cloud;
    assert_eq!(back.len(), cloud.len());
    let d = pct::metrics::distortion(&cloud.positions, &back.positions);
    assert!(d.hausdorff <= step * 0.75f64.sqrt() + 1e-6, "{d:?}");
    let sorted = |v: &Option<Vec<f32>>| {
        let mut v = v.clone().unwrap_or_default();
        v.sort_by(f32::total_cmp);
        v
    };
    assert_eq!(sorted(&back.intensity), sorted(&cloud.intensity));
}

#[test]
fn sweeps_not_written_ring_after_ring_are_coded_in_their_sensors_order() {
    // Measured at 1 cm with intensities (chunks of 4096), bytes a point in the sensor's order
    // (1.15) / in the input's order (`scan_sensor_order: false`, as 1.14 codes them) / the grid,
    // against 1.123 for the sweep ring after ring (1.7), before the shot layout and ring filter 1: dropped returns 1.254 / 1.423 / 1.781,
    // Pandar64-like 1.292 / 1.481 / 1.875, staggered 1.156 / 1.344 / 1.718, dual returns
    // 0.675 / 0.750 / 0.863 (for twice the points), shuffled 1.131 / the grid 1.718.
    let cloud = sweep();
    let ring_major = encode(&cloud, &opts(0.01)).unwrap();
    assert_eq!((partition(&ring_major), version(&ring_major)), (PARTITION_SCAN, container::SCAN_SHOTS_MINOR));
    let per_point = |f: &[u8], c: &PointCloud| f.len() as f64 / c.len() as f64;
    for (what, c) in other_orders() {
        let file = encode(&c, &opts(0.01)).unwrap();
        // (Fresh direct contexts, spec §8.3.8: where the grid wins, the file 1.14 wrote.)
        let input_order =
            encode(&c, &EncodeOptions { scan_sensor_order: false, context_priors: false, ..opts(0.01) }).unwrap();
        let grid = encode(&c, &EncodeOptions { scan: false, ..opts(0.01) }).unwrap();
        eprintln!(
            "{what}: {:.3} / {:.3} bytes a point (grid {:.3}), ring after ring {:.3}",
            per_point(&file, &c),
            per_point(&input_order, &c),
            per_point(&grid, &c),
            per_point(&ring_major, &cloud)
        );
        assert_eq!((partition(&file), version(&file)), (PARTITION_SCAN_SENSOR_ORDER, 15), "{what}");
        // A 1.14 file (`--max-version 1.14`) keeps the input's order, as 1.14 coded it.
        let allowed = container::version::features_allowed(14);
        let as_1_14 = encode(&c, &opts(0.01).within(allowed)).unwrap();
        assert!(as_1_14 == input_order, "{what}");
        assert!(file.len() < input_order.len() && file.len() < grid.len(), "{what}");
        // Within 17 % of the ring-major sweep's bytes a point (dual returns: 63 %, the second
        // return almost free); the input's order is 20 to 53 % above it, dual returns 67 %.
        let bound = if what == "dual returns" { 0.63 } else { 1.17 };
        assert!(per_point(&file, &c) < bound * per_point(&ring_major, &cloud), "{what}");
        assert_same_points_within(&c, &file, 0.01);
    }
}

#[test]
fn keep_order_codes_in_the_input_order() {
    let keep = |o: EncodeOptions| EncodeOptions { keep_order: Some(true), ..o };
    for (what, c) in other_orders() {
        let file = encode(&c, &keep(opts(0.01))).unwrap();
        assert_eq!(partition(&file), PARTITION_SCAN, "{what}");
        assert_in_order_within(&c, &file, 0.01);
    }
    // Where scan order cannot code the cloud (attributes beyond intensity, scan order off, a
    // point 2^24 steps or more from the sensor), the records layout, also in the input's order.
    let cloud = sweep();
    let classified = PointCloud { classification: Some(vec![2; cloud.len()]), ..cloud.clone() };
    let mut spread = cloud.clone();
    spread.positions.push([4.0e4, 0.0, 0.0]);
    spread.intensity.as_mut().unwrap().push(0.0);
    let no_scan = EncodeOptions { scan: false, ..opts(0.01) };
    for (what, c, o) in
        [("classified", &classified, opts(0.01)), ("no scan", &cloud, no_scan), ("spread", &spread, opts(0.001))]
    {
        let file = encode(c, &keep(o.clone())).unwrap();
        assert_eq!(partition(&file), container::PARTITION_RECORDS, "{what}");
        assert_in_order_within(c, &file, o.step);
    }
    let e = encode(&cloud, &keep(EncodeOptions { merge_duplicates: true, ..opts(0.05) })).unwrap_err();
    assert!(e.to_string().contains("merged duplicates"), "{e}");
}

#[test]
fn a_beam_layout_file_survives_truncation_and_flipped_bytes() {
    let cloud = column_major(&sweep(), |j| j % 7 != 0);
    let cloud = PointCloud {
        positions: cloud.positions[..6000].to_vec(),
        intensity: cloud.intensity.map(|v| v[..6000].to_vec()),
        ..Default::default()
    };
    let file = encode(&cloud, &EncodeOptions { chunk_points: 3000, keep_order: Some(true), ..opts(0.01) }).unwrap();
    assert_eq!(partition(&file), PARTITION_SCAN);
    assert_survives_damage(&file);
    // In the sensor's order (1.15).
    let file = encode(&cloud, &EncodeOptions { chunk_points: 3000, ..opts(0.01) }).unwrap();
    assert_eq!((partition(&file), version(&file)), (PARTITION_SCAN_SENSOR_ORDER, 15));
    assert_survives_damage(&file);
}

/// Every truncation of `file` is an error, and a flipped byte in a chunk's payload an error or
/// finite points.
fn assert_survives_damage(file: &[u8]) {
    for len in (0..file.len()).step_by(7) {
        assert!(decode(&file[..len], &DecodeOptions::default()).is_err(), "truncated to {len}");
    }
    // Flipped bytes in the payloads, the checksums resealed so that the chunk decoder sees them.
    let parsed = container::parse(file, &Budget::new(Limits::default())).unwrap();
    let payloads: Vec<(usize, usize)> = parsed
        .chunks
        .iter()
        .map(|c| {
            let start = c.payload.as_ptr() as usize - file.as_ptr() as usize;
            (start, start + c.payload.len())
        })
        .collect();
    // A chunk's section header (spec §4) is just before its payload: its payload and header CRCs.
    let reseal = |bytes: &mut [u8], s: usize, e: usize| {
        let pos = s - container::raw::SECTION_HEADER_SIZE;
        let payload_crc = crc32fast::hash(&bytes[s..e]);
        bytes[pos + 24..pos + 28].copy_from_slice(&payload_crc.to_le_bytes());
        let header_crc = crc32fast::hash(&bytes[pos..pos + 28]);
        bytes[pos + 28..pos + 32].copy_from_slice(&header_crc.to_le_bytes());
    };
    for &(s, e) in &payloads {
        for at in (s..e).step_by(5) {
            let mut bytes = file.to_vec();
            bytes[at] ^= 0x5a;
            reseal(&mut bytes, s, e);
            if let Ok(d) = decode(&bytes, &DecodeOptions::default()) {
                assert!(d.cloud.positions.iter().flatten().all(|v| v.is_finite()), "flip at {at}");
            }
        }
    }
    // Every flip was seen by the chunk decoder: resealed, the file still parses.
    let mut bytes = file.to_vec();
    let (s, e) = payloads[0];
    bytes[s] ^= 1;
    reseal(&mut bytes, s, e);
    assert!(container::parse(&bytes, &Budget::new(Limits::default())).is_ok());
}

/// A slice of a KITTI raw sweep: its floats lie on a 1 mm grid.
fn kitti_raw() -> PointCloud {
    let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/testdata/kitti-raw-6000.bin")).unwrap();
    read(&bytes, Format::Kitti, &Budget::new(Limits::default())).unwrap()
}

/// Points of `cloud` whose decoded coordinates in `file`, as floats, differ from the input's.
fn float_mismatches(cloud: &PointCloud, file: &[u8]) -> usize {
    let back = decode(file, &DecodeOptions::default()).unwrap().cloud;
    assert_eq!(back.len(), cloud.len());
    let f32s = |p: &[f64; 3]| p.map(|v| v as f32);
    cloud.positions.iter().zip(&back.positions).filter(|(p, q)| f32s(p) != f32s(q)).count()
}

#[test]
fn a_sweep_on_its_own_grid_decodes_to_its_own_floats() {
    let cloud = kitti_raw();
    let at_mm = EncodeOptions { step: 0.001, ..Default::default() };
    let file = encode(&cloud, &at_mm).unwrap();
    assert_eq!(partition(&file), PARTITION_SCAN);
    // Cells (1.10), in the shot layout (1.12) where that is smaller.
    assert!(version(&file) >= container::SCAN_CELLS_MINOR);
    assert_eq!(float_mismatches(&cloud, &file), 0);
    assert_eq!(decode(&file, &DecodeOptions::default()).unwrap().cloud.intensity, cloud.intensity);
    // Spherical reconstruction (1.7) misses most of them, for a few bits less: measured
    // (`pct-enc --precision 0.001 --no-intensity [--max-version 1.9]` on this file) 12.40
    // against 12.16 bits a point.
    let geometry = |o: &EncodeOptions| encode(&cloud, &EncodeOptions { intensity: false, ..o.clone() }).unwrap();
    let at_mm = EncodeOptions { scan_shots: false, ..at_mm };
    let (cells, spherical) = (geometry(&at_mm), geometry(&EncodeOptions { scan_cells: false, ..at_mm.clone() }));
    assert_eq!(version(&spherical), 7);
    assert!(float_mismatches(&cloud, &spherical) > cloud.len() / 2);
    assert!(cells.len() as f64 <= 1.05 * spherical.len() as f64, "{} vs {} bytes", cells.len(), spherical.len());
    // Off the grid (a tenth of a step off), the encoder codes no cells.
    let off = PointCloud { positions: cloud.positions.iter().map(|p| p.map(|v| v + 1e-4)).collect(), ..cloud.clone() };
    let file = encode(&off, &at_mm).unwrap();
    assert!(version(&file) < container::SCAN_CELLS_MINOR);
    // Nor where a 1.9 file is asked for.
    let allowed = container::version::features_allowed(9);
    assert!(version(&encode(&cloud, &at_mm.clone().within(allowed)).unwrap()) < container::SCAN_CELLS_MINOR);
}

#[test]
fn a_cells_file_survives_truncation_and_flipped_bytes() {
    let cloud = kitti_raw();
    let file = encode(&cloud, &EncodeOptions { step: 0.001, chunk_points: 3000, ..Default::default() }).unwrap();
    assert!(version(&file) >= container::SCAN_CELLS_MINOR);
    assert_survives_damage(&file);
}

/// Every decoded point within `reach` of an input point: input cells of `reach` in a hash set.
fn assert_near_input(cloud: &PointCloud, decoded: &PointCloud, reach: f64, what: &str) {
    let cell = |p: &[f64; 3]| p.map(|v| (v / reach).floor() as i64);
    let cells: std::collections::HashMap<[i64; 3], Vec<[f64; 3]>> =
        cloud.positions.iter().fold(Default::default(), |mut m, p| {
            m.entry(cell(p)).or_default().push(*p);
            m
        });
    for q in &decoded.positions {
        let c = cell(q);
        let near = (0..27).any(|k| {
            let n = [c[0] + k % 3 - 1, c[1] + k / 3 % 3 - 1, c[2] + k / 9 - 1];
            cells.get(&n).is_some_and(|ps| {
                ps.iter().any(|p| (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f64>() <= reach * reach)
            })
        });
        assert!(near, "{what}: {q:?} is no input point's");
    }
}

#[test]
fn merged_duplicates_in_scan_order_decode_to_about_the_inputs_count() {
    // Spec §10.3 (1.18): each run of consecutive points in one spherical cell coded once, and a
    // density table by range that the decoder restores the input's density from.
    let cloud = sweep();
    let step = 0.05;
    let merged = EncodeOptions { step, merge_duplicates: true, chunk_points: 4096, ..Default::default() };
    let file = encode(&cloud, &merged).unwrap();
    let parsed = container::parse(&file, &Budget::new(Limits::default())).unwrap();
    assert!(parsed.header.is_scan());
    assert_eq!(parsed.header.version_minor, container::SCAN_DENSITY_MINOR);
    let density = parsed.density.as_ref().unwrap();
    assert!(density.counts.iter().any(|&c| c > 1), "{:?}", density.counts);
    let coded = parsed.header.point_count as usize;
    assert!(coded < cloud.len() * 9 / 10, "{coded} of {} points coded", cloud.len());
    // Fewer bytes than the unmerged scan-order file.
    let unmerged = encode(&cloud, &EncodeOptions { merge_duplicates: false, ..merged.clone() }).unwrap();
    assert!(
        partition(&unmerged) == PARTITION_SCAN && file.len() < unmerged.len(),
        "{} vs {}",
        file.len(),
        unmerged.len()
    );

    let back = decode(&file, &DecodeOptions::default()).unwrap().cloud;
    let ratio = back.len() as f64 / cloud.len() as f64;
    assert!(back.len() > coded && (0.85..=1.15).contains(&ratio), "{} decoded of {}", back.len(), cloud.len());
    assert_eq!(back.intensity.as_ref().map(Vec::len), Some(back.len()));
    // Each point (and copy) within its cell moved by the ring filter: 2 × 0.87 step of an input point.
    assert_near_input(&cloud, &back, 2.0 * step * 0.87 + 1e-6, "merged");
    // Without refinement the table is ignored: the coded points only.
    let plain = decode(&file, &DecodeOptions { skip_refinement: true, ..Default::default() }).unwrap().cloud;
    assert_eq!(plain.len(), coded);
    assert_near_input(&cloud, &plain, step * 0.87 + 1e-6, "unrefined");
    // Without the density table: the same chunks, one point each.
    let sparse = encode(&cloud, &EncodeOptions { density: false, ..merged.clone() }).unwrap();
    assert!(container::parse(&sparse, &Budget::new(Limits::default())).unwrap().density.is_none());
    assert_eq!(decode(&sparse, &DecodeOptions::default()).unwrap().cloud.len(), coded);

    // The same bytes and points on any number of threads.
    let three = encode(&cloud, &EncodeOptions { threads: 3, ..merged.clone() }).unwrap();
    let one = encode(&cloud, &EncodeOptions { threads: 1, ..merged.clone() }).unwrap();
    assert!(file == three && file == one);
    let a = decode(&file, &DecodeOptions { threads: 1, ..Default::default() }).unwrap().cloud;
    assert!(a == back);

    // A limit on points below what the table adds is an error, not a partial cloud.
    let limits = Limits { max_points: (coded + back.len()) as u64 / 2, ..Limits::default() };
    let e = decode(&file, &DecodeOptions { limits, ..Default::default() }).unwrap_err();
    assert!(e.to_string().contains("density table"), "{e}");
}

#[test]
fn a_merged_scan_file_survives_truncation_and_flipped_bytes() {
    let part = PointCloud {
        positions: sweep().positions[..6000].to_vec(),
        intensity: sweep().intensity.map(|v| v[..6000].to_vec()),
        ..Default::default()
    };
    let opts = EncodeOptions { step: 0.05, merge_duplicates: true, chunk_points: 2048, ..Default::default() };
    let file = encode(&part, &opts).unwrap();
    let parsed = container::parse(&file, &Budget::new(Limits::default())).unwrap();
    assert!(parsed.header.is_scan() && parsed.density.is_some());
    assert_survives_damage(&file);
}
