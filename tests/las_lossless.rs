//! LAS files come back exact: read and written back by `pct::formats`, every point record is the
//! source's byte for byte, and the header and VLRs are the source's, as the `las` crate (a reader
//! that is not ours) sees them, `lasinfo`-style.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

use pct::formats::{read, write, Format, WriteOptions};
use pct::{Budget, Limits, PointCloud};
use std::io::{Cursor, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// The real LAS and LAZ files this test can find: the fixtures in `testdata/` and, where
/// `../shared/data` (or `$PCT_SHARED_DATA`) is on this machine, the shared fixtures and tiles.
fn sources() -> Vec<(String, Vec<u8>)> {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files: Vec<(String, Vec<u8>)> = ["1.2-with-color.las", "fullwave.laz"]
        .iter()
        .map(|n| (n.to_string(), std::fs::read(here.join("testdata/las").join(n)).unwrap()))
        .collect();
    let root = std::env::var_os("PCT_SHARED_DATA").map(PathBuf::from).unwrap_or_else(|| here.join("../shared/data"));
    for name in ["las/fixtures/las14_pdrf6.laz", "las/fixtures/dbh.laz", "las/train/bcts_1.laz"] {
        match std::fs::read(root.join(name)) {
            Ok(b) => files.push((name.to_string(), b)),
            Err(e) => eprintln!("note: skipping shared-data check of {name}: {e}"),
        }
    }
    files
}

/// What `lasinfo` shows of a file, through the `las` crate: the header fields, the VLRs and EVLRs
/// (less the LASzip VLR, which belongs to the compression), and every point record's bytes.
#[derive(Debug, PartialEq)]
struct LasView {
    header: String,
    vlrs: Vec<las::Vlr>,
    evlrs: Vec<las::Vlr>,
    records: Vec<Vec<u8>>,
}

/// The same header, VLRs, EVLRs and records, naming the first record that differs.
fn assert_same(got: &LasView, want: &LasView, what: &str) {
    assert_eq!(got.header, want.header, "{what}");
    assert_eq!(got.vlrs, want.vlrs, "{what}");
    assert_eq!(got.evlrs, want.evlrs, "{what}");
    assert_eq!(got.records.len(), want.records.len(), "{what}");
    if let Some(k) = (0..got.records.len()).find(|&k| got.records[k] != want.records[k]) {
        panic!("{what}: record {k} is {:?}, was {:?}", got.records[k], want.records[k]);
    }
}

fn las_view(bytes: &[u8]) -> LasView {
    let mut reader = las::Reader::new(Cursor::new(bytes.to_vec())).unwrap();
    let h = reader.header().clone();
    let mut format = *h.point_format();
    format.is_compressed = false;
    let by_return: Vec<Option<u64>> = (1..=15).map(|r| h.number_of_points_by_return(r)).collect();
    let header = format!(
        "version {} format {format:?} transforms {:?} bounds {:?} points {} by return {by_return:?} date {:?} \
         guid {:?} system {:?} software {:?} source id {} gps time {:?} synthetic {} wkt {}",
        h.version(),
        h.transforms(),
        h.bounds(),
        h.number_of_points(),
        h.date(),
        h.guid(),
        h.system_identifier(),
        h.generating_software(),
        h.file_source_id(),
        h.gps_time_type(),
        h.has_synthetic_return_numbers(),
        h.has_wkt_crs(),
    );
    let laszip = |v: &&las::Vlr| !(v.user_id == "laszip encoded" && v.record_id == 22204);
    let vlrs = h.vlrs().iter().filter(laszip).cloned().collect();
    let evlrs = h.evlrs().to_vec();
    let points = reader.read_points(h.number_of_points()).unwrap();
    let records = points.raw_bytes().chunks_exact(points.record_len()).map(<[u8]>::to_vec).collect();
    LasView { header, vlrs, evlrs, records }
}

fn budget() -> Budget {
    Budget::new(Limits::default())
}

fn written(cloud: &PointCloud, format: Format) -> Vec<u8> {
    let mut file = tempfile::tempfile().unwrap();
    write(cloud, format, WriteOptions::default(), file.try_clone().unwrap()).unwrap();
    let mut bytes = Vec::new();
    file.seek(SeekFrom::Start(0)).and_then(|_| file.read_to_end(&mut bytes)).unwrap();
    bytes
}

#[test]
fn las_files_rewrite_exactly() {
    for (name, bytes) in sources() {
        let source = read(&bytes, Format::Laz, &budget()).unwrap();
        let want = las_view(&bytes);
        for format in [Format::Las, Format::Laz] {
            let out = written(&source, format);
            let got = las_view(&out);
            assert_same(&got, &want, &format!("{name} as {format:?}"));
            // And our reader reads back what it read.
            let back = read(&out, format, &budget()).unwrap();
            assert_eq!(back.las_fields, source.las_fields, "{name} as {format:?}");
        }
    }
}

/// A LAS 1.2 file with a point that is return 6 of 6 (LAS 1.2 names five returns, its three bits
/// hold seven): written back as it was, in LAS and LAZ, where the `las` crate's writer refused it.
#[test]
fn return_six_in_las_1_2_is_written_as_the_source_had_it() {
    let bytes = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/las/1.2-with-color.las")).unwrap();
    let mut cloud = read(&bytes, Format::Las, &budget()).unwrap();
    assert_eq!(cloud.las.as_ref().unwrap().version, (1, 2));
    cloud.returns.as_mut().unwrap()[7] = [6, 6];
    cloud.returns.as_mut().unwrap()[8] = [7, 7];
    for format in [Format::Las, Format::Laz] {
        let out = written(&cloud, format);
        let back = read(&out, format, &budget()).unwrap();
        assert_eq!(back.returns, cloud.returns, "{format:?}");
        let view = las_view(&out);
        assert_eq!(view.records[7][14] & 0x3f, 6 | 6 << 3, "{format:?}");
    }
    // A return the three bits cannot hold is an error naming the point, the field and the value.
    cloud.returns.as_mut().unwrap()[9] = [8, 8];
    let e = write(&cloud, Format::Las, WriteOptions::default(), Cursor::new(Vec::new())).unwrap_err().to_string();
    assert!(e.contains("point 9: return 8 of 8 does not fit LAS point format 3"), "{e}");
}

/// The grid step that keeps a LAS cloud exact: its finest scale.
fn own_scale(cloud: &PointCloud) -> f64 {
    cloud.las.as_ref().unwrap().finest_scale()
}

/// Encodes `cloud` with default options and its LAS fields at its own scale (the records layout,
/// spec §8.12), and decodes it.
fn through_pct(cloud: &PointCloud) -> (PointCloud, usize) {
    through_layout(cloud, None)
}

/// The same with `keep_order` (`Some(false)`: the grid, its chunks in acquisition order, 1.11).
fn through_layout(cloud: &PointCloud, keep_order: Option<bool>) -> (PointCloud, usize) {
    let opts = pct::codec::EncodeOptions { step: own_scale(cloud), las_fields: true, keep_order, ..Default::default() };
    let bytes = pct::codec::encode(cloud, &opts).unwrap();
    let back = pct::codec::decode(&bytes, &pct::codec::DecodeOptions::default()).unwrap().cloud;
    (back, bytes.len())
}

/// The records of a LAS view as a sorted list (the decoded file's points come in chunk order).
fn sorted(mut v: LasView) -> LasView {
    v.records.sort_unstable();
    v
}

/// By default (the records layout) every tile comes back record for record in its own order; on
/// the grid (1.11) as the same records, in chunk order.
#[test]
fn las_files_come_back_exact_through_pct() {
    for (name, bytes) in sources() {
        let source = read(&bytes, Format::Laz, &budget()).unwrap();
        let (back, size) = through_pct(&source);
        let want = las_view(&bytes);
        for format in [Format::Las, Format::Laz] {
            assert_same(&las_view(&written(&back, format)), &want, &format!("{name} as {format:?}"));
        }
        let (grid, grid_size) = through_layout(&source, Some(false));
        let got = sorted(las_view(&written(&grid, Format::Las)));
        assert_same(&got, &sorted(las_view(&bytes)), &format!("{name} on the grid, sorted"));
        eprintln!("{name}: {} bytes as LAZ, {size} as .pct ({grid_size} on the grid)", bytes.len());
    }
}

/// The records layout (spec §8.12): version 1.16 (its lean models, §8.12.1), partition 2, the
/// same bytes on any number of threads, and smaller than the grid on the airborne tile; 1.14's
/// models where 1.15 is the newest allowed, and both decode exactly; `keep_order` keeps any cloud's order
/// (positions on their cells, intensities exact).
#[test]
fn the_records_layout_keeps_the_source_order() {
    let cloud = of_format(3, 0);
    let opts = |threads| pct::codec::EncodeOptions {
        step: own_scale(&cloud),
        las_fields: true,
        chunk_points: 300,
        threads,
        ..Default::default()
    };
    let one = pct::codec::encode(&cloud, &opts(1)).unwrap();
    assert_eq!(one, pct::codec::encode(&cloud, &opts(2)).unwrap(), "bytes independent of threads");
    let d = pct::codec::decode(&one, &pct::codec::DecodeOptions::default()).unwrap();
    assert_eq!(
        (d.header.version_minor, d.header.partition, d.header.chunk_count),
        (pct::container::RECORDS_LEAN_MINOR, 2, 4)
    );
    assert_eq!(las_view(&written(&d.cloud, Format::Las)), las_view(&written(&cloud, Format::Las)));
    let before = pct::codec::encode(&cloud, &opts(1).within(pct::container::version::features_allowed(15))).unwrap();
    assert_ne!(before, one);
    let b = pct::codec::decode(&before, &pct::codec::DecodeOptions::default()).unwrap();
    assert_eq!((b.header.version_minor, b.header.partition), (pct::container::RECORDS_MINOR, 2));
    assert_eq!(las_view(&written(&b.cloud, Format::Las)), las_view(&written(&cloud, Format::Las)));
    // An older version asked for: the grid of 1.11.
    let allowed = pct::container::version::features_allowed(11);
    let old = pct::codec::encode(&cloud, &opts(1).within(allowed)).unwrap();
    assert_eq!(pct::container::parse(&old, &budget()).unwrap().header.partition, 0);
    // Where the tiles are: the airborne tile is smaller in source order than on the grid.
    if let Some((_, bytes)) = sources().into_iter().find(|(name, _)| name == "las/train/bcts_1.laz") {
        let source = read(&bytes, Format::Laz, &budget()).unwrap();
        let (records, grid) = (through_pct(&source).1, through_layout(&source, Some(false)).1);
        assert!((records as f64) < 0.9 * grid as f64, "{records} bytes in source order, {grid} on the grid");
    }
    // Any cloud, with --keep-order: the points in their order, each on its cell, intensities exact.
    let mut sweep = cloud.clone();
    (sweep.las, sweep.las_fields, sweep.returns) = (None, None, None);
    let o = pct::codec::EncodeOptions { step: 0.05, keep_order: Some(true), ..Default::default() };
    let back = pct::codec::decode(&pct::codec::encode(&sweep, &o).unwrap(), &Default::default()).unwrap();
    assert_eq!(back.header.partition, 2);
    assert_eq!(back.cloud.intensity, sweep.intensity);
    assert_eq!(back.cloud.classification, sweep.classification);
    for (p, q) in back.cloud.positions.iter().zip(&sweep.positions) {
        assert!((0..3).all(|a| (p[a] - q[a]).abs() <= 0.025 + 1e-9), "{p:?} for {q:?}");
    }
    let merged = pct::codec::EncodeOptions { merge_duplicates: true, ..o };
    let e = pct::codec::encode(&sweep, &merged).unwrap_err().to_string();
    assert!(e.contains("keep_order") && e.contains("merged duplicates"), "{e}");
}

/// A cloud of point format `point_format` with `extra` extra bytes (described by an Extra Bytes
/// VLR of a u16 and a f32, the rest untyped): the positions, intensities and returns of the
/// `1.2-with-color.las` fixture, and every other field varied over its range.
fn of_format(point_format: u8, extra: usize) -> PointCloud {
    use pct::las_fields::{Layout, Record};
    let bytes = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/las/1.2-with-color.las")).unwrap();
    let mut cloud = read(&bytes, Format::Las, &budget()).unwrap();
    let n = cloud.len();
    let l = Layout::of(point_format).unwrap();
    let mut f = pct::LasFields::new(point_format, extra);
    for i in 0..n {
        let extra_bytes: Vec<u8> = (0..extra).map(|k| (i * 7 + k * 31) as u8).collect();
        f.push(&Record {
            gps_time: (2.5e8 + i as f64 * 1.25e-5).to_bits(),
            scan_angle: if l.extended { (i as i16).wrapping_mul(97) } else { (i % 256) as i16 - 128 },
            user_data: (i * 13) as u8,
            point_source_id: [7, 7, 9, 65535][i % 4],
            scan: (i % if l.extended { 16 } else { 4 }) as u8,
            nir: (i * 61) as u16,
            wave: std::array::from_fn(|k| (i + k) as u8 ^ (k as u8 * 5)),
            extra: &extra_bytes,
        });
    }
    cloud.las_fields = Some(f);
    let meta = cloud.las.as_mut().unwrap();
    meta.point_format = point_format;
    meta.version = (1, 4);
    if extra >= 6 {
        let descriptor = |data_type: u8| {
            let mut d = vec![0u8; 192];
            d[2] = data_type;
            d
        };
        let data = [descriptor(3), descriptor(9)].concat();
        meta.vlrs.push(pct::LasVlr { user_id: "LASF_Spec".into(), record_id: 4, description: "extra".into(), data });
    }
    if point_format < 6 {
        // The fixture's colours and classes fit every format; formats without colour drop it.
        cloud.colour = cloud.colour.filter(|_| [2, 3, 5].contains(&point_format));
    } else {
        cloud.colour = cloud.colour.filter(|_| [7, 8, 10].contains(&point_format));
    }
    cloud
}

#[test]
fn every_point_format_and_extra_bytes_come_back_exact_through_pct() {
    for point_format in 0..=10u8 {
        for extra in [0, 9] {
            let cloud = of_format(point_format, extra);
            let source = written(&cloud, Format::Las);
            let (back, _) = through_pct(&read(&source, Format::Las, &budget()).unwrap());
            for format in [Format::Las, Format::Laz] {
                let got = sorted(las_view(&written(&back, format)));
                let want = sorted(las_view(&source));
                assert_eq!(got, want, "point format {point_format}, {extra} extra bytes, as {format:?}");
            }
        }
    }
}

/// A region query decodes the LAS fields of exactly the points in the region, skipping chunks, in
/// the records layout (chunks of consecutive records, each with its box) as on the grid.
#[test]
fn a_region_keeps_its_points_las_fields() {
    for keep_order in [None, Some(false)] {
        region_keeps_las_fields(keep_order);
    }
}

fn region_keeps_las_fields(keep_order: Option<bool>) {
    let cloud = of_format(10, 9);
    let opts = pct::codec::EncodeOptions {
        step: own_scale(&cloud),
        las_fields: true,
        chunk_points: 200,
        keep_order,
        ..Default::default()
    };
    let bytes = pct::codec::encode(&cloud, &opts).unwrap();
    let whole = pct::codec::decode(&bytes, &pct::codec::DecodeOptions::default()).unwrap();
    let (lo, hi) = whole.cloud.bounds().unwrap();
    let mid: [f64; 3] = std::array::from_fn(|a| (lo[a] + hi[a]) / 2.0);
    let region = pct::codec::region::Region::new([lo[0], lo[1], lo[2]], [mid[0], mid[1], hi[2]]).unwrap();
    let part =
        pct::codec::decode(&bytes, &pct::codec::DecodeOptions { region: Some(region), ..Default::default() }).unwrap();
    let (of, all) = (part.chunks_decoded, whole.chunks_decoded);
    assert!(of < all, "{keep_order:?}: {of} of {all} chunks");
    let keep: Vec<bool> = whole.cloud.positions.iter().map(|p| region.contains(p)).collect();
    let mut want = whole.cloud.las_fields.clone().unwrap();
    want.retain(&keep);
    assert!(!want.is_empty());
    assert_eq!(part.cloud.las_fields, Some(want));
}

/// On the grid, a source in order of GPS time (then return number) comes back in its own order,
/// record for record; one that is not comes back in chunk order (the same records).
#[test]
fn sources_in_gps_time_order_come_back_in_it() {
    let mut ordered = 0;
    for (name, bytes) in sources() {
        let source = read(&bytes, Format::Laz, &budget()).unwrap();
        let fields = source.las_fields.as_ref().unwrap();
        if !pct::codec::las_fields::is_gps_ordered(fields, source.returns.as_deref()) {
            eprintln!("{name}: not in order of GPS time");
            continue;
        }
        ordered += 1;
        let (back, _) = through_layout(&source, Some(false));
        assert_eq!(las_view(&written(&back, Format::Las)), las_view(&bytes), "{name}");
    }
    // A cloud whose GPS times rise point after point comes back in its order; shuffled, it is not
    // in that order any more and comes back as a multiset.
    let mut cloud = of_format(6, 0);
    assert!(pct::codec::las_fields::is_gps_ordered(cloud.las_fields.as_ref().unwrap(), cloud.returns.as_deref()));
    let (back, _) = through_layout(&cloud, Some(false));
    assert_eq!(las_view(&written(&back, Format::Las)), las_view(&written(&cloud, Format::Las)));
    let n = cloud.len();
    cloud.permute(&(0..n).map(|i| i * 7 % n).collect::<Vec<_>>());
    let (back, _) = through_layout(&cloud, Some(false));
    assert_eq!(sorted(las_view(&written(&back, Format::Las))), sorted(las_view(&written(&cloud, Format::Las))));
    eprintln!("{ordered} sources in order of GPS time");
}

/// From 1.11 a chunk's points decode in their acquisition order (spec §8.11.9): a tile of one
/// chunk that is not in order of GPS time comes back record for record in its source order; as 1.8
/// coded it, in chunk order, only as the same multiset.
#[test]
fn a_chunk_decodes_in_acquisition_order() {
    let (_, bytes) = sources().into_iter().find(|(name, _)| name == "fullwave.laz").unwrap();
    let source = read(&bytes, Format::Laz, &budget()).unwrap();
    assert!(!pct::codec::las_fields::is_gps_ordered(source.las_fields.as_ref().unwrap(), source.returns.as_deref()));
    let opts = pct::codec::EncodeOptions {
        step: own_scale(&source),
        las_fields: true,
        keep_order: Some(false),
        ..Default::default()
    };
    let with_order = pct::codec::encode(&source, &opts).unwrap();
    let as_1_8 = pct::codec::encode(&source, &pct::codec::EncodeOptions { las_order: false, ..opts }).unwrap();
    let decoded = |file: &[u8]| pct::codec::decode(file, &pct::codec::DecodeOptions::default()).unwrap();
    let (back, old) = (decoded(&with_order), decoded(&as_1_8));
    // 1.11 for the order, 1.17 for the trained direct contexts (spec §8.3.8), which a file without
    // the order does not name.
    assert_eq!((back.header.version_minor, back.header.chunk_count, old.header.version_minor), (17, 1, 8));
    assert_same(&las_view(&written(&back.cloud, Format::Las)), &las_view(&bytes), "fullwave.laz in its order");
    let old = las_view(&written(&old.cloud, Format::Las));
    assert_ne!(old.records, las_view(&bytes).records, "chunk order is not the source's");
    assert_same(&sorted(old), &sorted(las_view(&bytes)), "fullwave.laz as 1.8, sorted");
    // The order costs less than it saves.
    assert!(with_order.len() < as_1_8.len(), "{} bytes with the order, {} without", with_order.len(), as_1_8.len());
}
