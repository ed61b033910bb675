//! Region queries (spec §6.1): decoding a box gives exactly the points a whole decoding has in it,
//! with their attributes, and skips the chunks that cannot hold any.
#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

use pct::codec::region::Region;
use pct::codec::{decode, encode, DecodeOptions, Decoded, EncodeOptions};
use pct::formats::{read, Format};
use pct::{Budget, Limits, PointCloud};
use std::sync::Arc;

fn fixture(path: &str, format: Format) -> PointCloud {
    let bytes = std::fs::read(format!("{}/testdata/{path}", env!("CARGO_MANIFEST_DIR"))).unwrap();
    read(&bytes, format, &Budget::new(Limits::default())).unwrap()
}

/// The points of `whole` in `r`, with their values, in decoding order.
fn filtered(whole: &PointCloud, r: &Region) -> PointCloud {
    let keep: Vec<usize> = (0..whole.len()).filter(|&i| r.contains(&whole.positions[i])).collect();
    fn pick<T: Copy>(v: &Option<Vec<T>>, keep: &[usize]) -> Option<Vec<T>> {
        v.as_ref().map(|v| keep.iter().map(|&i| v[i]).collect())
    }
    PointCloud {
        positions: keep.iter().map(|&i| whole.positions[i]).collect(),
        intensity: pick(&whole.intensity, &keep),
        classification: pick(&whole.classification, &keep),
        returns: pick(&whole.returns, &keep),
        flags: pick(&whole.flags, &keep),
        colour: pick(&whole.colour, &keep),
        las: whole.las.clone(),
        las_fields: whole.las_fields.clone().map(|mut f| {
            let mut mask = vec![false; whole.len()];
            keep.iter().for_each(|&i| mask[i] = true);
            f.retain(&mask);
            f
        }),
    }
}

fn decode_region(file: &[u8], r: Region, threads: usize) -> Decoded {
    decode(file, &DecodeOptions { region: Some(r), threads, ..Default::default() }).unwrap()
}

/// Boxes over `whole`'s bounds: seeded random ones of every size, 2D ones, ones whose faces lie on
/// voxel faces (where a chunk's box ends), the whole bounds and one beside them.
fn regions(whole: &PointCloud, voxel: [f64; 3], origin: [f64; 3]) -> Vec<Region> {
    let (lo, hi) = whole.bounds().unwrap();
    let mut seed = 11u64;
    let mut rnd = || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut out = Vec::new();
    for k in 0..24 {
        let frac = [0.02, 0.1, 0.3, 0.7][k % 4];
        let mut min = [0.0; 3];
        let mut max = [0.0; 3];
        for a in 0..3 {
            let side = (hi[a] - lo[a]) * frac;
            min[a] = lo[a] + rnd() * (hi[a] - lo[a] - side);
            max[a] = min[a] + side;
        }
        if k % 3 == 0 {
            (min[2], max[2]) = (f64::NEG_INFINITY, f64::INFINITY);
        }
        out.push(Region::new(min, max).unwrap());
    }
    for k in 1..4 {
        // A voxel face: the points refined across it belong to the chunks on both sides.
        let x = origin[0] + ((lo[0] - origin[0]) / voxel[0]).floor() * voxel[0] + k as f64 * voxel[0];
        out.push(Region::new([x, lo[1], lo[2]], [x + voxel[0], hi[1], hi[2]]).unwrap());
        out.push(Region::new([lo[0], lo[1], lo[2]], [x, hi[1], hi[2]]).unwrap());
    }
    out.push(Region::new(lo, hi).unwrap());
    // Beside the bounds, past the last voxel and the refinement's margin.
    let x = hi[0] + 2.0 * voxel[0];
    out.push(Region::new([x, lo[1], lo[2]], [x + 1.0, hi[1], hi[2]]).unwrap());
    out
}

/// Checks every region of `regions` on `file` against the whole decoding; returns the fewest chunks
/// a region decoded, and how many regions held points but decoded fewer than all chunks.
fn check_file(file: &[u8], what: &str) -> (usize, usize) {
    let whole = decode(file, &DecodeOptions::default()).unwrap();
    let h = &whole.header;
    let voxel: [f64; 3] = std::array::from_fn(|a| f64::from(h.voxel_cells[a]) * h.step);
    let mut fewest = usize::MAX;
    let mut nonempty = 0;
    let mut skipping = 0;
    for (k, r) in regions(&whole.cloud, voxel, h.origin).into_iter().enumerate() {
        let part = decode_region(file, r, 1 + k % 2);
        let want = filtered(&whole.cloud, &r);
        assert_eq!(part.cloud.len(), want.len(), "{what}, region {k} {r:?}");
        assert!(part.cloud == want, "{what}, region {k} {r:?}: the points or their values differ");
        assert_eq!(part.header, whole.header);
        assert!(part.chunks_decoded <= whole.chunks_decoded);
        fewest = fewest.min(part.chunks_decoded);
        nonempty += !want.is_empty() as usize;
        skipping += (!want.is_empty() && part.chunks_decoded < whole.chunks_decoded) as usize;
    }
    assert!(nonempty >= 15, "{what}: only {nonempty} regions held points");
    (fewest, skipping)
}

#[test]
fn a_region_decodes_what_the_whole_file_has_there() {
    let sweep = fixture("ouster-os0-32.bin", Format::Kitti);
    for (step, merge) in [(0.01, false), (0.05, false), (0.2, false), (0.2, true), (0.4, true)] {
        let voxel_size = Some([1.2, 1.2, 1.2]);
        let opts = EncodeOptions {
            step,
            merge_duplicates: merge,
            voxel_size,
            chunk_points: if merge { 256 } else { 1024 },
            ..Default::default()
        };
        let file = encode(&sweep, &opts).unwrap();
        let chunks = decode(&file, &DecodeOptions::default()).unwrap().header.chunk_count as usize;
        let (fewest, skipping) = check_file(&file, &format!("sweep at {step} m, merged {merge}"));
        assert!(chunks >= 4, "{chunks} chunks");
        assert_eq!(fewest, 0, "the region beside the bounds decodes no chunk");
        assert!(skipping >= 8, "at {step} m only {skipping} regions skipped chunks");
    }
}

