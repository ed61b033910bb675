//! Scan order (spec §8.10, partition 1): a sweep's points in its sensor's order, in spherical
//! coordinates about the sensor.
#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

use pct::codec::{decode, encode, DecodeOptions, EncodeOptions};
use pct::container::{self, PARTITION_GRID, PARTITION_SCAN};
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
        assert_eq!(file.header.version_minor, 7);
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
    // At 5 cm the refined grid file has the lower error and scan order the fewer bits (13 %):
    // with no weight on rate the grid wins, by default scan order.
    grid(&EncodeOptions { step: 0.05, rd_lambda: 0.0, ..Default::default() }, &cloud, "refined, no weight on rate");
    let refined = EncodeOptions { step: 0.05, ..Default::default() };
    assert_eq!(partition(&encode(&cloud, &refined).unwrap()), PARTITION_SCAN);
    grid(&EncodeOptions { merge_duplicates: true, ..opts(0.05) }, &cloud, "merged");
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
    let e = edited_scan_file(|b| b[36] = 2).unwrap_err().to_string();
    assert!(e.contains("unknown partition kind 2"), "{e}");
    // Scan order carries intensity only.
    let e = edited_scan_file(|b| b[37] |= 8).unwrap_err().to_string();
    assert!(e.contains("attributes") && e.contains("intensity only"), "{e}");
    let e = edited_scan_file(|b| b[152] = 1).unwrap_err().to_string();
    assert!(e.contains("model_hash"), "{e}");
}
