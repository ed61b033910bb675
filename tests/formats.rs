//! Integration tests of the PLY, PCD and LAS/LAZ readers and writers through the public
//! `pct::formats` dispatch: real fixtures in `testdata/` (always run), the larger originals in
//! `../shared/data` (skipped with a note when absent), round trips, and hostile inputs.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

use pct::formats::{read, write, Format, FormatError, PlyEncoding, WriteOptions};
use pct::{Budget, LasMetadata, LasVlr, Limits, PointCloud};
use std::io::{Cursor, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

fn testdata(name: &str) -> Vec<u8> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata").join(name);
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A file under the project data folder `../shared/data` (or `$PCT_SHARED_DATA`), or `None` with a
/// note when that folder is not on this machine.
fn shared(name: &str) -> Option<Vec<u8>> {
    let root = std::env::var_os("PCT_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    match std::fs::read(root.join(name)) {
        Ok(bytes) => Some(bytes),
        Err(e) => {
            eprintln!("note: skipping shared-data check of {name}: {e}");
            None
        }
    }
}

fn budget() -> Budget {
    Budget::new(Limits::default())
}

fn read_as(bytes: &[u8], format: Format) -> PointCloud {
    read(bytes, format, &budget()).unwrap_or_else(|e| panic!("{}: {e}", format.name()))
}

/// Writes through the dispatch, which wants an owned `'static` output: a temporary file.
fn write_as(cloud: &PointCloud, format: Format, ply: PlyEncoding) -> Vec<u8> {
    let mut file = tempfile::tempfile().expect("temporary file");
    let out = file.try_clone().expect("clone the file handle");
    write(cloud, format, WriteOptions { ply }, out).unwrap_or_else(|e| panic!("{}: {e}", format.name()));
    let mut bytes = Vec::new();
    file.seek(SeekFrom::Start(0)).and_then(|_| file.read_to_end(&mut bytes)).expect("read back");
    bytes
}

fn malformed_at(e: &FormatError) -> &str {
    match e {
        FormatError::Malformed { at, .. } => at,
        other => panic!("expected a Malformed error, got {other:?}"),
    }
}

/// Positions near a UTM origin (where f32 would lose centimetres), a NaN and an infinity.
fn utm_cloud() -> PointCloud {
    PointCloud {
        positions: vec![
            [512_345.678_901_234, 5_401_234.567_890_12, 123.456_789],
            [-0.0, 1e-300, -1e300],
            [f64::NAN, 2.0, 3.0],
            [1.0, f64::INFINITY, f64::NEG_INFINITY],
            [0.1, 0.2, 0.3],
        ],
        intensity: Some(vec![0.0, 1.5, f32::NAN, 65535.0, 0.1]),
        ..PointCloud::default()
    }
}

/// `a == b` treating NaN as equal to NaN.
fn same(a: &PointCloud, b: &PointCloud) -> bool {
    let eq = |x: f64, y: f64| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan());
    a.len() == b.len()
        && a.positions.iter().zip(&b.positions).all(|(p, q)| (0..3).all(|k| eq(p[k], q[k])))
        && match (&a.intensity, &b.intensity) {
            (Some(x), Some(y)) => x.len() == y.len() && x.iter().zip(y).all(|(&u, &v)| eq(f64::from(u), f64::from(v))),
            (None, None) => true,
            _ => false,
        }
}

#[test]
fn ply_round_trips_exactly_in_every_encoding() {
    let cloud = utm_cloud();
    for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian, PlyEncoding::BinaryBigEndian] {
        let bytes = write_as(&cloud, Format::Ply, enc);
        assert_eq!(Format::sniff(&bytes), Some(Format::Ply));
        let back = read_as(&bytes, Format::Ply);
        assert!(same(&back, &cloud), "{enc:?}: {back:?}");
        let no_intensity = PointCloud { intensity: None, ..cloud.clone() };
        let back = read_as(&write_as(&no_intensity, Format::Ply, enc), Format::Ply);
        assert!(same(&back, &no_intensity), "{enc:?} without intensity");
    }
}

#[test]
fn pcd_round_trips_at_f32_precision() {
    let cloud = utm_cloud();
    let bytes = write_as(&cloud, Format::Pcd, PlyEncoding::default());
    assert_eq!(Format::sniff(&bytes), Some(Format::Pcd));
    let back = read_as(&bytes, Format::Pcd);
    let as_f32 = PointCloud {
        positions: cloud.positions.iter().map(|p| p.map(|c| f64::from(c as f32))).collect(),
        ..cloud.clone()
    };
    assert!(same(&back, &as_f32), "{back:?}");
}

