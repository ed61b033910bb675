//! Ring filter 1 (spec §10.5, format 1.13): scan-order points moved within their cells from their
//! ring neighbours, for no bits; `--no-learned` (`EncodeOptions::trained`) turns it off.
#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

use pct::codec::region::Region;
use pct::codec::scan::ring_filter::FILTER_RING_1;
use pct::codec::{decode, encode, DecodeOptions, EncodeOptions};
use pct::container::{self, version::features_allowed, PARTITION_SCAN, PARTITION_SCAN_SENSOR_ORDER};
use pct::formats::{read, Format};
use pct::metrics::{distortion, KITTI_PSNR_PEAK};
use pct::{Budget, Limits, PointCloud};

fn sweep() -> PointCloud {
    let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/testdata/ouster-os0-32.bin")).unwrap();
    read(&bytes, Format::Kitti, &Budget::new(Limits::default())).unwrap()
}

/// The file's version, partition and `rfin` byte.
fn header(file: &[u8]) -> (u16, u8, Option<u8>) {
    let c = container::parse(file, &Budget::new(Limits::default())).unwrap();
    (c.header.version_minor, c.header.partition, c.refine)
}

fn positions(file: &[u8], opts: &DecodeOptions) -> Vec<[f64; 3]> {
    decode(file, opts).unwrap().cloud.positions
}

fn d1(cloud: &PointCloud, decoded: &[[f64; 3]]) -> f64 {
    distortion(&cloud.positions, decoded).d1_psnr(KITTI_PSNR_PEAK)
}

fn no_learned(step: f64) -> EncodeOptions {
    EncodeOptions { step, trained: false, ..Default::default() }
}

/// Checks a sweep at `step`: the default file names the filter and gains at least `gain` dB of
/// D1 over the `--no-learned` file for at most 40 more bytes (the `rfin` section and the chunks'
/// layout symbols); unfiltered, it decodes to that file's points; each point stays within its
/// spherical cell (0.87 step of where §10.4 puts it). `sensor_order`: the sweep is coded in its
/// sensor's order (partition 3, a 1.15 file) rather than the input's.
fn assert_gains(cloud: &PointCloud, step: f64, gain: f64, sensor_order: bool) {
    let options = EncodeOptions { step, scan_sensor_order: sensor_order, ..Default::default() };
    let file = encode(cloud, &options).unwrap();
    let plain = encode(cloud, &EncodeOptions { trained: false, ..options }).unwrap();
    let (version, partition) = match sensor_order {
        true => (container::SCAN_SENSOR_ORDER_MINOR, PARTITION_SCAN_SENSOR_ORDER),
        false => (container::SCAN_REFINEMENT_MINOR, PARTITION_SCAN),
    };
    assert_eq!(header(&file), (version, partition, Some(FILTER_RING_1)), "{step}");
    let (v, plain_partition, refine) = header(&plain);
    assert!(plain_partition == partition && refine.is_none(), "{step}");
    assert!(sensor_order || v < container::SCAN_REFINEMENT_MINOR, "{step}");
    assert!(file.len() <= plain.len() + 40, "{step}: {} vs {} bytes", file.len(), plain.len());
    let moved = positions(&file, &DecodeOptions::default());
    let unmoved = positions(&file, &DecodeOptions { skip_refinement: true, ..Default::default() });
    assert_eq!(unmoved, positions(&plain, &DecodeOptions::default()), "{step}");
    for (m, u) in moved.iter().zip(&unmoved) {
        let d = (0..3).map(|a| (m[a] - u[a]).powi(2)).sum::<f64>().sqrt();
        assert!(d <= 0.87 * step, "{step}: {m:?} moved {d} from {u:?}");
    }
    let (with, without) = (d1(cloud, &moved), d1(cloud, &unmoved));
    assert!(with >= without + gain, "{step}: D1 {with:.3} vs {without:.3} dB");
}

#[test]
fn the_filter_gains_d1_for_no_bits_on_a_ring_major_sweep() {
    // Measured on this sweep: +1.12 dB at 1 cm (23 534 bytes against 23 501), +2.14 dB at 5 cm.
    let cloud = sweep();
    assert_gains(&cloud, 0.01, 0.8, false);
    assert_gains(&cloud, 0.05, 1.5, false);
}

