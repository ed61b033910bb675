//! The refinement filter (spec §10.1) end to end on a real sweep: the encoder names it when it
//! helps, decoding moves each direct point by at most half a cell and brings the cloud closer to
//! the input, a filter the decoder does not know is ignored, and the bytes do not depend on the
//! thread count.
#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

use pct::codec::{decode, encode, DecodeOptions, EncodeOptions};
use pct::container::{self, TAG_REFINE};
use pct::formats::{read, Format};
use pct::metrics::distortion;
use pct::{Budget, Limits, PointCloud};

fn sample() -> PointCloud {
    let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/testdata/ouster-os0-32.bin")).unwrap();
    read(&bytes, Format::Kitti, &Budget::new(Limits::default())).unwrap()
}

fn opts(step: f64, merge: bool, refine: bool) -> EncodeOptions {
    EncodeOptions { step, merge_duplicates: merge, refine, chunk_points: 8192, ..Default::default() }
}

#[test]
fn refinement_moves_points_within_their_cells_and_closer_to_the_input() {
    let cloud = sample();
    for (step, merge) in [(0.1, false), (0.2, true), (0.4, false)] {
        let refined = encode(&cloud, &opts(step, merge, true)).unwrap();
        let plain = encode(&cloud, &opts(step, merge, false)).unwrap();
        let budget = Budget::new(Limits::default());
        assert_eq!(container::parse(&refined, &budget).unwrap().refine, Some(1), "step {step}");
        assert_eq!(container::parse(&plain, &budget).unwrap().refine, None);
        // The filter costs 33 bytes (its section) and nothing in the chunks.
        assert_eq!(refined.len(), plain.len() + 33, "step {step}");
        let (r, p) =
            (decode(&refined, &DecodeOptions::default()).unwrap(), decode(&plain, &DecodeOptions::default()).unwrap());
        assert_eq!(r.header.version_minor, 2);
        assert_eq!(p.header.version_minor, 1, "a file without rfin is a 1.1 file");
        assert_eq!(r.cloud.len(), p.cloud.len());
        let mut moved = 0;
        for (a, b) in r.cloud.positions.iter().zip(&p.cloud.positions) {
            assert!((0..3).all(|k| (a[k] - b[k]).abs() <= step / 2.0 + 1e-9), "{a:?} vs centre {b:?}");
            moved += (a != b) as usize;
        }
        assert!(moved * 2 > r.cloud.len(), "step {step}: only {moved} points moved");
        let (dr, dp) =
            (distortion(&cloud.positions, &r.cloud.positions), distortion(&cloud.positions, &p.cloud.positions));
        // Measured on this sweep: x 0.88 at 10 cm, x 0.84 merged at 20 cm, x 0.94 at 40 cm.
        assert!(dr.d1_mse() < 0.96 * dp.d1_mse(), "step {step}: refined {dr:?}, centres {dp:?}");
    }
}

#[test]
fn an_unknown_filter_is_ignored() {
    let cloud = sample();
    let refined = encode(&cloud, &opts(0.2, false, true)).unwrap();
    let plain = decode(&encode(&cloud, &opts(0.2, false, false)).unwrap(), &DecodeOptions::default()).unwrap();
    // The rfin section follows the header (no LASM here); name filter 200 and fix its CRCs.
    let at = container::raw::FILE_HEADER_SIZE;
    assert_eq!(refined[at..at + 4], TAG_REFINE);
    let mut future = refined.clone();
    future[at + 32] = 200;
    let crc = crc32fast::hash(&future[at + 32..at + 33]);
    future[at + 24..at + 28].copy_from_slice(&crc.to_le_bytes());
    let crc = crc32fast::hash(&future[at..at + 28]);
    future[at + 28..at + 32].copy_from_slice(&crc.to_le_bytes());
    let d = decode(&future, &DecodeOptions::default()).unwrap();
    assert_eq!(d.cloud.positions, plain.cloud.positions, "points at their cells' centres");
}

#[test]
fn refined_files_do_not_depend_on_threads() {
    let cloud = sample();
    let one = encode(&cloud, &EncodeOptions { threads: 1, chunk_points: 2000, ..opts(0.1, false, true) }).unwrap();
    let two = encode(&cloud, &EncodeOptions { threads: 2, chunk_points: 2000, ..opts(0.1, false, true) }).unwrap();
    assert!(one == two);
    let d1 = decode(&one, &DecodeOptions { threads: 1, ..Default::default() }).unwrap();
    let d2 = decode(&one, &DecodeOptions { threads: 2, ..Default::default() }).unwrap();
    assert_eq!(d1.cloud.positions, d2.cloud.positions);
}