#[test]
fn las_and_laz_round_trip_at_millimetres() {
    let cloud = PointCloud {
        positions: vec![
            [512_345.678, 5_401_234.567, 123.456],
            [512_400.0, 5_401_300.001, -12.5],
            [512_345.0, 5_401_234.0, 0.0],
        ],
        intensity: Some(vec![0.0, 1234.4, 70000.0]),
        ..PointCloud::default()
    };
    for format in [Format::Las, Format::Laz] {
        let bytes = write_as(&cloud, format, PlyEncoding::default());
        assert_eq!(Format::sniff(&bytes), Some(format));
        let back = read_as(&bytes, format);
        assert_eq!(back.len(), 3);
        for (p, q) in back.positions.iter().zip(&cloud.positions) {
            for k in 0..3 {
                assert!((p[k] - q[k]).abs() <= 0.0005, "{format:?}: {p:?} vs {q:?}");
            }
        }
        assert_eq!(back.intensity, Some(vec![0.0, 1234.0, 65535.0]), "rounded and clamped to u16");
        let meta = back.las.as_ref().expect("LAS metadata");
        assert_eq!((meta.version, meta.point_format), ((1, 2), 0));
        assert_eq!(meta.scale, [0.001; 3]);
        assert_eq!(meta.offset, [512_345.0, 5_401_234.0, -13.0], "floor of the bounding-box minimum");
        // A second pass through the same metadata reproduces the points exactly.
        let again = read_as(&write_as(&back, format, PlyEncoding::default()), format);
        assert_eq!(again.positions, back.positions);
        assert_eq!(again.intensity, back.intensity);
    }
}

#[test]
fn las_metadata_survives_a_round_trip() {
    let meta = LasMetadata {
        version: (1, 4),
        point_format: 6,
        scale: [0.01, 0.01, 0.001],
        offset: [500_000.0, 4_000_000.0, 0.0],
        file_source_id: 17,
        global_encoding: 1 | 16,
        guid: *b"0123456789abcdef",
        system_identifier: "test scanner".into(),
        generating_software: "pct integration test".into(),
        creation: Some((45, 2021)),
        vlrs: vec![LasVlr {
            user_id: "LASF_Projection".into(),
            record_id: 2112,
            description: "OGC WKT".into(),
            data: b"PROJCS[\"test\"]\0".to_vec(),
        }],
        evlrs: vec![LasVlr { user_id: "pct".into(), record_id: 7, description: "an EVLR".into(), data: vec![1, 2, 3] }],
    };
    let cloud = PointCloud {
        positions: vec![[500_001.25, 4_000_002.5, 10.125], [499_999.0, 3_999_999.99, -1.0]],
        intensity: Some(vec![10.0, 20.0]),
        classification: None,
        returns: None,
        flags: None,
        colour: None,
        las: Some(meta.clone()),
        las_fields: None,
    };
    for format in [Format::Las, Format::Laz] {
        let back = read_as(&write_as(&cloud, format, PlyEncoding::default()), format);
        assert_eq!(back.positions, cloud.positions, "{format:?}");
        assert_eq!(back.intensity, cloud.intensity);
        let mut got = back.las.expect("metadata");
        if format == Format::Laz {
            // The LASzip VLR is the las crate's own; it is dropped again when writing.
            assert!(got.vlrs.iter().any(|v| v.user_id == "laszip encoded"));
            got.vlrs.retain(|v| v.user_id != "laszip encoded");
        }
        assert_eq!(got, meta, "{format:?}");
    }
}

#[test]
fn las_write_rejects_positions_that_do_not_fit() {
    let spread = PointCloud { positions: vec![[0.0, 0.0, 0.0], [3e6, 0.0, 0.0]], ..Default::default() };
    for format in [Format::Las, Format::Laz] {
        let e = write(&spread, format, WriteOptions::default(), Cursor::new(Vec::new())).unwrap_err();
        assert!(e.to_string().contains("point 1: x"), "{e}");
        let nan = PointCloud { positions: vec![[f64::NAN, 0.0, 0.0]], ..Default::default() };
        assert!(write(&nan, format, WriteOptions::default(), Cursor::new(Vec::new())).is_err());
    }
}

