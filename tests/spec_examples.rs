//! Decodes every example file of spec §11 (`testdata/spec/*.pct`) and compares it with the
//! decoded contents the spec lists next to it (`*.txt`: one `x y z [intensity] [class C] [return R
//! of N] [flags F] [rgb R G B]` line per point, in decoding order, after a `points N` line). `PCT_BLESS=1
//! cargo test --test spec_examples` re-creates the examples and their listings from the clouds
//! below after a deliberate format change.
#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

use pct::codec::{decode, encode, DecodeOptions, EncodeOptions};
use pct::{LasMetadata, LasVlr, PointCloud};
use std::path::{Path, PathBuf};

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/spec")
}

/// A cloud of these positions and no attributes.
fn positions_only(positions: impl Iterator<Item = [f64; 3]>) -> PointCloud {
    PointCloud { positions: positions.collect(), ..PointCloud::default() }
}

/// The defaults at `step`, on one thread, in the direct mode's 8 x 8 x 40 m voxels.
fn direct_voxels(step: f64) -> EncodeOptions {
    EncodeOptions { step, threads: 1, voxel_size: Some([8.0, 8.0, 40.0]), ..Default::default() }
}

/// An 8-beam sensor at the origin (elevations −7° to 7°, 2° apart) written column after column,
/// 40 columns 0.02 rad apart, its beams firing in the order 0, 4, 1, 5, 2, 6, 3, 7, the odd ones
/// half a column late, on a wall 6 m ahead, with reflectivities 10..13; every 5th return missing.
fn scan_beams() -> PointCloud {
    PointCloud {
        positions: (0..320)
            .filter(|i| i % 5 != 2)
            .map(|i| {
                let beam = [0, 4, 1, 5, 2, 6, 3, 7][i % 8];
                let azimuth = 0.02 * ((i / 8) as f64 + if beam % 2 == 1 { 0.5 } else { 0.0 });
                let elevation = (-7.0 + 2.0 * beam as f64).to_radians();
                [6.0, 6.0 * azimuth.tan(), 6.0 * elevation.tan() / azimuth.cos()]
            })
            .collect(),
        intensity: Some((0..320).filter(|i| i % 5 != 2).map(|i| (10 + i % 4) as f32).collect()),
        ..PointCloud::default()
    }
}

/// Two rings of a spinning sensor at the origin, 12 shots each 0.05 rad apart, the upper ring on a
/// wall 8 m away, the lower on ground 1.7 m below, with integer reflectivities.
fn scan_rings() -> PointCloud {
    PointCloud {
        positions: (0..24)
            .map(|i| {
                let azimuth = 0.05 * (i % 12) as f64;
                if i < 12 {
                    [8.0, 8.0 * azimuth.tan(), -0.4]
                } else {
                    let r = 1.7 / 0.25f64.tan();
                    [r * azimuth.cos(), r * azimuth.sin(), -1.7]
                }
            })
            .collect(),
        intensity: Some((0..24).map(|i| (20 + i % 5) as f32).collect()),
        ..PointCloud::default()
    }
}