#[test]
fn a_region_of_a_scan_order_file_decodes_what_the_whole_file_has_there() {
    // Spec §8.10: chunks of consecutive sensor points, each indexed with the box of its decoded
    // points' cells; a decoded point may lie up to 0.87 step outside the grid's bounds.
    let sweep = fixture("ouster-os0-32.bin", Format::Kitti);
    let opts = EncodeOptions { step: 0.01, refine: None, chunk_points: 1024, ..Default::default() };
    let file = encode(&sweep, &opts).unwrap();
    let whole = decode(&file, &DecodeOptions::default()).unwrap();
    assert_eq!(whole.header.partition, pct::container::PARTITION_SCAN);
    let (fewest, _) = check_file(&file, "scan order");
    assert_eq!(fewest, 0, "the region beside the bounds decodes no chunk");
    // Merged duplicates in scan order (spec §10.3, 1.18): each point's copies where it is.
    let merged = EncodeOptions { step: 0.05, merge_duplicates: true, chunk_points: 4096, ..Default::default() };
    let file = encode(&sweep, &merged).unwrap();
    let whole = decode(&file, &DecodeOptions::default()).unwrap();
    assert!(whole.header.is_scan() && whole.cloud.len() as u64 > whole.header.point_count);
    let (fewest, _) = check_file(&file, "merged scan order");
    assert_eq!(fewest, 0, "the region beside the bounds decodes no chunk");
}

#[test]
fn a_region_of_a_las_tile_keeps_classes_returns_and_flags() {
    let tile = fixture("las/1.2-with-color.las", Format::Las);
    assert!(tile.classification.is_some() && tile.returns.is_some());
    let opts = EncodeOptions { step: 0.01, chunk_points: 128, ..Default::default() };
    let file = encode(&tile, &opts).unwrap();
    check_file(&file, "LAS tile");
    // A small square decodes fewer chunks than the file has.
    let whole = decode(&file, &DecodeOptions::default()).unwrap();
    let (lo, hi) = whole.cloud.bounds().unwrap();
    let r = Region::new(lo, [lo[0] + (hi[0] - lo[0]) / 4.0, lo[1] + (hi[1] - lo[1]) / 4.0, hi[2]]).unwrap();
    let part = decode_region(&file, r, 0);
    assert!(!part.cloud.is_empty());
    assert!(
        part.chunks_decoded < whole.chunks_decoded / 2,
        "{} of {} chunks",
        part.chunks_decoded,
        whole.chunks_decoded
    );
    assert!(part.cloud.las.is_some(), "the LAS metadata comes with the region");
}

#[test]
fn a_file_with_learned_voxels_decodes_every_chunk_for_a_region() {
    // A learned piece's points are not bounded by its voxel (spec §8.5.2), so every chunk may
    // hold some of a region's.
    let sweep = fixture("ouster-os0-32.bin", Format::Kitti);
    let model = Arc::new(pct::learned::embedded_for_code_len(9).unwrap().load().unwrap());
    let opts =
        EncodeOptions { step: 0.3, learned: Some(model), rd_lambda: 2.0, chunk_points: 4096, ..Default::default() };
    let file = encode(&sweep, &opts).unwrap();
    let whole = decode(&file, &DecodeOptions::default()).unwrap();
    assert!(whole.modes[1] > 0, "some voxels are learned");
    check_file(&file, "learned");
    let (lo, _) = whole.cloud.bounds().unwrap();
    let part = decode_region(&file, Region::new(lo, [lo[0] + 1.0, lo[1] + 1.0, lo[2] + 1.0]).unwrap(), 0);
    assert_eq!(part.chunks_decoded, whole.chunks_decoded);
}

#[test]
fn a_region_is_charged_only_for_the_chunks_it_decodes() {
    let sweep = fixture("ouster-os0-32.bin", Format::Kitti);
    let opts =
        EncodeOptions { step: 0.01, voxel_size: Some([1.2, 1.2, 1.2]), chunk_points: 1024, ..Default::default() };
    let file = encode(&sweep, &opts).unwrap();
    let whole = decode(&file, &DecodeOptions::default()).unwrap();
    let (lo, hi) = whole.cloud.bounds().unwrap();
    let small = Region::new(lo, [lo[0] + (hi[0] - lo[0]) / 4.0, lo[1] + (hi[1] - lo[1]) / 4.0, hi[2]]).unwrap();
    let with = |max_alloc_bytes: u64, region: Option<Region>| {
        let limits = Limits { max_alloc_bytes, ..Limits::default() };
        decode(&file, &DecodeOptions { limits, region, threads: 1, ..Default::default() })
    };
    // The least allocation budget the whole file decodes in (decoding is monotone in it).
    let (mut fails, mut fits) = (0u64, 1u64 << 30);
    while fits - fails > 1 {
        let mid = (fails + fits) / 2;
        if with(mid, None).is_ok() {
            fits = mid;
        } else {
            fails = mid;
        }
    }
    let err = with(fails, None).unwrap_err();
    assert!(err.to_string().contains("limit"), "{err}");
    let part = with(fails, Some(small)).unwrap();
    assert!(!part.cloud.is_empty() && part.chunks_decoded * 2 < whole.chunks_decoded, "{}", part.chunks_decoded);
}