#[test]
fn real_ply_fixtures() {
    let bunny = read_as(&testdata("ply/bun000_head2000.ply"), Format::Ply);
    assert_eq!(bunny.len(), 2000);
    assert_eq!(bunny.intensity, None);
    assert_eq!(bunny.positions[0], [-0.06325, 0.0359793, 0.0420873]);

    let hdl = read_as(&testdata("ply/hdl32e_head4000.ply"), Format::Ply);
    assert_eq!(hdl.len(), 4000);
    let intensity = hdl.intensity.as_ref().expect("scalar_intensity");
    assert!(intensity.iter().any(|&i| i > 0.0));
    assert!(hdl.positions.iter().all(|p| p.iter().all(|c| c.abs() < 200.0)), "a 32-beam sweep within 200 m");

    if let Some(bytes) = shared("ply/bun000.ply") {
        // 40 256 vertices followed by a 204 800-record range_grid element of list properties.
        assert_eq!(read_as(&bytes, Format::Ply).len(), 40_256);
    }
    if let Some(bytes) = shared("ply/hdl32e_sweep_binary.ply") {
        let full = read_as(&bytes, Format::Ply);
        assert_eq!(full.len(), 69_792);
        assert_eq!(full.positions[..4000], hdl.positions[..]);
    }
}

#[test]
fn real_pcd_fixtures() {
    let car = read_as(&testdata("pcd/car6.pcd"), Format::Pcd);
    assert_eq!(car.len(), 10_031);
    assert!(car.positions.iter().all(|p| p.iter().all(|c| c.is_finite() && c.abs() < 1000.0)), "decompressed sanely");
    let bunny = read_as(&testdata("pcd/bun0.pcd"), Format::Pcd);
    assert_eq!(bunny.len(), 397);
    // Ascii values keep the digits written, at f64 precision.
    assert_eq!(bunny.positions[0], [0.0054215998, 0.11349, 0.040748999]);

    if let Some(bytes) = shared("pcd/lamppost.pcd") {
        assert_eq!(read_as(&bytes, Format::Pcd).len(), 1771);
    }
    if let Some(bytes) = shared("pcd/vlp16_ascii_000000.pcd") {
        assert_eq!(read_as(&bytes, Format::Pcd).len(), 22_988);
    }
}

#[test]
fn real_las_fixtures() {
    let color = read_as(&testdata("las/1.2-with-color.las"), Format::Las);
    assert_eq!(color.len(), 1065);
    let meta = color.las.as_ref().expect("metadata");
    assert_eq!((meta.version, meta.point_format), ((1, 2), 3));
    let fullwave = read_as(&testdata("las/fullwave.laz"), Format::Laz);
    assert_eq!(fullwave.len(), 10_750);
    let meta = fullwave.las.as_ref().expect("metadata");
    assert_eq!((meta.version, meta.point_format), ((1, 4), 10));
    assert!(meta.vlrs.iter().any(|v| v.user_id == "laszip encoded"));

    // Their classes, as counted with the las crate (ground 2 and unclassified 1; never classified).
    let histogram = |c: &PointCloud| {
        let mut h = std::collections::BTreeMap::new();
        c.classification.as_ref().expect("classes").iter().for_each(|&k| *h.entry(k).or_insert(0) += 1);
        h.into_iter().collect::<Vec<(u8, usize)>>()
    };
    assert_eq!(histogram(&color), [(1, 789), (2, 276)]);
    assert_eq!(histogram(&fullwave), [(0, 10_750)]);

    // (file, points, point format, classes): LAS 1.4 point format 6 (classes over 31), and point
    // format 1 with extra bytes.
    for (name, points, point_format, classes) in [
        ("las/fixtures/las14_pdrf6.laz", 135, 6, vec![(1, 113), (129, 21), (143, 1)]),
        ("las/fixtures/dbh.laz", 1369, 1, vec![(1, 1369)]),
    ] {
        if let Some(bytes) = shared(name) {
            let cloud = read_as(&bytes, Format::Laz);
            assert_eq!(cloud.len(), points, "{name}");
            assert_eq!(cloud.las.as_ref().expect("metadata").point_format, point_format, "{name}");
            assert!(cloud.positions.iter().all(|p| p.iter().all(|c| c.is_finite())), "{name}");
            assert_eq!(histogram(&cloud), classes, "{name}");
        }
    }
}