/// The examples: name, cloud, options.
fn examples() -> Vec<(&'static str, PointCloud, EncodeOptions)> {
    // The 1.1 examples name no refinement filter, so they stay 1.1 files.
    let opts = |step: f64| EncodeOptions {
        step,
        threads: 1,
        voxel_size: Some(pct::codec::LEARNED_VOXEL_SIZE),
        refine: None,
        scan: false,
        ..Default::default()
    };
    // Each example shows its part as the version that brought it wrote it: with fresh direct
    // contexts, not the trained table of 1.17 (spec §8.3.8).
    let fresh = |(name, cloud, opts): (&'static str, PointCloud, EncodeOptions)| {
        (name, cloud, EncodeOptions { context_priors: false, ..opts })
    };
    vec![
        ("empty", PointCloud::default(), opts(0.01)),
        (
            "three-points",
            PointCloud {
                positions: vec![[1.0, 2.0, 3.0], [1.004, 2.0, 3.0], [-0.5, 0.25, 0.0]],
                intensity: Some(vec![0.5, 0.25, 1.0]),
                ..PointCloud::default()
            },
            opts(0.01),
        ),
        (
            "duplicates",
            PointCloud {
                positions: vec![[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.0, 0.0], [0.3, 0.3, 0.3], [0.0, 0.0, 0.01]],
                ..Default::default()
            },
            opts(0.1),
        ),
        (
            "two-voxels-two-chunks",
            PointCloud {
                positions: vec![[0.1, 0.1, 0.1], [0.2, 0.1, 0.1], [5.5, 0.5, 0.5], [5.6, 0.5, 0.7]],
                intensity: Some(vec![10.0, 20.0, 30.0, 40.0]),
                ..PointCloud::default()
            },
            EncodeOptions {
                step: 0.1,
                chunk_points: 2,
                threads: 1,
                voxel_size: Some(pct::codec::LEARNED_VOXEL_SIZE),
                refine: None,
                scan: false,
                ..Default::default()
            },
        ),
        (
            "utm-las",
            PointCloud {
                positions: vec![[500_000.01, 4_000_000.02, 100.5], [500_010.0, 4_000_005.0, 101.25]],
                intensity: Some(vec![300.0, 65535.0]),
                // Ground and building (ASPRS classes 2 and 6): the ground point the last of two
                // returns, the roof the only one of its pulse.
                classification: Some(vec![2, 6]),
                returns: Some(vec![[2, 2], [1, 1]]),
                // The ground point a model key point (flag bit 1).
                flags: Some(vec![2, 0]),
                colour: None,
                las: Some(LasMetadata {
                    version: (1, 2),
                    point_format: 1,
                    scale: [0.01; 3],
                    offset: [500_000.0, 4_000_000.0, 0.0],
                    system_identifier: "PCT spec example".into(),
                    generating_software: "pct".into(),
                    vlrs: vec![LasVlr {
                        user_id: "LASF_Projection".into(),
                        record_id: 2112,
                        description: "OGC WKT".into(),
                        data: b"PROJCS[\"WGS 84 / UTM zone 32N\"]".to_vec(),
                    }],
                    ..LasMetadata::default()
                }),
                las_fields: None,
            },
            opts(0.01),
        ),
        (
            // Learned voxels (spec §8.5, §12): a tilted plane of 40 points in one voxel, coded with
            // the shipped l = 9 model (every voxel of 8+ points forced learned), plus one direct voxel.
            "learned-plane",
            PointCloud {
                positions: (0..40)
                    .map(|i| {
                        let (x, y) = (0.05 + 0.1 * (i % 8) as f64, 0.1 + 0.2 * (i / 8) as f64);
                        [x, y, 0.3 * x + 0.1 * y]
                    })
                    .chain([[3.0, 0.5, 0.0]])
                    .collect(),
                ..PointCloud::default()
            },
            EncodeOptions {
                step: 0.2,
                threads: 1,
                voxel_size: Some(pct::codec::LEARNED_VOXEL_SIZE),
                learned: Some(std::sync::Arc::new(
                    pct::learned::embedded_named("pct-gin-l9.pctm").unwrap().load().unwrap(),
                )),
                rd_lambda: 1e6,
                refine: None,
                ..Default::default()
            },
        ),
        (
            // Refinement (spec §10.1): a 1 x 1 m patch of sloping ground (z = 0.25 x + 0.12 y) at
            // step 0.1, 4 points a cell. The cells form a staircase; the filter moves each cell's
            // point towards the slope its neighbours show, and the file is 1.2.
            "refined-slope",
            positions_only((0..400).map(|i| {
                let (x, y) = (0.05 * (i % 20) as f64, 0.05 * (i / 20) as f64);
                [x, y, 0.25 * x + 0.12 * y]
            })),
            EncodeOptions { scan: false, ..direct_voxels(0.1) },
        ),
        (
            // Density (spec §10.3): ground 1.5 m below a sensor at the origin, 2 to 3 m ahead,
            // sampled more densely near it (x = 2 + 0.002 k²), merged at step 0.2. Each cell
            // decodes to the mean count of its range bin, spread over its plane; the file is 1.3.
            "dense-ground",
            positions_only((0..460).map(|i| {
                let (k, j) = ((i % 23) as f64, (i / 23) as f64);
                [2.0 + 0.002 * k * k, 0.05 * j, -1.5]
            })),
            EncodeOptions { merge_duplicates: true, ..direct_voxels(0.2) },
        ),
        (
            // Colour (spec §8.9): four points of a PLY scan with 8-bit colours (read times 257),
            // two of them in one cell; `colour_bits` 8, the file is 1.6.
            "colour",
            PointCloud {
                positions: vec![[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.104, 0.0, 0.0], [0.2, 0.1, 0.0]],
                colour: Some(
                    [[200, 120, 40], [210, 130, 40], [0, 0, 0], [255, 255, 255]].map(|c| c.map(|v| v * 257)).to_vec(),
                ),
                ..PointCloud::default()
            },
            opts(0.01),
        ),
        (
            // Scan order (spec §8.10): two rings of a spinning sensor at the origin, 12 shots each
            // 0.05 rad apart, the upper ring on a wall 8 m away, the lower on ground 1.7 m below,
            // with integer reflectivities; step 0.01, the file is 1.7 (partition 1).
            "scan-rings",
            scan_rings(),
            EncodeOptions { step: 0.01, threads: 1, refine: None, ..Default::default() },
        ),
        (
            // The beam layout (spec §8.10.1): `scan_beams` at step 0.01 in the input's order
            // (`keep_order`): the file is 1.9.
            "scan-beams",
            scan_beams(),
            EncodeOptions { step: 0.01, threads: 1, refine: None, keep_order: Some(true), ..Default::default() },
        ),
        (
            // The sensor's order (spec §8.10.3): `scan-beams` as the encoder codes it by default,
            // beam after beam, each beam's shots by azimuth. The file is 1.15, `partition` 3.
            "scan-sensor-order",
            scan_beams(),
            EncodeOptions { step: 0.01, threads: 1, refine: None, ..Default::default() },
        ),
        (
            // Cells (spec §8.10, §10.4): `scan-rings` with every coordinate on the 1 mm grid, at
            // step 0.001: each point's cell is coded after its residuals, and it decodes to the
            // input exactly. The file is 1.10.
            "scan-cells",
            PointCloud {
                positions: scan_rings().positions.iter().map(|p| p.map(|v| (v * 1000.0).round() / 1000.0)).collect(),
                ..scan_rings()
            },
            EncodeOptions { step: 0.001, threads: 1, refine: None, ..Default::default() },
        ),
    ]
    .into_iter()
    .map(fresh)
    .collect()
}

