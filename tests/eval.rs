//! `pct-eval --json` and `--csv` against an independent computation of MPEG pc_error's D1 and D2:
//! brute-force nearest neighbours, and normals from a closed-form eigen decomposition, none of it
//! from `src/metrics.rs`. The reconstruction is the library's decoding of the same options, whose
//! file size must match the `bpp` pct-eval reports (so both measured the same stream).
#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

use pct::codec::{decode, encode, DecodeOptions, EncodeOptions};
use pct::formats::{read, Format};
use pct::{Budget, Limits};
use std::path::Path;
use std::process::Command;

/// pc_error's `-r`: the project's peak for every sweep (doc/results.md).
const PEAK: f64 = 59.70;
/// pc_error takes normals with its input; pct-eval computes them over this many nearest
/// original points, the point itself included.
const NORMAL_NEIGHBOURS: usize = 12;

fn pct_eval(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_pct-eval"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(args)
        .output()
        .expect("pct-eval runs");
    assert!(out.status.success(), "pct-eval {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// The number after `"key":` in a JSON line (`None` for `null`).
fn field(line: &str, key: &str) -> Option<f64> {
    let at = line.find(&format!("\"{key}\":")).unwrap_or_else(|| panic!("no {key} in {line}")) + key.len() + 3;
    let rest = &line[at..];
    let end = rest.find([',', '}']).unwrap();
    let text = &rest[..end];
    (text != "null").then(|| text.parse().unwrap_or_else(|e| panic!("{key}: {text}: {e}")))
}

fn sq(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum()
}

/// Index of the nearest point of `to` to each point of `from`, by trying every pair.
fn brute_nearest(from: &[[f64; 3]], to: &[[f64; 3]]) -> Vec<usize> {
    from.iter()
        .map(|&p| {
            let mut best = (f64::INFINITY, 0);
            for (j, &q) in to.iter().enumerate() {
                let d = sq(p, q);
                if d < best.0 {
                    best = (d, j);
                }
            }
            best.1
        })
        .collect()
}

/// The `k` nearest points of `points` to each of its points (itself included), by trying every pair.
fn brute_neighbours(points: &[[f64; 3]], k: usize) -> Vec<Vec<usize>> {
    points
        .iter()
        .map(|&p| {
            let mut best: Vec<(f64, usize)> = Vec::with_capacity(k + 1);
            for (j, &q) in points.iter().enumerate() {
                let d = sq(p, q);
                if best.len() < k || d < best[best.len() - 1].0 {
                    let at = best.partition_point(|b| b.0 <= d);
                    best.insert(at, (d, j));
                    best.truncate(k);
                }
            }
            best.into_iter().map(|b| b.1).collect()
        })
        .collect()
}

/// Unit normal of a neighbourhood: the eigenvector of its covariance's smallest eigenvalue, the
/// eigenvalue in closed form (the trigonometric solution of the characteristic cubic), the
/// vector as the largest cross product of two rows of C - lambda I.
fn normal(neighbourhood: &[[f64; 3]]) -> Option<[f64; 3]> {
    let n = neighbourhood.len() as f64;
    let mean: [f64; 3] = std::array::from_fn(|i| neighbourhood.iter().map(|p| p[i]).sum::<f64>() / n);
    let c: [[f64; 3]; 3] = std::array::from_fn(|i| {
        std::array::from_fn(|j| neighbourhood.iter().map(|p| (p[i] - mean[i]) * (p[j] - mean[j])).sum::<f64>())
    });
    let trace = c[0][0] + c[1][1] + c[2][2];
    if trace <= 0.0 {
        return None;
    }
    let q = trace / 3.0;
    let p1 = c[0][1].powi(2) + c[0][2].powi(2) + c[1][2].powi(2);
    let p2 = (c[0][0] - q).powi(2) + (c[1][1] - q).powi(2) + (c[2][2] - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    let smallest = if p == 0.0 {
        q
    } else {
        let b: [[f64; 3]; 3] =
            std::array::from_fn(|i| std::array::from_fn(|j| (c[i][j] - if i == j { q } else { 0.0 }) / p));
        let det = b[0][0] * (b[1][1] * b[2][2] - b[1][2] * b[2][1]) - b[0][1] * (b[1][0] * b[2][2] - b[1][2] * b[2][0])
            + b[0][2] * (b[1][0] * b[2][1] - b[1][1] * b[2][0]);
        let phi = (det / 2.0).clamp(-1.0, 1.0).acos() / 3.0;
        q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos()
    };
    let m: [[f64; 3]; 3] =
        std::array::from_fn(|i| std::array::from_fn(|j| c[i][j] - if i == j { smallest } else { 0.0 }));
    let cross =
        |a: [f64; 3], b: [f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let v = [cross(m[0], m[1]), cross(m[0], m[2]), cross(m[1], m[2])]
        .into_iter()
        .max_by(|a, b| sq(*a, [0.0; 3]).total_cmp(&sq(*b, [0.0; 3])))
        .unwrap();
    let len = sq(v, [0.0; 3]).sqrt();
    // All three cross products vanish only where the smallest eigenvalue is repeated (points on
    // a line), whose normal is any direction across it.
    (len > 0.0).then(|| v.map(|x| x / len))
}

/// pc_error's D1 and D2 PSNR of `rec` against `orig`: each direction's mean squared error, the
/// worse one, 10 log10(3 p² / mse). D2 projects each error on the normal of the original point
/// of its pair.
fn independent_psnr(orig: &[[f64; 3]], rec: &[[f64; 3]]) -> (f64, f64) {
    // Shifted by the first original point, so that UTM coordinates keep their millimetres.
    let o = orig[0];
    let shift =
        |v: &[[f64; 3]]| -> Vec<[f64; 3]> { v.iter().map(|p| [p[0] - o[0], p[1] - o[1], p[2] - o[2]]).collect() };
    let (a, b) = (shift(orig), shift(rec));
    let normals: Vec<Option<[f64; 3]>> = brute_neighbours(&a, NORMAL_NEIGHBOURS.min(a.len()))
        .iter()
        .map(|idx| normal(&idx.iter().map(|&j| a[j]).collect::<Vec<_>>()))
        .collect();
    let plane = |from: [f64; 3], to: [f64; 3], n: Option<[f64; 3]>| match n {
        Some(n) => (0..3).map(|i| (from[i] - to[i]) * n[i]).sum::<f64>().powi(2),
        None => sq(from, to),
    };
    let (mut d1_ab, mut d2_ab) = (0.0, 0.0);
    for (i, j) in brute_nearest(&a, &b).into_iter().enumerate() {
        d1_ab += sq(a[i], b[j]);
        d2_ab += plane(a[i], b[j], normals[i]);
    }
    let (mut d1_ba, mut d2_ba) = (0.0, 0.0);
    for (i, j) in brute_nearest(&b, &a).into_iter().enumerate() {
        d1_ba += sq(b[i], a[j]);
        d2_ba += plane(b[i], a[j], normals[j]);
    }
    let psnr = |ab: f64, ba: f64| {
        let mse = (ab / a.len() as f64).max(ba / b.len() as f64);
        10.0 * (3.0 * PEAK * PEAK / mse).log10()
    };
    (psnr(d1_ab, d1_ba), psnr(d2_ab, d2_ba))
}

/// Compares pct-eval's JSON line for `file` at `step` with the independent computation.
fn check(file: &str, format: Format, step: f64, merge: bool) {
    let precision = step.to_string();
    let mut args = vec![file, "--json", "--precision", &precision];
    if merge {
        args.push("--merge-duplicates");
    }
    let stdout = pct_eval(&args);
    let line = stdout.lines().find(|l| l.contains("\"file\":")).unwrap();

    let bytes = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join(file)).unwrap();
    let mut cloud = read(&bytes, format, &Budget::new(Limits::default())).unwrap();
    cloud.drop_non_finite();
    // pct-eval's geometry-only options.
    let options = EncodeOptions {
        step,
        intensity: false,
        classification: false,
        returns: false,
        flags: false,
        colour: false,
        merge_duplicates: merge,
        ..Default::default()
    };
    let coded = encode(&cloud, &options).unwrap();
    let bpp = coded.len() as f64 * 8.0 / cloud.len() as f64;
    assert!((field(line, "bpp").unwrap() - bpp).abs() < 1e-9, "{file}: not the same stream: {line} vs {bpp}");
    let rec = decode(&coded, &DecodeOptions::default()).unwrap().cloud.positions;
    let (d1, d2) = independent_psnr(&cloud.positions, &rec);
    let (got1, got2) = (field(line, "d1_psnr").unwrap(), field(line, "d2_psnr").unwrap());
    eprintln!("{file} at {step} (merged: {merge}): D1 {got1:.4} vs {d1:.4} dB, D2 {got2:.4} vs {d2:.4} dB");
    assert!((got1 - d1).abs() < 0.05, "{file} at {step}: D1 {got1} against {d1}");
    assert!((got2 - d2).abs() < 0.05, "{file} at {step}: D2 {got2} against {d2}");
    // Point to plane ignores the part of each error along the surface: never below D1.
    assert!(d2 >= d1 - 1e-9, "{file}: D2 {d2} below D1 {d1}");
}

#[test]
fn d1_and_d2_match_a_brute_force_pc_error_on_an_ouster_sweep() {
    check("testdata/ouster-os0-32.bin", Format::Kitti, 0.01, false);
    check("testdata/ouster-os0-32.bin", Format::Kitti, 0.2, true);
}

#[test]
fn d1_and_d2_match_a_brute_force_pc_error_on_other_sensors() {
    // A Velodyne HDL-32E cut, and an airborne LAS tile in georeferenced coordinates.
    check("testdata/ply/hdl32e_head4000.ply", Format::Ply, 0.02, false);
    check("testdata/las/1.2-with-color.las", Format::Las, 0.05, false);
}

#[test]
fn json_lines_and_csv_hold_every_field_and_the_means() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("rd.csv");
    let csv_arg = csv.to_str().unwrap();
    let files = ["testdata/ouster-os0-32.bin", "testdata/ply/hdl32e_head4000.ply"];
    let stdout = pct_eval(&[files[0], files[1], "--json", "--precision", "0.02,0.05", "--csv", csv_arg]);
    let lines: Vec<&str> = stdout.lines().collect();
    // Per precision: one line per file, then the means. Nothing else on stdout.
    assert_eq!(lines.len(), 6, "{stdout}");
    let keys = ["precision", "bpp", "d1_psnr", "d2_psnr", "cd", "hausdorff", "enc_ms", "dec_ms"];
    for (k, line) in lines.iter().enumerate() {
        assert!(line.starts_with('{') && line.ends_with('}'), "{line}");
        for key in keys {
            assert!(field(line, key).is_some_and(f64::is_finite), "{key} in {line}");
        }
        if k % 3 == 2 {
            assert_eq!(field(line, "mean_of"), Some(2.0), "{line}");
            for key in ["bpp", "d1_psnr", "d2_psnr", "cd"] {
                let mean = (field(lines[k - 2], key).unwrap() + field(lines[k - 1], key).unwrap()) / 2.0;
                assert!((field(line, key).unwrap() - mean).abs() < 1e-9 * mean.abs().max(1.0), "{key}: {line}");
            }
        } else {
            assert!(line.contains(&format!("\"file\":\"{}\"", files[k % 3])), "{line}");
        }
    }
    // The CSV has the same rows.
    let text = std::fs::read_to_string(&csv).unwrap();
    let rows: Vec<&str> = text.lines().collect();
    let header: Vec<&str> = rows[0].split(',').collect();
    assert_eq!(&header[..3], ["row", "file", "precision"]);
    assert_eq!(rows.len(), 7, "{text}");
    for (row, line) in rows[1..].iter().zip(&lines) {
        let cells: Vec<&str> = row.split(',').collect();
        assert_eq!(cells.len(), header.len(), "{row}");
        for (name, cell) in header.iter().zip(&cells).skip(2) {
            let value: f64 = cell.parse().unwrap();
            assert_eq!(field(line, name), Some(value), "{name}: {row} against {line}");
        }
    }
    assert!(rows[3].starts_with("mean,2,"), "{}", rows[3]);

    // An existing CSV is kept without --force, and nothing is measured.
    let out = Command::new(env!("CARGO_BIN_EXE_pct-eval"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([files[0], "--json", "--precision", "0.05", "--csv", csv_arg])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("already exists") && err.contains("rd.csv"), "{err}");
    assert!(out.stdout.is_empty());
    assert_eq!(std::fs::read_to_string(&csv).unwrap(), text);
}