#[test]
fn las_reader_agrees_with_the_las_crate() {
    let bytes = testdata("las/1.2-with-color.las");
    let ours = read_as(&bytes, Format::Las);
    let mut reader = las::Reader::new(Cursor::new(bytes)).expect("las reader");
    let points = reader.read_all().expect("points");
    let theirs: Vec<[f64; 3]> = points.x().zip(points.y()).zip(points.z()).map(|((x, y), z)| [x, y, z]).collect();
    assert_eq!(ours.positions, theirs);
    assert_eq!(ours.intensity, Some(points.intensity().map(f32::from).collect()));
    assert_eq!(ours.classification, Some(points.classification().collect()));
    let returns = points.return_number().zip(points.number_of_returns()).map(|(r, n)| [r, n]).collect();
    assert_eq!(ours.returns, Some(returns));
    assert!(ours.returns.as_ref().unwrap().iter().any(|r| r[1] > 1), "the fixture has multiple returns");
    let flags: Vec<u8> = points
        .points()
        .map(|p| p.expect("point"))
        .map(|p| {
            p.is_synthetic as u8 | (p.is_key_point as u8) << 1 | (p.is_withheld as u8) << 2 | (p.is_overlap as u8) << 3
        })
        .collect();
    assert_eq!(ours.flags, Some(flags));
    let header = reader.header();
    let meta = ours.las.expect("metadata");
    assert_eq!(meta.system_identifier, header.system_identifier());
    assert_eq!(meta.generating_software, header.generating_software());
    assert_eq!(meta.vlrs.len(), header.vlrs().len());
    assert_eq!(meta.guid, *header.guid().as_bytes());
}

/// The small fixtures in `testdata/`, with their format.
fn fixtures() -> Vec<(&'static str, Format, Vec<u8>)> {
    [
        ("ply/bun000_head2000.ply", Format::Ply),
        ("ply/hdl32e_head4000.ply", Format::Ply),
        ("pcd/car6.pcd", Format::Pcd),
        ("pcd/bun0.pcd", Format::Pcd),
        ("las/1.2-with-color.las", Format::Las),
        ("las/fullwave.laz", Format::Laz),
    ]
    .into_iter()
    .map(|(name, format)| (name, format, testdata(name)))
    .collect()
}

#[test]
fn fixtures_are_sniffed() {
    for (name, format, bytes) in fixtures() {
        assert_eq!(Format::sniff(&bytes), Some(format), "{name}");
    }
}

#[test]
fn truncated_fixtures_are_errors() {
    for (name, format, bytes) in fixtures() {
        // Inside the header, in the middle of the points, and (binary bodies that end with their
        // last point) one byte short.
        let mut cuts = vec![40, bytes.len() / 2];
        if name.contains("hdl32e") || format == Format::Las {
            cuts.push(bytes.len() - 1);
        }
        for cut in cuts {
            let e = match read(&bytes[..cut], format, &Budget::new(Limits::fuzzing())) {
                Ok(cloud) => panic!("{name} cut at {cut} read as {} points", cloud.len()),
                Err(e) => e,
            };
            if format != Format::Laz {
                let at = malformed_at(&e);
                assert!(at.starts_with("byte ") || at.starts_with("line "), "{name} cut at {cut}: {e}");
            }
        }
    }
}

#[test]
fn huge_claimed_counts_in_real_files_fail_without_allocating() {
    let patch = |bytes: &[u8], from: &str, to: &str| {
        let text = String::from_utf8_lossy(&bytes[..400]).into_owned();
        let at = text.find(from).expect("header text");
        [&bytes[..at], to.as_bytes(), &bytes[at + from.len()..]].concat()
    };
    let ply = patch(&testdata("ply/hdl32e_head4000.ply"), "element vertex 4000", "element vertex 4000000000");
    let pcd = patch(&testdata("pcd/car6.pcd"), "POINTS 10031", "POINTS 4000000000");
    let mut las = testdata("las/1.2-with-color.las");
    las[107..111].copy_from_slice(&4_000_000_000u32.to_le_bytes());
    for (format, bytes) in [(Format::Ply, ply), (Format::Pcd, pcd), (Format::Las, las)] {
        let budget = Budget::new(Limits::fuzzing());
        let e = read(&bytes, format, &budget).unwrap_err();
        assert!(e.to_string().contains("4000000000"), "{format:?}: {e}");
        assert!(budget.used() < 1 << 20, "{format:?} charged {} bytes", budget.used());
    }
}

/// Every minimised crasher the fuzzers found, fed to the reader of its target: an error, no panic.
#[test]
fn fuzz_regressions_are_errors() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/regressions");
    let targets = [
        ("read_las", Format::Las),
        ("read_ply", Format::Ply),
        ("read_pcd", Format::Pcd),
        ("read_kitti", Format::Kitti),
    ];
    let mut seen = 0;
    for (dir, format) in targets {
        let Ok(entries) = std::fs::read_dir(root.join(dir)) else { continue };
        for entry in entries {
            let path = entry.unwrap().path();
            let bytes = std::fs::read(&path).unwrap();
            let result = pct::formats::read(&bytes, format, &pct::Budget::new(pct::Limits::fuzzing()));
            assert!(result.is_err(), "{} decoded", path.display());
            seen += 1;
        }
    }
    assert!(seen >= 1, "the regression inputs are present");
}