fn listing(cloud: &PointCloud) -> String {
    let mut s = format!("points {}\n", cloud.len());
    for (i, p) in cloud.positions.iter().enumerate() {
        s += &format!("{} {} {}", p[0], p[1], p[2]);
        if let Some(int) = &cloud.intensity {
            s += &format!(" {}", int[i]);
        }
        if let Some(class) = &cloud.classification {
            s += &format!(" class {}", class[i]);
        }
        if let Some(r) = &cloud.returns {
            s += &format!(" return {} of {}", r[i][0], r[i][1]);
        }
        if let Some(f) = &cloud.flags {
            s += &format!(" flags {}", f[i]);
        }
        if let Some(c) = &cloud.colour {
            s += &format!(" rgb {} {} {}", c[i][0], c[i][1], c[i][2]);
        }
        s.push('\n');
    }
    s
}

#[test]
fn every_spec_example_decodes_to_its_listing() {
    if std::env::var_os("PCT_BLESS").is_some() {
        std::fs::create_dir_all(dir()).unwrap();
        for (name, cloud, opts) in examples() {
            let bytes = encode(&cloud, &opts).unwrap();
            std::fs::write(dir().join(format!("{name}.pct")), &bytes).unwrap();
            let d = decode(&bytes, &DecodeOptions::default()).unwrap();
            std::fs::write(dir().join(format!("{name}.txt")), listing(&d.cloud)).unwrap();
        }
    }
    assert_eq!(decode_against_listings(&dir()), examples().len(), "one .pct per example");
}

/// Decodes every `.pct` in `folder` and compares it with the `.txt` listing beside it; returns
/// how many there were.
fn decode_against_listings(folder: &Path) -> usize {
    let mut seen = 0;
    for entry in std::fs::read_dir(folder).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "pct") {
            let bytes = std::fs::read(&path).unwrap();
            let d = decode(&bytes, &DecodeOptions::default()).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let want = std::fs::read_to_string(path.with_extension("txt")).unwrap();
            assert_eq!(listing(&d.cloud), want, "{}", path.display());
            seen += 1;
        }
    }
    seen
}

#[test]
fn files_of_older_versions_still_decode() {
    // `testdata/compat/`: files the encoder of an older minor version wrote, kept as they were
    // (never re-blessed), each with the listing it decoded to then.
    let compat = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/compat");
    assert!(decode_against_listings(&compat) > 0, "no files in {}", compat.display());
}

#[test]
fn examples_are_what_the_encoder_makes_today() {
    // A format change must be deliberate: re-bless the examples and update spec §11.
    for (name, cloud, opts) in examples() {
        let bytes = encode(&cloud, &opts).unwrap();
        let stored = std::fs::read(dir().join(format!("{name}.pct"))).unwrap();
        assert!(bytes == stored, "{name}.pct differs from the encoder's output; re-bless (PCT_BLESS=1)");
    }
}