#[test]
fn the_filter_follows_the_beams_of_a_column_major_sweep() {
    // The sweep's rings (told apart where the azimuth wraps) written shot after shot: the k-th
    // point of every ring, then the (k + 1)-th, with every 10th point left out, so that the
    // encoder takes the beam layout (spec §8.10.1) and rings are its beams. Measured +0.74 dB.
    let cloud = sweep();
    let mut rings: Vec<Vec<usize>> = vec![Vec::new()];
    for i in 0..cloud.len() {
        let wraps = i > 0
            && (cloud.positions[i][1].atan2(cloud.positions[i][0])
                - cloud.positions[i - 1][1].atan2(cloud.positions[i - 1][0]))
            .abs()
                > std::f64::consts::PI;
        if wraps {
            rings.push(Vec::new());
        }
        rings.last_mut().unwrap().push(i);
    }
    let longest = rings.iter().map(Vec::len).max().unwrap();
    let order: Vec<usize> = (0..longest)
        .flat_map(|k| rings.iter().filter_map(move |r| r.get(k).copied()))
        .enumerate()
        .filter(|(j, _)| j % 10 != 3)
        .map(|(_, i)| i)
        .collect();
    let shuffled = PointCloud { positions: order.iter().map(|&i| cloud.positions[i]).collect(), ..Default::default() };
    // In the input's order (`scan_sensor_order: false`), and in the sensor's (spec §8.10.3), where
    // rings are the beams of the sensor's order's chunks.
    assert_gains(&shuffled, 0.01, 0.5, false);
    let input_order = EncodeOptions { scan_sensor_order: false, ..no_learned(0.01) };
    let plain = encode(&shuffled, &input_order).unwrap();
    assert_eq!(header(&plain).0, container::SCAN_LAYOUTS_MINOR, "the beam layout");
    assert_gains(&shuffled, 0.01, 0.5, true);
}

#[test]
fn no_learned_no_refine_and_older_versions_write_the_unfiltered_file() {
    let cloud = sweep();
    let plain = encode(&cloud, &no_learned(0.01)).unwrap();
    let (version, partition, refine) = header(&plain);
    // The lag layout (1.7), or the shot layout (1.12) where that is smaller.
    assert!([7, container::SCAN_SHOTS_MINOR].contains(&version) && partition == PARTITION_SCAN && refine.is_none());
    let without = EncodeOptions { scan_refine: false, ..Default::default() };
    assert_eq!(encode(&cloud, &without).unwrap(), plain, "scan_refine off");
    let older = EncodeOptions::default().within(features_allowed(container::SCAN_REFINEMENT_MINOR - 1));
    assert_eq!(encode(&cloud, &older).unwrap(), plain, "--max-version 1.12");
    let no_refine = encode(&cloud, &EncodeOptions { refine: None, ..Default::default() }).unwrap();
    assert_eq!(header(&no_refine).2, None, "--no-refine");
}

#[test]
fn filtered_files_do_not_depend_on_the_thread_count_and_regions_match() {
    let cloud = sweep();
    let opts = |threads| EncodeOptions { step: 0.05, chunk_points: 4000, threads, ..Default::default() };
    let file = encode(&cloud, &opts(1)).unwrap();
    assert_eq!(file, encode(&cloud, &opts(3)).unwrap());
    assert_eq!(header(&file).2, Some(FILTER_RING_1));
    let whole = positions(&file, &DecodeOptions { threads: 1, ..Default::default() });
    assert_eq!(whole, positions(&file, &DecodeOptions { threads: 3, ..Default::default() }));
    // A box about a corner of the sweep: exactly the whole decoding's points in it, from fewer chunks.
    let region = Region::new([-3.0, -3.0, -5.0], [4.0, 2.0, 5.0]).unwrap();
    let part = decode(&file, &DecodeOptions { region: Some(region), ..Default::default() }).unwrap();
    let inside: Vec<[f64; 3]> = whole.iter().copied().filter(|p| region.contains(p)).collect();
    assert!(!inside.is_empty());
    assert_eq!(part.cloud.positions, inside);
}
